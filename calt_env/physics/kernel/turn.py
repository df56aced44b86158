"""An agent of the angle path as its angle turns: its pose from the configuration's
trigonometry, the closed-form step of the angle (`_exact_turn`, `_exact_end`: the root on
the branch through the current angle) and the sine and versine of a turn, by series where
they hold."""

from __future__ import annotations

import math

from calt_env.physics.kernel.angle import _angle_near, _pick, _with
from calt_env.physics.kernel.codegen import fma, jit
from calt_env.physics.kernel.inverse import _apply
from calt_env.physics.kernel.kinematics import _arm, _column, _rotation, _trig

# The exact step's end-effectors must land on x_i + u_i dt to this (m, relative to 1 + |x|):
# the inverse kinematics is checked, not trusted.
_LANDING_TOL = 1e-11


@jit(cache=False)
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


@jit(cache=False)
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


@jit(cache=False)
def _posed(t, j, R, arm, geometry):
    """(R, arm) after angle j moved to the trigonometry t: the body turned (j < 6) or the arm
    (j >= 6); the other is kept."""
    if j < 6:
        return _rotation(t[0], t[1], t[2], t[3], t[4], t[5]), arm
    a1, a2, p12, p2T = geometry
    return R, _arm(a1, a2, p12, p2T, t[6], t[7], t[8], t[9])


@jit(cache=False, inline="always")
def _angle_pose(qv, geometry, j):
    """(t, R, arm, x, c) of configuration qv (8-tuple): what `_angle_point` needs, and its
    result."""
    return _pose_from(qv, _trig(qv), geometry, j)


@jit(cache=False, inline="always")
def _pose_from(qv, t, geometry, j):
    """_angle_pose given the configuration's trigonometry t = _trig(qv)."""
    a1, a2, p12, p2T = geometry
    arm = _arm(a1, a2, p12, p2T, t[6], t[7], t[8], t[9])
    R = _rotation(t[0], t[1], t[2], t[3], t[4], t[5])
    x, c = _angle_point((qv[0], qv[1], qv[2]), t, R, arm, j)
    return t, R, arm, x, c


@jit(cache=False, inline="always")
def _turn_angle(sd, cd, Y, X):
    """(delta, 1 - cos(delta)) of the turn with sine sd and cosine cd, (X, Y) a positive
    multiple of (cd, sd): `_turn_series`, and atan2(Y, X) where the series does not hold.
    The turn `_exact_lanes` takes (in two of its loops), stated for one agent: the tests'
    handle on it."""
    delta, omc, by_series = _turn_series(sd, cd)
    if not by_series:
        delta = math.atan2(Y, X)
    return delta, omc


@jit(cache=False, inline="always")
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


@jit(cache=False, inline="always")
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


@jit(cache=False, inline="always")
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


SERIES_TURN = 0.25  # rad: where the polynomials of _sin_versine_series hold to round-off


@jit(cache=False, inline="always")
def _sin_versine(delta):
    """(sin(delta), 1 - cos(delta)) for the angle's turn delta (rad) within a step: Taylor
    polynomials for |delta| <= SERIES_TURN (`_sin_versine_series`), which cost a dozen fused
    multiply-adds (`fma`) where libm's sine and cosine cost two calls; libm beyond
    (`_sin_versine_libm`)."""
    if abs(delta) <= SERIES_TURN:
        return _sin_versine_series(delta)
    return _sin_versine_libm(delta)


@jit(cache=False, inline="always")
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
