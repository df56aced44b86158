"""SB3 VecNormalize's preprocessing for a TorchRL group, with statistics shared by its agents.

SB3's PPO in the RL table trains behind `VecNormalize(norm_obs=True, norm_reward=True)`
over a VecEnv whose environments are the agents (calt_env.envs.vec), so its running
statistics are pooled over environments *and* agents. `SharedNormalization` does the same
for a batched TorchRL env with one group (calt_env.torchrl; BenchMARL's learners):

* observations ("agents", "observation") (B, N, D) become (o - mean) / sqrt(var + eps),
  clipped to [-clip, clip], with one running (D,) mean and variance over every environment
  and agent. Per-agent statistics (TorchRL's VecNorm over batch dims, RLlib's
  `MeanStdFilter(multi_agent=True)`) would map each agent's constant squeeze setpoint to 0,
  and a shared policy could no longer tell the agents apart (docs/training.md);
* the env's "state" (B, S), which a centralized critic reads (MAPPO's), likewise over the
  environments;
* rewards ("agents", "reward") (B, N, 1) are divided by sqrt(var + eps) of a running
  discounted return G <- gamma G + r, kept per (environment, agent) and zeroed when an
  episode ends, with one variance over all of them (VecNormalize's reward scaling: the
  critic sees returns of order 1 whatever the setting's cost scale).

The statistics update only while `updating` is True; `snapshot()` gives a frozen copy
(numpy) that `normalize_observation` applies outside TorchRL (train.marl's policy adapter),
the way SB3 evaluates with `VecNormalize(training=False)`.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch
from tensordict import TensorDictBase
from torchrl.data import Bounded
from torchrl.envs.transforms import Transform

GROUP = "agents"
OBSERVATION = (GROUP, "observation")
REWARD = (GROUP, "reward")
DONE = (GROUP, "done")
STATE = "state"
EPSILON = 1e-8  # VecNormalize's
INITIAL_COUNT = 1e-4  # RunningMeanStd's: the first batch sets the statistics


def normalize_observation(obs: np.ndarray, stats: dict[str, Any]) -> np.ndarray:
    """obs (..., D) normalized with a `SharedNormalization.snapshot()`, float32."""
    scaled = (np.asarray(obs, np.float64) - stats["mean"]) / np.sqrt(stats["var"] + EPSILON)
    return np.clip(scaled, -stats["clip"], stats["clip"]).astype(np.float32)


class RunningMoments(torch.nn.Module):
    """A running mean and variance of rows of shape `shape`, float64 (SB3's RunningMeanStd:
    the batches merged by Chan et al.'s formula; a count of 1e-4 at first, so that the
    first batch sets them)."""

    def __init__(self, shape: tuple[int, ...]) -> None:
        super().__init__()
        self.register_buffer("mean", torch.zeros(shape, dtype=torch.float64))
        self.register_buffer("var", torch.ones(shape, dtype=torch.float64))
        self.register_buffer("count", torch.tensor(INITIAL_COUNT, dtype=torch.float64))

    def update(self, rows: torch.Tensor) -> None:
        """Merge rows (n, *shape) into the moments."""
        n = rows.shape[0]
        if n == 0:
            return
        rows = rows.to(torch.float64)
        batch_mean, batch_var = rows.mean(0), rows.var(0, unbiased=False)
        total = self.count + n
        delta = batch_mean - self.mean
        self.var = (self.var * self.count + batch_var * n
                    + delta**2 * (self.count * n / total)) / total  # fmt: skip
        self.mean = self.mean + delta * (n / total)
        self.count = total

    def standardize(self, x: torch.Tensor, clip: float) -> torch.Tensor:
        """(x - mean) / sqrt(var + eps), clipped to [-clip, clip], in x's dtype."""
        scaled = (x.to(torch.float64) - self.mean) / torch.sqrt(self.var + EPSILON)
        return scaled.clamp(-clip, clip).to(x.dtype)


