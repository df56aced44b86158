"""The numba kernel (calt_env.physics.kernel) against the numpy physics it replaces.

The numpy side is run exactly as TransportSim.step / TransportSim._observe run it: rk4_step
over dynamics.derivatives, the velocity projection through partial_inverse after each
sub-step, contact_state + partial_inverse for the observation.
"""

from __future__ import annotations

import zlib

import numpy as np
import pytest

pytest.importorskip("numba")

from calt_env import scenarios, task_kernel  # noqa: E402
from calt_env.physics import kernel  # noqa: E402
from calt_env.physics.contact import CONTACT_MODELS  # noqa: E402
from calt_env.physics.dynamics import DynamicsParams  # noqa: E402
from calt_env.physics.manipulator import (  # noqa: E402
    CONDITION_CAP,
    ArmGeometry,
    _gram_eigenvalues,
    kinematics,
    partial_inverse,
)
from calt_env.sim import TransportSim  # noqa: E402
from tests.reference import contact_state, derivatives, rk4_step  # noqa: E402

THRESHOLD, DAMPING, GRAVITY = 0.1, 0.1, 9.81
RING_ARM = (((1.0, 0.0, 0.0), (0.0, -1.0, 0.0)), ((0.0, 0.0, -0.2), (0.0, -0.2, 0.0)))
DOWN_ARM = (((1.0, 0.0, 0.0), (0.0, 1.0, 0.0)), ((0.0, 0.0, -0.2), (0.0, 0.0, -0.2)))


# ------------------------------------------------------------------------------------------
# The numpy reference, as TransportSim runs it
# ------------------------------------------------------------------------------------------
def numpy_advance(state, command, p: DynamicsParams, h: float, n_substeps: int, project: bool):
    def deriv(y):
        return derivatives(y, command, p)

    with np.errstate(all="ignore"):
        for _ in range(n_substeps):
            state = rk4_step(deriv, state, h)
            if project:
                J_t = kinematics(state[0], p.arm).J_t
                v = partial_inverse(
                    J_t, state[3], p.coordinates, p.singular_threshold, p.max_damping
                ).velocity
                state = state[:3] + (v,)
    return state


def numpy_observe(q, xc, vee, command, p: DynamicsParams):
    with np.errstate(all="ignore"):
        kin, z, f = contact_state(q, xc, p.offsets, p.stiffness, p.arm, p.contact)
        inv = partial_inverse(
            kin.J_t,
            vee if p.force_level else command,
            p.coordinates,
            p.singular_threshold,
            p.max_damping,
        )
    return {
        "x": kin.x,
        "elbow": kin.elbow,
        "velocity": inv.velocity,
        "deformation": z,
        "force": f,
        "condition": inv.condition,
    }


def kernel_observe(q, xc, vee, command, p: DynamicsParams):
    B, N = q.shape[:2]
    out = {k: np.empty((B, N, 3)) for k in ("x", "elbow", "velocity", "deformation", "force")}
    out["condition"] = np.empty((B, N))
    state = (q, xc, np.zeros_like(xc), vee)
    derived = tuple(out[k] for k in ("x", "elbow", "velocity", "deformation", "force"))
    kernel.derive(state, command, p.kernel_arguments(False, 0.0, 1), derived + (out["condition"],))
    return out


def kernel_advance(state, command, p: DynamicsParams, h: float, n_substeps: int, project: bool):
    q, xc, vc, vee = (np.array(a, dtype=float, order="C") for a in state)
    kernel.advance((q, xc, vc, vee), command, p.kernel_arguments(project, h, n_substeps))
    return q, xc, vc, vee


def assert_close(got, ref, tol=1e-10, what=""):
    got, ref = np.asarray(got), np.asarray(ref)
    assert np.all(np.isfinite(got) == np.isfinite(ref)), what
    fin = np.isfinite(ref)
    err = np.abs(got[fin] - ref[fin]) / np.maximum(1.0, np.abs(ref[fin]))
    assert err.size == 0 or err.max() <= tol, f"{what}: max rel err {err.max():.3g}"


