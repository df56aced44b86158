"""The exact velocity-level propagator (calt_env/physics/kernel/: general._exact_agent and
payload._exact_payload, per agent and environment, with RK4 for the rest) against RK4
at many sub-steps and against solve_ivp; where it falls back; the switch at the singularity.

docs/physics.md ("The exact propagator") states the closed forms tested here.
"""

from __future__ import annotations

import dataclasses
import zlib

import numpy as np
import pytest

pytest.importorskip("numba")

from calt_env import scenarios  # noqa: E402
from calt_env.physics import kernel  # noqa: E402
from calt_env.physics.manipulator import _gram_eigenvalues, kinematics  # noqa: E402
from calt_env.sim import TransportSim  # noqa: E402
from tests.reference import held_command_step  # noqa: E402
from tests.test_kernel import make_case  # noqa: E402

DT = 0.01
TOL = 1e-9  # the bound on the state, m, m/s and rad


def advance(state, command, p, h, n_substeps, exact):
    """One control step of the kernel from a copy of state; returns (state, path_counts)."""
    q, xc, vc, vee = (np.array(a, dtype=float, order="C") for a in state)
    physics = p.kernel_arguments(False, h, n_substeps, exact=exact)
    kernel.advance((q, xc, vc, vee), command, physics)
    return (q, xc, vc, vee), physics[-1]


def max_error(a, b):
    """Largest absolute difference over the state tuples (q, x_c, v_c, vee)."""
    return max(float(np.abs(x - y).max()) for x, y in zip(a, b))


def known_mass_law(config):
    """(54) x_i' = v_d + 0.1 (f_i^d - f_i), f_i^d = (squeeze, M g / N)."""
    setpoint = np.zeros((config.n_agents, 3))
    setpoint[:, :2] = config.squeeze_setpoints
    setpoint[:, 2] = config.payload_mass_range[0] * config.gravity / config.n_agents
    v_d = np.asarray(config.desired_velocity.velocity)
    return lambda f: v_d + 0.1 * (setpoint - f)


# ------------------------------------------------------------------------------------------
def test_closed_form_families():
    P, A, X = kernel.POSITIONS, kernel.TWO_POSITIONS_ONE_ANGLE, kernel.NO_CLOSED_FORM
    cases = {(0, 1, 2): P, (2, 0, 1): P, (0, 1, 5): A, (1, 2, 6): A, (5, 0, 2): A}
    cases.update({(0, 2, 7): A, (0, 1, 3): A, (2, 5, 6): X, (3, 4, 7): X, (0, 5, 6): X})
    for coords, family in cases.items():
        assert kernel.closed_form_family(coords) == family, coords
    # force mode, the stiffening contact and propagator="rk4" never take the exact path
    for overrides in (
        {"action_mode": "force", "inverse_coordinates": (0, 1, 2)},
        {"contact_model": "stiffening", "stiffness": 2e4},
        {"propagator": "rk4"},
    ):
        sim = TransportSim(scenarios.make("paper-5.1", **overrides), n_envs=2)
        assert sim.physics_arguments()[-2] == X, overrides
    assert TransportSim(scenarios.make("paper-5.1")).physics_arguments()[-2] == A
    with pytest.raises(ValueError, match="propagator"):
        scenarios.make("paper-5.1", propagator="euler")


COORDS = [(0, 1, 2), (1, 0, 2), (0, 1, 5), (1, 2, 3), (0, 2, 4), (1, 2, 5), (0, 1, 6), (2, 0, 7)]


