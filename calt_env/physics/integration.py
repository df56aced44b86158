"""Sub-stepping: how many RK4 sub-steps of the kernel resolve the fastest mode.

The bounds read plain numbers (`SubstepInputs`), not the configuration: the physics knows
no config type, and `calt_env.config.TransportConfig` resolves its count here once, on
construction.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from calt_env.physics.contact import CONTACT_MODELS


@dataclass(frozen=True)
class SubstepInputs:
    """What the sub-step bounds read of a task, in SI units (N = the number of agents)."""

    dt: float  # s, the control step
    velocity_level: bool  # kinematic agents (velocity mode); False: force-level agents
    contact_model: str  # a name of physics.contact.CONTACT_MODELS
    stiffness: tuple[float, ...]  # (N,): k_i in N/m (linear) or b_i in N/m^3 (stiffening)
    stiffness_scale: float  # the largest per-episode factor on the stiffness
    max_deformation: float  # m: the largest |z| of an episode
    payload_mass: float  # kg: the lightest payload an episode may draw
    agent_mass: tuple[float, ...]  # (N,) kg (read at the force level only)
    coordinates: tuple[int, ...]  # the coordinates of q the partial inverse moves
    link_vectors: tuple  # (N, 2, 3) m: p12 and p2T of each arm
    v_max: float  # m/s per component at |action| = 1 (velocity level)
    max_damping: float  # lambda of the damped inverse at sigma = 0


# Largest h * omega_max allowed per sub-step. Per step, RK4 loses (h w)^6 / 72 of an
# undamped oscillation's energy, i.e. 2 pi (h w)^5 / 72 = 8.7e-7 per period at h w = 0.1:
# even the stiff payload of the authors' code (k = 2.5e5 N/m) keeps its energy to 1e-3
# over hundreds of periods, and the phase error stays below 1e-5 rad per period.
MAX_H_OMEGA = 0.1


def fastest_mode(inputs: SubstepInputs) -> float:
    """Upper bound on the highest natural frequency (rad/s) over every randomized episode.

    The payload (lightest allowed mass) hangs on N springs. With kinematic agents (velocity
    mode) its squared frequency is at most sum_i k_i / M_c. With force-level agents of mass
    m_i, Gershgorin's theorem on M^-1 K bounds it by max(2 sum_i k_i / M_c, 2 k_i / m_i).
    For the stiffening spring the stiffness is its Hessian bound at |z| = max_deformation.
    """
    model = CONTACT_MODELS[inputs.contact_model]
    scale = inputs.stiffness_scale
    k = [model.max_stiffness(s * scale, inputs.max_deformation) for s in inputs.stiffness]
    m_payload = inputs.payload_mass
    if inputs.velocity_level:
        omega2 = sum(k) / m_payload
    else:
        omega2 = max(
            2.0 * sum(k) / m_payload, max(2.0 * ki / mi for ki, mi in zip(k, inputs.agent_mass))
        )
    return math.sqrt(omega2)


# Largest h * rate allowed for the kinematic mode of the damped inverse (RK4 is stable up
# to 2.78 on the negative real axis).
MAX_H_RATE = 2.0


def kinematic_rate(inputs: SubstepInputs) -> float:
    """Bound on how fast the rates q' = J_s^+(q) u change with q, 1/s, in velocity mode.

    Near a singular J_s the damped gain has slope at most 1 / max_damping^2 in sigma, sigma
    moves at most |x_b| per radian, and |u| <= sqrt(3) v_max, so the rates relax at most at
    sqrt(3) v_max max_i(|p12_i| + |p2T_i|) / max_damping^2. Zero when J_s is constant
    (only quadrotor-position coordinates) or at the force level (u is not a velocity).
    """
    if not inputs.velocity_level or set(inputs.coordinates) <= {0, 1, 2}:
        return 0.0
    reach = max(math.hypot(*a) + math.hypot(*b) for a, b in inputs.link_vectors)
    return math.sqrt(3.0) * inputs.v_max * reach / inputs.max_damping**2


# Most sub-steps per control step a config may need. More means the config asks the
# integrator to resolve a mode far beyond what the task needs (a sub-step costs about 3 us
# per environment, so 2000 make one control step of one environment cost milliseconds),
# and beyond it the count overflows the kernel's integers (v_max = 1e30).
MAX_SUBSTEPS = 2000


def needed_substeps(inputs: SubstepInputs) -> tuple[float, float, float]:
    """(needed, omega_max, rate): the real-valued sub-step count the resolution bounds ask
    for (inf when a bound overflows), and the two rates behind it."""
    with np.errstate(over="ignore"):
        try:
            omega = fastest_mode(inputs)
        except OverflowError:
            omega = math.inf
        try:
            rate = kinematic_rate(inputs)
        except (OverflowError, ZeroDivisionError):
            rate = math.inf
    needed = max(1.0, inputs.dt * omega / MAX_H_OMEGA, inputs.dt * rate / MAX_H_RATE)
    return needed, omega, rate


def _too_many(inputs: SubstepInputs, needed: float, omega: float, rate: float) -> str:
    """What to change so that the sub-steps fit MAX_SUBSTEPS: each driving field, alone."""
    with np.errstate(divide="ignore", over="ignore", invalid="ignore"):  # overflow: inf, 0
        return _cap_message(inputs, needed, np.float64(omega), np.float64(rate))


def _cap_message(inputs: SubstepInputs, needed: float, omega, rate) -> str:
    cap = MAX_SUBSTEPS
    omega_cap, rate_cap = MAX_H_OMEGA * cap / inputs.dt, MAX_H_RATE * cap / inputs.dt
    dt_max = min(MAX_H_OMEGA * cap / omega, MAX_H_RATE * cap / rate)
    fixes = [f"dt <= {dt_max:.3g} s"]
    causes = []
    if inputs.dt * omega / MAX_H_OMEGA > cap:
        causes.append(f"omega_max = {omega:.3g} rad/s (stiffness vs. masses)")
        factor = (omega_cap / omega) ** 2  # omega^2 is linear in every stiffness
        fixes.append(f"stiffness <= {max(inputs.stiffness) * factor:.3g} (each agent's)")
        if inputs.velocity_level:  # omega^2 = sum k / M_c
            fixes.append(f"payload_mass >= {np.float64(inputs.payload_mass) / factor:.3g} kg")
        else:
            fixes.append("payload_mass and agent_mass larger")
        if inputs.contact_model == "stiffening":
            fixes.append(f"max_deformation <= {inputs.max_deformation * math.sqrt(factor):.3g} m")
    if inputs.dt * rate / MAX_H_RATE > cap:
        causes.append(f"kinematic rate = {rate:.3g} 1/s (v_max / max_damping^2)")
        factor = rate_cap / rate
        fixes.append(f"v_max <= {inputs.v_max * factor:.3g} m/s")
        fixes.append(f"max_damping >= {inputs.max_damping / math.sqrt(factor):.3g}")
    count = f"{needed:.3g}" if math.isfinite(needed) else "overflowing"
    return (
        f"substeps: this config needs {count} RK4 sub-steps per control step, more than "
        f"MAX_SUBSTEPS = {cap}, from {' and '.join(causes)}; any one of these fits: "
        + ", ".join(fixes)
    )


def resolve_substeps(inputs: SubstepInputs, substeps: int | None) -> int:
    """Sub-steps per control step: derived when `substeps` is None, else validated.

    The sub-step h must resolve the fastest oscillation (h * omega_max <= MAX_H_OMEGA) and
    keep the kinematic mode stable (h * kinematic_rate <= MAX_H_RATE). Raises ValueError when
    an explicit `substeps` violates either, or when either needs more than MAX_SUBSTEPS (the
    message names the fields that drive the count and the value each would need).
    """
    raw, omega, rate = needed_substeps(inputs)
    if not raw <= MAX_SUBSTEPS:
        raise ValueError(_too_many(inputs, raw, omega, rate))
    needed = max(
        1,
        math.ceil(inputs.dt * omega / MAX_H_OMEGA - 1e-12),
        math.ceil(inputs.dt * rate / MAX_H_RATE - 1e-12),
    )
    if substeps is None:
        return needed
    if substeps > MAX_SUBSTEPS:
        raise ValueError(f"substeps: must be <= MAX_SUBSTEPS = {MAX_SUBSTEPS}, got {substeps}")
    if substeps < needed:
        h = inputs.dt / substeps
        raise ValueError(
            f"substeps: {substeps} sub-steps of {h:.3g} s are too few; need at least "
            f"{needed}: h*omega_max = {h * omega:.3g} (limit {MAX_H_OMEGA}, omega_max = "
            f"{omega:.4g} rad/s from stiffness vs. mass) and h*rate = {h * rate:.3g} (limit "
            f"{MAX_H_RATE}, kinematic rate {rate:.4g} 1/s from v_max and max_damping)"
        )
    return int(substeps)
