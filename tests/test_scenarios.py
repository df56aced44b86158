"""Named scenarios against PAPER.md Sec. 4-6: the paper's parameters, the v_d schedules of
5.1 and 5.2, the ring geometry for 2 to 16 agents, and keyword overrides."""

from __future__ import annotations

import math

import numpy as np
import pytest

import calt_env
from calt_env import scenarios
from calt_env.physics.manipulator import ArmGeometry, kinematics
from calt_env.schedules import VelocitySchedule

G_PAPER = 4.905 / 0.5  # PAPER.md Sec. 6: the z forces sum to the weight 4.905 N of 0.5 kg
# PAPER.md Sec. 6, q = (x, y, z, psi, theta, phi, eta1, eta2).
Q1_PAPER = (0.1, -0.35, 0.7, 0.0, 0.0, -0.1, 0.0, -math.pi / 2)
Q2_PAPER = (0.0, 0.35, 0.68, 0.0, 0.0, 0.1, 0.0, math.pi / 2)
RING_SIZES = list(range(2, 17))


def paper_turn(t: float, s: float = 2.0, t0: float = 2.0) -> np.ndarray:
    """v_d(t) of Sec. 5.2 exactly as printed in PAPER.md."""
    if t <= t0:
        return np.array([s, 0.0, 0.0])
    if t <= t0 + 2.0:
        return np.array([s - s * math.sin(t - t0), s * math.sin(t - t0), 0.0])
    return np.array([0.0, s, 0.0])


def evaluate(schedule: VelocitySchedule, times) -> np.ndarray:
    times = np.asarray(times, dtype=float)
    params = schedule.draw(np.random.default_rng(0), times.shape[0], 10.0)
    return schedule.evaluate(times, params)


def initial_geometry(cfg):
    """Quadrotor positions (N, 3) and end-effector positions (N, 3) at q(0)."""
    arm = ArmGeometry.from_config(cfg.joint_axes, cfg.link_vectors)
    q0 = np.asarray(cfg.initial_q, dtype=float)
    return q0[:, 0:3], kinematics(q0[None], arm).x[0]


# --- registry ----------------------------------------------------------------------------
def test_names_contains_the_scenarios():
    names = scenarios.names()
    for name in ("paper-5.1", "paper-5.2", "ring"):
        assert name in names
    assert len(set(names)) == len(names)


@pytest.mark.parametrize("name", scenarios.names())
def test_every_named_scenario_builds(name):
    cfg = scenarios.make(name)
    assert isinstance(cfg, calt_env.TransportConfig)


# --- Sec. 5.1 and 5.2 parameters ---------------------------------------------------------------
@pytest.mark.parametrize("name", ["paper-5.1", "paper-5.2"])
def test_paper_parameters(name):
    cfg = scenarios.make(name)
    assert cfg.n_agents == 2
    assert cfg.payload_mass == pytest.approx(0.5)
    assert cfg.payload_mass_range == pytest.approx((0.5, 0.5))
    assert cfg.payload_radius == pytest.approx(0.15)
    assert cfg.contact_model == "linear"
    assert cfg.stiffness == pytest.approx((100.0, 100.0))
    assert cfg.stiffness_scale_range == pytest.approx((1.0, 1.0))
    assert np.allclose(cfg.squeeze_setpoints, [[0.0, 2.0], [0.0, -2.0]])
    assert np.allclose(cfg.initial_q, [Q1_PAPER, Q2_PAPER])
    assert cfg.payload_mass * cfg.gravity == pytest.approx(4.905, abs=1e-9)
    assert cfg.gravity == pytest.approx(G_PAPER)
    # Sec. 4: quadrotor 5 kg plus two 0.5 kg links.
    assert cfg.agent_mass == pytest.approx((6.0, 6.0))
    # Nothing randomized: the paper's runs are deterministic.
    assert cfg.initial_position_noise == 0.0
    assert cfg.initial_angle_noise == 0.0
    assert cfg.initial_deformation_noise == 0.0


@pytest.mark.parametrize("name", ["paper-5.1", "paper-5.2"])
def test_paper_geometry_end_effectors(name):
    # PAPER.md Sec. 4: q(0) puts the end-effectors at about (0.100, -0.171, 0.481) and
    # (0.000, 0.171, 0.461) with the Sec. 5 arm geometry.
    cfg = scenarios.make(name)
    _, ee = initial_geometry(cfg)
    assert np.allclose(ee, [[0.100, -0.171, 0.481], [0.000, 0.171, 0.461]], atol=1e-3)
    axes = np.asarray(cfg.joint_axes)
    axes = axes / np.linalg.norm(axes, axis=-1, keepdims=True)
    assert np.allclose(axes[:, 0], [[1, 0, 0], [1, 0, 0]])
    assert np.allclose(axes[:, 1], [[0, 1, 0], [0, -1, 0]])
    assert np.allclose(np.asarray(cfg.link_vectors)[:, 0], [[0, 0, -0.2], [0, 0, -0.2]])
    assert np.allclose(np.asarray(cfg.link_vectors)[:, 1], [[0, 0.2, 0], [0, -0.2, 0]])


