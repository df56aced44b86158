"""The general path: coordinates other than two positions and one angle, and force mode.
Agents of three chosen positions step in closed form where they may (`_exact_agent`); the
rest take classical RK4 sub-steps of the coupled ODE (`_advance_env`); `_derive_env`
computes the derived quantities (arguments.py) of an environment."""

from __future__ import annotations

import math

import numpy as np

from calt_env.physics.contact import STIFFENING
from calt_env.physics.kernel.arguments import (
    AGENT_MASS,
    AXES,
    CONTACT_KIND,
    COORDINATES,
    FORCE_LEVEL,
    GRAVITY,
    LINKS,
    MAX_DAMPING,
    N_SUBSTEPS,
    OFFSETS,
    OUT_CONDITION,
    OUT_DEFORMATION,
    OUT_ELBOW,
    OUT_FORCE,
    OUT_VELOCITY,
    OUT_X,
    PAYLOAD_MASS,
    PROJECT_VELOCITY,
    SINGULAR_THRESHOLD,
    STIFFNESS,
    SUBSTEP,
    VC,
    VEE,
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


# Columns of an agent's row of _advance_env's scratch (N, _NCOL): its chosen coordinates y at
# the sub-step's start (_YC), at the stage (_SC), their k1 + 2 k2 + 2 k3 + k4 so far (_AC); in
# force mode its end-effector velocity at the stage (_SV) and the sum of its stages (_AV); x
# and J_s kept by the projection stage (_X, _JS); the cos and sin of q[3:8] (_CS), the
# rotation (_RM), the body-frame arm of _arm (_BD) and q (_QA) at the stage; V of its last
# damped inverse, the next one's start (_VW, 3 columns).
_YC, _SC, _AC, _SV, _AV, _X, _JS = 0, 3, 6, 9, 12, 15, 18  # 3, 3, 3, 3, 3, 3, 9 wide
_CS, _RM, _BD, _QA = 27, 37, 46, 58  # 10, 9, 12, 8 wide
_VW = 66  # 9 wide
_NCOL = 75


@jit(cache=True, inline="always")
def _row3(s, n, o):
    """s[n, o:o + 3] as a 3-tuple."""
    return s[n, o], s[n, o + 1], s[n, o + 2]


@jit(cache=True, inline="always")
def _row9(s, n, o):
    """s[n, o:o + 9] as a 9-tuple."""
    return (
        s[n, o], s[n, o + 1], s[n, o + 2], s[n, o + 3], s[n, o + 4], s[n, o + 5],
        s[n, o + 6], s[n, o + 7], s[n, o + 8],
    )  # fmt: skip


@jit(cache=True, inline="always")
def _row12(s, n, o):
    """s[n, o:o + 12] as a 12-tuple."""
    return (
        s[n, o], s[n, o + 1], s[n, o + 2], s[n, o + 3], s[n, o + 4], s[n, o + 5],
        s[n, o + 6], s[n, o + 7], s[n, o + 8], s[n, o + 9], s[n, o + 10], s[n, o + 11],
    )  # fmt: skip


@jit(cache=False, inline="always")  # a call would count its arrays again
def _advance_env(b, state, command, physics, line):
    """n_substeps classical RK4 steps of environment b's coupled ODE, in place: per stage the
    ODE's right side (tests/reference.py::derivatives), combined as y + (h / 6) (k1 + 2 k2 +
    2 k3 + k4), in that order; in force mode with project_velocity a fifth stage after each
    sub-step sets vee <- J_s J_s^+ vee at the new y.

    line (N, 7): an agent with line[n, LINE_ON] > 0 moves on its exact line, its end-effector at
    line[n, 0:3] + command[b, n] t (the velocity level, _exact_agent): its kinematics is not
    integrated and its q is not written here, only its spring pulls on the payload; the
    others' rates are integrated as they would be alone (at the velocity level no agent
    depends on the payload or on another agent). Arrays are only indexed here and in the
    straight-line readers _row3/9/12, never handed to a helper with branches or loops or to
    a call: numba's pruning leaves a reference count per call on those, once per agent and
    stage here (docs/architecture.md, "Physics kernel package")."""
    q, xc, vc, vee = state[Q], state[XC], state[VC], state[VEE]
    offsets, stiffness, agent_mass = physics[OFFSETS], physics[STIFFNESS], physics[AGENT_MASS]
    axes, links, coords = physics[AXES], physics[LINKS], physics[COORDINATES]
    force_level, project_velocity = physics[FORCE_LEVEL], physics[PROJECT_VELOCITY]
    gravity, thr, md = physics[GRAVITY], physics[SINGULAR_THRESHOLD], physics[MAX_DAMPING]
    h, n_substeps = physics[SUBSTEP], physics[N_SUBSTEPS]
    stiffening = physics[CONTACT_KIND] == STIFFENING
    mass = physics[PAYLOAD_MASS][b]
    N = q.shape[1]
    limit2 = (1.1 * thr) ** 2
    c0, c1, c2 = coords[0], coords[1], coords[2]
    arm_moves = c0 >= 6 or c1 >= 6 or c2 >= 6
    body_turns = 3 <= c0 < 6 or 3 <= c1 < 6 or 3 <= c2 < 6
    s = np.empty((N, _NCOL))
    for n in range(N):  # the agents off their lines: q, its trigonometry, arm, rotation, y
        if line[n, LINE_ON] > 0.0:
            continue
        for i in range(8):
            s[n, _QA + i] = q[b, n, i]
        for i in range(5):
            s[n, _CS + 2 * i] = math.cos(q[b, n, 3 + i])
            s[n, _CS + 2 * i + 1] = math.sin(q[b, n, 3 + i])
        a1, a2, p12, p2T = _agent_geometry(n, axes, links)
        arm = _arm(a1, a2, p12, p2T, s[n, _CS + 6], s[n, _CS + 7], s[n, _CS + 8], s[n, _CS + 9])
        for i in range(12):
            s[n, _BD + i] = arm[i]
        R = _rotation(s[n, _CS], s[n, _CS + 1], s[n, _CS + 2], s[n, _CS + 3], s[n, _CS + 4],
                      s[n, _CS + 5])  # fmt: skip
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
                if have_kin and stage == 0:  # x, J_s at y, as the projection left them
                    x, J = _row3(s, n, _X), _row9(s, n, _JS)
                else:  # the kinematics at the stage state (only the chosen coordinates move)
                    for k in range(3):
                        j = c0 if k == 0 else c1 if k == 1 else c2
                        val = s[n, _SC + k]
                        s[n, _QA + j] = val
                        if j >= 3:
                            s[n, _CS + 2 * (j - 3)] = math.cos(val)
                            s[n, _CS + 2 * (j - 3) + 1] = math.sin(val)
                    if arm_moves:
                        a1, a2, p12, p2T = _agent_geometry(n, axes, links)
                        arm = _arm(a1, a2, p12, p2T, s[n, _CS + 6], s[n, _CS + 7], s[n, _CS + 8],
                                   s[n, _CS + 9])  # fmt: skip
                    else:
                        arm = _row12(s, n, _BD)
                    if body_turns:
                        R = _rotation(s[n, _CS], s[n, _CS + 1], s[n, _CS + 2], s[n, _CS + 3],
                                      s[n, _CS + 4], s[n, _CS + 5])  # fmt: skip
                    else:
                        R = _row9(s, n, _RM)
                    x, J = _outer(_row3(s, n, _QA), R, arm, s[n, _CS], s[n, _CS + 1],
                                  s[n, _CS + 2], s[n, _CS + 3], c0, c1, c2)  # fmt: skip
                # the velocity to realize: vee (projection stage, force level) or the command
                if stage == 4:
                    v0, v1, v2 = vee[b, n, 0], vee[b, n, 1], vee[b, n, 2]
                elif force_level:
                    v0, v1, v2 = s[n, _SV], s[n, _SV + 1], s[n, _SV + 2]
                else:
                    v0, v1, v2 = command[b, n, 0], command[b, n, 1], command[b, n, 2]
                if _is_near(J, limit2):  # damped: Jacobi from the agent's last V (_VW)
                    V = (_row3(s, n, _VW), _row3(s, n, _VW + 3), _row3(s, n, _VW + 6))
                    r, _, _, V = _damped_from(J, v0, v1, v2, thr, md, V)
                    for i in range(3):
                        s[n, _VW + i], s[n, _VW + 3 + i] = V[0][i], V[1][i]
                        s[n, _VW + 6 + i] = V[2][i]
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
                z0 = x[0] - (yps[0] + offsets[b, n, 0])  # the contact force (3)-(4)
                z1 = x[1] - (yps[1] + offsets[b, n, 1])
                z2 = x[2] - (yps[2] + offsets[b, n, 2])
                kf = stiffness[b, n]
                if stiffening:
                    kf = kf * (z0 * z0 + z1 * z1 + z2 * z2)
                g0, g1, g2 = kf * z0, kf * z1, kf * z2
                f0 += g0
                f1 += g1
                f2 += g2
                if force_level:  # m_i v_ee' = F_i - f_i (8)
                    m = agent_mass[n]
                    for k in range(3):
                        d = (command[b, n, k] - (g0 if k == 0 else g1 if k == 1 else g2)) / m
                        s[n, _AV + k] = d if stage == 0 else s[n, _AV + k] + w * d
                        if stage < 3:
                            s[n, _SV + k] = vee[b, n, k] + step * d
                        else:
                            vee[b, n, k] = vee[b, n, k] + sixth * s[n, _AV + k]
                for k in range(3):  # q' = J_s^+ v
                    s[n, _AC + k] = r[k] if stage == 0 else s[n, _AC + k] + w * r[k]
                    if stage < 3:
                        s[n, _SC + k] = s[n, _YC + k] + step * r[k]
                    else:  # the sub-step's result y + (h / 6) (k1 + 2 k2 + 2 k3 + k4)
                        y = s[n, _YC + k] + sixth * s[n, _AC + k]
                        s[n, _YC + k] = y
                        s[n, _SC + k] = y  # for the projection stage
                        q[b, n, coords[k]] = y
            if stage < 4:  # the payload (7): x_c' = v_c, v_c' = sum_i f_i / M_c - g e3
                yp, yps, acc = _payload_stage(
                    stage, w, step, sixth, f0, f1, f2, mass, gravity, yp, yps, acc
                )
        have_kin = project_velocity
    xc[b, 0], xc[b, 1], xc[b, 2] = yp[0], yp[1], yp[2]
    vc[b, 0], vc[b, 1], vc[b, 2] = yp[3], yp[4], yp[5]


@jit(cache=False, inline="always")  # a call would count its arrays again
def _derive_env(b, state, command, physics, derived):
    """derive_env off the angle path: per agent the end-effector (42) and the elbow, the
    velocity J_s J_s^+ v realized (v = vee in force mode, else the command), the condition
    number of J_s (the damped inverse's where sigma_min < 1.1 singular_threshold); then the
    contact."""
    q, xc, vee = state[Q], state[XC], state[VEE]
    offsets, stiffness = physics[OFFSETS], physics[STIFFNESS]
    axes, links, coords = physics[AXES], physics[LINKS], physics[COORDINATES]
    contact_kind, force_level = physics[CONTACT_KIND], physics[FORCE_LEVEL]
    singular_threshold, max_damping = physics[SINGULAR_THRESHOLD], physics[MAX_DAMPING]
    out_x, out_elbow, out_velocity = derived[OUT_X], derived[OUT_ELBOW], derived[OUT_VELOCITY]
    out_deformation, out_force = derived[OUT_DEFORMATION], derived[OUT_FORCE]
    out_condition = derived[OUT_CONDITION]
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
