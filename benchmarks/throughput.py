"""Throughput of the batched simulation, side by side with its peers, in one run.

    python -m benchmarks.throughput [--quick] [--write docs/benchmarks.md] [--no-ppo]

Measures, in this one process:
  1. a single PettingZoo ParallelEnv step() for N = 2, 4, 8 ("ring"), both action modes;
  2. agent-steps/s of TransportBatch.step and of calt_env.make_vec_env for
     B in (1, 64, 1024, 4096, 16384) and N in (2, 4, 8) ("ring", velocity mode);
  3. the same shapes on VMAS's "transport" scenario on CPU, timed in turn with ours window
     by window, and one env of MPE2's simple_spread (optional: skipped with a message when
     vmas / mpe2 are not installed);
  4. PPO training fps on make_vec_env against SuperSuit's path, and the env's share of that
     run's wall time (its VecEnv.step, step_async then step_wait, timed inside the run);
  5. the per-agent-step time of TransportBatch.step on one thread with each physics path
     (propagator "exact", which hands an agent to RK4 sub-steps where its closed form does
     not hold, and "rk4"), and the share of steps and agent-steps on RK4 under
     the random actions (also per B, N in the batched table);
  6. the scripted controller's batched rollout: 1,000 paper-5.1 episodes of 2 s driven by
     the AdaptiveController in one calt_env.evaluation.rollout (the baseline issue's bar:
     under 10 s).
It prints a table with the ratios and writes it, with a scaling plot, between this
command's markers in --write. Thread counts of torch and numpy are recorded.

`measure` takes the figures (benchmarks.steppers: the envs; benchmarks.timing: the
protocol), `benchmarks.throughput_report.render` writes them: the section is a function of
a `Figures`.
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import dataclass, field
from pathlib import Path

from benchmarks import steppers
from benchmarks.report import cpu_times, describe, publish, steal_text
from benchmarks.throughput_report import END, START, grid_line, path_line, plot, render
from benchmarks.timing import rate, rates
from calt_env.cli import CliParser, command_line, positive, run_cli, writable_file
from calt_env.extras import require

BATCHES = (1, 64, 1024, 4096, 16384)
AGENTS = (2, 4, 8)
MODES = ("velocity", "force")


@dataclass(frozen=True)
class GridCell:
    """One (B, N) cell of the batched table: agent-steps/s of each env (vmas None: not
    installed) and the paths TransportBatch's steps took (steppers.batch_paths)."""

    B: int
    N: int
    batch: float
    gym_vec: float
    vec: float
    floor: float
    vmas: float | None
    paths: dict[str, float]


@dataclass
class Figures:
    """What one run measured: env-steps/s of the ParallelEnv by (N, mode) and of one MPE2
    env (None: not installed), the B x N grid, the per-path times by N
    (steppers.path_times), the scripted rollout (episodes, steps per episode,
    env-steps/s), PPO's figures
    (steppers.ppo_rates; None: --no-ppo) and the hypervisor steal over the run (text)."""

    parallel: dict[tuple[int, str], float] = field(default_factory=dict)
    mpe2: float | None = None
    grid: list[GridCell] = field(default_factory=list)
    path_times: dict[int, dict[str, float]] = field(default_factory=dict)
    scripted: tuple[int, int, float] | None = None
    ppo: tuple[float, float | None, float, float] | None = None
    steal: str = ""


def measure(budget: float, ppo_timesteps: int | None) -> Figures:
    """Every figure of the section, `budget` s per measurement (ppo_timesteps None: no
    PPO run). Prints each grid and path row as it is measured."""
    figures = Figures()
    cpu_before = cpu_times()
    singles = {(N, mode): steppers.parallel_env_stepper(N, mode) for N in AGENTS for mode in MODES}
    mpe2 = steppers.mpe2_stepper()
    if mpe2 is not None:
        singles["mpe2"] = mpe2
    measured = rates(singles, budget)  # interleaved, as the batched rows below
    figures.mpe2 = measured.pop("mpe2", None)
    figures.parallel = measured
    for N in AGENTS:
        for B in BATCHES:
            figures.grid.append(_cell(B, N, budget))
            print(grid_line(figures.grid[-1]), flush=True)
    for N in AGENTS:
        figures.path_times[N] = steppers.path_times(N, budget)
        print(path_line(N, figures.path_times[N]), flush=True)
    fn, work = steppers.scripted_stepper()
    episodes = steppers.SCRIPTED_EPISODES
    figures.scripted = (episodes, work // episodes, rate(fn, work, budget))
    if ppo_timesteps is not None:
        figures.ppo = steppers.ppo_rates(ppo_timesteps)
    figures.steal = steal_text(cpu_before, cpu_times())
    return figures


def _cell(B: int, N: int, budget: float) -> GridCell:
    """The (B, N) cell: every env of it timed interleaved (steppers; timing.rates)."""
    step, work, batch = steppers.batch_stepper(B, N)
    cell = {
        "ours": (step, work),
        "gym_vec": steppers.gym_vec_stepper(B, N),
        "vec": steppers.vec_env_stepper(B, N),
        "floor": steppers.info_floor_stepper(B, N),
    }
    vmas = steppers.vmas_stepper(B, N)
    if vmas is not None:
        cell["peer"] = vmas
    measured = rates(cell, budget)
    paths = steppers.batch_paths(batch)
    del cell, batch, vmas  # free this cell's envs before the next one's
    return GridCell(B, N, measured["ours"], measured["gym_vec"], measured["vec"],
                    measured["floor"], measured.get("peer"), paths)  # fmt: skip


def machine() -> str:
    """torch's thread count and benchmarks.report.describe()."""
    import torch

    return f"torch {torch.get_num_threads()} thread(s); {describe()}"


def main(argv: list[str] | None = None) -> int:
    parser = CliParser(prog="python -m benchmarks.throughput", description=__doc__)
    parser.add_argument("--quick", action="store_true", help="short timing budgets")
    parser.add_argument(
        "--budget", type=float, default=None, help="seconds per measurement (None: 1.5, 0.3)"
    )
    parser.add_argument("--no-ppo", action="store_true", help="skip the PPO fps measurement")
    parser.add_argument("--ppo-timesteps", type=int, default=32_768, help="PPO agent-steps")
    parser.add_argument("--write", type=Path, default=None, help="markdown file to update")
    args = parser.parse_args(argv)
    return run_cli(lambda: _run(args, command_line(parser.prog, argv)), parser.prog)


def _run(args: argparse.Namespace, command: str) -> None:
    if args.budget is not None:
        positive(args.budget, "--budget")
    positive(args.ppo_timesteps, "--ppo-timesteps")
    writable_file(args.write, "--write")
    require("train", "python -m benchmarks.throughput (make_vec_env, PPO)")
    if args.write:
        require("plot", "python -m benchmarks.throughput --write (the scaling figure)")
    budget = args.budget or (0.3 if args.quick else 1.5)
    header = machine()
    figures = measure(budget, None if args.no_ppo else args.ppo_timesteps)
    figure = None
    if args.write:
        figure = args.write.parent / "throughput_scaling.png"
        plot(figures, figure)
    publish(render(figures, command, header, figure and figure.name), args.write, START, END)


if __name__ == "__main__":
    sys.exit(main())
