"""The kernels' argument tuples, and the codes they carry: closed-form families, the
columns of path_counts, the runtime layout, the trigonometry cache `work`.

Arguments come in tuples:
  state = (q (B, N, 8), xc (B, 3), vc (B, 3), vee (B, N, 3)), updated in place by advance;
  command (B, N, 3), held over the step (an end-effector velocity, or a force);
  physics = (offsets (B, N, 3), stiffness (B, N), payload_mass (B,), agent_mass (N,),
             axes (N, 2, 3) unit, links (N, 2, 3), coords int64 (3,), contact_kind 0 linear
             / 1 stiffening, force_level: command is a force and vee is integrated,
             project_velocity: after each sub-step vee <- J_s J_s^+ vee, gravity,
             singular_threshold, max_damping, h s, n_substeps, work (B, N,
             _CACHED): the trigonometry cache, structure: closed_form_family of
             the coordinates at the velocity level (NO_CLOSED_FORM in force mode), which
             selects the two-positions-one-angle path of _angle_range whatever the
             propagator, family: the closed_form_family the exact propagator uses,
             NO_CLOSED_FORM for RK4 only (force mode and the stiffening contact always
             take RK4),
             path_counts (B, 4) int64: the columns EXACT, RK4, MIXED, RK4_AGENTS,
             counted up by advance);
  derived = (out_x, out_elbow (B, N, 3): end-effector (42) and elbow positions;
             out_velocity: J_s J_s^+ v realized from v = vee (force_level) or command;
             out_deformation: z = x - (xc + offsets); out_force: the contact force on the
             payload, f = grad P(z); out_condition (B, N): condition number of J_s, capped
             at CONDITION_CAP), written by observe.
"""

from __future__ import annotations

import numpy as np

NO_CLOSED_FORM, POSITIONS, TWO_POSITIONS_ONE_ANGLE = 0, 1, 2  # closed_form_family
# Columns of path_counts (B, 4): control steps whose agents and payload all moved in closed
# form (EXACT), all on RK4 sub-steps (RK4), some of each (MIXED: some agents on RK4, or only
# the payload); and agent-steps on RK4 sub-steps (RK4_AGENTS), the MIXED steps' included.
EXACT, RK4, MIXED, RK4_AGENTS = 0, 1, 2, 3
# `work` (B, N, _CACHED) of physics keeps, from one step to the next, the five angles q[3:8]
# an agent's last step ended at and their trigonometry (_trig), so that the next step starts
# without a sine or cosine of the four angles it does not move. NaN angles (a new array)
# match no configuration.
_CACHED = 15


def new_work(n_envs: int, n_agents: int) -> np.ndarray:
    """The array `work` (B, N, _CACHED) of physics, its trigonometry cache empty."""
    return np.full((n_envs, n_agents, _CACHED), np.nan)


def closed_form_family(coordinates) -> int:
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
# (1.04-1.12x per step, paired, bit-identical). RUNTIME_LAYOUT: read from coords instead.
RUNTIME_LAYOUT = -1
