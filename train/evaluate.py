"""Evaluate a trained run and the baselines on the same seeded episodes.

    python -m train.evaluate runs/paper-5.1 [--episodes 100] [--seed 10000] [--json out.json]

Rows: the trained model, AdaptiveController, KnownMassController (the oracle, given each
episode's true mass) and ZeroPolicy. Every row sees identical initial conditions, masses
and sensor noise (calt_env.evaluation.rollout with one seed).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from calt_env.baselines import AdaptiveController, KnownMassController, ZeroPolicy
from calt_env.cli import CliParser, existing_dir, run_cli
from calt_env.evaluation import episode_masses, metrics, rollout, summarize
from train.ppo import EVAL_SEED, as_tuples, env_overrides, load_policy

COLUMNS = (
    ("payload_velocity_rmse", "velocity RMSE (m/s)", "{:.4f}"),
    ("squeeze_force_rmse", "squeeze RMSE (N)", "{:.3f}"),
    ("velocity_settling_time", "settling (s)", "{:.2f}"),
    ("settled_fraction", "settled", "{:.0%}"),
    ("success", "success", "{:.0%}"),
    ("return", "return", "{:.1f}"),
)


def true_masses(scenario: str, overrides: dict[str, Any], seed: int, episodes: int):
    """The payload masses (B,) kg that rollout(seed=seed, n_envs=episodes) will draw."""
    return episode_masses(scenario, seed, episodes, **overrides)


def baseline_policies(scenario: str, overrides: dict[str, Any], seed: int, episodes: int):
    """name -> policy for the scripted references."""
    return {
        "AdaptiveController": AdaptiveController(),
        "KnownMassController": KnownMassController(
            true_masses(scenario, overrides, seed, episodes)
        ),
        "zero": ZeroPolicy(),
    }


def evaluate_policies(policies: dict, scenario: str, overrides: dict, seed: int, episodes: int):
    """name -> summarize(metrics(...)) over the same seeded episodes."""
    return {
        name: summarize(metrics(rollout(policy, scenario, seed=seed, n_envs=episodes, **overrides)))
        for name, policy in policies.items()
    }


def format_rows(results: dict[str, dict[str, float]]) -> str:
    head = "| policy | " + " | ".join(title for _, title, _ in COLUMNS) + " |"
    lines = [head, "|" + " --- |" * (len(COLUMNS) + 1)]
    for name, summary in results.items():
        cells = [fmt.format(summary[key]) for key, _, fmt in COLUMNS]
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def evaluate_run(run_dir: Path, episodes: int = 100, seed: int = EVAL_SEED):
    """Results of the run's model and of the baselines, on the run's scenario. The run is
    train.ppo's, or train.rllib's (its run.json has "algo")."""
    run = json.loads((Path(run_dir) / "run.json").read_text())
    if "algo" in run:  # train.rllib: the overrides already hold any memory option
        from train.rllib import load_rllib_policy

        policy, label = load_rllib_policy(run_dir), f"RLlib {run['algo'].upper()}"
        model_kw = base_kw = as_tuples(run["overrides"])
    else:
        policy = load_policy(run_dir)
        run, label = policy.run, f"PPO ({run['memory']})"
        model_kw = env_overrides(as_tuples(run["overrides"]), run["memory"])
        base_kw = env_overrides(as_tuples(run["overrides"]), "none")
    results = evaluate_policies({label: policy}, run["scenario"], model_kw, seed, episodes)
    results.update(
        evaluate_policies(
            baseline_policies(run["scenario"], base_kw, seed, episodes),
            run["scenario"],
            base_kw,
            seed,
            episodes,
        )
    )
    return results, run


def main(argv: list[str] | None = None) -> int:
    parser = CliParser(prog="python -m train.evaluate", description=__doc__)
    parser.add_argument("run", type=Path, help="a train.ppo run folder")
    parser.add_argument("--episodes", type=int, default=100, help="held-out episodes")
    parser.add_argument("--seed", type=int, default=EVAL_SEED, help="their seed")
    parser.add_argument("--json", type=Path, default=None, help="also write the results here")
    args = parser.parse_args(argv)

    def work() -> None:
        existing_dir(args.run, "run", holding="run.json")
        results, run = evaluate_run(args.run, args.episodes, args.seed)
        print(f"{run['scenario']} {run['overrides']}: {args.episodes} episodes, seed {args.seed}")
        print(format_rows(results))
        if args.json:
            args.json.write_text(json.dumps(results, indent=2))

    return run_cli(work, "python -m train.evaluate")


if __name__ == "__main__":
    raise SystemExit(main())
