"""The fused numba kernel of one task step, for all B environments in one pass.

Per environment b, in this order (calt_env/task.py states the task; tests/reference.py keeps
a numpy statement of the observation, reward and termination as this kernel's oracle; steps
1-2, 3 and 4-5 each run over a range of kernel.CHUNK environments before the next):
  1. clip the normalized action to [-1, 1] and scale it to the command (m/s or N);
  2. add dt (x_i' - v_d(t)) to the velocity-error integral (rectangle rule);
  3. the physics step of calt_env/physics/kernel/ (RK4 sub-steps, then the derived
     quantities: end-effector position and velocity, deformation, contact force, condition);
  4. the clock (t += dt, steps += 1), then the observation (B, N, obs_dim) float32 at
     t + dt, saturated at +-OBS_LIMIT (a non-finite entry reads 0);
  5. the termination reason and the reward (B, N): the step cost clipped at max_step_cost,
     and at a terminating step the cost of every step the episode had left at that cap;
     its float32 copy and the episode's return (what the SB3 adapter hands out and reports).

One dispatch and one pass over memory replace a dozen numpy passes; at B = 1 the dispatch is
most of the cost, so the arguments come in a few tuples.
"""

from __future__ import annotations

import math

import numba
import numpy as np
from numba import prange

from calt_env.physics import kernel

# Every kernel is compiled by kernel.jit: numba with the error model kernel/codegen.py explains.

# Observation bound, in SI units, for every field: far beyond any state an episode survives
# (a force of 1e6 N, a speed of 1e6 m/s); observations saturate there, like a sensor's range.
OBS_LIMIT = 1e6
REFUSED = -1  # what `step` returns for an action with a NaN or an inf: nothing has changed
DEFORMATION, COLLISION, ROLL, NON_FINITE, MAX_STEPS = 1, 2, 3, 4, 5  # of task.REASONS

# Positions of the task kernel's argument tuples, as kernel/arguments.py names the physics'
# (read as compile-time constants; `step`'s docstring says what each entry holds).
SQUEEZE, OBS_LAYOUT, WEIGHTS, LIMITS, HAS_NOISE = range(5)  # task
TASK_SIZE = 5
SIM_Q, SIM_VELOCITY, SIM_FORCE, SIM_TIME, SIM_INTEGRAL = range(5)  # sim, what observe_env reads
SIM_SIZE = 5
INTEGRAL, ATTACHED, V_D_NOW, V_D_NEXT, TIME, STEPS, NOISE, DT, STEP_LIMIT = range(9)  # extra
EXTRA_SIZE = 9
OBS, REWARD, REASON, REWARD32, EPISODE_RETURN = range(5)  # out
OUT_SIZE = 5


@kernel.jit(cache=True)
def _saturate(value):
    """An observation entry: 0 where not finite, else clipped to [-OBS_LIMIT, OBS_LIMIT]."""
    if not math.isfinite(value):
        return 0.0
    return min(max(value, -OBS_LIMIT), OBS_LIMIT)


# The exponent bits of a float64: all set in an infinity or a NaN, and nowhere else.
_EXPONENT = 0x7FF0000000000000


def all_finite(arr) -> bool:
    """True when every entry of the array is finite: all_finite_c64 for a C-contiguous
    float64 array (what the step's checks pass), numpy for any other."""
    if arr.dtype == np.float64 and arr.flags.c_contiguous:
        return bool(all_finite_c64(arr))
    return bool(np.isfinite(arr).all())


@kernel.jit(cache=True)
def all_finite_c64(arr):
    """True when every entry of the C-contiguous float64 array is finite (its bits read as
    int64: for another dtype, or another layout, the answer would be wrong: the caller
    guarantees both, or calls all_finite). By the largest
    exponent field, without a branch per entry, so the loop vectorizes: about 2x the rate
    of numpy's isfinite-and-all over 196,608 entries here (an early exit per entry made
    the loop 1.4x slower than numpy), and 2-3 us less at a handful."""
    flat = arr.ravel().view(np.int64)
    largest = 0
    for i in range(flat.size):
        largest = max(largest, flat[i] & _EXPONENT)
    return largest != _EXPONENT


