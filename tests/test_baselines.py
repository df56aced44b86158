"""Unit tests of the scripted controllers (baselines/) and the policy adapters (calt_env.policy).

Expected values are computed here from the formulas of PAPER.md Sec. 3 and 5 on observation
arrays built by hand from `spec.obs_layout`, never taken from the code under test.
"""

from __future__ import annotations

import numpy as np
import pytest

import calt_env
from calt_env import scenarios
from calt_env.baselines import (
    AdaptiveController,
    KnownMassController,
    RandomPolicy,
    ZeroPolicy,
    default_gamma,
)
from calt_env.baselines.gains import DEFAULT_FORCE_GAIN
from calt_env.evaluation import rollout
from calt_env.policy import DictPolicy, SB3Predictor
from calt_env.task import TaskSpec

G = 9.81


def spec_of(scenario: str = "paper-5.1", **overrides) -> TaskSpec:
    return TaskSpec.from_config(scenarios.make(scenario, **overrides))


def make_obs(spec: TaskSpec, n_envs: int, rng, force_scale=3.0, velocity_scale=0.5):
    """A hand-built observation batch (B, N, obs_dim) float32 and its fields in float64."""
    N, lay = spec.n_agents, spec.obs_layout
    fields = {
        "velocity": rng.uniform(-velocity_scale, velocity_scale, (n_envs, N, 3)),
        "contact_force": rng.uniform(-force_scale, force_scale, (n_envs, N, 3)),
        # v_d is common to the agents of one environment
        "desired_velocity": np.repeat(rng.uniform(-0.3, 0.3, (n_envs, 1, 3)), N, axis=1),
        "squeeze_setpoint": np.broadcast_to(spec.squeeze_setpoints, (n_envs, N, 2)),
    }
    obs = np.zeros((n_envs, N, spec.obs_dim), dtype=np.float32)
    for name, value in fields.items():
        obs[..., lay[name]] = value
    for name in ("configuration", "time"):  # optional fields: random junk, must be ignored
        if name in lay:
            obs[..., lay[name]] = rng.normal(size=obs[..., lay[name]].shape)
    as64 = {name: obs[..., lay[name]].astype(float) for name in fields}
    return obs, as64


def expected_command(spec, f, mhat_z, gain):
    """(54) in velocity mode, (14) in force mode, normalized and clipped; f from make_obs."""
    setpoint = np.concatenate([f["squeeze_setpoint"], mhat_z[..., None]], axis=-1)
    gain = np.asarray(gain, dtype=float)
    gain = gain[..., None] if gain.ndim else gain
    if spec.action_mode == "velocity":
        cmd = f["desired_velocity"] + gain * (setpoint - f["contact_force"])
    else:
        cmd = -gain * (f["velocity"] - f["desired_velocity"]) + setpoint
    return np.clip(cmd / spec.action_scale, -1.0, 1.0)


def assert_increment(actual, expected):
    """Estimate increments equal dt * rate. The observation is float32 and the controller
    takes v_z - v_dz in float32, so allow float32 rounding of the difference (~1e-7 of it);
    a missing g (x9.81), a wrong sign or a wrong gamma is far outside."""
    assert np.all(np.abs(expected) > 1e-5)  # a non-trivial step
    np.testing.assert_allclose(actual, expected, rtol=1e-6, atol=1e-12)


# --- AdaptiveController: only observation and TaskSpec ----------------------------------------
def test_adaptive_same_obs_same_action_whatever_the_simulator():
    """Two tasks with very different physics but the same public TaskSpec: the same
    observation sequence gives bit-identical actions and estimates."""
    a = scenarios.make("paper-5.1")
    b = scenarios.make(
        "paper-5.1",
        payload_mass=1.7,
        stiffness=350.0,
        contact_model="stiffening",
        agent_mass=9.0,
        stiffness_scale_range=(0.5, 2.0),
    )
    sa, sb = TaskSpec.from_config(a), TaskSpec.from_config(b)
    for name in ("n_agents", "dt", "action_mode", "action_scale", "obs_layout", "obs_dim"):
        assert getattr(sa, name) == getattr(sb, name)
    assert np.array_equal(sa.squeeze_setpoints, sb.squeeze_setpoints)
    ca, cb = AdaptiveController(), AdaptiveController()
    ca.reset(sa, n_envs=3)
    cb.reset(sb, n_envs=3)
    rng = np.random.default_rng(1)
    for _ in range(5):
        obs, _ = make_obs(sa, 3, rng)
        assert np.array_equal(ca.act(obs.copy()), cb.act(obs.copy()))
        assert np.array_equal(ca.mass_estimates, cb.mass_estimates)


