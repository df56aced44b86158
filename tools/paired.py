"""A code change's speed, measured against an earlier revision step by step in one process.

    python -m tools.paired REV [--cases ring4-random,ring2-16k] [--steps 200] [--threads 1]

Throughput runs in separate processes vary by about 30 % on this machine, more than most
changes to the kernel are worth. This command takes the package as it was at the git
revision REV (`git archive REV calt_env`, renamed calt_env_rev in a temporary directory,
compiled there by numba on first use: about a minute), builds the same batch of both, and
steps them in turn under the same actions, alternating which goes first. Per case it prints
the median time per step of each and their ratio (REV / working tree: above 1 the working
tree is faster), and whether the two stayed bit-identical (observations, rewards, q, x_c;
for a bare TransportSim case every state and derived array),
else the largest difference in q and x_c after the steps. Ended environments are reset in
both alike. It prints the table; a change's commit message or docs/architecture.md keeps
the figures worth keeping.
"""

from __future__ import annotations

import argparse
import importlib
import re
import subprocess
import sys
import tarfile
import tempfile
import time
from dataclasses import dataclass
from io import BytesIO
from pathlib import Path

import numpy as np

from benchmarks.report import describe
from calt_env.cli import CliParser, command_line, positive, run_cli

REV_PACKAGE = "calt_env_rev"
POOL = 16  # actions cycled, as in benchmarks.timing


@dataclass(frozen=True)
class Case:
    """A batch to step: scenario, overrides, environments, action scale, whether the pool is
    antithetic (its second half negates the first: no drift towards a singularity), and
    whether the bare simulation (TransportSim.step, the actions as end-effector velocities
    in m/s) is stepped rather than the task's TransportBatch."""

    scenario: str
    overrides: tuple[tuple[str, object], ...]
    n_envs: int
    scale: float = 1.0
    antithetic: bool = False
    bare: bool = False


CASES = {
    "ring4-random": Case("ring", (("n_agents", 4),), 1024),
    "ring4-small": Case("ring", (("n_agents", 4),), 1024, 0.05, True),
    "ring4-rk4": Case("ring", (("n_agents", 4), ("propagator", "rk4")), 1024),
    "ring8-random": Case("ring", (("n_agents", 8),), 512),
    "ring2-16k": Case("ring", (("n_agents", 2),), 16384),
    "ring4-16k": Case("ring", (("n_agents", 4),), 16384),
    "ring4-16k-small": Case("ring", (("n_agents", 4),), 16384, 0.05, True),
    "paper-5.1": Case("paper-5.1", (), 512),
    "paper-5.2": Case("paper-5.2", (), 256),
    "sim-ring4": Case("ring", (("n_agents", 4),), 1024, 0.5, bare=True),
    # force mode takes the general path's classical RK4 (kernel/general.py)
    "paper-5.1-force": Case("paper-5.1", (("action_mode", "force"),), 512),
    "ring4-force": Case("ring", (("n_agents", 4), ("action_mode", "force")), 1024),
}
DEFAULT_CASES = "ring4-random,ring4-small,paper-5.2,ring2-16k,ring4-16k"


def rewrite_package(source: str) -> str:
    """A module of calt_env rewritten to import calt_env_rev instead (and to register its
    Gymnasium ids under calt_env_rev/, leaving calt_env's own registrations alone)."""
    source = re.sub(r"\bcalt_env\.", f"{REV_PACKAGE}.", source)
    source = re.sub(r"\bfrom calt_env import\b", f"from {REV_PACKAGE} import", source)
    source = re.sub(r"^import calt_env$", f"import {REV_PACKAGE}", source, flags=re.M)
    return source.replace('"calt_env/', f'"{REV_PACKAGE}/')


def checkout(rev: str, into: Path) -> None:
    """Write the package of git revision `rev` into `into`/calt_env_rev, imports rewritten.
    ValueError names the revision git does not know."""
    done = subprocess.run(
        ["git", "archive", rev, "calt_env"], capture_output=True, cwd=Path(__file__).parents[1]
    )
    if done.returncode != 0:
        raise ValueError(f"REV: git archive {rev!r} failed: {done.stderr.decode().strip()}")
    with tarfile.open(fileobj=BytesIO(done.stdout)) as tar:
        for member in tar.getmembers():
            if not member.isfile():
                continue
            path = into / REV_PACKAGE / Path(member.name).relative_to("calt_env")
            path.parent.mkdir(parents=True, exist_ok=True)
            data = tar.extractfile(member).read()
            if path.suffix == ".py":
                data = rewrite_package(data.decode()).encode()
            path.write_bytes(data)