def assert_condition_close(got, ref):
    """Condition numbers agree up to the round-off of sigma_min: relative 1e-10 + 1e-14 c."""
    err = np.abs(got - ref)
    assert np.all(err <= 1e-10 * ref + 1e-14 * ref**2), f"max err {err.max():.3g}"


# ------------------------------------------------------------------------------------------
# Random cases
# ------------------------------------------------------------------------------------------
def make_case(rng, B, N, coords, force, contact, arm="random", near=False):
    """Random configurations, parameters and commands of B environments of N agents."""
    if arm == "random":
        axes = rng.normal(size=(N, 2, 3))
        links = rng.uniform(-0.25, 0.25, size=(N, 2, 3))
    else:
        geo = RING_ARM if arm == "ring" else DOWN_ARM
        axes, links = np.tile(geo[0], (N, 1, 1)), np.tile(geo[1], (N, 1, 1))
    geom = ArmGeometry.from_config(axes, links)
    q = np.empty((B, N, 8))
    q[..., 0:3] = rng.normal(0.0, 0.5, size=(B, N, 3))
    if near:  # roll near pi/4: the ring arm's phi column of J_s loses its z component
        q[..., 3:5] = rng.normal(0.0, 0.05, size=(B, N, 2))
        q[..., 5] = np.pi / 4 + rng.normal(0.0, 0.1, size=(B, N))
        q[..., 6:8] = rng.normal(0.0, 0.1, size=(B, N, 2))
    else:
        q[..., 3:8] = rng.uniform(-np.pi, np.pi, size=(B, N, 5))
        q[..., 4] *= 0.45  # keep the pitch off +-pi/2
    x = kinematics(q, geom).x
    xc = x.mean(axis=1) + rng.normal(0.0, 0.01, size=(B, 3))
    offsets = x - x.mean(axis=1, keepdims=True) + rng.normal(0.0, 0.01, size=(B, N, 3))
    stiffness = rng.uniform(50.0, 150.0, size=(B, N))
    if contact == "stiffening":
        stiffness = stiffness * 200.0
    p = DynamicsParams(
        contact=CONTACT_MODELS[contact],
        arm=geom,
        payload_mass=rng.uniform(0.3, 1.5, size=B),
        stiffness=stiffness,
        agent_mass=rng.uniform(0.8, 1.5, size=N),
        offsets=offsets,
        gravity=GRAVITY,
        force_level=force,
        coordinates=coords,
        singular_threshold=THRESHOLD,
        max_damping=DAMPING,
    )
    vc = rng.normal(0.0, 0.1, size=(B, 3))
    vee = rng.normal(0.0, 0.3, size=(B, N, 3)) if force else np.zeros((B, N, 3))
    command = rng.normal(0.0, 3.0 if force else 0.4, size=(B, N, 3))
    return (q, xc, vc, vee), command, p


def j_s(q, p):
    return kinematics(q, p.arm).J_t[..., :, list(p.coordinates)]


COORDS = [(0, 1, 5), (0, 1, 2), (2, 5, 6), (3, 4, 7)]
SHAPES = [(B, N) for B in (1, 7) for N in (1, 2, 5)]


@pytest.mark.parametrize("coords", COORDS, ids=str)
@pytest.mark.parametrize("force", [False, True], ids=["velocity", "force"])
@pytest.mark.parametrize("contact", ["linear", "stiffening"])
@pytest.mark.parametrize("arm", ["random", "ring-near"])
def test_advance_and_observe_match_numpy(coords, force, contact, arm):
    rng = np.random.default_rng(zlib.crc32(repr((coords, force, contact, arm)).encode()))
    h, n_substeps, n_steps = 0.005, 2, 5
    project = force and not set(coords) <= {0, 1, 2}
    n_near = 0
    for B, N in SHAPES:
        state, command, p = make_case(
            rng,
            B,
            N,
            coords,
            force,
            contact,
            "random" if arm == "random" else "ring",
            near=arm == "ring-near",
        )
        ref, got = state, state
        for step in range(n_steps):
            ref = numpy_advance(ref, command, p, h, n_substeps, project)
            got = kernel_advance(got, command, p, h, n_substeps, project)
            for name, a, b in zip(("q", "xc", "vc", "vee"), got, ref):
                assert_close(a, b, what=f"B={B} N={N} step {step}: {name}")
            obs_ref = numpy_observe(*ref[:2], ref[3], command, p)
            obs = kernel_observe(*got[:2], got[3], command, p)
            for name in ("x", "elbow", "velocity", "deformation", "force"):
                assert_close(obs[name], obs_ref[name], what=f"B={B} N={N} step {step}: {name}")
            assert_condition_close(obs["condition"], obs_ref["condition"])
            sigma2 = _gram_eigenvalues(j_s(ref[0], p))[..., 0]
            n_near += int(np.sum(sigma2 < (1.1 * THRESHOLD) ** 2))
    if coords != (0, 1, 2) and arm == "ring-near":
        assert n_near > 0  # the damped branch was exercised