def test_adaptive_replays_a_rollout_from_its_observations_alone():
    """Record the observations a rollout fed the controller; a fresh controller that sees
    only those arrays (no simulator anywhere) reproduces every action and estimate."""

    class Recorder:
        def __init__(self, inner):
            self.inner, self.obs, self.actions, self.estimates = inner, [], [], []

        def reset(self, spec, n_envs, seed=None):
            self.inner.reset(spec, n_envs, seed)

        @property
        def mass_estimates(self):
            return self.inner.mass_estimates

        def act(self, obs):
            self.obs.append(obs.copy())
            action = self.inner.act(obs)
            self.actions.append(action.copy())
            self.estimates.append(self.inner.mass_estimates.copy())
            return action

    rec = Recorder(AdaptiveController())
    rollout(rec, "randomized", seed=3, n_envs=2, duration=0.5)
    fresh = AdaptiveController()
    fresh.reset(spec_of("randomized", max_steps=50), n_envs=2)
    for obs, action, est in zip(rec.obs, rec.actions, rec.estimates):
        assert np.array_equal(fresh.act(obs), action)
        assert np.array_equal(fresh.mass_estimates, est)
    assert len(rec.obs) == 50


def test_adaptive_ignores_optional_observation_fields():
    spec = spec_of("paper-5.1", observe_configuration=True, observe_time=True)
    assert {"configuration", "time"} <= set(spec.obs_layout)
    obs, _ = make_obs(spec, 2, np.random.default_rng(2))
    other = obs.copy()
    for name in ("configuration", "time"):
        other[..., spec.obs_layout[name]] += 100.0
    c1, c2 = AdaptiveController(), AdaptiveController()
    c1.reset(spec, 2)
    c2.reset(spec, 2)
    assert np.array_equal(c1.act(obs), c2.act(other))
    assert np.array_equal(c1.mass_estimates, c2.mass_estimates)


# --- AdaptiveController: the law --------------------------------------------------------------
@pytest.mark.parametrize("n_envs", [1, 4])
@pytest.mark.parametrize("scenario,kw", [("paper-5.1", {}), ("ring", {"n_agents": 5})])
def test_adaptive_estimates_shape(scenario, kw, n_envs):
    spec = spec_of(scenario, **kw)
    c = AdaptiveController()
    c.reset(spec, n_envs=n_envs)
    assert c.mass_estimates.shape == (n_envs, spec.n_agents)
    c.act(make_obs(spec, n_envs, np.random.default_rng(0))[0])
    assert c.mass_estimates.shape == (n_envs, spec.n_agents)


@pytest.mark.parametrize("mode", ["velocity", "force"])
def test_adaptive_corrected_update_is_minus_gamma_g_xi_z(mode):
    spec = spec_of("paper-5.1", action_mode=mode)
    c = AdaptiveController()
    c.reset(spec, n_envs=4)
    rng = np.random.default_rng(5)
    for _ in range(3):
        obs, f = make_obs(spec, 4, rng)
        before = c.mass_estimates.copy()
        c.act(obs)
        xi_z = f["velocity"][..., 2] - f["desired_velocity"][..., 2]
        assert_increment(c.mass_estimates - before, spec.dt * (-np.array([0.6, 0.4]) * G * xi_z))


def test_adaptive_printed_update_is_plus_gamma_xi_z_without_g():
    spec = spec_of("paper-5.1")
    c = AdaptiveController(sign="printed")
    c.reset(spec, n_envs=3)
    rng = np.random.default_rng(6)
    for _ in range(3):
        obs, f = make_obs(spec, 3, rng)
        before = c.mass_estimates.copy()
        c.act(obs)
        xi_z = f["velocity"][..., 2] - f["desired_velocity"][..., 2]
        assert_increment(c.mass_estimates - before, spec.dt * (np.array([0.6, 0.4]) * xi_z))


