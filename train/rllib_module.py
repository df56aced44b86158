"""train.rllib's RLlib pieces: its RLModules and its observation normalization.

- `LocalCriticRLModule` (IPPO): RLlib's default PPO module with a separate critic.
- `CentralCriticRLModule` (MAPPO): a shared actor on the local observation, a critic on the
  local observation followed by the global state env.state().
  Both start their Gaussian's log std at model_config["log_std_init"] (default LOG_STD_INIT),
  as train.ppo's PPO does (RLlib has no option for it: its heads start near log std 0, i.e.
  noise of the whole action range, which in this task tears or crashes most early episodes).
- `SharedMeanStdFilter`: the env-to-module connector that normalizes every agent's
  observation by one running mean and std over all agents' observations (RLlib's
  MeanStdFilter keeps one per agent, which erases what tells the agents apart: see its
  docstring).

Needs torch and ray[rllib].
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch
from gymnasium import spaces
from ray.rllib.algorithms.ppo.torch.default_ppo_torch_rl_module import DefaultPPOTorchRLModule
from ray.rllib.connectors.env_to_module import MeanStdFilter
from ray.rllib.core.columns import Columns
from ray.rllib.core.rl_module.apis import ValueFunctionAPI
from ray.rllib.core.rl_module.torch import TorchRLModule
from ray.rllib.utils.filter import MeanStdFilter as RunningMeanStd
from torch import nn

# The log std of the actions' Gaussian at the start of training, state-independent then
# (learned afterwards): train/hyperparameters.json's tuned value for train.ppo, rounded.
LOG_STD_INIT = -1.0


def start_log_std(head: nn.Module, n_act: int, log_std: float = LOG_STD_INIT) -> None:
    """Make a DiagGaussian head (outputs: n_act means, then n_act log stds) start at log std
    `log_std` for every input: the log-std rows of its last linear layer get zero weights and
    that bias."""
    last = [m for m in head.modules() if isinstance(m, nn.Linear)][-1]
    with torch.no_grad():
        last.weight[n_act:].zero_()
        last.bias[n_act:].fill_(log_std)


class LocalCriticRLModule(DefaultPPOTorchRLModule):
    """IPPO's module: RLlib's default PPO module (its model_config, e.g. a critic encoder of
    its own with vf_share_layers=False), the log std starting at model_config's
    "log_std_init" (default LOG_STD_INIT)."""

    def setup(self) -> None:
        super().setup()
        log_std = float(self.model_config.get("log_std_init", LOG_STD_INIT))
        start_log_std(self.pi, int(np.prod(self.action_space.shape)), log_std)


def mlp(n_in: int, hiddens, n_out: int) -> nn.Sequential:
    layers, last = [], n_in
    for h in hiddens:
        layers += [nn.Linear(last, h), nn.Tanh()]
        last = h
    layers.append(nn.Linear(last, n_out))
    return nn.Sequential(*layers)


class CentralCriticRLModule(TorchRLModule, ValueFunctionAPI):
    """Input: obs = [local observation (local_dim), global state]. The actor reads
    obs[..., :local_dim] only; the critic (ValueFunctionAPI, used by RLlib's PPO learner and
    GAE connector) reads all of it. model_config: local_dim, hiddens, log_std_init (default
    LOG_STD_INIT)."""

    def setup(self) -> None:
        cfg = self.model_config
        self.local_dim = int(cfg["local_dim"])
        hiddens = tuple(cfg.get("hiddens", (64, 64)))
        n_act = int(np.prod(self.action_space.shape))
        self.pi = mlp(self.local_dim, hiddens, 2 * n_act)  # mean and log std (DiagGaussian)
        start_log_std(self.pi, n_act, float(cfg.get("log_std_init", LOG_STD_INIT)))
        self.vf = mlp(int(self.observation_space.shape[0]), hiddens, 1)

    def _forward(self, batch, **kwargs):
        local = batch[Columns.OBS][..., : self.local_dim]
        return {Columns.ACTION_DIST_INPUTS: self.pi(local)}

    def compute_values(self, batch, embeddings=None):
        return self.vf(batch[Columns.OBS]).squeeze(-1)


class SharedMeanStdFilter(MeanStdFilter):
    """RLlib's MeanStdFilter connector with one running mean and std for all agents.

    RLlib 2.61's MeanStdFilter(multi_agent=True) keeps one filter per agent ID. With one
    module shared by the agents that hides each agent's role: a feature constant per agent
    (paper-5.1's squeeze setpoint, (0, +2) N for am_0 and (0, -2) N for am_1) has per-agent
    std 0 and is normalized to exactly 0, and the per-agent mean would remove its sign
    anyway. MeanStdFilter(multi_agent=False) is no way out: on a multi-agent Dict space it
    builds one filter keyed None whose statistics are still per agent, and looks filters up
    by agent ID (KeyError).

    Here every agent's observation, x (obs_dim,), is pushed into the one RunningStat and
    normalized by the same function, clip((x - mean) / (std + 1e-6), -clip_by_value,
    clip_by_value), mean and std (obs_dim,) over all agents' observations seen so far. The
    agents' observation spaces must be equal. The state is MeanStdFilter's with a single
    entry, KEY, so RLlib's get_state, set_state and merge_states (the env runners' sync, the
    checkpoint) work unchanged.

    Unlike MeanStdFilter it can be built with its input_observation_space (RLlib's sets the
    space before clip_by_value, which the space's recomputation reads).
    """

    KEY = "all_agents"

    def __init__(self, *, clip_by_value: float | None = 10.0, **kwargs: Any) -> None:
        self.clip_by_value = clip_by_value  # read when ConnectorV2 sets the input space
        super().__init__(multi_agent=True, clip_by_value=clip_by_value, **kwargs)

    def _init_new_filters(self) -> None:
        space = self.input_observation_space
        boxes = list(space.spaces.values()) if isinstance(space, spaces.Dict) else [space]
        shapes = {box.shape for box in boxes}
        if len(shapes) != 1 or not all(isinstance(box, spaces.Box) for box in boxes):
            raise ValueError(
                f"SharedMeanStdFilter: the agents need one Box observation space, got {space}"
            )
        (shape,) = shapes
        self._filters = {
            self.KEY: RunningMeanStd(
                np.array(shape),
                demean=self.de_mean_to_zero,
                destd=self.de_std_to_one,
                clip=self.clip_by_value,
            )
        }

    def __call__(self, *, rl_module, batch: dict[str, Any], episodes: list, **kwargs: Any):
        if self._filters is None:
            self._init_new_filters()
        shared = self._filters[self.KEY]
        out_space = self.observation_space
        for sa_episode in self.single_agent_episode_iterator(episodes):
            obs = sa_episode.get_observations(indices=-1)
            sa_episode.set_observations(
                at_indices=-1, new_data=shared(obs, update=self._update_stats)
            )
            # The normalized observation lies in the clipped space (as MeanStdFilter does).
            sa_episode.observation_space = (
                out_space[sa_episode.agent_id] if isinstance(out_space, spaces.Dict) else out_space
            )
        return batch  # RLlib's default connectors read OBS from the episodes
