"""Fault cases: bad actions, calls out of order, determinism, and every termination reason."""

from __future__ import annotations

import pickle

import numpy as np
import pytest

import calt_env
from calt_env import scenarios
from calt_env.batch import TransportBatch
from calt_env.task import REASONS

MODES = ["velocity", "force"]


def _snapshot(env):
    s = env.sim
    return {
        "time": s.time.copy(),
        "steps": s.steps.copy(),
        "q": s.q.copy(),
        "payload_position": s.payload_position.copy(),
        "payload_velocity": s.payload_velocity.copy(),
        "contact_force": s.contact_force.copy(),
        "ee_velocity": s.ee_velocity.copy(),
        "attached": s.attached.copy(),
        "stiffness": s.params.stiffness.copy(),
        "velocity_error_integral": s.velocity_error_integral.copy(),
        "rng": str(env.batch.rng.bit_generator.state),
    }


def _assert_unchanged(env, before):
    after = _snapshot(env)
    for key, value in before.items():
        assert np.array_equal(after[key], value), f"sim.{key} changed by a rejected step"


def _valid(env, value=(0.1, -0.2, 0.3)):
    return {a: np.array(value, dtype=np.float32) for a in env.possible_agents}


def _started(mode="velocity", scenario="paper-5.1", **kw):
    env = calt_env.parallel_env(scenario, action_mode=mode, **kw)
    env.reset(seed=0)
    env.step(_valid(env))  # not at the initial state, so "unchanged" is meaningful
    return env


# --- bad action values -----------------------------------------------------------------------
# Sensor noise draws from the Generator and a failing agent lets go at the step's start: a
# rejected step must do neither.
SIDE_EFFECTS = [{}, {"force_noise": 0.3}, {"failure_agent": 1, "failure_time": 0.0}]


@pytest.mark.parametrize("mode", MODES)
@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
@pytest.mark.parametrize("which", [0, 1])
@pytest.mark.parametrize("extra", SIDE_EFFECTS, ids=["plain", "noise", "failure"])
def test_non_finite_action_rejected_before_integration(mode, bad, which, extra):
    env = _started(mode, **extra)
    env.sim.attached[:] = True  # undo the first step's failure, so a second one would show
    env.sim.params.stiffness[:] = np.asarray(env.config.stiffness)
    before = _snapshot(env)
    actions = _valid(env)
    agent = env.possible_agents[which]
    actions[agent] = np.array([0.0, bad, 0.0])
    with pytest.raises(ValueError, match=agent):
        env.step(actions)
    _assert_unchanged(env, before)
    assert env.agents == env.possible_agents
    # the env is still usable and the rejected step left no trace
    ref = _started(mode, **extra)
    ref.sim.attached[:] = True
    ref.sim.params.stiffness[:] = np.asarray(ref.config.stiffness)
    obs, rew, *_ = env.step(_valid(env))
    obs_ref, rew_ref, *_ = ref.step(_valid(ref))
    for a in env.possible_agents:
        assert np.array_equal(obs[a], obs_ref[a])
        assert rew[a] == rew_ref[a]


@pytest.mark.parametrize("mode", MODES)
@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_out_of_range_action_is_clipped(mode, sign):
    huge, unit = _started(mode), _started(mode)
    big = {a: np.array([sign * 1e6, -sign * 1e6, 5.0]) for a in huge.possible_agents}
    one = {a: np.array([sign * 1.0, -sign * 1.0, 1.0]) for a in unit.possible_agents}
    obs_h, rew_h, term_h, trunc_h, _ = huge.step(big)
    obs_u, rew_u, term_u, trunc_u, _ = unit.step(one)
    for key, value in _snapshot(unit).items():
        assert np.array_equal(_snapshot(huge)[key], value), key
    for a in huge.possible_agents:
        assert np.array_equal(obs_h[a], obs_u[a])
        assert rew_h[a] == rew_u[a]
    assert term_h == term_u and trunc_h == trunc_u


