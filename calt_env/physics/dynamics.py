"""Per-episode physical parameters of the coupled payload-agent ODE.

The ODE (payload (7), kinematic agents (54)-(56) or force agents (8)) is integrated by the
fused kernel of physics/kernel/; tests/reference.py keeps a slow numpy statement of it as
the oracle the kernel is tested against. State y = (q (B, N, 8), x_c (B, 3), v_c (B, 3),
v_ee (B, N, 3)); in both modes q follows the end-effector velocity through the partial
inverse of J_t, so x_i = FK(q_i) is the single source of the end-effector position.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from calt_env.physics import kernel
from calt_env.physics.contact import CONTACT_KINDS, ContactModel
from calt_env.physics.manipulator import ArmGeometry


@dataclass(frozen=True)
class DynamicsParams:
    """Per-episode physical parameters of a batch.

    payload_mass (B,) kg; stiffness (B, N); agent_mass (N,) kg; offsets r_i (B, N, 3) m.
    Frozen: the arrays are written in place (at reset, at an agent's failure), never
    replaced, because the kernel's argument tuple holds them.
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

    def kernel_arguments(
        self, project_velocity: bool, h: float, n_substeps: int, exact: bool = False
    ) -> tuple:
        """The `physics` tuple of physics/kernel/arguments.py: these parameters, the sub-step
        h (s) and count, whether force mode projects vee onto the realizable velocity, the
        closed-form family of the exact propagator (NO_CLOSED_FORM unless `exact`, velocity
        mode, the linear contact and coordinates that admit it) and a fresh path_counts
        (B, 4) int64 (columns kernel.EXACT, RK4, MIXED, RK4_AGENTS)."""
        B, N = self.stiffness.shape
        k = kernel
        family_of = k.closed_form_family(self.coordinates)
        structure = k.NO_CLOSED_FORM if self.force_level else family_of
        family = k.NO_CLOSED_FORM
        if exact and not self.force_level and self.contact.name == "linear":
            family = family_of
        return k.pack(
            k.PHYSICS_SIZE,
            {
                k.OFFSETS: self.offsets,
                k.STIFFNESS: self.stiffness,
                k.PAYLOAD_MASS: self.payload_mass,
                k.AGENT_MASS: self.agent_mass,
                k.AXES: self.arm.axes,
                k.LINKS: self.arm.links,
                k.COORDINATES: np.asarray(self.coordinates, dtype=np.int64),
                k.CONTACT_KIND: CONTACT_KINDS[self.contact.name],
                k.FORCE_LEVEL: bool(self.force_level),
                k.PROJECT_VELOCITY: bool(project_velocity),
                k.GRAVITY: float(self.gravity),
                k.SINGULAR_THRESHOLD: float(self.singular_threshold),
                k.MAX_DAMPING: float(self.max_damping),
                k.SUBSTEP: float(h),
                k.N_SUBSTEPS: int(n_substeps),
                k.WORK: k.new_work(B, N),
                k.STRUCTURE: int(structure),
                k.FAMILY: int(family),
                k.PATH_COUNTS: np.zeros((self.payload_mass.shape[0], 4), dtype=np.int64),
            },
        )
