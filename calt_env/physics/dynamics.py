"""The coupled payload-agent ODE: payload (7), kinematic agents (54)-(56) or force agents (8).

State y = (q (B, N, 8), x_c (B, 3), v_c (B, 3), v_ee (B, N, 3)). In velocity mode the
end-effector command u (B, N, 3) m/s is held over the control step and v_ee is not integrated;
in force mode u is the applied force F_i (B, N, 3) N and v_ee obeys m_i v_ee' = F_i - f_i.
In both modes the configuration follows the end-effector velocity through the partial inverse
of J_t, so x_i = FK(q_i) is the single source of the end-effector position.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from calt_env.physics.contact import ContactModel
from calt_env.physics.manipulator import ArmGeometry, Kinematics, kinematics, partial_inverse


@dataclass
class DynamicsParams:
    """Per-episode physical parameters of a batch.

    payload_mass (B,) kg; stiffness (B, N); agent_mass (N,) kg; offsets r_i (B, N, 3) m.
    """

    contact: ContactModel
    arm: ArmGeometry
    payload_mass: np.ndarray
    stiffness: np.ndarray
    agent_mass: np.ndarray
    offsets: np.ndarray
    gravity: float
    force_level: bool
    coordinates: tuple[int, int, int]
    singular_threshold: float
    max_damping: float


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
