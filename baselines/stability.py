"""Linear stability of the adaptive law's closed loop: in continuous time and sampled at dt.

The controller acts once per control period dt on the sampled observation, and the env holds
its command over the period (zero-order hold) while the physics runs on finer sub-steps. A
loop that decays in continuous time can grow once sampled: sampled velocity feedback damps a
lightly damped mode of frequency omega by about sin(omega dt) / (omega dt) of its continuous
damping, which turns negative for omega dt in (pi, 2 pi) (mod 2 pi). With the authors' stiff
spring (k = 2.5e5 N/m) the payload bounces at about 1000 rad/s, 10 rad per control step of
0.01 s. More physics sub-steps change nothing: they resolve the same held command.

Model (linearized about the equilibrium, one Cartesian axis, N agents; PAPER.md Sec. 1-5).
Deviations from the equilibrium, velocities relative to v_d: deformations z_i = x_i - x_c -
r_i (m), the payload velocity v_c (m/s), the estimates Mhat_i (kg) and, in force mode, the
agents' velocities v_i (m/s). Linear springs f_i = k_i z_i, payload M_c v_c' = sum_i k_i z_i.

- force mode (8), (14): m_i v_i' = F_i - k_i z_i, F_i = -Gamma_i v_i + g Mhat_i, z_i' = v_i - v_c;
- velocity mode (54): x_i' = u_i = K_i (g Mhat_i - k_i z_i), z_i' = u_i - v_c;
- estimate (13), corrected: Mhat_i' = -gamma_i g xi_iz, xi_iz the observed velocity error
  (printed: Mhat_i' = +gamma_i xi_iz).

Sampled at dt as the env and AdaptiveController run it: the command of sample k is held over
[t_k, t_k + dt] (the plant's exact zero-order-hold transition), the estimate takes one explicit
Euler step Mhat[k+1] = Mhat[k] - dt gamma g xi[k] after the command used Mhat[k], and the
observed velocity is the state v_i[k] in force mode but, in velocity mode, the velocity the
previous command realized, u_i[k-1] (one step of delay, a state of the sampled loop).

The vertical axis carries the estimates; the horizontal axes are the same loop without them
(constant squeeze setpoints). Neutral modes are removed: with deformation coordinates the
common translation is gone, and the vertical equilibria form an (N-1)-dimensional subspace
(only the sum of the estimates is fixed, Proposition 1): eigenvalue 0, or 1 when sampled. The
rates are those of the loop on the quotient by it. Assumed: the commanded velocity is
realized (J_s invertible; force mode's default (x, y, z) coordinates make J_s = I), no
clipping at v_max / f_max, linear springs, R_c = I.

    >>> from calt_env import scenarios
    >>> growth = loop_growth(scenarios.make("paper-5.1", action_mode="force", stiffness=2.5e5))
    >>> round(growth.sampled, 3), round(growth.continuous, 3)
    (0.021, -0.267)

`python -m calt_env.baselines.stability` prints the figures of docs/paper.md. The model's
matrices (A, Phi) and the zero-order hold's matrix exponential are in loop_model.py.
"""

from __future__ import annotations

import functools
import math
import warnings
from dataclasses import dataclass
from typing import Any

import numpy as np

from calt_env.baselines.gains import DEFAULT_FORCE_GAIN, DEFAULT_VELOCITY_GAIN, default_gamma
from calt_env.baselines.loop_model import loop_matrices
from calt_env.config import ACTION_MODES, GRAVITY, TransportConfig
from calt_env.task import TaskSpec

SIGNS = ("corrected", "printed")
# A sampled rate above this (1/s) counts as growth: round-off in the rates is far below it,
# and a mode growing slower (a time constant of 11 days) does not matter in an episode.
GROWTH_TOLERANCE = 1e-6


class SampledLoopUnstableWarning(RuntimeWarning):
    """The adaptive loop sampled at the control period grows while its continuous-time
    model decays: the env's results then show the sampling, not the paper's law."""