def test_paper_5_1_constant_desired_velocity():
    cfg = scenarios.make("paper-5.1")
    times = [0.0, 0.01, 1.0, 2.0, 3.7, 4.0, 10.0]
    v = evaluate(cfg.desired_velocity, times)
    assert np.allclose(v, np.tile([0.2, 0.0, 0.0], (len(times), 1)), atol=1e-15)


def test_paper_5_1_env_observes_desired_velocity():
    env = calt_env.parallel_env("paper-5.1")
    obs, _ = env.reset(seed=0)
    sl = env.obs_layout["desired_velocity"]
    for a in env.possible_agents:
        assert np.allclose(obs[a][sl], [0.2, 0.0, 0.0], atol=1e-7)
    obs, *_ = env.step({a: np.zeros(3, dtype=np.float32) for a in env.agents})
    for a in env.possible_agents:
        assert np.allclose(obs[a][sl], [0.2, 0.0, 0.0], atol=1e-7)


PAPER_TURN_TIMES = [0.0, 1.0, 1.999, 2.0, 2.001, 2.5, 3.0, np.pi / 2 + 2.0, 3.9, 4.0, 4.0001, 5.0]


def test_paper_5_2_turn_matches_printed_formula():
    cfg = scenarios.make("paper-5.2")
    v = evaluate(cfg.desired_velocity, PAPER_TURN_TIMES)
    expected = np.array([paper_turn(t) for t in PAPER_TURN_TIMES])
    assert np.allclose(v, expected, atol=1e-12)


def test_paper_5_2_jump_at_four_seconds():
    cfg = scenarios.make("paper-5.2")
    before, after = evaluate(cfg.desired_velocity, [4.0, 4.0 + 1e-9])
    # PAPER.md Sec. 7: the jump goes from about (0.18, 1.82, 0) to (0, 2, 0).
    assert np.allclose(before, [2 - 2 * math.sin(2.0), 2 * math.sin(2.0), 0.0], atol=1e-12)
    assert np.allclose(before, [0.18, 1.82, 0.0], atol=5e-3)
    assert np.allclose(after, [0.0, 2.0, 0.0], atol=1e-12)
    assert np.linalg.norm(after - before) > 0.2


def test_paper_5_2_runs_about_six_seconds():
    cfg = scenarios.make("paper-5.2")
    assert cfg.max_steps * cfg.dt >= 6.0 - 1e-9


def test_paper_5_2_env_desired_velocity_over_time():
    env = calt_env.parallel_env("paper-5.2", dt=0.05)
    obs, _ = env.reset(seed=0)
    sl = env.obs_layout["desired_velocity"]
    zero = {a: np.zeros(3, dtype=np.float32) for a in env.possible_agents}
    for _ in range(60):  # 3 s: through the start of the turn
        obs, _, term, trunc, _ = env.step(zero)
        assert not any(term.values()) and not any(trunc.values())
        t = float(env.sim.time[0])
        assert np.allclose(obs["am_0"][sl], paper_turn(t), atol=1e-6)


def test_smooth_turn_is_continuous_and_meets_final_velocity():
    s, t0 = 2.0, 2.0
    sched = VelocitySchedule("smooth-turn", speed=s, turn_start=t0)
    h = 1e-4
    times = np.arange(0.0, 6.0, h)
    v = evaluate(sched, times)
    # Lipschitz: |dv/dt| <= s on the arc, so consecutive samples differ by at most s h.
    assert np.abs(np.diff(v, axis=0)).max() <= s * h * (1 + 1e-6)
    assert np.allclose(v[0], [s, 0.0, 0.0])
    assert np.allclose(v[-1], [0.0, s, 0.0])
    end = evaluate(sched, [t0 + np.pi / 2 - 1e-9, t0 + np.pi / 2, t0 + np.pi / 2 + 1e-9])
    assert np.allclose(end, [[0.0, s, 0.0]] * 3, atol=1e-8)
    # Same curve as the printed turn while the turn lasts.
    mid = [2.3, 2.9, 3.4]
    assert np.allclose(evaluate(sched, mid), [paper_turn(t, s, t0) for t in mid], atol=1e-12)


def test_paper_turn_is_discontinuous_where_smooth_is_not():
    sched = VelocitySchedule("paper-turn", speed=2.0, turn_start=2.0)
    v = evaluate(sched, np.arange(0.0, 6.0, 1e-4))
    assert np.abs(np.diff(v, axis=0)).max() > 0.1


# --- ring -----------------------------------------------------------------------------------
@pytest.mark.parametrize("n", RING_SIZES)
def test_ring_squeeze_balanced_and_inward(n):
    cfg = scenarios.make("ring", n_agents=n)
    assert cfg.n_agents == n
    sp = np.asarray(cfg.squeeze_setpoints)
    assert sp.shape == (n, 2)
    assert np.abs(sp.sum(axis=0)).max() < 1e-12  # eq. (16)
    quad, ee = initial_geometry(cfg)
    centroid = ee.mean(axis=0)
    inward = centroid[:2] - quad[:, :2]
    inward /= np.linalg.norm(inward, axis=1, keepdims=True)
    # Pointing inward: aligned with the direction to the centroid, not just in its half plane.
    cos = np.einsum("ij,ij->i", sp, inward) / np.linalg.norm(sp, axis=1)
    assert np.all(cos > 0.99), cos
    assert np.all(np.linalg.norm(sp, axis=1) > 0.5)