def test_clipping_is_per_component():
    """An in-range component is not scaled down when another one is clipped."""
    env_a, env_b = _started(), _started()
    env_a.step({a: np.array([3.0, 0.25, 0.0]) for a in env_a.possible_agents})
    env_b.step({a: np.array([1.0, 0.25, 0.0]) for a in env_b.possible_agents})
    assert np.array_equal(env_a.sim.q, env_b.sim.q)


@pytest.mark.parametrize(
    "shape", [(), (2,), (4,), (1, 3), (3, 1), (2, 3), (0,)], ids=lambda s: str(s)
)
def test_wrong_shape_rejected(shape):
    env = _started()
    before = _snapshot(env)
    actions = _valid(env)
    actions["am_1"] = np.zeros(shape)
    with pytest.raises(ValueError, match="am_1"):
        env.step(actions)
    _assert_unchanged(env, before)


@pytest.mark.parametrize("bad", ["abc", [1.0, "x", 2.0], {1, 2, 3}, object()], ids=repr)
def test_non_numeric_action_rejected(bad):
    env = _started()
    before = _snapshot(env)
    actions = _valid(env)
    actions["am_0"] = bad
    with pytest.raises(ValueError, match="am_0"):
        env.step(actions)
    _assert_unchanged(env, before)


def test_huge_python_int_action_raises_value_error():
    """A Python int too large for float64 is an invalid action like any other: ValueError
    (naming the agent), not an OverflowError escaping from np.asarray."""
    env = _started()
    before = _snapshot(env)
    actions = _valid(env)
    actions["am_0"] = [10**400, 0, 0]
    with pytest.raises(ValueError, match="am_0"):
        env.step(actions)
    _assert_unchanged(env, before)


def test_complex_action_rejected_like_complex_list():
    """A complex list is rejected as non-numeric; a complex ndarray must not be accepted by
    silently dropping its imaginary part."""
    env = _started()
    actions = _valid(env)
    actions["am_0"] = [0.5j, 0.0, 0.0]
    with pytest.raises(ValueError, match="am_0"):
        env.step(actions)
    before = _snapshot(env)
    actions["am_0"] = np.array([0.5 + 0.5j, 0.0, 0.0])
    with pytest.raises(ValueError, match="am_0"):
        env.step(actions)
    _assert_unchanged(env, before)


# --- bad action keys -------------------------------------------------------------------------
def test_missing_agent_key_rejected():
    env = _started()
    before = _snapshot(env)
    actions = _valid(env)
    del actions["am_1"]
    with pytest.raises(ValueError, match="am_1"):
        env.step(actions)
    _assert_unchanged(env, before)


def test_unknown_agent_key_rejected():
    env = _started()
    before = _snapshot(env)
    actions = _valid(env)
    actions["intruder_7"] = np.zeros(3)
    with pytest.raises(ValueError, match="intruder_7"):
        env.step(actions)
    _assert_unchanged(env, before)


@pytest.mark.parametrize("bad", [None, [np.zeros(3), np.zeros(3)], np.zeros((2, 3)), 0.0])
def test_non_dict_actions_rejected(bad):
    env = _started()
    before = _snapshot(env)
    with pytest.raises(ValueError):
        env.step(bad)
    _assert_unchanged(env, before)


# --- call order ------------------------------------------------------------------------------
def test_step_before_reset_raises():
    env = calt_env.parallel_env("paper-5.1")
    for _ in range(2):
        with pytest.raises((RuntimeError, ValueError)):
            env.step(_valid(env))
    env.reset(seed=0)
    obs, *_ = env.step(_valid(env))
    assert set(obs) == set(env.possible_agents)


@pytest.mark.parametrize("mode", MODES)
def test_step_after_episode_end_raises_until_reset(mode):
    env = calt_env.parallel_env("paper-5.1", action_mode=mode, max_steps=3)
    env.reset(seed=0)
    for _ in range(3):
        _, _, _, truncs, _ = env.step(_valid(env))
    assert all(truncs.values()) and env.agents == []
    before = _snapshot(env)
    for _ in range(2):
        with pytest.raises((RuntimeError, ValueError)):
            env.step(_valid(env))
        with pytest.raises((RuntimeError, ValueError)):
            env.step({})
    _assert_unchanged(env, before)
    env.reset(seed=0)
    assert env.agents == env.possible_agents
    _, _, terms, truncs, _ = env.step(_valid(env))
    assert not any(terms.values()) and not any(truncs.values())


