"""train.rllib's RLModules: IPPO's (RLlib's default PPO module with a separate critic) and
MAPPO's (a shared actor on the local observation, a critic on the local observation followed
by the global state env.state()). Both start their Gaussian's log std at LOG_STD_INIT, as
train.ppo's PPO does (RLlib has no option for it: its heads start near log std 0, i.e. noise
of the whole action range, which in this task tears or crashes most early episodes).
Needs torch and ray[rllib]."""

from __future__ import annotations

import numpy as np
import torch
from ray.rllib.algorithms.ppo.torch.default_ppo_torch_rl_module import DefaultPPOTorchRLModule
from ray.rllib.core.columns import Columns
from ray.rllib.core.rl_module.apis import ValueFunctionAPI
from ray.rllib.core.rl_module.torch import TorchRLModule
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
    its own with vf_share_layers=False), the log std starting at LOG_STD_INIT."""

    def setup(self) -> None:
        super().setup()
        start_log_std(self.pi, int(np.prod(self.action_space.shape)))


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
        start_log_std(self.pi, n_act)
        self.vf = mlp(int(self.observation_space.shape[0]), hiddens, 1)

    def _forward(self, batch, **kwargs):
        local = batch[Columns.OBS][..., : self.local_dim]
        return {Columns.ACTION_DIST_INPUTS: self.pi(local)}

    def compute_values(self, batch, embeddings=None):
        return self.vf(batch[Columns.OBS]).squeeze(-1)
