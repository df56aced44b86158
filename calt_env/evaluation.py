"""Seeded, batched rollouts of any policy, and the metrics the benchmarks report.

    record = rollout(AdaptiveController(), scenario="paper-5.1", seed=0, n_envs=100)
    print(summarize(metrics(record)))

The same seed gives every policy identical initial conditions, parameters and sensor noise,
so comparisons between policies are fair.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from calt_env import scenarios
from calt_env.batch import TransportBatch
from calt_env.checks import is_number
from calt_env.config import TransportConfig
from calt_env.policy import Policy
from calt_env.sim import TransportSim
from calt_env.task import REASONS


@dataclass
class RolloutRecord:
    """Time series sampled at every control step, t = 0 included (T = steps + 1).

    time (T,) s; payload_position, payload_velocity, desired_velocity (T, B, 3);
    agent_position, agent_velocity, contact_force (noise-free), deformation (T, B, N, 3);
    q (T, B, N, 8); mass_estimates (T, B, N) kg or None; reward (T, B, N) (0 at t = 0);
    alive (T, B): the episode was still running at that sample; termination_reason (B,)
    names, None while the horizon was reached with the episode running; payload_mass (B,) kg;
    squeeze_setpoints (N, 2) N; gravity m/s^2; config.
    """

    time: np.ndarray
    payload_position: np.ndarray
    payload_velocity: np.ndarray
    desired_velocity: np.ndarray
    agent_position: np.ndarray
    agent_velocity: np.ndarray
    contact_force: np.ndarray
    deformation: np.ndarray
    q: np.ndarray
    mass_estimates: np.ndarray | None
    reward: np.ndarray
    alive: np.ndarray
    termination_reason: list[str | None]
    payload_mass: np.ndarray
    squeeze_setpoints: np.ndarray
    gravity: float
    config: TransportConfig


def rollout(
    policy: Policy,
    scenario: str | TransportConfig = "paper-5.1",
    seed: int = 0,
    n_envs: int = 1,
    duration: float | None = None,
    **overrides: Any,
) -> RolloutRecord:
    """Run `n_envs` seeded episodes of `policy` side by side and record them.

    duration (s) sets the horizon (max_steps = duration / dt); None keeps the scenario's.
    Episodes that end early stay in the batch with alive = False from their end on.
    """
    config = scenarios.make(scenario, **overrides)
    if duration is not None:
        if not (is_number(duration) and np.isfinite(duration) and duration > 0.0):
            raise ValueError(f"duration: must be finite and > 0 s, got {duration!r}")
        config = config.replace(max_steps=max(1, int(round(duration / config.dt))))
    batch = TransportBatch(config, n_envs=n_envs)
    sim = batch.sim
    obs = batch.reset(seed)
    policy.reset(batch.spec, n_envs=n_envs, seed=seed)
    T, B, N = config.max_steps + 1, n_envs, config.n_agents
    rec = _allocate(T, B, N, has_estimates=hasattr(policy, "mass_estimates"))
    alive = np.ones(B, dtype=bool)
    reason = np.zeros(B, dtype=np.int64)
    _store(rec, 0, sim, policy, alive)
    for k in range(1, T):
        try:
            out = batch.step(policy.act(obs))
        except ValueError as exc:
            raise ValueError(f"policy.act returned a bad action: {exc}") from exc
        obs = out.obs
        rec["reward"][k] = np.where(alive[:, None], out.reward, 0.0)
        _store(rec, k, sim, policy, alive)
        reason = np.where(alive & out.terminated, out.reason, reason)
        alive = alive & ~out.terminated
    return RolloutRecord(
        time=config.dt * np.arange(T),
        termination_reason=[REASONS[c] for c in reason],
        payload_mass=sim.params.payload_mass.copy(),
        squeeze_setpoints=batch.spec.squeeze_setpoints.copy(),
        gravity=config.gravity,
        config=config,
        **rec,
    )


def episode_masses(
    scenario: str | TransportConfig, seed: int, n_envs: int, **overrides: Any
) -> np.ndarray:
    """The payload masses (B,) kg that rollout(scenario, seed=seed, n_envs=n_envs) draws, for
    an oracle that is given the true mass."""
    batch = TransportBatch.from_scenario(scenario, n_envs=n_envs, **overrides)
    batch.reset(seed)
    return batch.sim.params.payload_mass.copy()


_FIELDS = {
    "payload_position": ("payload_position", (3,)),
    "payload_velocity": ("payload_velocity", (3,)),
    "agent_position": ("ee_position", ("N", 3)),
    "agent_velocity": ("ee_velocity", ("N", 3)),
    "contact_force": ("contact_force", ("N", 3)),
    "deformation": ("deformation", ("N", 3)),
    "q": ("q", ("N", 8)),
}


def _allocate(T: int, B: int, N: int, has_estimates: bool) -> dict[str, Any]:
    rec: dict[str, Any] = {
        name: np.zeros((T, B, *(N if d == "N" else d for d in shape)))
        for name, (_, shape) in _FIELDS.items()
    }
    rec["desired_velocity"] = np.zeros((T, B, 3))
    rec["reward"] = np.zeros((T, B, N))
    rec["alive"] = np.zeros((T, B), dtype=bool)
    rec["mass_estimates"] = np.zeros((T, B, N)) if has_estimates else None
    return rec


def _store(rec: dict, k: int, sim: TransportSim, policy: Policy, alive: np.ndarray) -> None:
    """Write sample k; environments that have ended keep their last live values."""
    for name, (attr, _) in _FIELDS.items():
        rec[name][k] = np.where(_expand(alive, rec[name][k]), getattr(sim, attr), rec[name][k - 1])
    rec["desired_velocity"][k] = np.where(
        alive[:, None], sim.desired_velocity(), rec["desired_velocity"][k - 1]
    )
    if rec["mass_estimates"] is not None:
        estimates = np.asarray(policy.mass_estimates)
        rec["mass_estimates"][k] = np.where(alive[:, None], estimates, rec["mass_estimates"][k - 1])
    rec["alive"][k] = alive


def _expand(mask: np.ndarray, like: np.ndarray) -> np.ndarray:
    return mask.reshape(mask.shape + (1,) * (like.ndim - 1))


# --- metrics -----------------------------------------------------------------------------
# Velocity settling band: max(VELOCITY_BAND |v_d|, VELOCITY_FLOOR). 5 % and 1 cm/s are what a
# learned policy can reach and the reward can see: at v_d = 0.2 m/s a band of 2 % (4 mm/s)
# moved the known-mass law from always to never settled under a bias that changed its return
# by 0.7 %.
VELOCITY_BAND = 0.05
VELOCITY_FLOOR = 0.01  # m/s
MASS_BAND = 0.01  # settling band: 1 % of M_c
STEADY_STATE_SHARE = 0.25  # the steady-state error averages the last quarter of the horizon
TRANSIENT_TIME = 1.0  # s: the transient's cost is the return of the first second


def metrics(
    record: RolloutRecord,
    velocity_band: float = VELOCITY_BAND,
    velocity_floor: float = VELOCITY_FLOOR,
) -> dict[str, np.ndarray]:
    """Per-environment metrics (B,), over the samples where the episode was running.

    payload_velocity_rmse, agent_velocity_rmse (m/s): RMS of |x' - v_d|;
    steady_state_velocity_error (m/s): mean |x_c' - v_d| over the last quarter of the horizon
    (NaN for a terminated episode: it has no steady state, and its last steps carry the
    termination's lump cost);
    squeeze_force_rmse (N): RMS of |f_i,xy - f_i,xy^d|; weight_error (N): |sum_i f_iz - M_c g|
    at the last live sample; velocity_settling_time (s): the first time after which
    |x_c' - v_d| stays within max(velocity_band |v_d|, velocity_floor) (default 5 % and
    0.01 m/s; inf if never); mass_settling_time (s): the same for |sum Mhat - M_c| within 1 %
    of M_c; final_mass_error: |sum Mhat - M_c| / M_c at the end (NaN without estimates);
    success: 1 if the episode was not terminated; return: sum over time of the agents' mean
    reward; first_second_return: the same over the samples of 0 < t <= TRANSIENT_TIME (1 s);
    steady_state_cost_rate (1/s): minus the mean reward per second over the last quarter of the
    horizon (NaN for a terminated episode), the cost a policy keeps paying once it has
    settled.
    """
    r = record
    live = r.alive  # (T, B)
    count = live.sum(axis=0)
    v_err = np.linalg.norm(r.payload_velocity - r.desired_velocity, axis=-1)  # (T, B)
    a_err = np.linalg.norm(r.agent_velocity - r.desired_velocity[:, :, None], axis=-1)
    s_err = np.linalg.norm(r.contact_force[..., :2] - r.squeeze_setpoints, axis=-1)
    last = np.maximum(count - 1, 0)
    cols = np.arange(live.shape[1])
    weight = r.payload_mass * r.gravity
    success = np.array([reason in (None, "max_steps") for reason in r.termination_reason])
    dt = r.time[1] - r.time[0] if r.time.size > 1 else 1.0
    out = {
        "payload_velocity_rmse": _rms(v_err, live),
        "agent_velocity_rmse": _rms(a_err, live[..., None]),
        "squeeze_force_rmse": _rms(s_err, live[..., None]),
        "weight_error": np.abs(r.contact_force[last, cols, :, 2].sum(axis=-1) - weight),
        "velocity_settling_time": settling_time(
            r.time,
            v_err,
            np.maximum(velocity_band * np.linalg.norm(r.desired_velocity, axis=-1), velocity_floor),
            live,
        ),
        "steady_state_velocity_error": np.where(success, _tail_mean(r.time, v_err, live), np.nan),
        "success": success.astype(float),
        "return": np.where(live, r.reward.mean(axis=-1), 0.0).sum(axis=0),
        "first_second_return": np.where(
            live & (r.time <= TRANSIENT_TIME + 1e-9)[:, None], r.reward.mean(axis=-1), 0.0
        ).sum(axis=0),
        "steady_state_cost_rate": np.where(
            success, -_tail_mean(r.time, r.reward.mean(axis=-1), live) / dt, np.nan
        ),
    }
    if r.mass_estimates is not None:
        m_err = np.abs(r.mass_estimates.sum(axis=-1) - r.payload_mass)  # (T, B)
        out["mass_settling_time"] = settling_time(r.time, m_err, MASS_BAND * r.payload_mass, live)
        out["final_mass_error"] = m_err[last, cols] / r.payload_mass
    else:
        out["mass_settling_time"] = np.full(live.shape[1], np.nan)
        out["final_mass_error"] = np.full(live.shape[1], np.nan)
    return out


def summarize(per_env: dict[str, np.ndarray]) -> dict[str, float]:
    """Means over environments; settling times average the settled ones only (NaN if none),
    and `settled_fraction` says how many settled."""
    out = {}
    for name, values in per_env.items():
        finite = values[np.isfinite(values)]
        out[name] = float(finite.mean()) if finite.size else float("nan")
    settle = per_env["velocity_settling_time"]
    out["settled_fraction"] = float(np.isfinite(settle).mean())
    return out


def _tail_mean(time: np.ndarray, err: np.ndarray, live: np.ndarray) -> np.ndarray:
    """Mean of err (T, B) over the live samples of the last STEADY_STATE_SHARE of the
    horizon time (T,); NaN where none is live."""
    tail = (time >= time[-1] * (1.0 - STEADY_STATE_SHARE))[:, None] & live
    count = tail.sum(axis=0)
    total = np.where(tail, err, 0.0).sum(axis=0)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(count > 0, total / np.maximum(count, 1), np.nan)


def _rms(err: np.ndarray, live: np.ndarray) -> np.ndarray:
    """RMS over every axis but B (axis 1) of err where live; err (T, B, ...)."""
    live = np.broadcast_to(live, err.shape)
    axes = tuple(a for a in range(err.ndim) if a != 1)
    total = np.where(live, err**2, 0.0).sum(axis=axes)
    return np.sqrt(total / np.maximum(live.sum(axis=axes), 1))


def settling_time(
    time: np.ndarray, err: np.ndarray, band: np.ndarray, live: np.ndarray
) -> np.ndarray:
    """First time after which err (T, B) stays within band (T, B) or (B,) to the horizon;
    inf for an episode that never settles or was terminated before the horizon."""
    outside = err > band  # (T, B)
    T = time.shape[0]
    last_out = np.where(outside.any(axis=0), T - 1 - np.argmax(outside[::-1], axis=0), -1)
    settled = live[-1] & (last_out < T - 1)
    return np.where(settled, time[np.minimum(last_out + 1, T - 1)], np.inf)
