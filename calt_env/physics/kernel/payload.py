"""The payload of one environment: its closed form on linear springs when every anchor
moves on its line, one classical RK4 stage of (7), the contact (3)-(4) it feels, and the
count of the path a step took."""

from __future__ import annotations

import math

from calt_env.physics.kernel.arguments import EXACT, MIXED, RK4, RK4_AGENTS
from calt_env.physics.kernel.codegen import jit

# Columns of an agent's row in advance_env's `line` (N, 7): its end-effector at the start
# (0:3, m), 1.0 when it moves on its exact line (LINE_ON), its chosen coordinates after the
# step (LINE_NEW:).
LINE_ON, LINE_NEW = 3, 4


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
    ok = False  # one exit (see angle_path._cached_trig)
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


@jit(cache=False, inline="always")
def _count_path(path_counts, b, n_agents, on_line, exact):
    """Count environment b's step in path_counts: EXACT, else MIXED (some agents on their
    lines) or RK4, and its agent-steps on RK4 (all but the on_line agents)."""
    if exact:
        path_counts[b, EXACT] += 1
    else:
        path_counts[b, MIXED if on_line > 0 else RK4] += 1
        path_counts[b, RK4_AGENTS] += n_agents - on_line
