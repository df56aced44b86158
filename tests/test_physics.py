"""The coupled payload-agent ODE: agreement with solve_ivp, energy, steady-state exactness."""

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from calt_env import scenarios
from calt_env.physics import kernel
from calt_env.physics.integration import MAX_H_OMEGA, fastest_mode
from calt_env.sim import TransportSim
from tests.reference import closed_loop_rhs


def initial_vector(sim: TransportSim) -> np.ndarray:
    return np.concatenate(
        [sim.q[0].ravel(), sim.payload_position[0], sim.payload_velocity[0], sim._v_ee[0].ravel()]
    )


def known_mass_law(config):
    """The known-mass law: (54) x_i' = v_d + K (f_i^d - f_i) with K = 0.1 m/(s N), or in
    force mode (11) F_i = -Gamma (x_i' - v_d) + f_i^d with Gamma = 20 N s/m;
    f_i^d = (squeeze, M g / N)."""
    setpoint = np.zeros((config.n_agents, 3))
    setpoint[:, :2] = config.squeeze_setpoints
    setpoint[:, 2] = config.payload_mass * config.gravity / config.n_agents
    v_d = np.asarray(config.desired_velocity.velocity)
    if config.action_mode == "velocity":
        return lambda f, v: v_d + 0.1 * (setpoint - f)
    return lambda f, v: -20.0 * (v - v_d) + setpoint


def sampled_reference(config, law, duration: float) -> np.ndarray:
    """solve_ivp over each control interval with the command held (zero-order hold), the
    force sampled at the interval's start: the env's own closed loop, integrated by scipy.
    Returns the payload velocity (T, 3) at every control step."""
    sim = TransportSim(config, n_envs=1)
    sim.reset(np.random.default_rng(0))
    N = config.n_agents
    held = {"u": None}
    rhs = closed_loop_rhs(config, sim.params.offsets[0], lambda t, y, f: held["u"])
    y = initial_vector(sim)
    f, v = sim.contact_force[0].copy(), sim.ee_velocity[0].copy()
    out = []
    for _ in range(int(round(duration / config.dt))):
        held["u"] = law(f, v)
        sol = solve_ivp(rhs, (0.0, config.dt), y, method="DOP853", rtol=1e-12, atol=1e-13)
        assert sol.success, sol.message
        y = sol.y[:, -1]
        f = _forces(config, sim, y)
        v = held["u"] if config.action_mode == "velocity" else y[8 * N + 6 :].reshape(N, 3)
        out.append(y[8 * N + 3 : 8 * N + 6])
    return np.array(out)


def _forces(config, sim, y):
    from tests.reference import end_effector

    N = config.n_agents
    q, x_c = y[: 8 * N].reshape(N, 8), y[8 * N : 8 * N + 3]
    axes, links = np.asarray(config.joint_axes), np.asarray(config.link_vectors)
    x = np.array([end_effector(q[i], axes[i], links[i]) for i in range(N)])
    return np.asarray(config.stiffness)[:, None] * (x - x_c - sim.params.offsets[0])


def env_trajectory(config, law, duration: float) -> np.ndarray:
    """The env's payload velocity (T, 3) under `law`, at every control step."""
    sim = TransportSim(config, n_envs=1)
    sim.reset(np.random.default_rng(0))
    out = []
    for _ in range(int(round(duration / config.dt))):
        sim.step(law(sim.contact_force[0], sim.ee_velocity[0])[None])
        out.append(sim.payload_velocity[0].copy())
    return np.array(out)


@pytest.mark.parametrize("action_mode", ["velocity", "force"])
def test_sampled_closed_loop_matches_solve_ivp(action_mode):
    """Within each control step the command is held, so the sub-stepped RK4 and solve_ivp
    integrate one and the same ODE: the payload velocities agree to 1e-5 m/s at the default
    sub-steps, and the gap shrinks as RK4's fourth order says when the sub-steps grow."""
    cfg = scenarios.make("paper-5.1", action_mode=action_mode)
    law = known_mass_law(cfg)
    ref = sampled_reference(cfg, law, 1.0)
    gap = np.abs(env_trajectory(cfg, law, 1.0) - ref).max()
    finer = cfg.replace(substeps=4 * cfg.n_substeps)
    finer_gap = np.abs(env_trajectory(finer, law, 1.0) - ref).max()
    assert gap < 1e-5, gap
    assert finer_gap < gap / 50 or finer_gap < 1e-9, (gap, finer_gap)


