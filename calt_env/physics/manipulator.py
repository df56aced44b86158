"""Aerial-manipulator kinematics of Sec. 4, batched over any leading shape (...).

q = (p (3) m, Phi = (psi, theta, phi) rad ZYX yaw-pitch-roll, eta = (eta1, eta2) rad), eq. (30).
The arm: joint 1 rotates about `axes[0]` (body frame), joint 2 about `axes[1]` (link-1 frame);
`links[0]` = p12 and `links[1]` = p2T are the link vectors (m), eq. (41).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

CONDITION_CAP = 1e16  # reported condition number of an exactly singular J_s


def hat(v: np.ndarray) -> np.ndarray:
    """Skew matrix: hat(v) @ w = v x w. (..., 3) -> (..., 3, 3)."""
    out = np.zeros((*v.shape, 3))
    out[..., 0, 1], out[..., 0, 2] = -v[..., 2], v[..., 1]
    out[..., 1, 0], out[..., 1, 2] = v[..., 2], -v[..., 0]
    out[..., 2, 0], out[..., 2, 1] = -v[..., 1], v[..., 0]
    return out


def rotation(angles: np.ndarray) -> np.ndarray:
    """R(Phi) = Rz(psi) Ry(theta) Rx(phi) for Phi = (psi, theta, phi). (..., 3) -> (..., 3, 3)."""
    cps, sps = np.cos(angles[..., 0]), np.sin(angles[..., 0])
    cth, sth = np.cos(angles[..., 1]), np.sin(angles[..., 1])
    cph, sph = np.cos(angles[..., 2]), np.sin(angles[..., 2])
    R = np.empty((*angles.shape[:-1], 3, 3))
    R[..., 0, 0] = cps * cth
    R[..., 0, 1] = cps * sth * sph - sps * cph
    R[..., 0, 2] = cps * sth * cph + sps * sph
    R[..., 1, 0] = sps * cth
    R[..., 1, 1] = sps * sth * sph + cps * cph
    R[..., 1, 2] = sps * sth * cph - cps * sph
    R[..., 2, 0] = -sth
    R[..., 2, 1] = cth * sph
    R[..., 2, 2] = cth * cph
    return R


def euler_rate_matrix(angles: np.ndarray) -> np.ndarray:
    """T(Phi) of eq. (32): omega (inertial) = T (psi', theta', phi'). (..., 3) -> (..., 3, 3)."""
    cps, sps = np.cos(angles[..., 0]), np.sin(angles[..., 0])
    cth, sth = np.cos(angles[..., 1]), np.sin(angles[..., 1])
    T = np.zeros((*angles.shape[:-1], 3, 3))
    T[..., 0, 1], T[..., 0, 2] = -sps, cps * cth
    T[..., 1, 1], T[..., 1, 2] = cps, sps * cth
    T[..., 2, 0], T[..., 2, 2] = 1.0, -sth
    return T


def axis_rotation(axis: np.ndarray, angle: np.ndarray) -> np.ndarray:
    """Rodrigues: rotation by `angle` (...) rad about unit `axis` (..., 3). -> (..., 3, 3)."""
    K = hat(axis)
    s, c = np.sin(angle)[..., None, None], np.cos(angle)[..., None, None]
    return np.eye(3) + s * K + (1.0 - c) * (K @ K)


@dataclass(frozen=True)
class ArmGeometry:
    """Per-agent arm geometry as arrays: unit `axes` (N, 2, 3) and `links` (N, 2, 3) in m."""

    axes: np.ndarray
    links: np.ndarray

    @classmethod
    def from_config(cls, joint_axes: tuple, link_vectors: tuple) -> ArmGeometry:
        axes = np.asarray(joint_axes, dtype=float)
        axes = axes / np.linalg.norm(axes, axis=-1, keepdims=True)
        return cls(axes=axes, links=np.asarray(link_vectors, dtype=float))


@dataclass
class Kinematics:
    """Kinematic quantities of a batch of AMs at configuration q (..., N, 8).

    x: end-effector position (..., N, 3) m, eq. (42); R: body rotation (..., N, 3, 3);
    r: R x_b, arm vector in the inertial frame (..., N, 3) m; J_t: translational Jacobian
    (..., N, 3, 8), eq. (48); elbow: joint-2 position (..., N, 3) m (for rendering).
    """

    x: np.ndarray
    R: np.ndarray
    r: np.ndarray
    J_t: np.ndarray
    elbow: np.ndarray
    J_w_body: np.ndarray  # (..., N, 3, 2): end-effector angular-velocity columns, body frame


def kinematics(q: np.ndarray, arm: ArmGeometry) -> Kinematics:
    """Forward kinematics (41)-(42) and the translational Jacobian (48) at q (..., N, 8)."""
    p, angles, eta = q[..., 0:3], q[..., 3:6], q[..., 6:8]
    a1, a2 = arm.axes[:, 0], arm.axes[:, 1]  # (N, 3)
    p12, p2T = arm.links[:, 0], arm.links[:, 1]  # (N, 3)
    R01 = axis_rotation(a1, eta[..., 0])  # (..., N, 3, 3)
    R12 = axis_rotation(a2, eta[..., 1])
    tip_in_link1 = p12 + np.einsum("...ij,...j->...i", R12, p2T)  # p12 + R12 p2T
    x_b = np.einsum("...ij,...j->...i", R01, tip_in_link1)  # (41)
    # J_v = d x_b / d eta: joint 1 spins x_b about a1; joint 2 spins R12 p2T about R01 a2.
    a2_body = np.einsum("...ij,...j->...i", R01, a2)
    link2_body = np.einsum("...ij,...j->...i", R01, tip_in_link1 - p12)
    J_v = np.stack([np.cross(a1, x_b), np.cross(a2_body, link2_body)], axis=-1)  # (..., N, 3, 2)
    J_w = np.stack([np.broadcast_to(a1, a2_body.shape), a2_body], axis=-1)
    R = rotation(angles)
    r = np.einsum("...ij,...j->...i", R, x_b)
    T = euler_rate_matrix(angles)
    J_t = np.empty((*q.shape[:-1], 3, 8))
    J_t[..., :, 0:3] = np.eye(3)
    J_t[..., :, 3:6] = -hat(r) @ T  # omega x (R x_b) = -hat(R x_b) T Phi'
    J_t[..., :, 6:8] = R @ J_v
    elbow = p + np.einsum("...ij,...j->...i", R, np.einsum("...ij,...j->...i", R01, p12))
    return Kinematics(x=p + r, R=R, r=r, J_t=J_t, elbow=elbow, J_w_body=J_w)


def geometric_jacobian(q: np.ndarray, arm: ArmGeometry) -> np.ndarray:
    """The 12 x 8 geometric Jacobian (50)-(51) at q (..., N, 8) -> (..., N, 12, 8).

    Rows: quadrotor linear velocity, quadrotor angular velocity (inertial), end-effector
    linear velocity (= J_t), end-effector angular velocity (inertial), eq. (49).
    """
    kin = kinematics(q, arm)
    T = euler_rate_matrix(q[..., 3:6])
    J = np.zeros((*q.shape[:-1], 12, 8))
    J[..., 0:3, 0:3] = np.eye(3)
    J[..., 3:6, 3:6] = T
    J[..., 6:9, :] = kin.J_t
    J[..., 9:12, 3:6] = T
    J[..., 9:12, 6:8] = kin.R @ kin.J_w_body
    return J


@dataclass
class PartialInverse:
    """Result of mapping end-effector velocities to generalized rates, eqs (55)-(56).

    q_dot: generalized rates (..., N, 8), zero outside the chosen coordinates;
    velocity: the end-effector velocity those rates realize, J_t q_dot (..., N, 3);
    condition: condition number of J_s (..., N), capped at CONDITION_CAP.
    """

    q_dot: np.ndarray
    velocity: np.ndarray
    condition: np.ndarray


def _gram_eigenvalues(J: np.ndarray) -> np.ndarray:
    """Eigenvalues (ascending) of J^T J for 3 x 3 matrices J (..., 3, 3), closed form.

    The trigonometric solution of the symmetric 3 x 3 eigenproblem; their square roots are
    the singular values of J.
    """
    A = np.einsum("...ki,...kj->...ij", J, J)
    q = np.trace(A, axis1=-2, axis2=-1) / 3.0
    off = A[..., 0, 1] ** 2 + A[..., 0, 2] ** 2 + A[..., 1, 2] ** 2
    d0, d1, d2 = A[..., 0, 0] - q, A[..., 1, 1] - q, A[..., 2, 2] - q
    p = np.sqrt((d0**2 + d1**2 + d2**2 + 2.0 * off) / 6.0)
    safe_p = np.where(p > 0.0, p, 1.0)
    det_b = (
        d0 * (d1 * d2 - A[..., 1, 2] ** 2)
        - A[..., 0, 1] * (A[..., 0, 1] * d2 - A[..., 1, 2] * A[..., 0, 2])
        + A[..., 0, 2] * (A[..., 0, 1] * A[..., 1, 2] - d1 * A[..., 0, 2])
    ) / safe_p**3
    phi = np.arccos(np.clip(det_b / 2.0, -1.0, 1.0)) / 3.0
    top = q + 2.0 * p * np.cos(phi)
    low = q + 2.0 * p * np.cos(phi + 2.0 * np.pi / 3.0)
    eig = np.stack([low, 3.0 * q - top - low, top], axis=-1)
    return np.maximum(eig, 0.0)


def _solve3(J: np.ndarray, v: np.ndarray) -> np.ndarray:
    """J^-1 v for invertible 3 x 3 matrices (..., 3, 3) by the adjugate (Cramer's rule)."""
    c0, c1, c2 = J[..., :, 0], J[..., :, 1], J[..., :, 2]
    det = np.einsum("...i,...i->...", c0, np.cross(c1, c2))
    return (
        np.stack(
            [
                np.einsum("...i,...i->...", v, np.cross(c1, c2)),
                np.einsum("...i,...i->...", c0, np.cross(v, c2)),
                np.einsum("...i,...i->...", c0, np.cross(c1, v)),
            ],
            axis=-1,
        )
        / det[..., None]
    )


def partial_inverse(
    J_t: np.ndarray,
    velocity: np.ndarray,
    coordinates: tuple[int, int, int],
    singular_threshold: float,
    max_damping: float,
) -> PartialInverse:
    """(x', y', phi') = J_s^-1 x_i' with J_s = J_t[:, coordinates], other rates zero (55)-(56).

    Exact inverse while sigma_min(J_s) >= singular_threshold. Below it, damped least squares
    per singular direction j: rate gain sigma_j / (sigma_j^2 + lambda_j^2) with lambda_j^2 =
    max_damping^2 (1 - (sigma_j / threshold)^2), so the command's component along a vanishing
    direction fades out smoothly instead of blowing up, and the other components stay exact.
    J_t (..., N, 3, 8), velocity (..., N, 3) m/s.
    """
    cols = list(coordinates)
    J_s = J_t[..., :, cols]  # (..., N, 3, 3)
    sigma2 = _gram_eigenvalues(J_s)  # (..., N, 3) ascending
    # Margin: the closed form loses accuracy in sigma_min near singularity; the SVD path
    # below decides there, and is exact at the threshold, so the switch is continuous.
    near = sigma2[..., 0] < (1.1 * singular_threshold) ** 2
    rates = np.empty_like(velocity)
    well = ~near
    if well.any():
        rates[well] = _solve3(J_s[well], velocity[well])
    if near.any():
        rates[near] = _damped_rates(J_s[near], velocity[near], singular_threshold, max_damping)
        sigma2[near] = np.linalg.svd(J_s[near], compute_uv=False)[..., ::-1] ** 2
    q_dot = np.zeros((*velocity.shape[:-1], 8))
    q_dot[..., cols] = rates
    realized = np.einsum("...ij,...j->...i", J_s, rates)
    sigma_min, sigma_max = np.sqrt(sigma2[..., 0]), np.sqrt(sigma2[..., 2])
    with np.errstate(divide="ignore", invalid="ignore"):
        condition = np.where(sigma_min > 0.0, sigma_max / sigma_min, CONDITION_CAP)
    return PartialInverse(
        q_dot=q_dot, velocity=realized, condition=np.minimum(condition, CONDITION_CAP)
    )


def _damped_rates(
    J_s: np.ndarray, velocity: np.ndarray, singular_threshold: float, max_damping: float
) -> np.ndarray:
    """Damped least-squares rates V diag(gain) U^T v for (M, 3, 3) matrices near singularity."""
    U, sigma, Vt = np.linalg.svd(J_s)
    ratio = np.clip(sigma / singular_threshold, 0.0, 1.0)
    lam2 = (max_damping**2) * (1.0 - ratio**2)  # 0 for directions above the threshold
    gain = sigma / (sigma**2 + lam2)  # lam2 > 0 wherever sigma = 0
    u_t_v = np.einsum("...ji,...j->...i", U, velocity)
    return np.einsum("...ji,...j->...i", Vt, gain * u_t_v)