@pytest.mark.parametrize("coords", COORDS, ids=str)
def test_every_closed_form_matches_fine_rk4(coords):
    """Random arms, configurations and commands: where the exact step runs, it lands the
    end-effectors on x_i + u_i dt and agrees with RK4 at 256 sub-steps to 1e-9 (measured:
    1e-11 at 256, 1e-14 at 1024: the gap is the reference's, shrinking as h^4)."""
    rng = np.random.default_rng(zlib.crc32(repr(coords).encode()))
    state, command, p = make_case(rng, 64, 3, coords, False, "linear")
    # random arms of 0.25 m links: a lower threshold keeps most of them on the exact path
    p = dataclasses.replace(p, singular_threshold=0.02)
    got, counts = advance(state, command, p, DT, 1, True)
    ref, _ = advance(state, command, p, DT / 256, 256, False)
    exact = counts[:, kernel.EXACT] == 1
    mixed = counts[:, kernel.MIXED] == 1
    paths = counts[:, [kernel.EXACT, kernel.RK4, kernel.MIXED]]
    assert np.all(paths.sum(axis=1) == 1)
    assert exact.mean() > 0.3, exact.mean()  # many random arms are far from singular
    for a, b in zip(got, ref):
        assert np.abs(a[exact] - b[exact]).max() <= TOL
    x0 = kinematics(state[0], p.arm).x
    x1 = kinematics(got[0], p.arm).x
    landing = np.abs(x1 - (x0 + command * DT)).max(axis=-1)  # (B, N) m
    assert landing[exact].max() < 1e-12
    # where every agent fell back, the step is the RK4 path itself, bit for bit
    plain, _ = advance(state, command, p, DT, 1, False)
    rk4 = ~exact & ~mixed
    for a, b in zip(got, plain):
        np.testing.assert_array_equal(a[rk4], b[rk4])
    # a mixed step: each agent either took the RK4 path alone, bit for bit what it does in
    # an RK4 step (no agent depends on the payload or another agent at the velocity level),
    # or its closed form (on its line, q within 1e-9 of fine RK4); the payload is as close
    # to fine RK4 as the RK4 step's own
    if coords[2] >= 3:  # an angle moves: random arms come near singular, some agents only
        assert mixed.sum() >= 5, mixed.sum()
    as_rk4 = (got[0] == plain[0]).all(axis=-1)[mixed]  # (mixed envs, N)
    on_line = (landing < 1e-12)[mixed] & (np.abs(got[0] - ref[0]).max(axis=-1)[mixed] <= TOL)
    assert np.all(as_rk4 | on_line)
    assert np.all(on_line.any(axis=1)) and np.all((~on_line).any(axis=1))
    assert (~on_line).sum() == counts[mixed, kernel.RK4_AGENTS].sum()
    for i in (1, 2):
        error_mixed = np.abs(got[i][mixed] - ref[i][mixed]).max(axis=-1)
        error_rk4 = np.abs(plain[i][mixed] - ref[i][mixed]).max(axis=-1)
        assert np.all(error_mixed <= 1.5 * error_rk4 + TOL)  # RK4's error, within a factor


def test_the_damped_inverse_falls_back():
    """Random configurations of the ring arm, 2 RK4 sub-steps: an agent with sigma_min < 1.1
    singular_threshold takes RK4 (in the yaw case (0, 1, 3), whose J_s is always singular as
    yaw cannot move z, every agent does). Where all agents do, the step is the RK4-only
    result bit for bit; where some do (MIXED), each of those agents' q is, and the payload,
    driven at each stage time by the others' lines, is as close to RK4 at 64 sub-steps as
    the RK4-only step is (within a factor 1.5)."""
    rng = np.random.default_rng(7)
    state, command, p = make_case(rng, 64, 2, (0, 1, 5), False, "linear", "ring")
    got, counts = advance(state, command, p, DT / 2, 2, True)
    plain, _ = advance(state, command, p, DT / 2, 2, False)
    ref, _ = advance(state, command, p, DT / 64, 64, False)
    rk4 = counts[:, kernel.RK4] == 1
    mixed = counts[:, kernel.MIXED] == 1
    assert 0 < rk4.sum() < 64 and mixed.sum() > 0
    for a, b in zip(got, plain):
        np.testing.assert_array_equal(a[rk4], b[rk4])
    same_q = (got[0] == plain[0]).all(axis=-1)[mixed]  # (mixed envs, N)
    assert same_q.sum() >= counts[mixed, kernel.RK4_AGENTS].sum() > 0
    for i in (1, 2):
        error_mixed = np.abs(got[i][mixed] - ref[i][mixed]).max(axis=-1)
        error_rk4 = np.abs(plain[i][mixed] - ref[i][mixed]).max(axis=-1)
        assert np.all(error_mixed <= 1.5 * error_rk4 + TOL)
    state, command, p = make_case(rng, 8, 2, (0, 1, 3), False, "linear")
    assert np.all(advance(state, command, p, DT, 1, True)[1][:, kernel.RK4] == 1)


