"""MAPPO's RLModule for train.rllib: a shared actor on the local observation, a critic on the
local observation followed by the global state env.state(). Needs torch and ray[rllib]."""

from __future__ import annotations

import numpy as np
from ray.rllib.core.columns import Columns
from ray.rllib.core.rl_module.apis import ValueFunctionAPI
from ray.rllib.core.rl_module.torch import TorchRLModule
from torch import nn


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
    GAE connector) reads all of it. model_config: local_dim, hiddens."""

    def setup(self) -> None:
        cfg = self.model_config
        self.local_dim = int(cfg["local_dim"])
        hiddens = tuple(cfg.get("hiddens", (64, 64)))
        n_act = int(np.prod(self.action_space.shape))
        self.pi = mlp(self.local_dim, hiddens, 2 * n_act)  # mean and log std (DiagGaussian)
        self.vf = mlp(int(self.observation_space.shape[0]), hiddens, 1)

    def _forward(self, batch, **kwargs):
        local = batch[Columns.OBS][..., : self.local_dim]
        return {Columns.ACTION_DIST_INPUTS: self.pi(local)}

    def compute_values(self, batch, embeddings=None):
        return self.vf(batch[Columns.OBS]).squeeze(-1)
