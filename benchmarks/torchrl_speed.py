"""The batched TorchRL env's speed beside torchrl's VmasEnv and the bare engine, in one run.

    python -m benchmarks.torchrl_speed [--quick] [--torch-threads N] [--write docs/benchmarks.md]

Measures env-steps/s (one step of one environment: N agent-steps) at B in (1, 64, 1024,
4096), N = 4, in this one process, of:
  1. calt_env.torchrl.TransportTorchEnv on "ring" with n_agents=4, stepped with TorchRL's
     step_and_maybe_reset (a step, step_mdp, then a partial reset of the environments
     that ended, each from its own Generator);
  2. torchrl's VmasEnv on VMAS "transport" with n_agents=4 on the CPU, stepped the same way
     (optional: skipped with a message when vmas is not installed; its episodes end only
     when the package reaches the goal, so it seldom resets);
  3. TransportBatch.step of the same scenario, ended environments reset by autoreset():
     the engine under the TorchRL env, numpy in and out.
Every env steps under a pool of POOL uniformly random actions drawn before timing (as in
benchmarks.throughput), and the three envs of a row are timed interleaved, WINDOWS rounds
of one window each, the best window reported. It prints a table with the ratios (ours /
VmasEnv, ours / TransportBatch) and the targets, and writes it between this command's
markers in --write. torch's thread count is left as it is unless --torch-threads sets it
(for every env of the run alike); the run records it.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from benchmarks.report import cpu_times, describe, publish, steal_text
from benchmarks.timing import POOL, WINDOWS, cycle, rates
from calt_env.cli import CliError, CliParser, command_line, positive, run_cli, writable_file
from calt_env.extras import require

START, END = "<!-- torchrl-speed:start -->", "<!-- torchrl-speed:end -->"
BATCHES = (1, 64, 1024, 4096)
N_AGENTS = 4
SCENARIO, OVERRIDES = "ring", {"n_agents": N_AGENTS}  # the scenario's own 500-step horizon
VMAS_TARGET = 2.0  # ours / VmasEnv at every B
BATCH_TARGET, BATCH_TARGET_FROM = 0.5, 1024  # ours / TransportBatch from this B on


def _random_pool(B: int) -> list[np.ndarray]:
    """POOL float32 action arrays (B, N, 3), uniform in [-1, 1], the same for ours and the
    batch."""
    rng = np.random.default_rng(0)
    return [rng.uniform(-1.0, 1.0, (B, N_AGENTS, 3)).astype(np.float32) for _ in range(POOL)]


def _step_and_maybe_reset(env, key, pool: list):
    """A function stepping a TorchRL env once with the pool's next action under `key`, as
    a collector does (step_and_maybe_reset)."""
    actions = cycle(pool)
    state = [env.reset()]

    def step():
        td = state[0]
        td.set(key, actions())
        _, state[0] = env.step_and_maybe_reset(td)

    return step


def torchrl_stepper(B: int):
    """(fn, B) for `rates`: the TorchRL env's step_and_maybe_reset."""
    import torch

    from calt_env.torchrl import ACTION_KEY, TransportTorchEnv

    env = TransportTorchEnv(SCENARIO, num_envs=B, seed=0, **OVERRIDES)
    pool = [torch.from_numpy(a) for a in _random_pool(B)]
    return _step_and_maybe_reset(env, ACTION_KEY, pool), B


def vmas_stepper(B: int):
    """(fn, B) for `rates`: torchrl's VmasEnv on VMAS transport, CPU; None where vmas is not
    installed."""
    try:
        import vmas  # noqa: F401
    except ImportError:
        return None
    import torch
    from torchrl.envs.libs.vmas import VmasEnv

    env = VmasEnv(
        "transport", num_envs=B, device="cpu", continuous_actions=True, seed=0,
        n_agents=N_AGENTS,
    )  # fmt: skip
    torch.manual_seed(0)
    spec = env.full_action_spec[env.action_key]  # Bounded: rand() is uniform over the box
    pool = [spec.rand() for _ in range(POOL)]
    return _step_and_maybe_reset(env, env.action_key, pool), B


class BatchStepper:
    """TransportBatch.step with autoreset() of the ended environments, counting the ends."""

    def __init__(self, B: int) -> None:
        import calt_env
        from calt_env.batch import TransportBatch

        self.batch = TransportBatch(calt_env.scenarios.make(SCENARIO, **OVERRIDES), B)
        self.batch.reset(0)
        self.actions = cycle([a.astype(float) for a in _random_pool(B)])
        self.steps = self.ended = 0

    def __call__(self) -> None:
        out = self.batch.step(self.actions())
        ended = out.terminated | out.truncated
        self.steps += 1
        if ended.any():
            self.ended += int(ended.sum())
            self.batch.autoreset(out, ended)


def main(argv: list[str] | None = None) -> int:
    parser = CliParser(prog="python -m benchmarks.torchrl_speed", description=__doc__)
    parser.add_argument("--quick", action="store_true", help="short timing budgets (a smoke run)")
    parser.add_argument(
        "--budget", type=float, default=None, help="seconds per env and row (None: 3, 0.3)"
    )
    parser.add_argument(
        "--torch-threads", type=int, default=None, help="torch.set_num_threads (None: as is)"
    )
    parser.add_argument("--write", type=Path, default=None, help="markdown file to update")
    args = parser.parse_args(argv)
    return run_cli(lambda: _run(args, command_line(parser.prog, argv)), parser.prog)