def test_failing_agent_stays_exact_and_no_springs_falls_back():
    """A failed agent is a spring of stiffness 0: the payload's closed form still holds (and
    agrees with fine RK4). With no spring left (sum k_i = 0) the payload takes RK4 (a free
    fall), and the agents their closed forms where they hold (a MIXED step)."""
    rng = np.random.default_rng(8)
    state, command, p = make_case(rng, 16, 3, (0, 1, 5), False, "linear")
    p = dataclasses.replace(p, singular_threshold=0.02)
    p.stiffness[:, 1] = 0.0
    p.stiffness[:4] = 0.0
    got, counts = advance(state, command, p, DT, 1, True)
    ref, _ = advance(state, command, p, DT / 256, 256, False)
    assert np.all(counts[:4, kernel.EXACT] == 0)
    assert np.all(counts[:4, kernel.RK4] + counts[:4, kernel.MIXED] == 1)
    exact = counts[:, kernel.EXACT] == 1
    assert exact[4:].mean() > 0.3
    for a, b in zip(got, ref):
        assert np.abs(a[exact] - b[exact]).max() <= TOL
    free = ~exact[:4]  # no springs, agents off the singularity: the step agrees with fine RK4
    free &= counts[:4, kernel.RK4_AGENTS] == 0
    for a, b in zip(got, ref):
        assert np.abs(a[:4][free] - b[:4][free]).max(initial=0.0) <= TOL


def test_non_finite_state_falls_back():
    rng = np.random.default_rng(9)
    state, command, p = make_case(rng, 3, 2, (0, 1, 5), False, "linear")
    state[0][0, 1, 5] = np.nan
    state[1][1, 0] = np.inf
    got, counts = advance(state, command, p, DT, 1, True)
    plain, _ = advance(state, command, p, DT, 1, False)
    assert np.all(counts[:2, kernel.EXACT] == 0)
    assert counts[0, kernel.RK4_AGENTS] >= 1  # the agent with a NaN roll takes RK4
    for a, b in zip(got, plain):
        np.testing.assert_array_equal(np.isnan(a), np.isnan(b))


# ------------------------------------------------------------------------------------------
@pytest.mark.parametrize(
    "name, overrides", [("paper-5.1", {}), ("ring", {"n_agents": 8})], ids=["paper-5.1", "ring-8"]
)
def test_two_seconds_agree_with_rk4_at_16x_and_solve_ivp(name, overrides):
    """2 s of the known-mass closed loop on the exact propagator; its commands replayed on
    RK4 at 16 times the sub-steps and on solve_ivp (DOP853, rtol 1e-13) from the same start:
    q, x_c and x_c' agree to 1e-9 at every control step."""
    cfg = scenarios.make(name, **overrides)
    law = known_mass_law(cfg)
    sims = [
        TransportSim(cfg),
        TransportSim(cfg.replace(propagator="rk4", substeps=16 * cfg.n_substeps)),
    ]
    for sim in sims:
        sim.reset(np.random.default_rng(0))
    exact, fine = sims
    ref = tuple(a.copy() for a in exact.state_arrays())
    worst_rk4, worst_ivp = 0.0, 0.0
    for _ in range(int(round(2.0 / cfg.dt))):
        command = law(exact.contact_force[0])[None]
        for sim in sims:
            sim.step(command)
        ref = held_command_step(ref, command, exact.params, cfg.dt)
        worst_rk4 = max(worst_rk4, max_error(exact.state_arrays(), fine.state_arrays()))
        worst_ivp = max(worst_ivp, max_error(exact.state_arrays(), ref))
    assert exact.path_counts[0, kernel.RK4] == 0
    assert exact.path_counts[0, kernel.EXACT] == 200
    assert worst_rk4 <= TOL, worst_rk4
    assert worst_ivp <= TOL, worst_ivp