def test_rk4_turns_beyond_the_series_match_numpy():
    """The RK4 groups take libm's sine and versine for a stage's turn beyond
    kernel.SERIES_TURN (a second loop after the vectorized polynomials): with long
    sub-steps and fast commands some agents turn that far within a step and others do not,
    and both move as the numpy oracle's RK4."""
    rng = np.random.default_rng(11)
    h, n_substeps = 0.05, 2
    state, command, p = make_case(rng, 64, 4, (0, 1, 5), False, "linear", "ring", near=True)
    command = command * 5.0
    got = kernel_advance(state, command, p, h, n_substeps, False)
    ref = numpy_advance(state, command, p, h, n_substeps, False)
    for name, a, b in zip(("q", "xc", "vc"), got, ref):
        assert_close(a, b, tol=1e-9, what=name)
    turn = np.abs(ref[0][..., 5] - state[0][..., 5])
    assert np.any(turn > 2 * kernel.SERIES_TURN) and np.any(turn < kernel.SERIES_TURN)


def test_velocity_projection_changes_vee():
    """The force-mode projection is exercised: near singular, J_s J_s^+ vee != vee."""
    rng = np.random.default_rng(5)
    state, command, p = make_case(rng, 7, 5, (0, 1, 5), True, "linear", "ring", near=True)
    plain = kernel_advance(state, command, p, 0.005, 2, False)
    projected = kernel_advance(state, command, p, 0.005, 2, True)
    ref = numpy_advance(state, command, p, 0.005, 2, True)
    assert np.abs(plain[3] - projected[3]).max() > 1e-3
    assert_close(projected[3], ref[3])


@pytest.mark.parametrize("coords", [(0, 1, 5), (2, 5, 6), (0, 1, 7)], ids=str)
def test_exactly_singular(coords):
    """Link 2 straight down (DOWN_ARM, phi column parallel to y); ring arm: phi and eta1 spin
    about the same axis (2, 5, 6), joint 2 spins link 2 about itself (0, 1, 7)."""
    arm = "down" if coords == (0, 1, 5) else "ring"
    rng = np.random.default_rng(1)
    state, command, p = make_case(rng, 3, 2, coords, True, "linear", arm)
    q = state[0]
    q[..., 3:8] = 0.0
    q[1, :, 5] = 0.3  # roll: still singular for the ring arm cases
    q[2, :, 6] = 0.4
    if coords == (0, 1, 5):
        q[1:] = q[0]
    sigma = np.linalg.svd(j_s(q, p), compute_uv=False)
    assert sigma[..., -1].max() < 1e-15
    obs = kernel_observe(q, *state[1:2], state[3], command, p)
    ref = numpy_observe(q, *state[1:2], state[3], command, p)
    for name in ("x", "elbow", "velocity", "deformation", "force"):
        assert np.all(np.isfinite(obs[name]))
        assert_close(obs[name], ref[name], what=name)
    assert np.all(obs["condition"] >= 1e15)
    exact = sigma[..., -1] == 0.0
    assert np.all(obs["condition"][exact] == CONDITION_CAP)
    got = kernel_advance((q, *state[1:]), command, p, 0.005, 2, True)
    want = numpy_advance((q, *state[1:]), command, p, 0.005, 2, True)
    for a, b in zip(got, want):
        assert np.all(np.isfinite(a))
        assert_close(a, b)