@pytest.mark.parametrize("mode,gain", [("velocity", 0.1), ("force", DEFAULT_FORCE_GAIN)])
def test_adaptive_command_law_with_defaults(mode, gain):
    """Velocity: clip((v_d + K (fhat^d - f)) / v_max); force: clip((-Gamma (v - v_d) +
    fhat^d) / f_max); fhat^d = (squeeze_x, squeeze_y, Mhat g) with the estimate in use
    before the update of this step. Large forces make some components saturate."""
    spec = spec_of("paper-5.1", action_mode=mode)
    c = AdaptiveController()
    c.reset(spec, n_envs=6)
    rng = np.random.default_rng(7)
    saturated = 0
    for _ in range(4):
        obs, f = make_obs(spec, 6, rng, force_scale=15.0, velocity_scale=1.5)
        mhat = c.mass_estimates.copy()
        action = c.act(obs)
        expected = expected_command(spec, f, mhat * G, gain)
        np.testing.assert_allclose(action, expected, rtol=1e-12, atol=1e-12)
        saturated += int(np.sum(np.abs(expected) == 1.0))
        assert action.shape == (6, 2, 3)
    assert saturated > 0  # the clip was exercised


def test_adaptive_defaults():
    spec = spec_of("paper-5.1")
    c = AdaptiveController()
    c.reset(spec, n_envs=2)
    np.testing.assert_array_equal(c.mass_estimates, np.full((2, 2), 0.1))
    np.testing.assert_array_equal(c.gamma, [0.6, 0.4])
    np.testing.assert_array_equal(c.gain, [0.1, 0.1])
    cf = AdaptiveController()
    cf.reset(spec_of("paper-5.1", action_mode="force"), n_envs=1)
    np.testing.assert_array_equal(cf.gain, [DEFAULT_FORCE_GAIN, DEFAULT_FORCE_GAIN])


@pytest.mark.parametrize("n", [1, 3, 4, 7])
def test_default_gamma_for_other_n(n):
    expected = np.array([0.6 if i % 2 == 0 else 0.4 for i in range(n)])
    np.testing.assert_array_equal(default_gamma(n), expected)
    if n >= 2:
        spec = spec_of("ring", n_agents=n)
        c = AdaptiveController()
        c.reset(spec, n_envs=2)
        np.testing.assert_array_equal(c.gamma, expected)
        obs, f = make_obs(spec, 2, np.random.default_rng(n))
        c.act(obs)
        xi_z = f["velocity"][..., 2] - f["desired_velocity"][..., 2]
        assert_increment(c.mass_estimates - 0.1, -spec.dt * expected * G * xi_z)


def test_default_gamma_rejects_zero_agents():
    with pytest.raises(ValueError):
        default_gamma(0)


@pytest.mark.parametrize("mode", ["velocity", "force"])
def test_adaptive_per_agent_parameters(mode):
    spec = spec_of("ring", n_agents=3, action_mode=mode)
    gamma, gain, m0 = np.array([0.2, 1.0, 3.0]), np.array([0.05, 0.2, 0.3]), [0.3, 0.0, 1.2]
    if mode == "force":
        gain = np.array([5.0, 15.0, 40.0])
    c = AdaptiveController(gamma=gamma, gain=gain, initial_estimate=np.array(m0))
    c.reset(spec, n_envs=2)
    np.testing.assert_array_equal(c.mass_estimates, np.tile(m0, (2, 1)))
    obs, f = make_obs(spec, 2, np.random.default_rng(11))
    action = c.act(obs)
    np.testing.assert_allclose(
        action, expected_command(spec, f, np.tile(m0, (2, 1)) * G, gain), rtol=1e-12
    )
    xi_z = f["velocity"][..., 2] - f["desired_velocity"][..., 2]
    assert_increment(c.mass_estimates - np.array(m0), -spec.dt * gamma * G * xi_z)


@pytest.mark.parametrize(
    "kwargs",
    [
        {"gamma": 0.0},
        {"gamma": -0.5},
        {"gamma": np.nan},
        {"gamma": np.inf},
        {"gamma": np.array([0.6, -0.1])},
        {"gain": 0.0},
        {"gain": -1.0},
        {"gain": np.nan},
        {"initial_estimate": np.nan},
        {"initial_estimate": np.inf},
        {"sign": "flipped"},
    ],
)
def test_adaptive_bad_parameters_raise(kwargs):
    with pytest.raises(ValueError):
        AdaptiveController(**kwargs)


@pytest.mark.parametrize(
    "kwargs", [{"gamma": np.ones(3)}, {"gain": np.ones(3)}, {"initial_estimate": np.ones(5)}]
)
def test_adaptive_wrong_per_agent_shape_raises_at_reset(kwargs):
    c = AdaptiveController(**kwargs)
    with pytest.raises(ValueError):
        c.reset(spec_of("paper-5.1"), n_envs=1)


