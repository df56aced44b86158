"""calt_env: cooperative aerial load transport with force control, as a multi-agent env.

>>> import calt_env
>>> env = calt_env.parallel_env("paper-5.1")
>>> obs, infos = env.reset(seed=0)
"""

from __future__ import annotations

from typing import Any

from calt_env import scenarios
from calt_env.config import TransportConfig
from calt_env.envs.parallel import TransportParallelEnv
from calt_env.schedules import VelocitySchedule
from calt_env.task import TaskSpec

__version__ = "0.1.0"
__all__ = [
    "TaskSpec",
    "TransportConfig",
    "TransportParallelEnv",
    "VelocitySchedule",
    "env",
    "parallel_env",
    "scenarios",
]


def parallel_env(
    scenario: str | TransportConfig = "paper-5.1",
    render_mode: str | None = None,
    max_cycles: int | None = None,
    **overrides: Any,
) -> TransportParallelEnv:
    """The PettingZoo ParallelEnv of a scenario; `max_cycles` is PettingZoo's name for
    max_steps; other keywords override TransportConfig fields."""
    if max_cycles is not None:
        overrides["max_steps"] = max_cycles
    return TransportParallelEnv(scenario, render_mode=render_mode, **overrides)


def env(
    scenario: str | TransportConfig = "paper-5.1",
    render_mode: str | None = None,
    max_cycles: int | None = None,
    **overrides: Any,
):
    """The AEC version of parallel_env (pettingzoo.utils.parallel_to_aec)."""
    from pettingzoo.utils import parallel_to_aec

    return parallel_to_aec(parallel_env(scenario, render_mode, max_cycles, **overrides))
