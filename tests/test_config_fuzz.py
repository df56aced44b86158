"""Hypothesis over the whole TransportConfig: every accepted config steps within a time bound,
with finite observations inside their space and bounded rewards; every rejected config
raises ValueError naming a field."""

from __future__ import annotations

import dataclasses
import math
import time

import numpy as np
import pytest
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st

import calt_env
from calt_env import TransportConfig
from calt_env.scenarios import ring_geometry

FIELDS = {f.name for f in dataclasses.fields(TransportConfig)}
STEPS = 3
STEP_BUDGET_S = 2.0  # per config: construction, reset and STEPS steps, kernel compiled
SETTINGS = settings(
    max_examples=80,
    deadline=10_000,  # ms per example; the assertion below is the tighter bound
    derandomize=True,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
)

garbage = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True),
    st.none(),
    st.booleans(),
    st.text(max_size=3),
    st.just([1.0, 2.0]),
    st.integers(-3, 3),
    st.just(np.float32(0.5)),
    st.just({"a": 1}),
)


def _positive(lo, hi):
    return st.one_of(st.floats(lo, hi), st.floats(lo, hi).map(np.float64))


SCALARS = {
    "payload_mass": st.one_of(_positive(0.05, 5.0), st.tuples(st.just(0.2), _positive(0.2, 3))),
    "payload_radius": _positive(0.01, 1.0),
    "gravity": st.floats(0.0, 20.0),
    "agent_mass": _positive(0.5, 20.0),
    "contact_model": st.sampled_from(["linear", "stiffening"]),
    "stiffness": _positive(1.0, 1e6),
    "stiffness_scale_range": st.tuples(st.floats(0.2, 1.0), st.floats(1.0, 3.0)),
    "desired_velocity": st.one_of(
        st.sampled_from(["constant", "paper-turn", "smooth-turn", "random-piecewise"]),
        st.tuples(st.floats(-1, 1), st.floats(-1, 1), st.floats(-1, 1)),
        st.fixed_dictionaries(
            {"kind": st.just("random-piecewise"), "segment_duration": st.floats(0.01, 2.0)}
        ),
    ),
    "action_mode": st.sampled_from(["velocity", "force"]),
    "v_max": _positive(0.01, 100.0),
    "f_max": _positive(0.1, 1e3),
    "inverse_coordinates": st.one_of(st.none(), st.permutations(range(8)).map(lambda p: p[:3])),
    "singular_threshold": _positive(1e-3, 1.0),
    "max_damping": _positive(1e-3, 1.0),
    "dt": _positive(1e-4, 0.1),
    "substeps": st.one_of(st.none(), st.none(), st.integers(1, 3000)),
    "propagator": st.sampled_from(["exact", "rk4"]),
    "max_steps": st.integers(1, 1000),
    "initial_position_noise": st.floats(0.0, 0.1),
    "initial_angle_noise": st.floats(0.0, 0.1),
    "initial_deformation_noise": st.floats(0.0, 0.05),
    "force_noise": st.floats(0.0, 1.0),
    "failure_time": st.one_of(st.floats(0.0, 0.05), st.just(math.inf), st.just(np.float32(0.01))),
    "w_payload_velocity": st.floats(0.0, 10.0),
    "w_agent_velocity": st.floats(0.0, 10.0),
    "w_squeeze": st.floats(0.0, 10.0),
    "w_action": st.floats(0.0, 10.0),
    "termination_penalty": st.floats(0.0, 1e3),
    "max_step_cost": _positive(0.1, 100.0),
    "max_deformation": _positive(0.01, 1.0),
    "min_separation": st.floats(0.0, 0.5),
    "max_roll": _positive(0.1, 3.0),
    "observe_configuration": st.booleans(),
    "observe_attitude": st.booleans(),
    "observe_time": st.booleans(),
    "observe_velocity_error_integral": st.booleans(),
}
# Fields the draw sets apart: n_agents and the per-agent geometry (they must agree).
GEOMETRY = {"n_agents", "joint_axes", "link_vectors", "initial_q", "squeeze_setpoints",
            "payload_initial_position", "failure_agent"}  # fmt: skip
assert set(SCALARS) | GEOMETRY == FIELDS  # every field is drawn


@st.composite
def configs(draw, bad: bool) -> dict:
    """Keyword arguments of a TransportConfig: up to 8 fields drawn from their valid values,
    and with `bad` one field (any, geometry included) given a value of the wrong kind."""
    n = draw(st.sampled_from([2, 3, 4]))
    kw = dict(ring_geometry(n)) if n != 2 or draw(st.booleans()) else {"n_agents": 2}
    names = draw(st.sets(st.sampled_from(sorted(SCALARS)), max_size=8))
    for name in sorted(names):
        kw[name] = draw(SCALARS[name])
    if draw(st.booleans()):
        kw["failure_agent"] = draw(st.integers(0, n - 1))
    if draw(st.integers(0, 4)) == 0:
        kw["payload_initial_position"] = (0.0, 0.0, 0.5)
    if bad:
        kw[draw(st.sampled_from(sorted(FIELDS)))] = draw(garbage)
    return kw


@pytest.fixture(scope="module", autouse=True)
def _compiled():
    env = calt_env.parallel_env("paper-5.1")
    env.reset(seed=0)
    env.step({a: np.zeros(3, np.float32) for a in env.agents})


@SETTINGS
@given(kw=configs(bad=False), seed=st.integers(0, 2**31 - 1))
def test_valid_fields_give_a_config_that_runs_or_an_error_naming_a_field(kw, seed):
    _check(kw, seed)


@SETTINGS
@given(kw=configs(bad=True), seed=st.integers(0, 2**31 - 1))
def test_a_bad_field_gives_an_error_naming_a_field_or_a_config_that_runs(kw, seed):
    _check(kw, seed)


def _check(kw: dict, seed: int) -> None:
    start = time.perf_counter()
    try:
        config = TransportConfig(**kw)
    except ValueError as exc:
        field = str(exc).split(":", 1)[0].split(".", 1)[0]
        assert field in FIELDS, f"{exc} (from {kw})"
        event(f"rejected: {field}")
        return
    event("accepted")
    env = calt_env.parallel_env(config)
    obs, _ = env.reset(seed=seed)
    rng = np.random.default_rng(seed)
    for _ in range(STEPS):
        for agent, o in obs.items():
            assert np.all(np.isfinite(o)) and env.observation_space(agent).contains(o)
        if not env.agents:
            break
        actions = {a: rng.uniform(-1.0, 1.0, 3).astype(np.float32) for a in env.agents}
        obs, rewards, *_ = env.step(actions)
        # a step costs at most max_step_cost; a terminating one also every step left at
        # that cap (at most max_steps) and the termination penalty
        floor = -config.max_step_cost * (config.max_steps + 1) - config.termination_penalty
        floor *= 1.0 + 1e-12  # the kernel sums in another order
        for r in rewards.values():
            assert floor <= r <= 0.0
    assert np.all(np.isfinite(env.state()))
    elapsed = time.perf_counter() - start
    assert elapsed < STEP_BUDGET_S, f"{elapsed:.2f} s for {config.n_substeps} sub-steps: {kw}"
