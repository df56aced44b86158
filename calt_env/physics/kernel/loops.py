"""The loops over environments, the simulation's entry points: one Python loop each,
compiled serial and threaded, and keyed on SOURCE_KEY (the package docstring's rule)."""

from __future__ import annotations

import math

from numba import prange
from numba.core.registry import CPUDispatcher

from calt_env.physics.contact import STIFFENING
from calt_env.physics.kernel.arguments import (
    CONTACT_KIND,
    OFFSETS,
    OUT_DEFORMATION,
    OUT_FORCE,
    OUT_X,
    STIFFNESS,
    VC,
    VEE,
    XC,
    Q,
)
from calt_env.physics.kernel.codegen import SOURCE_KEY, jit
from calt_env.physics.kernel.paths import (
    CHUNK,
    advance_range,
    angle_physics_range,
    derive_env,
    physics_range,
)
from calt_env.physics.kernel.payload import _contact_derived


def _make_loops(parallel: bool) -> tuple:
    """The loops over environments of advance and derive, compiled with or without numba's
    threads: over ranges of CHUNK environments (derive over single ones: it has no RK4 to
    batch)."""
    source = SOURCE_KEY

    @jit(cache=True, parallel=parallel)
    def advance_envs(state, command, physics):
        if parallel or source == 0:  # closure cells: part of numba's cache key
            pass
        B = command.shape[0]
        for c in prange((B + CHUNK - 1) // CHUNK):
            advance_range(c * CHUNK, min(B, (c + 1) * CHUNK), state, command, physics)

    @jit(cache=True, parallel=parallel)
    def derive_envs(state, command, physics, derived):
        if parallel or source == 0:
            pass
        for b in prange(command.shape[0]):
            derive_env(b, state, command, physics, derived)

    return advance_envs, derive_envs


def _make_step_loop(parallel: bool, layout_code: int, angle_only: bool) -> CPUDispatcher:
    """The loop of advance_observe over ranges of CHUNK environments, for the layout code
    `layout_code` (a closure cell, so numba types it as a literal and compiles the step for
    that layout, as the task kernel does: the groups of `_exact_lanes` vectorize only where
    the angle is a constant), with or without numba's threads; `angle_only`: whether the
    physics take the angle path (angle_physics_range) or the others (physics_range)."""
    source = SOURCE_KEY

    @jit(cache=True, parallel=parallel)
    def step_envs(state, command, physics, derived):
        if parallel or source == 0:  # closure cells: part of numba's cache key
            pass
        layout = layout_code
        B = command.shape[0]
        for c in prange((B + CHUNK - 1) // CHUNK):
            start, stop = c * CHUNK, min(B, (c + 1) * CHUNK)
            if angle_only:  # a closure constant: numba drops the other call before typing
                angle_physics_range(start, stop, state, command, physics, derived, layout)
            else:
                physics_range(start, stop, state, command, physics, derived, layout)

    return step_envs


def _make_reset_rows() -> CPUDispatcher:
    """reset_rows, keyed on SOURCE_KEY."""
    source = SOURCE_KEY

    @jit(cache=True)
    def reset_rows(rows, q_new, start, start_noise, state, physics, derived, command):
        """New episodes in environments rows (n,) int64, in place: q[rows] = q_new (n, N, 8), at
        rest; the load undeformed, r_i = x_i(0) - x_c(0) (PAPER.md Sec. 1), x_c(0) = start (3,)
        m, or where start is NaN the agents' mean end-effector; then the payload offset by
        start_noise (n, 3) m where start_noise is not empty; the derived quantities observed
        under command (B, N, 3), zero (one derive_env, its contact redone once x_c and r_i are
        known). What TransportSim.reset computed in numpy, in one pass with the same operations
        (the same result, bit for bit)."""
        if source == 0:  # a closure cell: part of numba's cache key
            pass
        q, xc, vc, vee = state[Q], state[XC], state[VC], state[VEE]
        offsets, stiffness = physics[OFFSETS], physics[STIFFNESS]
        x = derived[OUT_X]
        N = q.shape[1]
        stiffening = physics[CONTACT_KIND] == STIFFENING
        for i in range(rows.size):
            b = rows[i]
            for n in range(N):
                for k in range(8):
                    q[b, n, k] = q_new[i, n, k]
                for k in range(3):
                    vee[b, n, k] = 0.0
            for k in range(3):
                vc[b, k] = 0.0
            derive_env(b, state, command, physics, derived)  # all but the contact is final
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
            deformation, force = derived[OUT_DEFORMATION], derived[OUT_FORCE]
            _contact_derived(b, xc, offsets, stiffness, stiffening, x, deformation, force)

    return reset_rows


reset_rows = _make_reset_rows()
THREADED, SERIAL = _make_loops(True), _make_loops(False)  # (advance, derive) each
_STEP_LOOPS: dict[tuple, tuple] = {}  # (layout code, angle path): (threaded, serial) loops


def step_loops(layout: int, angle_only: bool) -> tuple:
    """(threaded, serial) loops of advance_observe for the layout code and path, made on
    first use (compiled, or loaded from numba's cache, at their first call)."""
    key = (layout, angle_only)
    if key not in _STEP_LOOPS:
        _STEP_LOOPS[key] = (_make_step_loop(True, *key), _make_step_loop(False, *key))
    return _STEP_LOOPS[key]
