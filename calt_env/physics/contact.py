"""Contact potentials P_i(z) between an end-effector and its attachment point, eqs (4)-(6).

f = grad P(z) is the force the agent exerts on the payload; the payload pushes back with -f.
Each model maps a deformation z (..., 3) in m and a per-agent parameter (...) to a force
(..., 3) in N and an energy (...) in J. To add a model, write a ContactModel and register it
in CONTACT_MODELS.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class ContactModel:
    """A contact potential: force(z, c) = grad P, energy(z, c) = P, and its stiffness bound.

    `max_stiffness(c, z_max)` bounds the Hessian norm of P over |z| <= z_max (N/m); the
    integrator uses it to resolve the fastest mode.
    """

    name: str
    force: Callable[[np.ndarray, np.ndarray], np.ndarray]
    energy: Callable[[np.ndarray, np.ndarray], np.ndarray]
    max_stiffness: Callable[[float, float], float]


def _linear_force(z: np.ndarray, k: np.ndarray) -> np.ndarray:
    return k[..., None] * z  # f = k z  (57)


def _linear_energy(z: np.ndarray, k: np.ndarray) -> np.ndarray:
    return 0.5 * k * np.einsum("...i,...i->...", z, z)  # P = k |z|^2 / 2


def _stiffening_force(z: np.ndarray, b: np.ndarray) -> np.ndarray:
    return (b * np.einsum("...i,...i->...", z, z))[..., None] * z  # f = b |z|^2 z


def _stiffening_energy(z: np.ndarray, b: np.ndarray) -> np.ndarray:
    return 0.25 * b * np.einsum("...i,...i->...", z, z) ** 2  # P = b |z|^4 / 4


def _linear_stiffness(k: float, z_max: float) -> float:
    return k


def _stiffening_stiffness(b: float, z_max: float) -> float:
    return 3.0 * b * z_max**2  # Hessian b (|z|^2 I + 2 z z^T): largest eigenvalue 3 b |z|^2


# Module-level functions (no lambdas), so that environments pickle.
CONTACT_MODELS: dict[str, ContactModel] = {
    "linear": ContactModel("linear", _linear_force, _linear_energy, _linear_stiffness),
    "stiffening": ContactModel(
        "stiffening", _stiffening_force, _stiffening_energy, _stiffening_stiffness
    ),
}

# The contact model as the numba kernels take it (physics[CONTACT_KIND]), by CONTACT_MODELS
# name: f = k z (LINEAR) or f = b |z|^2 z (STIFFENING).
LINEAR, STIFFENING = 0, 1
CONTACT_KINDS: dict[str, int] = {"linear": LINEAR, "stiffening": STIFFENING}
