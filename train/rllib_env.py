"""What train.rllib's runs are made of: the RLlib MultiAgentEnv over calt_env's ParallelEnv,
the shared RLModule's spec (IPPO's or MAPPO's) and the observation filter.

Referenced by RLlib configs (and so by their checkpoints): `make_multi_agent_env` is the
registered env creator, `observation_filter` the env-to-module connector factory;
train.rllib re-exports both under their old names.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from train.rllib_settings import RLlibSettings

MODULE_ID = "shared"  # the one RLModule, acting for every agent


def make_multi_agent_env(env_config: dict[str, Any]):
    """An RLlib MultiAgentEnv over calt_env.parallel_env.

    env_config: scenario, overrides (dict), critic ("local" or "state"), reward_scale
    (default 1; rewards are multiplied by it, RLlib having no reward normalization of its
    own). With critic "state", each agent's observation is its local observation followed by
    env.state().
    """
    from ray.rllib.env.multi_agent_env import MultiAgentEnv

    import calt_env
    from calt_env.task import action_space, observation_space

    class CaltMultiAgentEnv(MultiAgentEnv):
        def __init__(self, config: dict[str, Any]) -> None:
            super().__init__()
            self.par_env = calt_env.parallel_env(
                config.get("scenario", "paper-5.1"), **config.get("overrides", {})
            )
            self.with_state = config.get("critic", "local") == "state"
            self.reward_scale = float(config.get("reward_scale", 1.0))
            self.local_dim = self.par_env.task_spec.obs_dim
            dim = self.local_dim + (self.par_env.state_space.shape[0] if self.with_state else 0)
            self.possible_agents = list(self.par_env.possible_agents)
            self.agents = list(self.possible_agents)
            self.observation_spaces = {a: observation_space(dim) for a in self.possible_agents}
            self.action_spaces = {a: action_space(3) for a in self.possible_agents}

        def _obs(self, obs: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
            if not self.with_state:
                return obs
            state = self.par_env.state()
            return {a: np.concatenate([o, state]) for a, o in obs.items()}

        def reset(self, *, seed=None, options=None):
            obs, infos = self.par_env.reset(seed=seed, options=options)
            self.agents = list(self.par_env.agents)
            return self._obs(obs), infos

        def step(self, action_dict):
            actions = {a: np.asarray(v, dtype=np.float64) for a, v in action_dict.items()}
            obs, rewards, terms, truncs, infos = self.par_env.step(actions)
            if self.reward_scale != 1.0:
                rewards = {a: r * self.reward_scale for a, r in rewards.items()}
            terms["__all__"] = all(terms.values())
            truncs["__all__"] = all(truncs.values())
            self.agents = list(self.par_env.agents)
            return self._obs(obs), rewards, terms, truncs, infos

    return CaltMultiAgentEnv(env_config)


# --- the RLModules -----------------------------------------------------------------------
def module_spec(algo: str, local_dim: int, settings: RLlibSettings):
    """RLModuleSpec of the shared module: IPPO's train.rllib_module.LocalCriticRLModule (actor
    and critic apart, as SB3's MlpPolicy has them) or MAPPO's CentralCriticRLModule; hidden
    layers settings.hiddens (tanh), log std starting at settings.log_std_init."""
    from dataclasses import asdict

    from ray.rllib.core.rl_module.default_model_config import DefaultModelConfig
    from ray.rllib.core.rl_module.rl_module import RLModuleSpec

    from train.rllib_module import CentralCriticRLModule, LocalCriticRLModule

    if algo == "mappo":
        return RLModuleSpec(
            module_class=CentralCriticRLModule,
            model_config={
                "local_dim": local_dim,
                "hiddens": list(settings.hiddens),
                "log_std_init": settings.log_std_init,
            },
        )
    default = DefaultModelConfig(
        fcnet_hiddens=list(settings.hiddens), fcnet_activation="tanh", vf_share_layers=False
    )
    return RLModuleSpec(
        module_class=LocalCriticRLModule,
        model_config={**asdict(default), "log_std_init": settings.log_std_init},
    )


def observation_filter(env=None, spaces=None, device=None):
    """The env-to-module connector of every run: one observation normalization for all
    agents (train.rllib_module.SharedMeanStdFilter). The signature is RLlib's
    env_to_module_connector factory's; its arguments are not needed."""
    from train.rllib_module import SharedMeanStdFilter

    return SharedMeanStdFilter()
