"""How a threaded task step's loop is scheduled: a share per thread up front, or in pieces.

    python -m benchmarks.schedule [--batches 4096,8192,16384] [--rounds 8] [--steps 10]
                                  [--write docs/benchmarks.md]

A threaded kernel's prange over ranges of kernel.CHUNK environments is either split into one
equal share per thread before it starts (numba's default) or cut into pieces of
kernel.SHARE_RANGES ranges that tbb balances between the threads by work stealing
(threads.call's chunk; kernel.range_chunk picks it from kernel.SHARED_FROM agents on).
Pieces cost a little scheduling; they pay when one thread runs slower than the other, as
when another process is busy on its core.

Per B (ring, velocity mode, N = 4, random actions from a pool of 16), one TransportBatch is
stepped under both schedules in turn, --steps steps at a time for --rounds rounds after an
untimed one, alternating which goes first; the median time per step of each (the step
alone: an autoreset after it is not timed) is printed with their ratio (above 1: pieces are
faster). Each B runs twice: on the quiet machine, and with a child process spinning on the
last core (pinned there where the OS allows it), what a learner, an env runner or a
neighbour does on a shared machine.
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from benchmarks.report import describe, publish
from calt_env.cli import CliParser, command_line, positive, run_cli, writable_file

START, END = "<!-- schedule:start -->", "<!-- schedule:end -->"
N_AGENTS = 4
POOL = 16  # actions cycled, as in benchmarks.throughput
# The busy process: pinned to its core, it says so and spins until its parent is gone (so
# that a parent killed by a signal leaves no spinner behind).
SPIN = (
    "import os, sys\n"
    "cpu, parent = int(sys.argv[1]), os.getppid()\n"
    "if hasattr(os, 'sched_setaffinity'):\n"
    "    os.sched_setaffinity(0, {cpu})\n"
    "print('spinning', flush=True)\n"
    "while os.getppid() == parent:\n"
    "    for _ in range(1_000_000):\n"
    "        pass\n"
)


def _spinner() -> subprocess.Popen:
    """A child process spinning on the last core until killed, once it has started."""
    cpu = max(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else 0
    child = subprocess.Popen([sys.executable, "-c", SPIN, str(cpu)], stdout=subprocess.PIPE)
    if child.stdout is None or child.stdout.readline().strip() != b"spinning":
        child.kill()
        child.wait()
        raise RuntimeError("benchmarks.schedule: the spinning process did not start")
    return child


def step_times(B: int, rounds: int, steps: int) -> tuple[float, float]:
    """(up front, in pieces): median seconds per TransportBatch.step of B environments."""
    from calt_env import scenarios
    from calt_env.batch import TransportBatch
    from calt_env.physics import kernel

    batch = TransportBatch(scenarios.make("ring", n_agents=N_AGENTS, max_steps=10**9), B)
    batch.reset(0)
    rng = np.random.default_rng(0)
    pool = [rng.uniform(-1.0, 1.0, (B, N_AGENTS, 3)) for _ in range(POOL)]
    schedules = {"up front": 2**62, "pieces": 0}  # kernel.SHARED_FROM for each
    times: dict[str, list[float]] = {name: [] for name in schedules}
    shared_from, calls = kernel.SHARED_FROM, 0
    try:
        for r in range(rounds + 1):  # the first round warms up, untimed
            for name in sorted(schedules, reverse=r % 2 == 1):
                kernel.SHARED_FROM = schedules[name]
                for _ in range(steps):
                    start = time.perf_counter()
                    out = batch.step(pool[calls % POOL])
                    if r > 0:
                        times[name].append(time.perf_counter() - start)
                    ended = out.terminated | out.truncated
                    if ended.any():
                        batch.autoreset(out, ended)
                    calls += 1
    finally:
        kernel.SHARED_FROM = shared_from
    return statistics.median(times["up front"]), statistics.median(times["pieces"])


def main(argv: list[str] | None = None) -> int:
    parser = CliParser(prog="python -m benchmarks.schedule", description=__doc__)
    parser.add_argument(
        "--batches", default="4096,8192,16384", help="environments, comma-separated"
    )
    parser.add_argument("--rounds", type=int, default=8, help="rounds of both schedules")
    parser.add_argument("--steps", type=int, default=10, help="steps per schedule and round")
    parser.add_argument("--write", type=Path, default=None, help="markdown file to update")
    args = parser.parse_args(argv)
    return run_cli(lambda: _run(args, command_line(parser.prog, argv)), parser.prog)


def _batches(text: str) -> list[int]:
    try:
        batches = [int(item) for item in text.split(",") if item.strip()]
    except ValueError:
        batches = []
    if not batches or min(batches) < 1:
        raise ValueError(f"--batches: comma-separated positive integers, got {text!r}")
    return batches


def _run(args: argparse.Namespace, command: str) -> None:
    positive(args.rounds, "--rounds")
    positive(args.steps, "--steps")
    writable_file(args.write, "--write")
    batches = _batches(args.batches)
    import numba

    from calt_env.physics import kernel, threads

    lines = [
        START,
        "## Scheduling a threaded step: a share per thread, or in pieces",
        "",
        f"Generated by `{command}`. Machine: {describe()}; numba {numba.get_num_threads()} "
        f"threads, {threads.LAYER} layer. Ring, N = {N_AGENTS}, random actions, median time "
        f"per TransportBatch.step over {args.rounds} rounds of {args.steps} steps under each "
        f"schedule, in turn. Pieces: {kernel.SHARE_RANGES} ranges of {kernel.CHUNK} "
        "environments each, balanced between the threads by tbb (workqueue gives each thread "
        f"an equal share of them), what calt_env does from {kernel.SHARED_FROM} agents per "
        "call on. Busy core: a process spinning on the last core meanwhile.",
        "",
        "| B x N | machine | a share per thread, ms | pieces, ms | ratio | calt_env uses |",
        "| --- | --- | --- | --- | --- | --- |",
    ]
    for busy in (False, True):
        for B in batches:
            spinner = _spinner() if busy else None
            try:
                up_front, pieces = step_times(B, args.rounds, args.steps)
            finally:
                if spinner is not None:
                    spinner.kill()
                    spinner.wait()
            if not kernel.use_threads(B, N_AGENTS):
                used = "serial (no threads)"
            elif kernel.range_chunk(B, N_AGENTS):
                used = "pieces"
            else:
                used = "a share per thread"
            lines.append(
                f"| {B} x {N_AGENTS} | {'busy core' if busy else 'quiet'} | "
                f"{1e3 * up_front:.2f} | {1e3 * pieces:.2f} | {up_front / pieces:.2f}x | {used} |"
            )
            print(lines[-1], flush=True)
    lines += ["", END]
    publish("\n".join(lines), args.write, START, END)


if __name__ == "__main__":
    sys.exit(main())
