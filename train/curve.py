"""The learning curve of an SB3 run, and which of its evaluated models the run keeps.

Every `eval_freq` agent-steps (and once at the end) the model's deterministic policy is
scored on the validation episodes (train.protocol.VALIDATION_SEED, never the test ones);
each row goes to eval.csv and TensorBoard. The run then keeps one model (SELECTIONS):

* "last": the model at the end of the budget.
* "best": the evaluated model with the highest mean validation return, saved with the
  observation statistics it was evaluated with (the earliest one on a tie). The model that
  learning reached last is what a budget buys only when training never drifts; on this task
  it does (docs/benchmarks.md: seeds whose validation return peaked mid-budget and fell by
  the end), and choosing on validation episodes is what a user without the test episodes
  can do. It is SB3's `EvalCallback(best_model_save_path=...)` rule, on our metrics.
"""

from __future__ import annotations

import csv
import math
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

SELECTIONS = ("last", "best")


def policy_of(model, normalizer, residual=None):
    """The calt_env Policy of an SB3 model: ModelPolicy, or ResidualPolicy on the adaptive law
    when residual (train.residual.ResidualSettings) is given."""
    if residual is not None:
        from train.residual import ResidualPolicy

        return ResidualPolicy(model, normalizer, residual)
    from train.policies import ModelPolicy

    return ModelPolicy(model, normalizer)


def evaluate_policy(policy, scenario: str, overrides: dict, episodes: int, seed: int):
    """Mean calt_env.evaluation metrics of a calt_env Policy on the `seed` episodes: the
    learning curves' evaluation, shared by train.ppo and the RLlib runs."""
    from calt_env.evaluation import metrics, rollout, summarize

    record = rollout(policy, scenario, seed=seed, n_envs=episodes, **overrides)
    return summarize(metrics(record))


def evaluate_model(
    model, normalizer, scenario: str, overrides: dict, episodes: int, seed: int, residual=None
):
    """calt_env.evaluation metrics of the model's deterministic policy on seeded episodes;
    residual: the run's train.residual.ResidualSettings (the model acts as a residual)."""
    return evaluate_policy(
        policy_of(model, normalizer, residual), scenario, overrides, episodes, seed
    )


def append_csv(path: Path, row: dict[str, Any]) -> None:
    """Append `row` to the CSV file at `path`, writing its header first if the file is new."""
    new = not path.exists()
    with path.open("a", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(row))
        if new:
            writer.writeheader()
        writer.writerow(row)


@dataclass
class Selection:
    """Which evaluated model a run keeps (`rule`, one of SELECTIONS) and where it was: the
    agent-steps at which it was evaluated and its mean validation return (per agent and
    episode). `folder` receives the best model so far (model.zip, vecnormalize.pkl)."""

    rule: str
    folder: Path
    timesteps: int = -1
    validation_return: float = -math.inf

    def __post_init__(self) -> None:
        if self.rule not in SELECTIONS:
            raise ValueError(f"select: must be one of {SELECTIONS}, got {self.rule!r}")

    def offer(self, model, normalizer, timesteps: int, validation_return: float) -> None:
        """Keep this evaluated model if the rule is "best" and its return beats the kept one
        (a NaN return never does). The saved pair is exactly what was evaluated: SB3 changes
        neither the weights nor the statistics between the evaluation and this call."""
        if self.rule != "best" or not validation_return > self.validation_return:
            return
        self.folder.mkdir(parents=True, exist_ok=True)
        model.save(self.folder / "model.zip")
        normalizer.save(str(self.folder / "vecnormalize.pkl"))
        self.timesteps, self.validation_return = int(timesteps), float(validation_return)

    def as_dict(self, final_timesteps: int) -> dict[str, Any]:
        """What run.json records of the choice."""
        if self.rule == "last":
            return {"rule": "last", "timesteps": int(final_timesteps)}
        return {
            "rule": "best",
            "timesteps": self.timesteps,
            "validation_return": self.validation_return,
        }


def make_eval_callback(
    scenario, overrides, eval_freq, episodes, csv_path: Path, seed: int, total: int, log,
    on_eval=None, residual=None, selection: Selection | None = None,
):  # fmt: skip
    """An SB3 callback that logs calt_env.evaluation metrics to TensorBoard and eval.csv,
    evaluating every eval_freq agent-steps on the episodes of `seed`, offers each evaluated
    model to `selection`, and prints a progress line through `log` (None: silent).
    on_eval(timesteps, summary) returning False stops training (a tuner's pruning)."""
    from stable_baselines3.common.callbacks import BaseCallback

    class EvalMetrics(BaseCallback):
        def __init__(self) -> None:
            super().__init__()
            self.next_eval = 0
            self.last_eval = -1
            self.start = time.perf_counter()

        def _on_step(self) -> bool:
            if self.num_timesteps >= self.next_eval:
                self.next_eval += eval_freq
                return self.evaluate()
            return True

        def _on_training_end(self) -> None:
            if self.last_eval != self.num_timesteps:
                self.evaluate()

        def evaluate(self) -> bool:
            self.last_eval = self.num_timesteps
            normalizer = self.model.get_vec_normalize_env()
            summary = evaluate_model(
                self.model, normalizer, scenario, overrides, episodes, seed, residual
            )
            if selection is not None:
                selection.offer(self.model, normalizer, self.num_timesteps, summary["return"])
            for key, value in summary.items():
                self.logger.record(f"eval/{key}", value)
            wall = time.perf_counter() - self.start
            row = {"timesteps": self.num_timesteps, "wall_clock_s": round(wall, 2), **summary}
            append_csv(csv_path, row)
            if log is not None:
                log(
                    f"{self.num_timesteps:>10,}/{total:,} agent-steps  eval return "
                    f"{summary['return']:9.2f}  success {summary['success']:4.0%}  "
                    f"{self.num_timesteps / max(wall, 1e-9):,.0f} steps/s"
                )
            return on_eval is None or on_eval(self.num_timesteps, summary) is not False

    return EvalMetrics()