@pytest.mark.parametrize("n", RING_SIZES)
def test_ring_arms_point_at_payload(n):
    cfg = scenarios.make("ring", n_agents=n)
    quad, ee = initial_geometry(cfg)
    centroid = ee.mean(axis=0)
    d_ee = np.linalg.norm(ee[:, :2] - centroid[:2], axis=1)
    d_quad = np.linalg.norm(quad[:, :2] - centroid[:2], axis=1)
    assert np.all(d_ee < d_quad)
    assert np.all(np.linalg.norm(ee - centroid, axis=1) < np.linalg.norm(quad - centroid, axis=1))
    # End-effectors under their quadrotors (the arm hangs below the body).
    assert np.all(ee[:, 2] < quad[:, 2])


@pytest.mark.parametrize("n", RING_SIZES)
def test_ring_quadrotors_separated(n):
    cfg = scenarios.make("ring", n_agents=n)
    quad, _ = initial_geometry(cfg)
    i, j = np.triu_indices(n, k=1)
    dist = np.linalg.norm(quad[i] - quad[j], axis=1)
    assert dist.min() > cfg.min_separation
    assert cfg.min_separation > 0.0


@pytest.mark.parametrize("n", RING_SIZES)
def test_ring_env_resets_and_steps(n):
    env = calt_env.parallel_env("ring", n_agents=n)
    obs, infos = env.reset(seed=n)
    assert sorted(obs) == sorted(env.possible_agents) and len(obs) == n
    for a in env.possible_agents:
        assert np.all(np.isfinite(obs[a]))
        assert np.isfinite(infos[a]["jacobian_condition"])
    rng = np.random.default_rng(n)
    for _ in range(5):
        actions = {a: rng.uniform(-0.2, 0.2, 3).astype(np.float32) for a in env.agents}
        obs, rewards, term, trunc, infos = env.step(actions)
        assert not any(term.values()), infos[env.possible_agents[0]]["termination_code"]
        for a in env.possible_agents:
            assert obs[a].shape == env.observation_space(a).shape
            assert np.all(np.isfinite(obs[a]))
            assert math.isfinite(rewards[a])
    assert np.all(np.isfinite(env.sim.contact_force))


# --- overrides ------------------------------------------------------------------------------
def test_ring_n_agents_override_takes_effect():
    cfg = scenarios.make("ring", n_agents=4)
    assert cfg.n_agents == 4
    assert np.asarray(cfg.initial_q).shape == (4, 8)
    env = calt_env.parallel_env("ring", n_agents=4)
    assert len(env.possible_agents) == 4
    obs, _ = env.reset(seed=0)
    assert len(obs) == 4
    assert env.sim.q.shape == (1, 4, 8)


@pytest.mark.parametrize("name", ["paper-5.1", "ring"])
def test_randomized_payload_mass_override(name):
    lo, hi = 0.2, 2.0
    env = calt_env.parallel_env(name, payload_mass=(lo, hi))
    assert env.config.payload_mass_range == (lo, hi)
    masses = []
    for seed in range(12):
        env.reset(seed=seed)
        masses.append(float(env.sim.params.payload_mass[0]))
    masses = np.array(masses)
    assert np.all((masses >= lo) & (masses <= hi))
    assert len(np.unique(masses)) == len(masses)
    assert masses.max() - masses.min() > 0.3 * (hi - lo)
    # Same seed, same mass.
    env.reset(seed=3)
    assert float(env.sim.params.payload_mass[0]) == masses[3]


def test_fixed_payload_mass_override():
    env = calt_env.parallel_env("paper-5.1", payload_mass=1.3)
    for seed in range(3):
        env.reset(seed=seed)
        assert env.sim.params.payload_mass[0] == pytest.approx(1.3)


def test_other_overrides_take_effect():
    cfg = scenarios.make("paper-5.2", stiffness=250.0, dt=0.02, action_mode="force")
    assert cfg.stiffness == (250.0, 250.0)
    assert cfg.dt == 0.02
    assert cfg.action_mode == "force"
    assert cfg.desired_velocity.kind == "paper-turn"  # the scenario's own fields are kept
    env = calt_env.parallel_env("paper-5.1", stiffness=(80.0, 120.0))
    env.reset(seed=0)
    assert np.allclose(env.sim.params.stiffness[0], [80.0, 120.0])


def test_ring_default_payload_scales_with_agents():
    # The ring scenario's documented default payload is 0.25 N kg; an override replaces it.
    for n in (2, 4, 8):
        assert scenarios.make("ring", n_agents=n).payload_mass == pytest.approx(0.25 * n)
    assert scenarios.make("ring", n_agents=8, payload_mass=0.5).payload_mass == 0.5
