"""One TransportBatch as RLlib's vector of multi-agent envs, and the env runner that uses it.

RLlib 2.61's MultiAgentEnvRunner steps its `num_envs_per_env_runner` environments through a
SyncVectorMultiAgentEnv: a Python loop over copies of the MultiAgentEnv, each a PettingZoo
ParallelEnv over a batch of one. `TransportVectorMultiAgentEnv` steps all of them in one
call of the fused kernel instead, with the same observations, rewards and episode ends as
train.rllib's per-copy env (tests/test_rllib.py compares the two step by step), and RLlib's
"next_step" autoreset: an environment that ended answers the next step with its new
episode's first observation (its action is ignored). `BatchedMultiAgentEnvRunner` builds it
in `make_env`; train.rllib's `--batched` selects it. Needs ray[rllib].
"""

from __future__ import annotations

from typing import Any

import numpy as np
from gymnasium import spaces
from ray.rllib.callbacks.utils import make_callback
from ray.rllib.env.env_context import EnvContext
from ray.rllib.env.multi_agent_env import MultiAgentEnv
from ray.rllib.env.multi_agent_env_runner import MultiAgentEnvRunner
from ray.rllib.env.vector.vector_multi_agent_env import VectorMultiAgentEnv

from calt_env import scenarios
from calt_env.batch import TransportBatch
from calt_env.envs.parallel import agent_names, batch_state
from calt_env.task import action_space, observation_space


class _Spaces(MultiAgentEnv):
    """The agents and spaces of one sub-environment: what RLlib's runner reads of
    `vector_env.envs[i]` (it steps the vector env itself, never these)."""

    def __init__(self, agents: list[str], obs_dim: int) -> None:
        super().__init__()
        self.possible_agents, self.agents = list(agents), list(agents)
        self.observation_spaces = {a: observation_space(obs_dim) for a in agents}
        self.action_spaces = {a: action_space(3) for a in agents}


class TransportVectorMultiAgentEnv(VectorMultiAgentEnv):
    """num_envs environments of env_config's task (train.rllib.make_multi_agent_env's
    env_config: scenario, overrides, critic, reward_scale) in one TransportBatch."""

    metadata = {"autoreset_mode": "next_step"}

    def __init__(self, env_config: dict[str, Any], num_envs: int) -> None:
        super().__init__()
        scenario = env_config.get("scenario", "paper-5.1")
        overrides = dict(env_config.get("overrides", {}))
        self.batch = TransportBatch(scenarios.make(scenario, **overrides), n_envs=num_envs)
        self.num_envs = num_envs
        self.with_state = env_config.get("critic", "local") == "state"
        self.reward_scale = float(env_config.get("reward_scale", 1.0))
        self.agents = agent_names(self.batch.config.n_agents)  # the ParallelEnv's names
        state_dim = batch_state(self.batch.sim).shape[1] if self.with_state else 0
        obs_dim = self.batch.spec.obs_dim + state_dim
        self.envs = [_Spaces(self.agents, obs_dim) for _ in range(num_envs)]
        self.single_observation_spaces = dict(self.envs[0].observation_spaces)
        self.single_action_spaces = dict(self.envs[0].action_spaces)
        self.single_observation_space = spaces.Dict(self.single_observation_spaces)
        self.single_action_space = spaces.Dict(self.single_action_spaces)
        self._pending = np.zeros(num_envs, dtype=bool)  # ended: reset at the next step

    def _observations(self, obs: np.ndarray) -> list[dict[str, np.ndarray]]:
        """(B, N, obs_dim) -> one {agent: observation} per environment (the global state
        appended with critic "state")."""
        if self.with_state:
            state = batch_state(self.batch.sim)
            N = len(self.agents)
            obs = np.concatenate([obs, np.repeat(state[:, None, :], N, axis=1)], axis=2)
        return [dict(zip(self.agents, env_obs, strict=True)) for env_obs in obs]

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        seeds = None if seed is None else [seed + b for b in range(self.num_envs)]
        obs = self.batch.reset(seeds)  # environment b as a copy reset with seed + b
        self._pending[:] = False
        infos = [{a: {"termination_code": 0} for a in self.agents} for _ in range(self.num_envs)]
        return self._observations(obs), infos

    def step(self, actions: list[dict[str, Any]]):
        B, N = self.num_envs, len(self.agents)
        act = np.zeros((B, N, 3))
        for b, action in enumerate(actions):
            if not self._pending[b]:
                for i, agent in enumerate(self.agents):
                    act[b, i] = action[agent]
        out = self.batch.step(act)
        reset = self._pending.copy()
        obs = self.batch.autoreset(out, reset) if reset.any() else out.obs
        terminated, truncated = out.terminated & ~reset, out.truncated & ~reset
        reward = np.where(reset[:, None], 0.0, out.reward * self.reward_scale)
        code = np.where(reset, 0, out.reason)
        rewards, terms, truncs, infos = [], [], [], []
        for b in range(B):
            rewards.append(dict(zip(self.agents, reward[b].tolist(), strict=True)))
            term, trunc = bool(terminated[b]), bool(truncated[b])
            terms.append({**dict.fromkeys(self.agents, term), "__all__": term})
            truncs.append({**dict.fromkeys(self.agents, trunc), "__all__": trunc})
            infos.append({a: {"termination_code": int(code[b])} for a in self.agents})
        self._pending = terminated | truncated
        # One object entry per environment, as RLlib's SyncVectorMultiAgentEnv returns them.
        packed = [np.array(items, dtype=object) for items in (rewards, terms, truncs, infos)]
        return (self._observations(obs), *packed)


class BatchedMultiAgentEnvRunner(MultiAgentEnvRunner):
    """RLlib's MultiAgentEnvRunner, stepping its environments as one TransportBatch."""

    def make_env(self) -> None:
        if self.env is not None:
            self.env.close()
        env_ctx = EnvContext(
            dict(self.config.env_config),
            worker_index=self.worker_index,
            num_workers=self.config.num_env_runners,
            remote=self.config.remote_worker_envs,
        )
        self.env = TransportVectorMultiAgentEnv(
            dict(self.config.env_config), self.config.num_envs_per_env_runner
        )
        self.num_envs = self.env.num_envs
        self._needs_initial_reset = True
        make_callback(
            "on_environment_created",
            callbacks_objects=self._callbacks,
            callbacks_functions=self.config.callbacks_on_environment_created,
            kwargs=dict(
                env_runner=self,
                metrics_logger=self.metrics,
                env=self.env.unwrapped,
                env_context=env_ctx,
            ),
        )
