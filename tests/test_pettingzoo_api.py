"""PettingZoo conformance and the env's own API contract (spaces, infos, layout, episode end)."""

from __future__ import annotations

import functools

import numpy as np
import pytest
from pettingzoo.test import (
    api_test,
    max_cycles_test,
    parallel_api_test,
    render_test,
    seed_test,
)

import calt_env
from calt_env.envs import info as envs_info
from calt_env.task import REASONS, observation_layout

INFO_KEYS = set(envs_info.INFO_KEYS)  # what every agent's info holds (the builder's)
REASON_NAMES = {
    "deformation_limit",
    "quadrotor_collision",
    "roll_limit",
    "non_finite",
    "max_steps",
}
NUM_CYCLES = 150

# The PettingZoo suites run on a subset of the shared cases to keep the runtime small.
PZ_CASES = [
    ("paper-5.1", {}),
    ("ring", {"n_agents": 4}),
    ("randomized", {}),
    ("paper-5.1", {"action_mode": "force"}),
]
PZ_IDS = ["paper-5.1", "ring-4", "randomized", "paper-5.1-force"]


# --- pettingzoo.test -------------------------------------------------------------------------
@pytest.mark.parametrize(("scenario", "kw"), PZ_CASES, ids=PZ_IDS)
def test_parallel_api(scenario, kw):
    parallel_api_test(calt_env.parallel_env(scenario, **kw), num_cycles=NUM_CYCLES)


@pytest.mark.parametrize(("scenario", "kw"), PZ_CASES, ids=PZ_IDS)
def test_aec_api(scenario, kw):
    api_test(calt_env.env(scenario, **kw), num_cycles=NUM_CYCLES)


@pytest.mark.parametrize(("scenario", "kw"), PZ_CASES, ids=PZ_IDS)
def test_aec_seed(scenario, kw):
    seed_test(functools.partial(calt_env.env, scenario, **kw), num_cycles=NUM_CYCLES)


def test_max_cycles():
    max_cycles_test(calt_env)


@pytest.mark.parametrize(("scenario", "kw"), PZ_CASES[:2], ids=PZ_IDS[:2])
def test_render(scenario, kw):
    render_test(functools.partial(calt_env.env, scenario, **kw))


# --- helpers ---------------------------------------------------------------------------------
def _check_obs(env, observations):
    assert set(observations) == set(env.possible_agents)
    for agent, obs in observations.items():
        space = env.observation_space(agent)
        assert isinstance(obs, np.ndarray)
        assert obs.dtype == space.dtype == np.float32
        assert obs.shape == space.shape
        assert np.all(np.isfinite(obs)), f"{agent}: non-finite observation {obs}"
        assert space.contains(obs), f"{agent}: observation outside its space"


def _check_state(env):
    state = env.state()
    assert isinstance(state, np.ndarray)
    assert state.dtype == env.state_space.dtype == np.float32
    assert np.all(np.isfinite(state))
    assert env.state_space.contains(state)


def _check_infos(env, infos, reason_expected_none):
    assert set(infos) == set(env.possible_agents)
    for agent, info in infos.items():
        assert set(info) == INFO_KEYS, f"{agent}: info keys {sorted(info)}"
        assert np.shape(info["end_effector_position"]) == (3,)
        assert np.shape(info["payload_velocity"]) == (3,)
        assert np.shape(info["contact_force"]) == (3,)
        assert np.shape(info["deformation"]) == (3,)
        assert isinstance(info["jacobian_condition"], float)
        reason = REASONS[info["termination_code"]]
        if reason_expected_none:
            assert reason is None, f"{agent}: reason {reason!r} while the episode goes on"
        else:
            assert reason in REASON_NAMES, f"{agent}: reason {reason!r}"


def _random_episode(env, seed):
    """Run one episode under uniform random actions, checking every step; return its length."""
    rng = np.random.default_rng(seed)
    observations, infos = env.reset(seed=seed)
    _check_obs(env, observations)
    _check_state(env)
    _check_infos(env, infos, reason_expected_none=True)
    steps = 0
    while env.agents:
        live = list(env.agents)
        actions = {a: rng.uniform(-1.0, 1.0, 3).astype(np.float32) for a in live}
        observations, rewards, terms, truncs, infos = env.step(actions)
        steps += 1
        _check_obs(env, observations)
        _check_state(env)
        assert set(rewards) == set(terms) == set(truncs) == set(live)
        assert all(isinstance(r, float) and np.isfinite(r) for r in rewards.values())
        # all agents end together
        assert len(set(terms.values())) == 1, terms
        assert len(set(truncs.values())) == 1, truncs
        done = terms[live[0]] or truncs[live[0]]
        _check_infos(env, infos, reason_expected_none=not done)
        reasons = {REASONS[info["termination_code"]] for info in infos.values()}
        assert len(reasons) == 1
        if done:
            assert env.agents == []
            if truncs[live[0]]:
                assert not terms[live[0]]
                assert reasons == {"max_steps"}
                assert steps == env.config.max_steps
            else:
                assert "max_steps" not in reasons
        else:
            assert env.agents == live
        assert steps <= env.config.max_steps
    return steps


