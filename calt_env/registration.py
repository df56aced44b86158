"""The Gymnasium ids of calt_env, registered on `import calt_env`, and their entry points.

Both ids make the envs of calt_env.envs.gym. The partner view's scripted partner is
supplied here, where the ids are registered: unless the caller passes one, it is the
paper's AdaptiveController (calt_env.baselines.adaptive), so that the adapters in
calt_env.envs import no scripted controller.
"""

from __future__ import annotations

from typing import Any

import gymnasium

from calt_env.envs.gym import TransportGymEnv, TransportVectorEnv

# Gymnasium ids (Gymnasium 1.x has no plugin entry points: registered on import).
GYM_IDS = {
    "calt_env/CooperativeTransport-v0": "centralized",
    "calt_env/PartnerTransport-v0": "partner",
}
PAPER_5_1_STEPS = 200  # max_episode_steps declared for the ids: paper-5.1's 2 s at 0.01 s


def _with_default_partner(kwargs: dict[str, Any]) -> dict[str, Any]:
    """kwargs with partner = a new AdaptiveController where the view is "partner" and no
    partner (or None) is given."""
    if kwargs.get("view") == "partner" and kwargs.get("partner") is None:
        from calt_env.baselines.adaptive import AdaptiveController

        kwargs = {**kwargs, "partner": AdaptiveController()}
    return kwargs


def gym_env(**kwargs: Any) -> TransportGymEnv:
    """The ids' entry point (gymnasium.make): TransportGymEnv(**kwargs), the partner view
    with the default partner."""
    return TransportGymEnv(**_with_default_partner(kwargs))


def vector_env(**kwargs: Any) -> TransportVectorEnv:
    """The ids' vector entry point (gymnasium.make_vec): TransportVectorEnv(**kwargs), the
    partner view with the default partner."""
    return TransportVectorEnv(**_with_default_partner(kwargs))


# gymnasium.make reads its creator's render modes (to wrap a mode the env lacks, such as
# "rgb_array_list"), as it reads a class's.
gym_env.metadata = TransportGymEnv.metadata
vector_env.metadata = TransportVectorEnv.metadata


def register() -> None:
    """Register GYM_IDS with Gymnasium (an id already registered is left alone)."""
    for env_id, view in GYM_IDS.items():
        if env_id not in gymnasium.registry:
            gymnasium.register(
                id=env_id,
                entry_point="calt_env.registration:gym_env",
                vector_entry_point="calt_env.registration:vector_env",
                kwargs={"view": view},
                max_episode_steps=PAPER_5_1_STEPS,
            )