@kernel.jit(cache=True, inline="always")
def _rows_residue(arr, b):
    """0.0 where every entry of arr[b] (N, k) is finite, else NaN, for arr (B, N, k): the sum
    of x - x over the entries, which is 0 for a finite x and NaN for an inf or a NaN (numba
    does not compile with fast-math, so x - x is not folded to 0). Inlined, with no exit but
    the last: see _reason. Indexed, not sliced: a view of arr[b] costs a reference count
    per call."""
    residue = 0.0
    for i in range(arr.shape[1]):
        for k in range(arr.shape[2]):
            x = arr[b, i, k]
            residue += x - x
    return residue


@kernel.jit(cache=True, inline="always")
def _row_residue(arr, b):
    """_rows_residue for arr (B, k): 0.0 where every entry of arr[b] is finite, else NaN."""
    residue = 0.0
    for k in range(arr.shape[1]):
        x = arr[b, k]
        residue += x - x
    return residue


@kernel.jit(cache=True, inline="always")
def observe_env(b, row, sim, v_d, noise, task, obs):
    """Write the observations of environment b into obs[b] (N, obs_dim).

    sim = (q, velocity, force, time, integral): q (B, N, 8), end-effector velocity and
    contact force (B, N, 3), t (B,) s, velocity-error integral (B, N, 3); v_d (B, 3) m/s;
    noise[row] (N, 3) N is added to the force when task's has_noise; task as in `step`.
    """
    q, velocity, force = sim[SIM_Q], sim[SIM_VELOCITY], sim[SIM_FORCE]
    time, integral = sim[SIM_TIME], sim[SIM_INTEGRAL]
    squeeze, layout, has_noise = task[SQUEEZE], task[OBS_LAYOUT], task[HAS_NOISE]
    o_vel, o_force, o_vd, o_sq = layout[0], layout[1], layout[2], layout[3]
    o_q, o_t, o_int, o_att = layout[4], layout[5], layout[6], layout[7]
    for n in range(q.shape[1]):
        for k in range(3):
            obs[b, n, o_vel + k] = _saturate(velocity[b, n, k])
            f = force[b, n, k] + noise[row, n, k] if has_noise else force[b, n, k]
            obs[b, n, o_force + k] = _saturate(f)
            obs[b, n, o_vd + k] = _saturate(v_d[b, k])
        obs[b, n, o_sq] = _saturate(squeeze[n, 0])
        obs[b, n, o_sq + 1] = _saturate(squeeze[n, 1])
        if o_q >= 0:
            for k in range(8):
                obs[b, n, o_q + k] = _saturate(q[b, n, k])
        if o_att >= 0:
            for k in range(5):  # q[3:8]: psi, theta, phi, eta1, eta2 (task.ATTITUDE)
                obs[b, n, o_att + k] = _saturate(q[b, n, 3 + k])
        if o_t >= 0:
            obs[b, n, o_t] = _saturate(time[b])
        if o_int >= 0:
            for k in range(3):
                obs[b, n, o_int + k] = _saturate(integral[b, n, k])


@kernel.jit(cache=False, inline="always")  # reads the kernel's positions
def _reason(b, state, derived, attached, limits):
    """Termination code of environment b (0 while the episode goes on). A non-finite state
    wins over a torn payload, that over a collision, that over a roll limit.

    Every check runs and the code is chosen at the one exit. numba binds the arrays of an
    inlined function with reference counts (atomic increments and decrements) and prunes
    them only where the function has a single exit and calls no function of its own with an
    array: the early returns and the non-inlined finiteness checks this had before kept
    them in the step's loop, once per environment-step and array (docs/architecture.md,
    "Reference counts")."""
    q, xc, vc, vee = state[kernel.Q], state[kernel.XC], state[kernel.VC], state[kernel.VEE]
    deformation, force = derived[kernel.OUT_DEFORMATION], derived[kernel.OUT_FORCE]
    max_deformation, max_roll, min_separation = limits[0], limits[1], limits[2]
    residue = (
        _rows_residue(q, b)
        + _row_residue(xc, b)
        + _row_residue(vc, b)
        + _rows_residue(vee, b)
        + _rows_residue(force, b)
    )
    N = q.shape[1]
    limit2 = max_deformation * max_deformation
    torn = False
    rolled = False
    for n in range(N):
        z0, z1, z2 = deformation[b, n, 0], deformation[b, n, 1], deformation[b, n, 2]
        torn |= attached[b, n] != 0 and z0 * z0 + z1 * z1 + z2 * z2 > limit2
        rolled |= abs(q[b, n, 5]) > max_roll
    collided = False
    if min_separation > 0.0:
        sep2 = min_separation * min_separation
        for i in range(N):
            for j in range(i + 1, N):
                d0 = q[b, i, 0] - q[b, j, 0]
                d1 = q[b, i, 1] - q[b, j, 1]
                d2 = q[b, i, 2] - q[b, j, 2]
                collided |= d0 * d0 + d1 * d1 + d2 * d2 < sep2
    code = ROLL if rolled else 0
    code = COLLISION if collided else code
    code = DEFORMATION if torn else code
    return NON_FINITE if residue != 0.0 else code  # NaN: some entry is not finite