def test_closed_loop_converges_to_the_continuous_one_as_dt_shrinks():
    """Against the continuous-time closed loop (force fed back at every instant) the
    sampled loop differs by O(dt): the largest gap over 1 s must halve with dt."""
    base = scenarios.make("paper-5.1")
    law = known_mass_law(base)
    sim = TransportSim(base, n_envs=1)
    sim.reset(np.random.default_rng(0))
    rhs = closed_loop_rhs(base, sim.params.offsets[0], lambda t, y, f: law(f, None))
    N = base.n_agents
    dts = (0.02, 0.01, 0.005, 0.0025)
    errors = []
    for dt in dts:
        times = dt * np.arange(1, int(round(1.0 / dt)) + 1)
        sol = solve_ivp(
            rhs,
            (0.0, 1.0),
            initial_vector(sim),
            method="DOP853",
            t_eval=times,
            rtol=1e-11,
            atol=1e-12,
        )
        assert sol.success
        ours = env_trajectory(base.replace(dt=dt), law, 1.0)
        errors.append(np.abs(ours - sol.y[8 * N + 3 : 8 * N + 6].T).max())
    ratios = np.array(errors[:-1]) / np.array(errors[1:])
    assert np.all((ratios > 1.8) & (ratios < 2.2)), (errors, ratios)  # first order in dt
    assert errors[-1] < 1e-2, errors


@pytest.mark.parametrize("dt", [0.005, 0.01, 0.02, 0.05])
@pytest.mark.parametrize("v_d", [(0.2, 0.0, 0.0), (0.15, -0.1, 0.0)])
@pytest.mark.parametrize("propagator", ["exact", "rk4"])
def test_steady_state_payload_velocity_equals_v_d_for_any_dt(dt, v_d, propagator):
    """The observed force is the force on the payload at that instant, so the discrete
    closed loop has the continuous one's equilibrium: no k K |v_d| dt offset. Both
    propagators: the exact one takes every step here, the RK4 one none."""
    cfg = scenarios.make("paper-5.1", dt=dt, desired_velocity=v_d, propagator=propagator)
    law = known_mass_law(cfg)
    sim = TransportSim(cfg, n_envs=1)
    sim.reset(np.random.default_rng(0))
    for _ in range(int(round(10.0 / dt))):
        sim.step(law(sim.contact_force[0], sim.ee_velocity[0])[None])
    taken = kernel.EXACT if propagator == "exact" else kernel.RK4
    assert sim.path_counts[0, taken] == int(round(10.0 / dt))
    assert np.abs(sim.payload_velocity[0] - np.asarray(v_d)).max() < 1e-6
    assert np.abs(sim.ee_velocity[0] - np.asarray(v_d)).max() < 1e-6
    assert abs(sim.contact_force[0, :, 2].sum() - cfg.payload_mass * cfg.gravity) < 1e-6


@pytest.mark.parametrize(
    "overrides",
    [
        {},
        {"action_mode": "force"},
        {"contact_model": "stiffening", "stiffness": 1e4},
        {"stiffness": 2.5e5, "max_steps": 100},  # the authors' k: 160 periods in 1 s
    ],
)
def test_energy_of_the_unforced_system_is_conserved(overrides):
    """Zero command: agents at rest (or, in force mode, free), no damping anywhere. Over 5 s
    the mechanical energy stays within 1e-3 of the oscillation's energy scale (the largest
    elastic energy reached), even for the stiff spring at hundreds of periods."""
    cfg = scenarios.make(
        "paper-5.1", initial_deformation_noise=0.01, **{"max_steps": 500, **overrides}
    )
    sim = TransportSim(cfg, n_envs=2)
    sim.reset(np.random.default_rng(1))
    e0 = sim.energy()
    drift, elastic = np.zeros(2), np.zeros(2)
    for _ in range(min(cfg.max_steps, 500)):
        sim.step(np.zeros((2, 2, 3)))
        drift = np.maximum(drift, np.abs(sim.energy() - e0))
        potential = sim.params.contact.energy(sim.deformation, sim.params.stiffness).sum(axis=1)
        elastic = np.maximum(elastic, potential)
    assert np.all(np.isfinite(drift))
    assert np.all(elastic > 1e-4)  # the test does exercise an oscillation
    assert np.all(drift < 1e-3 * elastic), drift / elastic


