"""Fused numba kernels of the simulation's step: `TransportSim.step` (`advance_observe`),
`TransportSim.reset` (`reset_rows`) and the physics of the fused task step
(calt_env/task_kernel.py calls `physics_range` / `angle_physics_range` per range of CHUNK
environments).

`advance` integrates the coupled ODE (tests/reference.py::derivatives states it in numpy)
with `n_substeps` classical RK4 steps (and, in force mode with angular coordinates, the
projection vee <- J_s J_s^+ vee after each sub-step, so the velocity state never outruns a
singular arm), in place; `derive` computes what TransportSim exposes besides the state
(end-effector and elbow positions, realized velocity, deformation, contact force, condition
number). Both follow the numpy code of `manipulator.kinematics` /
`manipulator.partial_inverse` / `contact` operation by operation where it matters, so
results agree with it to round-off (~1e-15 relative per evaluation).

Differences in method, none of which changes a result beyond round-off:
  * Coordinates of two positions and one angle at the velocity level (the paper's (x, y,
    roll)) take their own path, `angle_path._angle_range`: J_s = [e_pa, e_pb, c] has
    closed-form eigenvalues of J_s^T J_s, damped rates and condition number, each agent
    moves alone (in closed form, or on its own RK4 with the end-effector turned about the
    angle's axis per stage, the RK4 agents of a range of environments stage by stage
    together) and the payload takes RK4 against the agents' stage anchors
    (docs/physics.md). What follows describes the general path, which serves the rest.
  * J_t is never formed: only the 3 columns of J_s = J_t[:, coordinates] are computed. The
    rates are nonzero only in those coordinates, so the other 5 entries of q stay constant
    over a control step: their trigonometry, the body-frame arm (if neither joint angle is
    chosen) and the body rotation (if no Euler angle is chosen) are computed once per call.
  * The damped branch uses a one-sided (Hestenes) Jacobi SVD of J_s (inverse.py).
  * `derive` decides between the exact and the damped inverse with the closed-form Gram
    eigenvalues of `_gram_eigenvalues`, exactly as `partial_inverse` does (the decision also
    selects how the condition number is computed). `advance` needs only the decision, and
    takes it with Sylvester's test of J_s^T J_s - (1.1 threshold)^2 I for positive
    definiteness (no trigonometry). The two tests can only disagree within round-off of
    sigma_min = 1.1 threshold, where both branches give the exact inverse (the damping is
    zero for sigma >= threshold), so the rates agree there to round-off as well.

The hot path works on scalars and tuples only (no array views), so that no reference
counting happens per agent and per stage. Inputs must be float64 (coordinates int64); pass
C-contiguous arrays to avoid a second compilation. arguments.py lists the argument tuples.

Modules, each importing only those above it:
  codegen      jit, fma, SOURCE_KEY
  arguments    the argument tuples and their codes
  kinematics   one agent's arm, rotation, J_s columns and end-effector
  inverse      the damped inverse of one J_s (Gram eigenvalues, Cramer, Jacobi SVD)
  angle        two positions and one angle: layouts, closed-form rates, condition number
  turn         the angle path's poses, closed-form turn and its series
  payload      the payload: closed form, RK4 stage, contact, path counts
  lanes        closed-form agents of the angle path, GROUP at a time (SIMD)
  rk4_lanes    RK4 agents of the angle path, GROUP at a time (SIMD)
  angle_path   the angle path's driver over a range of environments
  general      the other paths: exact agents of three positions, classical RK4, derive
  paths        one environment's and one range's step, by path
  loops        the loops over environments (serial and threaded): the entry points
  __init__     threading policy and the Python entry points below

Call chain, from the entry points down (a function calls those indented under it):
  advance_observe -> loops.step_envs (per layout code and path) -> paths.angle_physics_range
    or paths.physics_range, which task_kernel.step's ranges call as well
  advance -> loops.advance_envs -> paths.advance_range
  derive -> loops.derive_envs -> paths.derive_env; loops.reset_rows -> paths.derive_env
    paths.angle_physics_range (a literal layout code) -> angle_path._angle_range
      lanes._exact_lanes -> turn._exact_turn, turn._exact_end, angle._observed_at
      rk4_lanes._rk4_lanes -> _lane_turns, _lane_stage -> angle._angle_rates
      lanes._derive_lanes -> turn._pose_from, angle._angle_observed
      payload._exact_payload, or angle_path._payload_rk4 -> payload._payload_stage
    paths.physics_range -> paths.advance_env, paths.derive_env
    paths.advance_range -> paths.advance_env, or angle_path._angle_advance -> _angle_range
      paths.advance_env -> general._exact_agent, payload._exact_payload,
                           general._advance_env -> payload._payload_stage
      paths.derive_env -> general._derive_env, or angle_path._angle_derive_env
  and at the leaves: kinematics (_arm, _rotation, _outer), inverse (_is_near, _solve3,
  _damped_from, _gram_low_top), codegen.fma.

The cache rule. numba's on-disk cache checks only the source file of the function it
loads (numba issue 1833): a function cached in one file that calls, inlines or reads a
constant of another file keeps loading its old machine code after that other file
changes, even through an unchanged cached function between them. So here a function
compiled with cache=True either reaches nothing outside its own module (but numba, math
and numpy), or is made by a factory that closes over codegen.SOURCE_KEY, the hash of every
file of this package and of contact.py (whose contact-kind codes the kernels read), which
numba's cache key includes: the loops and reset_rows of loops.py, and task_kernel's step
(its _PHYSICS_SOURCE is this key). Every other function that reaches another module is
compiled with cache=False: it is compiled into the cached entry points that call it, once
per process that compiles one (none where they all load from the cache).
tests/test_kernel_cache.py checks the rule on every jitted function, and edits a callee in
a copy of the package to see the entry points follow. A change to `jit`'s options reaches
the cached leaves only with the cache cleared (numba's key holds no compiler options).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from calt_env.physics import threads
from calt_env.physics.kernel.angle import _angle_rates, _layout, _layout_of, layout_code
from calt_env.physics.kernel.arguments import (
    AGENT_MASS,
    AXES,
    CONTACT_KIND,
    COORDINATES,
    DERIVED_SIZE,
    EXACT,
    FAMILY,
    FORCE_LEVEL,
    GRAVITY,
    LINKS,
    MAX_DAMPING,
    MIXED,
    N_SUBSTEPS,
    NO_CLOSED_FORM,
    OFFSETS,
    OUT_CONDITION,
    OUT_DEFORMATION,
    OUT_ELBOW,
    OUT_FORCE,
    OUT_VELOCITY,
    OUT_X,
    PATH_COUNTS,
    PAYLOAD_MASS,
    PHYSICS_SIZE,
    POSITIONS,
    PROJECT_VELOCITY,
    RK4,
    RK4_AGENTS,
    RUNTIME_LAYOUT,
    SINGULAR_THRESHOLD,
    STATE_SIZE,
    STIFFNESS,
    STRUCTURE,
    SUBSTEP,
    TWO_POSITIONS_ONE_ANGLE,
    VC,
    VEE,
    WORK,
    WORK_COLUMNS,
    XC,
    Q,
    closed_form_family,
    new_work,
    pack,
)
from calt_env.physics.kernel.codegen import SOURCE_KEY, fma, jit
from calt_env.physics.kernel.loops import SERIAL, THREADED, reset_rows, step_loops
from calt_env.physics.kernel.paths import CHUNK, angle_physics_range, physics_range
from calt_env.physics.kernel.turn import SERIES_TURN, _sin_versine, _turn_angle

__all__ = [  # the kernel's API; _angle_rates, _layout, _layout_of, _sin_versine and
    # _turn_angle are here for the tests, which compile them into kernels of their own
    "AGENT_MASS",
    "AXES",
    "CHUNK",
    "CONTACT_KIND",
    "COORDINATES",
    "DERIVED_SIZE",
    "EXACT",
    "FAMILY",
    "FORCE_LEVEL",
    "GRAVITY",
    "LINKS",
    "MAX_DAMPING",
    "MIXED",
    "NO_CLOSED_FORM",
    "N_SUBSTEPS",
    "OFFSETS",
    "OUT_CONDITION",
    "OUT_DEFORMATION",
    "OUT_ELBOW",
    "OUT_FORCE",
    "OUT_VELOCITY",
    "OUT_X",
    "PARALLEL_MIN_AGENTS",
    "PATH_COUNTS",
    "PAYLOAD_MASS",
    "PHYSICS_SIZE",
    "POSITIONS",
    "PROJECT_VELOCITY",
    "Q",
    "RK4",
    "RK4_AGENTS",
    "RUNTIME_LAYOUT",
    "SERIES_TURN",
    "SHARED_FROM",
    "SHARE_RANGES",
    "SINGULAR_THRESHOLD",
    "SOURCE_KEY",
    "STATE_SIZE",
    "STIFFNESS",
    "STRUCTURE",
    "SUBSTEP",
    "TWO_POSITIONS_ONE_ANGLE",
    "VC",
    "VEE",
    "WORK",
    "WORK_COLUMNS",
    "XC",
    "_angle_rates",
    "_layout",
    "_layout_of",
    "_sin_versine",
    "_turn_angle",
    "advance",
    "advance_observe",
    "angle_physics_range",
    "check_layout",
    "closed_form_family",
    "derive",
    "fma",
    "jit",
    "layout_code",
    "new_work",
    "pack",
    "physics_range",
    "range_chunk",
    "reset_rows",
    "run",
    "use_threads",
]

# Threads over environments pay from this many agents per call on: below it a launch (waking
# workqueue's workers; tbb's are awake and the caller works too) costs more than the second
# core gains (docs/architecture.md, "Physics kernel package", has the measurements).
PARALLEL_MIN_AGENTS = 512 if threads.LAYER == "tbb" else 2048


# A threaded loop over ranges of CHUNK environments is cut into pieces of SHARE_RANGES
# ranges from SHARED_FROM agents per call on (threads.call's chunk), which tbb balances
# between the threads (workqueue: equal shares still), so that a step does not wait on the
# slower of two cores (one busy with another process, or the VM's cores at uneven speeds);
# below that it is split into one share per thread up front. The threshold counts agents: a
# range's work grows with N.
SHARE_RANGES = 8
SHARED_FROM = 8192 * 4


def range_chunk(n_envs: int, n_agents: int) -> int:
    """threads.call's chunk for a loop over the ranges of n_envs environments of n_agents."""
    return SHARE_RANGES if n_envs * n_agents >= SHARED_FROM else 0