def test_step_after_termination_raises():
    env = calt_env.parallel_env("paper-5.1")
    env.reset(seed=0)
    apart = {"am_0": np.array([0.0, -1.0, 0.0]), "am_1": np.array([0.0, 1.0, 0.0])}
    while env.agents:
        _, _, terms, _, _ = env.step(apart)
    assert all(terms.values())
    with pytest.raises((RuntimeError, ValueError)):
        env.step(apart)


# --- determinism -----------------------------------------------------------------------------
def _rollout(seed, mode, n_steps=150):
    env = calt_env.parallel_env("randomized", action_mode=mode)
    obs, _ = env.reset(seed=seed)
    rng = np.random.default_rng(1234)  # the same action sequence for every env seed
    observations = [np.stack([obs[a] for a in env.possible_agents])]
    rewards, states = [], [env.state()]
    for _ in range(n_steps):
        if not env.agents:
            break
        actions = {a: rng.uniform(-1.0, 1.0, 3) for a in env.possible_agents}
        obs, rew, _, _, _ = env.step(actions)
        observations.append(np.stack([obs[a] for a in env.possible_agents]))
        rewards.append([rew[a] for a in env.possible_agents])
        states.append(env.state())
    return np.array(observations), np.array(rewards), np.array(states)


@pytest.mark.parametrize("mode", MODES)
def test_same_seed_bit_identical(mode):
    a, b = _rollout(7, mode), _rollout(7, mode)
    assert len(a[1]) > 0
    for x, y in zip(a, b):
        assert x.shape == y.shape
        assert np.array_equal(x, y)


@pytest.mark.parametrize("mode", MODES)
def test_different_seeds_differ(mode):
    a, b = _rollout(7, mode, 40), _rollout(8, mode, 40)
    assert not np.array_equal(a[0][0], b[0][0]), "initial observations equal across seeds"
    n = min(len(a[1]), len(b[1]))
    assert not np.array_equal(a[1][:n], b[1][:n]), "rewards equal across seeds"


def test_reset_seed_restarts_same_episode():
    env = calt_env.parallel_env("randomized")
    obs1, _ = env.reset(seed=11)
    env.step(_valid(env))
    obs2, _ = env.reset(seed=11)
    for a in env.possible_agents:
        assert np.array_equal(obs1[a], obs2[a])
    mass1 = env.sim.params.payload_mass.copy()
    env.reset(seed=12)
    assert not np.array_equal(mass1, env.sim.params.payload_mass)


# --- terminations ----------------------------------------------------------------------------
def _run_until_end(env, policy, limit):
    env.reset(seed=0)
    for k in range(1, limit + 1):
        live = list(env.agents)
        _, _, terms, truncs, infos = env.step(policy(env))
        if any(terms.values()) or any(truncs.values()):
            return k, live, terms, truncs, infos
    raise AssertionError(f"episode did not end within {limit} steps")


def _assert_terminated(result, reason):
    k, live, terms, truncs, infos = result
    assert set(terms) == set(truncs) == set(live)
    assert all(terms.values()), terms
    assert not any(truncs.values()), truncs
    reasons = {REASONS[info["termination_code"]] for info in infos.values()}
    assert reasons == {reason}, reasons
    return k


@pytest.mark.parametrize("mode", MODES)
def test_deformation_limit_by_pulling_apart(mode):
    env = calt_env.parallel_env("paper-5.1", action_mode=mode, max_steps=400)

    def apart(_env):
        return {"am_0": np.array([0.0, -1.0, 0.0]), "am_1": np.array([0.0, 1.0, 0.0])}

    result = _run_until_end(env, apart, 400)
    _assert_terminated(result, "deformation_limit")
    assert env.agents == []
    deformation = np.linalg.norm(env.sim.deformation[0], axis=-1)
    assert deformation.max() > env.config.max_deformation


def test_deformation_limit_small_threshold():
    env = calt_env.parallel_env("paper-5.1", max_deformation=0.01)
    result = _run_until_end(env, lambda e: _valid(e, (0.0, 0.0, 0.0)), 200)
    _assert_terminated(result, "deformation_limit")
    assert env.agents == []