class SharedNormalization(Transform):
    """Observation (and state) standardization and reward scaling, with statistics pooled
    over the environments and agents of the group (module docstring).

    obs_dim: D of ("agents", "observation"); state_dim: S of the env's "state" (B, S),
    standardized over the environments for a centralized critic (None: no state); gamma:
    the discount of the running return the rewards are scaled by (the learner's); clip: the
    bound of a standardized value (VecNormalize's clip_obs, 10); rewards: False leaves the
    rewards as they are (VecNormalize's norm_reward=False)."""

    def __init__(
        self, obs_dim: int, gamma: float, state_dim: int | None = None, clip: float = 10.0,
        rewards: bool = True,
    ) -> None:  # fmt: skip
        if not (0.0 < gamma <= 1.0):
            raise ValueError(f"gamma: must lie in (0, 1], got {gamma!r}")
        if not (clip > 0.0 and np.isfinite(clip)):
            raise ValueError(f"clip: must be finite and > 0, got {clip!r}")
        keys = [OBSERVATION, REWARD] + ([STATE] if state_dim else [])
        super().__init__(in_keys=keys, out_keys=keys)
        self.gamma, self.clip, self.updating = float(gamma), float(clip), True
        self.rewards = bool(rewards)
        self.obs = RunningMoments((obs_dim,))
        self.state = RunningMoments((state_dim,)) if state_dim else None
        self.ret = RunningMoments(())
        self.returns: torch.Tensor | None = None  # (B, N) float64, the running G

    def snapshot(self) -> dict[str, Any]:
        """The observation statistics as numpy copies: {"mean", "var" (D,), "clip"}."""
        return {"mean": self.obs.mean.numpy().copy(), "var": self.obs.var.numpy().copy(),
                "clip": self.clip}  # fmt: skip

    def _standardize(self, td: TensorDictBase, rows: torch.Tensor | None = None) -> None:
        """td's observation (B, N, D) and state (B, S) standardized in place, the moments
        first updated with the environments `rows` (bool (B,); None: all) while updating."""
        obs = td.get(OBSERVATION)
        if self.updating:
            fresh = obs if rows is None else obs[rows]
            self.obs.update(fresh.reshape(-1, obs.shape[-1]))
        td.set(OBSERVATION, self.obs.standardize(obs, self.clip))
        state = None if self.state is None else td.get(STATE, None)
        if state is not None:
            if self.updating:
                self.state.update(state if rows is None else state[rows])
            td.set(STATE, self.state.standardize(state, self.clip))

    def _scale_reward(self, reward: torch.Tensor, done: torch.Tensor | None) -> torch.Tensor:
        """reward (B, N, 1) divided by the running return's standard deviation; the returns
        of ended episodes restart at 0."""
        r = reward.squeeze(-1).to(torch.float64)
        if self.returns is None or self.returns.shape != r.shape:
            self.returns = torch.zeros_like(r)
        if self.updating:
            self.returns = self.returns * self.gamma + r
            self.ret.update(self.returns.reshape(-1))
        if done is not None:
            self.returns = torch.where(done.reshape(r.shape), 0.0, self.returns)
        return (reward.to(torch.float64) / torch.sqrt(self.ret.var + EPSILON)).to(reward.dtype)

    # --- TorchRL's hooks ----------------------------------------------------------------
    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase):
        reset = None if tensordict is None else tensordict.get("_reset", None)
        n_envs = tensordict_reset.get(OBSERVATION).shape[0]
        rows = None if reset is None else reset.reshape(n_envs, -1).any(-1)
        self._standardize(tensordict_reset, rows)
        return tensordict_reset

    def _step(self, tensordict: TensorDictBase, next_tensordict: TensorDictBase):
        self._standardize(next_tensordict)
        reward = next_tensordict.get(REWARD, None) if self.rewards else None
        if reward is not None:
            done = next_tensordict.get(DONE, None)
            next_tensordict.set(REWARD, self._scale_reward(reward, done))
        return next_tensordict

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        """Outside an env (a stored batch): observation and state standardized, nothing
        updated."""
        updating, self.updating = self.updating, False
        try:
            self._standardize(tensordict)
        finally:
            self.updating = updating
        return tensordict

    def transform_observation_spec(self, observation_spec):
        keys = [OBSERVATION] + ([STATE] if self.state is not None else [])
        for key in keys:
            spec = observation_spec[key]
            observation_spec[key] = Bounded(
                -self.clip, self.clip, spec.shape, dtype=spec.dtype, device=spec.device
            )
        return observation_spec
