"""Fused numba kernels for the hot path of `TransportSim.step` and `TransportSim._observe`.

`advance` integrates the coupled ODE (tests/reference.py::derivatives states it in numpy)
with `n_substeps` classical RK4 steps (and, in force mode with angular coordinates, the
projection vee <- J_s J_s^+ vee after each sub-step, so the velocity state never outruns a
singular arm), in place;
`observe` computes what `TransportSim._observe` stores. Both follow the numpy code of
`manipulator.kinematics` / `manipulator.partial_inverse` / `contact` operation by operation
where it matters, so results agree with it to round-off (~1e-15 relative per evaluation).

Differences in method, none of which changes a result beyond round-off:
  * Coordinates of two positions and one angle at the velocity level (the paper's (x, y,
    roll)) take their own path, `_angle_range`: J_s = [e_pa, e_pb, c] has closed-form
    eigenvalues of J_s^T J_s, damped rates and condition number, each agent moves alone (in
    closed form, or on its own RK4 with the end-effector turned about the angle's axis per
    stage, the RK4 agents of a range of environments stage by stage together) and the
    payload takes RK4 against the agents' stage anchors (docs/physics.md). What follows
    describes the general path, which serves the rest.
  * J_t is never formed: only the 3 columns of J_s = J_t[:, coordinates] are computed. The
    rates are nonzero only in those coordinates, so the other 5 entries of q stay constant
    over a control step: their trigonometry, the body-frame arm (if neither joint angle is
    chosen) and the body rotation (if no Euler angle is chosen) are computed once per call.
  * The damped branch uses a one-sided (Hestenes) Jacobi SVD of J_s, i.e. the Jacobi
    rotations that diagonalize J_s^T J_s, applied to the columns of J_s: with W = J_s V,
    rates = V diag(1 / (sigma^2 + lambda^2)) W^T v, which equals V diag(sigma / (sigma^2 +
    lambda^2)) U^T v without dividing by a vanishing sigma. No LAPACK (numba's np.linalg
    needs scipy).
  * `observe` decides between the exact and the damped inverse with the closed-form Gram
    eigenvalues of `_gram_eigenvalues`, exactly as `partial_inverse` does (the decision also
    selects how the condition number is computed). `advance` needs only the decision, and
    takes it with Sylvester's test of J_s^T J_s - (1.1 threshold)^2 I for positive
    definiteness (no trigonometry). The two tests can only disagree within round-off of
    sigma_min = 1.1 threshold, where both branches give the exact inverse (the damping is zero
    for sigma >= threshold), so the rates agree there to round-off as well.

The hot path works on scalars and tuples only (no array views), so that no reference counting
happens per agent and per stage. Inputs must be float64 (coordinates int64); pass
C-contiguous arrays to avoid a second compilation.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange
from numba.core import types
from numba.extending import intrinsic

from calt_env.physics import threads
from calt_env.physics.contact import STIFFENING

# Every kernel here and in task_kernel.py is compiled with error_model="numpy": a float
# division by zero gives inf or NaN, as in numpy, and an integer // or % by zero 0, where
# numba's default ("python") raises ZeroDivisionError. No divisor whose quotient is used is
# zero on a valid input: the integer divisions are by N >= 1 or by constants, and the float
# ones are guarded by a test beside them or by the config's validation (thresholds, damping
# and masses finite and > 0). The branch-free code of the groups (_lane_stage, _exact_lanes,
# _observe_lanes, and _turn_series, _exact_turn and _angle_rates in them) also computes the
# cases it then drops, which may divide by zero: there the numpy model is needed for the
# result, not only for speed. Were a used divisor ever zero, the task step
# would end that episode as
# NON_FINITE rather than stop halfway through its environments (the bare simulation
# carries the NaN in its state). The default also put a branch to a raise after every
# division, and past those branches numba's reference-count pruning gave up: the arrays
# handed to inlined helpers were incref'd and decref'd on every call (NRT_incref /
# NRT_decref took 17 % of a step's perf samples at 16384 x 4, 1.8 % with the numpy model).
# Paired on one thread, bit-identical: 1.05-1.21x per step at 1024 environments (512 at
# N = 8) (docs/architecture.md).


def jit(**options):
    """numba's njit with the error model above: the decorator of every kernel here and in
    task_kernel.py (options: cache, inline, parallel)."""
    return njit(error_model="numpy", **options)


@intrinsic
def fma(typingctx, a, b, c):
    """a * b + c rounded once (LLVM's llvm.fma: one fused multiply-add instruction on a CPU
    that has it, a correctly rounded library call on one that does not), for float64 a, b, c.
    Written out where it pays, never left to the compiler: numba's fastmath "contract" lets
    LLVM fuse per compilation context, so two kernels inlining the same function stopped
    agreeing bit for bit (docs/architecture.md); an explicit fma rounds the same everywhere."""
    if not all(isinstance(x, types.Float) for x in (a, b, c)):
        return None
    signature = types.float64(types.float64, types.float64, types.float64)

    def codegen(context, builder, sig, args):  # numba has cast the arguments to float64
        return builder.fma(*args)

    return signature, codegen


CONDITION_CAP = 1e16  # as manipulator.CONDITION_CAP
_TWO_THIRDS_PI = 2.0 * np.pi / 3.0  # as in _gram_eigenvalues
_JACOBI_TOL = 1e-15  # columns count as orthogonal when |w_p . w_q| <= tol |w_p| |w_q|
_EPS2 = np.finfo(np.float64).eps ** 2  # a column shorter than eps |other| counts as zero
_TINY = 1e-200  # |(ca, cb)|^2 below it: the coupling (~1e-100) to the positions is dropped
_JACOBI_SWEEPS = 30  # a 3 x 3 one-sided Jacobi SVD converges in 3 to 5 sweeps


# Threads over environments pay from this many agents per call on. Under workqueue a launch
# costs 0.1-0.3 ms here (waking its workers; about 1 ms after a few ms idle), a serial
# agent-step of the task 0.3-0.6 us: serial was faster in 9 of 10 runs at 512 and 1024
# agents, even at 2048 agents in 4 of 6, threaded faster from 4096 agents on. Under tbb
# (calt_env/physics/threads.py) the worker is awake and the caller works too: threaded over
# serial, ring, random actions, medians of 3 paired runs, 1.50x at 128 x 4 and 1.94x at
# 512 x 2 (docs/architecture.md).
PARALLEL_MIN_AGENTS = 512 if threads.LAYER == "tbb" else 2048


# A threaded loop over ranges of CHUNK environments is cut into pieces of SHARE_RANGES
# ranges from SHARED_FROM agents per call on (threads.call's chunk), which tbb balances
# between the threads (workqueue: equal shares still); below that it is split into one share
# per thread up front. In two runs of python -m benchmarks.schedule (N = 4), 8192 x 4 and
# 16384 x 4 task steps ran 1.15-1.34x faster in pieces with a process spinning on one of the
# two cores, and 1.00-1.17x faster without one (this VM's two cores run at uneven speeds at
# times: a one-thread step pinned to each took 4.2-6.1 ms in four runs in a row); at
# 4096 x 4 pieces gained nothing measurable. The threshold counts agents: a range's work
# grows with N.
SHARE_RANGES = 8
SHARED_FROM = 8192 * 4


def range_chunk(n_envs: int, n_agents: int) -> int:
    """threads.call's chunk for a loop over the ranges of n_envs environments of n_agents."""
    return SHARE_RANGES if n_envs * n_agents >= SHARED_FROM else 0


def use_threads(n_envs: int, n_agents: int) -> bool:
    """Whether a kernel call over n_envs environments of n_agents agents launches threads
    (never for one range of CHUNK environments: the loops run over ranges)."""
    return n_envs * n_agents >= PARALLEL_MIN_AGENTS and n_envs > CHUNK


# ------------------------------------------------------------------------------------------
# Kinematics of one agent, `manipulator.kinematics`
# ------------------------------------------------------------------------------------------
@jit(cache=True, inline="always")
def _arm(a1, a2, p12, p2T, c1, s1, c2, s2):
    """The body-frame arm at eta = (eta1, eta2), given cos/sin of both. a1, a2, p12, p2T are
    3-tuples. Returns (x_b (41), J_v[:, 0], J_v[:, 1], R01 p12), 12 floats."""
    ax, ay, az = a1
    bx, by, bz = a2
    p12x, p12y, p12z = p12
    ux, uy, uz = p2T
    # R01 = I + s K + (1 - c) K K (Rodrigues, K = hat(a1)); R12 likewise with a2.
    o1, o2 = 1.0 - c1, 1.0 - c2
    a00 = 1.0 + o1 * (-az * az - ay * ay)
    a01 = -s1 * az + o1 * (ay * ax)
    a02 = s1 * ay + o1 * (az * ax)
    a10 = s1 * az + o1 * (ax * ay)
    a11 = 1.0 + o1 * (-az * az - ax * ax)
    a12 = -s1 * ax + o1 * (az * ay)
    a20 = -s1 * ay + o1 * (ax * az)
    a21 = s1 * ax + o1 * (ay * az)
    a22 = 1.0 + o1 * (-ay * ay - ax * ax)
    b00 = 1.0 + o2 * (-bz * bz - by * by)
    b01 = -s2 * bz + o2 * (by * bx)
    b02 = s2 * by + o2 * (bz * bx)
    b10 = s2 * bz + o2 * (bx * by)
    b11 = 1.0 + o2 * (-bz * bz - bx * bx)
    b12 = -s2 * bx + o2 * (bz * by)
    b20 = -s2 * by + o2 * (bx * bz)
    b21 = s2 * bx + o2 * (by * bz)
    b22 = 1.0 + o2 * (-by * by - bx * bx)
    # tip_in_link1 = p12 + R12 p2T; x_b = R01 tip_in_link1
    tx = p12x + (b00 * ux + b01 * uy + b02 * uz)
    ty = p12y + (b10 * ux + b11 * uy + b12 * uz)
    tz = p12z + (b20 * ux + b21 * uy + b22 * uz)
    xbx = a00 * tx + a01 * ty + a02 * tz
    xby = a10 * tx + a11 * ty + a12 * tz
    xbz = a20 * tx + a21 * ty + a22 * tz
    # J_v[:, 0] = a1 x x_b; J_v[:, 1] = (R01 a2) x (R01 (tip_in_link1 - p12))
    gx = a00 * bx + a01 * by + a02 * bz
    gy = a10 * bx + a11 * by + a12 * bz
    gz = a20 * bx + a21 * by + a22 * bz
    dx, dy, dz = tx - p12x, ty - p12y, tz - p12z
    hx = a00 * dx + a01 * dy + a02 * dz
    hy = a10 * dx + a11 * dy + a12 * dz
    hz = a20 * dx + a21 * dy + a22 * dz
    return (
        xbx,
        xby,
        xbz,
        ay * xbz - az * xby,
        az * xbx - ax * xbz,
        ax * xby - ay * xbx,
        gy * hz - gz * hy,
        gz * hx - gx * hz,
        gx * hy - gy * hx,
        a00 * p12x + a01 * p12y + a02 * p12z,
        a10 * p12x + a11 * p12y + a12 * p12z,
        a20 * p12x + a21 * p12y + a22 * p12z,
    )


@jit(cache=True)
def _rotation(cps, sps, cth, sth, cph, sph):
    """R(Phi) = Rz(psi) Ry(theta) Rx(phi), row-major 9-tuple, as `manipulator.rotation`."""
    return (
        cps * cth,
        cps * sth * sph - sps * cph,
        cps * sth * cph + sps * sph,
        sps * cth,
        sps * sth * sph + cps * cph,
        sps * sth * cph - cps * sph,
        -sth,
        cth * sph,
        cth * cph,
    )


@jit(cache=True)
def _column(j, R, r, arm, cps, sps, cth, sth):
    """Column j of J_t (48) as a 3-tuple: I, -hat(r) T(Phi), R J_v."""
    if j < 3:
        return (1.0 if j == 0 else 0.0, 1.0 if j == 1 else 0.0, 1.0 if j == 2 else 0.0)
    rx, ry, rz = r
    if j < 6:  # -hat(r) T[:, j - 3] = T[:, j - 3] x r, T of eq. (32)
        if j == 3:
            t0, t1, t2 = 0.0, 0.0, 1.0
        elif j == 4:
            t0, t1, t2 = -sps, cps, 0.0
        else:
            t0, t1, t2 = cps * cth, sps * cth, -sth
        return (rz * t1 - ry * t2, -rz * t0 + rx * t2, ry * t0 - rx * t1)
    o = 3 if j == 6 else 6
    vx, vy, vz = arm[o], arm[o + 1], arm[o + 2]
    return (
        R[0] * vx + R[1] * vy + R[2] * vz,
        R[3] * vx + R[4] * vy + R[5] * vz,
        R[6] * vx + R[7] * vy + R[8] * vz,
    )


@jit(cache=True)
def _outer(p, R, arm, cps, sps, cth, sth, c0, c1, c2):
    """End-effector position x = p + R x_b (42) and J_s = J_t[:, (c0, c1, c2)].

    Returns (x, J_s) as a 3-tuple and a row-major 9-tuple."""
    xbx, xby, xbz = arm[0], arm[1], arm[2]
    rx = R[0] * xbx + R[1] * xby + R[2] * xbz
    ry = R[3] * xbx + R[4] * xby + R[5] * xbz
    rz = R[6] * xbx + R[7] * xby + R[8] * xbz
    r = (rx, ry, rz)
    u = _column(c0, R, r, arm, cps, sps, cth, sth)
    v = _column(c1, R, r, arm, cps, sps, cth, sth)
    w = _column(c2, R, r, arm, cps, sps, cth, sth)
    x = (p[0] + rx, p[1] + ry, p[2] + rz)
    return x, (u[0], v[0], w[0], u[1], v[1], w[1], u[2], v[2], w[2])


