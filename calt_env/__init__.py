"""calt_env: cooperative aerial load transport with force control, as a multi-agent env.

>>> import calt_env
>>> env = calt_env.parallel_env("paper-5.1")
>>> obs, infos = env.reset(seed=0)
"""

from __future__ import annotations

import dataclasses
from typing import Any

from calt_env import scenarios
from calt_env.config import TransportConfig
from calt_env.envs.parallel import TransportParallelEnv
from calt_env.registration import GYM_IDS, register
from calt_env.registration import PAPER_5_1_STEPS as PAPER_5_1_STEPS  # the ids' horizon
from calt_env.schedules import VelocitySchedule
from calt_env.task import REASONS, TaskSpec

__version__ = "0.1.0"
__all__ = [
    "GYM_IDS",
    "REASONS",
    "TaskSpec",
    "TransportConfig",
    "TransportParallelEnv",
    "VelocitySchedule",
    "env",
    "make_gym",
    "make_gym_vec",
    "make_vec_env",
    "parallel_env",
    "scenarios",
    "torchrl_env",
]

register()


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


def make_gym(env_id: str, scenario: str | TransportConfig = "paper-5.1", **kwargs: Any):
    """gymnasium.make(env_id, ...) with max_episode_steps set to the scenario's max_steps.

    The ids declare paper-5.1's 200 steps; this keeps another scenario's own horizon.
    Other keywords go to gymnasium.make and to the env (TransportConfig overrides).
    """
    import gymnasium

    kwargs.setdefault("max_episode_steps", _horizon(scenario, kwargs))
    return gymnasium.make(env_id, scenario=scenario, **kwargs)


def make_gym_vec(
    env_id: str, num_envs: int, scenario: str | TransportConfig = "paper-5.1", **kwargs: Any
):
    """gymnasium.make_vec over the batched simulation, with the scenario's own horizon."""
    import gymnasium

    kwargs.setdefault("max_episode_steps", _horizon(scenario, kwargs))
    return gymnasium.make_vec(env_id, num_envs=num_envs, scenario=scenario, **kwargs)


def make_vec_env(
    scenario: str | TransportConfig = "paper-5.1",
    n_envs: int = 1,
    seed: int | None = None,
    **overrides: Any,
):
    """An SB3 VecEnv of B = n_envs environments x N agents, one entry per agent (shared
    policy, decentralized execution), over the batched simulation. Needs stable-baselines3
    (`pip install "calt-env[train]"`); without it, MissingExtraError says so."""
    from calt_env.extras import require

    require("train", "calt_env.make_vec_env")
    from calt_env.envs.vec import TransportVecEnv

    return TransportVecEnv(scenario, n_envs=n_envs, seed=seed, **overrides)


def torchrl_env(scenario: str | TransportConfig = "paper-5.1", num_envs: int = 1, **kwargs: Any):
    """A batched TorchRL env of B = num_envs environments, one group "agents" of N agents
    (calt_env.torchrl.TransportTorchEnv; its keywords, e.g. seed, return_state, infos, and
    TransportConfig overrides). Needs torchrl (`pip install "calt-env[torchrl]"`); without
    it, MissingExtraError says so."""
    from calt_env.extras import require

    require("torchrl", "calt_env.torchrl_env")
    from calt_env.torchrl import TransportTorchEnv

    return TransportTorchEnv(scenario, num_envs=num_envs, **kwargs)


def _horizon(scenario: str | TransportConfig, kwargs: dict[str, Any]) -> int:
    fields = {f.name for f in dataclasses.fields(TransportConfig)}
    overrides = {k: v for k, v in kwargs.items() if k in fields}
    return scenarios.make(scenario, **overrides).max_steps