def test_adaptive_wrong_obs_shape_raises():
    spec = spec_of("paper-5.1")
    c = AdaptiveController()
    c.reset(spec, n_envs=2)
    with pytest.raises(ValueError):
        c.act(make_obs(spec, 3, np.random.default_rng(0))[0])


def test_adaptive_reset_envs_restarts_only_masked():
    spec = spec_of("paper-5.1")
    c = AdaptiveController(initial_estimate=np.array([0.1, 0.3]))
    c.reset(spec, n_envs=4)
    rng = np.random.default_rng(3)
    for _ in range(3):
        c.act(make_obs(spec, 4, rng)[0])
    before = c.mass_estimates.copy()
    assert not np.any(before == [0.1, 0.3])  # every estimate has moved
    mask = np.array([True, False, True, False])
    c.reset_envs(mask)
    np.testing.assert_array_equal(c.mass_estimates[mask], np.tile([0.1, 0.3], (2, 1)))
    np.testing.assert_array_equal(c.mass_estimates[~mask], before[~mask])


def test_adaptive_act_before_reset_raises():
    spec = spec_of("paper-5.1")
    with pytest.raises(RuntimeError):
        AdaptiveController().act(make_obs(spec, 1, np.random.default_rng(0))[0])


# --- KnownMassController, ZeroPolicy, RandomPolicy --------------------------------------------
@pytest.mark.parametrize("mode,gain", [("velocity", 0.1), ("force", DEFAULT_FORCE_GAIN)])
@pytest.mark.parametrize("scenario,kw", [("paper-5.1", {}), ("ring", {"n_agents": 4})])
def test_known_mass_setpoint_scalar(mode, gain, scenario, kw):
    spec = spec_of(scenario, action_mode=mode, **kw)
    c = KnownMassController(0.8)
    c.reset(spec, n_envs=3)
    obs, f = make_obs(spec, 3, np.random.default_rng(4), force_scale=2.0)
    share = np.full((3, spec.n_agents), 0.8 * G / spec.n_agents)
    np.testing.assert_allclose(c.act(obs), expected_command(spec, f, share, gain), rtol=1e-12)


@pytest.mark.parametrize("mode,gain", [("velocity", 0.1), ("force", DEFAULT_FORCE_GAIN)])
def test_known_mass_setpoint_per_env(mode, gain):
    spec = spec_of("paper-5.1", action_mode=mode)
    masses = np.array([0.2, 0.5, 1.9])
    c = KnownMassController(masses)
    c.reset(spec, n_envs=3)
    obs, f = make_obs(spec, 3, np.random.default_rng(8), force_scale=2.0)
    share = np.repeat((masses * G / 2)[:, None], 2, axis=1)
    np.testing.assert_allclose(c.act(obs), expected_command(spec, f, share, gain), rtol=1e-12)


def test_known_mass_bad_inputs():
    for bad in (0.0, -1.0, np.nan):
        with pytest.raises(ValueError):
            KnownMassController(bad)
    c = KnownMassController(np.array([0.5, 0.6]))
    with pytest.raises(ValueError):
        c.reset(spec_of("paper-5.1"), n_envs=3)
    with pytest.raises(RuntimeError):
        KnownMassController(0.5).act(np.zeros((1, 2, 11), dtype=np.float32))


def test_known_mass_carries_the_weight_in_closed_loop():
    """The oracle on paper-5.1: the z forces sum to M g = 4.905 N (1 %), each f_z -> M g / 2."""
    rec = rollout(KnownMassController(0.5), "paper-5.1", seed=0, duration=2.0)
    fz = rec.contact_force[-1, 0, :, 2]
    assert abs(fz.sum() - 4.905) < 0.01 * 4.905
    np.testing.assert_allclose(fz, 4.905 / 2, rtol=0.01)


def test_zero_policy():
    spec = spec_of("ring", n_agents=3)
    p = ZeroPolicy()
    p.reset(spec, n_envs=2)
    obs, _ = make_obs(spec, 2, np.random.default_rng(0))
    a = p.act(obs)
    assert a.shape == (2, 3, 3)
    assert np.all(a == 0.0)


