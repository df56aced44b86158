"""Two positions and one angle (TWO_POSITIONS_ONE_ANGLE) at the velocity level: the layout
of the coordinates, the closed-form inverse and damped rates, the condition number and what
derive_env writes of an agent."""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from calt_env.physics.kernel.arguments import (
    RUNTIME_LAYOUT,
    TWO_POSITIONS_ONE_ANGLE,
    closed_form_family,
)
from calt_env.physics.kernel.codegen import jit
from calt_env.physics.kernel.inverse import CONDITION_CAP

_TINY = 1e-200  # |(ca, cb)|^2 below it: the coupling (~1e-100) to the positions is dropped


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


def layout_code(coordinates: Sequence[int], *, force_level: bool) -> int:
    """The compile-time layout of coordinates with two positions and one angle at the
    velocity level, whose steps take the angle path (`_angle_range`); RUNTIME_LAYOUT for
    any other coordinates and in force mode, whose paths do not use it. A literal code
    also selects the kernels compiled for that path alone (angle_physics_range)."""
    if force_level or closed_form_family(coordinates) != TWO_POSITIONS_ONE_ANGLE:
        return RUNTIME_LAYOUT
    pa, pb, _, j = _layout(np.asarray(coordinates, dtype=np.int64))
    return int(pa + 3 * pb + 9 * j)


@jit(cache=False, inline="always")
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
def _with(p, pa, pb, ya, yb):
    """The position 3-tuple p with entries pa, pb set to ya, yb."""
    return (
        ya if pa == 0 else yb if pb == 0 else p[0],
        ya if pa == 1 else yb if pb == 1 else p[1],
        ya if pa == 2 else yb if pb == 2 else p[2],
    )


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


@jit(cache=False)
def _angle_condition(ca, cb, ck):
    """sigma_max / sigma_min of J_s = [e_pa, e_pb, c]: mu_max / |c_k|, capped at
    CONDITION_CAP, and CONDITION_CAP where c_k = 0 or is not a number (as `partial_inverse`)."""
    rho2 = ca * ca + cb * cb
    gamma = rho2 + ck * ck
    mu_max = 0.5 * ((1.0 + gamma) + math.sqrt((1.0 - gamma) ** 2 + 4.0 * rho2))
    cond = mu_max / abs(ck) if abs(ck) > 0.0 else CONDITION_CAP
    return CONDITION_CAP if cond > CONDITION_CAP else cond  # NaN stays NaN


@jit(cache=False, inline="always")
def _angle_observed(p, R, arm, c, u, lay, limit2, thr, md):
    """(elbow, realized velocity J_s J_s^+ u, condition number) of an agent at position p
    with rotation R, arm and angle column c: what derive_env writes besides x and the contact."""
    near = _angle_near(_pick(c, lay[0]), _pick(c, lay[1]), _pick(c, lay[2]), limit2)
    return _observed_at(p, R, arm, c, u, lay, near, thr, md)


@jit(cache=False, inline="always")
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
