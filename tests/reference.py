"""Slow, independent oracles for the tests: one agent at a time, scipy rotations, finite
differences. Never imported by the package."""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation


def body_rotation(angles: np.ndarray) -> np.ndarray:
    """R = Rz(psi) Ry(theta) Rx(phi) from scipy's intrinsic ZYX Euler angles."""
    return Rotation.from_euler("ZYX", angles).as_matrix()


def joint_rotation(axis: np.ndarray, angle: float) -> np.ndarray:
    axis = np.asarray(axis, dtype=float)
    return Rotation.from_rotvec(axis / np.linalg.norm(axis) * angle).as_matrix()


def end_effector(q: np.ndarray, axes: np.ndarray, links: np.ndarray) -> np.ndarray:
    """x = p + R(Phi) [R01 p12 + R01 R12 p2T] for one agent, eqs (41)-(42)."""
    R01 = joint_rotation(axes[0], q[6])
    R12 = joint_rotation(axes[1], q[7])
    x_b = R01 @ links[0] + R01 @ R12 @ links[1]
    return q[0:3] + body_rotation(q[3:6]) @ x_b


def fd_jacobian(q: np.ndarray, axes: np.ndarray, links: np.ndarray, eps: float = 1e-6):
    """Central-difference d x / d q (3, 8)."""
    J = np.zeros((3, 8))
    for k in range(8):
        dq = np.zeros(8)
        dq[k] = eps
        J[:, k] = (end_effector(q + dq, axes, links) - end_effector(q - dq, axes, links)) / (
            2 * eps
        )
    return J


def closed_loop_rhs(config, offsets, command_fn):
    """Right side of the coupled ODE for solve_ivp, with q' from the finite-difference J_s.

    y = (q (N*8), x_c (3), v_c (3), v_ee (N*3)); command_fn(t, y, forces) -> (N, 3).
    """
    N = config.n_agents
    axes = np.asarray(config.joint_axes)
    links = np.asarray(config.link_vectors)
    k = np.asarray(config.stiffness)
    M, g = config.payload_mass, config.gravity
    cols = list(config.coordinates)
    force_level = config.action_mode == "force"
    m_agent = np.asarray(config.agent_mass)

    def rhs(t, y):
        q = y[: 8 * N].reshape(N, 8)
        x_c, v_c = y[8 * N : 8 * N + 3], y[8 * N + 3 : 8 * N + 6]
        v_ee = y[8 * N + 6 :].reshape(N, 3)
        x = np.array([end_effector(q[i], axes[i], links[i]) for i in range(N)])
        f = k[:, None] * (x - x_c - offsets)
        u = command_fn(t, y, f)
        velocity = v_ee if force_level else u
        dq = np.zeros((N, 8))
        for i in range(N):
            J_s = fd_jacobian(q[i], axes[i], links[i])[:, cols]
            dq[i, cols] = np.linalg.solve(J_s, velocity[i])
        a_c = f.sum(axis=0) / M - np.array([0.0, 0.0, g])
        a_ee = (u - f) / m_agent[:, None] if force_level else np.zeros((N, 3))
        return np.concatenate([dq.ravel(), v_c, a_c, a_ee.ravel()])

    return rhs
