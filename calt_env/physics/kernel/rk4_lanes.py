"""The RK4 agents of the angle path, GROUP at a time: their scratch rows, the block of a
group and its stages as loops without a branch, which LLVM vectorizes."""

from __future__ import annotations

import numpy as np

from calt_env.physics.kernel.angle import _angle_near, _angle_rates, _pick
from calt_env.physics.kernel.codegen import jit
from calt_env.physics.kernel.lanes import GROUP
from calt_env.physics.kernel.turn import SERIES_TURN, _sin_versine, _sin_versine_series

# The two-positions-one-angle path keeps a scratch row per agent of the environments it
# steps together (_angle_range; scratch_columns): the start (0:3) and LINE_ON as in `line`;
# from _LANE an agent's RK4 start and, once _rk4_lanes has run, its result (the RK4 itself
# runs in _rk4_lanes' block); then from _ANCHOR the end-effector at each RK4 stage of an
# agent off its line (3 per stage). Allocated per range, not kept in `work`: a wider `work`
# is streamed through the caches whole at every step, which costs more at large B than the
# allocation.
_LANE = 4
# An RK4 agent's columns from _LANE: its end-effector x0 (m) and angle column c0 at the
# start, d0 = n x c0 (n the angle's axis), the command u (m/s), all four in the order
# (pa, pb, k) of the layout, then the start coordinates (a0, b0, theta0) and its
# coordinates y (pa, pb, angle), 3 each: y is the start until _rk4_lanes leaves the RK4's
# result there.
_X0, _C0, _D0, _U, _Q0, _Y = 4, 7, 10, 13, 16, 19
_ANCHOR = 22


@jit(cache=True)
def scratch_columns(n_substeps):
    """Columns of _angle_range's scratch rows."""
    return _ANCHOR + 12 * n_substeps


@jit(cache=False, inline="always")
def _rk4_begin(own, r, qv, x0, c0, d0, u, lay):
    """Ready an agent for _rk4_lanes: the start of its RK4 from configuration qv (8-tuple),
    its end-effector x0 (m), angle column c0 and d0 = n x c0 (n the angle's axis) there, under
    the command u (m/s), into its scratch row own[r]'s columns from _LANE."""
    pa, pb, kk, j = lay
    for col, v in ((_X0, x0), (_C0, c0), (_D0, d0), (_U, u)):  # in the order pa, pb, k
        own[r, col], own[r, col + 1], own[r, col + 2] = _pick(v, pa), _pick(v, pb), _pick(v, kk)
    own[r, _Q0], own[r, _Q0 + 1], own[r, _Q0 + 2] = qv[pa], qv[pb], qv[j]
    own[r, _Y], own[r, _Y + 1], own[r, _Y + 2] = qv[pa], qv[pb], qv[j]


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


@jit(cache=False, inline="always")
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


@jit(cache=False, inline="always")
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


@jit(cache=False, inline="always")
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
