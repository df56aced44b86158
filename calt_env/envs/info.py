"""The info every adapter reports, built in one place.

Each agent's info holds the quantities of STATE_INFO, the raw state (NaN or inf on the
step that ends an episode as non_finite; observations never hold them), and the
termination code of its environment (0 while running; calt_env.task.REASONS names the
codes). The PettingZoo env gives one dict per agent (`agent_infos`), the Gymnasium env one
per environment with the agents stacked, TorchRL's env (B, N) tensors: all from
`state_info`. The SB3 VecEnv's infos are SB3's own (terminal observation, Monitor's
episode), not these.
"""

from __future__ import annotations

from typing import Any

import numpy as np

STATE_INFO = {  # info key: the TransportSim array it copies; per environment: shape, unit
    "end_effector_position": "ee_position",  # (N, 3) m
    "payload_velocity": "payload_velocity",  # (3,) m/s: the environment's, in each agent's
    "contact_force": "contact_force",  # (N, 3) N
    "deformation": "deformation",  # (N, 3) m: x_c - x_i - r_i
    "jacobian_condition": "condition",  # (N,): condition number of J_s
}
INFO_KEYS = (*STATE_INFO, "termination_code")  # the keys of an agent's info, in order
# The keys whose value is one number per agent (TorchRL: (B, N)); the others are 3-vectors.
SCALAR_INFOS = ("jacobian_condition", "termination_code")
VECTOR_INFOS = tuple(key for key in INFO_KEYS if key not in SCALAR_INFOS)


def state_info(sim, b: int | None = None, dtype: type | None = None) -> dict[str, np.ndarray]:
    """The STATE_INFO quantities of a TransportSim, in its order, as fresh arrays (never
    views of the state): environment b's ((N, 3), (3,), (N,)), or every environment's
    (b None: (B, N, 3), (B, 3), (B, N)); dtype casts them (None: float64, as held)."""
    if b is None:
        views = {key: getattr(sim, name) for key, name in STATE_INFO.items()}
    else:
        views = {key: getattr(sim, name)[b] for key, name in STATE_INFO.items()}
    if dtype is None:
        return {key: view.copy() for key, view in views.items()}
    return {key: view.astype(dtype) for key, view in views.items()}


def agent_infos(sim, b: int, code: int, agents: list[str]) -> dict[str, dict[str, Any]]:
    """Environment b's infos by agent id (`agents`, N of them): a dict per agent with the
    INFO_KEYS in order, its rows of the STATE_INFO arrays (fresh copies; the payload
    velocity a copy in each; jacobian_condition a float) and termination_code, `code` (an
    int). No two dicts share an array. (state_info's quantities, read without its two
    extra copies: the PettingZoo env builds these at every step.)"""
    x, f, z = sim.ee_position[b].copy(), sim.contact_force[b].copy(), sim.deformation[b].copy()
    payload_velocity, condition = sim.payload_velocity[b], sim.condition[b].tolist()
    return {
        agent: {
            "end_effector_position": x[i],
            "payload_velocity": payload_velocity.copy(),
            "contact_force": f[i],
            "deformation": z[i],
            "jacobian_condition": condition[i],
            "termination_code": code,
        }
        for i, agent in enumerate(agents)
    }