# ------------------------------------------------------------------------------------------
# The partial inverse of one J_s (row-major 9-tuple), `manipulator.partial_inverse`
# ------------------------------------------------------------------------------------------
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


# ------------------------------------------------------------------------------------------
# The exact propagator of the velocity level (docs/physics.md, "The exact propagator")
# ------------------------------------------------------------------------------------------
NO_CLOSED_FORM, POSITIONS, TWO_POSITIONS_ONE_ANGLE = 0, 1, 2  # closed_form_family
# Columns of path_counts (B, 4): control steps whose agents and payload all moved in closed
# form (EXACT), all on RK4 sub-steps (RK4), some of each (MIXED: some agents on RK4, or only
# the payload); and agent-steps on RK4 sub-steps (RK4_AGENTS), the MIXED steps' included.
EXACT, RK4, MIXED, RK4_AGENTS = 0, 1, 2, 3
# Columns of an agent's row in advance_env's `line` (N, 7): its end-effector at the start
# (0:3, m), 1.0 when it moves on its exact line (LINE_ON), its chosen coordinates after the
# step (LINE_NEW:).
LINE_ON, LINE_NEW = 3, 4
# The two-positions-one-angle path keeps a scratch row per agent of the environments it
# steps together (_angle_range; scratch_columns): the start (0:3) and LINE_ON as in `line`;
# from _LANE an agent's RK4 start and, once _rk4_lanes has run, its result (the RK4 itself
# runs in _rk4_lanes' block); then from _ANCHOR the end-effector at each RK4 stage of an
# agent off its line (3 per stage). Allocated per range, not kept in `work`: a wider `work`
# is streamed through the caches whole at every step, which costs more at large B than the
# allocation (measured: 24 lane columns in `work` took 11 % more per agent-step at
# B = 16384 than at 1024).
_LANE = 4
# An RK4 agent's columns from _LANE: its end-effector x0 (m) and angle column c0 at the
# start, d0 = n x c0 (n the angle's axis), the command u (m/s), all four in the order
# (pa, pb, k) of the layout, then the start coordinates (a0, b0, theta0) and its
# coordinates y (pa, pb, angle), 3 each: y is the start until _rk4_lanes leaves the RK4's
# result there.
_X0, _C0, _D0, _U, _Q0, _Y = 4, 7, 10, 13, 16, 19
_ANCHOR = 22
# `work` (B, N, _CACHED) of physics keeps, from one step to the next, the five angles q[3:8]
# an agent's last step ended at and their trigonometry (_trig), so that the next step starts
# without a sine or cosine of the four angles it does not move. NaN angles (a new array)
# match no configuration.
_CACHED = 15


@jit(cache=True)
def scratch_columns(n_substeps):
    """Columns of _angle_range's scratch rows."""
    return _ANCHOR + 12 * n_substeps


def new_work(n_envs: int, n_agents: int) -> np.ndarray:
    """The array `work` (B, N, _CACHED) of physics, its trigonometry cache empty."""
    return np.full((n_envs, n_agents, _CACHED), np.nan)


# The exact step's end-effectors must land on x_i + u_i dt to this (m, relative to 1 + |x|):
# the inverse kinematics is checked, not trusted.
_LANDING_TOL = 1e-11


def closed_form_family(coordinates) -> int:
    """Which closed-form inverse kinematics the coordinates admit: POSITIONS (all three are
    quadrotor-position indices), TWO_POSITIONS_ONE_ANGLE (two positions and one angle: the
    third axis is a cos + b sin = c in that angle), else NO_CLOSED_FORM."""
    positions = sum(1 for c in coordinates if c < 3)
    if positions == 3:
        return POSITIONS
    if positions == 2:
        return TWO_POSITIONS_ONE_ANGLE
    return NO_CLOSED_FORM


@jit(cache=True)
def _trig(qv):
    """(cos, sin) of psi, theta, phi, eta1, eta2 of the configuration qv (8-tuple)."""
    return (
        math.cos(qv[3]), math.sin(qv[3]), math.cos(qv[4]), math.sin(qv[4]),
        math.cos(qv[5]), math.sin(qv[5]), math.cos(qv[6]), math.sin(qv[6]),
        math.cos(qv[7]), math.sin(qv[7]),
    )  # fmt: skip


@jit(cache=True)
def _angle_axis(j, R, a1, a2, t):
    """The unit world axis about which angle j (3..7 of q) rotates the end-effector, the
    others held: world z (psi), Rz(psi) y (theta), Rz Ry x (phi), R a1 (eta1), R R01 a2
    (eta2); t = _trig(q), R the body rotation."""
    cps, sps, cth, sth = t[0], t[1], t[2], t[3]
    if j == 3:
        return (0.0, 0.0, 1.0)
    if j == 4:
        return (-sps, cps, 0.0)
    if j == 5:
        return (cps * cth, sps * cth, -sth)
    if j == 6:
        return _apply(R, a1)
    ce1, se1 = t[6], t[7]  # joint 2's axis in the body frame, g = R01 a2 (Rodrigues)
    dot = (a1[0] * a2[0] + a1[1] * a2[1] + a1[2] * a2[2]) * (1.0 - ce1)
    g = (
        a2[0] * ce1 + (a1[1] * a2[2] - a1[2] * a2[1]) * se1 + a1[0] * dot,
        a2[1] * ce1 + (a1[2] * a2[0] - a1[0] * a2[2]) * se1 + a1[1] * dot,
        a2[2] * ce1 + (a1[0] * a2[1] - a1[1] * a2[0]) * se1 + a1[2] * dot,
    )
    return _apply(R, g)


@jit(cache=True)
def _exact_agent(b, n, q, command, axes, links, coords, limit2, dt, line):
    """The closed-form step of agent n of environment b over dt for coordinates of three
    positions (POSITIONS; two positions and an angle take _exact_lanes): J_s is a constant
    permutation, so the end-effector moves by u_i dt exactly, and so do the coordinates.

    Writes the end-effector position at the start into line[n, 0:3] (m) and returns whether
    the closed form holds; where it does, line[n, LINE_NEW:] (3,) are the chosen coordinates
    after dt. It does not hold where sigma_min(J_s) = 1 < 1.1 singular_threshold (the damped
    inverse acts), or for a non-finite configuration. Agents are independent at the velocity
    level: the payload never moves an arm."""
    c0, c1, c2 = coords[0], coords[1], coords[2]
    a1, a2, p12, p2T = _agent_geometry(n, axes, links)
    qv = _configuration(q, b, n)
    t = _trig(qv)
    arm = _arm(a1, a2, p12, p2T, t[6], t[7], t[8], t[9])
    R = _rotation(t[0], t[1], t[2], t[3], t[4], t[5])
    x, J = _outer((qv[0], qv[1], qv[2]), R, arm, t[0], t[1], t[2], t[3], c0, c1, c2)
    line[n, 0], line[n, 1], line[n, 2] = x[0], x[1], x[2]
    if _is_near(J, limit2):
        return False
    for m in range(3):
        c = coords[m]
        line[n, LINE_NEW + m] = qv[c] + command[b, n, c] * dt
    for m in range(3):  # a NaN passes _is_near and the sums unnoticed
        if not math.isfinite(line[n, LINE_NEW + m]):
            return False
    return math.isfinite(x[0]) and math.isfinite(x[1]) and math.isfinite(x[2])


@jit(cache=True, inline="always")
def _exact_payload(b, xc, vc, command, line, r0, offsets, stiffness, payload_mass, gravity, dt):
    """The payload of environment b over dt in closed form, in place, when every anchor
    moves on its line x_i(t) = x_i + u_i t (line[r0 + n, 0:3] = x_i m, command[b, n] = u_i
    m/s).

    On linear springs (7): M x_c'' = -K (x_c - P - Q t), K = sum k_i, P = (sum k_i (x_i -
    r_i) - M g e3) / K, Q = sum k_i u_i / K: e = x_c - P - Q t obeys e'' = -omega^2 e.
    Returns False, with nothing written, for a payload without springs (K = 0) or a
    non-finite result."""
    x_c0, x_c1, x_c2 = xc[b, 0], xc[b, 1], xc[b, 2]
    K, kz0, kz1, kz2, ku0, ku1, ku2 = 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0
    for n in range(offsets.shape[1]):
        k = stiffness[b, n]
        K += k
        kz0 += k * (line[r0 + n, 0] - (x_c0 + offsets[b, n, 0]))
        kz1 += k * (line[r0 + n, 1] - (x_c1 + offsets[b, n, 1]))
        kz2 += k * (line[r0 + n, 2] - (x_c2 + offsets[b, n, 2]))
        ku0 += k * command[b, n, 0]
        ku1 += k * command[b, n, 1]
        ku2 += k * command[b, n, 2]
    ok = False  # one exit (see _cached_trig)
    if K > 0.0:
        mass = payload_mass[b]
        omega = math.sqrt(K / mass)
        e0, e1, e2 = -kz0 / K, -kz1 / K, -kz2 / K + mass * gravity / K  # e(0) = x_c - P
        Q0, Q1, Q2 = ku0 / K, ku1 / K, ku2 / K
        f0, f1, f2 = vc[b, 0] - Q0, vc[b, 1] - Q1, vc[b, 2] - Q2  # e'(0)
        wt = omega * dt
        sw, cw = math.sin(wt), math.cos(wt)
        half = math.sin(0.5 * wt)
        cm1 = -2.0 * half * half  # cos(wt) - 1
        sinc = sw / omega
        nx0 = x_c0 + Q0 * dt + e0 * cm1 + f0 * sinc
        nx1 = x_c1 + Q1 * dt + e1 * cm1 + f1 * sinc
        nx2 = x_c2 + Q2 * dt + e2 * cm1 + f2 * sinc
        nv0 = Q0 - e0 * omega * sw + f0 * cw
        nv1 = Q1 - e1 * omega * sw + f1 * cw
        nv2 = Q2 - e2 * omega * sw + f2 * cw
        ok = (
            math.isfinite(nx0) and math.isfinite(nx1) and math.isfinite(nx2)
            and math.isfinite(nv0) and math.isfinite(nv1) and math.isfinite(nv2)
        )  # fmt: skip
        if ok:
            xc[b, 0], xc[b, 1], xc[b, 2] = nx0, nx1, nx2
            vc[b, 0], vc[b, 1], vc[b, 2] = nv0, nv1, nv2
    return ok


# ------------------------------------------------------------------------------------------
# Two positions and one angle (TWO_POSITIONS_ONE_ANGLE) at the velocity level
# ------------------------------------------------------------------------------------------
# With two of the chosen coordinates quadrotor positions pa, pb and the third an angle j,
# J_s = [e_pa, e_pb, c] up to the column order: two unit columns and the angle's column c,
# which depends on q through the angle alone (the other coordinates held). Hence:
#   * J_s^-1 v in closed form: c_k r_j = v_k (k the position not chosen), and the positions
#     take up the rest;
#   * J_s^T J_s has the eigenvalue 1 (on c_pb e_a - c_pa e_b), and in the plane of the
#     positions' u = (c_pa, c_pb) / rho and the angle the block [[1, rho], [rho, |c|^2]]
#     (rho^2 = c_pa^2 + c_pb^2), with eigenvalues of sum 1 + |c|^2 and product c_k^2: the
#     damped inverse f(J_s^T J_s) J_s^T v by Sylvester's formula, without an SVD;
#   * det J_s = +-c_k, so the condition number is mu_max / |c_k|, mu_max the largest
#     eigenvalue of the block, and sigma_min < s exactly where s >= 1 or
#     (1 - s^2)(|c|^2 - s^2) <= rho^2 (Sylvester's test of J_s^T J_s - s^2 I).
# Rates, columns and coordinates here are in the order (position pa, position pb, angle j).
# docs/physics.md derives these.
@jit(cache=True)
def _layout(coords):
    """(pa, pb, kk, j) of coordinates with two positions and one angle: the two position
    indices (in the order of coords), the position index not chosen and the angle's index
    (3..7) in q."""
    pa, pb, j, seen = 0, 0, 0, 0
    for m in range(3):
        c = coords[m]
        if c >= 3:
            j = c
        elif seen == 0:
            pa, seen = c, 1
        else:
            pb = c
    return pa, pb, 3 - pa - pb, j


# A layout known when the kernel is compiled: (pa, pb, kk, j) as pa + 3 pb + 9 j (layout_code),
# passed down from a closure constant of the task kernel, which numba types as a literal, so
# that each kernel is compiled for one layout and LLVM folds every _pick and _with of it away
# (1.04-1.12x per step, paired, bit-identical). RUNTIME_LAYOUT: read from coords instead.
RUNTIME_LAYOUT = -1


def layout_code(coordinates, *, force_level: bool) -> int:
    """The compile-time layout of coordinates with two positions and one angle at the
    velocity level, whose steps take the angle path (`_angle_range`); RUNTIME_LAYOUT for
    any other coordinates and in force mode, whose paths do not use it. A literal code
    also selects the kernels compiled for that path alone (step_angle_range)."""
    if force_level or closed_form_family(coordinates) != TWO_POSITIONS_ONE_ANGLE:
        return RUNTIME_LAYOUT
    pa, pb, _, j = _layout(np.asarray(coordinates, dtype=np.int64))
    return int(pa + 3 * pb + 9 * j)


