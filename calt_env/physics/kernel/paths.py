"""One environment's and one range's step, by path: the functions every loop over
environments and the fused task step call."""

from __future__ import annotations

import numpy as np

from calt_env.physics.kernel.angle_path import _angle_advance, _angle_derive_env, _angle_range
from calt_env.physics.kernel.arguments import (
    AXES,
    COORDINATES,
    FAMILY,
    GRAVITY,
    LINKS,
    N_SUBSTEPS,
    NO_CLOSED_FORM,
    OFFSETS,
    PATH_COUNTS,
    PAYLOAD_MASS,
    SINGULAR_THRESHOLD,
    STIFFNESS,
    STRUCTURE,
    SUBSTEP,
    TWO_POSITIONS_ONE_ANGLE,
    VC,
    XC,
    Q,
)
from calt_env.physics.kernel.codegen import jit
from calt_env.physics.kernel.general import _advance_env, _derive_env, _exact_agent
from calt_env.physics.kernel.payload import LINE_NEW, LINE_ON, _count_path, _exact_payload

# Environments per call of the range functions below (and of the task kernel's): a call
# passes its argument tuples (a few hundred machine words) once per range, not once per
# environment, and the RK4 agents of a range run stage by stage together (_rk4_lanes).
CHUNK = 64


@jit(cache=False)
def advance_env(b, state, command, physics):
    """One control step of h n_substeps seconds of environment b's coupled ODE, in place.

    Where `family` admits a closed form, each agent takes it where it holds (_exact_agent);
    if every agent does, so does the payload (_exact_payload): an EXACT step. Otherwise the
    agents without it take n_substeps RK4 steps and the payload RK4 with the others'
    end-effectors on their exact lines (MIXED; also where every agent holds but the payload's
    closed form does not: no spring left, or an overflow), or everything takes RK4 (RK4), as
    without `family`. path_counts[b] counts the step and its agent-steps on RK4.

    Not for physics whose STRUCTURE is TWO_POSITIONS_ONE_ANGLE: those take
    `_angle_range`, which every caller here dispatches to first (so that this function,
    compiled into the kernels of every other path, holds no copy of it)."""
    q, xc, vc = state[Q], state[XC], state[VC]
    offsets, stiffness, payload_mass = physics[OFFSETS], physics[STIFFNESS], physics[PAYLOAD_MASS]
    axes, links, coords = physics[AXES], physics[LINKS], physics[COORDINATES]
    gravity, thr = physics[GRAVITY], physics[SINGULAR_THRESHOLD]
    h, n_substeps = physics[SUBSTEP], physics[N_SUBSTEPS]
    family, path_counts = physics[FAMILY], physics[PATH_COUNTS]
    N = q.shape[1]
    line = np.zeros((N, 7))  # columns: see LINE_ON, LINE_NEW
    on_line = 0
    dt = h * n_substeps
    if family != NO_CLOSED_FORM:
        limit2 = (1.1 * thr) ** 2
        for n in range(N):
            if _exact_agent(b, n, q, command, axes, links, coords, limit2, dt, line):
                line[n, LINE_ON] = 1.0
                on_line += 1
    exact = on_line == N and _exact_payload(
        b, xc, vc, command, line, 0, offsets, stiffness, payload_mass, gravity, dt
    )
    _count_path(path_counts, b, N, on_line, exact)
    if not exact:
        _advance_env(b, state, command, physics, line)
    for n in range(N):  # the agents on their lines: their closed-form coordinates
        if line[n, LINE_ON] > 0.0:
            for m in range(3):
                q[b, n, coords[m]] = line[n, LINE_NEW + m]


@jit(cache=False)
def derive_env(b, state, command, physics, derived):
    """The derived quantities of environment b from its state, into `derived`."""
    if physics[STRUCTURE] == TWO_POSITIONS_ONE_ANGLE:
        _angle_derive_env(b, state, command, physics, derived)
    else:
        _derive_env(b, state, command, physics, derived)


@jit(cache=False)
def advance_range(start, stop, state, command, physics):
    """advance_env for the environments start..stop - 1."""
    if physics[STRUCTURE] == TWO_POSITIONS_ONE_ANGLE:
        _angle_advance(start, stop, state, command, physics)
        return
    for b in range(start, stop):
        advance_env(b, state, command, physics)


@jit(cache=False)
def physics_range(start, stop, state, command, physics, derived, layout):
    """advance_env then derive_env for the environments start..stop - 1: the simulation's
    step for physics off the angle path (STRUCTURE is not TWO_POSITIONS_ONE_ANGLE: force
    mode, other coordinates; `layout`, RUNTIME_LAYOUT there, is not read). The kernels of
    those physics call it, and hold no copy of the angle path, which would triple their
    compile time."""
    for b in range(start, stop):
        advance_env(b, state, command, physics)
        derive_env(b, state, command, physics, derived)


@jit(cache=False)
def angle_physics_range(start, stop, state, command, physics, derived, layout):
    """physics_range for physics whose structure is TWO_POSITIONS_ONE_ANGLE: the angle path,
    for a literal layout code (layout_code; RUNTIME_LAYOUT reads the layout from physics,
    as kernel.advance_observe may be asked to). numba compiles it once per code, and
    TransportSim's step loop and the fused task step of that code both call it.
    Without the other paths (advance_env, derive_env) in it, and compiled once for both
    rather than inlined into each: numba's inliner copies a callee's IR at every call site,
    which made a first task step compile four times as long."""
    _angle_range(start, stop, state, command, physics, derived, True, layout)
