"""The kernels' argument tuples, by position, and the codes they carry.

The kernels take their arrays and constants in tuples (numba passes a tuple flattened: one
dispatch, one call, whatever the count). Each position has a module-level name here, which
numba reads as a compile-time constant: `physics[GRAVITY]` compiles to the code of
`physics[10]`, and caches as it does. Not NamedTuples: numba pickles a NamedTuple class into
its cache index, so renaming the class would break every process with an older cache
(docs/architecture.md). `pack` builds a tuple from its entries by name.

state, advanced in place (STATE_SIZE entries):
  Q              q (B, N, 8): quadrotor position x, y, z (m), Euler angles psi, theta, phi
                 and joint angles eta1, eta2 (rad)
  XC, VC         the payload's position (B, 3) m and velocity (B, 3) m/s
  VEE            the integrated end-effector velocity (B, N, 3) m/s (force mode)
command (B, N, 3), held over a step: end-effector velocities (m/s) or forces (N).
physics, the per-episode parameters and constants (PHYSICS_SIZE entries):
  OFFSETS        r_i (B, N, 3) m, the attachment points, fixed at reset
  STIFFNESS      (B, N): k_i N/m (linear contact) or b_i N/m^3 (stiffening)
  PAYLOAD_MASS   (B,) kg;  AGENT_MASS (N,) kg (force mode)
  AXES, LINKS    (N, 2, 3): the unit joint axes a1, a2 and the links p12, p2T (m)
  COORDINATES    int64 (3,): the indices of q the partial inverse moves
  CONTACT_KIND   contact.LINEAR or contact.STIFFENING
  FORCE_LEVEL    bool: the command is a force and vee is integrated
  PROJECT_VELOCITY  bool: after each sub-step vee <- J_s J_s^+ vee
  GRAVITY        m/s^2;  SINGULAR_THRESHOLD, MAX_DAMPING: the damped inverse's
  SUBSTEP        h, s;  N_SUBSTEPS: sub-steps per control step
  WORK           (B, N, WORK_COLUMNS): the trigonometry cache (new_work)
  STRUCTURE      closed_form_family of the coordinates at the velocity level
                 (NO_CLOSED_FORM in force mode): TWO_POSITIONS_ONE_ANGLE selects the angle
                 path, whatever the propagator
  FAMILY         the closed_form_family the exact propagator uses; NO_CLOSED_FORM for RK4
                 only (force mode and the stiffening contact always take RK4)
  PATH_COUNTS    (B, 4) int64, counted up by advance: the columns EXACT, RK4, MIXED,
                 RK4_AGENTS
derived, written by derive_env (DERIVED_SIZE entries):
  OUT_X, OUT_ELBOW   (B, N, 3) m: the end-effector (42) and the elbow
  OUT_VELOCITY       (B, N, 3) m/s: J_s J_s^+ v realized, v = vee (force mode) or the command
  OUT_DEFORMATION    (B, N, 3) m: z = x - (x_c + r_i)
  OUT_FORCE          (B, N, 3) N: the contact force on the payload, f = grad P(z)
  OUT_CONDITION      (B, N): the condition number of J_s, capped at inverse.CONDITION_CAP
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

Q, XC, VC, VEE = range(4)
STATE_SIZE = 4
(
    OFFSETS,
    STIFFNESS,
    PAYLOAD_MASS,
    AGENT_MASS,
    AXES,
    LINKS,
    COORDINATES,
    CONTACT_KIND,
    FORCE_LEVEL,
    PROJECT_VELOCITY,
    GRAVITY,
    SINGULAR_THRESHOLD,
    MAX_DAMPING,
    SUBSTEP,
    N_SUBSTEPS,
    WORK,
    STRUCTURE,
    FAMILY,
    PATH_COUNTS,
) = range(19)
PHYSICS_SIZE = 19
OUT_X, OUT_ELBOW, OUT_VELOCITY, OUT_DEFORMATION, OUT_FORCE, OUT_CONDITION = range(6)
DERIVED_SIZE = 6


def pack(size: int, entries: dict[int, object]) -> tuple:
    """The argument tuple of `size` entries, entry i = entries[i] (for example
    pack(STATE_SIZE, {Q: q, XC: xc, VC: vc, VEE: vee})); ValueError unless every position
    0..size - 1 is given."""
    if sorted(entries) != list(range(size)):
        raise ValueError(f"entries: positions 0..{size - 1} expected, got {sorted(entries)}")
    return tuple(entries[i] for i in range(size))


NO_CLOSED_FORM, POSITIONS, TWO_POSITIONS_ONE_ANGLE = 0, 1, 2  # closed_form_family
# Columns of path_counts (B, 4): control steps whose agents and payload all moved in closed
# form (EXACT), all on RK4 sub-steps (RK4), some of each (MIXED: some agents on RK4, or only
# the payload); and agent-steps on RK4 sub-steps (RK4_AGENTS), the MIXED steps' included.
EXACT, RK4, MIXED, RK4_AGENTS = 0, 1, 2, 3
# `work` (B, N, WORK_COLUMNS) keeps, from one step to the next, the five angles q[3:8] an
# agent's last step ended at and their trigonometry (kinematics._trig), so that the next
# step starts without a sine or cosine of the four angles it does not move. NaN angles (a
# new array) match no configuration.
WORK_COLUMNS = 15


def new_work(n_envs: int, n_agents: int) -> np.ndarray:
    """The array `work` (B, N, WORK_COLUMNS) of physics, its trigonometry cache empty."""
    return np.full((n_envs, n_agents, WORK_COLUMNS), np.nan)


def closed_form_family(coordinates: Sequence[int]) -> int:
    """Which closed-form inverse kinematics the coordinates admit: POSITIONS (all three are
    quadrotor-position indices), TWO_POSITIONS_ONE_ANGLE (two positions and one angle: the
    third axis is a cos + b sin = c in that angle), else NO_CLOSED_FORM."""
    positions = sum(1 for c in coordinates if c < 3)
    if positions == 3:
        return POSITIONS
    if positions == 2:
        return TWO_POSITIONS_ONE_ANGLE
    return NO_CLOSED_FORM


# A layout known when the kernel is compiled: (pa, pb, kk, j) as pa + 3 pb + 9 j (layout_code),
# passed down from a closure constant of the task kernel, which numba types as a literal, so
# that each kernel is compiled for one layout and LLVM folds every _pick and _with of it away
# (docs/architecture.md). RUNTIME_LAYOUT: read from coords instead.
RUNTIME_LAYOUT = -1
