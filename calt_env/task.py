"""The transport task over a batched simulation: observations, rewards, episode end.

Everything here is batched over (B, N) and independent of any RL API. `TaskSpec` is the
public description of the task that a controller may read; nothing in it is privileged.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from calt_env.config import TransportConfig
from calt_env.sim import TransportSim

# Termination reasons, as codes (B,) and their names; 0 means the episode goes on.
REASONS = (
    None,
    "deformation_limit",  # the payload is torn loose
    "quadrotor_collision",  # two quadrotors closer than min_separation
    "roll_limit",
    "non_finite",
    "max_steps",  # truncation
)
DEFORMATION, COLLISION, ROLL, NON_FINITE, MAX_STEPS = 1, 2, 3, 4, 5
REWARD_FLOOR = -1e6  # rewards are clipped here; only a non-finite state can reach it
# Observation bound, in SI units, for every field: far beyond any state an episode survives
# (a force of 1e6 N, a speed of 1e6 m/s); observations saturate there, like a sensor's range.
OBS_LIMIT = 1e6


def observation_space(dim: int):
    """The Box of a `dim`-long observation vector: float32 in [-OBS_LIMIT, OBS_LIMIT]."""
    from gymnasium import spaces

    return spaces.Box(-OBS_LIMIT, OBS_LIMIT, (dim,), np.float32)


def observation_layout(config: TransportConfig) -> dict[str, slice]:
    """Named slices of one agent's observation vector."""
    fields = [
        ("velocity", 3),
        ("contact_force", 3),
        ("desired_velocity", 3),
        ("squeeze_setpoint", 2),
    ]
    if config.observe_configuration:
        fields.append(("configuration", 8))
    if config.observe_time:
        fields.append(("time", 1))
    if config.observe_velocity_error_integral:
        fields.append(("velocity_error_integral", 3))
    layout, start = {}, 0
    for name, size in fields:
        layout[name] = slice(start, start + size)
        start += size
    return layout


@dataclass(frozen=True)
class TaskSpec:
    """Public description of a task: what any policy, scripted or learned, may know.

    n_agents N; dt control period (s); action_mode "velocity" or "force"; action_scale:
    physical units per unit of action (m/s or N); obs_layout: field name -> slice of the
    per-agent observation; squeeze_setpoints (N, 2) N; gravity (m/s^2); max_steps.
    """

    n_agents: int
    dt: float
    action_mode: str
    action_scale: float
    obs_layout: dict[str, slice]
    obs_dim: int
    act_dim: int
    squeeze_setpoints: np.ndarray
    gravity: float
    max_steps: int

    @classmethod
    def from_config(cls, config: TransportConfig) -> TaskSpec:
        layout = observation_layout(config)
        return cls(
            n_agents=config.n_agents,
            dt=config.dt,
            action_mode=config.action_mode,
            action_scale=config.action_scale,
            obs_layout=layout,
            obs_dim=max(s.stop for s in layout.values()),
            act_dim=3,
            squeeze_setpoints=np.asarray(config.squeeze_setpoints, dtype=float),
            gravity=config.gravity,
            max_steps=config.max_steps,
        )


