"""Sub-stepping: how many RK4 sub-steps of the kernel resolve the fastest mode."""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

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


def resolve_substeps(config: TransportConfig) -> int:
    """Sub-steps per control step: derived when `substeps` is None, else validated.

    The sub-step h must resolve the fastest oscillation (h * omega_max <= MAX_H_OMEGA) and
    keep the kinematic mode stable (h * kinematic_rate <= MAX_H_RATE). Raises ValueError when
    an explicit `substeps` violates either.
    """
    omega, rate = fastest_mode(config), kinematic_rate(config)
    needed = max(
        1,
        math.ceil(config.dt * omega / MAX_H_OMEGA - 1e-12),
        math.ceil(config.dt * rate / MAX_H_RATE - 1e-12),
    )
    if config.substeps is None:
        return needed
    if config.substeps < needed:
        h = config.dt / config.substeps
        raise ValueError(
            f"substeps: {config.substeps} sub-steps of {h:.3g} s are too few; need at least "
            f"{needed}: h*omega_max = {h * omega:.3g} (limit {MAX_H_OMEGA}, omega_max = "
            f"{omega:.4g} rad/s from stiffness vs. mass) and h*rate = {h * rate:.3g} (limit "
            f"{MAX_H_RATE}, kinematic rate {rate:.4g} 1/s from v_max and max_damping)"
        )
    return int(config.substeps)
