"""Aerial-manipulator kinematics of Sec. 4 against independent oracles."""

import numpy as np
import pytest

from calt_env import scenarios
from calt_env.physics.manipulator import (
    ArmGeometry,
    euler_rate_matrix,
    geometric_jacobian,
    kinematics,
    partial_inverse,
    rotation,
)
from tests.reference import body_rotation, end_effector, fd_jacobian


def random_arm(rng: np.random.Generator, n: int) -> ArmGeometry:
    """Random joint axes and link vectors, so the test does not lean on the paper's zeros."""
    return ArmGeometry.from_config(rng.normal(size=(n, 2, 3)), 0.2 * rng.normal(size=(n, 2, 3)))


def random_q(rng: np.random.Generator, shape: tuple) -> np.ndarray:
    q = rng.uniform(-1.0, 1.0, size=(*shape, 8))
    q[..., 3:8] *= np.pi  # angles anywhere, pitch included
    return q


def test_rotation_matches_scipy_zyx():
    rng = np.random.default_rng(1)
    angles = rng.uniform(-np.pi, np.pi, size=(50, 3))
    np.testing.assert_allclose(rotation(angles), body_rotation(angles), atol=1e-12)


def test_euler_rate_matrix_gives_the_angular_velocity():
    """hat(omega) = R' R^T with omega = T(Phi) Phi', eq. (32), by central differences."""
    rng = np.random.default_rng(2)
    eps = 1e-6
    for _ in range(20):
        angles, rates = rng.uniform(-3, 3, 3), rng.normal(size=3)
        dR = (rotation(angles + eps * rates) - rotation(angles - eps * rates)) / (2 * eps)
        W = dR @ rotation(angles).T
        omega = np.array([W[2, 1], W[0, 2], W[1, 0]])
        np.testing.assert_allclose(euler_rate_matrix(angles) @ rates, omega, atol=1e-8)


def test_forward_kinematics_at_the_papers_initial_configuration():
    cfg = scenarios.make("paper-5.1")
    arm = ArmGeometry.from_config(cfg.joint_axes, cfg.link_vectors)
    x = kinematics(np.asarray(cfg.initial_q)[None], arm).x[0]
    np.testing.assert_allclose(x[0], [0.100, -0.171, 0.481], atol=5e-4)
    np.testing.assert_allclose(x[1], [0.000, 0.171, 0.461], atol=5e-4)


def test_forward_kinematics_matches_the_scipy_oracle():
    rng = np.random.default_rng(3)
    arm = random_arm(rng, 3)
    q = random_q(rng, (7, 3))
    x = kinematics(q, arm).x
    for b in range(7):
        for i in range(3):
            ref = end_effector(q[b, i], arm.axes[i], arm.links[i])
            np.testing.assert_allclose(x[b, i], ref, atol=1e-12)


def test_translational_jacobian_against_finite_differences():
    rng = np.random.default_rng(4)
    arm = random_arm(rng, 4)
    q = random_q(rng, (25, 4))
    J = kinematics(q, arm).J_t  # (25, 4, 3, 8)
    worst = 0.0
    for b in range(25):
        for i in range(4):
            ref = fd_jacobian(q[b, i], arm.axes[i], arm.links[i])
            worst = max(worst, float(np.abs(J[b, i] - ref).max()))
    assert worst < 1e-6, worst


def test_geometric_jacobian_rows_against_finite_differences():
    """All 12 rows: quadrotor and end-effector linear and angular velocities."""
    rng = np.random.default_rng(5)
    arm = random_arm(rng, 2)
    eps = 1e-6
    for _ in range(10):
        q = random_q(rng, (2,))
        J = geometric_jacobian(q, arm)  # (2, 12, 8)
        for k in range(8):
            dq = np.zeros((2, 8))
            dq[:, k] = eps
            plus, minus = kinematics(q + dq, arm), kinematics(q - dq, arm)
            for i in range(2):
                lin_quad = (q + dq)[i, :3] - (q - dq)[i, :3]
                lin_ee = plus.x[i] - minus.x[i]
                R = kinematics(q, arm).R[i]
                W_quad = (plus.R[i] - minus.R[i]) @ R.T
                # End-effector frame: body rotation times the two joint rotations.
                ee_plus, ee_minus, ee = (_ee_frame(qq[i], arm, i) for qq in (q + dq, q - dq, q))
                W_ee = (ee_plus - ee_minus) @ ee.T
                expected = np.concatenate([lin_quad, _vee(W_quad), lin_ee, _vee(W_ee)]) / (2 * eps)
                np.testing.assert_allclose(J[i, :, k], expected, atol=1e-6)


