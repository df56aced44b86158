"""The angle path's driver: a range of environments whose coordinates are two positions
and one angle at the velocity level, every agent in closed form where it holds and on RK4
where not, then the payload."""

from __future__ import annotations

import numpy as np

from calt_env.physics.contact import STIFFENING
from calt_env.physics.kernel.angle import _angle_observed, _layout, _layout_of
from calt_env.physics.kernel.arguments import (
    AXES,
    CONTACT_KIND,
    COORDINATES,
    FAMILY,
    GRAVITY,
    LINKS,
    MAX_DAMPING,
    N_SUBSTEPS,
    NO_CLOSED_FORM,
    OFFSETS,
    OUT_DEFORMATION,
    OUT_FORCE,
    OUT_X,
    PATH_COUNTS,
    PAYLOAD_MASS,
    RUNTIME_LAYOUT,
    SINGULAR_THRESHOLD,
    STIFFNESS,
    SUBSTEP,
    VC,
    WORK,
    XC,
    Q,
)
from calt_env.physics.kernel.codegen import jit
from calt_env.physics.kernel.kinematics import _agent_geometry, _configuration, _trig
from calt_env.physics.kernel.lanes import (
    _EC,
    _ECE,
    _EDN,
    _ENEW,
    _EOK,
    _ESE,
    _EXACT_ROWS,
    _EXB,
    GROUP,
    _derive_lanes,
    _exact_inputs,
    _exact_lanes,
    _gather,
    _lane3,
    _scatter_observed,
    _write_observed,
)
from calt_env.physics.kernel.payload import (
    LINE_ON,
    _contact_derived,
    _count_path,
    _exact_payload,
    _payload_stage,
)
from calt_env.physics.kernel.rk4_lanes import _ANCHOR, _Y, _rk4_begin, _rk4_lanes, scratch_columns
from calt_env.physics.kernel.turn import _angle_pose, _turned, _with_turn


@jit(cache=False, inline="always")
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


@jit(cache=False, inline="always")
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


@jit(cache=False)
def _angle_range(start, stop, state, command, physics, derived, write, layout):
    """advance_env for TWO_POSITIONS_ONE_ANGLE at the velocity level, for the environments
    start..stop - 1, and where `write` derive_env too, from the poses the step computed:
    each agent in closed form where `family` admits it and it holds (_exact_lanes, GROUP
    agents at a time), else on
    its own RK4 sub-steps, all such agents of the range together (_rk4_lanes); the payload
    in closed form if every agent is on its line (_exact_payload), else on RK4 against the
    agents' anchors (_payload_rk4). path_counts[b] counts each step and its agent-steps on
    RK4, as advance_env."""
    q, xc, vc = state[Q], state[XC], state[VC]
    offsets, stiffness = physics[OFFSETS], physics[STIFFNESS]
    payload_mass, gravity = physics[PAYLOAD_MASS], physics[GRAVITY]
    axes, links, coords = physics[AXES], physics[LINKS], physics[COORDINATES]
    thr, md = physics[SINGULAR_THRESHOLD], physics[MAX_DAMPING]
    h, n_substeps = physics[SUBSTEP], physics[N_SUBSTEPS]
    work, family, path_counts = physics[WORK], physics[FAMILY], physics[PATH_COUNTS]
    stiffening = physics[CONTACT_KIND] == STIFFENING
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
            _derive_lanes(block, m, layout, coords, limit2, thr, md)
            for i in range(m):
                r = queue[first + i]
                _scatter_observed(block, i, start + r // N, r % N, derived)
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
                b, xc, offsets, stiffness, stiffening, derived[OUT_X],
                derived[OUT_DEFORMATION], derived[OUT_FORCE],
            )


@jit(cache=False, inline="always")
def _angle_advance(start, stop, state, command, physics):
    """_angle_range without observing: `derived` is a stand-in of the right types (numba
    compiles one signature), never touched with write=False."""
    q, xc = state[Q], state[XC]  # (q, q, q, q, q, xc): arrays of derived's types
    _angle_range(start, stop, state, command, physics, (q, q, q, q, q, xc), False, RUNTIME_LAYOUT)


@jit(cache=False)
def _angle_derive_env(b, state, command, physics, derived):
    """derive_env for TWO_POSITIONS_ONE_ANGLE at the velocity level."""
    q, xc = state[Q], state[XC]
    offsets, stiffness = physics[OFFSETS], physics[STIFFNESS]
    axes, links, coords = physics[AXES], physics[LINKS], physics[COORDINATES]
    thr, md = physics[SINGULAR_THRESHOLD], physics[MAX_DAMPING]
    lay = _layout(coords)
    limit2 = (1.1 * thr) ** 2
    for n in range(q.shape[1]):
        geometry = _agent_geometry(n, axes, links)
        _, R, arm, x, c = _angle_pose(_configuration(q, b, n), geometry, lay[3])
        u = (command[b, n, 0], command[b, n, 1], command[b, n, 2])
        p = (q[b, n, 0], q[b, n, 1], q[b, n, 2])
        elbow, velocity, cond = _angle_observed(p, R, arm, c, u, lay, limit2, thr, md)
        _write_observed(b, n, x, elbow, velocity, cond, derived)
    stiffening = physics[CONTACT_KIND] == STIFFENING
    _contact_derived(
        b, xc, offsets, stiffness, stiffening, derived[OUT_X], derived[OUT_DEFORMATION],
        derived[OUT_FORCE],
    )  # fmt: skip
