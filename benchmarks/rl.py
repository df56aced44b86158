"""The RL benchmark: learners against the tuned adaptive law, over seeds, paired per episode.

    python -m benchmarks.rl [--workers 2] [--only a,b] [--learners none,residual]
        [--seeds 5] [--scale 1.0] [--reuse] [--quick] [--report-only]

This module plans and runs the training jobs (each one's training and scoring:
benchmarks/rl_jobs.py); benchmarks/rl_report.py turns their results
into docs/benchmarks.md's section. The protocol (train/protocol.py):
  * settings (a)-(d), each drawing every episode's payload mass, initial condition and (but
    for (b)) contact stiffness, with horizons long enough for the tuned law to settle in
    the first half;
  * learners (SB3): PPO memoryless, PPO with the velocity-error integral, RecurrentPPO, and
    PPO as a gated residual on the tuned adaptive law (train/residual.py), every learner of
    a setting on the same agent-step budget, a whole number of rollouts of every learner;
  * TRAIN_SEEDS training runs per (setting, learner); of each run's models evaluated on the
    learning curve, the one with the best VALIDATION_SEED return (--select best, the
    default; train/curve.py) is scored on the TEST_SEED held-out episodes at the training
    horizon and at twice it, the same episodes every scripted row is scored on; curves,
    tuning and every choice use the VALIDATION_SEED episodes.
A run is kept in --runs and, with --reuse, taken again only if its job, its env fingerprint
and its training code equal HEAD's (train/provenance.py); it is then scored again. Completed
runs stay on disk, so an interrupted invocation resumes with --reuse. --report-only rebuilds
the section (after a change of the report or its template) from the stored results alone,
neither training nor scoring: every planned run must be there and reusable, and the
invocation's own figures (its wall time, the load average at each run's end) are those
its run recorded in --runs/invocation.json. The stored copy serves too: `--report-only
--runs benchmarks/models`.
"""

from __future__ import annotations

import argparse
import math
import os
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import asdict
from pathlib import Path

from benchmarks.rl_jobs import Job, run_job
from benchmarks.rl_store import (
    INVOCATION,
    adopt,
    invocation_figures,
    keep_models,
    record_invocation,
    run_names,
    stored_results,
)
from train.protocol import (
    ALL_LEARNERS,
    LEARNERS,
    MARL_LEARNERS,
    SETTINGS,
    TEST_EPISODES,
    TRAIN_SEEDS,
    residual_settings,
    tuned_hyperparameters,
)

QUICK = dict(
    seeds=2, episodes=4, eval_episodes=2, timesteps=1024, n_envs=2, n_steps=32, reps=200,
    tune_episodes=4, tune_grid=None,
)  # fmt: skip
FULL = dict(reps=5_000, tune_episodes=32, tune_grid=None)
# The relative cost of each learner's agent-step, by which the longest jobs start first.
STEP_COST = {"recurrent": 3.0, "residual": 1.2, "mappo": 2.0, "ippo": 2.0, "masac": 4.0}


def rollout_size(hyperparameters: dict, n_agents: int, learner: str = "none") -> int:
    """Agent-steps per rollout: n_steps x n_envs x N (train.ppo.PPOSettings' defaults, or
    for a BenchMARL learner train.marl.MarlSettings', where the hyperparameters do not say)."""
    if learner in MARL_LEARNERS:
        from train.marl import MarlSettings

        marl = MarlSettings(**hyperparameters)
        return marl.n_steps * marl.n_envs * n_agents
    from train.ppo import PPOSettings

    hp = PPOSettings.from_dict(hyperparameters)
    return hp.n_steps * hp.n_envs * n_agents


def budget(timesteps: int, rollouts: list[int]) -> int:
    """The setting's budget rounded up to a whole number of rollouts of every learner (their
    least common multiple), so that every learner trains exactly the same agent-steps and no
    last rollout overshoots."""
    step = math.lcm(*rollouts)
    return max(step, math.ceil(timesteps / step) * step)


def learners_of(args, key: str) -> list[str]:
    """The learners of this invocation on setting `key`: --learners, MASAC only on the
    settings of --masac-only (if given)."""
    return [
        name for name in args.learners
        if name != "masac" or not args.masac_only or key in args.masac_only
    ]  # fmt: skip


