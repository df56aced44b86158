"""calt_env.evaluation: the rollout record, fair seeding across policies, and the metrics.

The metric tests build a RolloutRecord by hand with known arrays, and compute every
expected number here, independently of calt_env.evaluation.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from calt_env import scenarios
from calt_env.baselines import AdaptiveController, KnownMassController, RandomPolicy, ZeroPolicy
from calt_env.evaluation import RolloutRecord, metrics, rollout, summarize


class Recorder:
    """Wraps a policy and keeps a copy of every observation it is given."""

    def __init__(self, inner):
        self.inner, self.obs = inner, []

    def reset(self, spec, n_envs, seed=None):
        self.spec = spec
        self.inner.reset(spec, n_envs, seed)

    def act(self, obs):
        self.obs.append(obs.copy())
        return self.inner.act(obs)


# --- the record -------------------------------------------------------------------------------
@pytest.mark.parametrize("policy_cls", [AdaptiveController, ZeroPolicy])
def test_record_shapes_and_time(policy_cls):
    B, steps = 3, 40
    rec = rollout(policy_cls(), "ring", n_agents=3, seed=0, n_envs=B, duration=steps * 0.01)
    T, N = steps + 1, 3
    assert rec.time.shape == (T,)
    assert rec.time[0] == 0.0
    np.testing.assert_allclose(rec.time, 0.01 * np.arange(T))
    for name, shape in {
        "payload_position": (T, B, 3),
        "payload_velocity": (T, B, 3),
        "desired_velocity": (T, B, 3),
        "agent_position": (T, B, N, 3),
        "agent_velocity": (T, B, N, 3),
        "contact_force": (T, B, N, 3),
        "deformation": (T, B, N, 3),
        "q": (T, B, N, 8),
        "reward": (T, B, N),
        "alive": (T, B),
    }.items():
        assert getattr(rec, name).shape == shape, name
    assert rec.payload_mass.shape == (B,)
    assert rec.squeeze_setpoints.shape == (N, 2)
    assert rec.gravity == 9.81
    assert np.all(rec.reward[0] == 0.0)
    assert np.all(rec.reward[1:] < 0.0)  # squared errors: strictly negative while running
    assert rec.alive.all()
    assert rec.termination_reason == [None] * B
    if policy_cls is AdaptiveController:
        assert rec.mass_estimates.shape == (T, B, N)
        assert np.all(rec.mass_estimates[0] == 0.1)  # Mhat(0) at t = 0
    else:
        assert rec.mass_estimates is None


def test_record_t0_is_the_initial_state():
    cfg = scenarios.make("paper-5.1")
    rec = rollout(ZeroPolicy(), "paper-5.1", seed=0, duration=0.05)
    np.testing.assert_array_equal(rec.q[0, 0], np.asarray(cfg.initial_q))
    assert np.all(rec.payload_velocity[0] == 0.0)
    np.testing.assert_allclose(rec.deformation[0], 0.0, atol=1e-12)  # load starts undeformed
    np.testing.assert_allclose(rec.desired_velocity[0, 0], [0.2, 0.0, 0.0])
    # the payload starts at the centroid of the end-effectors
    np.testing.assert_allclose(rec.payload_position[0, 0], rec.agent_position[0, 0].mean(axis=0))


def test_duration_overrides_horizon():
    rec = rollout(ZeroPolicy(), "paper-5.1", seed=0, duration=0.37)
    assert rec.config.max_steps == 37
    assert rec.time.shape == (38,)
    assert math.isclose(rec.time[-1], 0.37)
    rec = rollout(ZeroPolicy(), "paper-5.1", seed=0, duration=None)  # the scenario's 200
    assert rec.time.shape == (201,)
    rec = rollout(ZeroPolicy(), "paper-5.1", seed=0, duration=1e-4)  # at least one step
    assert rec.time.shape == (2,)


@pytest.mark.parametrize("bad", [0.0, -1.0, math.nan, math.inf])
def test_bad_duration_raises(bad):
    with pytest.raises(ValueError):
        rollout(ZeroPolicy(), "paper-5.1", duration=bad)


class _Constant:
    def __init__(self, value, shape=None):
        self.value, self.shape = value, shape

    def reset(self, spec, n_envs, seed=None):
        pass

    def act(self, obs):
        shape = self.shape or obs.shape[:-1] + (3,)
        return np.full(shape, self.value)


@pytest.mark.parametrize("value", [math.nan, math.inf, -math.inf])
def test_non_finite_policy_output_raises(value):
    with pytest.raises(ValueError):
        rollout(_Constant(value), "paper-5.1", n_envs=2, duration=0.05)


def test_wrong_action_shape_raises():
    with pytest.raises(ValueError):
        rollout(_Constant(0.0, shape=(2, 2, 2)), "paper-5.1", n_envs=2, duration=0.05)


def test_out_of_range_actions_are_clipped():
    """Actions beyond [-1, 1] are clipped: an action of 5 moves like an action of 1."""
    a = rollout(_Constant(5.0), "paper-5.1", duration=0.1, inverse_coordinates=(0, 1, 2))
    b = rollout(_Constant(1.0), "paper-5.1", duration=0.1, inverse_coordinates=(0, 1, 2))
    np.testing.assert_array_equal(a.q, b.q)
    np.testing.assert_allclose(a.agent_velocity[-1], 1.0)  # v_max, each axis


# --- fair seeding -----------------------------------------------------------------------------
def test_same_seed_same_initial_conditions_and_noise_for_every_policy():
    """'randomized' draws mass, stiffness, start and v_d per episode, and has force noise.
    Two different policies with the same seed see the same t = 0 state, masses and sensor
    noise: the first observations are identical, and so is the noise at every later step
    (observed force minus the recorded noise-free force), although the states differ."""
    kw = {"seed": 11, "n_envs": 4, "duration": 0.3}
    runs = {}
    for name, policy in (("zero", ZeroPolicy()), ("adaptive", AdaptiveController())):
        recorder = Recorder(policy)
        runs[name] = (rollout(recorder, "randomized", **kw), recorder)
    (ra, pa), (rb, pb) = runs["zero"], runs["adaptive"]
    assert np.array_equal(ra.q[0], rb.q[0])
    assert np.array_equal(ra.payload_position[0], rb.payload_position[0])
    assert np.array_equal(ra.payload_mass, rb.payload_mass)
    assert np.array_equal(ra.desired_velocity, rb.desired_velocity)  # drawn v_d schedule
    assert np.array_equal(pa.obs[0], pb.obs[0])
    assert not np.allclose(ra.q[-1], rb.q[-1])  # the policies did act differently
    lay = pa.spec.obs_layout["contact_force"]
    assert ra.alive.all() and rb.alive.all()
    for k in (0, 1, 15, 29):
        noise_a = pa.obs[k][..., lay] - ra.contact_force[k]
        noise_b = pb.obs[k][..., lay] - rb.contact_force[k]
        np.testing.assert_allclose(noise_a, noise_b, atol=1e-5)  # float32 observations
        assert 0.02 < noise_a.std() < 0.08  # force_noise = 0.05 N in 'randomized'


def test_different_seeds_differ_on_randomized():
    a = rollout(ZeroPolicy(), "randomized", seed=1, n_envs=3, duration=0.05)
    b = rollout(ZeroPolicy(), "randomized", seed=2, n_envs=3, duration=0.05)
    assert not np.allclose(a.payload_mass, b.payload_mass)
    assert not np.allclose(a.q[0], b.q[0])
    assert np.all((a.payload_mass >= 0.2) & (a.payload_mass <= 2.0))
    # and the environments of one batch differ from each other
    assert len(set(a.payload_mass.tolist())) == 3


def test_random_policy_is_seeded_by_the_rollout_seed():
    a = rollout(RandomPolicy(), "paper-5.1", seed=4, duration=0.1)
    b = rollout(RandomPolicy(), "paper-5.1", seed=4, duration=0.1)
    c = rollout(RandomPolicy(), "paper-5.1", seed=5, duration=0.1)
    assert np.array_equal(a.q, b.q)
    assert not np.allclose(a.q[-1], c.q[-1])


# --- episodes that end early ------------------------------------------------------------------
def test_early_termination_is_masked():
    """ZeroPolicy holds the end-effectors still; the payload drops and oscillates on the
    springs with a peak sag of about 2 M g / (N k) = M * 9.81 cm (k = 100 N/m, N = 2), so
    with max_deformation = 5 cm the heavy payloads (> ~0.5 kg) tear loose, the light ones
    do not."""
    rec = rollout(
        ZeroPolicy(),
        "paper-5.1",
        seed=0,
        n_envs=5,
        duration=1.0,
        payload_mass=(0.1, 2.0),
        max_deformation=0.05,
    )
    masses = rec.payload_mass
    heavy = masses > 0.6
    light = masses < 0.4
    assert heavy.any() and light.any()
    reasons = np.array(rec.termination_reason, dtype=object)
    assert all(r == "deformation_limit" for r in reasons[heavy])
    assert all(r is None for r in reasons[light])
    assert rec.alive[:, light].all()
    live = rec.alive.sum(axis=0)
    for b in np.flatnonzero(heavy):
        n = live[b]
        assert 1 < n < rec.time.size
        # alive is a prefix: True up to the terminal sample, False after
        assert rec.alive[:n, b].all() and not rec.alive[n:, b].any()
        # the terminal sample is the one past the limit
        assert np.linalg.norm(rec.deformation[n - 1, b], axis=-1).max() > 0.05
        assert np.linalg.norm(rec.deformation[n - 2, b], axis=-1).max() <= 0.05
        # after the end: last live values held, zero reward
        for name in ("payload_position", "payload_velocity", "q", "contact_force"):
            arr = getattr(rec, name)[:, b]
            assert np.all(arr[n:] == arr[n - 1]), name
        assert np.all(rec.reward[n:, b] == 0.0)
    m = metrics(rec)
    np.testing.assert_array_equal(m["success"], [float(r is None) for r in reasons])
    assert np.all(m["success"][heavy] == 0.0) and np.all(m["success"][light] == 1.0)
    assert np.all(np.isinf(m["velocity_settling_time"][heavy]))


@pytest.mark.parametrize(
    "overrides,reason",
    [
        ({"max_roll": 0.05}, "roll_limit"),  # q(0) has |roll| = 0.1
        ({"min_separation": 1.0}, "quadrotor_collision"),  # the quadrotors start 0.71 m apart
    ],
)
def test_termination_reasons(overrides, reason):
    rec = rollout(KnownMassController(0.5), "paper-5.1", n_envs=2, duration=0.2, **overrides)
    assert rec.termination_reason == [reason, reason]
    assert rec.alive[:2].all() and not rec.alive[2:].any()  # ends at the first step
    assert np.all(metrics(rec)["success"] == 0.0)


# --- metrics on hand-built records ------------------------------------------------------------
# The synthetic expectations below were worked out for a 2 % band with a 1 mm/s floor.
PAPER_BAND = {"velocity_band": 0.02, "velocity_floor": 1e-3}


def test_default_band_and_steady_state_error():
    """Default band max(5 % |v_d|, 0.01 m/s): env 0's error (v_d = 0.2 m/s, band 0.01) is
    last above it at k = 2 (0.05), so it settles at 0.3 s. The steady-state error averages
    the last quarter of the 1 s horizon (t >= 0.75 s: k = 8, 9, 10); env 1 ended at k = 5,
    before that quarter, so it has none."""
    rec = synthetic_record()
    rec.payload_velocity[8:, 0, 1] = [0.003, 0.006, 0.009]
    m = metrics(rec)
    assert m["velocity_settling_time"][0] == pytest.approx(0.3)
    assert m["steady_state_velocity_error"][0] == pytest.approx(0.006)
    assert math.isnan(m["steady_state_velocity_error"][1])
    # a 1 % band with a 1 cm/s floor leaves the same band at 0.2 m/s; 2 % and 1 mm/s do not
    assert metrics(rec, velocity_band=0.01)["velocity_settling_time"][0] == pytest.approx(0.3)
    assert metrics(rec, **PAPER_BAND)["velocity_settling_time"][0] > 0.3


def synthetic_record() -> RolloutRecord:
    """T = 11 samples (dt = 0.1 s), B = 2, N = 2. Env 0 runs to the horizon with v_d =
    (0.2, 0, 0); env 1 has v_d = 0 and is terminated after sample 5 (alive for k < 6); its
    samples after the end carry huge values that the metrics must ignore."""
    T, B, N = 11, 2, 2
    time = 0.1 * np.arange(T)
    v_d = np.zeros((T, B, 3))
    v_d[:, 0, 0] = 0.2
    alive = np.ones((T, B), dtype=bool)
    alive[6:, 1] = False
    # payload velocity error along y
    e0 = np.array([0.2, 0.1, 0.05, 0.01, 0.003, 0.005, 0.002, 0.001, 0.0, 0.0, 0.0])
    e1 = np.array([0.01, 0.0005, 0.0, 0.0, 0.0, 0.0, 99, 99, 99, 99, 99])
    v_c = v_d.copy()
    v_c[:, 0, 1], v_c[:, 1, 1] = e0, e1
    # agent velocity: agent 0 off by a along z, agent 1 by 2a
    a = np.linspace(0.1, 0.0, T)
    v_i = np.repeat(v_d[:, :, None, :], N, axis=2)
    v_i[:, :, 0, 2] += a[:, None]
    v_i[:, :, 1, 2] += 2 * a[:, None]
    v_i[6:, 1] = 50.0
    squeeze = np.array([[0.0, 2.0], [0.0, -2.0]])
    f = np.zeros((T, B, N, 3))
    f[..., :2] = squeeze
    f[:, :, 0, 0] = 0.3  # squeeze error 0.3 N on agent 0, 0 on agent 1
    f[:, 0, :, 2] = [2.0, 3.0]  # env 0: sum 5.0 N
    f[:, 1, :, 2] = [4.0, 4.0]  # env 1: sum 8.0 N
    f[6:, 1] = 1e3
    masses = np.array([0.5, 1.0])
    mhat = np.zeros((T, B, N))
    s0 = np.array([0.2, 0.3, 0.45, 0.49, 0.504, 0.497, 0.5045, 0.499, 0.5, 0.5, 0.502])
    mhat[:, 0, 0], mhat[:, 0, 1] = 0.4 * s0, 0.6 * s0
    s1 = np.array([0.2, 0.9, 0.995, 1.0, 1.0, 0.98, 7, 7, 7, 7, 7])
    mhat[:, 1, 0], mhat[:, 1, 1] = s1 / 2, s1 / 2
    reward = np.zeros((T, B, N))
    reward[1:, 0] = [-1.0, -3.0]  # mean -2 per step, 10 steps
    reward[1:6, 1] = [-0.5, -0.5]
    zeros3 = np.zeros((T, B, 3))
    zerosn = np.zeros((T, B, N, 3))
    return RolloutRecord(
        time=time,
        payload_position=zeros3,
        payload_velocity=v_c,
        desired_velocity=v_d,
        agent_position=zerosn,
        agent_velocity=v_i,
        contact_force=f,
        deformation=zerosn,
        q=np.zeros((T, B, N, 8)),
        mass_estimates=mhat,
        reward=reward,
        alive=alive,
        termination_reason=[None, "deformation_limit"],
        payload_mass=masses,
        squeeze_setpoints=squeeze,
        gravity=10.0,
        config=scenarios.make("paper-5.1"),
    )


def test_metrics_on_a_synthetic_record():
    m = metrics(synthetic_record(), **PAPER_BAND)
    e0 = np.array([0.2, 0.1, 0.05, 0.01, 0.003, 0.005, 0.002, 0.001, 0.0, 0.0, 0.0])
    e1 = np.array([0.01, 0.0005, 0.0, 0.0, 0.0, 0.0])
    np.testing.assert_allclose(
        m["payload_velocity_rmse"],
        [math.sqrt(sum(x * x for x in e0) / 11), math.sqrt(sum(x * x for x in e1) / 6)],
    )
    a = np.linspace(0.1, 0.0, 11)
    agent0 = math.sqrt((np.sum(a**2) + np.sum((2 * a) ** 2)) / 22)
    agent1 = math.sqrt((np.sum(a[:6] ** 2) + np.sum((2 * a[:6]) ** 2)) / 12)
    np.testing.assert_allclose(m["agent_velocity_rmse"], [agent0, agent1])
    # 0.3 N on one agent of two, at every sample: sqrt(0.09 / 2)
    np.testing.assert_allclose(m["squeeze_force_rmse"], [math.sqrt(0.045)] * 2)
    # |sum f_z - M g| at the last live sample: |5 - 5|, |8 - 10|
    np.testing.assert_allclose(m["weight_error"], [0.0, 2.0], atol=1e-12)
    # env 0: band 2 % of 0.2 = 0.004; last sample outside is k = 5 (0.005) -> 0.6 s
    assert m["velocity_settling_time"][0] == pytest.approx(0.6)
    assert math.isinf(m["velocity_settling_time"][1])  # terminated: never settled
    # env 0: band 1 % of 0.5 = 0.005; errors |sum - 0.5| from k = 3 on are 0.01, 0.004,
    # 0.003, 0.0045, 0.001, 0, 0, 0.002: the last outside is k = 3 -> settles at 0.4 s
    assert m["mass_settling_time"][0] == pytest.approx(0.4)
    assert math.isinf(m["mass_settling_time"][1])
    # |sum Mhat - M| / M at the last live sample: 0.002 / 0.5 and |0.98 - 1| / 1
    np.testing.assert_allclose(m["final_mass_error"], [0.004, 0.02])
    np.testing.assert_array_equal(m["success"], [1.0, 0.0])
    np.testing.assert_allclose(m["return"], [-20.0, -2.5])
    for value in m.values():
        assert value.shape == (2,)


def test_settling_time_edge_cases():
    """Always inside -> 0; outside at the very last sample -> inf; velocity floor for v_d = 0
    is 1e-3 m/s."""
    rec = synthetic_record()
    rec.alive[:] = True
    rec.termination_reason = [None, "max_steps"]
    rec.payload_velocity[:, 0, 1] = 0.001  # always within 0.004
    rec.payload_velocity[:, 1, 1] = 0.0009  # v_d = 0: within the 1e-3 floor ...
    rec.payload_velocity[-1, 1, 1] = 0.0011  # ... except at the last sample
    rec.mass_estimates[:] = 0.25
    rec.mass_estimates[:, 1] = 0.5
    m = metrics(rec, **PAPER_BAND)
    np.testing.assert_array_equal(m["velocity_settling_time"], [0.0, np.inf])
    np.testing.assert_array_equal(m["mass_settling_time"], [0.0, 0.0])
    np.testing.assert_array_equal(m["success"], [1.0, 1.0])  # "max_steps" is a success


def test_metrics_without_estimates_and_summarize():
    rec = synthetic_record()
    rec.mass_estimates = None
    m = metrics(rec, **PAPER_BAND)
    assert np.all(np.isnan(m["mass_settling_time"])) and np.all(np.isnan(m["final_mass_error"]))
    s = summarize(m)
    assert s["velocity_settling_time"] == pytest.approx(0.6)  # the settled one only
    assert s["settled_fraction"] == 0.5
    assert s["success"] == 0.5
    assert math.isnan(s["final_mass_error"])
    assert s["return"] == pytest.approx(-11.25)


def test_metrics_of_a_real_rollout_are_consistent():
    """The adaptive controller on paper-5.1 (2 s): the metrics agree with the record."""
    rec = rollout(AdaptiveController(), "paper-5.1", seed=0, n_envs=1, duration=2.0)
    m = metrics(rec)
    total = rec.mass_estimates[-1, 0].sum()
    assert m["final_mass_error"][0] == pytest.approx(abs(total - 0.5) / 0.5)
    assert m["final_mass_error"][0] < 0.01
    assert m["mass_settling_time"][0] < 2.0 and m["velocity_settling_time"][0] < 2.0
    assert m["weight_error"][0] < 0.01 * 4.905
    assert m["return"][0] == pytest.approx(rec.reward.mean(axis=-1).sum())


def test_transient_and_steady_state_cost():
    """first_second_return sums the samples of 0 < t <= 1 s; steady_state_cost_rate is minus
    the mean reward per second over the last quarter of the horizon, NaN for an episode that
    ended before it."""
    rec = synthetic_record()
    rec.time = 0.2 * np.arange(rec.time.size)  # 0 ... 2 s in steps of 0.2 s
    m = metrics(rec, **PAPER_BAND)
    # env 0: -2 per step; t = 0.2 ... 1.0 is five steps. env 1: -0.5 on its steps 1 ... 5
    np.testing.assert_allclose(m["first_second_return"], [-10.0, -2.5])
    # env 0: t >= 1.5 holds samples 1.6, 1.8, 2.0, each -2: 2 / 0.2 s = 10 per second
    assert m["steady_state_cost_rate"][0] == pytest.approx(10.0)
    assert math.isnan(m["steady_state_cost_rate"][1])
    # an episode terminated inside the last quarter has no steady state either (its last
    # steps would carry the termination's lump cost)
    rec.alive[:, 1] = True
    rec.alive[10:, 1] = False
    rec.reward[1:10, 1] = -0.5
    rec.reward[9, 1] = -500.0  # the lump
    late = metrics(rec, **PAPER_BAND)
    assert math.isnan(late["steady_state_cost_rate"][1])
    assert math.isnan(late["steady_state_velocity_error"][1])
    rec.termination_reason = [None, "max_steps"]  # the same samples, reaching the horizon
    assert metrics(rec, **PAPER_BAND)["steady_state_cost_rate"][1] > 100.0
