"""The partial inverse of one J_s (a row-major 9-tuple), as `manipulator.partial_inverse`:
the Gram matrix and its closed-form eigenvalues, Sylvester's test, the exact inverse by
Cramer's rule and the damped least-squares rates by a one-sided (Hestenes) Jacobi SVD.

With W = J_s V, rates = V diag(1 / (sigma^2 + lambda^2)) W^T v, which equals
V diag(sigma / (sigma^2 + lambda^2)) U^T v without dividing by a vanishing sigma. No LAPACK
(numba's np.linalg needs scipy)."""

from __future__ import annotations

import math

import numpy as np

from calt_env.physics.kernel.codegen import jit

CONDITION_CAP = 1e16  # as manipulator.CONDITION_CAP
_TWO_THIRDS_PI = 2.0 * np.pi / 3.0  # as in _gram_eigenvalues
_JACOBI_TOL = 1e-15  # columns count as orthogonal when |w_p . w_q| <= tol |w_p| |w_q|
_EPS2 = np.finfo(np.float64).eps ** 2  # a column shorter than eps |other| counts as zero
_JACOBI_SWEEPS = 30  # a 3 x 3 one-sided Jacobi SVD converges in 3 to 5 sweeps


@jit(cache=True)
def _gram(J):
    """The 6 distinct entries of A = J^T J (A00, A11, A22, A01, A02, A12)."""
    return (
        J[0] * J[0] + J[3] * J[3] + J[6] * J[6],
        J[1] * J[1] + J[4] * J[4] + J[7] * J[7],
        J[2] * J[2] + J[5] * J[5] + J[8] * J[8],
        J[0] * J[1] + J[3] * J[4] + J[6] * J[7],
        J[0] * J[2] + J[3] * J[5] + J[6] * J[8],
        J[1] * J[2] + J[4] * J[5] + J[7] * J[8],
    )


@jit(cache=True)
def _gram_low_top(J):
    """(lowest, highest) eigenvalue of J^T J, clipped at 0, as `_gram_eigenvalues`."""
    A00, A11, A22, A01, A02, A12 = _gram(J)
    q = (A00 + A11 + A22) / 3.0
    off = A01 * A01 + A02 * A02 + A12 * A12
    d0, d1, d2 = A00 - q, A11 - q, A22 - q
    p = math.sqrt((d0 * d0 + d1 * d1 + d2 * d2 + 2.0 * off) / 6.0)
    safe_p = p if p > 0.0 else 1.0
    det_b = (
        d0 * (d1 * d2 - A12 * A12) - A01 * (A01 * d2 - A12 * A02) + A02 * (A01 * A12 - d1 * A02)
    ) / (safe_p * safe_p * safe_p)
    c = det_b / 2.0
    if c < -1.0:
        c = -1.0
    elif c > 1.0:
        c = 1.0
    phi = math.acos(c) / 3.0
    top = q + 2.0 * p * math.cos(phi)
    low = q + 2.0 * p * math.cos(phi + _TWO_THIRDS_PI)
    if low < 0.0:  # NaN stays NaN, as np.maximum
        low = 0.0
    if top < 0.0:
        top = 0.0
    return low, top


@jit(cache=True)
def _is_near(J, limit2):
    """lambda_min(J^T J) < limit2, by Sylvester's criterion on J^T J - limit2 I. False for
    NaN, as the closed-form test of `partial_inverse`."""
    A00, A11, A22, A01, A02, A12 = _gram(J)
    e0, e1, e2 = A00 - limit2, A11 - limit2, A22 - limit2
    if e0 <= 0.0:
        return True
    if e0 * e1 - A01 * A01 <= 0.0:
        return True
    det = e0 * (e1 * e2 - A12 * A12) - A01 * (A01 * e2 - A12 * A02) + A02 * (A01 * A12 - e1 * A02)
    return det <= 0.0


@jit(cache=True)
def _solve3(J, v0, v1, v2):
    """J^-1 v by the adjugate (Cramer's rule), as `manipulator._solve3`."""
    c00, c01, c02 = J[0], J[3], J[6]  # column 0
    c10, c11, c12 = J[1], J[4], J[7]  # column 1
    c20, c21, c22 = J[2], J[5], J[8]  # column 2
    x0 = c11 * c22 - c12 * c21  # c1 x c2
    x1 = c12 * c20 - c10 * c22
    x2 = c10 * c21 - c11 * c20
    det = c00 * x0 + c01 * x1 + c02 * x2
    y0 = v1 * c22 - v2 * c21  # v x c2
    y1 = v2 * c20 - v0 * c22
    y2 = v0 * c21 - v1 * c20
    w0 = c11 * v2 - c12 * v1  # c1 x v
    w1 = c12 * v0 - c10 * v2
    w2 = c10 * v1 - c11 * v0
    return (
        (v0 * x0 + v1 * x1 + v2 * x2) / det,
        (c00 * y0 + c01 * y1 + c02 * y2) / det,
        (c00 * w0 + c01 * w1 + c02 * w2) / det,
    )