def plan(args) -> list[Job]:
    """Every (setting, learner, seed) job of this invocation, the longest first."""
    jobs = []
    for key in args.only:
        setting = SETTINGS[key]
        n_agents = setting.overrides.get("n_agents", 2)
        params = {}
        for learner in args.learners:
            hp = tuned_hyperparameters(key, learner)
            if args.quick:
                hp.update(n_envs=QUICK["n_envs"], n_steps=QUICK["n_steps"])
            if learner in MARL_LEARNERS:  # the PPO values BenchMARL has knobs for
                from train.marl import table_settings

                hp = asdict(table_settings(hp, learner, n_agents))
            params[learner] = hp
        asked = args.timesteps or max(1, int(setting.timesteps * args.scale))
        timesteps = budget(asked, [rollout_size(hp, n_agents, name) for name, hp in params.items()])
        for learner in learners_of(args, key):
            residual = residual_settings(key) if learner == "residual" else None
            count = args.marl_seeds if learner in MARL_LEARNERS else args.seeds
            for seed in TRAIN_SEEDS[:count]:
                jobs.append(
                    Job(
                        setting=key,
                        learner=learner,
                        seed=seed,
                        timesteps=timesteps,
                        run_dir=str(args.runs / f"{key}_{learner}_s{seed}"),
                        hyperparameters=params[learner],
                        residual=residual,
                        eval_freq=max(1, timesteps // args.curve_points),
                        eval_episodes=args.eval_episodes,
                        test_episodes=args.episodes,
                        reuse=args.reuse,
                        select=args.select,
                    )
                )
    return sorted(jobs, key=lambda j: -j.timesteps * STEP_COST.get(j.learner, 1.0))


def run_jobs(jobs: list[Job], workers: int) -> tuple[list[dict], list[float]]:
    """Run the jobs on `workers` spawned processes (fork is avoided on purpose: torch's
    OpenMP state must not be inherited); print a line per finished job. Returns the results
    and the 1-minute load average seen at each finished job (how busy the machine was)."""
    import multiprocessing

    done, loads, failed = [], [], []
    start = time.perf_counter()
    context = multiprocessing.get_context("spawn")
    with ProcessPoolExecutor(max_workers=workers, mp_context=context) as pool:
        futures = {pool.submit(run_job, job): job for job in jobs}
        for future in as_completed(futures):
            job = futures[future]
            try:
                result = future.result()
            except Exception as exc:  # say so now; the other runs go on, the doc is not written
                failed.append(f"({job.setting}) {job.learner} seed {job.seed}: {exc!r}")
                print(f"[FAILED] {failed[-1]}", flush=True)
                continue
            done.append(result)
            if not result["reused"]:
                loads.append(os.getloadavg()[0])
            returns = [v for v in result["episodes"]["return"] if v is not None]
            success = sum(result["episodes"]["success"]) / len(result["episodes"]["success"])
            print(
                f"[{len(done)}/{len(jobs)} {time.perf_counter() - start:7.0f} s] "
                f"({job.setting}) {job.learner:9s} seed {job.seed}: test return "
                f"{sum(returns) / max(1, len(returns)):9.2f}, success {success:.0%}, "
                f"{result['wall_clock_s']:.0f} s{' (reused)' if result['reused'] else ''}",
                flush=True,
            )
    if failed:
        raise RuntimeError(f"{len(failed)} training run(s) failed: " + "; ".join(failed))
    return done, loads


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    from calt_env.cli import CliParser

    parser = CliParser(
        prog="python -m benchmarks.rl",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("--only", default="a,b,c,d", help="settings (default %(default)s)")
    parser.add_argument(
        "--learners",
        default=",".join(LEARNERS),
        help=f"learners (default %(default)s; BenchMARL's, in .venv-benchmarl: "
        f"{','.join(MARL_LEARNERS)})",
    )
    parser.add_argument("--seeds", type=int, default=len(TRAIN_SEEDS), help="training seeds")
    parser.add_argument(
        "--marl-seeds", type=int, default=None, help="BenchMARL learners' seeds (default --seeds)"
    )
    parser.add_argument(
        "--masac-only", default="", help="settings MASAC runs on (default: every --only)"
    )
    parser.add_argument("--scale", type=float, default=1.0, help="factor on every budget")
    parser.add_argument("--timesteps", type=int, default=0, help="one budget for every run")
    parser.add_argument("--workers", type=int, default=2, help="training processes")
    parser.add_argument("--episodes", type=int, default=TEST_EPISODES, help="test episodes")
    parser.add_argument("--eval-episodes", type=int, default=32, help="validation episodes")
    parser.add_argument("--curve-points", type=int, default=10, help="evaluations per run")
    parser.add_argument(
        "--select",
        choices=("best", "last"),
        default="best",
        help="the model each run is scored with: the best on its validation curve, or the "
        "last (train/curve.py; default %(default)s)",
    )
    parser.add_argument("--runs", type=Path, default=Path("runs/benchmark"))
    parser.add_argument("--models", type=Path, default=Path("benchmarks/models"))
    parser.add_argument("--doc", type=Path, default=Path("docs/benchmarks.md"))
    parser.add_argument("--reuse", action="store_true", help="reuse finished runs in --runs")
    parser.add_argument("--quick", action="store_true", help="the same pipeline, tiny")
    parser.add_argument(
        "--adopt",
        type=Path,
        default=None,
        help="copy the runs kept in this folder (another invocation's --models) and their "
        "invocations' records into --models, then stop",
    )
    parser.add_argument(
        "--report-only",
        action="store_true",
        help="rebuild the section from the stored results (no training, no scoring)",
    )
    args = parser.parse_args(argv)
    args.only = [k for k in args.only.split(",") if k]
    args.learners = [k for k in args.learners.split(",") if k]
    args.masac_only = [k for k in args.masac_only.split(",") if k]
    for key in args.only + args.masac_only:
        if key not in SETTINGS:
            parser.error(f"--only: unknown setting {key!r}; known: {','.join(SETTINGS)}")
    for learner in args.learners:
        if learner not in ALL_LEARNERS:
            parser.error(
                f"--learners: unknown learner {learner!r}; known: {','.join(ALL_LEARNERS)}"
            )
    args.marl_seeds = args.seeds if args.marl_seeds is None else args.marl_seeds
    for name in ("seeds", "marl_seeds"):
        if not 1 <= getattr(args, name) <= len(TRAIN_SEEDS):
            parser.error(
                f"--{name.replace('_', '-')}: must lie in 1..{len(TRAIN_SEEDS)}, "
                f"got {getattr(args, name)}"
            )
    if not (math.isfinite(args.scale) and args.scale > 0.0):
        parser.error(f"--scale: must be finite and > 0, got {args.scale}")
    if args.quick:
        args.seeds = min(args.seeds, QUICK["seeds"])
        args.marl_seeds = min(args.marl_seeds, QUICK["seeds"])
        args.episodes, args.eval_episodes = QUICK["episodes"], QUICK["eval_episodes"]
        args.timesteps = args.timesteps or QUICK["timesteps"]
        args.curve_points = 2
    return args


def main(argv: list[str] | None = None) -> None:
    from benchmarks import rl_report

    args = parse_args(argv)
    start = time.perf_counter()
    jobs = plan(args)
    invocation = args.runs / INVOCATION
    if args.adopt is not None:
        try:
            names = adopt(args.adopt, args.models)
        except ValueError as exc:
            raise SystemExit(f"benchmarks.rl: {exc}") from None
        print(f"benchmarks.rl: {len(names)} runs of {args.adopt} copied to {args.models}")
        return
    if args.report_only:
        try:
            results = stored_results(jobs)
        except ValueError as exc:
            raise SystemExit(f"benchmarks.rl: {exc}") from None
        names = {Path(r["job"]["run_dir"]).name for r in results}
        wall, loads, reused, count = invocation_figures(invocation, names)
        for result in results:  # as the invocations that trained them saw them
            result["reused"] = Path(result["job"]["run_dir"]).name in reused
        rl_report.write(args, results, loads, wall, count)
        return
    print(f"benchmarks.rl: {len(jobs)} training runs on {args.workers} processes", flush=True)
    results, loads = run_jobs(jobs, args.workers)
    wall = time.perf_counter() - start
    names = {Path(r["job"]["run_dir"]).name: r["reused"] for r in results}
    record = {
        "learners": args.learners, "only": args.only, "wall_s": round(wall, 1),
        "loads": loads, "trained": sorted(n for n, old in names.items() if not old),
        "reused": sorted(n for n, old in names.items() if old),
    }  # fmt: skip
    record_invocation(invocation, record, run_names(args.runs))
    keep_models(results, args.models, record)
    wall, loads, reused, count = invocation_figures(invocation, set(names))
    for result in results:  # as --report-only will see them
        result["reused"] = Path(result["job"]["run_dir"]).name in reused
    rl_report.write(args, results, loads, wall, count)


if __name__ == "__main__":
    main()