def test_substeps_resolve_the_fastest_mode():
    for k in (100.0, 1e4, 2.5e5):
        cfg = scenarios.make("paper-5.1", stiffness=k)
        h = cfg.dt / cfg.n_substeps
        assert h * fastest_mode(cfg.substep_inputs) <= MAX_H_OMEGA + 1e-12
    stiff = scenarios.make("paper-5.1", stiffness=2.5e5)
    assert stiff.n_substeps > scenarios.make("paper-5.1").n_substeps


def test_contact_force_is_the_force_on_the_payload_now():
    """After each step the reported force is grad P of the current deformation, and the
    payload's acceleration over a tiny step matches it (eq. 7)."""
    cfg = scenarios.make("paper-5.1", initial_deformation_noise=0.01)
    sim = TransportSim(cfg, n_envs=2)
    sim.reset(np.random.default_rng(3))
    sim.step(np.zeros((2, 2, 3)))
    np.testing.assert_allclose(
        sim.contact_force, np.asarray(cfg.stiffness)[None, :, None] * sim.deformation
    )
    expected_accel = sim.contact_force.sum(axis=1) / cfg.payload_mass - [0, 0, cfg.gravity]
    fine = scenarios.make("paper-5.1", initial_deformation_noise=0.01, dt=1e-6)
    probe = TransportSim(fine, n_envs=2)
    probe.reset(np.random.default_rng(0))
    probe.q, probe.payload_position = sim.q.copy(), sim.payload_position.copy()
    probe.payload_velocity = sim.payload_velocity.copy()
    probe.params.offsets[:] = sim.params.offsets
    v0 = probe.payload_velocity.copy()
    probe.step(np.zeros((2, 2, 3)))
    np.testing.assert_allclose((probe.payload_velocity - v0) / 1e-6, expected_accel, rtol=1e-4)


def test_vertical_command_into_the_singularity_settles_without_chatter():
    """Commanding the end-effector down forever rolls the arm into its singular pose
    (lever in the y-z plane vanishing, roll = -pi/4 for agent 0). The derived sub-steps keep
    the damped inverse's kinematic mode stable, so the roll settles instead of chattering."""
    cfg = scenarios.make("paper-5.1", max_roll=1.5)
    sim = TransportSim(cfg, n_envs=1)
    sim.reset(np.random.default_rng(0))
    command = np.zeros((1, 2, 3))
    command[..., 2] = -cfg.v_max
    rolls = []
    for _ in range(200):
        sim.step(command)
        rolls.append(sim.q[0, 0, 5])
    assert np.all(np.isfinite(sim.q))
    assert np.ptp(rolls[-50:]) < 1e-6, np.ptp(rolls[-50:])
    assert abs(rolls[-1] + np.pi / 4) < 1e-3
    assert sim.condition[0, 0] > 1e6


def test_force_mode_velocity_cannot_outrun_a_singular_arm():
    """Force mode over (x, y, roll): the integrated end-effector velocity stays what the arm
    realizes, and the energy never grows (the lost direction is absorbed, not stored)."""
    cfg = scenarios.make(
        "paper-5.1",
        action_mode="force",
        inverse_coordinates=(0, 1, 5),
        initial_deformation_noise=0.01,
        max_steps=300,
    )
    sim = TransportSim(cfg, n_envs=2)
    sim.reset(np.random.default_rng(1))
    e0 = sim.energy()
    for _ in range(300):
        sim.step(np.zeros((2, 2, 3)))
        assert np.all(sim.energy() <= e0 + 1e-6)
    # Without the projection this gap grew to 2 m/s; with it, only the damping's own
    # shrinkage J_s J_s^+ (below 1 inside the damped band) separates the two.
    np.testing.assert_allclose(sim._v_ee, sim.ee_velocity, atol=1e-2)