def test_random_policy_seeded_and_bounded():
    spec = spec_of("paper-5.1")
    obs = make_obs(spec, 5, np.random.default_rng(0))[0]

    def draws(seed, n=20):
        p = RandomPolicy()
        p.reset(spec, n_envs=5, seed=seed)
        return np.stack([p.act(obs) for _ in range(n)])

    a, b, c = draws(1), draws(1), draws(2)
    assert a.shape == (20, 5, 2, 3)
    assert np.array_equal(a, b)
    assert not np.allclose(a, c)
    assert a.min() >= -1.0 and a.max() <= 1.0
    assert a.min() < -0.9 and a.max() > 0.9  # actually spans the box
    assert not np.allclose(a[0], a[1])  # a new draw every step


# --- adapters ---------------------------------------------------------------------------------
def test_dict_policy_drives_an_episode_like_a_batched_rollout():
    env = calt_env.parallel_env("paper-5.1")
    driver = DictPolicy(AdaptiveController(), env.task_spec)
    obs, infos = env.reset(seed=0)
    driver.reset(seed=0)
    steps = 0
    while env.agents:
        actions = driver(obs)
        assert set(actions) == set(env.possible_agents)
        assert all(a.shape == (3,) and a.dtype == np.float32 for a in actions.values())
        obs, rewards, terms, truncs, infos = env.step(actions)
        steps += 1
    assert steps == env.config.max_steps == 200
    assert all(truncs.values()) and not any(terms.values())
    rec = rollout(AdaptiveController(), "paper-5.1", seed=0, n_envs=1)
    assert rec.time.shape == (steps + 1,)
    # the adapter sends float32 actions; the rollout float64: equal to float32 precision
    v_env = infos[env.possible_agents[0]]["payload_velocity"]
    np.testing.assert_allclose(v_env, rec.payload_velocity[-1, 0], rtol=0, atol=1e-7)
    np.testing.assert_allclose(v_env, [0.2, 0.0, 0.0], atol=0.004)
    np.testing.assert_allclose(
        driver.policy.mass_estimates[0], rec.mass_estimates[-1, 0], rtol=0, atol=1e-7
    )


def test_sb3_predictor_matches_batched_act_and_restarts_on_episode_start():
    spec = spec_of("paper-5.1")
    B, N, D = 3, spec.n_agents, spec.obs_dim
    pred = SB3Predictor(AdaptiveController(), spec, n_envs=B, seed=0)
    ref = AdaptiveController()
    ref.reset(spec, n_envs=B)
    rng = np.random.default_rng(9)
    for _ in range(3):
        obs, _ = make_obs(spec, B, rng)
        action, state = pred.predict(obs.reshape(B * N, D), episode_start=np.zeros(B * N))
        assert state is None
        assert action.shape == (B * N, 3) and action.dtype == np.float32
        np.testing.assert_array_equal(action, ref.act(obs).reshape(B * N, 3).astype(np.float32))
        np.testing.assert_array_equal(pred.policy.mass_estimates, ref.mass_estimates)
    # env 1 starts a new episode (one of its agents' flags suffices): only its estimates restart
    starts = np.zeros(B * N, dtype=bool)
    starts[1 * N] = True
    obs, _ = make_obs(spec, B, rng)
    action, _ = pred.predict(obs.reshape(B * N, D), episode_start=starts)
    ref_action = ref.act(obs)  # the continuing reference, no restart
    fresh = AdaptiveController()
    fresh.reset(spec, n_envs=1)
    fresh_action = fresh.act(obs[1:2])
    a = action.reshape(B, N, 3)
    np.testing.assert_array_equal(a[[0, 2]], ref_action[[0, 2]].astype(np.float32))
    np.testing.assert_array_equal(a[1], fresh_action[0].astype(np.float32))
    est = pred.policy.mass_estimates
    np.testing.assert_array_equal(est[[0, 2]], ref.mass_estimates[[0, 2]])
    np.testing.assert_array_equal(est[1], fresh.mass_estimates[0])
    assert not np.array_equal(est[1], ref.mass_estimates[1])


@pytest.mark.parametrize(
    "mass, message",
    [("0.5", "string"), (None, "expected numbers"), (True, "expected numbers"),
     (np.ones((2, 2)), "one mass per environment"), (0.0, "> 0 kg"), (np.nan, "> 0 kg")],
)  # fmt: skip
def test_known_mass_refuses_a_mass_that_is_not_positive_numbers(mass, message):
    with pytest.raises(ValueError, match=f"payload_mass: .*{message}"):
        KnownMassController(mass)
