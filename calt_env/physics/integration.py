"""Sub-stepping: how many RK4 sub-steps of the kernel resolve the fastest mode."""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np

from calt_env.physics.contact import CONTACT_MODELS

if TYPE_CHECKING:
    from calt_env.config import TransportConfig

# Largest h * omega_max allowed per sub-step. Per step, RK4 loses (h w)^6 / 72 of an
# undamped oscillation's energy, i.e. 2 pi (h w)^5 / 72 = 8.7e-7 per period at h w = 0.1:
# even the stiff payload of the authors' code (k = 2.5e5 N/m) keeps its energy to 1e-3
# over hundreds of periods, and the phase error stays below 1e-5 rad per period.
MAX_H_OMEGA = 0.1


def fastest_mode(config: TransportConfig) -> float:
    """Upper bound on the highest natural frequency (rad/s) over every randomized episode.

    The payload (lightest allowed mass) hangs on N springs. With kinematic agents (velocity
    mode) its squared frequency is at most sum_i k_i / M_c. With force-level agents of mass
    m_i, Gershgorin's theorem on M^-1 K bounds it by max(2 sum_i k_i / M_c, 2 k_i / m_i).
    For the stiffening spring the stiffness is its Hessian bound at |z| = max_deformation.
    """
    model = CONTACT_MODELS[config.contact_model]
    scale = config.stiffness_scale_range[1]
    k = [model.max_stiffness(s * scale, config.max_deformation) for s in config.stiffness]
    m_payload = config.payload_mass_range[0]
    if config.action_mode == "velocity":
        omega2 = sum(k) / m_payload
    else:
        omega2 = max(
            2.0 * sum(k) / m_payload, max(2.0 * ki / mi for ki, mi in zip(k, config.agent_mass))
        )
    return math.sqrt(omega2)


# Largest h * rate allowed for the kinematic mode of the damped inverse (RK4 is stable up
# to 2.78 on the negative real axis).
MAX_H_RATE = 2.0


def kinematic_rate(config: TransportConfig) -> float:
    """Bound on how fast the rates q' = J_s^+(q) u change with q, 1/s, in velocity mode.

    Near a singular J_s the damped gain has slope at most 1 / max_damping^2 in sigma, sigma
    moves at most |x_b| per radian, and |u| <= sqrt(3) v_max, so the rates relax at most at
    sqrt(3) v_max max_i(|p12_i| + |p2T_i|) / max_damping^2. Zero when J_s is constant
    (only quadrotor-position coordinates) or at the force level (u is not a velocity).
    """
    if config.action_mode != "velocity" or set(config.coordinates) <= {0, 1, 2}:
        return 0.0
    reach = max(math.hypot(*a) + math.hypot(*b) for a, b in config.link_vectors)
    return math.sqrt(3.0) * config.v_max * reach / config.max_damping**2


# Most sub-steps per control step a config may need. More means the config asks the
# integrator to resolve a mode far beyond what the task needs (a sub-step costs about 3 us
# per environment, so 2000 make one control step of one environment cost milliseconds),
# and beyond it the count overflows the kernel's integers (v_max = 1e30).
MAX_SUBSTEPS = 2000


def needed_substeps(config: TransportConfig) -> tuple[float, float, float]:
    """(needed, omega_max, rate): the real-valued sub-step count the resolution bounds ask
    for (inf when a bound overflows), and the two rates behind it."""
    with np.errstate(over="ignore"):
        try:
            omega = fastest_mode(config)
        except OverflowError:
            omega = math.inf
        try:
            rate = kinematic_rate(config)
        except (OverflowError, ZeroDivisionError):
            rate = math.inf
    needed = max(1.0, config.dt * omega / MAX_H_OMEGA, config.dt * rate / MAX_H_RATE)
    return needed, omega, rate


