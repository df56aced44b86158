"""Named scenarios: complete TransportConfigs, each open to keyword overrides.

>>> from calt_env import scenarios
>>> scenarios.names()
('paper-5.1', 'paper-5.2', 'ring', 'randomized')
>>> cfg = scenarios.make("ring", n_agents=6, payload_mass=(0.2, 2.0))
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import numpy as np

from calt_env.config import TransportConfig, check_known_fields
from calt_env.schedules import VelocitySchedule


def _paper_5_1(**overrides: Any) -> TransportConfig:
    """Sec. 5.1: two AMs, linear spring k = 100 N/m, 0.5 kg payload, v_d = (0.2, 0, 0) m/s."""
    _require_two_agents("paper-5.1", overrides)
    base = TransportConfig(desired_velocity=VelocitySchedule("constant", (0.2, 0.0, 0.0)))
    return base.replace(**overrides)


def _paper_5_2(**overrides: Any) -> TransportConfig:
    """Sec. 5.2: as 5.1, with the printed turn of v_d from (2, 0, 0) to (0, 2, 0) m/s, 6 s."""
    _require_two_agents("paper-5.2", overrides)
    base = TransportConfig(
        desired_velocity=VelocitySchedule("paper-turn", speed=2.0, turn_start=2.0),
        v_max=3.0,
        f_max=60.0,
        max_steps=600,
    )
    return base.replace(**overrides)


# Ring geometry: every agent uses the paper's agent-2 arm (link 2 along body -y, toward the
# payload), rolled by +0.1 rad, so its end-effector sits this far inward of its quadrotor (m).
_RING_ROLL = 0.1
_RING_REACH = 0.2 * math.cos(_RING_ROLL) - 0.2 * math.sin(_RING_ROLL)
_RING_HEIGHT = 0.7  # m
_RING_SPACING = 0.5  # m, minimum distance between neighbouring quadrotors
_RING_SQUEEZE = 2.0  # N, inward squeeze per agent


def ring_geometry(n_agents: int, squeeze: float = _RING_SQUEEZE) -> dict[str, Any]:
    """Config fields for N agents evenly spaced around the payload, arms pointing at it.

    Agent i sits at angle theta_i = 2 pi i / N with yaw psi_i = theta_i - pi/2, so its body -y
    axis points at the centre. Its squeeze setpoint points inward with `squeeze` N; the mean
    is removed so that sum_i f_ix^d = sum_i f_iy^d = 0 (16) holds by construction.
    """
    theta = 2.0 * np.pi * np.arange(n_agents) / n_agents
    radius = max(0.15 + _RING_REACH, 0.5 * _RING_SPACING / math.sin(math.pi / max(n_agents, 2)))
    q0 = np.zeros((n_agents, 8))
    q0[:, 0], q0[:, 1], q0[:, 2] = radius * np.cos(theta), radius * np.sin(theta), _RING_HEIGHT
    q0[:, 3] = theta - np.pi / 2.0
    q0[:, 5] = _RING_ROLL
    q0[:, 7] = np.pi / 2.0
    inward = -np.stack([np.cos(theta), np.sin(theta)], axis=1)
    setpoints = squeeze * inward
    setpoints -= setpoints.mean(axis=0)
    return {
        "n_agents": n_agents,
        "joint_axes": ((1.0, 0.0, 0.0), (0.0, -1.0, 0.0)),
        "link_vectors": ((0.0, 0.0, -0.2), (0.0, -0.2, 0.0)),
        "initial_q": q0,
        "squeeze_setpoints": setpoints,
        "payload_radius": radius - _RING_REACH,
    }


def _ring(**overrides: Any) -> TransportConfig:
    """N agents (n_agents, 2 to 16; default 4) around a payload of 0.25 N kg, v_d = (0.2, 0, 0)."""
    n = overrides.pop("n_agents", 4)
    if not isinstance(n, (int, np.integer)) or isinstance(n, bool) or not 2 <= n <= 16:
        raise ValueError(f"n_agents: the ring scenario takes an integer from 2 to 16, got {n!r}")
    fields = ring_geometry(int(n))
    fields.update(payload_mass=0.25 * n, max_steps=500)
    check_known_fields(overrides)
    fields.update(overrides)
    return TransportConfig(**fields)


def _randomized(**overrides: Any) -> TransportConfig:
    """Sec. 5.1 geometry with everything randomized per episode: payload mass 0.2-2 kg,
    stiffness x0.5-2, perturbed start, random piecewise v_d (<= 0.3 m/s), force noise."""
    _require_two_agents("randomized", overrides)
    base = TransportConfig(
        payload_mass=(0.2, 2.0),
        stiffness_scale_range=(0.5, 2.0),
        initial_position_noise=0.01,
        initial_angle_noise=0.02,
        initial_deformation_noise=0.005,
        force_noise=0.05,
        desired_velocity=VelocitySchedule("random-piecewise", speed=0.3, segment_duration=1.0),
        max_steps=500,
    )
    return base.replace(**overrides)


def _require_two_agents(name: str, overrides: dict[str, Any]) -> None:
    n = overrides.pop("n_agents", 2)
    if n != 2:
        raise ValueError(
            f"n_agents: scenario {name!r} has the paper's two agents, got {n!r}; "
            "use scenario 'ring' for 2 to 16 agents"
        )


_SCENARIOS: dict[str, Callable[..., TransportConfig]] = {
    "paper-5.1": _paper_5_1,
    "paper-5.2": _paper_5_2,
    "ring": _ring,
    "randomized": _randomized,
}


def names() -> tuple[str, ...]:
    """The names of the registered scenarios."""
    return tuple(_SCENARIOS)


def make(scenario: str | TransportConfig = "paper-5.1", **overrides: Any) -> TransportConfig:
    """The TransportConfig of a named scenario with keyword overrides applied.

    A TransportConfig passes through (with overrides applied). An unknown scenario name or
    keyword raises ValueError naming it.
    """
    if isinstance(scenario, TransportConfig):
        return scenario.replace(**overrides)
    if scenario not in _SCENARIOS:
        raise ValueError(f"scenario: unknown name {scenario!r}; known: {names()}")
    return _SCENARIOS[scenario](**dict(overrides))
