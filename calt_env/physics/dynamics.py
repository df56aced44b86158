"""Per-episode physical parameters of the coupled payload-agent ODE.

The ODE (payload (7), kinematic agents (54)-(56) or force agents (8)) is integrated by the
fused kernel of physics/kernel.py; tests/reference.py keeps a slow numpy statement of it as
the oracle the kernel is tested against. State y = (q (B, N, 8), x_c (B, 3), v_c (B, 3),
v_ee (B, N, 3)); in both modes q follows the end-effector velocity through the partial
inverse of J_t, so x_i = FK(q_i) is the single source of the end-effector position.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from calt_env.physics.contact import ContactModel
from calt_env.physics.manipulator import ArmGeometry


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