@dataclass(frozen=True)
class LoopGrowth:
    """Growth rates (1/s) of the linearized closed loop; negative: it decays.

    continuous: max real part of the continuous-time eigenvalues (neutral modes removed);
    sampled: ln(spectral radius) / dt of the loop sampled at dt;
    axis: "vertical" or "horizontal", the axis of the fastest-growing sampled mode;
    multiplier: that sampled mode's eigenvalue (complex; |multiplier| = e^(sampled dt));
    frequency: |Im lambda| (rad/s) of the continuous mode lambda whose e^(lambda dt) is
      closest to it (0: a real mode; a heuristic match where dt is far from small);
    vertical, horizontal: (continuous, sampled) per axis;
    and the parameters they hold for: action_mode, dt (s), gain (N,) K_i in m/(s N) or
    Gamma_i in N s/m, gamma (N,), stiffness (N,) N/m, agent_mass (N,) kg, payload_mass kg.
    """

    continuous: float
    sampled: float
    axis: str
    multiplier: complex
    frequency: float
    vertical: tuple[float, float]
    horizontal: tuple[float, float]
    action_mode: str
    dt: float
    gain: tuple[float, ...]
    gamma: tuple[float, ...]
    stiffness: tuple[float, ...]
    agent_mass: tuple[float, ...]
    payload_mass: float
    gravity: float
    sign: str

    @property
    def only_sampled_grows(self) -> bool:
        """The sampled loop grows while the continuous one decays (what the warning flags)."""
        return self.sampled > GROWTH_TOLERANCE and self.continuous < 0.0


def linear_loop_growth(
    action_mode: str,
    dt: float,
    gain: float | np.ndarray,
    gamma: float | np.ndarray,
    stiffness: float | np.ndarray,
    agent_mass: float | np.ndarray,
    payload_mass: float,
    gravity: float = GRAVITY,
    sign: str = "corrected",
    n_agents: int | None = None,
) -> LoopGrowth:
    """Growth rates of the linearized loop for explicit parameters (about 1 ms, then cached).

    action_mode "velocity" (gain K_i, m/(s N)) or "force" (gain Gamma_i, N s/m); dt the control
    period (s); gamma_i the adaptation gains of Mhat_i' = -gamma_i g xi_iz (kg s^2 / m^2);
    stiffness k_i (N/m); agent_mass m_i (kg, force mode only); payload_mass M_c (kg); per-agent
    values are scalars or (N,), N = n_agents or their common length.
    """
    if action_mode not in ACTION_MODES:
        raise ValueError(f"action_mode: must be one of {ACTION_MODES}, got {action_mode!r}")
    if sign not in SIGNS:
        raise ValueError(f"sign: must be one of {SIGNS}, got {sign!r}")
    lengths = {np.size(v) for v in (gain, gamma, stiffness, agent_mass) if np.ndim(v)}
    n_agents = max(lengths, default=1) if n_agents is None else n_agents
    if n_agents < 1 or lengths - {n_agents}:
        raise ValueError(f"per-agent values: lengths {sorted(lengths)} differ (N = {n_agents})")
    per_agent = {}
    for name, value in (("gain", gain), ("gamma", gamma), ("stiffness", stiffness),
                        ("agent_mass", agent_mass)):  # fmt: skip
        arr = np.broadcast_to(np.asarray(value, dtype=float), (n_agents,))
        if not (np.all(np.isfinite(arr)) and np.all(arr > 0.0)):
            raise ValueError(f"{name}: must be finite and > 0, got {value!r}")
        per_agent[name] = tuple(float(x) for x in arr)
    for name, value in (("dt", dt), ("payload_mass", payload_mass), ("gravity", gravity)):
        if not (math.isfinite(value) and value > 0.0):
            raise ValueError(f"{name}: must be finite and > 0, got {value!r}")
    return _growth(action_mode, float(dt), per_agent["gain"], per_agent["gamma"],
                   per_agent["stiffness"], per_agent["agent_mass"], float(payload_mass),
                   float(gravity), sign)  # fmt: skip


