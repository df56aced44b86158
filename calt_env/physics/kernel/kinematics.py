"""Kinematics of one agent, as `manipulator.kinematics` computes it: the body-frame arm, the
body rotation, the columns of J_t and the end-effector, on scalars and tuples (no arrays but
the inputs indexed)."""

from __future__ import annotations

import math

from calt_env.physics.kernel.codegen import jit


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


@jit(cache=True)
def _trig(qv):
    """(cos, sin) of psi, theta, phi, eta1, eta2 of the configuration qv (8-tuple)."""
    return (
        math.cos(qv[3]), math.sin(qv[3]), math.cos(qv[4]), math.sin(qv[4]),
        math.cos(qv[5]), math.sin(qv[5]), math.cos(qv[6]), math.sin(qv[6]),
        math.cos(qv[7]), math.sin(qv[7]),
    )  # fmt: skip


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