def test_quadrotor_collision_by_driving_together():
    n = 4
    env = calt_env.parallel_env("ring", n_agents=n, min_separation=0.45)
    theta = 2.0 * np.pi * np.arange(n) / n
    inward = {
        a: np.array([-np.cos(t), -np.sin(t), 0.0]) for a, t in zip(env.possible_agents, theta)
    }
    result = _run_until_end(env, lambda e: inward, 100)
    k = _assert_terminated(result, "quadrotor_collision")
    assert k > 1  # it took the agents' motion, not the initial geometry
    assert env.agents == []
    p = env.sim.q[0, :, 0:3]
    dist = np.linalg.norm(p[:, None] - p[None], axis=-1)[np.triu_indices(n, 1)]
    assert dist.min() < env.config.min_separation


def test_quadrotor_collision_large_min_separation():
    env = calt_env.parallel_env("ring", n_agents=4, min_separation=2.0)
    result = _run_until_end(env, lambda e: _valid(e, (0.0, 0.0, 0.0)), 5)
    assert result[0] == 1
    _assert_terminated(result, "quadrotor_collision")
    assert env.agents == []


@pytest.mark.parametrize("direction", [1.0, -1.0])
def test_roll_limit_with_vertical_command(direction):
    env = calt_env.parallel_env("paper-5.1", max_roll=0.15)
    result = _run_until_end(env, lambda e: _valid(e, (0.0, 0.0, direction)), 200)
    _assert_terminated(result, "roll_limit")
    assert env.agents == []
    assert np.abs(env.sim.q[0, :, 5]).max() > 0.15


def test_no_termination_under_zero_action_with_defaults():
    """Control for the termination tests: the thresholds are not hit by doing nothing."""
    env = calt_env.parallel_env("paper-5.1", max_steps=100)
    k, _, terms, truncs, infos = _run_until_end(env, lambda e: _valid(e, (0.0, 0.0, 0.0)), 100)
    assert k == 100 and all(truncs.values()) and not any(terms.values())
    assert {REASONS[i["termination_code"]] for i in infos.values()} == {"max_steps"}


@pytest.mark.parametrize("penalty", [0.0, 100.0, 7.5])
def test_termination_penalty_is_charged_once_at_the_terminating_step(penalty):
    """Ending early must not pay: the terminating step's reward carries -penalty, and the
    steps before it none (their rewards equal a run with penalty 0)."""
    rewards = {}
    for p in (0.0, penalty):
        env = calt_env.parallel_env("paper-5.1", max_roll=0.15, termination_penalty=p)
        env.reset(seed=0)
        trace, done = [], False
        while not done:
            _, r, terms, _, _ = env.step({a: np.array([0.0, 0.0, 1.0]) for a in env.agents})
            trace.append(list(r.values()))
            done = any(terms.values())
        rewards[p] = np.array(trace)
    np.testing.assert_allclose(rewards[penalty][:-1], rewards[0.0][:-1])
    np.testing.assert_allclose(rewards[penalty][-1], rewards[0.0][-1] - penalty)


def test_a_pickled_batch_lets_its_failing_agent_go_where_its_kernel_sees_it():
    """`attached` is a view of the bytes the kernels read; after a pickle round trip a
    write through it (the failure, a reset) must still reach those bytes."""
    config = scenarios.make("paper-5.1", failure_agent=1, failure_time=0.05)
    batch = TransportBatch(config, n_envs=2)
    batch.reset(seed=0)
    clone = pickle.loads(pickle.dumps(batch))
    clone.sim.attached[0, 0] = False
    assert clone.sim.attached_bytes[0, 0] == 0 and batch.sim.attached_bytes[0, 0] == 1
    for _ in range(8):  # past failure_time: agent 1 lets go in both
        batch.step(np.zeros((2, 2, 3))), clone.step(np.zeros((2, 2, 3)))
    assert not clone.sim.attached_bytes[:, 1].any() and not batch.sim.attached[:, 1].any()
    np.testing.assert_array_equal(clone.sim.params.stiffness[:, 1], 0.0)