def _run(args: argparse.Namespace, command: str) -> None:
    if args.budget is not None:
        positive(args.budget, "--budget")
    if args.torch_threads is not None and args.torch_threads < 1:
        raise CliError(f"--torch-threads: must be >= 1, got {args.torch_threads}")
    writable_file(args.write, "--write")
    require("torchrl", "python -m benchmarks.torchrl_speed")
    import torch

    if args.torch_threads is not None:
        torch.set_num_threads(args.torch_threads)
    budget = args.budget or (0.3 if args.quick else 3.0)
    try:
        import vmas
    except ImportError:
        vmas = None
        print(
            'vmas is not installed: no VmasEnv figures (pip install "calt-env[bench]", after'
            " torch)",
            file=sys.stderr,
        )
    import torchrl

    versions = f"torch {torch.__version__}, torchrl {torchrl.__version__}"
    if vmas is not None:
        versions += f", vmas {vmas.__version__}"
    lines = [
        START,
        "## TorchRL env",
        "",
        f"Generated by `{command}`.",
        f"Machine: torch {torch.get_num_threads()} thread(s); {describe()}; {versions}.",
        "",
    ]
    header_end = len(lines)
    cpu_before = cpu_times()
    lines += [
        f"env-steps/s at N = {N_AGENTS}, random actions (a pool of {POOL}, uniform over the"
        " action box). TransportTorchEnv and VmasEnv: TorchRL's `step_and_maybe_reset`."
        " TransportBatch: its step and autoreset() of the ended environments, no tensors."
        f" A row's envs timed interleaved, {WINDOWS} rounds of one window each, the best"
        " window reported. Ends per step: episodes ended per step of TransportBatch"
        " (ring under random actions: terminations, and max_steps), each one reset.",
        "",
        "| B | TransportTorchEnv (ring) | VmasEnv (transport) | TransportBatch (ring)"
        " | ours / VmasEnv | ours / TransportBatch | ends per step |",
        "| --- | --- | --- | --- | --- | --- | --- |",
    ]
    vmas_ratios: dict[int, float] = {}
    batch_ratios: dict[int, float] = {}
    for B in BATCHES:
        batch = BatchStepper(B)
        steppers = {"ours": torchrl_stepper(B), "batch": (batch, B)}
        peer = vmas_stepper(B) if vmas is not None else None
        if peer is not None:
            steppers["vmas"] = peer
        measured = rates(steppers, budget)
        ours, bare, theirs = measured["ours"], measured["batch"], measured.get("vmas")
        batch_ratios[B] = ours / bare
        if theirs:
            vmas_ratios[B] = ours / theirs
        ends = batch.ended / max(batch.steps, 1)
        lines.append(
            f"| {B} | {ours:,.0f} | {f'{theirs:,.0f}' if theirs else 'not installed'}"
            f" | {bare:,.0f} | {f'{ours / theirs:.2f}x' if theirs else '-'}"
            f" | {ours / bare:.0%} | {ends:.2f} |"
        )
        print(lines[-1], flush=True)
        del steppers, batch, peer  # free this row's envs before the next one's
    lines.append("")
    steal = steal_text(cpu_before, cpu_times())
    lines[header_end:header_end] = [
        f"Hypervisor steal over the run (/proc/stat): {steal}. Figures from different runs"
        " do not compare: only the ratios within one run do.",
        "",
        *_targets(vmas_ratios, batch_ratios),
    ]
    lines.append(END)
    publish("\n".join(lines), args.write, START, END)


def _targets(vmas_ratios: dict[int, float], batch_ratios: dict[int, float]) -> list[str]:
    """Issue 28's two targets against this run's ratios."""

    def row(target: str, ratios: dict[int, float], goal: float, percent: bool) -> str:
        if not ratios:
            return f"| {target} | - | not measured |"
        worst_b = min(ratios, key=ratios.get)
        worst = ratios[worst_b]
        text = f"{worst:.0%}" if percent else f"{worst:.2f}x"
        return f"| {target} | {text} (B = {worst_b}) | {'met' if worst >= goal else 'not met'} |"

    large = {B: r for B, r in batch_ratios.items() if B >= BATCH_TARGET_FROM}
    return [
        "### Targets (issue 28), the worst B of this run",
        "",
        "| target | this run | verdict |",
        "| --- | --- | --- |",
        row(
            f"TransportTorchEnv >= {VMAS_TARGET:g}x VmasEnv at every B",
            vmas_ratios,
            VMAS_TARGET,
            percent=False,
        ),
        row(
            f"TransportTorchEnv >= {BATCH_TARGET:.0%} of TransportBatch at B >="
            f" {BATCH_TARGET_FROM}",
            large,
            BATCH_TARGET,
            percent=True,
        ),
        "",
    ]


if __name__ == "__main__":
    sys.exit(main())