@kernel.jit(cache=True, inline="always")
def _reward_env(b, vc, velocity, force, v_d, action, squeeze, weights, code, steps_left, reward):
    """reward[b] (N,): -min(c, max_step_cost), c = w_p |x_c' - v_d|^2 + w_a |x_i' - v_d|^2
    + w_s |f_i,xy - f_i^d|^2 + w_u |a_i|^2 (-max_step_cost where c is not finite). At a
    terminating step (code > 0) every agent also pays max_step_cost for each of the
    steps_left steps the episode would still have had, this one included, plus the
    termination penalty: more than any continuation could cost, so ending early never pays."""
    w_payload, w_agent, w_squeeze, w_action = weights[0], weights[1], weights[2], weights[3]
    penalty, max_cost = weights[4], weights[5]
    e0, e1, e2 = vc[b, 0] - v_d[b, 0], vc[b, 1] - v_d[b, 1], vc[b, 2] - v_d[b, 2]
    payload_err = e0 * e0 + e1 * e1 + e2 * e2
    end = max_cost * steps_left + penalty if code > 0 else 0.0
    for n in range(velocity.shape[1]):
        agent_err, effort = 0.0, 0.0
        for k in range(3):
            d = velocity[b, n, k] - v_d[b, k]
            agent_err += d * d
            effort += action[b, n, k] * action[b, n, k]
        s0, s1 = force[b, n, 0] - squeeze[n, 0], force[b, n, 1] - squeeze[n, 1]
        cost = (
            w_payload * payload_err
            + w_agent * agent_err
            + w_squeeze * (s0 * s0 + s1 * s1)
            + w_action * effort
        )
        if not cost <= max_cost:  # also NaN
            cost = max_cost
        reward[b, n] = -cost - end


# numba's cache checks only the calling function's own file, so a kernel cached here would
# keep running the old physics after a file of physics/kernel/ changes. The physics' source
# key (every file of the package, and contact.py) is therefore a closure variable of the step
# kernel: numba keys the cache on closure variables too (the kernel package's cache rule).
_PHYSICS_SOURCE = kernel.SOURCE_KEY


# Not cached on their own: they inline or call physics/kernel/, which numba's cache of this
# file would not see change, and _make_range's functions hold a dispatcher in their closure,
# which numba pickles with a uuid that differs in every process (a cache key that never
# hits). They are compiled, and cached, as part of the step kernel that calls them, whose
# cache key holds the physics source (_PHYSICS_SOURCE).
def _make_range(physics_range):
    """The task step of the environments start..stop - 1 (the arguments as in `step`;
    layout: the literal layout code the step kernel was made for), with `physics_range`
    (kernel.physics_range, or kernel.angle_physics_range for a literal layout) for the physics of
    the range: one function, with the commands before it and everything after it inlined
    (a call passing these tuples costs more than some of the work). The physics is a call,
    compiled once per layout for this kernel and TransportSim's alike."""

    @kernel.jit(cache=False)
    def step_range(start, stop, action, scale, clipped, command, physics, state, derived,
                   extra, task, out, layout):  # fmt: skip
        for b in range(start, stop):
            _command_env(b, action, scale, clipped, command, derived, extra)
        physics_range(start, stop, state, command, physics, derived, layout)
        for b in range(start, stop):
            _after_physics(b, clipped, state, derived, extra, task, out)

    return step_range


