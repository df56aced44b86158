"""Lower references: a policy that does nothing and one that acts at random."""

from __future__ import annotations

import numpy as np

from calt_env.task import TaskSpec


class ZeroPolicy:
    """Action 0: in velocity mode the end-effectors hold still; in force mode no force."""

    def reset(self, spec: TaskSpec, n_envs: int, seed: int | None = None) -> None:
        self.shape = (n_envs, spec.n_agents, spec.act_dim)

    def act(self, obs: np.ndarray) -> np.ndarray:
        return np.zeros(obs.shape[:-1] + (3,))


class RandomPolicy:
    """Uniform actions in [-1, 1]^3 from a Generator seeded at reset."""

    def reset(self, spec: TaskSpec, n_envs: int, seed: int | None = None) -> None:
        self.rng = np.random.default_rng(seed)

    def act(self, obs: np.ndarray) -> np.ndarray:
        return self.rng.uniform(-1.0, 1.0, size=obs.shape[:-1] + (3,))