# --- observation, state and info contract ---------------------------------------------------
def test_random_episodes_obs_state_infos(case):
    scenario, kw = case
    env = calt_env.parallel_env(scenario, **kw)
    for seed in (0, 1):
        assert _random_episode(env, seed) >= 1


def test_optional_fields_random_episode():
    env = calt_env.parallel_env("randomized", observe_configuration=True, observe_time=True)
    _random_episode(env, seed=3)


def test_zero_action_truncates_at_max_steps(case):
    scenario, kw = case
    max_steps = 25
    env = calt_env.parallel_env(scenario, max_steps=max_steps, **kw)
    env.reset(seed=0)
    zero = {a: np.zeros(3, np.float32) for a in env.possible_agents}
    for k in range(1, max_steps + 1):
        _, _, terms, truncs, infos = env.step(zero)
        assert not any(terms.values()), f"terminated at step {k}: {infos}"
        if k < max_steps:
            assert not any(truncs.values()), f"truncated early at step {k}"
            assert env.agents == env.possible_agents
    assert all(truncs.values()) and set(truncs) == set(env.possible_agents)
    assert all(REASONS[info["termination_code"]] == "max_steps" for info in infos.values())
    assert env.agents == []


# --- obs_layout ------------------------------------------------------------------------------
OPTIONAL_FIELDS = {  # config flag -> (layout name, size)
    "observe_configuration": ("configuration", 8),
    "observe_attitude": ("attitude", 5),
    "observe_time": ("time", 1),
}


@pytest.mark.parametrize(
    "flags",
    [(), ("observe_configuration",), ("observe_attitude",), ("observe_time",),
     tuple(OPTIONAL_FIELDS)],
)  # fmt: skip
def test_obs_layout_covers_observation(flags):
    env = calt_env.parallel_env("paper-5.1", **{flag: True for flag in flags})
    layout = env.obs_layout
    sizes = {"velocity": 3, "contact_force": 3, "desired_velocity": 3, "squeeze_setpoint": 2}
    sizes.update(OPTIONAL_FIELDS[flag] for flag in flags)
    assert set(layout) == set(sizes)
    dim = env.observation_space(env.possible_agents[0]).shape[0]
    covered = np.zeros(dim, dtype=int)
    for name, sl in layout.items():
        idx = np.arange(dim)[sl]
        assert idx.size == sizes[name], name
        assert sl.stop <= dim
        covered[idx] += 1
    assert np.all(covered == 1), f"layout does not tile the observation exactly: {covered}"
    assert env.task_spec.obs_dim == dim

    # the slices carry what their names say
    observations, infos = env.reset(seed=0)
    rng = np.random.default_rng(0)
    for _ in range(5):
        observations, _, _, _, infos = env.step(
            {a: rng.uniform(-1, 1, 3) for a in env.possible_agents}
        )
    sim = env.sim
    for i, agent in enumerate(env.possible_agents):
        obs = observations[agent]
        f32 = functools.partial(np.asarray, dtype=np.float32)
        np.testing.assert_array_equal(obs[layout["velocity"]], f32(sim.ee_velocity[0, i]))
        np.testing.assert_array_equal(
            obs[layout["contact_force"]], f32(infos[agent]["contact_force"])
        )
        np.testing.assert_array_equal(
            obs[layout["desired_velocity"]], f32(sim.desired_velocity()[0])
        )
        np.testing.assert_array_equal(
            obs[layout["squeeze_setpoint"]], f32(env.config.squeeze_setpoints[i])
        )
        if "configuration" in layout:
            np.testing.assert_array_equal(obs[layout["configuration"]], f32(sim.q[0, i]))
        if "attitude" in layout:  # psi, theta, phi, eta1, eta2: the roll is q[5]
            np.testing.assert_array_equal(obs[layout["attitude"]], f32(sim.q[0, i, 3:8]))
            assert obs[layout["attitude"]][2] == f32(sim.q[0, i, 5])
        if "time" in layout:
            np.testing.assert_allclose(obs[layout["time"]], [5 * env.config.dt], rtol=1e-6)


