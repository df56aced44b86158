"""Slow, independent oracles for the tests: one agent at a time, scipy rotations, finite
differences. Never imported by the package."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from scipy.spatial.transform import Rotation

from calt_env.physics.contact import ContactModel
from calt_env.physics.dynamics import DynamicsParams
from calt_env.physics.manipulator import ArmGeometry, Kinematics, kinematics, partial_inverse


def body_rotation(angles: np.ndarray) -> np.ndarray:
    """R = Rz(psi) Ry(theta) Rx(phi) from scipy's intrinsic ZYX Euler angles."""
    return Rotation.from_euler("ZYX", angles).as_matrix()


def joint_rotation(axis: np.ndarray, angle: float) -> np.ndarray:
    axis = np.asarray(axis, dtype=float)
    return Rotation.from_rotvec(axis / np.linalg.norm(axis) * angle).as_matrix()


def end_effector(q: np.ndarray, axes: np.ndarray, links: np.ndarray) -> np.ndarray:
    """x = p + R(Phi) [R01 p12 + R01 R12 p2T] for one agent, eqs (41)-(42)."""
    R01 = joint_rotation(axes[0], q[6])
    R12 = joint_rotation(axes[1], q[7])
    x_b = R01 @ links[0] + R01 @ R12 @ links[1]
    return q[0:3] + body_rotation(q[3:6]) @ x_b


def fd_jacobian(q: np.ndarray, axes: np.ndarray, links: np.ndarray, eps: float = 1e-6):
    """Central-difference d x / d q (3, 8)."""
    J = np.zeros((3, 8))
    for k in range(8):
        dq = np.zeros(8)
        dq[k] = eps
        J[:, k] = (end_effector(q + dq, axes, links) - end_effector(q - dq, axes, links)) / (
            2 * eps
        )
    return J


def closed_loop_rhs(config, offsets, command_fn):
    """Right side of the coupled ODE for solve_ivp, with q' from the finite-difference J_s.

    y = (q (N*8), x_c (3), v_c (3), v_ee (N*3)); command_fn(t, y, forces) -> (N, 3).
    """
    N = config.n_agents
    axes = np.asarray(config.joint_axes)
    links = np.asarray(config.link_vectors)
    k = np.asarray(config.stiffness)
    M, g = config.payload_mass, config.gravity
    cols = list(config.coordinates)
    force_level = config.action_mode == "force"
    m_agent = np.asarray(config.agent_mass)

    def rhs(t, y):
        q = y[: 8 * N].reshape(N, 8)
        x_c, v_c = y[8 * N : 8 * N + 3], y[8 * N + 3 : 8 * N + 6]
        v_ee = y[8 * N + 6 :].reshape(N, 3)
        x = np.array([end_effector(q[i], axes[i], links[i]) for i in range(N)])
        f = k[:, None] * (x - x_c - offsets)
        u = command_fn(t, y, f)
        velocity = v_ee if force_level else u
        dq = np.zeros((N, 8))
        for i in range(N):
            J_s = fd_jacobian(q[i], axes[i], links[i])[:, cols]
            dq[i, cols] = np.linalg.solve(J_s, velocity[i])
        a_c = f.sum(axis=0) / M - np.array([0.0, 0.0, g])
        a_ee = (u - f) / m_agent[:, None] if force_level else np.zeros((N, 3))
        return np.concatenate([dq.ravel(), v_c, a_c, a_ee.ravel()])

    return rhs


# --- the coupled ODE in numpy: the oracle of the fused kernel (calt_env/physics/kernel/) -
State = tuple[np.ndarray, ...]


def rk4_step(deriv: Callable[[State], State], state: State, h: float) -> State:
    """One classical Runge-Kutta step of y' = deriv(y) over h seconds, y a tuple of arrays."""
    k1 = deriv(state)
    k2 = deriv(tuple(y + 0.5 * h * d for y, d in zip(state, k1)))
    k3 = deriv(tuple(y + 0.5 * h * d for y, d in zip(state, k2)))
    k4 = deriv(tuple(y + h * d for y, d in zip(state, k3)))
    return tuple(
        y + (h / 6.0) * (a + 2.0 * b + 2.0 * c + d) for y, a, b, c, d in zip(state, k1, k2, k3, k4)
    )


def contact_state(
    q: np.ndarray,
    x_c: np.ndarray,
    offsets: np.ndarray,
    stiffness: np.ndarray,
    arm: ArmGeometry,
    contact: ContactModel,
) -> tuple[Kinematics, np.ndarray, np.ndarray]:
    """Kinematics, deformation z = x - (x_c + r) (3) and contact force f = grad P(z) (4).

    q (B, N, 8), x_c (B, 3), offsets r_i (B, N, 3), stiffness (B, N). z and f are (B, N, 3).
    """
    kin = kinematics(q, arm)
    z = kin.x - (x_c[:, None, :] + offsets)  # a_i = x_c + r_i, eqs (1)-(2)
    return kin, z, contact.force(z, stiffness)


def derivatives(state: tuple, command: np.ndarray, p: DynamicsParams) -> tuple:
    """Time derivative of y = (q, x_c, v_c, v_ee) under the held command (B, N, 3)."""
    q, x_c, v_c, v_ee = state
    kin, _, f = contact_state(q, x_c, p.offsets, p.stiffness, p.arm, p.contact)
    ee_velocity = v_ee if p.force_level else command
    inv = partial_inverse(kin.J_t, ee_velocity, p.coordinates, p.singular_threshold, p.max_damping)
    a_c = f.sum(axis=1) / p.payload_mass[:, None]  # (7): M_c x_c'' = sum f_i - M_c g e3
    a_c[:, 2] -= p.gravity
    if p.force_level:
        a_ee = (command - f) / p.agent_mass[None, :, None]  # (8): m_i x_i'' = F_i - f_i
    else:
        a_ee = np.zeros_like(v_ee)
    return inv.q_dot, v_c, a_c, a_ee


