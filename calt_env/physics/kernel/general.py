"""The general path: coordinates other than two positions and one angle, and force mode.
Agents of three chosen positions step in closed form where they may (`_exact_agent`); the
rest take classical RK4 sub-steps of the coupled ODE (`_advance_env`); `_observe_env`
derives what is observed."""

from __future__ import annotations

import math

import numpy as np

from calt_env.physics.contact import STIFFENING
from calt_env.physics.kernel.arguments import (
    AXES,
    CONDITION,
    CONTACT_KIND,
    COORDINATES,
    DEFORMATION,
    ELBOW,
    END_EFFECTOR,
    FORCE,
    FORCE_LEVEL,
    LINKS,
    MAX_DAMPING,
    OFFSETS,
    SINGULAR_THRESHOLD,
    STIFFNESS,
    VEE,
    VELOCITY,
    XC,
    Q,
)
from calt_env.physics.kernel.codegen import jit
from calt_env.physics.kernel.inverse import (
    CONDITION_CAP,
    _apply,
    _damped,
    _damped_from,
    _gram_low_top,
    _is_near,
    _solve3,
)
from calt_env.physics.kernel.kinematics import (
    _agent_geometry,
    _arm,
    _configuration,
    _outer,
    _rotation,
    _trig,
)
from calt_env.physics.kernel.payload import LINE_NEW, LINE_ON, _contact_derived, _payload_stage


@jit(cache=False)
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


# Columns of the per-environment scratch array (N, _NCOL).
_YC, _SC, _AC, _SV, _AV, _X, _JS = 0, 3, 6, 9, 12, 15, 18  # 3, 3, 3, 3, 3, 3, 9 wide
_CS, _RM, _BD, _QA = 27, 37, 46, 58  # trig of q[3:8] (cos, sin), R, _arm, q: 10, 9, 12, 8
_VW = 66  # V of the agent's last damped inverse (3 columns), the next one's start: 9
_NCOL = 75


@jit(cache=False)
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


@jit(cache=False)
def _observe_env(b, state, command, physics, derived):
    """observe_env off the angle path: per agent the end-effector (42) and the elbow, the
    velocity J_s J_s^+ v realized (v = vee in force mode, else the command), the condition
    number of J_s (the damped inverse's where sigma_min < 1.1 singular_threshold); then the
    contact."""
    q, xc, vee = state[Q], state[XC], state[VEE]
    offsets, stiffness = physics[OFFSETS], physics[STIFFNESS]
    axes, links, coords = physics[AXES], physics[LINKS], physics[COORDINATES]
    contact_kind, force_level = physics[CONTACT_KIND], physics[FORCE_LEVEL]
    singular_threshold, max_damping = physics[SINGULAR_THRESHOLD], physics[MAX_DAMPING]
    out_x, out_elbow, out_velocity = derived[END_EFFECTOR], derived[ELBOW], derived[VELOCITY]
    out_deformation, out_force = derived[DEFORMATION], derived[FORCE]
    out_condition = derived[CONDITION]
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