def _vee(W: np.ndarray) -> np.ndarray:
    return np.array([W[2, 1], W[0, 2], W[1, 0]])


def _ee_frame(q: np.ndarray, arm: ArmGeometry, i: int) -> np.ndarray:
    from tests.reference import joint_rotation

    return (
        body_rotation(q[3:6])
        @ joint_rotation(arm.axes[i, 0], q[6])
        @ joint_rotation(arm.axes[i, 1], q[7])
    )


@pytest.mark.parametrize("coordinates", [(0, 1, 5), (0, 1, 2), (2, 5, 6)])
def test_partial_inverse_reproduces_the_commanded_velocity(coordinates):
    """J_t q' = x' for the rates of (55)-(56), with every other rate zero."""
    rng = np.random.default_rng(6)
    cfg = scenarios.make("paper-5.1")
    arm = ArmGeometry.from_config(cfg.joint_axes, cfg.link_vectors)
    q = np.asarray(cfg.initial_q)[None] + 0.05 * rng.normal(size=(30, 2, 8))
    J_t = kinematics(q, arm).J_t
    v = rng.normal(size=(30, 2, 3))
    inv = partial_inverse(J_t, v, coordinates, singular_threshold=1e-3, max_damping=1e-2)
    if coordinates == (2, 5, 6):  # eta_1 about x and roll about x: J_s can be singular
        ok = inv.condition < 1e3
        v, inv_v, J_t, q_dot = v[ok], inv.velocity[ok], J_t[ok], inv.q_dot[ok]
    else:
        inv_v, q_dot = inv.velocity, inv.q_dot
    np.testing.assert_allclose(np.einsum("...ij,...j->...i", J_t, q_dot), v, atol=1e-10)
    np.testing.assert_allclose(inv_v, v, atol=1e-10)
    others = [k for k in range(8) if k not in coordinates]
    assert np.all(q_dot[..., others] == 0.0)


def test_partial_inverse_stays_finite_at_a_singular_jacobian():
    """Link 2 straight down: the arm's y lever vanishes and J_s over (x, y, roll) is singular."""
    arm = ArmGeometry.from_config((((1, 0, 0), (0, 1, 0)),), (((0, 0, -0.2), (0, 0, -0.2)),))
    q = np.zeros((1, 1, 8))
    J_t = kinematics(q, arm).J_t
    inv = partial_inverse(J_t, np.array([[[0.1, 0.2, 0.3]]]), (0, 1, 5), 0.02, 0.02)
    assert np.all(np.isfinite(inv.q_dot))
    assert inv.condition[0, 0] > 1e12
    # The reachable part (x, y) is still tracked; the unreachable z is not invented.
    np.testing.assert_allclose(inv.velocity[0, 0, :2], [0.1, 0.2], atol=1e-9)
    assert abs(inv.velocity[0, 0, 2]) < 1e-12


def test_damped_inverse_is_continuous_through_the_threshold():
    """Near the threshold the damping fades in smoothly: no jump in the rates."""
    arm = ArmGeometry.from_config((((1, 0, 0), (0, 1, 0)),), (((0, 0, -0.2), (0, 0.2, 0)),))
    rolls = np.linspace(0.55, 1.05, 2001)  # the y lever 0.2 (cos - sin) shrinks with roll
    q = np.zeros((rolls.size, 1, 8))
    q[:, 0, 5] = rolls
    J_t = kinematics(q, arm).J_t
    v = np.broadcast_to([0.0, 0.0, 0.1], (rolls.size, 1, 3))
    inv = partial_inverse(J_t, v, (0, 1, 5), 0.02, 0.02)
    assert np.all(np.isfinite(inv.q_dot))
    assert np.max(np.abs(np.diff(inv.q_dot[:, 0, 5]))) < 0.5


def test_reported_condition_number_is_the_2_norm_condition_of_J_s():
    rng = np.random.default_rng(7)
    arm = random_arm(rng, 3)
    q = random_q(rng, (40, 3))
    J_t = kinematics(q, arm).J_t
    inv = partial_inverse(J_t, rng.normal(size=(40, 3, 3)), (0, 1, 5), 0.02, 0.02)
    expected = np.minimum(np.linalg.cond(J_t[..., :, [0, 1, 5]]), 1e16)
    np.testing.assert_allclose(inv.condition, expected, rtol=1e-6)