def test_condition_matches_numpy_cond():
    rng = np.random.default_rng(2)
    for coords, arm, near in [
        ((0, 1, 5), "random", False),
        ((0, 1, 5), "ring", True),
        ((2, 5, 6), "random", False),
        ((0, 1, 6), "random", False),
    ]:
        state, command, p = make_case(rng, 7, 5, coords, False, "linear", arm, near=near)
        obs = kernel_observe(state[0], state[1], state[3], command, p)
        with np.errstate(all="ignore"):
            ref = np.minimum(np.linalg.cond(j_s(state[0], p)), CONDITION_CAP)
        # The closed-form eigenvalues (exact branch) are accurate to ~1e-12 relative here.
        err = np.abs(obs["condition"] - ref)
        assert np.all(err <= 1e-8 * ref + 1e-14 * ref**2), err.max()


@pytest.mark.parametrize("B", [1, 7])
def test_advance_observe_is_advance_then_observe(B):
    rng = np.random.default_rng(6)
    state, command, p = make_case(rng, B, 3, (2, 5, 6), True, "stiffening", "random")
    got = kernel_advance(state, command, p, 0.005, 3, True)
    obs = kernel_observe(got[0], got[1], got[3], command, p)
    fused = [np.array(a) for a in state]
    out = tuple(
        np.empty_like(obs[k])
        for k in ("x", "elbow", "velocity", "deformation", "force", "condition")
    )
    physics = p.kernel_arguments(True, 0.005, 3)
    kernel.advance_observe(tuple(fused), command, physics, out)
    for a, b in zip(fused, got):
        np.testing.assert_array_equal(a, b)
    for a, k in zip(out, ("x", "elbow", "velocity", "deformation", "force", "condition")):
        np.testing.assert_array_equal(a, obs[k])


def test_advance_observe_for_a_layout_is_the_runtime_one():
    """The step compiled for the coordinates' layout (TransportSim.step's) and the one that
    reads the layout at run time give the same state and observation, bit for bit, on steps
    where agents take their closed form (in groups) and others RK4."""
    rng = np.random.default_rng(16)
    coords = (4, 2, 0)  # positions out of order, so that a swap would show (the ring test's)
    state, command, p = make_case(rng, 40, 3, coords, False, "linear")
    names = ("x", "elbow", "velocity", "deformation", "force", "condition")
    results = []
    code = kernel.layout_code(coords, force_level=False)
    for layout in (code, kernel.RUNTIME_LAYOUT):
        physics = p.kernel_arguments(False, 0.005, 3, exact=True)
        s = tuple(np.array(a) for a in state)
        out = tuple(np.empty(s[0].shape[:2] + ((3,) if k != "condition" else ())) for k in names)
        for _ in range(3):
            kernel.advance_observe(s, command, physics, out, layout)
        results.append((s, out, physics[-1]))
    (s1, out1, counts), (s2, out2, _) = results
    assert code != kernel.RUNTIME_LAYOUT
    assert counts[:, kernel.EXACT].sum() > 0 and counts[:, kernel.RK4_AGENTS].sum() > 0
    for a, b in zip(s1 + out1, s2 + out2):
        np.testing.assert_array_equal(a, b)