@kernel.jit(cache=False, inline="always")
def _command_env(b, action, scale, clipped, command, derived, extra):
    """Steps 1 and 2 of environment b: the clipped action, its command, the error integral."""
    integral, v_d_now, dt = extra[INTEGRAL], extra[V_D_NOW], extra[DT]
    velocity = derived[kernel.OUT_VELOCITY]
    for n in range(action.shape[1]):
        for k in range(3):
            a = min(max(action[b, n, k], -1.0), 1.0)
            clipped[b, n, k] = a
            command[b, n, k] = a * scale
            integral[b, n, k] += dt * (velocity[b, n, k] - v_d_now[b, k])


@kernel.jit(cache=False, inline="always")
def _after_physics(b, clipped, state, derived, extra, task, out):
    """Steps 4 and 5 of environment b: the clock, observation, termination and reward, and
    the reward's float32 copy and the episode's return."""
    integral, attached, v_d_next = extra[INTEGRAL], extra[ATTACHED], extra[V_D_NEXT]
    time, steps, noise = extra[TIME], extra[STEPS], extra[NOISE]
    dt, max_steps = extra[DT], extra[STEP_LIMIT]
    obs, reward, reason = out[OBS], out[REWARD], out[REASON]
    reward32, episode_return = out[REWARD32], out[EPISODE_RETURN]
    velocity, force = derived[kernel.OUT_VELOCITY], derived[kernel.OUT_FORCE]
    time[b] += dt
    steps[b] += 1
    sim = (state[kernel.Q], velocity, force, time, integral)  # SIM_Q, ... SIM_INTEGRAL
    observe_env(b, b, sim, v_d_next, noise, task, obs)
    code = _reason(b, state, derived, attached, task[LIMITS])
    reason[b] = MAX_STEPS if code == 0 and steps[b] >= max_steps else code
    steps_left = max(max_steps - steps[b] + 1, 1)
    _reward_env(
        b, state[kernel.VC], velocity, force, v_d_next, clipped, task[SQUEEZE], task[WEIGHTS],
        code, steps_left, reward,
    )  # fmt: skip
    N = reward.shape[1]
    first = steps[b] == 1  # the episode's first step: its return starts here
    for n in range(N):
        r32 = np.float32(reward[b, n])
        reward32[b * N + n] = r32
        episode_return[b, n] = (0.0 if first else episode_return[b, n]) + np.float64(r32)


