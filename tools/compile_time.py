"""How long numba takes to compile the kernels on first use, against an earlier revision.

    python -m tools.compile_time REV

A fresh clone compiles every kernel it runs (numba caches them next to the source, and the
cache of one checkout does not carry to another), so compile time is the first wait of every
user and most of a fresh `make test`. For the package at git revision REV (taken as
tools.paired takes it) and for the working tree, one child process each, in an empty
numba cache of its own, times in CPU seconds, in this order:
  * ring-4 first reset: TransportBatch (ring, N = 4, velocity mode, 64 environments) reset;
  * ring-4 first step: its first step (the fused task kernel of the ring's layout);
  * ring-4 sim step: a TransportSim step of the same config after it;
  * force first step: a TransportBatch of paper-5.1 in force mode, reset and stepped (the
    kernels that read the layout at run time).
Each stage after the first finds in memory what the earlier ones compiled, as a test suite
or a session that builds several environments does. The children run one after the other.
It prints the table.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

from benchmarks.report import describe
from calt_env.cli import CliParser, command_line, run_cli
from tools.paired import REV_PACKAGE, checkout

STAGES = ("ring-4 first reset", "ring-4 first step", "ring-4 sim step", "force first step")
N_ENVS = 64


def measure(package: str) -> dict[str, float]:
    """CPU seconds of each of STAGES, for the package named `package` (importable), in this
    process: run in a child whose numba cache is empty."""
    import importlib
    import time

    import numpy as np

    batch_module = importlib.import_module(f"{package}.batch")
    scenarios = importlib.import_module(f"{package}.scenarios")
    sim_module = importlib.import_module(f"{package}.sim")
    seconds = {}

    def timed(stage: str, action) -> None:
        start = time.process_time()
        action()
        seconds[stage] = time.process_time() - start

    config = scenarios.make("ring", n_agents=4)
    batch = batch_module.TransportBatch(config, N_ENVS)
    timed(STAGES[0], lambda: batch.reset(seed=0))
    timed(STAGES[1], lambda: batch.step(np.zeros((N_ENVS, 4, 3))))
    sim = sim_module.TransportSim(config, N_ENVS)
    sim.reset(np.random.default_rng(0))
    timed(STAGES[2], lambda: sim.step(np.zeros((N_ENVS, 4, 3))))
    force = batch_module.TransportBatch(scenarios.make("paper-5.1", action_mode="force"), N_ENVS)

    def force_step() -> None:
        force.reset(seed=0)
        force.step(np.zeros((N_ENVS, 2, 3)))

    timed(STAGES[3], force_step)
    return seconds


def _child(package: str, path: str | None) -> dict[str, float]:
    """measure(package) in a fresh interpreter with an empty numba cache, `path` first on
    sys.path (where the revision's package was written)."""
    with tempfile.TemporaryDirectory(prefix="calt_env_numba_") as cache:
        env = dict(os.environ, NUMBA_CACHE_DIR=cache)
        if path:
            env["PYTHONPATH"] = os.pathsep.join(filter(None, [path, env.get("PYTHONPATH")]))
        done = subprocess.run(
            [sys.executable, "-m", "tools.compile_time", "--child", package],
            capture_output=True,
            text=True,
            env=env,
            cwd=Path(__file__).parents[1],
        )
    if done.returncode != 0:
        raise RuntimeError(f"compile_time child for {package} failed:\n{done.stderr[-2000:]}")
    return json.loads(done.stdout.strip().splitlines()[-1])


def table(rev: str, old: dict[str, float], new: dict[str, float]) -> list[str]:
    """The markdown rows: per stage, REV's seconds, the working tree's and their ratio (above
    1 the working tree compiles faster; "-" where the working tree took no time), and the
    sum of the stages."""
    rows = [
        f"| stage | {rev}, s | working tree, s | {rev} / working tree |",
        "| --- | --- | --- | --- |",
    ]
    for stage in (*STAGES, "all stages"):
        a = sum(old.values()) if stage == "all stages" else old[stage]
        b = sum(new.values()) if stage == "all stages" else new[stage]
        ratio = f"{a / b:.2f}x" if b > 0.0 else "-"
        rows.append(f"| {stage} | {a:.1f} | {b:.1f} | {ratio} |")
    return rows


def main(argv: list[str] | None = None) -> int:
    parser = CliParser(prog="python -m tools.compile_time", description=__doc__)
    parser.add_argument("rev", nargs="?", help="the git revision to compare the working tree with")
    parser.add_argument("--child", default=None, help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.child:
        print(json.dumps(measure(args.child)), flush=True)
        return 0
    return run_cli(lambda: _run(args, command_line(parser.prog, argv)), parser.prog)


def _run(args: argparse.Namespace, command: str) -> None:
    if not args.rev:
        raise ValueError("REV: give the git revision to compare the working tree with")
    with tempfile.TemporaryDirectory(prefix="calt_env_rev_") as tmp:
        checkout(args.rev, Path(tmp))
        old = _child(REV_PACKAGE, tmp)
    new = _child("calt_env", None)
    lines = [
        f"Compile time against {args.rev}: `{command}`. Machine: {describe()}. CPU seconds "
        "of numba compiling "
        "on first use, each package in a child process with an empty numba cache, the "
        "stages in this order (each finds what the ones before it compiled).",
        "",
        *table(args.rev, old, new),
    ]
    print("\n".join(lines))


if __name__ == "__main__":
    sys.exit(main())
