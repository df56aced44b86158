"""The policy protocol shared by scripted controllers and learned agents, and adapters.

A policy sees exactly what an RL agent sees, the observation, plus the public TaskSpec.
It maps a batch of observations (B, N, obs_dim) to normalized actions (B, N, 3) in [-1, 1].
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import numpy as np

from calt_env.task import TaskSpec


@runtime_checkable
class Policy(Protocol):
    """reset() at the start of each batch of episodes; act() once per control step."""

    def reset(self, spec: TaskSpec, n_envs: int, seed: int | None = None) -> None: ...

    def act(self, obs: np.ndarray) -> np.ndarray: ...


def act_on_dict(policy: Policy, observations: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """Drive a batched policy from a PettingZoo dict of observations (one environment)."""
    agents = list(observations)
    obs = np.stack([observations[a] for a in agents])[None]  # (1, N, obs_dim)
    action = policy.act(obs)[0].astype(np.float32)
    return {a: action[i] for i, a in enumerate(agents)}


class ProportionalPolicy:
    """Force feedback with a fixed force setpoint: the kinematic law (54), or (11) in force mode.

    Velocity mode: x_i' = v_d + gain (f_i^d - f_i); force mode: F_i = -gain (x_i' - v_d) + f_i^d.
    f_i^d = (squeeze setpoint, z_force); with z_force = M_c g / N this is the known-mass law,
    which needs the true mass; it is a reference, not an adaptive controller.
    gain: m/(s N) in velocity mode, N s/m in force mode.
    """

    def __init__(self, z_force: float | np.ndarray, gain: float = 0.1) -> None:
        self.z_force = z_force
        self.gain = gain
        self.spec: TaskSpec | None = None

    def reset(self, spec: TaskSpec, n_envs: int, seed: int | None = None) -> None:
        self.spec = spec

    def act(self, obs: np.ndarray) -> np.ndarray:
        if self.spec is None:
            raise RuntimeError("ProportionalPolicy.act() before reset(spec, ...)")
        layout = self.spec.obs_layout
        velocity = obs[..., layout["velocity"]].astype(float)
        force = obs[..., layout["contact_force"]].astype(float)
        v_d = obs[..., layout["desired_velocity"]].astype(float)
        setpoint = np.empty_like(force)
        setpoint[..., :2] = obs[..., layout["squeeze_setpoint"]]
        setpoint[..., 2] = self.z_force
        if self.spec.action_mode == "velocity":
            command = v_d + self.gain * (setpoint - force)  # (54)
        else:
            command = -self.gain * (velocity - v_d) + setpoint  # (11)
        return np.clip(command / self.spec.action_scale, -1.0, 1.0)
