"""The closed-form agents of the angle path, GROUP at a time: a block with one entry per
agent in each row, and loops over it without a branch, which LLVM vectorizes."""

from __future__ import annotations

import math

from calt_env.physics.kernel.angle import _angle_observed, _layout_of, _observed_at, _with
from calt_env.physics.kernel.arguments import OUT_CONDITION, OUT_ELBOW, OUT_VELOCITY, OUT_X
from calt_env.physics.kernel.codegen import jit
from calt_env.physics.kernel.kinematics import _agent_geometry
from calt_env.physics.kernel.turn import _exact_end, _exact_turn, _pose_from

# Agents per group of _exact_lanes and of _rk4_lanes. A group's block (rows x GROUP) stays
# in L1 through its loops (16 kB and 7 kB); a group of every agent of a range (256 at N = 4)
# would not.
GROUP = 32
# Rows of an exact group's block (_exact_lanes), one entry per agent in each (row-major,
# flat, so that every row's offset is a constant, as in rk4_lanes' block): the inputs q (8), its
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


@jit(cache=False, inline="always")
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


@jit(cache=False, inline="always")
def _write_observed(b, n, x, elbow, velocity, condition, derived):
    """derived's OUT_X, OUT_ELBOW, OUT_VELOCITY [b, n] = x, elbow, velocity (3-tuples) and
    OUT_CONDITION [b, n] = condition."""
    out_x, out_elbow = derived[OUT_X], derived[OUT_ELBOW]
    out_velocity, out_condition = derived[OUT_VELOCITY], derived[OUT_CONDITION]
    for k in range(3):
        out_x[b, n, k] = x[k]
        out_elbow[b, n, k] = elbow[k]
        out_velocity[b, n, k] = velocity[k]
    out_condition[b, n] = condition


@jit(cache=False, inline="always")
def _scatter_observed(block, i, b, n, derived):
    """What derive_env writes of entry i of a group's block (_EXE, _EELBOW, _EVEL, _ECOND) into
    derived[b, n]."""
    _write_observed(
        b, n, _lane3(block, _EXE, i), _lane3(block, _EELBOW, i), _lane3(block, _EVEL, i),
        block[_ECOND * GROUP + i], derived,
    )  # fmt: skip


@jit(cache=False)
def _derive_lanes(block, m, layout, coords, limit2, thr, md):
    """What derive_env writes of the m agents of a group's block at their configurations (q and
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


@jit(cache=False)
def _exact_lanes(block, m, layout, coords, limit2, thr, md, dt, closed):
    """The closed-form step (`_exact_turn`, `_exact_end`) of the m agents of an exact group's
    block, and where it holds what derive_env writes of them at the end (`_observed_at`; not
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
    numba's inliner took most of the compile."""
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