def use_threads(n_envs: int, n_agents: int) -> bool:
    """Whether a kernel call over n_envs environments of n_agents agents launches threads
    (never for one range of CHUNK environments: the loops run over ranges)."""
    return n_envs * n_agents >= PARALLEL_MIN_AGENTS and n_envs > CHUNK


def check_layout(layout: int, physics: tuple, runtime_angle: bool = True) -> None:
    """ValueError unless `layout` is RUNTIME_LAYOUT or a code for physics that take the angle
    path (the only physics its kernels step); with runtime_angle=False also where it is
    RUNTIME_LAYOUT for physics that take it (the task kernels of RUNTIME_LAYOUT step only
    the other paths)."""
    angle = physics[STRUCTURE] == TWO_POSITIONS_ONE_ANGLE
    if layout != RUNTIME_LAYOUT and not angle:
        raise ValueError(
            f"layout: code {layout} is for coordinates with two positions and one angle at "
            "the velocity level; these physics take another path (use RUNTIME_LAYOUT, or "
            "kernel.layout_code of their coordinates and level)"
        )
    if layout == RUNTIME_LAYOUT and angle and not runtime_angle:
        raise ValueError(
            "layout: RUNTIME_LAYOUT, but these physics take the angle path: give "
            "kernel.layout_code of their coordinates and level"
        )