def test_a_layout_code_is_refused_for_physics_off_the_angle_path():
    """A literal layout code runs the angle path alone: on force-mode physics (or any other
    structure) the kernels would step the wrong equations, so the entry points refuse it
    before anything moves; RUNTIME_LAYOUT stays open to every physics in advance_observe."""
    rng = np.random.default_rng(3)
    state, command, p = make_case(rng, 2, 2, (0, 1, 5), True, "linear")
    physics = p.kernel_arguments(False, 0.005, 2)
    q = np.array(state[0])
    with pytest.raises(ValueError, match="layout: code 48"):
        kernel.advance_observe(state, command, physics, (q,) * 5 + (q[..., 0],), 48)
    np.testing.assert_array_equal(state[0], q)
    with pytest.raises(ValueError, match="layout"):
        task_kernel.step(*([None] * 4), physics, *([None] * 5), 48)
    kernel.check_layout(kernel.RUNTIME_LAYOUT, physics)
    # the task kernels of RUNTIME_LAYOUT hold only the other paths: angle physics need a code
    _, _, angle = make_case(rng, 2, 2, (0, 1, 5), False, "linear")
    angle_physics = angle.kernel_arguments(False, 0.005, 2)
    kernel.check_layout(kernel.RUNTIME_LAYOUT, angle_physics)  # the sim's loops take either
    with pytest.raises(ValueError, match="RUNTIME_LAYOUT, but these physics take the angle"):
        task_kernel.step(*([None] * 4), angle_physics, *([None] * 5), kernel.RUNTIME_LAYOUT)


def test_nan_state_propagates_like_numpy():
    rng = np.random.default_rng(3)
    state, command, p = make_case(rng, 2, 2, (0, 1, 5), True, "linear", "random")
    state[0][0, 1, 5] = np.nan
    got = kernel_advance(state, command, p, 0.005, 2, True)
    want = numpy_advance(state, command, p, 0.005, 2, True)
    for a, b in zip(got, want):
        np.testing.assert_array_equal(np.isnan(a), np.isnan(b))
    obs = kernel_observe(got[0], got[1], got[3], command, p)
    ref = numpy_observe(want[0], want[1], want[3], command, p)
    for name in obs:
        np.testing.assert_array_equal(np.isnan(obs[name]), np.isnan(ref[name]))


# ------------------------------------------------------------------------------------------
# Drop-in for TransportSim
# ------------------------------------------------------------------------------------------
@pytest.mark.parametrize(
    "overrides",
    [
        {},
        {"action_mode": "force"},
        {"action_mode": "force", "inverse_coordinates": (0, 1, 5)},
        {"contact_model": "stiffening", "stiffness": 2e4},
    ],
    ids=["velocity", "force", "force-projected", "stiffening"],
)
def test_matches_transport_sim(overrides):
    """TransportSim.step vs advance + observe on the sim's own arrays (ring, N = 4)."""
    cfg = scenarios.make("ring", n_agents=4, **overrides)
    sim = TransportSim(cfg, n_envs=7)
    rng = np.random.default_rng(4)
    sim.reset(rng)
    p = sim.params
    state = [a.copy() for a in (sim.q, sim.payload_position, sim.payload_velocity, sim._v_ee)]
    scale = cfg.action_scale
    for _ in range(6):
        command = rng.uniform(-0.3, 0.3, size=sim.q.shape[:2] + (3,)) * scale
        sim.step(command)
        kernel.advance(tuple(state), command, sim.physics_arguments())
        for a, b in zip(state, (sim.q, sim.payload_position, sim.payload_velocity, sim._v_ee)):
            assert_close(a, b)
        obs = kernel_observe(state[0], state[1], state[3], command, p)
        for name, ref in [
            ("x", sim.ee_position),
            ("elbow", sim.elbow_position),
            ("velocity", sim.ee_velocity),
            ("deformation", sim.deformation),
            ("force", sim.contact_force),
        ]:
            assert_close(obs[name], ref, what=name)
        assert_condition_close(obs["condition"], sim.condition)