def loop_growth(
    plant: TransportConfig | TaskSpec,
    gain: float | np.ndarray | None = None,
    gamma: float | np.ndarray | None = None,
    *,
    sign: str = "corrected",
    stiffness: float | np.ndarray | None = None,
    agent_mass: float | np.ndarray | None = None,
    payload_mass: float | None = None,
) -> LoopGrowth:
    """Growth rates of the adaptive loop of a task, with the controller's gain and gamma.

    plant: a TransportConfig, or the TaskSpec the controller gets in reset. A TaskSpec holds
    no stiffness or masses: they come from its `config` attribute if it has one, else from
    the keywords stiffness (N/m), agent_mass (kg, force mode) and payload_mass (kg), which a
    TransportConfig does not take. gain: K_i or Gamma_i, gamma: gamma_i (scalar or (N,));
    None gives AdaptiveController's defaults. A config's randomized payload mass and
    stiffness factor are evaluated at the corners of their ranges: the result is the corner
    whose sampled loop grows fastest among those whose continuous loop decays (else the
    fastest overall). The linear spring only (ValueError for contact_model="stiffening").
    """
    config = plant if isinstance(plant, TransportConfig) else getattr(plant, "config", None)
    explicit = {"stiffness": stiffness, "agent_mass": agent_mass, "payload_mass": payload_mass}
    if config is not None:
        given = [name for name, value in explicit.items() if value is not None]
        if given:
            raise ValueError(
                f"{', '.join(given)}: taken from the config; use config.replace(...) instead"
            )
        if config.contact_model != "linear":
            raise ValueError(
                f"contact_model: the linear analysis covers the linear spring only, got "
                f"{config.contact_model!r}"
            )
        spec = TaskSpec.from_config(config) if isinstance(plant, TransportConfig) else plant
    else:
        spec = plant
        missing = [
            name
            for name, value in explicit.items()
            if value is None and not (name == "agent_mass" and spec.action_mode == "velocity")
        ]
        if missing:
            raise ValueError(
                f"{', '.join(missing)}: a TaskSpec holds no plant parameters; pass them, "
                f"or a TransportConfig"
            )
    N = spec.n_agents
    if gain is None:
        gain = DEFAULT_VELOCITY_GAIN if spec.action_mode == "velocity" else DEFAULT_FORCE_GAIN
    gamma = default_gamma(N) if gamma is None else gamma
    if config is None:
        corners = [(stiffness, 6.0 if agent_mass is None else agent_mass, payload_mass)]
    else:
        k = np.asarray(config.stiffness, dtype=float)
        corners = [
            (k * scale, config.agent_mass, mass)
            for mass in sorted(set(config.payload_mass_range))
            for scale in sorted(set(config.stiffness_scale_range))
        ]
    results = [
        linear_loop_growth(spec.action_mode, spec.dt, gain, gamma, k_i, m_i, mass,
                           spec.gravity, sign, n_agents=N)
        for k_i, m_i, mass in corners
    ]  # fmt: skip
    flagged = [r for r in results if r.only_sampled_grows]
    return max(flagged or results, key=lambda r: r.sampled)


def check_sampled_loop(
    spec: TaskSpec,
    gain: float | np.ndarray,
    gamma: float | np.ndarray,
    sign: str = "corrected",
    plant: TransportConfig | None = None,
    stacklevel: int = 3,
) -> LoopGrowth | None:
    """Warn (SampledLoopUnstableWarning, once) when the loop sampled at spec.dt grows while
    the continuous one decays. AdaptiveController.reset calls it.

    The plant is `plant`, else spec.config if the spec has one; without either (a TaskSpec
    holds no stiffness), with the stiffening spring, or for a spec of fewer agents than the
    plant's (a controller of some agents only, beside others it cannot model) nothing is
    checked and None returned.
    Returns the LoopGrowth checked. stacklevel: as warnings.warn's (3 names reset's caller).
    """
    config = plant if plant is not None else getattr(spec, "config", None)
    if config is None or config.contact_model != "linear" or config.n_agents != spec.n_agents:
        return None
    growth = loop_growth(config, gain, gamma, sign=sign)
    if growth.only_sampled_grows:
        warnings.warn(unstable_message(growth), SampledLoopUnstableWarning, stacklevel=stacklevel)
    return growth


def unstable_message(growth: LoopGrowth) -> str:
    """What the warning says: the rates, the parameters, the growing mode, and what helps."""
    g = growth
    name = "K" if g.action_mode == "velocity" else "Gamma"
    unit = "m/(s N)" if g.action_mode == "velocity" else "N s/m"
    lower = _with(g, gain=tuple(x / 10.0 for x in g.gain))
    text = (
        f"the adaptive loop sampled at the control period dt = {g.dt:g} s grows at "
        f"{g.sampled:+.3g} 1/s while its continuous-time model decays at {g.continuous:+.3g} "
        f"1/s ({g.action_mode} mode, {name} = {_values(g.gain)} {unit}, stiffness k = "
        f"{_values(g.stiffness)} N/m, payload {g.payload_mass:g} kg). "
    )
    if g.frequency > 0.0:
        text += (
            f"The growing mode ({g.axis} axis) oscillates at {g.frequency:.4g} rad/s, "
            f"{g.frequency * g.dt:.3g} rad per control step: sampled feedback damps a mode "
            f"at omega by about sin(omega dt) / (omega dt) of its continuous damping. "
        )
    else:
        text += (
            f"The growing mode ({g.axis} axis) has the sampled multiplier "
            f"{g.multiplier.real:+.3g}{g.multiplier.imag:+.3g}j: the held command "
            f"overshoots within one step. "
        )
    text += (
        f"More physics sub-steps do not help: the controller acts once per dt. At {name} / 10 "
        f"the sampled loop {_verb(lower.sampled)} at {lower.sampled:+.3g} 1/s"
    )
    if g.frequency > 0.0:
        dt = 0.5 * math.pi / g.frequency  # omega dt = pi / 2: the sampled damping is largest
        fine = _with(g, dt=dt)
        text += f"; at dt = {dt:.3g} s (omega dt = pi/2) it {_verb(fine.sampled)} at "
        text += f"{fine.sampled:+.3g} 1/s; a softer spring lowers omega"
    return text + "."