# --- task_spec -------------------------------------------------------------------------------
@pytest.mark.parametrize(
    ("scenario", "kw"),
    [
        ("paper-5.1", {"v_max": 2.5, "dt": 0.02}),
        ("paper-5.1", {"action_mode": "force", "f_max": 33.0}),
        ("ring", {"n_agents": 5, "observe_time": True}),
        ("randomized", {"observe_configuration": True, "action_mode": "force"}),
    ],
)
def test_task_spec_matches_config(scenario, kw):
    env = calt_env.parallel_env(scenario, **kw)
    spec, cfg = env.task_spec, env.config
    for key, value in kw.items():
        assert getattr(cfg, key) == value
    assert spec.n_agents == cfg.n_agents == len(env.possible_agents)
    assert spec.dt == cfg.dt
    assert spec.action_mode == cfg.action_mode
    scale = cfg.v_max if cfg.action_mode == "velocity" else cfg.f_max
    assert spec.action_scale == scale
    assert spec.obs_layout == observation_layout(cfg) == env.obs_layout
    setpoints = np.asarray(spec.squeeze_setpoints)
    assert setpoints.shape == (cfg.n_agents, 2)
    np.testing.assert_array_equal(setpoints, np.asarray(cfg.squeeze_setpoints))
    assert spec.max_steps == cfg.max_steps
    assert spec.act_dim == env.action_space(env.possible_agents[0]).shape[0] == 3


def test_action_scale_is_applied():
    """A unit velocity action moves the end-effector at v_max (velocity mode)."""
    env = calt_env.parallel_env("paper-5.1", v_max=0.5)
    env.reset(seed=0)
    env.step({a: np.array([1.0, 0.0, 0.0]) for a in env.possible_agents})
    np.testing.assert_allclose(env.sim.ee_velocity[0, :, 0], 0.5, rtol=0.1)


# --- rendering -------------------------------------------------------------------------------
@pytest.mark.parametrize(("scenario", "kw"), [("paper-5.1", {}), ("ring", {"n_agents": 4})])
def test_rgb_array_render(scenario, kw):
    env = calt_env.parallel_env(scenario, render_mode="rgb_array", **kw)
    env.reset(seed=0)
    frame = env.render()
    assert isinstance(frame, np.ndarray)
    assert frame.ndim == 3 and frame.shape[2] == 3 and frame.shape[0] > 0 and frame.shape[1] > 0
    assert frame.dtype == np.uint8
    assert len(np.unique(frame.reshape(-1, 3), axis=0)) > 1, "blank frame"
    for _ in range(10):
        env.step({a: np.array([0.0, 0.0, 1.0]) for a in env.possible_agents})
    later = env.render()
    assert later.shape == frame.shape and later.dtype == np.uint8
    assert not np.array_equal(later, frame), "frame did not change after 10 steps"
    env.close()
    env.close()  # idempotent
    again = env.render()  # a closed env can render again after close()
    assert isinstance(again, np.ndarray) and again.shape == frame.shape
    env.close()


def test_render_none_mode_returns_none():
    env = calt_env.parallel_env("paper-5.1")
    env.reset(seed=0)
    assert env.render() is None
    env.close()


def test_bad_render_mode_rejected():
    with pytest.raises(ValueError, match="render_mode"):
        calt_env.parallel_env("paper-5.1", render_mode="ansi")


@pytest.mark.parametrize("n_agents", [2, 4, 7])
def test_state_width_is_the_documented_one(n_agents):
    """env.state() and batch_state are 10 + 17 N wide (payload position and velocity, v_d, t;
    per agent q (8), end-effector position, velocity and contact force), as batch_state's
    docstring says."""
    from calt_env.envs.parallel import batch_state

    assert "(B, 10 + 17 N)" in batch_state.__doc__
    env = calt_env.parallel_env("ring", n_agents=n_agents)
    env.reset(seed=0)
    assert env.state().shape == (10 + 17 * n_agents,)
    assert env.state_space.shape == (10 + 17 * n_agents,)


def test_docstring_observation_table_is_the_layout():
    """The Observation table of TransportParallelEnv's docstring lists obs_layout's fields,
    sizes and order with every optional field on, and each optional row names its flag."""
    import re

    from calt_env.envs.parallel import TransportParallelEnv

    doc = TransportParallelEnv.__doc__
    table = doc[doc.index("## Observation") : doc.index("## Action")]
    rows = [
        [cell.strip() for cell in line.strip().strip("|").split("|")]
        for line in table.splitlines()
        if re.match(r"\s*\| [a-z_]+ ", line) and "field" not in line
    ]
    flags = {
        "observe_configuration": True,
        "observe_attitude": True,
        "observe_time": True,
        "observe_velocity_error_integral": True,
    }
    layout = calt_env.parallel_env("paper-5.1", **flags).obs_layout
    assert [(r[0], int(r[1])) for r in rows] == [(k, s.stop - s.start) for k, s in layout.items()]
    base = calt_env.parallel_env("paper-5.1").obs_layout
    for name, _, _, present in rows:
        if name in base:
            assert present.startswith("always"), name
        else:
            (flag,) = [f for f in flags if present.startswith(f)]
            alone = calt_env.parallel_env("paper-5.1", **{flag: True}).obs_layout
            assert name in alone, (name, flag)