@pytest.mark.parametrize(
    "name, overrides",
    [
        ("ring", {"n_agents": 4}),
        ("paper-5.1", {"action_mode": "force", "payload_mass": (0.2, 2.0)}),
        ("ring", {"n_agents": 3, "payload_initial_position": (0.1, -0.2, 0.3)}),
    ],
)
def test_partial_reset_matches_numpy_statement(name, overrides):
    """TransportSim.reset (kernel.reset_rows) against the numpy statement of a new episode:
    the draws in their order (mass, stiffness scale, position and angle noise, deformation
    noise), the load undeformed before its noise (r_i = x_i - x_c, x_c the agents' mean or
    the configured start), at rest, the derived quantities those of the new state; the
    environments not reset keep every array."""
    config = scenarios.make(
        name,
        initial_position_noise=0.01,
        initial_angle_noise=0.02,
        initial_deformation_noise=0.005,
        stiffness_scale_range=(0.5, 1.5),
        **overrides,
    )
    B, N = 6, config.n_agents
    sim = TransportSim(config, n_envs=B)
    sim.reset(np.random.default_rng(1))
    sim.step(np.random.default_rng(2).uniform(-0.1, 0.1, (B, N, 3)))
    mask = np.array([True, False, True, True, False, False])
    keep = {k: getattr(sim, k).copy() for k in ("q", "payload_position", "ee_position")}
    sim.reset(np.random.default_rng(7), mask)

    rng, n = np.random.default_rng(7), int(mask.sum())
    lo, hi = config.payload_mass_range
    mass = rng.uniform(lo, hi, size=n) if hi > lo else np.full(n, lo)
    s_lo, s_hi = config.stiffness_scale_range
    stiffness = np.asarray(config.stiffness) * rng.uniform(s_lo, s_hi, size=(n, N))
    q = np.broadcast_to(np.asarray(config.initial_q, float), (n, N, 8)).copy()
    q[..., 0:3] += rng.normal(0.0, 0.01, size=(n, N, 3))
    q[..., 3:8] += rng.normal(0.0, 0.02, size=(n, N, 5))
    x = kinematics(q, sim.arm).x
    start = config.payload_initial_position
    x_c = x.mean(axis=1) if start is None else np.tile(np.asarray(start, float), (n, 1))
    offsets = x - x_c[:, None, :]
    x_c = x_c + rng.normal(0.0, 0.005, size=(n, 3))

    np.testing.assert_allclose(sim.params.payload_mass[mask], mass, rtol=0, atol=0)
    np.testing.assert_allclose(sim.params.stiffness[mask], stiffness, rtol=1e-15)
    np.testing.assert_array_equal(sim.q[mask], q)
    np.testing.assert_allclose(sim.params.offsets[mask], offsets, atol=1e-14)
    np.testing.assert_allclose(sim.payload_position[mask], x_c, atol=1e-14)
    assert not sim.payload_velocity[mask].any() and not sim._v_ee[mask].any()
    assert not sim.time[mask].any() and not sim.steps[mask].any()
    p = sim.params
    kin, z, f = contact_state(q, x_c, offsets, stiffness, p.arm, p.contact)
    np.testing.assert_allclose(sim.ee_position[mask], kin.x, atol=1e-14)
    np.testing.assert_allclose(sim.elbow_position[mask], kin.elbow, atol=1e-14)
    np.testing.assert_allclose(sim.deformation[mask], z, atol=1e-14)
    np.testing.assert_allclose(sim.contact_force[mask], f, rtol=1e-12, atol=1e-12)
    assert not sim.ee_velocity[mask].any()  # at rest: nothing commanded, nothing integrated
    for k, before in keep.items():
        np.testing.assert_array_equal(getattr(sim, k)[~mask], before[~mask])