def _too_many(config: TransportConfig, needed: float, omega: float, rate: float) -> str:
    """What to change so that the sub-steps fit MAX_SUBSTEPS: each driving field, alone."""
    with np.errstate(divide="ignore", over="ignore", invalid="ignore"):  # overflow: inf, 0
        return _cap_message(config, needed, np.float64(omega), np.float64(rate))


def _cap_message(config: TransportConfig, needed: float, omega, rate) -> str:
    cap = MAX_SUBSTEPS
    omega_cap, rate_cap = MAX_H_OMEGA * cap / config.dt, MAX_H_RATE * cap / config.dt
    dt_max = min(MAX_H_OMEGA * cap / omega, MAX_H_RATE * cap / rate)
    fixes = [f"dt <= {dt_max:.3g} s"]
    causes = []
    if config.dt * omega / MAX_H_OMEGA > cap:
        causes.append(f"omega_max = {omega:.3g} rad/s (stiffness vs. masses)")
        factor = (omega_cap / omega) ** 2  # omega^2 is linear in every stiffness
        fixes.append(f"stiffness <= {max(config.stiffness) * factor:.3g} (each agent's)")
        if config.action_mode == "velocity":  # omega^2 = sum k / M_c
            fixes.append(
                f"payload_mass >= {np.float64(config.payload_mass_range[0]) / factor:.3g} kg"
            )
        else:
            fixes.append("payload_mass and agent_mass larger")
        if config.contact_model == "stiffening":
            fixes.append(f"max_deformation <= {config.max_deformation * math.sqrt(factor):.3g} m")
    if config.dt * rate / MAX_H_RATE > cap:
        causes.append(f"kinematic rate = {rate:.3g} 1/s (v_max / max_damping^2)")
        factor = rate_cap / rate
        fixes.append(f"v_max <= {config.v_max * factor:.3g} m/s")
        fixes.append(f"max_damping >= {config.max_damping / math.sqrt(factor):.3g}")
    count = f"{needed:.3g}" if math.isfinite(needed) else "overflowing"
    return (
        f"substeps: this config needs {count} RK4 sub-steps per control step, more than "
        f"MAX_SUBSTEPS = {cap}, from {' and '.join(causes)}; any one of these fits: "
        + ", ".join(fixes)
    )


def resolve_substeps(config: TransportConfig) -> int:
    """Sub-steps per control step: derived when `substeps` is None, else validated.

    The sub-step h must resolve the fastest oscillation (h * omega_max <= MAX_H_OMEGA) and
    keep the kinematic mode stable (h * kinematic_rate <= MAX_H_RATE). Raises ValueError when
    an explicit `substeps` violates either, or when either needs more than MAX_SUBSTEPS (the
    message names the fields that drive the count and the value each would need).
    """
    raw, omega, rate = needed_substeps(config)
    if not raw <= MAX_SUBSTEPS:
        raise ValueError(_too_many(config, raw, omega, rate))
    needed = max(
        1,
        math.ceil(config.dt * omega / MAX_H_OMEGA - 1e-12),
        math.ceil(config.dt * rate / MAX_H_RATE - 1e-12),
    )
    if config.substeps is None:
        return needed
    if config.substeps > MAX_SUBSTEPS:
        raise ValueError(
            f"substeps: must be <= MAX_SUBSTEPS = {MAX_SUBSTEPS}, got {config.substeps}"
        )
    if config.substeps < needed:
        h = config.dt / config.substeps
        raise ValueError(
            f"substeps: {config.substeps} sub-steps of {h:.3g} s are too few; need at least "
            f"{needed}: h*omega_max = {h * omega:.3g} (limit {MAX_H_OMEGA}, omega_max = "
            f"{omega:.4g} rad/s from stiffness vs. mass) and h*rate = {h * rate:.3g} (limit "
            f"{MAX_H_RATE}, kinematic rate {rate:.4g} 1/s from v_max and max_damping)"
        )
    return int(config.substeps)
