"""Where a batched step's time goes besides the fused kernel, at large B, in one run.

    python -m tools.step_overheads [--steps 60]

For the ring (velocity mode, N = 4) at B in (1024, 16384), under a pool of uniformly random
actions, with every ended environment reset as the API does it:
  * TransportBatch.step: the fused kernel's own time (task_kernel.step, or the compiled
    kernel a batch too small for threads calls directly) against the whole
    call; the rest is the Python around it (checking and copying the action, allocating the
    outputs, the desired velocity, the noise);
  * TransportBatch.autoreset: its time per step, beside the step's;
  * make_vec_env's step_wait: the time outside the batch's step and autoreset, i.e. the
    SB3 adapter (the B x N info dicts, the reshapes, the float32 rewards);
so that an optimization of the allocations, the autoreset or the info list is judged by the
share of the step it could remove at most. It prints the table. It times the private
TransportBatch._advance (the SB3 adapter's step), so it follows that method's changes.
"""

from __future__ import annotations

import argparse
import sys
import time

import numpy as np

import calt_env
from benchmarks.report import Timer, describe
from calt_env import task_kernel
from calt_env.cli import CliParser, command_line, positive, run_cli

BATCHES = (1024, 16384)
N_AGENTS = 4
POOL = 16  # random actions cycled, as in benchmarks.timing


def batch_shares(B: int, steps: int) -> dict[str, float]:
    """Seconds per step of TransportBatch.step, of its kernel, and of autoreset."""
    from calt_env.batch import TransportBatch

    config = calt_env.scenarios.make("ring", n_agents=N_AGENTS, max_steps=200)
    batch = TransportBatch(config, B)
    batch.reset(0)
    rng = np.random.default_rng(0)
    pool = [rng.uniform(-1.0, 1.0, (B, N_AGENTS, 3)) for _ in range(POOL)]
    batch.step(pool[0])  # warm-up (compiled already, or compiled here)
    kernel = Timer(task_kernel.step)
    # an unthreaded batch calls its compiled kernel directly (TransportBatch._advance)
    direct = batch._direct = Timer(batch._direct) if batch._direct is not None else None
    step, reset = Timer(batch.step), Timer(batch.autoreset)
    original = task_kernel.step
    task_kernel.step = kernel  # TransportBatch.step looks it up at call time
    try:
        for k in range(steps):
            out = step(pool[k % POOL])
            ended = out.terminated | out.truncated
            if ended.any():
                reset(out, ended)
    finally:
        task_kernel.step = original
    return {
        "step": step.seconds / steps,
        "kernel": (kernel.seconds + (direct.seconds if direct else 0.0)) / steps,
        "autoreset": reset.seconds / steps,
    }


def vec_env_shares(B: int, steps: int) -> dict[str, float]:
    """Seconds per step of make_vec_env's step_wait and of the batch calls inside it."""
    venv = calt_env.make_vec_env("ring", n_envs=B, seed=0, n_agents=N_AGENTS, max_steps=200)
    venv.reset()
    rng = np.random.default_rng(0)
    pool = [rng.uniform(-1.0, 1.0, (B * N_AGENTS, 3)).astype(np.float32) for _ in range(POOL)]
    venv.step(pool[0])
    # the adapter checks the actions itself and steps through _advance
    inner_step, inner_reset = Timer(venv.batch._advance), Timer(venv.batch.autoreset)
    venv.batch._advance, venv.batch.autoreset = inner_step, inner_reset
    total = 0.0
    for k in range(steps):
        start = time.perf_counter()
        venv.step_async(pool[k % POOL])
        venv.step_wait()
        total += time.perf_counter() - start
    inner = inner_step.seconds + inner_reset.seconds
    return {"step_wait": total / steps, "adapter": (total - inner) / steps}


def main(argv: list[str] | None = None) -> int:
    parser = CliParser(prog="python -m tools.step_overheads", description=__doc__)
    parser.add_argument("--steps", type=int, default=60, help="steps per measurement")
    args = parser.parse_args(argv)
    return run_cli(lambda: _run(args, command_line(parser.prog, argv)), parser.prog)


def _run(args: argparse.Namespace, command: str) -> None:
    positive(args.steps, "--steps")
    lines = [
        "Where a batched step's time goes (ring, N = 4, random actions): "
        f"`{command}`. Machine: {describe()}.",
        "",
        "| B | TransportBatch.step, ms | its kernel | Python around the kernel | autoreset, "
        "ms per step | make_vec_env step_wait, ms | SB3 adapter (infos, reshapes) |",
        "| --- | --- | --- | --- | --- | --- | --- |",
    ]
    for B in BATCHES:
        b = batch_shares(B, args.steps)
        v = vec_env_shares(B, args.steps)
        rest = b["step"] - b["kernel"]
        lines.append(
            f"| {B} | {1e3 * b['step']:.2f} | {b['kernel'] / b['step']:.1%} | "
            f"{rest / b['step']:.1%} ({1e3 * rest:.2f} ms) | {1e3 * b['autoreset']:.2f} "
            f"({b['autoreset'] / b['step']:.1%} of the step) | {1e3 * v['step_wait']:.2f} | "
            f"{v['adapter'] / v['step_wait']:.1%} ({1e3 * v['adapter']:.2f} ms) |"
        )
        print(lines[-1], flush=True)
    lines += [
        "",
        "The Python around the kernel (the action's check and copy, the output arrays, the "
        "desired velocity and the noise) bounds what reusing output buffers could save; the "
        "autoreset column, what a cheaper reset could; the adapter column, what a cheaper "
        "info list could (its floor, empty dicts alone, is in the Throughput section).",
    ]
    print("\n".join(["", *lines]))


if __name__ == "__main__":
    sys.exit(main())
