"""Frozen, validated configuration of a cooperative-transport task.

One flat dataclass holds every parameter so that a keyword override such as
`n_agents=4` or `payload_mass=(0.2, 2.0)` maps onto exactly one field. Per-agent
parameters accept a scalar (broadcast to every agent) or one value per agent; they are
stored as tuples so the config stays hashable. Every field is checked on construction and
a bad value raises ValueError naming the field and the allowed range.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from calt_env.checks import choice, flag, float_array, integer, number
from calt_env.physics.contact import CONTACT_MODELS
from calt_env.physics.integration import SubstepInputs, resolve_substeps
from calt_env.schedules import VelocitySchedule

ACTION_MODES = ("velocity", "force")
PROPAGATORS = ("exact", "rk4")
# Most random-piecewise v_d segments an episode may draw (they are drawn at reset).
MAX_SEGMENTS = 100_000
GRAVITY = 9.81  # m/s^2, as in the authors' code (M_c g = 4.905 N for 0.5 kg)

# Sec. 5 geometry: joint 1 about body x; joint 2 about +y (agent 1) / -y (agent 2);
# link 1 p12 = (0, 0, -0.2) m; link 2 p2T = (0, +/-0.2, 0) m, pointing at the payload.
PAPER_JOINT_AXES = (((1.0, 0.0, 0.0), (0.0, 1.0, 0.0)), ((1.0, 0.0, 0.0), (0.0, -1.0, 0.0)))
PAPER_LINKS = (((0.0, 0.0, -0.2), (0.0, 0.2, 0.0)), ((0.0, 0.0, -0.2), (0.0, -0.2, 0.0)))
# Sec. 5 initial configurations q = (x, y, z, psi, theta, phi, eta1, eta2).
PAPER_Q0 = (
    (0.1, -0.35, 0.7, 0.0, 0.0, -0.1, 0.0, -math.pi / 2),
    (0.0, 0.35, 0.68, 0.0, 0.0, 0.1, 0.0, math.pi / 2),
)


def _per_agent(name: str, value: Any, n: int, tail: tuple[int, ...]) -> tuple:
    """Broadcast `value` to shape (n, *tail) and return it as nested tuples of floats."""
    arr = float_array(name, value)
    if arr.shape == tail:
        arr = np.broadcast_to(arr, (n, *tail))
    if arr.shape != (n, *tail):
        raise ValueError(
            f"{name}: expected shape {tail or 'scalar'} or {(n, *tail)} for n_agents={n}, "
            f"got {arr.shape}"
        )
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name}: values must be finite, got {value!r}")
    return _to_tuple(np.ascontiguousarray(arr))


def _to_tuple(arr: np.ndarray) -> tuple:
    if arr.ndim == 1:
        return tuple(float(v) for v in arr)
    return tuple(_to_tuple(a) for a in arr)


def _range(name: str, value: Any, *, positive: bool = True) -> tuple[float, float]:
    """A scalar or (low, high) pair as a (low, high) tuple, checked finite (and > 0)."""
    arr = float_array(name, value).ravel()
    if arr.size == 1:
        arr = np.repeat(arr, 2)
    if arr.size != 2 or not np.all(np.isfinite(arr)) or arr[0] > arr[1]:
        raise ValueError(f"{name}: expected a number or a (low, high) pair, got {value!r}")
    if positive and arr[0] <= 0.0:
        raise ValueError(f"{name}: must be > 0, got {value!r}")
    return float(arr[0]), float(arr[1])


# singular_threshold and max_damping enter the damped gain squared (lambda^2, 1 / threshold^2):
# below this their squares underflow towards 0 and the gain would divide by zero.
MIN_DAMPING_SCALE = 1e-150


@dataclass(frozen=True)
class TransportConfig:
    """Every parameter of one cooperative-transport task (SI units throughout).

    Shapes below use N = n_agents. Per-agent fields accept a scalar or a length-N sequence.
    """

    # --- agents and payload -------------------------------------------------------------
    n_agents: int = 2
    payload_mass: float | tuple[float, float] = 0.5  # kg; a (low, high) pair is drawn per episode
    payload_radius: float = 0.15  # m, used for rendering only
    payload_initial_position: tuple[float, float, float] | None = None  # m; None: EE centroid
    gravity: float = GRAVITY  # m/s^2
    agent_mass: Any = 6.0  # kg, per agent: quadrotor 5 kg + two 0.5 kg links (force mode (8))
    # --- contact (4)-(6) ------------------------------------------------------------------
    contact_model: str = "linear"  # "linear": f = k z; "stiffening": f = b |z|^2 z
    stiffness: Any = 100.0  # per agent: k in N/m (linear) or b in N/m^3 (stiffening)
    stiffness_scale_range: tuple[float, float] = (1.0, 1.0)  # per-episode factor on stiffness
    # --- arm geometry (41), per agent ----------------------------------------------------
    joint_axes: Any = PAPER_JOINT_AXES  # (N, 2, 3): joint-1 axis (body), joint-2 axis (link 1)
    link_vectors: Any = PAPER_LINKS  # (N, 2, 3): p12 and p2T in m
    initial_q: Any = PAPER_Q0  # (N, 8): (x, y, z, psi, theta, phi, eta1, eta2), m and rad
    # --- task ----------------------------------------------------------------------------
    squeeze_setpoints: Any = ((0.0, 2.0), (0.0, -2.0))  # (N, 2): f_ix^d, f_iy^d in N
    desired_velocity: VelocitySchedule = field(default_factory=VelocitySchedule)
    # --- actions and integration ---------------------------------------------------------
    action_mode: str = "velocity"
    v_max: float = 1.0  # m/s per component at |action| = 1 (velocity mode)
    f_max: float = 20.0  # N per component at |action| = 1 (force mode)
    # Coordinates of q moved by the partial inverse (55)-(56). None: the paper's (x, y, roll)
    # in velocity mode; (x, y, z) in force mode, where the quadrotor's thrust moves its body
    # in every axis and rolling to move vertically would turn singular under a sagging load.
    inverse_coordinates: tuple[int, int, int] | None = None
    # Damped least squares below sigma_j(J_s) = singular_threshold, reaching lambda =
    # max_damping at sigma_j = 0. Equal values make the damped gain linear, sigma / lambda^2
    # (see partial_inverse); the paper's arm has sigma_min = 0.175 at q(0), so it is exact.
    singular_threshold: float = 0.1
    max_damping: float = 0.1
    dt: float = 0.01  # s, control step
    substeps: int | None = None  # physics sub-steps per control step; None: derived
    # "exact": the closed-form velocity-level step where it holds (RK4 sub-steps where it
    # does not, decided per environment and step; docs/physics.md); "rk4": always RK4.
    propagator: str = "exact"
    max_steps: int = 200  # control steps before truncation
    # --- randomization --------------------------------------------------------------------
    initial_position_noise: float = 0.0  # m, std of each quadrotor-position coordinate
    initial_angle_noise: float = 0.0  # rad, std of each attitude and joint angle
    initial_deformation_noise: float = 0.0  # m, std of the payload offset from the centroid
    force_noise: float = 0.0  # N, std of the contact-force sensor noise (observation only)
    # --- a failing agent -----------------------------------------------------------------
    failure_agent: int | None = None  # index of an agent that lets go of the payload
    failure_time: float = math.inf  # s, when it lets go (its contact stiffness drops to 0)
    # --- reward weights -------------------------------------------------------------------
    w_payload_velocity: float = 1.0  # per (m/s)^2 of |x_c' - v_d|^2
    w_agent_velocity: float = 0.5  # per (m/s)^2 of |x_i' - v_d|^2
    w_squeeze: float = 0.1  # per N^2 of |f_i,xy - f_i,xy^d|^2
    w_action: float = 0.01  # per unit^2 of the normalized action
    # The cost of one agent-step is clipped here: every reward lies in [-max_step_cost, 0].
    max_step_cost: float = 10.0
    # At a terminating step k of max_steps T every agent pays max_step_cost (T - k + 1), what
    # the rest of the episode could cost at most, plus this: ending early never pays.
    termination_penalty: float = 100.0
    # --- episode end ----------------------------------------------------------------------
    max_deformation: float = 0.25  # m: beyond it the payload is torn loose
    min_separation: float = 0.2  # m between quadrotor centres
    max_roll: float = math.pi / 3  # rad
    # --- optional observation fields ------------------------------------------------------
    observe_configuration: bool = False  # append q_i (8)
    # append the agent's own angles q_i[3:8] = (psi, theta, phi, eta1, eta2) (5, rad): the
    # attitude an IMU and the joint angles encoders measure, without the drifting position
    observe_attitude: bool = False
    observe_time: bool = False  # append t (1)
    # append the running integral of the agent's own velocity error, int (x_i' - v_d) dt
    # (3, m): memory for a memoryless policy (the adaptive law is integral action on it)
    observe_velocity_error_integral: bool = False

    def __post_init__(self) -> None:
        set_ = object.__setattr__
        n = integer("n_agents", self.n_agents, minimum=1)
        set_(self, "n_agents", n)
        pm = _range("payload_mass", self.payload_mass)
        set_(self, "payload_mass", pm[0] if pm[0] == pm[1] else pm)
        for name in ("payload_radius", "gravity"):
            set_(self, name, _positive(name, getattr(self, name), allow_zero=name == "gravity"))
        if self.payload_initial_position is not None:
            set_(
                self,
                "payload_initial_position",
                _per_agent("payload_initial_position", self.payload_initial_position, 1, (3,))[0],
            )
        set_(self, "agent_mass", _per_agent("agent_mass", self.agent_mass, n, ()))
        _all_positive("agent_mass", self.agent_mass)
        choice("contact_model", self.contact_model, tuple(CONTACT_MODELS), "model")
        set_(self, "stiffness", _per_agent("stiffness", self.stiffness, n, ()))
        _all_positive("stiffness", self.stiffness)
        set_(
            self,
            "stiffness_scale_range",
            _range("stiffness_scale_range", self.stiffness_scale_range),
        )
        set_(self, "joint_axes", _per_agent("joint_axes", self.joint_axes, n, (2, 3)))
        axes_norm = np.linalg.norm(np.asarray(self.joint_axes), axis=-1)
        if np.any(axes_norm < 1e-9):
            raise ValueError("joint_axes: every joint axis must be a non-zero vector")
        set_(self, "link_vectors", _per_agent("link_vectors", self.link_vectors, n, (2, 3)))
        set_(self, "initial_q", _per_agent("initial_q", self.initial_q, n, (8,)))
        set_(
            self,
            "squeeze_setpoints",
            _per_agent("squeeze_setpoints", self.squeeze_setpoints, n, (2,)),
        )
        sums = np.asarray(self.squeeze_setpoints).sum(axis=0)
        scale = max(1.0, float(np.abs(np.asarray(self.squeeze_setpoints)).max()))
        for axis, total in zip("xy", sums):
            if abs(total) > 1e-9 * scale * n:
                raise ValueError(
                    f"squeeze_setpoints: the {axis} components must sum to zero (eq. 16), "
                    f"they sum to {total:.6g} N"
                )
        set_(self, "desired_velocity", as_schedule(self.desired_velocity))
        choice("action_mode", self.action_mode, ACTION_MODES, "mode")
        for name in ("v_max", "f_max"):
            set_(self, name, _positive(name, getattr(self, name)))
        if self.inverse_coordinates is not None:
            try:
                raw = tuple(self.inverse_coordinates)
                if not all(isinstance(c, (int, np.integer)) and not isinstance(c, bool)
                           for c in raw):  # fmt: skip
                    raw = ()  # 5.5 or "1" is not an index
                coords = tuple(int(c) for c in raw)
            except TypeError:
                coords = ()
            if len(coords) != 3 or len(set(coords)) != 3 or not all(0 <= c < 8 for c in coords):
                raise ValueError(
                    "inverse_coordinates: expected None or 3 distinct indices in 0..7 of q = "
                    f"(x, y, z, psi, theta, phi, eta1, eta2), got {self.inverse_coordinates!r}"
                )
            set_(self, "inverse_coordinates", coords)
        set_(self, "dt", _positive("dt", self.dt))
        for name in ("singular_threshold", "max_damping"):  # squared in the damped gain
            set_(self, name, number(name, getattr(self, name), minimum=MIN_DAMPING_SCALE))
        if self.substeps is not None:
            try:
                set_(self, "substeps", integer("substeps", self.substeps, minimum=1))
            except ValueError:
                raise ValueError(
                    f"substeps: must be None or an integer >= 1, got {self.substeps!r}"
                ) from None
        choice("propagator", self.propagator, PROPAGATORS, "propagator")
        set_(self, "max_steps", integer("max_steps", self.max_steps, minimum=1))
        schedule = self.desired_velocity
        if schedule.kind == "random-piecewise":
            segments = self.max_steps * self.dt / schedule.segment_duration
            if segments > MAX_SEGMENTS:
                raise ValueError(
                    f"desired_velocity.segment_duration: {schedule.segment_duration:g} s gives "
                    f"{segments:.3g} segments per episode of max_steps * dt s, more than "
                    f"MAX_SEGMENTS = {MAX_SEGMENTS}; need segment_duration >= "
                    f"{self.max_steps * self.dt / MAX_SEGMENTS:.3g} s or max_steps <= "
                    f"{int(MAX_SEGMENTS * schedule.segment_duration / self.dt)}"
                )
        for name in (
            "initial_position_noise",
            "initial_angle_noise",
            "initial_deformation_noise",
            "force_noise",
            "w_payload_velocity",
            "w_agent_velocity",
            "w_squeeze",
            "w_action",
            "termination_penalty",
        ):
            set_(self, name, _positive(name, getattr(self, name), allow_zero=True))
        set_(self, "max_step_cost", _positive("max_step_cost", self.max_step_cost))
        if self.failure_agent is not None and (
            not isinstance(self.failure_agent, (int, np.integer))
            or isinstance(self.failure_agent, bool)
            or not 0 <= self.failure_agent < n
        ):
            raise ValueError(
                f"failure_agent: must be None or an agent index in 0..{n - 1}, "
                f"got {self.failure_agent!r}"
            )
        if self.failure_agent is not None:
            set_(self, "failure_agent", int(self.failure_agent))
        try:
            set_(self, "failure_time", number("failure_time", self.failure_time, minimum=0.0,
                                              finite=False))  # fmt: skip
        except ValueError:
            raise ValueError(
                f"failure_time: must be a number >= 0 s (inf: never), got {self.failure_time!r}"
            ) from None
        for name in ("max_deformation", "min_separation", "max_roll"):
            allow_zero = name == "min_separation"
            set_(self, name, _positive(name, getattr(self, name), allow_zero=allow_zero))
        for name in (
            "observe_configuration",
            "observe_attitude",
            "observe_time",
            "observe_velocity_error_integral",
        ):
            set_(self, name, flag(name, getattr(self, name)))
        # Validates `substeps` against the resolution bound (raises ValueError if too few)
        # and keeps the count, which n_substeps reads: an attribute, not a field, so that
        # fields(), asdict(), ==, hash and repr see the same fields as before.
        set_(self, "_n_substeps", resolve_substeps(self.substep_inputs, self.substeps))

    # --- derived views ------------------------------------------------------------------
    @property
    def payload_mass_range(self) -> tuple[float, float]:
        """(low, high) payload mass in kg; equal for a fixed mass."""
        return _range("payload_mass", self.payload_mass)

    @property
    def coordinates(self) -> tuple[int, int, int]:
        """The coordinates of q the partial inverse moves (inverse_coordinates resolved)."""
        if self.inverse_coordinates is not None:
            return self.inverse_coordinates
        return (0, 1, 5) if self.action_mode == "velocity" else (0, 1, 2)

    @property
    def action_scale(self) -> float:
        """Physical units per unit of normalized action: v_max (m/s) or f_max (N)."""
        return self.v_max if self.action_mode == "velocity" else self.f_max

    @property
    def substep_inputs(self) -> SubstepInputs:
        """What the sub-step bounds of physics.integration read of this config."""
        return SubstepInputs(
            dt=self.dt,
            velocity_level=self.action_mode == "velocity",
            contact_model=self.contact_model,
            stiffness=self.stiffness,
            stiffness_scale=self.stiffness_scale_range[1],
            max_deformation=self.max_deformation,
            payload_mass=self.payload_mass_range[0],
            agent_mass=self.agent_mass,
            coordinates=self.coordinates,
            link_vectors=self.link_vectors,
            v_max=self.v_max,
            max_damping=self.max_damping,
        )

    @property
    def n_substeps(self) -> int:
        """Physics sub-steps per control step, derived or validated on construction (see
        physics.integration.resolve_substeps)."""
        return self._n_substeps

    def replace(self, **overrides: Any) -> TransportConfig:
        """A copy with `overrides` applied; an unknown keyword raises ValueError."""
        check_known_fields(overrides)
        return dataclasses.replace(self, **overrides)


def check_known_fields(overrides: dict[str, Any]) -> None:
    """Raise ValueError naming any keyword that is not a TransportConfig field."""
    known = {f.name for f in dataclasses.fields(TransportConfig)}
    unknown = sorted(set(overrides) - known)
    if unknown:
        raise ValueError(f"unknown configuration keyword(s) {unknown}; known: {sorted(known)}")


def as_schedule(value: Any) -> VelocitySchedule:
    """A VelocitySchedule from a schedule, a kind name, a dict of its fields or a 3-vector."""
    if isinstance(value, VelocitySchedule):
        return value
    if isinstance(value, str):
        return VelocitySchedule(kind=value)
    if isinstance(value, dict):
        known = {f.name for f in dataclasses.fields(VelocitySchedule)}
        unknown = sorted(set(value) - known)
        if unknown:
            raise ValueError(
                f"desired_velocity: unknown field(s) {unknown}; known: {sorted(known)}"
            )
        return VelocitySchedule(**value)
    try:
        return VelocitySchedule(kind="constant", velocity=tuple(np.asarray(value, dtype=float)))
    except (TypeError, ValueError) as exc:
        raise ValueError(
            "desired_velocity: expected a VelocitySchedule, a kind name, a dict or a "
            f"constant 3-vector (m/s), got {value!r}"
        ) from exc


def _positive(name: str, value: Any, *, allow_zero: bool = False) -> float:
    """`value` as a float: a finite real number > 0 (>= 0 with allow_zero)."""
    return number(name, value, minimum=0.0, strict=not allow_zero)


def _all_positive(name: str, values: tuple) -> None:
    if any(v <= 0.0 for v in values):
        raise ValueError(f"{name}: every value must be > 0, got {values!r}")
