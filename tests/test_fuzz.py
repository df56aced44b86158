"""Hypothesis fuzzing of step(): any action either raises ValueError, leaving the simulation
untouched, or yields finite rewards and finite observations inside their space."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

import calt_env

MODES = ["velocity", "force"]
SETTINGS = settings(
    max_examples=60,
    deadline=None,
    derandomize=True,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
)
_ENVS: dict[tuple, calt_env.TransportParallelEnv] = {}


def _env(mode, scenario="paper-5.1", **kw):
    key = (mode, scenario, tuple(sorted(kw.items())))
    if key not in _ENVS:
        _ENVS[key] = calt_env.parallel_env(scenario, action_mode=mode, **kw)
    return _ENVS[key]


# --- strategies ------------------------------------------------------------------------------
any_float = st.floats(allow_nan=True, allow_infinity=True)
huge_float = st.sampled_from([1e6, -1e6, 1e300, -1e300, 3.4e38, -3.4e38, 5e-324, -0.0])
float_elem = st.one_of(any_float, huge_float, st.floats(-2.0, 2.0))
numeric_dtypes = st.sampled_from(
    [np.float64, np.float32, np.float16, np.int64, np.int8, np.uint8, np.uint64, np.bool_]
)
shapes_3 = st.just((3,))
any_shape = hnp.array_shapes(min_dims=0, max_dims=3, min_side=0, max_side=4)


def _elements(dtype):
    """Array elements: for float dtypes every value of that width (NaN, inf, extremes)."""
    if np.dtype(dtype).kind != "f":
        return None
    bits = np.dtype(dtype).itemsize * 8
    return st.one_of(st.floats(width=bits), st.floats(-2.0, 2.0, width=bits))


def _array(dtype_strategy, shape_strategy):
    return dtype_strategy.flatmap(lambda dt: hnp.arrays(dt, shape_strategy, elements=_elements(dt)))


action_value = st.one_of(
    _array(numeric_dtypes, shapes_3),  # right shape, every dtype, NaN/inf/huge
    _array(numeric_dtypes, any_shape),  # wrong shapes
    st.lists(float_elem, min_size=0, max_size=5),  # sequences, right and wrong length
    st.tuples(float_elem, float_elem, float_elem),
    st.lists(st.lists(float_elem, min_size=3, max_size=3), min_size=1, max_size=2),  # nested
    st.lists(st.integers(-(2**62), 2**62), min_size=3, max_size=3),
    float_elem,  # scalars
    st.text(max_size=5),
    st.lists(st.one_of(st.text(max_size=3), st.none(), float_elem), min_size=3, max_size=3),
    st.sampled_from([None, b"abc", {1, 2, 3}, object(), {"x": 1.0}, np.array("1.0")]),
)


def _snapshot(env):
    s = env.sim
    return [
        s.time.copy(),
        s.steps.copy(),
        s.q.copy(),
        s.payload_position.copy(),
        s.payload_velocity.copy(),
        s.contact_force.copy(),
    ]


def _step_checked(env, actions):
    """Step once; assert the documented outcome. Returns True when the step was accepted."""
    before = _snapshot(env)
    live = list(env.agents)
    try:
        obs, rewards, terms, truncs, infos = env.step(actions)
    except ValueError:
        for x, y in zip(before, _snapshot(env)):
            assert np.array_equal(x, y), "a rejected action changed the simulation"
        assert env.agents == live
        return False
    assert set(obs) == set(env.possible_agents)
    for agent, o in obs.items():
        space = env.observation_space(agent)
        assert o.dtype == np.float32 and o.shape == space.shape
        assert np.all(np.isfinite(o)), f"{agent}: {o}"
        assert space.contains(o)
    assert set(rewards) == set(live)
    assert all(np.isfinite(r) for r in rewards.values()), rewards
    assert len(set(terms.values())) == 1 and len(set(truncs.values())) == 1
    state = env.state()
    assert np.all(np.isfinite(state)) and env.state_space.contains(state)
    if not env.agents:
        env.reset(seed=1)
    return True


# --- per-agent action values ------------------------------------------------------------------
@pytest.mark.parametrize("mode", MODES)
@SETTINGS
@given(data=st.data())
def test_fuzz_action_values(mode, data):
    env = _env(mode)
    env.reset(seed=0)
    n_steps = data.draw(st.integers(1, 4), label="n_steps")
    for _ in range(n_steps):
        actions = {a: data.draw(action_value, label=f"action[{a}]") for a in env.possible_agents}
        _step_checked(env, actions)


@pytest.mark.parametrize("mode", MODES)
@SETTINGS
@given(values=st.lists(action_value, min_size=4, max_size=4))
def test_fuzz_ring_four_agents(mode, values):
    env = _env(mode, "ring", n_agents=4)
    env.reset(seed=0)
    _step_checked(env, dict(zip(env.possible_agents, values)))


@pytest.mark.parametrize("mode", MODES)
@SETTINGS
@given(value=st.lists(st.integers(), min_size=3, max_size=3))
@example(value=[10**400, 0, 0])
def test_fuzz_python_int_actions(mode, value):
    """Python ints of any size: ValueError or a finite step (never OverflowError)."""
    env = _env(mode)
    env.reset(seed=0)
    _step_checked(env, {a: value for a in env.possible_agents})


# --- the actions container ------------------------------------------------------------------
agent_key = st.one_of(
    st.sampled_from(["am_0", "am_1", "am_2", "AM_0", "am_0 ", ""]), st.text(max_size=4)
)


@pytest.mark.parametrize("mode", MODES)
@SETTINGS
@given(
    actions=st.one_of(
        st.dictionaries(agent_key, st.lists(st.floats(-1, 1), min_size=3, max_size=3), max_size=4),
        st.lists(st.lists(st.floats(-1, 1), min_size=3, max_size=3), max_size=3),
        st.none(),
        st.floats(),
        st.text(max_size=4),
    )
)
def test_fuzz_actions_container(mode, actions):
    env = _env(mode)
    env.reset(seed=0)
    valid_keys = isinstance(actions, dict) and set(actions) == set(env.possible_agents)
    accepted = _step_checked(env, actions)
    assert accepted == valid_keys, f"accepted={accepted} for {actions!r}"


# --- clipping as a property -----------------------------------------------------------------
@pytest.mark.parametrize("mode", MODES)
@SETTINGS
@given(
    seq=st.lists(
        hnp.arrays(np.float64, (2, 3), elements=st.floats(-1e9, 1e9)), min_size=1, max_size=4
    )
)
def test_fuzz_clipping_equivalence(mode, seq):
    """Any finite action gives exactly the next state of its clip to [-1, 1]."""
    raw, clipped = _env(mode), _env(mode, "paper-5.1", max_steps=200)
    raw.reset(seed=0)
    clipped.reset(seed=0)
    for a in seq:
        if not raw.agents:
            break
        obs_r, rew_r, *_ = raw.step({"am_0": a[0], "am_1": a[1]})
        obs_c, rew_c, *_ = clipped.step(
            {"am_0": np.clip(a[0], -1, 1), "am_1": np.clip(a[1], -1, 1)}
        )
        assert np.array_equal(raw.sim.q, clipped.sim.q)
        for agent in raw.possible_agents:
            assert np.array_equal(obs_r[agent], obs_c[agent])
            assert rew_r[agent] == rew_c[agent]
