"""The RL table of docs/benchmarks.md is HEAD's: every run stored in benchmarks/models was
trained by HEAD's training code on an env that behaves as HEAD's does.

A change of behaviour (the physics, the reward, an observation, a setting, the trainer) must
retrain the table (`python -m benchmarks.rl --reuse` retrains exactly the runs it touches);
this test fails until it has. A refactor that changes no number keeps the table.
"""

from __future__ import annotations

import functools
import json
from dataclasses import asdict
from pathlib import Path

import pytest

from train.ppo import PPOSettings, as_tuples, env_overrides
from train.protocol import MARL_LEARNERS
from train.provenance import (
    MARL_TRAINING_CODE,
    TRAINING_CODE,
    env_fingerprint,
    training_code_hash,
)
from train.residual import ResidualSettings

MODELS = Path(__file__).resolve().parents[1] / "benchmarks" / "models"
RUNS = sorted(MODELS.glob("*/run.json"))


def test_the_stored_table_has_its_runs():
    assert len(RUNS) >= 80  # 4 settings x 4 SB3 learners x 5 seeds, at least
    docs = (MODELS.parents[1] / "docs" / "benchmarks.md").read_text()
    commits = {json.loads(p.read_text())["provenance"]["commit"][:12] for p in RUNS}
    assert all(commit in docs for commit in commits), commits  # the section names them


@pytest.mark.parametrize("path", RUNS, ids=[p.parent.name for p in RUNS])
def test_every_stored_run_was_trained_by_heads_code_on_heads_env(path):
    run = json.loads(path.read_text())
    origin = run["provenance"]
    marl = run.get("learner") in MARL_LEARNERS
    code = MARL_TRAINING_CODE if marl else TRAINING_CODE
    assert origin["training_code"] == training_code_hash(code), "the training code changed"
    overrides = json.dumps(env_overrides(run["overrides"], run["memory"]), sort_keys=True)
    assert origin["env_fingerprint"] == _fingerprint(run["scenario"], overrides), (
        "the env's behaviour changed"
    )


@functools.cache
def _fingerprint(scenario: str, overrides: str) -> str:
    """HEAD's env fingerprint of a setting (its overrides as JSON), once per setting."""
    return env_fingerprint(scenario, as_tuples(json.loads(overrides)))


@functools.cache
def _planned() -> dict:
    """HEAD's plan of the whole table (benchmarks.rl.plan), by run folder name."""
    from benchmarks.rl import parse_args, plan
    from train.protocol import ALL_LEARNERS

    args = parse_args(["--learners", ",".join(ALL_LEARNERS)])  # every seed, every setting
    return {Path(job.run_dir).name: job for job in plan(args)}


@pytest.mark.parametrize("path", RUNS, ids=[p.parent.name for p in RUNS])
def test_every_stored_run_has_the_settings_heads_table_plans(path):
    # The report's prose on each learner's settings (benchmarks/rl_text.py) is HEAD's: a run
    # trained with other hyperparameters or budget would be described wrongly.
    run = json.loads(path.read_text())
    job = _planned()[path.parent.name]
    planned = job.hyperparameters
    if job.learner not in MARL_LEARNERS:  # the plan names what differs from the defaults
        planned = asdict(PPOSettings.from_dict(planned))
    assert run["hyperparameters"] == planned
    assert run["timesteps"] == job.timesteps
    residual = job.residual and asdict(ResidualSettings.from_dict(job.residual))
    assert run["residual"] == residual
