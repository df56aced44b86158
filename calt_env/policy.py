"""The policy protocol shared by scripted controllers and learned agents, and its adapters.

A policy sees exactly what an RL agent sees, the observation, plus the public TaskSpec. It
maps a batch of observations (B, N, obs_dim) to normalized actions (B, N, 3) in [-1, 1].
Adapters let one policy object drive the PettingZoo dict API (`DictPolicy`), SB3's
`evaluate_policy` (`SB3Predictor`), and batched arrays (the policy itself).
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import numpy as np

from calt_env.checks import integer
from calt_env.task import TaskSpec


@runtime_checkable
class Policy(Protocol):
    """reset() before a batch of episodes; act() once per control step.

    A stateful policy (one with estimates) also offers `reset_envs(mask)`, which restarts the
    environments where mask (B,) is True, for batches whose episodes end at different times.
    """

    def reset(self, spec: TaskSpec, n_envs: int, seed: int | None = None) -> None: ...

    def act(self, obs: np.ndarray) -> np.ndarray: ...


def force_feedback_action(
    obs: np.ndarray, spec: TaskSpec, z_setpoint: np.ndarray | float, gain: np.ndarray | float
) -> np.ndarray:
    """The force-feedback law of the paper for a force setpoint f^d = (f_x^d, f_y^d, z_setpoint).

    Velocity mode, (54): x_i' = v_d + K_i (f_i^d - f_i), gain K_i in m/(s N).
    Force mode, (11) / (14): F_i = -Gamma_i (x_i' - v_d) + f_i^d, gain Gamma_i in N s/m.
    obs (B, N, obs_dim); z_setpoint and gain broadcast to (B, N). Returns the normalized
    action (B, N, 3), clipped to [-1, 1].
    """
    layout = spec.obs_layout
    velocity = obs[..., layout["velocity"]].astype(float)
    force = obs[..., layout["contact_force"]].astype(float)
    v_d = obs[..., layout["desired_velocity"]].astype(float)
    setpoint = np.empty_like(force)
    setpoint[..., :2] = obs[..., layout["squeeze_setpoint"]]
    setpoint[..., 2] = z_setpoint
    gain = np.asarray(gain, dtype=float)[..., None] if np.ndim(gain) else float(gain)
    if spec.action_mode == "velocity":
        command = v_d + gain * (setpoint - force)  # (54)
    else:
        command = -gain * (velocity - v_d) + setpoint  # (11), (14)
    return np.clip(command / spec.action_scale, -1.0, 1.0)


class DictPolicy:
    """Drive a batched policy from a PettingZoo ParallelEnv's dicts (one environment).

    driver = DictPolicy(policy, env.task_spec)
    obs, infos = env.reset(seed=0); driver.reset(seed=0)
    actions = driver(obs)
    """

    def __init__(self, policy: Policy, spec: TaskSpec) -> None:
        self.policy, self.spec = policy, spec

    def reset(self, seed: int | None = None) -> None:
        self.policy.reset(self.spec, n_envs=1, seed=seed)

    def __call__(self, observations: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        agents = list(observations)
        obs = np.stack([observations[a] for a in agents])[None]  # (1, N, obs_dim)
        action = self.policy.act(obs)[0].astype(np.float32)
        return {a: action[i] for i, a in enumerate(agents)}


class SB3Predictor:
    """An object with SB3's `predict()`, for `evaluate_policy` on a per-agent VecEnv.

    The VecEnv is expected to hold B x N entries, environment-major (entry b * N + i is agent
    i of environment b), as `calt_env.make_vec_env` lays them out. `episode_start` (B x N,)
    restarts the estimates of a stateful policy in the environments that just reset.
    n_envs is B, the number of environments (`venv.num_envs // n_agents`), not of entries.
    """

    def __init__(self, policy: Policy, spec: TaskSpec, n_envs: int, seed: int | None = None):
        n_envs = integer("n_envs", n_envs, minimum=1)
        self.policy, self.spec, self.n_envs = policy, spec, n_envs
        policy.reset(spec, n_envs=n_envs, seed=seed)

    def predict(
        self,
        observation: np.ndarray,
        state: tuple | None = None,
        episode_start: np.ndarray | None = None,
        deterministic: bool = True,
    ) -> tuple[np.ndarray, tuple | None]:
        N = self.spec.n_agents
        observation = np.asarray(observation)
        entries = self.n_envs * N
        if observation.ndim != 2 or observation.shape[0] != entries:
            hint = ""
            if observation.ndim == 2 and observation.shape[0] == self.n_envs:
                hint = (
                    f"; n_envs counts environments, not entries: pass "
                    f"n_envs=venv.num_envs // {N} = {observation.shape[0] // N}"
                )
            raise ValueError(
                f"n_envs: SB3Predictor(n_envs={self.n_envs}) expects observations of shape "
                f"({entries}, obs_dim) (n_envs x {N} agents), got {observation.shape}{hint}"
            )
        obs = observation.reshape(self.n_envs, N, -1)
        if episode_start is not None and hasattr(self.policy, "reset_envs"):
            starts = np.asarray(episode_start, dtype=bool).reshape(self.n_envs, N).any(axis=1)
            if starts.any():
                self.policy.reset_envs(starts)
        action = self.policy.act(obs).reshape(self.n_envs * N, -1).astype(np.float32)
        return action, state