class TransportTask:
    """Observation, reward and termination for a TransportSim, all batched (B, N)."""

    def __init__(self, config: TransportConfig) -> None:
        self.config = config
        self.spec = TaskSpec.from_config(config)
        self.squeeze = self.spec.squeeze_setpoints  # (N, 2)
        self._pairs = np.triu_indices(config.n_agents, k=1)  # quadrotor pairs (i < j)

    def observe(self, sim: TransportSim, rng: np.random.Generator) -> np.ndarray:
        """Per-agent local observations (B, N, obs_dim) float32; see observation_layout."""
        cfg, layout = self.config, self.spec.obs_layout
        B, N = sim.n_envs, cfg.n_agents
        obs = np.empty((B, N, self.spec.obs_dim), dtype=np.float32)
        obs[..., layout["velocity"]] = sim.ee_velocity
        force = sim.contact_force
        if cfg.force_noise > 0.0:
            force = force + rng.normal(0.0, cfg.force_noise, size=force.shape)
        obs[..., layout["contact_force"]] = force
        obs[..., layout["desired_velocity"]] = sim.desired_velocity()[:, None, :]
        obs[..., layout["squeeze_setpoint"]] = self.squeeze
        if cfg.observe_configuration:
            obs[..., layout["configuration"]] = sim.q
        if cfg.observe_time:
            obs[..., layout["time"]] = sim.time[:, None, None]
        if cfg.observe_velocity_error_integral:
            obs[..., layout["velocity_error_integral"]] = sim.velocity_error_integral
        if not np.isfinite(obs).all():  # only after a non-finite state, which terminates
            np.nan_to_num(obs, copy=False, nan=0.0, posinf=0.0, neginf=0.0)
        return np.clip(obs, -OBS_LIMIT, OBS_LIMIT, out=obs)

    def reward(
        self, sim: TransportSim, action: np.ndarray, terminated: np.ndarray | None = None
    ) -> np.ndarray:
        """Per-agent reward (B, N): negative weighted squared errors, see TransportConfig.

        -(w_payload |x_c' - v_d|^2 + w_agent |x_i' - v_d|^2 + w_squeeze |f_i,xy - f_i^d|^2
          + w_action |a_i|^2), with a_i the normalized action, minus termination_penalty in
        the environments where `terminated` (B,) is True.
        """
        cfg = self.config
        v_d = sim.desired_velocity()  # (B, 3)
        payload_err = np.sum((sim.payload_velocity - v_d) ** 2, axis=-1)  # (B,)
        agent_err = np.sum((sim.ee_velocity - v_d[:, None, :]) ** 2, axis=-1)  # (B, N)
        squeeze_err = np.sum((sim.contact_force[..., :2] - self.squeeze) ** 2, axis=-1)
        effort = np.sum(np.asarray(action, dtype=float) ** 2, axis=-1)
        cost = (
            cfg.w_payload_velocity * payload_err[:, None]
            + cfg.w_agent_velocity * agent_err
            + cfg.w_squeeze * squeeze_err
            + cfg.w_action * effort
        )
        with np.errstate(invalid="ignore"):
            reward = np.clip(-cost, REWARD_FLOOR, 0.0)
        reward = np.where(np.isfinite(reward), reward, REWARD_FLOOR)
        if terminated is not None:
            reward = reward - cfg.termination_penalty * terminated[:, None]
        return reward

    def termination(self, sim: TransportSim) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(terminated (B,), truncated (B,), reason codes (B,)).

        Where several limits are hit at once, deformation wins over collision, collision over
        roll, and a non-finite state over them all.
        """
        cfg = self.config
        finite = sim.is_finite()
        with np.errstate(invalid="ignore"):
            stretched = np.linalg.norm(sim.deformation, axis=-1) > cfg.max_deformation
            torn = (stretched & sim.attached).any(axis=1)  # a released agent is not torn
            rolled = (np.abs(sim.q[..., 5]) > cfg.max_roll).any(axis=1)
            collided = self._collided(sim.q[..., 0:3])
        reason = np.zeros(sim.n_envs, dtype=np.int64)
        for code, hit in ((ROLL, rolled), (COLLISION, collided), (DEFORMATION, torn)):
            reason = np.where(hit, code, reason)
        reason = np.where(~finite, NON_FINITE, reason)
        terminated = reason > 0
        truncated = ~terminated & (sim.steps >= cfg.max_steps)
        reason = np.where(truncated, MAX_STEPS, reason)
        return terminated, truncated, reason

    def _collided(self, p: np.ndarray) -> np.ndarray:
        """(B,) True where two quadrotor centres (B, N, 3) are closer than min_separation."""
        N = p.shape[1]
        if N < 2 or self.config.min_separation <= 0.0:
            return np.zeros(p.shape[0], dtype=bool)
        i, j = self._pairs
        dist = np.linalg.norm(p[:, i] - p[:, j], axis=-1)  # (B, pairs)
        return (dist < self.config.min_separation).any(axis=1)