@jit(cache=True, inline="always")
def _layout_of(layout, coords):
    """(pa, pb, kk, j) from the layout code, or from coords for RUNTIME_LAYOUT."""
    if layout == RUNTIME_LAYOUT:
        return _layout(coords)
    pa, pb = layout % 3, (layout // 3) % 3
    return pa, pb, 3 - pa - pb, layout // 9


@jit(cache=True)
def _pick(v, i):
    """v[i] of a 3-tuple for a runtime index, by selects."""
    return v[0] if i == 0 else v[1] if i == 1 else v[2]


@jit(cache=True)
def _angle_near(ca, cb, ck, limit2):
    """sigma_min(J_s)^2 < limit2 for J_s = [e_pa, e_pb, c] (Sylvester's test); False for NaN,
    as `_is_near`."""
    e = 1.0 - limit2
    if e <= 0.0:
        return True
    rho2 = ca * ca + cb * cb
    return e * (rho2 + ck * ck - limit2) <= rho2


@jit(cache=True, inline="always")
def _angle_rates(ca, cb, ck, va, vb, vk, near, thr, md):
    """(r_a, r_b, r_j) = J_s^+ v for J_s = [e_pa, e_pb, c] and v = (v_pa, v_pb, v_k): J_s^-1 v
    (`_inverse_rates`), or where `near` the damped least-squares rates (`_damped_rates`).
    Both computed and one selected, so that a loop of it over agents vectorizes; where
    `near` is the constant False, LLVM drops the damped rates."""
    inverse = _inverse_rates(ca, cb, ck, va, vb, vk)
    damped = _damped_rates(ca, cb, ck, va, vb, vk, thr, md)
    return damped if near else inverse


@jit(cache=True, inline="always")
def _inverse_rates(ca, cb, ck, va, vb, vk):
    """J_s^-1 v for J_s = [e_pa, e_pb, c]: c_k r_j = v_k, and the positions take up the
    rest."""
    r_j = vk / ck
    return va - ca * r_j, vb - cb * r_j, r_j


@jit(cache=True, inline="always")
def _damped_rates(ca, cb, ck, va, vb, vk, thr, md):
    """The damped least-squares rates of `_damped` for J_s = [e_pa, e_pb, c]: f(A) J_s^T v
    for A = J_s^T J_s and the damped gain f of `_damped_gain`, in closed form (1 square root
    and 6 divisions, against a Jacobi iteration's dozens).

    A = [[1, 0, ca], [0, 1, cb], [ca, cb, gamma]], gamma = |c|^2, has the eigenvalue 1 on
    e = (cb, -ca, 0) and, on the plane orthogonal to e, the eigenvalues lam1 <= lam2 of
    trace 1 + gamma and product det A = ck^2 (taken as ck^2 / lam2: no cancellation near the
    singularity, where lam1 -> 0). On that plane f(A) = f(lam1) + f[lam1, lam2] (A - lam1)
    (Sylvester), with the divided difference f[lam1, lam2] in a form free of cancellation
    for each side of the threshold the two eigenvalues lie on (`_gain_slope`).

    Without a branch (each case is computed and the right one selected), so that a loop of
    it over agents vectorizes (`_rk4_lanes`)."""
    p = ca * va + cb * vb
    g_j = p + ck * vk  # J_s^T v = (va, vb, g_j)
    rho2 = ca * ca + cb * cb
    gamma = rho2 + ck * ck
    md2, thr2 = md * md, thr * thr
    inv_thr2 = 1.0 / thr2
    f_e = _damped_gain(1.0, inv_thr2, md2)
    disc = math.sqrt((gamma - 1.0) ** 2 + 4.0 * rho2)  # lam2 - lam1, >= 2 |(ca, cb)|
    lam2 = 0.5 * ((1.0 + gamma) + disc)
    lam1 = ck * ck / lam2
    f1, f2 = _damped_gain(lam1, inv_thr2, md2), _damped_gain(lam2, inv_thr2, md2)
    slope = _gain_slope(lam1, lam2, disc, f1, f2, thr2, md2)
    q = (cb * va - ca * vb) / rho2  # J_s^T v = q e + h, h on the plane of lam1, lam2
    h_a, h_b = va - q * cb, vb + q * ca
    # f(A) h = f1 h + slope (A h - lam1 h); ca h_a + cb h_b = p, as e is orthogonal to (ca, cb)
    r_a = f_e * q * cb + f1 * h_a + slope * ((1.0 - lam1) * h_a + ca * g_j)
    r_b = -f_e * q * ca + f1 * h_b + slope * ((1.0 - lam1) * h_b + cb * g_j)
    r_j = f1 * g_j + slope * (p + (gamma - lam1) * g_j)
    apart = rho2 > _TINY  # else c (almost) off the positions: A = diag(1, 1, gamma)
    return (
        r_a if apart else f_e * va,
        r_b if apart else f_e * vb,
        r_j if apart else _damped_gain(gamma, inv_thr2, md2) * g_j,
    )


@jit(cache=True, inline="always")
def _gain_slope(lam1, lam2, disc, f1, f2, thr2, md2):
    """The divided difference (f2 - f1) / (lam2 - lam1) of the damped gain f of
    `_damped_gain` (f1 = f(lam1), f2 = f(lam2), lam2 - lam1 = disc, > 0 where the result
    is used), without the
    cancellation of that quotient: f(s) = 1 / (k s + md2) below the threshold T = thr^2
    (k = 1 - md2 / T), 1 / s above (thr2 = T), so -k f1 f2 with both below, -f1 f2 with both above,
    and across T, where f is continuous, the two pieces' slopes weighted by the lengths
    T - lam1 and lam2 - T. Selected, not branched (`_damped_rates`)."""
    k = 1.0 - md2 / thr2
    across = -((lam2 - thr2) * f2 + k * (thr2 - lam1) * f1) / (thr2 * disc)
    above = -f1 * f2 if lam1 >= thr2 else across
    return -k * f1 * f2 if lam2 <= thr2 else above


@jit(cache=True, inline="always")
def _damped_gain(eigenvalue, inv_thr2, md2):
    """1 / (sigma^2 + lambda^2) for the eigenvalue sigma^2 of J_s^T J_s, lambda^2 = md2 (1 -
    (sigma / threshold)^2) below the threshold, 0 above (`_gain`)."""
    s2 = max(eigenvalue, 0.0)
    return 1.0 / (s2 + md2 * (1.0 - min(s2 * inv_thr2, 1.0)))


@jit(cache=True)
def _angle_condition(ca, cb, ck):
    """sigma_max / sigma_min of J_s = [e_pa, e_pb, c]: mu_max / |c_k|, capped at
    CONDITION_CAP, and CONDITION_CAP where c_k = 0 or is not a number (as `partial_inverse`)."""
    rho2 = ca * ca + cb * cb
    gamma = rho2 + ck * ck
    mu_max = 0.5 * ((1.0 + gamma) + math.sqrt((1.0 - gamma) ** 2 + 4.0 * rho2))
    cond = mu_max / abs(ck) if abs(ck) > 0.0 else CONDITION_CAP
    return CONDITION_CAP if cond > CONDITION_CAP else cond  # NaN stays NaN


@jit(cache=True)
def _angle_point(p, t, R, arm, j):
    """(x, c): the end-effector (42) and J_t's column of angle j at position p, given the
    configuration's trigonometry t (_trig), rotation R and body-frame arm (_arm)."""
    xbx, xby, xbz = arm[0], arm[1], arm[2]
    r = (
        R[0] * xbx + R[1] * xby + R[2] * xbz,
        R[3] * xbx + R[4] * xby + R[5] * xbz,
        R[6] * xbx + R[7] * xby + R[8] * xbz,
    )
    x = (p[0] + r[0], p[1] + r[1], p[2] + r[2])
    return x, _column(j, R, r, arm, t[0], t[1], t[2], t[3])


@jit(cache=True)
def _turned(t, j, angle):
    """The trigonometry t (_trig) with angle j (3..7) set to `angle`."""
    return _with_turn(t, j, math.cos(angle), math.sin(angle))


@jit(cache=True, inline="always")
def _with_turn(t, j, ce, se):
    """The trigonometry t (_trig) with angle j's (cos, sin) (3..7) set to (ce, se)."""
    return (
        ce if j == 3 else t[0], se if j == 3 else t[1],
        ce if j == 4 else t[2], se if j == 4 else t[3],
        ce if j == 5 else t[4], se if j == 5 else t[5],
        ce if j == 6 else t[6], se if j == 6 else t[7],
        ce if j == 7 else t[8], se if j == 7 else t[9],
    )  # fmt: skip


@jit(cache=True)
def _posed(t, j, R, arm, geometry):
    """(R, arm) after angle j moved to the trigonometry t: the body turned (j < 6) or the arm
    (j >= 6); the other is kept."""
    if j < 6:
        return _rotation(t[0], t[1], t[2], t[3], t[4], t[5]), arm
    a1, a2, p12, p2T = geometry
    return R, _arm(a1, a2, p12, p2T, t[6], t[7], t[8], t[9])


@jit(cache=True, inline="always")
def _angle_pose(qv, geometry, j):
    """(t, R, arm, x, c) of configuration qv (8-tuple): what `_angle_point` needs, and its
    result."""
    return _pose_from(qv, _trig(qv), geometry, j)


@jit(cache=True, inline="always")
def _pose_from(qv, t, geometry, j):
    """_angle_pose given the configuration's trigonometry t = _trig(qv)."""
    a1, a2, p12, p2T = geometry
    arm = _arm(a1, a2, p12, p2T, t[6], t[7], t[8], t[9])
    R = _rotation(t[0], t[1], t[2], t[3], t[4], t[5])
    x, c = _angle_point((qv[0], qv[1], qv[2]), t, R, arm, j)
    return t, R, arm, x, c


@jit(cache=True, inline="always")
def _cached_trig(work, b, n, qv):
    """_trig(qv), from work[b, n]'s cache (the angles in columns 0:5, their trigonometry in
    5:15) where it holds qv's angles bit for bit (the trigonometry of the same numbers: the
    same result), else computed. One exit, and work indexed rather than a view of work[b]
    passed: numba prunes the reference counts of the arrays an inlined function binds only
    where it has a single exit (an early return, or a view, left an atomic increment and
    decrement per call in the step's loops)."""
    hit = True
    for i in range(5):
        hit &= work[b, n, i] == qv[3 + i]
    if hit:
        t = (
            work[b, n, 5], work[b, n, 6], work[b, n, 7], work[b, n, 8], work[b, n, 9],
            work[b, n, 10], work[b, n, 11], work[b, n, 12], work[b, n, 13], work[b, n, 14],
        )  # fmt: skip
    else:
        t = _trig(qv)
    return t


@jit(cache=True, inline="always")
def _cache_trig(work, b, n, q, t):
    """Store q[b, n]'s angles and their trigonometry t (= _trig of them) in work[b, n]'s
    cache (laid out as in _cached_trig)."""
    for i in range(5):
        work[b, n, i] = q[b, n, 3 + i]
    for i in range(10):
        work[b, n, 5 + i] = t[i]


@jit(cache=True)
def _with(p, pa, pb, ya, yb):
    """The position 3-tuple p with entries pa, pb set to ya, yb."""
    return (
        ya if pa == 0 else yb if pb == 0 else p[0],
        ya if pa == 1 else yb if pb == 1 else p[1],
        ya if pa == 2 else yb if pb == 2 else p[2],
    )


@jit(cache=True, inline="always")
def _turn_angle(sd, cd, Y, X):
    """(delta, 1 - cos(delta)) of the turn with sine sd and cosine cd, (X, Y) a positive
    multiple of (cd, sd): `_turn_series`, and atan2(Y, X) where the series does not hold.
    The turn `_exact_lanes` takes (in two of its loops), stated for one agent: the tests'
    handle on it."""
    delta, omc, by_series = _turn_series(sd, cd)
    if not by_series:
        delta = math.atan2(Y, X)
    return delta, omc


@jit(cache=True, inline="always")
def _turn_series(sd, cd):
    """(delta, 1 - cos(delta), whether delta holds) of the turn with sine sd and cosine cd.
    With tau = tan(delta / 2) = sd / (1 + cd): 1 - cos = sd tau (no cancellation), and where
    cd > 0 and |tau| <= 1/8 (|delta| <= 0.249) delta = 2 atan(tau) by its series through
    tau^17 (the first term left out below 3e-18 relative), which costs nine fused
    multiply-adds (`fma`) where atan2 costs a libm call; beyond, delta is left to atan2
    (`_turn_angle`), and 1 - cos is 1 - cd where cd <= 0. Without a branch, for the loops
    of `_exact_lanes`."""
    tau = sd / (1.0 + cd)
    z = tau * tau
    series = 1.0 / 17.0  # atan(tau) = tau (1 - z / 3 + z^2 / 5 - ...), z = tau^2
    for k in range(7, -1, -1):  # unrolled by LLVM: Horner from z^7 down
        series = fma(z, series, (-1.0 if k % 2 else 1.0) / (2 * k + 1))
    by_series = (cd > 0.0) & (abs(tau) <= 0.125)
    return 2.0 * (tau * series), sd * tau if cd > 0.0 else 1.0 - cd, by_series


@jit(cache=True, inline="always")
def _exact_turn(qv, t, u, geometry, lay, limit2, dt):
    """The first half of the closed-form step over dt of an agent at configuration qv
    (8-tuple, t = _trig(qv)) under the end-effector velocity u (m/s): with J_s invertible
    along the step the end-effector moves on x + u t exactly. Angle theta: x(theta0 + delta)
    = x0 + c sin(delta) + (n x c)(1 - cos(delta)), c the angle's column, n its unit world
    axis (Rodrigues), so the axis k not chosen gives c_k sin(delta) - d_k cos(delta) = u_k dt
    - d_k (d = n x c): the root on the branch through delta = 0 (continuous with the current
    angle), and the positions take up the rest (`_exact_end`).

    Returns (the start's pose (R, arm, x, c) of `_pose_from`, the displacement u dt (m),
    n x c, whether the step may hold (sigma_min(J_s) >= sqrt(limit2) at the start, a
    root), (X, Y) a positive multiple of the turn's (cos, sin), its sine and 1 - cos, the
    turn delta by `_turn_series` and whether that holds (else atan2(Y, X))). Without a
    branch: every case is computed and selected, for the loops of `_exact_lanes`."""
    pa, pb, kk, j = lay
    _, R, arm, x, c = _pose_from(qv, t, geometry, j)
    ca, cb, ck = _pick(c, pa), _pick(c, pb), _pick(c, kk)
    d = (u[0] * dt, u[1] * dt, u[2] * dt)  # the end-effector's displacement
    w = _angle_axis(j, R, geometry[0], geometry[1], t)
    dn = (w[1] * c[2] - w[2] * c[1], w[2] * c[0] - w[0] * c[2], w[0] * c[1] - w[1] * c[0])
    dk = _pick(dn, kk)
    alpha, beta, rhs = -dk, ck, _pick(d, kk) - dk  # alpha cos(delta) + beta sin(delta) = rhs
    disc = alpha * alpha + beta * beta - rhs * rhs
    may_hold = (disc >= 0.0) & (not _angle_near(ca, cb, ck, limit2))  # a root (not NaN)
    root = math.sqrt(disc)  # NaN without a root: dropped by may_hold
    sgn = 1.0 if beta > 0.0 else -1.0
    # (cos, sin)(delta) = (X, Y) / (alpha^2 + beta^2): X^2 + Y^2 = (alpha^2 + beta^2)^2,
    # as root^2 = alpha^2 + beta^2 - rhs^2. So the sine and 1 - cos need no libm call, only
    # the angle itself may (beta = c_k != 0 where sigma_min > 0 passed _angle_near).
    X, Y = alpha * rhs + sgn * beta * root, beta * rhs - sgn * alpha * root
    inv = 1.0 / (alpha * alpha + beta * beta)
    sd, cd = Y * inv, X * inv
    delta, omc, by_series = _turn_series(sd, cd)
    return (R, arm, x, c), d, dn, may_hold, X, Y, sd, omc, delta, by_series


@jit(cache=True, inline="always")
def _exact_end(qv, t, geometry, lay, limit2, turn, delta, ce, se):
    """The second half of the closed-form step: the `_exact_turn` result `turn` and the
    turn delta (rad) with the (cos, sin) (ce, se) of the end angle qv[j] + delta. Returns
    (holds, (ya, yb, yj) the new coordinates, the pose at the end (R, arm, x, c), bit for bit
    as `_pose_from` computes it from the new q and its trigonometry). It does not hold where
    `_exact_turn` says so, where sigma_min(J_s) < sqrt(limit2) at the end (the damped
    inverse may act within the step), where the end-effector lands off its line by more
    than _LANDING_TOL, or for a non-finite configuration. Without a branch."""
    pa, pb, kk, j = lay
    (R, arm, x, c), d, dn, may_hold, _, _, sd, omc, _, _ = turn
    ya = qv[pa] + (_pick(d, pa) - (_pick(c, pa) * sd + _pick(dn, pa) * omc))
    yb = qv[pb] + (_pick(d, pb) - (_pick(c, pb) * sd + _pick(dn, pb) * omc))
    yj = qv[j] + delta
    te = _with_turn(t, j, ce, se)
    Re, arme = _posed(te, j, R, arm, geometry)
    xe, c_end = _angle_point(_with((qv[0], qv[1], qv[2]), pa, pb, ya, yb), te, Re, arme, j)
    far = not _angle_near(_pick(c_end, pa), _pick(c_end, pb), _pick(c_end, kk), limit2)
    e0, e1, e2 = xe[0] - (x[0] + d[0]), xe[1] - (x[1] + d[1]), xe[2] - (x[2] + d[2])
    scale = 1.0 + abs(x[0]) + abs(x[1]) + abs(x[2])
    landed = math.sqrt(e0 * e0 + e1 * e1 + e2 * e2) <= _LANDING_TOL * scale
    finite = (
        math.isfinite(ya) & math.isfinite(yb) & math.isfinite(yj)
        & math.isfinite(x[0]) & math.isfinite(x[1]) & math.isfinite(x[2])
    )  # fmt: skip
    return may_hold & far & landed & finite, (ya, yb, yj), (Re, arme, xe, c_end)


@jit(cache=True, inline="always")
def _rk4_begin(own, r, qv, x0, c0, d0, u, lay):
    """Ready an agent for _rk4_lanes: the start of its RK4 from configuration qv (8-tuple),
    its end-effector x0 (m), angle column c0 and d0 = n x c0 (n the angle's axis) there, under
    the command u (m/s), into its scratch row own[r]'s columns from _LANE."""
    pa, pb, kk, j = lay
    for col, v in ((_X0, x0), (_C0, c0), (_D0, d0), (_U, u)):  # in the order pa, pb, k
        own[r, col], own[r, col + 1], own[r, col + 2] = _pick(v, pa), _pick(v, pb), _pick(v, kk)
    own[r, _Q0], own[r, _Q0 + 1], own[r, _Q0 + 2] = qv[pa], qv[pb], qv[j]
    own[r, _Y], own[r, _Y + 1], own[r, _Y + 2] = qv[pa], qv[pb], qv[j]


# Agents per group of _exact_lanes and of _rk4_lanes. A group's block (rows x GROUP) stays
# in L1 through its loops (16 kB and 7 kB); a group of every agent of a range (256 at N = 4)
# would not.
GROUP = 32
# Rows of an exact group's block (_exact_lanes), one entry per agent in each (row-major,
# flat, so that every row's offset is a constant: see _BS below): the inputs q (8), its
# trigonometry t (10, _trig), the command u (3, m/s) and the geometry a1, a2, p12, p2T (3
# each); the turn's (X, Y) and delta (_exact_turn), 1.0 where it may hold and where delta
# needs atan2; the (cos, sin) of the end angle; the results: 1.0 where the step holds, the
# new (ya, yb, yj), the end-effector at the start and at the end (m), the elbow (m), the
# realized velocity (m/s) and the condition number at the end, and for the agents it fails
# the angle's column c and n x c at the start (world axes).
_EQ, _ET, _EU, _EG = 0, 8, 18, 21
_EX, _EY, _EDELTA, _EMAY, _EATAN, _ECE, _ESE = 33, 34, 35, 36, 37, 38, 39
_EOK, _ENEW, _EXB, _EXE, _EELBOW, _EVEL, _ECOND, _EC, _EDN = 40, 41, 44, 47, 50, 53, 56, 57, 60
_EXACT_ROWS = 63


@jit(cache=True, inline="always")
def _lane3(block, row, i):
    """Entry i of block rows row..row + 2, a 3-tuple."""
    return block[row * GROUP + i], block[(row + 1) * GROUP + i], block[(row + 2) * GROUP + i]


@jit(cache=True, inline="always")
def _set_lane3(block, row, i, v):
    """Entry i of block rows row..row + 2 set to the 3-tuple v."""
    block[row * GROUP + i], block[(row + 1) * GROUP + i], block[(row + 2) * GROUP + i] = v


@jit(cache=True, inline="always")
def _exact_inputs(block, i):
    """(qv, t, u, geometry) of agent i of an exact group's block."""
    qv = (
        block[_EQ * GROUP + i], block[(_EQ + 1) * GROUP + i], block[(_EQ + 2) * GROUP + i],
        block[(_EQ + 3) * GROUP + i], block[(_EQ + 4) * GROUP + i],
        block[(_EQ + 5) * GROUP + i], block[(_EQ + 6) * GROUP + i],
        block[(_EQ + 7) * GROUP + i],
    )  # fmt: skip
    t = (
        block[_ET * GROUP + i], block[(_ET + 1) * GROUP + i], block[(_ET + 2) * GROUP + i],
        block[(_ET + 3) * GROUP + i], block[(_ET + 4) * GROUP + i],
        block[(_ET + 5) * GROUP + i], block[(_ET + 6) * GROUP + i],
        block[(_ET + 7) * GROUP + i], block[(_ET + 8) * GROUP + i],
        block[(_ET + 9) * GROUP + i],
    )  # fmt: skip
    geometry = (
        _lane3(block, _EG, i), _lane3(block, _EG + 3, i),
        _lane3(block, _EG + 6, i), _lane3(block, _EG + 9, i),
    )  # fmt: skip
    return qv, t, _lane3(block, _EU, i), geometry


@jit(cache=True, inline="always")
def _gather(block, i, q, b, n, t, command, axes, links):
    """Agent n of environment b into entry i of an exact group's block: q[b, n], its
    trigonometry t (_trig), its command and geometry."""
    for k in range(8):
        block[(_EQ + k) * GROUP + i] = q[b, n, k]
    for k in range(10):
        block[(_ET + k) * GROUP + i] = t[k]
    _set_lane3(block, _EU, i, (command[b, n, 0], command[b, n, 1], command[b, n, 2]))
    a1, a2, p12, p2T = _agent_geometry(n, axes, links)
    for row, v in ((_EG, a1), (_EG + 3, a2), (_EG + 6, p12), (_EG + 9, p2T)):
        _set_lane3(block, row, i, v)


@jit(cache=True, inline="always")
def _scatter_observed(block, i, b, n, derived):
    """What observe stores of entry i of a group's block (_EXE, _EELBOW, _EVEL, _ECOND) into
    derived[b, n]."""
    _write_observed(
        b, n, _lane3(block, _EXE, i), _lane3(block, _EELBOW, i), _lane3(block, _EVEL, i),
        block[_ECOND * GROUP + i], derived,
    )  # fmt: skip


@jit(cache=True)
def _observe_lanes(block, m, layout, coords, limit2, thr, md):
    """What observe stores of the m agents of a group's block at their configurations (q and
    t its trigonometry, as _gather leaves them; the agents after their RK4), into its rows
    _EXE, _EELBOW, _EVEL, _ECOND: one loop without a branch (both rates computed, the one
    `_angle_near` asks for kept), which LLVM vectorizes. A function of its own, as
    `_exact_lanes`."""
    lay = _layout_of(layout, coords)
    for i in range(m):
        qv, t, u, geometry = _exact_inputs(block, i)
        _, R, arm, x, c = _pose_from(qv, t, geometry, lay[3])
        elbow, velocity, cond = _angle_observed((qv[0], qv[1], qv[2]), R, arm, c, u, lay,
                                                limit2, thr, md)  # fmt: skip
        _set_lane3(block, _EXE, i, x)
        _set_lane3(block, _EELBOW, i, elbow)
        _set_lane3(block, _EVEL, i, velocity)
        block[_ECOND * GROUP + i] = cond


@jit(cache=True)
def _exact_lanes(block, m, layout, coords, limit2, thr, md, dt, closed):
    """The closed-form step (`_exact_turn`, `_exact_end`) of the m agents of an exact group's
    block, and where it holds what observe stores of them at the end (`_observed_at`; not
    near there, so the inverse rates): two loops over the agents without a branch, which
    LLVM vectorizes (four agents per AVX2 instruction), and between them one with the libm
    calls (the end angle's sine and cosine, atan2 for the few turns beyond the series) for
    the agents whose step may hold: scalar, as numba has no vector libm here (with SVML,
    from icc_rt, LLVM could vectorize it with other roundings). `closed`: whether the
    coordinates admit the closed form at all; where not, only the start's pose is left for
    _rk4_begin. The same operations in the same order as one agent alone: the same result,
    bit for bit.

    A function of its own, called once per group: numba compiles it once per layout code
    (`layout` is a literal where the caller's is, so that j is a constant and the loops
    vectorize), where inlined it was copied into every kernel that steps the range, and
    numba's inliner took most of a compile that grew 2-3x."""
    lay = _layout_of(layout, coords)
    j = lay[3]
    for i in range(m):
        qv, t, u, geometry = _exact_inputs(block, i)
        turn = _exact_turn(qv, t, u, geometry, lay, limit2, dt)
        may_hold, X, Y, delta, by_series = turn[3], turn[4], turn[5], turn[8], turn[9]
        may_hold = may_hold & closed
        block[_EX * GROUP + i], block[_EY * GROUP + i] = X, Y
        block[_EDELTA * GROUP + i] = delta
        block[_EMAY * GROUP + i] = 1.0 if may_hold else 0.0
        block[_EATAN * GROUP + i] = 1.0 if may_hold & (not by_series) else 0.0
    for i in range(m):
        ce, se = 1.0, 0.0
        if block[_EMAY * GROUP + i] > 0.0:
            if block[_EATAN * GROUP + i] > 0.0:
                block[_EDELTA * GROUP + i] = math.atan2(block[_EY * GROUP + i],
                                                        block[_EX * GROUP + i])  # fmt: skip
            yj = block[(_EQ + j) * GROUP + i] + block[_EDELTA * GROUP + i]
            ce, se = math.cos(yj), math.sin(yj)
        block[_ECE * GROUP + i], block[_ESE * GROUP + i] = ce, se
    for i in range(m):
        qv, t, u, geometry = _exact_inputs(block, i)
        turn = _exact_turn(qv, t, u, geometry, lay, limit2, dt)
        delta, ce, se = block[_EDELTA * GROUP + i], block[_ECE * GROUP + i], block[_ESE * GROUP + i]
        holds, new, end = _exact_end(qv, t, geometry, lay, limit2, turn, delta, ce, se)
        holds = holds & (block[_EMAY * GROUP + i] > 0.0)
        Re, arme, xe, c_end = end
        p = _with((qv[0], qv[1], qv[2]), lay[0], lay[1], new[0], new[1])
        elbow, velocity, cond = _observed_at(p, Re, arme, c_end, u, lay, False, thr, md)
        block[_EOK * GROUP + i] = 1.0 if holds else 0.0
        _set_lane3(block, _ENEW, i, new)
        _set_lane3(block, _EXB, i, turn[0][2])
        _set_lane3(block, _EXE, i, xe)
        _set_lane3(block, _EELBOW, i, elbow)
        _set_lane3(block, _EVEL, i, velocity)
        block[_ECOND * GROUP + i] = cond
        _set_lane3(block, _EC, i, turn[0][3])
        _set_lane3(block, _EDN, i, turn[2])


SERIES_TURN = 0.25  # rad: where the polynomials of _sin_versine_series hold to round-off


@jit(cache=True, inline="always")
def _sin_versine(delta):
    """(sin(delta), 1 - cos(delta)) for the angle's turn delta (rad) within a step: Taylor
    polynomials for |delta| <= SERIES_TURN (`_sin_versine_series`), which cost a dozen fused
    multiply-adds (`fma`) where libm's sine and cosine cost two calls; libm beyond
    (`_sin_versine_libm`)."""
    if abs(delta) <= SERIES_TURN:
        return _sin_versine_series(delta)
    return _sin_versine_libm(delta)


@jit(cache=True, inline="always")
def _sin_versine_series(delta):
    """(sin(delta), 1 - cos(delta)) by their Taylor polynomials through delta^11 and
    delta^12, for |delta| <= SERIES_TURN (the first terms left out are below 2e-17
    relative there)."""
    z = delta * delta
    s = fma(z, fma(z, fma(z, fma(z, -1.0 / 39916800.0, 1.0 / 362880.0), -1.0 / 5040.0),
                   1.0 / 120.0), -1.0 / 6.0)  # fmt: skip
    c = fma(z, fma(z, fma(z, fma(z, -1.0 / 479001600.0, 1.0 / 3628800.0), -1.0 / 40320.0),
                   1.0 / 720.0), -1.0 / 24.0)  # fmt: skip
    return fma(delta * z, s, delta), z * fma(z, c, 0.5)


@jit(cache=True)
def _sin_versine_libm(delta):
    """(sin(delta), 1 - cos(delta)) by libm, 1 - cos as sin^2 / (1 + cos) while cos > 0 (no
    cancellation)."""
    sd, cd = math.sin(delta), math.cos(delta)
    return sd, sd * sd / (1.0 + cd) if cd > 0.0 else 1.0 - cd


# Rows of a group's block, one entry per agent and row (row-major, flat, so that every
# row's offset is a constant: LLVM then sees that a stage's stores never overlap its
# loads, and vectorizes without run-time checks): the stage state s, the sub-step's y and
# k1 + 2 k2 + 2 k3 + k4, the start coordinates (a0, b0, theta0), end-effector x0 (m), angle
# column c0 and d0 = n x c0, the command (u_pa, u_pb, u_k) (m/s), the stage's end-effector
# (m), all in the order (pa, pb, k) of the layout; the sine and versine of the stage's turn.
_BS, _BY, _BK, _BQ0, _BX0, _BC0, _BD0, _BU, _BX = 0, 3, 6, 9, 12, 15, 18, 21, 24
_BSD, _BOMC = 27, 28
_BLOCK_ROWS = 29
# The (block row, scratch column) where each 3-wide input of a group's block starts.
_BLOCK_IN = ((_BY, _Y), (_BQ0, _Q0), (_BU, _U), (_BX0, _X0), (_BC0, _C0), (_BD0, _D0))


@jit(cache=True, inline="always")
def _rk4_lanes(w, queue, count, lay, limit2, thr, md, h, n_substeps):
    """n_substeps classical RK4 steps of the chosen coordinates of the `count` agents that
    _rk4_begin readied in the scratch rows w[queue[:count]], in groups of GROUP agents.
    A group's state is copied into a block with an entry per agent in each row, and every
    stage runs as loops over the group's agents without a branch (`_lane_turns`,
    `_lane_stage`), which LLVM vectorizes: four agents per AVX2 instruction. The same
    operations in the same order as one agent alone: the same result, bit for bit. Leaves
    the new coordinates (a, b, theta) in the agents' _Y columns and their stage
    end-effectors (world axes) from _ANCHOR."""
    pa, pb, kk, _ = lay
    sixth = h / 6.0
    block = np.empty(_BLOCK_ROWS * GROUP)
    for first in range(0, count, GROUP):
        m = min(GROUP, count - first)
        for i in range(m):
            r = queue[first + i]
            for row, col in _BLOCK_IN:
                for k in range(3):
                    block[(row + k) * GROUP + i] = w[r, col + k]
        for sub in range(n_substeps):
            for k in range(3):  # the sub-step's first stage state: y; k1 + ... from 0
                for i in range(m):
                    block[(_BS + k) * GROUP + i] = block[(_BY + k) * GROUP + i]
                    block[(_BK + k) * GROUP + i] = 0.0
            for stage in range(4):
                _lane_turns(block, m)
                _lane_stage(block, m, stage, limit2, thr, md, h)
                o = _ANCHOR + 3 * (4 * sub + stage)
                for i in range(m):
                    r = queue[first + i]
                    w[r, o + pa] = block[_BX * GROUP + i]
                    w[r, o + pb] = block[(_BX + 1) * GROUP + i]
                    w[r, o + kk] = block[(_BX + 2) * GROUP + i]
            for k in range(3):
                for i in range(m):
                    y = (_BY + k) * GROUP + i
                    block[y] = block[y] + sixth * block[(_BK + k) * GROUP + i]
        for i in range(m):
            r = queue[first + i]
            for k in range(3):
                w[r, _Y + k] = block[(_BY + k) * GROUP + i]


@jit(cache=True, inline="always")
def _lane_turns(block, m):
    """The sine and versine of each of the m agents' turn delta = theta_s - theta0 at its
    stage state, as `_sin_versine` takes them: the polynomials for all in a loop that
    vectorizes, then `_sin_versine` again (libm) for the few beyond SERIES_TURN."""
    for i in range(m):
        delta = block[(_BS + 2) * GROUP + i] - block[(_BQ0 + 2) * GROUP + i]
        block[_BSD * GROUP + i], block[_BOMC * GROUP + i] = _sin_versine_series(delta)
    for i in range(m):
        delta = block[(_BS + 2) * GROUP + i] - block[(_BQ0 + 2) * GROUP + i]
        if not abs(delta) <= SERIES_TURN:
            block[_BSD * GROUP + i], block[_BOMC * GROUP + i] = _sin_versine(delta)


@jit(cache=True, inline="always")
def _lane_stage(block, m, stage, limit2, thr, md, h):
    """RK4 stage `stage` of the m agents of a block, their turns' sine and versine given
    (_lane_turns): q' = J_s^+ u at the stage state s, the velocity level (no agent depends on
    the payload or on another). Moving the angle by delta turns the end-effector about the
    angle's fixed axis n (Rodrigues): x = x0 + c0 sin(delta) + (n x c0)(1 - cos(delta)) and
    c = c0 cos(delta) + (n x c0) sin(delta), the positions adding their own shift, so a stage
    costs no kinematics. Writes the stage's end-effector (m), where the payload's RK4 stage
    meets it, adds the stage's rates into k, and sets the next stage state (unused after the
    last stage). Both the inverse and the damped rates are computed and the one
    `_angle_near` asks for is kept (`_angle_rates`): no branch, so the loop vectorizes."""
    wt = 2.0 if stage == 1 or stage == 2 else 1.0
    step = 0.5 * h if stage < 2 else h
    for i in range(m):
        sd, omc = block[_BSD * GROUP + i], block[_BOMC * GROUP + i]
        cd = 1.0 - omc
        x0 = (block[_BX0 * GROUP + i], block[(_BX0 + 1) * GROUP + i],
              block[(_BX0 + 2) * GROUP + i])  # fmt: skip
        c0 = (block[_BC0 * GROUP + i], block[(_BC0 + 1) * GROUP + i],
              block[(_BC0 + 2) * GROUP + i])  # fmt: skip
        d0 = (block[_BD0 * GROUP + i], block[(_BD0 + 1) * GROUP + i],
              block[(_BD0 + 2) * GROUP + i])  # fmt: skip
        s0, s1 = block[_BS * GROUP + i], block[(_BS + 1) * GROUP + i]
        block[_BX * GROUP + i] = (x0[0] + (c0[0] * sd + d0[0] * omc)) + (
            s0 - block[_BQ0 * GROUP + i]
        )
        block[(_BX + 1) * GROUP + i] = (x0[1] + (c0[1] * sd + d0[1] * omc)) + (
            s1 - block[(_BQ0 + 1) * GROUP + i]
        )
        block[(_BX + 2) * GROUP + i] = x0[2] + (c0[2] * sd + d0[2] * omc)
        ca, cb, ck = c0[0] * cd + d0[0] * sd, c0[1] * cd + d0[1] * sd, c0[2] * cd + d0[2] * sd
        va, vb = block[_BU * GROUP + i], block[(_BU + 1) * GROUP + i]
        vk = block[(_BU + 2) * GROUP + i]
        near = _angle_near(ca, cb, ck, limit2)
        ra, rb, rj = _angle_rates(ca, cb, ck, va, vb, vk, near, thr, md)
        block[_BK * GROUP + i] = block[_BK * GROUP + i] + wt * ra
        block[(_BK + 1) * GROUP + i] = block[(_BK + 1) * GROUP + i] + wt * rb
        block[(_BK + 2) * GROUP + i] = block[(_BK + 2) * GROUP + i] + wt * rj
        block[_BS * GROUP + i] = block[_BY * GROUP + i] + step * ra
        block[(_BS + 1) * GROUP + i] = block[(_BY + 1) * GROUP + i] + step * rb
        block[(_BS + 2) * GROUP + i] = block[(_BY + 2) * GROUP + i] + step * rj


@jit(cache=True, inline="always")
def _angle_observed(p, R, arm, c, u, lay, limit2, thr, md):
    """(elbow, realized velocity J_s J_s^+ u, condition number) of an agent at position p
    with rotation R, arm and angle column c: what observe stores besides x and the contact."""
    near = _angle_near(_pick(c, lay[0]), _pick(c, lay[1]), _pick(c, lay[2]), limit2)
    return _observed_at(p, R, arm, c, u, lay, near, thr, md)


@jit(cache=True, inline="always")
def _observed_at(p, R, arm, c, u, lay, near, thr, md):
    """_angle_observed given `near` (_angle_near of c): where it is the constant False (an
    agent at the end of its exact step, checked there), the damped rates fold away."""
    pa, pb, kk, _ = lay
    ex, ey, ez = arm[9], arm[10], arm[11]  # elbow = p + R R01 p12
    elbow = (
        p[0] + (R[0] * ex + R[1] * ey + R[2] * ez),
        p[1] + (R[3] * ex + R[4] * ey + R[5] * ez),
        p[2] + (R[6] * ex + R[7] * ey + R[8] * ez),
    )
    ca, cb, ck = _pick(c, pa), _pick(c, pb), _pick(c, kk)
    r_a, r_b, r_j = _angle_rates(
        ca, cb, ck, _pick(u, pa), _pick(u, pb), _pick(u, kk), near, thr, md
    )
    v = (r_j * c[0], r_j * c[1], r_j * c[2])  # J_s r = r_a e_pa + r_b e_pb + r_j c
    v = _with(v, pa, pb, r_a + _pick(v, pa), r_b + _pick(v, pb))
    return elbow, v, _angle_condition(ca, cb, ck)


@jit(cache=True, inline="always")
def _agent_geometry(n, axes, links):
    """(a1, a2, p12, p2T) of agent n, as 3-tuples."""
    return (
        (axes[n, 0, 0], axes[n, 0, 1], axes[n, 0, 2]),
        (axes[n, 1, 0], axes[n, 1, 1], axes[n, 1, 2]),
        (links[n, 0, 0], links[n, 0, 1], links[n, 0, 2]),
        (links[n, 1, 0], links[n, 1, 1], links[n, 1, 2]),
    )


@jit(cache=True, inline="always")
def _configuration(q, b, n):
    """q[b, n] as an 8-tuple."""
    return (
        q[b, n, 0], q[b, n, 1], q[b, n, 2], q[b, n, 3],
        q[b, n, 4], q[b, n, 5], q[b, n, 6], q[b, n, 7],
    )  # fmt: skip


@jit(cache=True, inline="always")
def _write_observed(b, n, x, elbow, velocity, condition, derived):
    """derived[0:3][b, n] = x, elbow, velocity; derived[5][b, n] = condition."""
    out_x, out_elbow, out_velocity, out_condition = derived[0], derived[1], derived[2], derived[5]
    for k in range(3):
        out_x[b, n, k] = x[k]
        out_elbow[b, n, k] = elbow[k]
        out_velocity[b, n, k] = velocity[k]
    out_condition[b, n] = condition


@jit(cache=True, inline="always")
def _contact_derived(b, xc, offsets, stiffness, stiffening, out_x, out_deformation, out_force):
    """Deformation z = x - (x_c + r_i) and contact force f = grad P(z) (3)-(4) of environment
    b's agents into out_deformation, out_force (B, N, 3), from the end-effector positions
    already in out_x."""
    for n in range(out_x.shape[1]):
        z0 = out_x[b, n, 0] - (xc[b, 0] + offsets[b, n, 0])
        z1 = out_x[b, n, 1] - (xc[b, 1] + offsets[b, n, 1])
        z2 = out_x[b, n, 2] - (xc[b, 2] + offsets[b, n, 2])
        kf = stiffness[b, n]
        if stiffening:
            kf = kf * (z0 * z0 + z1 * z1 + z2 * z2)
        out_deformation[b, n, 0], out_deformation[b, n, 1], out_deformation[b, n, 2] = z0, z1, z2
        out_force[b, n, 0], out_force[b, n, 1], out_force[b, n, 2] = kf * z0, kf * z1, kf * z2


@jit(cache=True, inline="always")
def _count_path(path_counts, b, n_agents, on_line, exact):
    """Count environment b's step in path_counts: EXACT, else MIXED (some agents on their
    lines) or RK4, and its agent-steps on RK4 (all but the on_line agents)."""
    if exact:
        path_counts[b, EXACT] += 1
    else:
        path_counts[b, MIXED if on_line > 0 else RK4] += 1
        path_counts[b, RK4_AGENTS] += n_agents - on_line


@jit(cache=True, inline="always")
def _payload_stage(stage, w, step, sixth, f0, f1, f2, mass, gravity, y, ys, acc):
    """One classical RK4 stage of the payload (7), x_c' = v_c, v_c' = f / M_c - g e3, with
    the contact force f (N) at the stage state ys; y, ys = (x_c, v_c) as 6-tuples. Returns
    (y, ys, acc): acc the running k1 + 2 k2 + 2 k3 + k4 (this stage's weight w), ys the next
    stage state y + step k (stages 0-2), y the sub-step's result y + sixth acc (stage 3)."""
    k = (ys[3], ys[4], ys[5], f0 / mass, f1 / mass, f2 / mass - gravity)
    if stage == 0:
        acc = k
    else:
        acc = (
            acc[0] + w * k[0], acc[1] + w * k[1], acc[2] + w * k[2],
            acc[3] + w * k[3], acc[4] + w * k[4], acc[5] + w * k[5],
        )  # fmt: skip
    if stage < 3:
        ys = (
            y[0] + step * k[0], y[1] + step * k[1], y[2] + step * k[2],
            y[3] + step * k[3], y[4] + step * k[4], y[5] + step * k[5],
        )  # fmt: skip
    else:
        y = (
            y[0] + sixth * acc[0], y[1] + sixth * acc[1], y[2] + sixth * acc[2],
            y[3] + sixth * acc[3], y[4] + sixth * acc[4], y[5] + sixth * acc[5],
        )  # fmt: skip
    return y, ys, acc


@jit(cache=True, inline="always")
def _payload_rk4(b, xc, vc, command, own, r0, offsets, stiffness, mass, gravity, h,
                 n_substeps, stiffening):  # fmt: skip
    """n_substeps RK4 steps of the payload (7) of environment b, in place, its anchors given:
    agent n with own[r0 + n, LINE_ON] > 0 at own[r0 + n, 0:3] + command[b, n] tau (tau the
    stage time), the others at their own RK4 stage states (_rk4_lanes)."""
    N = offsets.shape[1]
    half, sixth = 0.5 * h, h / 6.0
    y = (xc[b, 0], xc[b, 1], xc[b, 2], vc[b, 0], vc[b, 1], vc[b, 2])  # x_c, x_c'
    for sub in range(n_substeps):
        ys, acc = y, (0.0, 0.0, 0.0, 0.0, 0.0, 0.0)  # the stage state; k1 + 2 k2 + 2 k3 + k4
        for stage in range(4):
            w = 2.0 if stage == 1 or stage == 2 else 1.0
            step = half if stage < 2 else h
            tau = sub * h + (0.0 if stage == 0 else half if stage < 3 else h)
            f0, f1, f2 = 0.0, 0.0, 0.0
            for n in range(N):  # the contact force (3)-(4) of each anchor
                r = r0 + n
                if own[r, LINE_ON] > 0.0:
                    e0 = own[r, 0] + command[b, n, 0] * tau
                    e1 = own[r, 1] + command[b, n, 1] * tau
                    e2 = own[r, 2] + command[b, n, 2] * tau
                else:
                    o = _ANCHOR + 3 * (4 * sub + stage)
                    e0, e1, e2 = own[r, o], own[r, o + 1], own[r, o + 2]
                z0 = e0 - (ys[0] + offsets[b, n, 0])
                z1 = e1 - (ys[1] + offsets[b, n, 1])
                z2 = e2 - (ys[2] + offsets[b, n, 2])
                kf = stiffness[b, n]
                if stiffening:
                    kf = kf * (z0 * z0 + z1 * z1 + z2 * z2)
                f0 += kf * z0
                f1 += kf * z1
                f2 += kf * z2
            y, ys, acc = _payload_stage(
                stage, w, step, sixth, f0, f1, f2, mass, gravity, y, ys, acc
            )
    xc[b, 0], xc[b, 1], xc[b, 2] = y[0], y[1], y[2]
    vc[b, 0], vc[b, 1], vc[b, 2] = y[3], y[4], y[5]


@jit(cache=True)
def _angle_range(start, stop, state, command, physics, derived, write, layout):
    """advance_env for TWO_POSITIONS_ONE_ANGLE at the velocity level, for the environments
    start..stop - 1, and where `write` observe_env too, from the poses the step computed:
    each agent in closed form where `family` admits it and it holds (_exact_lanes, GROUP
    agents at a time), else on
    its own RK4 sub-steps, all such agents of the range together (_rk4_lanes); the payload
    in closed form if every agent is on its line (_exact_payload), else on RK4 against the
    agents' anchors (_payload_rk4). path_counts[b] counts each step and its agent-steps on
    RK4, as advance_env."""
    q, xc, vc = state[0], state[1], state[2]
    offsets, stiffness, payload_mass = physics[0], physics[1], physics[2]
    axes, links, coords, contact_kind = physics[4], physics[5], physics[6], physics[7]
    gravity, thr, md, h, n_substeps = (
        physics[10],
        physics[11],
        physics[12],
        physics[13],
        physics[14],
    )
    work, family, path_counts = physics[15], physics[17], physics[18]
    N = q.shape[1]
    lay = _layout_of(layout, coords)
    pa, pb, j = lay[0], lay[1], lay[3]
    limit2 = (1.1 * thr) ** 2
    dt = h * n_substeps
    rows = (stop - start) * N  # one per agent of the range: row (b - start) N + n
    scratch = np.empty((rows, scratch_columns(n_substeps)))
    queue = np.empty(rows, np.int64)  # the rows of the agents on RK4
    count = 0
    block = np.empty(_EXACT_ROWS * GROUP)
    closed = family != NO_CLOSED_FORM
    for first in range(0, rows, GROUP):
        m = min(GROUP, rows - first)
        b, n = start + first // N, first % N
        for i in range(m):  # the group's inputs into its block
            t = _cached_trig(work, b, n, _configuration(q, b, n))
            _gather(block, i, q, b, n, t, command, axes, links)
            n += 1
            if n == N:
                b, n = b + 1, 0
        _exact_lanes(block, m, layout, coords, limit2, thr, md, dt, closed)
        b, n = start + first // N, first % N
        for i in range(m):  # the results out of the block
            r = first + i
            qv, t, u, _ = _exact_inputs(block, i)
            if block[_EOK * GROUP + i] > 0.0:
                x = _lane3(block, _EXB, i)
                scratch[r, 0], scratch[r, 1], scratch[r, 2] = x[0], x[1], x[2]
                scratch[r, LINE_ON] = 1.0
                new = _lane3(block, _ENEW, i)
                q[b, n, pa], q[b, n, pb], q[b, n, j] = new[0], new[1], new[2]
                te = _with_turn(t, j, block[_ECE * GROUP + i], block[_ESE * GROUP + i])
                _cache_trig(work, b, n, q, te)
                if write:
                    _scatter_observed(block, i, b, n, derived)
            else:  # to RK4, with its start's trigonometry cached for the end below
                scratch[r, LINE_ON] = 0.0
                x0, c0, d0 = _lane3(block, _EXB, i), _lane3(block, _EC, i), _lane3(block, _EDN, i)
                _rk4_begin(scratch, r, qv, x0, c0, d0, u, lay)
                _cache_trig(work, b, n, q, t)
                queue[count] = r
                count += 1
            n += 1
            if n == N:
                b, n = b + 1, 0
    _rk4_lanes(scratch, queue, count, lay, limit2, thr, md, h, n_substeps)
    for first in range(0, count, GROUP):  # their ends, and where `write` observed
        m = min(GROUP, count - first)
        for i in range(m):
            r = queue[first + i]
            b, n = start + r // N, r % N
            t = _cached_trig(work, b, n, _configuration(q, b, n))  # the start's: cached above
            y0, y1, y2 = scratch[r, _Y], scratch[r, _Y + 1], scratch[r, _Y + 2]
            q[b, n, pa], q[b, n, pb], q[b, n, j] = y0, y1, y2
            te = _turned(t, j, y2)
            _cache_trig(work, b, n, q, te)
            if write:
                _gather(block, i, q, b, n, te, command, axes, links)
        if write:
            _observe_lanes(block, m, layout, coords, limit2, thr, md)
            for i in range(m):
                r = queue[first + i]
                _scatter_observed(block, i, start + r // N, r % N, derived)
    stiffening = contact_kind == STIFFENING
    for b in range(start, stop):
        r0 = (b - start) * N
        on_line = 0
        for n in range(N):
            if scratch[r0 + n, LINE_ON] > 0.0:
                on_line += 1
        exact = on_line == N and _exact_payload(
            b, xc, vc, command, scratch, r0, offsets, stiffness, payload_mass, gravity, dt
        )
        _count_path(path_counts, b, N, on_line, exact)
        if not exact:
            _payload_rk4(
                b, xc, vc, command, scratch, r0, offsets, stiffness, payload_mass[b], gravity,
                h, n_substeps, stiffening,
            )  # fmt: skip
        if write:
            _contact_derived(
                b, xc, offsets, stiffness, stiffening, derived[0], derived[3], derived[4]
            )


@jit(cache=True, inline="always")
def _angle_advance(start, stop, state, command, physics):
    """_angle_range without observing: `derived` is a stand-in of the right types (numba
    compiles one signature), never touched with write=False."""
    q, xc = state[0], state[1]
    _angle_range(start, stop, state, command, physics, (q, q, q, q, q, xc), False, RUNTIME_LAYOUT)


@jit(cache=True)
def _angle_observe_env(
    b, q, xc, command, offsets, stiffness, axes, links, coords, contact_kind, thr, md, derived
):
    """observe_env for TWO_POSITIONS_ONE_ANGLE at the velocity level (the arguments as
    observe_env unpacks them)."""
    lay = _layout(coords)
    limit2 = (1.1 * thr) ** 2
    for n in range(q.shape[1]):
        geometry = _agent_geometry(n, axes, links)
        _, R, arm, x, c = _angle_pose(_configuration(q, b, n), geometry, lay[3])
        u = (command[b, n, 0], command[b, n, 1], command[b, n, 2])
        p = (q[b, n, 0], q[b, n, 1], q[b, n, 2])
        elbow, velocity, cond = _angle_observed(p, R, arm, c, u, lay, limit2, thr, md)
        _write_observed(b, n, x, elbow, velocity, cond, derived)
    stiffening = contact_kind == STIFFENING
    _contact_derived(b, xc, offsets, stiffness, stiffening, derived[0], derived[3], derived[4])


# ------------------------------------------------------------------------------------------
# advance: one environment
# ------------------------------------------------------------------------------------------
# Columns of the per-environment scratch array (N, _NCOL).
_YC, _SC, _AC, _SV, _AV, _X, _JS = 0, 3, 6, 9, 12, 15, 18  # 3, 3, 3, 3, 3, 3, 9 wide
_CS, _RM, _BD, _QA = 27, 37, 46, 58  # trig of q[3:8] (cos, sin), R, _arm, q: 10, 9, 12, 8
_VW = 66  # V of the agent's last damped inverse (3 columns), the next one's start: 9
_NCOL = 75


@jit(cache=True)
def _advance_env(
    b,
    q,
    xc,
    vc,
    vee,
    command,
    offsets,
    stiffness,
    payload_mass,
    agent_mass,
    axes,
    links,
    coords,
    contact_kind,
    force_level,
    project_velocity,
    gravity,
    singular_threshold,
    max_damping,
    h,
    n_substeps,
    line,
):
    """advance() for environment b. Per stage the ODE's right side (tests/reference.py::
    derivatives), combined as classical RK4: y + (h / 6) (k1 + 2 k2 + 2 k3 + k4), in that order.

    line (N, 7): an agent with line[n, LINE_ON] > 0 moves on its exact line, its end-effector at
    line[n, 0:3] + command[b, n] t (the velocity level, _exact_agent): its kinematics is not
    integrated and its q is not written here, only its spring pulls on the payload; the
    others' rates are integrated as they would be alone (at the velocity level no agent
    depends on the payload or on another agent).

    Arrays are only indexed here, never passed on (that would cost reference counting)."""
    N = q.shape[1]
    thr, md = singular_threshold, max_damping
    limit2 = (1.1 * thr) ** 2
    c0, c1, c2 = coords[0], coords[1], coords[2]
    body_var = c0 >= 6 or c1 >= 6 or c2 >= 6  # the arm moves
    rot_var = 3 <= c0 < 6 or 3 <= c1 < 6 or 3 <= c2 < 6  # the body rotates
    stiffening = contact_kind == STIFFENING
    mass = payload_mass[b]
    s = np.empty((N, _NCOL))
    for n in range(N):
        if line[n, LINE_ON] > 0.0:
            continue
        for i in range(8):
            s[n, _QA + i] = q[b, n, i]
        for i in range(5):
            s[n, _CS + 2 * i] = math.cos(q[b, n, 3 + i])
            s[n, _CS + 2 * i + 1] = math.sin(q[b, n, 3 + i])
        arm = _arm(
            (axes[n, 0, 0], axes[n, 0, 1], axes[n, 0, 2]),
            (axes[n, 1, 0], axes[n, 1, 1], axes[n, 1, 2]),
            (links[n, 0, 0], links[n, 0, 1], links[n, 0, 2]),
            (links[n, 1, 0], links[n, 1, 1], links[n, 1, 2]),
            s[n, _CS + 6],
            s[n, _CS + 7],
            s[n, _CS + 8],
            s[n, _CS + 9],
        )
        for i in range(12):
            s[n, _BD + i] = arm[i]
        R = _rotation(
            s[n, _CS], s[n, _CS + 1], s[n, _CS + 2], s[n, _CS + 3], s[n, _CS + 4], s[n, _CS + 5]
        )
        for i in range(9):
            s[n, _RM + i] = R[i]
        for k in range(3):
            s[n, _YC + k] = q[b, n, coords[k]]
        for i in range(9):  # V = I at each control step, so a step never depends on the last
            s[n, _VW + i] = 1.0 if i % 4 == 0 else 0.0
    half, sixth = 0.5 * h, h / 6.0
    yp = (xc[b, 0], xc[b, 1], xc[b, 2], vc[b, 0], vc[b, 1], vc[b, 2])  # the payload: x_c, x_c'
    n_stages = 5 if project_velocity else 4  # stage 4: vee <- J_s J_s^+ vee at the new y
    have_kin = False  # s[:, _X], s[:, _JS] hold x, J_s at y (after a projection)
    for sub in range(n_substeps):
        for n in range(N):
            if line[n, LINE_ON] > 0.0:
                continue
            for k in range(3):
                s[n, _SC + k] = s[n, _YC + k]
                s[n, _SV + k] = vee[b, n, k]
        yps, acc = yp, (0.0, 0.0, 0.0, 0.0, 0.0, 0.0)  # the stage state; k1 + 2 k2 + 2 k3 + k4
        for stage in range(n_stages):
            w = 2.0 if stage == 1 or stage == 2 else 1.0
            step = half if stage < 2 else h  # the next stage state is y + step * k
            f0, f1, f2 = 0.0, 0.0, 0.0
            tau = sub * h + (0.0 if stage == 0 else half if stage < 3 else h)  # stage time
            for n in range(N):
                if line[n, LINE_ON] > 0.0:  # on its line: only its spring's pull (3)-(4)
                    if stage == 4:
                        continue
                    kf = stiffness[b, n]
                    f0 += kf * (line[n, 0] + command[b, n, 0] * tau - (yps[0] + offsets[b, n, 0]))
                    f1 += kf * (line[n, 1] + command[b, n, 1] * tau - (yps[1] + offsets[b, n, 1]))
                    f2 += kf * (line[n, 2] + command[b, n, 2] * tau - (yps[2] + offsets[b, n, 2]))
                    continue
                # --- kinematics at the stage state (only the chosen coordinates move)
                if have_kin and stage == 0:
                    x = (s[n, _X], s[n, _X + 1], s[n, _X + 2])
                    o = _JS
                    J = (
                        s[n, o],
                        s[n, o + 1],
                        s[n, o + 2],
                        s[n, o + 3],
                        s[n, o + 4],
                        s[n, o + 5],
                        s[n, o + 6],
                        s[n, o + 7],
                        s[n, o + 8],
                    )
                else:
                    for k in range(3):
                        j = c0 if k == 0 else c1 if k == 1 else c2
                        val = s[n, _SC + k]
                        s[n, _QA + j] = val
                        if j >= 3:
                            s[n, _CS + 2 * (j - 3)] = math.cos(val)
                            s[n, _CS + 2 * (j - 3) + 1] = math.sin(val)
                    if body_var:
                        arm = _arm(
                            (axes[n, 0, 0], axes[n, 0, 1], axes[n, 0, 2]),
                            (axes[n, 1, 0], axes[n, 1, 1], axes[n, 1, 2]),
                            (links[n, 0, 0], links[n, 0, 1], links[n, 0, 2]),
                            (links[n, 1, 0], links[n, 1, 1], links[n, 1, 2]),
                            s[n, _CS + 6],
                            s[n, _CS + 7],
                            s[n, _CS + 8],
                            s[n, _CS + 9],
                        )
                    else:
                        o = _BD
                        arm = (
                            s[n, o],
                            s[n, o + 1],
                            s[n, o + 2],
                            s[n, o + 3],
                            s[n, o + 4],
                            s[n, o + 5],
                            s[n, o + 6],
                            s[n, o + 7],
                            s[n, o + 8],
                            s[n, o + 9],
                            s[n, o + 10],
                            s[n, o + 11],
                        )
                    if rot_var:
                        R = _rotation(
                            s[n, _CS],
                            s[n, _CS + 1],
                            s[n, _CS + 2],
                            s[n, _CS + 3],
                            s[n, _CS + 4],
                            s[n, _CS + 5],
                        )
                    else:
                        o = _RM
                        R = (
                            s[n, o],
                            s[n, o + 1],
                            s[n, o + 2],
                            s[n, o + 3],
                            s[n, o + 4],
                            s[n, o + 5],
                            s[n, o + 6],
                            s[n, o + 7],
                            s[n, o + 8],
                        )
                    p = (s[n, _QA], s[n, _QA + 1], s[n, _QA + 2])
                    x, J = _outer(
                        p,
                        R,
                        arm,
                        s[n, _CS],
                        s[n, _CS + 1],
                        s[n, _CS + 2],
                        s[n, _CS + 3],
                        c0,
                        c1,
                        c2,
                    )
                # --- the velocity to realize: vee (projection stage, force level) or the
                # command; rates J_s^+ v, damped near a singularity
                if stage == 4:
                    v0, v1, v2 = vee[b, n, 0], vee[b, n, 1], vee[b, n, 2]
                elif force_level:
                    v0, v1, v2 = s[n, _SV], s[n, _SV + 1], s[n, _SV + 2]
                else:
                    v0, v1, v2 = command[b, n, 0], command[b, n, 1], command[b, n, 2]
                if _is_near(J, limit2):
                    o = _VW
                    V = (
                        (s[n, o], s[n, o + 1], s[n, o + 2]),
                        (s[n, o + 3], s[n, o + 4], s[n, o + 5]),
                        (s[n, o + 6], s[n, o + 7], s[n, o + 8]),
                    )
                    r, _, _, V = _damped_from(J, v0, v1, v2, thr, md, V)
                    for i in range(3):
                        s[n, o + i], s[n, o + 3 + i], s[n, o + 6 + i] = V[0][i], V[1][i], V[2][i]
                else:
                    r = _solve3(J, v0, v1, v2)
                if stage == 4:  # the projection; keep x, J_s for the next first stage
                    v = _apply(J, r)
                    for k in range(3):
                        vee[b, n, k] = v[k]
                        s[n, _X + k] = x[k]
                    for i in range(9):
                        s[n, _JS + i] = J[i]
                    continue
                # --- contact force (3)-(4)
                z0 = x[0] - (yps[0] + offsets[b, n, 0])
                z1 = x[1] - (yps[1] + offsets[b, n, 1])
                z2 = x[2] - (yps[2] + offsets[b, n, 2])
                kf = stiffness[b, n]
                if stiffening:
                    kf = kf * (z0 * z0 + z1 * z1 + z2 * z2)
                g0, g1, g2 = kf * z0, kf * z1, kf * z2
                f0 += g0
                f1 += g1
                f2 += g2
                # --- rates q' = J_s^+ v, and in force mode m_i v_ee' = F_i - f_i (8)
                if force_level:
                    m = agent_mass[n]
                    for k in range(3):
                        d = (command[b, n, k] - (g0 if k == 0 else g1 if k == 1 else g2)) / m
                        if stage == 0:
                            s[n, _AV + k] = d
                        else:
                            s[n, _AV + k] = s[n, _AV + k] + w * d
                        if stage < 3:
                            s[n, _SV + k] = vee[b, n, k] + step * d
                        else:
                            vee[b, n, k] = vee[b, n, k] + sixth * s[n, _AV + k]
                for k in range(3):
                    if stage == 0:
                        s[n, _AC + k] = r[k]
                    else:
                        s[n, _AC + k] = s[n, _AC + k] + w * r[k]
                    if stage < 3:
                        s[n, _SC + k] = s[n, _YC + k] + step * r[k]
                    else:  # the sub-step's result y + (h / 6) (k1 + 2 k2 + 2 k3 + k4)
                        y = s[n, _YC + k] + sixth * s[n, _AC + k]
                        s[n, _YC + k] = y
                        s[n, _SC + k] = y  # for the projection stage
                        q[b, n, coords[k]] = y
            if stage == 4:
                continue
            # --- payload (7): x_c' = v_c, v_c' = sum_i f_i / M_c - g e3
            yp, yps, acc = _payload_stage(
                stage, w, step, sixth, f0, f1, f2, mass, gravity, yp, yps, acc
            )
        have_kin = project_velocity
    xc[b, 0], xc[b, 1], xc[b, 2] = yp[0], yp[1], yp[2]
    vc[b, 0], vc[b, 1], vc[b, 2] = yp[3], yp[4], yp[5]


# ------------------------------------------------------------------------------------------
# observe
# ------------------------------------------------------------------------------------------
@jit(cache=True)
def _observe_env(
    b,
    q,
    xc,
    vee,
    command,
    offsets,
    stiffness,
    axes,
    links,
    coords,
    contact_kind,
    force_level,
    singular_threshold,
    max_damping,
    out_x,
    out_elbow,
    out_velocity,
    out_deformation,
    out_force,
    out_condition,
):
    limit2 = (1.1 * singular_threshold) ** 2
    c0, c1, c2 = coords[0], coords[1], coords[2]
    for n in range(q.shape[1]):
        cps, sps = math.cos(q[b, n, 3]), math.sin(q[b, n, 3])
        cth, sth = math.cos(q[b, n, 4]), math.sin(q[b, n, 4])
        cph, sph = math.cos(q[b, n, 5]), math.sin(q[b, n, 5])
        a1, a2, p12, p2T = _agent_geometry(n, axes, links)
        ce1, se1 = math.cos(q[b, n, 6]), math.sin(q[b, n, 6])
        arm = _arm(a1, a2, p12, p2T, ce1, se1, math.cos(q[b, n, 7]), math.sin(q[b, n, 7]))
        R = _rotation(cps, sps, cth, sth, cph, sph)
        p = (q[b, n, 0], q[b, n, 1], q[b, n, 2])
        x, J = _outer(p, R, arm, cps, sps, cth, sth, c0, c1, c2)
        ex, ey, ez = arm[9], arm[10], arm[11]  # elbow = p + R R01 p12
        out_elbow[b, n, 0] = p[0] + (R[0] * ex + R[1] * ey + R[2] * ez)
        out_elbow[b, n, 1] = p[1] + (R[3] * ex + R[4] * ey + R[5] * ez)
        out_elbow[b, n, 2] = p[2] + (R[6] * ex + R[7] * ey + R[8] * ez)
        if force_level:
            v0, v1, v2 = vee[b, n, 0], vee[b, n, 1], vee[b, n, 2]
        else:
            v0, v1, v2 = command[b, n, 0], command[b, n, 1], command[b, n, 2]
        low, top = _gram_low_top(J)
        if low < limit2:
            r, s_min, s_max = _damped(J, v0, v1, v2, singular_threshold, max_damping)
        else:
            r = _solve3(J, v0, v1, v2)
            s_min, s_max = math.sqrt(low), math.sqrt(top)
        cond = s_max / s_min if s_min > 0.0 else CONDITION_CAP
        out_condition[b, n] = CONDITION_CAP if cond > CONDITION_CAP else cond  # NaN stays
        v = _apply(J, r)
        for k in range(3):
            out_x[b, n, k] = x[k]
            out_velocity[b, n, k] = v[k]
    _contact_derived(
        b, xc, offsets, stiffness, contact_kind == STIFFENING, out_x, out_deformation, out_force
    )


# ------------------------------------------------------------------------------------------
# The entry points: advance, observe, and both in one pass, over all B environments
# ------------------------------------------------------------------------------------------
# Arguments come in tuples:
#   state = (q (B, N, 8), xc (B, 3), vc (B, 3), vee (B, N, 3)), updated in place by advance;
#   command (B, N, 3), held over the step (an end-effector velocity, or a force);
#   physics = (offsets (B, N, 3), stiffness (B, N), payload_mass (B,), agent_mass (N,),
#              axes (N, 2, 3) unit, links (N, 2, 3), coords int64 (3,), contact_kind 0 linear
#              / 1 stiffening, force_level: command is a force and vee is integrated,
#              project_velocity: after each sub-step vee <- J_s J_s^+ vee, gravity,
#              singular_threshold, max_damping, h s, n_substeps, work (B, N,
#              _CACHED): the trigonometry cache, structure: closed_form_family of
#              the coordinates at the velocity level (NO_CLOSED_FORM in force mode), which
#              selects the two-positions-one-angle path of _angle_range whatever the
#              propagator, family: the closed_form_family the exact propagator uses,
#              NO_CLOSED_FORM for RK4 only (force mode and the stiffening contact always
#              take RK4),
#              path_counts (B, 4) int64: the columns EXACT, RK4, MIXED, RK4_AGENTS,
#              counted up by advance);
#   derived = (out_x, out_elbow (B, N, 3): end-effector (42) and elbow positions;
#              out_velocity: J_s J_s^+ v realized from v = vee (force_level) or command;
#              out_deformation: z = x - (xc + offsets); out_force: the contact force on the
#              payload, f = grad P(z); out_condition (B, N): condition number of J_s, capped
#              at CONDITION_CAP), written by observe.
@jit(cache=True)
def advance_env(b, state, command, physics):
    """One control step of h n_substeps seconds of environment b's coupled ODE, in place.

    Where `family` admits a closed form, each agent takes it where it holds (_exact_agent);
    if every agent does, so does the payload (_exact_payload): an EXACT step. Otherwise the
    agents without it take n_substeps RK4 steps and the payload RK4 with the others'
    end-effectors on their exact lines (MIXED; also where every agent holds but the payload's
    closed form does not: no spring left, or an overflow), or everything takes RK4 (RK4), as
    without `family`. path_counts[b] counts the step and its agent-steps on RK4.

    Not for physics whose structure (physics[16]) is TWO_POSITIONS_ONE_ANGLE: those take
    `_angle_range`, which every caller here dispatches to first (so that this function,
    compiled into the kernels of every other path, holds no copy of it)."""
    q, xc, vc, vee = state
    offsets, stiffness, payload_mass, agent_mass, axes, links, coords = physics[:7]
    contact_kind, force_level, project_velocity, gravity = physics[7:11]
    thr, md, h, n_substeps, _, _, family, path_counts = physics[11:]
    N = q.shape[1]
    line = np.zeros((N, 7))  # columns: see LINE_ON, LINE_NEW
    on_line = 0
    dt = h * n_substeps
    if family != NO_CLOSED_FORM:
        limit2 = (1.1 * thr) ** 2
        for n in range(N):
            if _exact_agent(b, n, q, command, axes, links, coords, limit2, dt, line):
                line[n, LINE_ON] = 1.0
                on_line += 1
    exact = on_line == N and _exact_payload(
        b, xc, vc, command, line, 0, offsets, stiffness, payload_mass, gravity, dt
    )
    _count_path(path_counts, b, N, on_line, exact)
    if not exact:
        _advance_env(
            b, q, xc, vc, vee, command, offsets, stiffness, payload_mass, agent_mass, axes,
            links, coords, contact_kind, force_level, project_velocity, gravity, thr, md, h,
            n_substeps, line,
        )  # fmt: skip
    for n in range(N):  # the agents on their lines: their closed-form coordinates
        if line[n, LINE_ON] > 0.0:
            for m in range(3):
                q[b, n, coords[m]] = line[n, LINE_NEW + m]


@jit(cache=True)
def observe_env(b, state, command, physics, derived):
    """The derived quantities of environment b from its state, into `derived`."""
    q, xc, vee = state[0], state[1], state[3]
    offsets, stiffness, axes, links, coords = (
        physics[0],
        physics[1],
        physics[4],
        physics[5],
        physics[6],
    )
    contact_kind, force_level, thr, md = physics[7], physics[8], physics[11], physics[12]
    if physics[16] == TWO_POSITIONS_ONE_ANGLE:
        _angle_observe_env(
            b, q, xc, command, offsets, stiffness, axes, links, coords, contact_kind, thr, md,
            derived,
        )  # fmt: skip
        return
    out_x, out_elbow, out_velocity, out_deformation, out_force, out_condition = derived
    _observe_env(
        b, q, xc, vee, command, offsets, stiffness, axes, links, coords, contact_kind,
        force_level, thr, md, out_x, out_elbow, out_velocity, out_deformation, out_force,
        out_condition,
    )  # fmt: skip


@jit(cache=True)
def reset_rows(rows, q_new, start, start_noise, state, physics, derived, command):
    """New episodes in environments rows (n,) int64, in place: q[rows] = q_new (n, N, 8), at
    rest; the load undeformed, r_i = x_i(0) - x_c(0) (PAPER.md Sec. 1), x_c(0) = start (3,)
    m, or where start is NaN the agents' mean end-effector; then the payload offset by
    start_noise (n, 3) m where start_noise is not empty; the derived quantities observed
    under command (B, N, 3), zero (one observe_env, its contact redone once x_c and r_i are
    known). What TransportSim.reset computed in numpy, in one pass with the same operations
    (the same result, bit for bit)."""
    q, xc, vc, vee = state
    offsets = physics[0]
    x = derived[0]
    N = q.shape[1]
    stiffening = physics[7] == STIFFENING
    for i in range(rows.size):
        b = rows[i]
        for n in range(N):
            for k in range(8):
                q[b, n, k] = q_new[i, n, k]
            for k in range(3):
                vee[b, n, k] = 0.0
        for k in range(3):
            vc[b, k] = 0.0
        observe_env(b, state, command, physics, derived)  # all but the contact is final
        for k in range(3):
            if math.isnan(start[k]):
                total = x[b, 0, k]
                for n in range(1, N):
                    total += x[b, n, k]
                xc[b, k] = total / N
            else:
                xc[b, k] = start[k]
            for n in range(N):
                offsets[b, n, k] = x[b, n, k] - xc[b, k]
            if start_noise.shape[0] > 0:
                xc[b, k] = xc[b, k] + start_noise[i, k]
        _contact_derived(b, xc, offsets, physics[1], stiffening, x, derived[3], derived[4])


# Environments per call of the range functions below (and of the task kernel's): a call
# passes its argument tuples (a few hundred machine words) once per range, not once per
# environment, and the RK4 agents of a range run stage by stage together (_rk4_lanes).
CHUNK = 64


@jit(cache=True)
def advance_range(start, stop, state, command, physics):
    """advance_env for the environments start..stop - 1."""
    if physics[16] == TWO_POSITIONS_ONE_ANGLE:
        _angle_advance(start, stop, state, command, physics)
        return
    for b in range(start, stop):
        advance_env(b, state, command, physics)


@jit(cache=True)
def step_range(start, stop, state, command, physics, derived, layout):
    """advance_env then observe_env for the environments start..stop - 1: the simulation's
    step for physics off the angle path (physics[16] is not TWO_POSITIONS_ONE_ANGLE: force
    mode, other coordinates; `layout`, RUNTIME_LAYOUT there, is not read). The kernels of
    those physics call it, and hold no copy of the angle path (in force mode a first batch
    step compiled in 44 s of CPU with it, 14 s without: benchmarks.compile_time)."""
    for b in range(start, stop):
        advance_env(b, state, command, physics)
        observe_env(b, state, command, physics, derived)


@jit(cache=True)
def step_angle_range(start, stop, state, command, physics, derived, layout):
    """step_range for physics whose structure is TWO_POSITIONS_ONE_ANGLE: the angle path,
    for a literal layout code (layout_code; RUNTIME_LAYOUT reads the layout from physics,
    as kernel.advance_observe may be asked to). numba compiles it once per code, and
    TransportSim's step loop and the fused task step of that code both call it.
    Without the other paths (advance_env, observe_env) in it and compiled once for both
    (rather than inlined into each), the ring's first task step compiles in 29 s of CPU
    against 111-149 s (two runs of benchmarks.compile_time)."""
    _angle_range(start, stop, state, command, physics, derived, True, layout)


def _make_loops(parallel: bool):
    """The loops over environments of advance and observe, compiled with or without numba's
    threads: over ranges of CHUNK environments (observe over single ones: it has no RK4 to
    batch)."""

    @jit(cache=True, parallel=parallel)
    def advance_envs(state, command, physics):
        if parallel:  # a closure cell, so numba's cache tells the two builds apart
            pass
        B = command.shape[0]
        for c in prange((B + CHUNK - 1) // CHUNK):
            advance_range(c * CHUNK, min(B, (c + 1) * CHUNK), state, command, physics)

    @jit(cache=True, parallel=parallel)
    def observe_envs(state, command, physics, derived):
        if parallel:
            pass
        for b in prange(command.shape[0]):
            observe_env(b, state, command, physics, derived)

    return advance_envs, observe_envs


def _make_step_loop(parallel: bool, layout_code: int, angle_only: bool):
    """The loop of advance_observe over ranges of CHUNK environments, for the layout code
    `layout_code` (a closure cell, so numba types it as a literal and compiles the step for
    that layout, as the task kernel does: the groups of `_exact_lanes` vectorize only where
    the angle is a constant), with or without numba's threads; `angle_only`: whether the
    physics take the angle path (step_angle_range) or the others (step_range)."""

    @jit(cache=True, parallel=parallel)
    def step_envs(state, command, physics, derived):
        if parallel:  # a closure cell, so numba's cache tells the two builds apart
            pass
        layout = layout_code
        B = command.shape[0]
        for c in prange((B + CHUNK - 1) // CHUNK):
            start, stop = c * CHUNK, min(B, (c + 1) * CHUNK)
            if angle_only:  # a closure constant: numba drops the other call before typing
                step_angle_range(start, stop, state, command, physics, derived, layout)
            else:
                step_range(start, stop, state, command, physics, derived, layout)

    return step_envs


_THREADED, _SERIAL = _make_loops(True), _make_loops(False)
_STEP_LOOPS: dict[tuple, tuple] = {}  # (layout code, angle path): (threaded, serial) loops


def check_layout(layout: int, physics: tuple, runtime_angle: bool = True) -> None:
    """ValueError unless `layout` is RUNTIME_LAYOUT or a code for physics that take the angle
    path (the only physics its kernels step); with runtime_angle=False also where it is
    RUNTIME_LAYOUT for physics that take it (the task kernels of RUNTIME_LAYOUT step only
    the other paths)."""
    angle = physics[16] == TWO_POSITIONS_ONE_ANGLE
    if layout != RUNTIME_LAYOUT and not angle:
        raise ValueError(
            f"layout: code {layout} is for coordinates with two positions and one angle at "
            "the velocity level; these physics take another path (use RUNTIME_LAYOUT, or "
            "kernel.layout_code of their coordinates and level)"
        )
    if layout == RUNTIME_LAYOUT and angle and not runtime_angle:
        raise ValueError(
            "layout: RUNTIME_LAYOUT, but these physics take the angle path: give "
            "kernel.layout_code of their coordinates and level"
        )


def run(loops: tuple, shape: tuple, *args, over_ranges: bool = True):
    """One of the (threaded, serial) loops over the environments of command shape (B, N,
    ...): threaded where use_threads (below its threshold a launch costs more than it
    gains), one threaded caller at a time (calt_env.physics.threads), a loop over ranges
    cut into pieces of range_chunk (over_ranges=False: a loop over single environments, a
    share per thread up front). The fused task step (task_kernel.step) runs through it too.
    Returns what the loop returns."""
    B, N = shape[:2]
    if use_threads(B, N):
        chunk = range_chunk(B, N) if over_ranges else 0
        return threads.call(loops[0], loops[1], *args, chunk=chunk)
    return loops[1](*args)


def advance(state, command, physics) -> None:
    """In place: n_substeps RK4 steps of the coupled ODE for every environment."""
    run((_THREADED[0], _SERIAL[0]), command.shape, state, command, physics)


def observe(state, command, physics, derived) -> None:
    """What TransportSim._observe stores, for every environment, into `derived`."""
    run((_THREADED[1], _SERIAL[1]), command.shape, state, command, physics, derived,
        over_ranges=False)  # fmt: skip


def advance_observe(state, command, physics, derived, layout: int = RUNTIME_LAYOUT) -> None:
    """advance then observe per environment, in one call (one dispatch, one pass over
    memory): TransportSim.step. layout: layout_code of the physics' coordinates and level,
    for the step compiled for it (RUNTIME_LAYOUT reads them from physics, slower where they
    take the angle path; a code of other coordinates would move the wrong ones, and a code
    for physics off the angle path is refused: ValueError, check_layout)."""
    check_layout(layout, physics)
    key = (layout, physics[16] == TWO_POSITIONS_ONE_ANGLE)  # the path: step_angle_range or not
    if key not in _STEP_LOOPS:
        _STEP_LOOPS[key] = (_make_step_loop(True, *key), _make_step_loop(False, *key))
    run(_STEP_LOOPS[key], command.shape, state, command, physics, derived)
