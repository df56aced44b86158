"""Trained SB3 models as calt_env Policies, so they run in the same seeded rollouts as the
scripted baselines (calt_env.evaluation.rollout)."""

from __future__ import annotations

import numpy as np
from stable_baselines3.common.vec_env import VecNormalize

from calt_env.task import TaskSpec


class ModelPolicy:
    """A shared per-agent SB3 model (PPO or RecurrentPPO) acting for all B x N agents.

    `normalizer` is the VecNormalize the model was trained behind (its observation
    statistics, frozen), or None. Deterministic actions.
    """

    def __init__(self, model, normalizer: VecNormalize | None = None) -> None:
        self.model, self.normalizer = model, normalizer
        self.recurrent = hasattr(model.policy, "lstm_actor")
        self.spec: TaskSpec | None = None

    def reset(self, spec: TaskSpec, n_envs: int, seed: int | None = None) -> None:
        self.spec, self.n_envs = spec, n_envs
        self._state = None
        self._starts = np.ones(n_envs * spec.n_agents, dtype=bool)

    def reset_envs(self, mask: np.ndarray) -> None:
        self._starts |= np.repeat(np.asarray(mask, dtype=bool), self.spec.n_agents)

    def act(self, obs: np.ndarray) -> np.ndarray:
        flat = obs.reshape(-1, obs.shape[-1])
        if self.normalizer is not None:
            flat = self.normalizer.normalize_obs(flat)
        if self.recurrent:
            action, self._state = self.model.predict(
                flat, state=self._state, episode_start=self._starts, deterministic=True
            )
            self._starts = np.zeros_like(self._starts)
        else:
            action, _ = self.model.predict(flat, deterministic=True)
        return np.asarray(action, dtype=float).reshape(obs.shape[0], obs.shape[1], 3)
