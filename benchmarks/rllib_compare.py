"""RLlib IPPO and MAPPO against SB3 PPO on one setting, on equal budgets, over seeds.

    .venv-rllib/bin/python -m benchmarks.rllib_compare [--setting b] [--seeds 3]
        [--algos ippo,mappo] [--timesteps 400000] [--reuse] [--doc docs/training.md]

RLlib samples several times slower than SB3 here (docs/benchmarks.md, "RLlib beside SB3"), so
its learners are not rows of the RL table (benchmarks/rl.py). This is the equal-budget check
the table leaves out: every run, RLlib's and SB3 PPO's (memoryless, the table's
hyperparameters for the setting), trains the same agent-steps (--timesteps rounded up to a
whole number of updates of both), is restored from what it saved (train.rllib's checkpoint,
train.ppo's model) and is scored by the table's harness (benchmarks.rl_jobs.score_policy) on the
table's held-out episodes at the training horizon and at twice it, beside the scripted laws.
Scores and paired differences against the tuned adaptive law are computed as the table
computes them (benchmarks.rl_scores.compare). The section goes into --doc between its
markers. One run at a time: an RLlib run takes a driver (the learner) and one env runner
stepping its environments as one TransportBatch.
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path
from typing import Any

START, END = "<!-- rllib-compare:start -->", "<!-- rllib-compare:end -->"
SB3 = "SB3 PPO, memoryless"
ALGOS = {"ippo": "RLlib IPPO (local critic)", "mappo": "RLlib MAPPO (critic: obs + env.state())"}
# The sampling layout (train.rllib_settings.RLlibSettings fields); the rest: its defaults.
LAYOUT = {"env_runners": 1, "envs_per_runner": 16, "batched": True}


def equal_budget(key: str, asked: int) -> int:
    """`asked` agent-steps rounded up to a whole number of SB3 PPO rollouts (the setting's
    tuned hyperparameters) and of RLlib updates (RLlibSettings' train_batch env-steps, times
    N), so that both learners train exactly the same agent-steps."""
    from benchmarks.rl import budget, rollout_size
    from train.protocol import SETTINGS, tuned_hyperparameters
    from train.rllib_settings import RLlibSettings

    n_agents = SETTINGS[key].overrides.get("n_agents", 2)
    sb3 = rollout_size(tuned_hyperparameters(key, "none"), n_agents)
    return budget(asked, [sb3, RLlibSettings(**LAYOUT).train_batch * n_agents])


def run_one(algo: str, key: str, seed: int, timesteps: int, run_dir: Path, reuse: bool) -> dict:
    """Train (or, with reuse, take the finished run in run_dir of the same algo, setting,
    seed and budget) and score one RLlib run on the test episodes at both horizons."""
    from benchmarks.rl_jobs import LONG_HORIZON, score_policy
    from train.protocol import SETTINGS, TEST_EPISODES
    from train.rllib import load_rllib_policy, train_rllib
    from train.rllib_settings import RLlibSettings

    setting = SETTINGS[key]
    asked = {"algo": algo, "setting": key, "seed": seed, "timesteps": timesteps, **LAYOUT}
    result_path = run_dir / "result.json"
    if reuse and result_path.exists():
        stored = json.loads(result_path.read_text())
        if stored.get("asked") == asked:
            return stored
    result_path.unlink(missing_ok=True)
    start = time.perf_counter()
    run = train_rllib(
        algo, setting.scenario, run_dir, seed=seed, overrides=dict(setting.overrides),
        timesteps=timesteps, settings=RLlibSettings(**LAYOUT), verbose=False,
    )  # fmt: skip
    wall = time.perf_counter() - start
    policy = load_rllib_policy(run["run_dir"])
    overrides = policy.env_overrides
    result = {
        "asked": asked,
        "wall_clock_s": round(wall, 1),
        "agent_steps": run.get("timesteps"),
        "episodes": score_policy(policy, setting, TEST_EPISODES, overrides),
        "long_episodes": score_policy(policy, setting, TEST_EPISODES, overrides, LONG_HORIZON),
    }
    result_path.write_text(json.dumps(result))
    return result


def run_sb3(key: str, seed: int, timesteps: int, runs: Path, reuse: bool) -> dict:
    """One SB3 PPO (memoryless) run of the RL table's job, at `timesteps` agent-steps, trained
    and scored by benchmarks.rl_jobs.run_job (with reuse, a finished run that
    benchmarks.rl_store.reusable accepts)."""
    from benchmarks.rl_jobs import Job, run_job
    from train.protocol import TEST_EPISODES, tuned_hyperparameters

    job = Job(
        setting=key, learner="none", seed=seed, timesteps=timesteps,
        run_dir=str(runs / f"{key}_sb3_none_s{seed}"),
        hyperparameters=tuned_hyperparameters(key, "none"), residual=None,
        eval_freq=max(1, timesteps // 10), eval_episodes=32, test_episodes=TEST_EPISODES,
        reuse=reuse, select="last",  # RLlib's rows are scored with their last model too
    )  # fmt: skip
    return run_job(job)


def section(key: str, timesteps: int, seeds: list[int], rows: dict[str, list[dict]],
            wall: dict[str, float], reps: int) -> str:  # fmt: skip
    """The markdown section: per learner and horizon, the score IQM, the paired difference
    with the tuned law, success and steady-state error."""
    loads = [r["load"] for runs in rows.values() for r in runs if "load" in r]
    load = f"{min(loads):.1f}-{max(loads):.1f}" if loads else "not read"
    from benchmarks.rl_scores import LAW, REF, baseline_rows, compare, summarize
    from train.protocol import SETTINGS, TEST_EPISODES, TEST_SEED

    setting = SETTINGS[key]
    scripted = baseline_rows(setting, TEST_SEED, TEST_EPISODES)
    lines = [
        START,
        f"### Equal budget: RLlib IPPO and MAPPO against SB3 PPO on ({key})",
        "",
        f"`python -m benchmarks.rllib_compare --setting {key}` (in .venv-rllib). Every run "
        f"trains {timesteps:,} agent-steps ({timesteps / setting.timesteps:.0%} of the RL "
        f"table's {setting.timesteps:,} on ({key}), to fit RLlib's sampling rate), training "
        f"seeds {', '.join(map(str, seeds))}. RLlib: train.rllib_settings.RLlibSettings' "
        "defaults (MAPPO's recipe, untuned: no train.tune search was run for RLlib), "
        f"{LAYOUT['envs_per_runner']} environments in one env runner as one TransportBatch. "
        "SB3 PPO: memoryless, with the table's hyperparameters for the setting, trained here "
        f"at this budget. The 1-minute load average at the runs' ends was {load} (the RL "
        "table trained beside them: the wall times are not speed figures). Scored by the table's "
        f"harness on its {TEST_EPISODES} held-out episodes: score 0 is the tuned adaptive law "
        "and 1 the tuned true-mass law; the paired difference is the mean per-episode return "
        "minus the tuned law's, with the two-level bootstrap 95 % CI (seeds x episodes).",
        "",
        "| learner | horizon | seeds | score IQM [95% CI] | paired return difference "
        "[95% CI] | episodes won | success (worst seed) | steady-state error, m/s | "
        "training wall, min per run |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for name, runs in rows.items():
        label = ALGOS.get(name, name)
        for field, h in (("episodes", "1x"), ("long_episodes", "2x")):
            episodes = [r[field] for r in runs]
            found = compare(episodes, scripted[LAW][field], scripted[REF][field], reps)
            s = summarize(episodes)
            iqm, d = found["iqm"], found["returns"]
            lines.append(
                f"| {label} | {h} | {len(runs)} | {iqm[0]:.2f} [{iqm[1]:.2f}, {iqm[2]:.2f}] | "
                f"{d[0]:+.2f} [{d[1]:+.2f}, {d[2]:+.2f}] | {found['won']:.0%} | "
                f"{s['success']:.0%} ({s['worst_success']:.0%}) | "
                f"{s['steady_state_velocity_error']:.4f} | {wall[name] / 60:.1f} |"
            )
    law = summarize([scripted[LAW]["episodes"]])
    lines += [
        "",
        f"The tuned adaptive law on the same episodes: mean return "
        f"{law['return']:.2f}, steady-state error {law['steady_state_velocity_error']:.2g} "
        "m/s.",
        END,
    ]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> None:
    from benchmarks.report import publish
    from benchmarks.rl import FULL
    from calt_env.cli import CliParser
    from train.protocol import SETTINGS, TRAIN_SEEDS

    parser = CliParser(
        prog="python -m benchmarks.rllib_compare",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("--setting", default="b", choices=list(SETTINGS))
    parser.add_argument("--seeds", type=int, default=3, help="training seeds (default 3)")
    parser.add_argument("--algos", default="ippo,mappo", help="RLlib learners")
    parser.add_argument(
        "--timesteps", type=int, default=400_000, help="agent-steps per run (default 400000)"
    )
    parser.add_argument("--runs", type=Path, default=Path("runs/rllib_compare"))
    parser.add_argument("--doc", type=Path, default=Path("docs/training.md"))
    parser.add_argument("--reuse", action="store_true", help="reuse finished runs in --runs")
    args = parser.parse_args(argv)
    algos = [a for a in args.algos.split(",") if a]
    for algo in algos:
        if algo not in ALGOS:
            parser.error(f"--algos: unknown {algo!r}; known: {','.join(ALGOS)}")
    if not 1 <= args.seeds <= len(TRAIN_SEEDS):
        parser.error(f"--seeds: must lie in 1..{len(TRAIN_SEEDS)}, got {args.seeds}")
    seeds = list(TRAIN_SEEDS[: args.seeds])
    if args.timesteps < 1:
        parser.error(f"--timesteps: must be >= 1, got {args.timesteps}")
    timesteps = equal_budget(args.setting, args.timesteps)
    rows: dict[str, list[dict[str, Any]]] = {SB3: []}
    for seed in seeds:
        rows[SB3].append(run_sb3(args.setting, seed, timesteps, args.runs, args.reuse))
        rows[SB3][-1]["load"] = os.getloadavg()[0]
        print(f"({args.setting}) SB3 PPO seed {seed}: {rows[SB3][-1]['wall_clock_s']:.0f} s")
    for algo in algos:
        rows[algo] = []
        for seed in seeds:
            run_dir = args.runs / f"{args.setting}_{algo}_s{seed}"
            result = {**run_one(algo, args.setting, seed, timesteps, run_dir, args.reuse),
                      "load": os.getloadavg()[0]}  # fmt: skip
            print(f"({args.setting}) {algo} seed {seed}: {result['wall_clock_s']:.0f} s")
            rows[algo].append(result)
    wall = {name: sum(r["wall_clock_s"] for r in runs) / len(runs) for name, runs in rows.items()}
    publish(section(args.setting, timesteps, seeds, rows, wall, FULL["reps"]), args.doc, START, END)


if __name__ == "__main__":
    main()