@pytest.mark.parametrize(
    "threshold, damping", [(0.1, 0.1), (0.1, 0.05), (0.3, 0.5), (1.5, 0.2)], ids=str
)
def test_closed_form_damped_rates_match_the_svd(threshold, damping):
    """_angle_rates' damped branch (the eigenvalues of J_s^T J_s in closed form, f(A) by
    Sylvester's formula) against numpy's SVD (`_damped_rates`), for angle columns from far
    off to exactly on the singularity, with both small eigenvalues below, across and above
    the threshold (threshold 1.5: the eigenvalue 1 is damped too), and columns without a
    position component (the diagonal case)."""
    from calt_env.physics.manipulator import _damped_rates

    @kernel.jit()  # the kernels' error model: the cases not taken may divide by zero
    def damped(c, v):
        return kernel._angle_rates(c[0], c[1], c[2], v[0], v[1], v[2], True, threshold, damping)

    rng = np.random.default_rng(7)
    n = 4000
    c = rng.normal(size=(n, 3)) * 10.0 ** rng.uniform(-1.5, 0.5, size=(n, 1))
    c[:, 2] = rng.normal(size=n) * threshold * 10.0 ** rng.uniform(-6, 1.5, size=n)
    c[: n // 10, rng.integers(2)] = 0.0
    c[n // 10 : n // 5, :2] = 0.0  # J_s^T J_s diagonal
    c[n // 5 : n // 5 + 20, 2] = 0.0  # exactly singular
    v = rng.normal(size=(n, 3))
    J = np.zeros((n, 3, 3))
    J[:, 0, 0] = J[:, 1, 1] = 1.0
    J[:, :, 2] = c
    want = _damped_rates(J, v, threshold, damping)
    got = np.array([damped(c[i], v[i]) for i in range(n)])
    sigma = np.linalg.svd(J, compute_uv=False)  # lam1, lam2 = sigma_min^2, sigma_max^2
    across = (sigma[:, -1] < threshold) & (sigma[:, 0] > threshold)
    one_side = sigma[:, -1] >= threshold if threshold < 1.0 else sigma[:, 0] <= threshold
    assert across.mean() > 0.05 and one_side.mean() > 0.05
    scale = np.abs(want).max(axis=1, keepdims=True)
    assert np.all(np.abs(got - want) <= 1e-10 * scale), np.abs(got - want).max()


# ------------------------------------------------------------------------------------------
# The elementary functions the kernels write out themselves
# ------------------------------------------------------------------------------------------
def test_fma_rounds_once():
    """kernel.fma is a fused multiply-add: 0.1 * 10 rounds to exactly 1.0, so an unfused
    multiply then add gives 0, where the single rounding keeps the product's error."""
    from numba import njit

    fused = njit(lambda a, b, c: kernel.fma(a, b, c))
    assert 0.1 * 10.0 - 1.0 == 0.0
    assert fused(0.1, 10.0, -1.0) == 2.0**-54  # 0.1 is 1/10 + 2^-54 / 10: the product's excess
    assert fused(2.0, 3.0, 1.0) == 7.0


def _ulps(value: np.ndarray, exact: np.ndarray) -> float:
    """Largest |value - exact| in units of the last place of exact."""
    return float(np.max(np.abs(value - exact) / np.spacing(np.abs(exact))))


def test_polynomial_turns_are_within_their_ulps():
    """The sine and versine of an RK4 stage's turn (polynomials for |delta| <= 1/4, libm
    beyond) and the turn angle of the exact step with its 1 - cos (the atan series for
    |delta| <= 0.249, atan2 beyond), on both sides of each switch, against mpmath at 40
    digits: within 1 ulp (sine), 2 (versine, angle) and 3 (the angle's 1 - cos, which
    inherits the angle's rounding)."""
    from numba import njit

    mpmath = pytest.importorskip("mpmath")
    mpmath.mp.dps = 40

    @njit
    def turns(deltas):
        out = np.empty((deltas.size, 4))
        for i in range(deltas.size):
            d = deltas[i]
            out[i, 0], out[i, 1] = kernel._sin_versine(d)
            sd, cd = np.sin(d), np.cos(d)
            out[i, 2], out[i, 3] = kernel._turn_angle(sd, cd, 3.0 * sd, 3.0 * cd)
        return out

    deltas = np.concatenate([np.linspace(-0.6, 0.6, 4801), [1e-9, -3e-5, 0.2499, 0.2501]])
    deltas = deltas[deltas != 0.0]
    out = turns(deltas)
    exact = [mpmath.mpf(float(d)) for d in deltas]
    # the turn the exact step sees: the angle of the rounded (sin, cos) it is given
    turned = [mpmath.atan2(mpmath.mpf(np.sin(d)), mpmath.mpf(np.cos(d))) for d in deltas]
    assert _ulps(out[:, 0], np.array([float(mpmath.sin(d)) for d in exact])) <= 1.0
    assert _ulps(out[:, 1], np.array([float(1 - mpmath.cos(d)) for d in exact])) <= 2.0
    assert _ulps(out[:, 2], np.array([float(a) for a in turned])) <= 2.0
    assert _ulps(out[:, 3], np.array([float(1 - mpmath.cos(a)) for a in turned])) <= 3.0