def _make_step(parallel: bool, layout_code: int):
    """The step kernel for coordinates of the layout code `layout_code` (kernel.layout_code),
    compiled with or without threads over environments. The code is a closure cell: numba
    types it as a literal, so the kernel is compiled for that layout, and keys its cache on
    it."""
    physics_source = _PHYSICS_SOURCE
    angle_only = layout_code != kernel.RUNTIME_LAYOUT

    @kernel.jit(cache=True, parallel=parallel)
    def step_envs(action, scale, clipped, command, physics, state, derived, extra, task, out):
        if parallel or physics_source == 0:  # closure cells: part of numba's cache key
            pass
        if not all_finite_c64(action):  # before anything is written: the caller raises
            return REFUSED
        layout = layout_code
        B = action.shape[0]
        for c in prange((B + kernel.CHUNK - 1) // kernel.CHUNK):
            start, stop = c * kernel.CHUNK, min(B, (c + 1) * kernel.CHUNK)
            if angle_only:  # a closure constant: numba drops the other call before typing
                _step_angle_range(
                    start, stop, action, scale, clipped, command, physics, state, derived,
                    extra, task, out, layout,
                )  # fmt: skip
            else:
                _step_range(
                    start, stop, action, scale, clipped, command, physics, state, derived,
                    extra, task, out, layout,
                )  # fmt: skip
        reason, ended = out[REASON], 0
        for b in range(B):  # the caller's test for autoresets, without a numpy call
            if reason[b] != 0:
                ended += 1
        return ended

    return step_envs


_step_range = _make_range(kernel.physics_range)
_step_angle_range = _make_range(kernel.angle_physics_range)
_KERNELS: dict[int, tuple] = {}


def kernels(layout_code: int) -> tuple:
    """(threaded, serial) step kernels for the layout code (kernel.layout_code), made on
    first use of the code (compiled, or loaded from numba's cache, at their first call)."""
    if layout_code not in _KERNELS:
        _KERNELS[layout_code] = (_make_step(True, layout_code), _make_step(False, layout_code))
    return _KERNELS[layout_code]


def compiled_step(layout_code: int, args: tuple):
    """The serial step kernel's compiled code for the numba types of `args` (the arguments
    of `step` but layout_code), to be called with arguments of exactly these types; None
    where a step of this shape runs threaded (kernel.use_threads of the action's B and N:
    `step` launches the threaded build, which only numba's dispatch reaches), where the
    serial kernel is not compiled for these types, or where numba does not expose it. Such
    a call skips numba's dispatch, which types and looks up every argument at each call:
    inside PPO that was some 12 % of a step of 16 x 2 agents (56.6 -> 49.8 us, paired). A
    caller that hands it arguments of other types reads memory wrongly: TransportBatch
    calls it only with its own arrays, which never change type (calt_env/kept.py)."""
    if kernel.use_threads(*args[0].shape[:2]):
        return None
    serial = kernels(layout_code)[1]
    try:
        return serial.overloads[tuple(numba.typeof(a) for a in args)].entry_point
    except (KeyError, AttributeError, ValueError):
        return None


def step(
    action, scale, clipped, command, physics, state, derived, extra, task, out, layout_code
) -> int:
    """One task step of every environment, in place; returns how many environments' episodes
    ended (reason != 0), or REFUSED, having changed nothing, where an entry of the action is
    not finite (the caller raises; a caller that draws or changes anything before this call
    checks first, with all_finite_c64).

    action (B, N, 3) float64 C-contiguous, normalized; scale: physical units per unit of
    action; clipped, command (B, N, 3): outputs, the clipped action and the command it
    scales to;
    physics, state, derived: the tuples of calt_env.physics.kernel (kernel/arguments.py);
    extra, at the positions INTEGRAL ... STEP_LIMIT = (integral (B, N, 3), attached (B, N)
             uint8 (numba 0.68 mis-writes bool arrays in a tuple inside a parallel loop, so
             no bool array enters this kernel), v_d(t) (B, 3), v_d(t + dt) (B, 3), time (B,)
             s and steps (B,) int64, both advanced here, force noise (B, N, 3), dt s,
             max_steps);
    task, at SQUEEZE ... HAS_NOISE = (squeeze setpoints (N, 2) N, layout (8,) int64: offsets
            of velocity, force, v_d, squeeze, configuration, time, integral, attitude (-1
            when absent), weights (6,): payload, agent, squeeze, action, termination penalty,
            max_step_cost, limits (3,): max_deformation m, max_roll rad, min_separation m,
            has_noise);
    out, at OBS ... EPISODE_RETURN = (obs (B, N, obs_dim) float32, reward (B, N), reason
           (B,) int64: MAX_STEPS when the episode reached max_steps without terminating, the
           reward rounded to float32 (B * N,) environment-major, and the episode's return
           (B, N): the sum of those float32 rewards since its first step, which sets it);
    layout_code = kernel.layout_code(the physics' coordinates and level): which kernel runs
    (one compiled for another layout would move the wrong coordinates; ValueError where the
    physics do not take the angle path a literal code is for, or take it under
    RUNTIME_LAYOUT, whose kernels step only the other paths).
    """
    kernel.check_layout(layout_code, physics, runtime_angle=False)
    args = (action, scale, clipped, command, physics, state, derived, extra, task, out)
    return kernel.run(kernels(layout_code), action.shape, *args)


@kernel.jit(cache=True)
def observe(rows, sim, v_d, noise, task, obs):
    """The observations of environments rows (n,) int64 into obs[rows], noise (n, N, 3)."""
    for i in range(rows.size):
        observe_env(rows[i], i, sim, v_d, noise, task, obs)