def _verb(rate: float) -> str:
    return "grows" if rate > GROWTH_TOLERANCE else "decays"


def _with(growth: LoopGrowth, **changes: Any) -> LoopGrowth:
    """The growth rates of the same loop with some parameters changed."""
    fields = {name: getattr(growth, name) for name in (
        "action_mode", "dt", "gain", "gamma", "stiffness", "agent_mass", "payload_mass",
        "gravity", "sign")}  # fmt: skip
    fields.update(changes)
    return _growth(**fields)


def _values(values: tuple[float, ...]) -> str:
    """One number if the agents share it, else the tuple."""
    if len(set(values)) == 1:
        return f"{values[0]:g}"
    return "(" + ", ".join(f"{v:g}" for v in values) + ")"


@functools.lru_cache(maxsize=512)
def _growth(
    action_mode: str,
    dt: float,
    gain: tuple[float, ...],
    gamma: tuple[float, ...],
    stiffness: tuple[float, ...],
    agent_mass: tuple[float, ...],
    payload_mass: float,
    gravity: float,
    sign: str,
) -> LoopGrowth:
    args = (action_mode, dt, np.array(gain), np.array(gamma), np.array(stiffness),
            np.array(agent_mass), payload_mass, gravity, sign)  # fmt: skip
    axes = {}
    for axis, adapt in (("vertical", True), ("horizontal", False)):
        A, Phi = loop_matrices(*args, adapt=adapt)
        lam = np.linalg.eigvals(A)
        mu = np.linalg.eigvals(Phi)
        with np.errstate(divide="ignore"):
            rates = np.log(np.abs(mu)) / dt
        j = int(np.argmax(rates))
        # the continuous mode that maps closest to the dominant sampled one
        closest = lam[np.argmin(np.abs(np.exp(lam * dt) - mu[j]))] if lam.size else 0.0
        freq = abs(closest.imag) if abs(closest.imag) > 1e-9 * abs(closest) else 0.0
        axes[axis] = (float(lam.real.max(initial=-np.inf)), float(rates[j]), freq, complex(mu[j]))
    axis = max(axes, key=lambda a: axes[a][1])
    return LoopGrowth(
        continuous=max(v[0] for v in axes.values()),
        sampled=axes[axis][1],
        axis=axis,
        multiplier=axes[axis][3],
        frequency=float(axes[axis][2]),
        vertical=axes["vertical"][:2],
        horizontal=axes["horizontal"][:2],
        action_mode=action_mode,
        dt=dt,
        gain=gain,
        gamma=gamma,
        stiffness=stiffness,
        agent_mass=agent_mass,
        payload_mass=payload_mass,
        gravity=gravity,
        sign=sign,
    )


def report() -> str:
    """The figures docs/paper.md quotes: paper-5.1 (agents 6 kg, payload 0.5 kg, gamma =
    (0.6, 0.4)) at dt = 0.01 s, with the defaults and with the authors' stiffness."""
    from calt_env import scenarios

    stiff = {"stiffness": 2.5e5}
    rows = [
        ("velocity, K = 0.1, k = 100", {}, None),
        ("force, Gamma = 80, k = 100", {"action_mode": "force"}, None),
        ("velocity, K = 0.1, k = 2.5e5", stiff, None),
        ("force, Gamma = 80, k = 2.5e5", {"action_mode": "force", **stiff}, None),
        ("force, Gamma = 8, k = 2.5e5", {"action_mode": "force", **stiff}, 8.0),
        ("force, Gamma = 80, k = 2.5e5, dt = 1.5 ms",
         {"action_mode": "force", **stiff, "dt": 0.0015}, None),
    ]  # fmt: skip
    lines = [
        "growth rates (1/s) of the paper-5.1 loop, dt = 0.01 s unless stated",
        f"{'':<42}{'vertical':>20}{'horizontal':>20}",
        f"{'':<42}{'contin.':>10}{'sampled':>10}{'contin.':>10}{'sampled':>10}  growing mode",
    ]
    for label, overrides, gain in rows:
        r = loop_growth(scenarios.make("paper-5.1", **overrides), gain)
        kind = f"{r.frequency:.4g} rad/s" if r.frequency > 0.0 else "real"
        mode = f"{r.axis}, {kind}" if r.sampled > GROWTH_TOLERANCE else ""
        rates = "".join(f"{x:+10.4f}" for x in (*r.vertical, *r.horizontal))
        lines.append(f"{label:<42}{rates}  {mode}")
    return "\n".join(lines)


if __name__ == "__main__":
    print(report())
