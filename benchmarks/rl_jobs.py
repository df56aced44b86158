"""One job of the RL benchmark: train a run (or take a stored one) and score its kept policy
on the held-out test episodes, at the training horizon and at LONG_HORIZON times it.

benchmarks/rl.py plans the jobs and runs them on worker processes (run_job is what a worker
calls); benchmarks/rl_store.py decides which stored run may stand for one trained now.
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

from benchmarks.rl_store import reusable
from train.protocol import MARL_LEARNERS, MEMORY_OF, SETTINGS, TEST_SEED, Setting

# Per-episode metrics kept for every policy (calt_env.evaluation.metrics), and the mass.
KEPT = (
    "return",
    "first_second_return",
    "steady_state_cost_rate",
    "success",
    "steady_state_velocity_error",
    "velocity_settling_time",
    "final_mass_error",
)
LONG_HORIZON = 2.0  # the second evaluation's horizon, in training horizons


@dataclass(frozen=True)
class Job:
    """One training run and its held-out evaluation.

    hyperparameters: train.ppo.PPOSettings fields; residual: train.residual.ResidualSettings
    fields for the residual learner, else None.
    """

    setting: str
    learner: str
    seed: int
    timesteps: int
    run_dir: str
    hyperparameters: dict
    residual: dict | None
    eval_freq: int
    eval_episodes: int
    test_episodes: int
    reuse: bool
    select: str = "best"


def horizon(setting: Setting) -> float:
    """The setting's training horizon, s."""
    from calt_env import scenarios

    config = scenarios.make(setting.scenario, **setting.overrides)
    return config.max_steps * config.dt


def run_job(job: Job) -> dict[str, Any]:
    """Train one run (or, with --reuse, take a finished run that `reusable` accepts) and score
    its kept policy (job.select) on the held-out episodes at the training horizon and at
    LONG_HORIZON times it. Runs in a worker process with one torch and one numba thread."""
    import numba
    import torch

    torch.set_num_threads(1)
    numba.set_num_threads(1)
    run_dir = Path(job.run_dir)
    result_path = run_dir / "result.json"
    setting = SETTINGS[job.setting]
    stored = None
    if job.reuse and result_path.exists():
        stored = json.loads(result_path.read_text())
        if not reusable(stored, job, setting):
            stored = None
    start = time.perf_counter()
    if stored is None:
        result_path.unlink(missing_ok=True)  # an interrupted retrain must not look finished
        policy = train_job(job, setting)
        wall = round(time.perf_counter() - start, 1)
    else:
        policy = load_run(job)
        wall = stored["wall_clock_s"]  # the training run's own time
    result = {
        "job": asdict(job),
        "run": policy.run,
        "wall_clock_s": wall,
        "episodes": score_policy(policy, setting, job.test_episodes, policy.env_overrides),
        "long_episodes": score_policy(
            policy, setting, job.test_episodes, policy.env_overrides, LONG_HORIZON
        ),
    }
    result_path.write_text(json.dumps(result))
    return {**result, "reused": stored is not None}


def score_policy(
    policy, setting: Setting, episodes: int, overrides: dict, horizons: float = 1.0,
    seed: int = TEST_SEED,
) -> dict[str, list]:  # fmt: skip
    """Per-episode KEPT metrics and payload masses of `policy` on the `seed` episodes (the
    held-out test episodes by default), at `horizons` times the setting's horizon (None for a
    non-finite value)."""
    from calt_env.evaluation import metrics, rollout

    record = rollout(
        policy, setting.scenario, seed=seed, n_envs=episodes,
        duration=horizons * horizon(setting), **overrides,
    )  # fmt: skip
    m = metrics(record)
    out = {k: [_finite_or_none(v) for v in m[k]] for k in KEPT}
    out["payload_mass"] = [float(v) for v in record.payload_mass]
    return out


def load_run(job: Job):
    """The kept policy of the job's run folder (train.ppo's or, for a BenchMARL learner,
    train.marl's load_policy)."""
    if job.learner in MARL_LEARNERS:
        from train.marl import load_policy
    else:
        from train.ppo import load_policy
    return load_policy(job.run_dir)


def train_job(job: Job, setting: Setting):
    """Train one run (train.ppo, or train.marl for a BenchMARL learner); the policy it keeps
    (job.select)."""
    if job.learner in MARL_LEARNERS:
        from train.marl import train as train_marl

        train_marl(
            job.setting, job.learner, job.timesteps, job.seed, job.run_dir,
            job.hyperparameters, eval_freq=job.eval_freq, eval_episodes=job.eval_episodes,
            select=job.select,
        )  # fmt: skip
        return load_run(job)
    from train.ppo import train

    train(
        setting.scenario,
        job.timesteps,
        job.seed,
        job.run_dir,
        MEMORY_OF[job.learner],
        setting.overrides,
        job.hyperparameters,
        eval_freq=job.eval_freq,
        eval_episodes=job.eval_episodes,
        progress_bar=False,
        residual=job.residual,
        select=job.select,
    )
    return load_run(job)


def _finite_or_none(value: float) -> float | None:
    return float(value) if math.isfinite(value) else None