def actions(case: Case, n_agents: int) -> list[np.ndarray]:
    """The pool of POOL actions (B, N, 3) both packages step under."""
    rng = np.random.default_rng(1)
    shape = (case.n_envs, n_agents, 3)
    if case.antithetic:
        half = [rng.uniform(-case.scale, case.scale, shape) for _ in range(POOL // 2)]
        return half + [-a for a in half]
    return [rng.uniform(-case.scale, case.scale, shape) for _ in range(POOL)]


def _state(batch) -> tuple[np.ndarray, np.ndarray]:
    """(q, x_c) of a TransportBatch or a TransportSim."""
    sim = getattr(batch, "sim", batch)
    return sim.q, sim.payload_position


def _compared(batch) -> tuple[np.ndarray, ...]:
    """What must stay bit-identical besides the task's observations and rewards: q and x_c of
    a TransportBatch; every state and derived array of a bare TransportSim (its observation)."""
    if hasattr(batch, "sim"):
        return _state(batch)
    return tuple(batch.state_arrays()) + tuple(batch.derived_arrays())


def compare(new_pkg, old_pkg, case: Case, steps: int) -> dict[str, float | bool | int]:
    """Step a batch of each package `steps` times in turn (the order alternating, the first
    5 steps untimed). Returns the median seconds per step of each, whether every step gave
    the same observations, rewards, q and x_c bit for bit (a bare case: the same state and
    derived arrays), the final largest |q| and |x_c|
    differences, and N."""
    batches = []
    for pkg in (new_pkg, old_pkg):
        config = pkg.scenarios.make(case.scenario, max_steps=10**9, **dict(case.overrides))
        if case.bare:
            batch = importlib.import_module(f"{pkg.__name__}.sim").TransportSim(config, case.n_envs)
            batch.reset(np.random.default_rng(0))
        else:
            batch = importlib.import_module(f"{pkg.__name__}.batch").TransportBatch(
                config, case.n_envs
            )
            batch.reset(0)
        batches.append(batch)
    pool = actions(case, batches[0].config.n_agents)
    times: list[list[float]] = [[], []]
    identical = True
    for k in range(steps):
        order = (0, 1) if k % 2 else (1, 0)
        outs = [None, None]
        for i in order:
            start = time.perf_counter()
            outs[i] = batches[i].step(pool[k % POOL])
            times[i].append(time.perf_counter() - start)
        new, old = outs
        if identical:
            identical = (
                case.bare
                or np.array_equal(new.obs, old.obs, equal_nan=True)
                and np.array_equal(new.reward, old.reward, equal_nan=True)
            ) and all(
                np.array_equal(a, b, equal_nan=True)
                for a, b in zip(*(_compared(batch) for batch in batches), strict=True)
            )  # fmt: skip
        for batch, out in zip(batches, outs, strict=True):
            ended = None if case.bare else out.terminated | out.truncated
            if ended is not None and ended.any():
                batch.autoreset(out, ended)
    new_t, old_t = (np.median(t[5:]) if len(t) > 5 else np.median(t) for t in times)
    (q_new, xc_new), (q_old, xc_old) = (_state(batch) for batch in batches)
    q_diff = np.nanmax(np.abs(q_new - q_old))
    xc_diff = np.nanmax(np.abs(xc_new - xc_old))
    return {  # seconds, seconds, bool, m or rad, m, count
        "new": float(new_t),
        "old": float(old_t),
        "identical": bool(identical),
        "q": float(q_diff),
        "x_c": float(xc_diff),
        "n_agents": batches[0].config.n_agents,
    }


def main(argv: list[str] | None = None) -> int:
    parser = CliParser(prog="python -m tools.paired", description=__doc__)
    parser.add_argument("rev", help="the git revision to compare the working tree with")
    parser.add_argument("--cases", default=DEFAULT_CASES, help=f"of {', '.join(CASES)}")
    parser.add_argument("--steps", type=int, default=200, help="steps per case")
    parser.add_argument("--threads", type=int, default=1, help="numba threads")
    args = parser.parse_args(argv)
    return run_cli(lambda: _run(args, command_line(parser.prog, argv)), parser.prog)


def _run(args: argparse.Namespace, command: str) -> None:
    positive(args.steps, "--steps")
    positive(args.threads, "--threads")
    names = [name.strip() for name in args.cases.split(",") if name.strip()]
    unknown = [name for name in names if name not in CASES]
    if unknown or not names:
        raise ValueError(f"--cases: unknown {unknown or names}; known: {', '.join(CASES)}")
    import numba

    import calt_env

    numba.set_num_threads(min(args.threads, numba.config.NUMBA_NUM_THREADS))
    with tempfile.TemporaryDirectory(prefix="calt_env_rev_") as tmp:
        checkout(args.rev, Path(tmp))
        sys.path.insert(0, tmp)
        try:
            old_pkg = importlib.import_module(REV_PACKAGE)
        finally:
            sys.path.remove(tmp)
        lines = [
            f"Paired against {args.rev}: `{command}`. Machine: {describe()}; numba threads "
            f"{numba.get_num_threads()}. Median time per step of each, stepped in turn in one "
            "process under the same actions.",
            "",
            f"| case | B x N | {args.rev}, ms | working tree, ms | {args.rev} / working tree "
            "| bit-identical | largest difference after the steps: q, x_c |",
            "| --- | --- | --- | --- | --- | --- | --- |",
        ]
        for name in names:
            case = CASES[name]
            r = compare(calt_env, old_pkg, case, args.steps)
            lines.append(
                f"| {name} | {case.n_envs} x {r['n_agents']} | {1e3 * r['old']:.2f} | "
                f"{1e3 * r['new']:.2f} | {r['old'] / r['new']:.3f}x | "
                f"{'yes' if r['identical'] else 'no'} | {r['q']:.2g}, {r['x_c']:.2g} |"
            )
            print(lines[-1], flush=True)
    print("\n".join(["", *lines]))


if __name__ == "__main__":
    sys.exit(main())