@jit(cache=True, inline="always")
def _jacobi_angle(zeta):
    """(cos, sin, tan) of the Jacobi rotation that zeroes the off-diagonal g of a symmetric
    2 x 2 [[alpha, g], [g, beta]], zeta = (beta - alpha) / (2 g): the smaller root of
    t^2 + 2 zeta t - 1 = 0, |angle| <= pi / 4."""
    if abs(zeta) < 1e150:
        t = math.copysign(1.0, zeta) / (abs(zeta) + math.sqrt(1.0 + zeta * zeta))
    else:
        t = 0.5 / zeta
    c = 1.0 / math.sqrt(1.0 + t * t)
    return c, c * t, t


@jit(cache=True)
def _jacobi_rotation(a, b, va, vb):
    """The Jacobi rotation making columns a, b (3-tuples) orthogonal, applied to them and to
    the matching columns va, vb of V. Returns (rotated?, a, b, va, vb)."""
    alpha = a[0] * a[0] + a[1] * a[1] + a[2] * a[2]
    beta = b[0] * b[0] + b[1] * b[1] + b[2] * b[2]
    gamma = a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
    if not abs(gamma) > _JACOBI_TOL * math.sqrt(alpha * beta):  # also for NaN
        return False, a, b, va, vb
    if min(alpha, beta) <= _EPS2 * max(alpha, beta):
        return False, a, b, va, vb  # a column below round-off of the other: sigma = 0
    c, s, _ = _jacobi_angle((beta - alpha) / (2.0 * gamma))
    return (
        True,
        (c * a[0] - s * b[0], c * a[1] - s * b[1], c * a[2] - s * b[2]),
        (s * a[0] + c * b[0], s * a[1] + c * b[1], s * a[2] + c * b[2]),
        (c * va[0] - s * vb[0], c * va[1] - s * vb[1], c * va[2] - s * vb[2]),
        (s * va[0] + c * vb[0], s * va[1] + c * vb[1], s * va[2] + c * vb[2]),
    )


@jit(cache=True)
def _damped(J, v0, v1, v2, thr, max_damping):
    """Damped least-squares rates (`manipulator._damped_rates`) by a one-sided Jacobi SVD.

    Returns (rates 3-tuple, sigma_min, sigma_max)."""
    identity = ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0))
    rates, s_min, s_max, _ = _damped_from(J, v0, v1, v2, thr, max_damping, identity)
    return rates, s_min, s_max


@jit(cache=True)
def _damped_from(J, v0, v1, v2, thr, max_damping, V):
    """_damped with the Jacobi iteration started from the orthogonal V = (e0, e1, e2)
    (columns): from the previous RK4 stage's V it needs a sweep or two instead of three to
    five. Any start converges to an SVD of J, and the damped rates do not depend on which.
    Returns (rates, sigma_min, sigma_max, the final V)."""
    e0, e1, e2 = V
    w0, w1, w2 = _apply(J, e0), _apply(J, e1), _apply(J, e2)
    for _ in range(_JACOBI_SWEEPS):
        r01, w0, w1, e0, e1 = _jacobi_rotation(w0, w1, e0, e1)
        r02, w0, w2, e0, e2 = _jacobi_rotation(w0, w2, e0, e2)
        r12, w1, w2, e1, e2 = _jacobi_rotation(w1, w2, e1, e2)
        if not (r01 or r02 or r12):
            break
    # Now J e_j = w_j = sigma_j u_j: the gain on u_j . v is sigma_j / (sigma_j^2 + lambda_j^2).
    md2 = max_damping**2
    g0, s0 = _gain(w0, v0, v1, v2, thr, md2)
    g1, s1 = _gain(w1, v0, v1, v2, thr, md2)
    g2, s2 = _gain(w2, v0, v1, v2, thr, md2)
    rates = (
        e0[0] * g0 + e1[0] * g1 + e2[0] * g2,
        e0[1] * g0 + e1[1] * g1 + e2[1] * g2,
        e0[2] * g0 + e1[2] * g1 + e2[2] * g2,
    )
    return rates, min(s0, s1, s2), max(s0, s1, s2), (e0, e1, e2)


@jit(cache=True)
def _gain(w, v0, v1, v2, thr, md2):
    """(w . v / (sigma^2 + lambda^2), sigma) for a column w = sigma u of J V."""
    sigma = math.sqrt(w[0] * w[0] + w[1] * w[1] + w[2] * w[2])
    ratio = min(sigma / thr, 1.0)
    lam2 = md2 * (1.0 - ratio * ratio)  # 0 for sigma >= thr; > 0 where sigma = 0
    return (w[0] * v0 + w[1] * v1 + w[2] * v2) / (sigma * sigma + lam2), sigma


@jit(cache=True)
def _apply(J, r):
    """J r for a row-major 9-tuple J."""
    return (
        J[0] * r[0] + J[1] * r[1] + J[2] * r[2],
        J[3] * r[0] + J[4] * r[1] + J[5] * r[2],
        J[6] * r[0] + J[7] * r[1] + J[8] * r[2],
    )