def test_switch_at_the_singularity_is_seamless():
    """Ring, N = 8, random velocity commands that carry an arm below sigma_min =
    singular_threshold and back: every exact step, from the same state, agrees with RK4 at 64
    sub-steps to 1e-11 (the steps next to a switch included), and over the 2 s the trajectory
    with its fallback steps at 16x sub-steps agrees with RK4 at 16x throughout to 1e-9: no
    jump at either switch. (The RK4 steps themselves are only as good as RK4 at the damping's
    kink at sigma = threshold, where its error is O(h^2): 5e-8 at 32 sub-steps.)"""
    cfg = scenarios.make("ring", n_agents=8)
    n16 = 16 * cfg.n_substeps
    sims = [
        TransportSim(cfg.replace(substeps=n16)),
        TransportSim(cfg.replace(propagator="rk4", substeps=n16)),
    ]
    for sim in sims:
        sim.reset(np.random.default_rng(1))
    mixed, fine = sims
    rng = np.random.default_rng(0)
    paths, sigma_min, worst_step, worst = [], [], 0.0, 0.0
    for _ in range(200):
        command = rng.uniform(-0.3, 0.3, size=(1, 8, 3))
        start = tuple(a.copy() for a in mixed.state_arrays())
        before = mixed.path_counts.copy()
        for sim in sims:
            sim.step(command)
        paths.append(int(np.argmax((mixed.path_counts[0] - before[0])[:3])))  # EXACT..MIXED
        if paths[-1] == kernel.EXACT:
            one, _ = advance(start, command, mixed.params, DT / 64, 64, False)
            worst_step = max(worst_step, max_error(mixed.state_arrays(), one))
        worst = max(worst, max_error(mixed.state_arrays(), fine.state_arrays()))
        J_s = kinematics(mixed.q, mixed.params.arm).J_t[..., :, list(cfg.coordinates)]
        sigma_min.append(np.sqrt(_gram_eigenvalues(J_s)[..., 0].min()))
    assert min(sigma_min) < cfg.singular_threshold < 1.1 * cfg.singular_threshold < sigma_min[-1]
    paths = np.array(paths)
    switches = np.flatnonzero(np.diff(paths))
    assert len(switches) >= 2, paths  # into the damped region and out of it
    assert paths[0] == kernel.EXACT and paths[-1] == kernel.EXACT
    assert worst_step <= 1e-11, worst_step
    assert worst <= TOL, worst


def test_trigonometry_cache_changes_no_result():
    """A step starts from the trigonometry of the angles the last step ended at (the cache in
    physics' work array): stepping on gives, bit for bit, what a fresh kernel gives from a
    copy of the state; a configuration changed by hand is not served from the cache; and the
    cache is read (garbage planted in it, for the angles the state has, changes the step)."""
    sim = TransportSim(scenarios.make("ring", n_agents=3), n_envs=32)
    sim.reset(np.random.default_rng(11))
    p = sim.params
    warm = p.kernel_arguments(False, sim.h, sim.n_substeps, exact=True)
    rng = np.random.default_rng(12)
    state = tuple(np.array(a) for a in sim.state_arrays())
    for _ in range(5):
        kernel.advance(state, rng.uniform(-0.3, 0.3, sim.q.shape[:2] + (3,)), warm)
    command = rng.uniform(-0.3, 0.3, sim.q.shape[:2] + (3,))

    def step(physics, start):
        copy = tuple(np.array(a) for a in start)
        kernel.advance(copy, command, physics)
        return copy

    def fresh():
        return p.kernel_arguments(False, sim.h, sim.n_substeps, exact=True)

    after = step(warm, state)
    for a, b in zip(after, step(fresh(), state)):
        np.testing.assert_array_equal(a, b)
    moved = tuple(np.array(a) for a in after)
    moved[0][:, :, 4] += 0.05  # a pitch the cache never saw
    for a, b in zip(step(warm, moved), step(fresh(), moved)):
        np.testing.assert_array_equal(a, b)
    later = step(warm, after)
    work = warm[15]
    assert np.array_equal(work[..., 0:5], later[0][..., 3:8])  # the cache holds q's angles
    work[..., 5:15] = 0.5  # garbage trigonometry for those angles
    assert not np.array_equal(step(warm, later)[0], step(fresh(), later)[0])
