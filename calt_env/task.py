"""The transport task over a batched simulation: observations, rewards, episode end.

Everything here is batched over (B, N) and independent of any RL API. `TaskSpec` is the
public description of the task that a controller may read; nothing in it is privileged.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from calt_env import task_kernel
from calt_env.config import TransportConfig
from calt_env.physics import kernel
from calt_env.sim import TransportSim
from calt_env.task_kernel import (  # noqa: F401 (re-exported)
    COLLISION,
    DEFORMATION,
    MAX_STEPS,
    NON_FINITE,
    OBS_LIMIT,
    ROLL,
)

# Termination reasons, as codes (B,) and their names; 0 means the episode goes on.
# The slice of q_i = (x, y, z, psi, theta, phi, eta1, eta2) the `attitude` field observes.
ATTITUDE = slice(3, 8)

REASONS = (
    None,
    "deformation_limit",  # the payload is torn loose
    "quadrotor_collision",  # two quadrotors closer than min_separation
    "roll_limit",
    "non_finite",
    "max_steps",  # truncation
)
# The codes (DEFORMATION ... MAX_STEPS) and OBS_LIMIT are defined next to
# the kernel that applies them and re-exported here.


def observation_space(dim: int):
    """The Box of a `dim`-long observation vector: float32 in [-OBS_LIMIT, OBS_LIMIT]."""
    from gymnasium import spaces

    return spaces.Box(-OBS_LIMIT, OBS_LIMIT, (dim,), np.float32)


def action_space(dim: int = 3):
    """The Box of a `dim`-long normalized action: float32 in [-1, 1] (3 per agent; the
    adapters clip to it and scale by TransportConfig.action_scale)."""
    from gymnasium import spaces

    return spaces.Box(-1.0, 1.0, (dim,), np.float32)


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
    if config.observe_attitude:
        fields.append(("attitude", ATTITUDE.stop - ATTITUDE.start))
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
    config: the whole TransportConfig, for diagnostics that need the plant (the adaptive
    law's warning of a sampled loop that grows, calt_env.baselines.stability). It is not
    knowledge a controller may use: one that reads its masses or stiffness is an oracle.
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
    config: TransportConfig | None = field(default=None, compare=False, repr=False)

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
            config=config,
        )


_NO_NOISE = np.zeros((1, 1, 3))


class TransportTask:
    """Observation, reward and termination of a TransportSim, batched (B, N): the arguments
    of the fused kernel (calt_env/task_kernel.py), which computes all three in one pass.

    Observation: see observation_layout; float32, saturated at +-OBS_LIMIT.
    Reward per agent: -(w_payload |x_c' - v_d|^2 + w_agent |x_i' - v_d|^2 + w_squeeze
    |f_i,xy - f_i^d|^2 + w_action |a_i|^2), a_i the normalized action, clipped to
    [-max_step_cost, 0]. A terminating step at step k of max_steps T also costs
    max_step_cost (T - k + 1) + termination_penalty: at least what the rest of the episode
    could cost at the reward floor, so no policy gains by ending an episode.
    Termination (codes of REASONS): a non-finite state, else a deformation over
    max_deformation of an attached agent, else two quadrotors closer than min_separation,
    else a roll over max_roll; truncation after max_steps.
    """

    def __init__(self, config: TransportConfig) -> None:
        self.config = config
        self.spec = TaskSpec.from_config(config)
        self.squeeze = self.spec.squeeze_setpoints  # (N, 2)
        layout = self.spec.obs_layout

        def start(name: str) -> int:
            return layout[name].start if name in layout else -1

        offsets = np.array(
            [
                start(name)
                for name in (
                    "velocity",
                    "contact_force",
                    "desired_velocity",
                    "squeeze_setpoint",
                    "configuration",
                    "time",
                    "velocity_error_integral",
                    "attitude",
                )
            ],
            dtype=np.int64,
        )
        weights = np.array(
            [
                config.w_payload_velocity,
                config.w_agent_velocity,
                config.w_squeeze,
                config.w_action,
                config.termination_penalty,
                config.max_step_cost,
            ],
            dtype=float,
        )
        limits = np.array([config.max_deformation, config.max_roll, config.min_separation])
        self.has_noise = config.force_noise > 0.0
        self.kernel_arguments = kernel.pack(
            task_kernel.TASK_SIZE,
            {
                task_kernel.SQUEEZE: np.ascontiguousarray(self.squeeze, dtype=float),
                task_kernel.OBS_LAYOUT: offsets,
                task_kernel.WEIGHTS: weights,
                task_kernel.LIMITS: limits,
                task_kernel.HAS_NOISE: self.has_noise,
            },
        )

    def force_noise(self, rng: np.random.Generator, shape: tuple[int, ...]) -> np.ndarray:
        """A force-sensor noise sample (B, N, 3) N. Noiseless, nothing is drawn: the kernel
        ignores the array then, so a shared one of the right rank serves."""
        if self.has_noise:
            return rng.normal(0.0, self.config.force_noise, size=shape)
        return _NO_NOISE

    def observe(
        self,
        sim: TransportSim,
        rng: np.random.Generator,
        rows: np.ndarray | None = None,
        out: np.ndarray | None = None,
    ) -> np.ndarray:
        """Per-agent local observations (B, N, obs_dim) float32 of the current state: of every
        environment, or only of `rows` (n,) written into `out` (B, N, obs_dim), whose other
        rows stay as they are. Sensor noise is drawn for the observed rows only."""
        B, N = sim.n_envs, self.config.n_agents
        if rows is None:
            rows = np.arange(B)
        else:
            rows = np.asarray(rows, dtype=np.int64)
            shape = (B, N, self.spec.obs_dim)
            if out is None or out.shape != shape:
                raise ValueError(f"out: observing some rows needs out of shape {shape}")
            if rows.size and not (rows.min() >= 0 and rows.max() < B):
                raise ValueError(f"rows: must lie in [0, {B}), got {rows.min()}..{rows.max()}")
        obs = np.empty((B, N, self.spec.obs_dim), np.float32) if out is None else out
        arrays = kernel.pack(
            task_kernel.SIM_SIZE,
            {task_kernel.SIM_Q: sim.q, task_kernel.SIM_VELOCITY: sim.ee_velocity,
             task_kernel.SIM_FORCE: sim.contact_force, task_kernel.SIM_TIME: sim.time,
             task_kernel.SIM_INTEGRAL: sim.velocity_error_integral},
        )  # fmt: skip
        noise = self.force_noise(rng, (rows.size, N, 3))
        v_d = sim.desired_velocity_buffer()
        task_kernel.observe(rows, arrays, v_d, noise, self.kernel_arguments, obs)
        return obs