# --- the task in numpy: the oracle of the fused task kernel (calt_env/task_kernel.py) -----
def task_observe(config, sim, noise: np.ndarray) -> np.ndarray:
    """Observations (B, N, obs_dim) float32 of `sim`'s current state, `noise` (B, N, 3) N
    added to the force; non-finite entries read 0, the rest saturate at +-OBS_LIMIT."""
    from calt_env.task import OBS_LIMIT, observation_layout

    layout = observation_layout(config)
    B, N = sim.n_envs, config.n_agents
    dim = max(s.stop for s in layout.values())
    obs = np.empty((B, N, dim))
    obs[..., layout["velocity"]] = sim.ee_velocity
    obs[..., layout["contact_force"]] = sim.contact_force + noise
    obs[..., layout["desired_velocity"]] = sim.desired_velocity()[:, None, :]
    obs[..., layout["squeeze_setpoint"]] = np.asarray(config.squeeze_setpoints)
    if config.observe_configuration:
        obs[..., layout["configuration"]] = sim.q
    if config.observe_attitude:
        obs[..., layout["attitude"]] = sim.q[..., 3:8]
    if config.observe_time:
        obs[..., layout["time"]] = sim.time[:, None, None]
    if config.observe_velocity_error_integral:
        obs[..., layout["velocity_error_integral"]] = sim.velocity_error_integral
    obs = np.where(np.isfinite(obs), np.clip(obs, -OBS_LIMIT, OBS_LIMIT), 0.0)
    return obs.astype(np.float32)


def task_termination(config, sim) -> np.ndarray:
    """Reason codes (B,) of calt_env.task.REASONS, truncation included."""
    from calt_env import task

    finite = (
        np.isfinite(sim.q).all(axis=(1, 2))
        & np.isfinite(sim.payload_position).all(axis=1)
        & np.isfinite(sim.payload_velocity).all(axis=1)
        & np.isfinite(sim._v_ee).all(axis=(1, 2))
        & np.isfinite(sim.contact_force).all(axis=(1, 2))
    )
    with np.errstate(invalid="ignore"):
        stretched = np.linalg.norm(sim.deformation, axis=-1) > config.max_deformation
        torn = (stretched & sim.attached).any(axis=1)
        rolled = (np.abs(sim.q[..., 5]) > config.max_roll).any(axis=1)
        p = sim.q[..., 0:3]
        i, j = np.triu_indices(config.n_agents, k=1)
        dist = np.linalg.norm(p[:, i] - p[:, j], axis=-1)
        collided = (dist < config.min_separation).any(axis=1) & (config.min_separation > 0)
    reason = np.zeros(sim.n_envs, dtype=np.int64)
    for code, hit in ((task.ROLL, rolled), (task.COLLISION, collided), (task.DEFORMATION, torn)):
        reason = np.where(hit, code, reason)
    reason = np.where(~finite, task.NON_FINITE, reason)
    return np.where((reason == 0) & (sim.steps >= config.max_steps), task.MAX_STEPS, reason)


def task_reward(config, sim, action: np.ndarray, terminated: np.ndarray) -> np.ndarray:
    """Per-agent reward (B, N) for the clipped normalized action (B, N, 3), after the clock
    has advanced (sim.steps counts the step being rewarded)."""
    v_d = sim.desired_velocity()
    payload_err = np.sum((sim.payload_velocity - v_d) ** 2, axis=-1)
    agent_err = np.sum((sim.ee_velocity - v_d[:, None, :]) ** 2, axis=-1)
    squeeze_err = np.sum(
        (sim.contact_force[..., :2] - np.asarray(config.squeeze_setpoints)) ** 2, axis=-1
    )
    cost = (
        config.w_payload_velocity * payload_err[:, None]
        + config.w_agent_velocity * agent_err
        + config.w_squeeze * squeeze_err
        + config.w_action * np.sum(action**2, axis=-1)
    )
    cap = config.max_step_cost
    with np.errstate(invalid="ignore"):
        cost = np.where(cost <= cap, cost, cap)  # NaN too
    steps_left = np.maximum(config.max_steps - sim.steps + 1, 1)
    end = cap * steps_left + config.termination_penalty
    return -cost - np.where(terminated, end, 0.0)[:, None]


def held_command_step(
    state: State, command: np.ndarray, p: DynamicsParams, dt: float, tol: float = 1e-13
) -> State:
    """y(dt) of the coupled ODE (derivatives) under the held command (B, N, 3), by solve_ivp
    (DOP853, rtol = tol, atol = tol / 10): the oracle of the exact propagator."""
    from scipy.integrate import solve_ivp

    shapes = [np.shape(a) for a in state]
    sizes = [int(np.prod(s)) for s in shapes]

    def unpack(y):
        out, i = [], 0
        for shape, size in zip(shapes, sizes):
            out.append(y[i : i + size].reshape(shape))
            i += size
        return tuple(out)

    def rhs(t, y):
        return np.concatenate([d.ravel() for d in derivatives(unpack(y), command, p)])

    y0 = np.concatenate([np.ravel(a) for a in state])
    sol = solve_ivp(rhs, (0.0, dt), y0, method="DOP853", rtol=tol, atol=tol / 10)
    assert sol.success, sol.message
    return unpack(sol.y[:, -1])