def run(loops: tuple, shape: tuple[int, ...], *args: Any, over_ranges: bool = True) -> Any:
    """One of the (threaded, serial) loops over the environments of command shape (B, N,
    ...): threaded where use_threads (below its threshold a launch costs more than it
    gains), one threaded caller at a time (calt_env.physics.threads), a loop over ranges
    cut into pieces of range_chunk (over_ranges=False: a loop over single environments, a
    share per thread up front). The fused task step (task_kernel.step) runs through it too.
    Returns what the loop returns."""
    B, N = shape[:2]
    if use_threads(B, N):
        chunk = range_chunk(B, N) if over_ranges else 0
        return threads.call(loops[0], loops[1], *args, chunk=chunk)
    return loops[1](*args)


def advance(state: tuple, command: np.ndarray, physics: tuple) -> None:
    """In place: one control step (n_substeps sub-steps of h s) of the coupled ODE for every
    environment, under command (B, N, 3) m/s or N held over it; the tuples as in
    arguments.py."""
    run((THREADED[0], SERIAL[0]), command.shape, state, command, physics)


def derive(state: tuple, command: np.ndarray, physics: tuple, derived: tuple) -> None:
    """The derived quantities (arguments.py) of every environment from its state, into
    `derived`, as TransportSim.step leaves them."""
    run((THREADED[1], SERIAL[1]), command.shape, state, command, physics, derived,
        over_ranges=False)  # fmt: skip


def advance_observe(
    state: tuple,
    command: np.ndarray,
    physics: tuple,
    derived: tuple,
    layout: int = RUNTIME_LAYOUT,
) -> None:
    """advance then derive per environment, in one call (one dispatch, one pass over
    memory): TransportSim.step. layout: layout_code of the physics' coordinates and level,
    for the step compiled for it (RUNTIME_LAYOUT reads them from physics, slower where they
    take the angle path; a code of other coordinates would move the wrong ones, and a code
    for physics off the angle path is refused: ValueError, check_layout)."""
    check_layout(layout, physics)
    loops = step_loops(layout, physics[STRUCTURE] == TWO_POSITIONS_ONE_ANGLE)  # the path
    run(loops, command.shape, state, command, physics, derived)
