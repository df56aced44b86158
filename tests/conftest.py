"""Shared test setup: a headless matplotlib backend and the scenario cases under test."""

from __future__ import annotations

import os

os.environ.setdefault("MPLBACKEND", "Agg")  # before anything imports matplotlib

import pytest  # noqa: E402

# (scenario, overrides) pairs that the API and property tests run on.
CASES = [
    ("paper-5.1", {}),
    ("ring", {"n_agents": 4}),
    ("randomized", {}),
    ("paper-5.1", {"action_mode": "force"}),
    ("randomized", {"action_mode": "force"}),
]
CASE_IDS = ["-".join([name] + [f"{k}={v}" for k, v in kw.items()]) for name, kw in CASES]


@pytest.fixture(params=CASES, ids=CASE_IDS)
def case(request) -> tuple[str, dict]:
    """One (scenario, overrides) pair; tests build their env with calt_env.parallel_env."""
    name, overrides = request.param
    return name, dict(overrides)
