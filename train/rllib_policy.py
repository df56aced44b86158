"""A restored RLlib run as a calt_env Policy: the shared RLModule with the run's frozen
observation statistics, from a live Algorithm (`policy_from_algorithm`) or a run folder
(`load_rllib_policy`, no Ray cluster needed).

    from train.rllib_policy import load_rllib_policy   # also train.rllib.load_rllib_policy
    policy = load_rllib_policy("runs/rllib-mappo")   # deterministic
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from train.rllib_env import MODULE_ID

# The connector directories of the observation statistics in a checkpoint's
# env_runner/env_to_module_connector/: this module's, and RLlib's per-agent MeanStdFilter of
# runs written before issue 27's fix (they still load, with their per-agent statistics).
FILTER_DIR, LEGACY_FILTER_DIR = "SharedMeanStdFilter", "MeanStdFilter"


class RLlibPolicy:
    """The shared RLModule of an RLlib run acting for all B x N agents (deterministic: the
    mean of its Gaussian, clipped to [-1, 1]).

    Observations go through the run's frozen observation statistics, as in training: mean
    and std (obs_dim,), one normalization for every agent (SharedMeanStdFilter), or
    (N, obs_dim), one per agent, for a run written before issue 27's fix. The actor reads
    only the local observation, so the policy runs from calt_env.evaluation.rollout's
    (B, N, obs_dim) arrays (decentralized execution).
    """

    def __init__(
        self, module, mean: np.ndarray, std: np.ndarray, clip: float | None, n_agents: int
    ) -> None:
        import torch

        self.module, self.torch = module, torch
        self.mean, self.std, self.clip = mean, std, clip  # (obs_dim,) or (N, obs_dim) each
        self.n_agents = n_agents
        self.local_dim = mean.shape[-1]
        self.full_dim = int(module.observation_space.shape[0])
        self.spec = None

    def reset(self, spec, n_envs: int, seed: int | None = None) -> None:
        if spec.obs_dim != self.local_dim or spec.n_agents != self.n_agents:
            raise ValueError(
                f"policy trained on N = {self.n_agents}, obs_dim = {self.local_dim}; "
                f"got N = {spec.n_agents}, obs_dim = {spec.obs_dim}"
            )
        self.spec, self.n_envs = spec, n_envs

    def reset_envs(self, mask: np.ndarray) -> None:  # memoryless
        pass

    def normalize(self, obs: np.ndarray) -> np.ndarray:
        """(B, N, obs_dim) local observations as the module saw them in training:
        clip((obs - mean) / std, -clip, clip)."""
        x = (np.asarray(obs, dtype=np.float64) - self.mean) / self.std
        return np.clip(x, -self.clip, self.clip) if self.clip else x

    def act(self, obs: np.ndarray) -> np.ndarray:
        from ray.rllib.core.columns import Columns

        x = self.normalize(obs)
        B, N, _ = x.shape
        flat = np.zeros((B * N, self.full_dim), dtype=np.float32)
        flat[:, : self.local_dim] = x.reshape(B * N, -1)  # the actor reads only this slice
        with self.torch.no_grad():
            out = self.module.forward_inference({Columns.OBS: self.torch.from_numpy(flat)})
        logits = out[Columns.ACTION_DIST_INPUTS].numpy()
        mean = logits[:, : logits.shape[1] // 2]
        return np.clip(mean.astype(float), -1.0, 1.0).reshape(B, N, -1)


def _filter_stats(filter_state: dict, agents: list[str], local_dim: int):
    """(mean, std, clip) of an observation filter's state, the local slice only: (obs_dim,)
    each for SharedMeanStdFilter's single entry, (N, obs_dim) for a per-agent MeanStdFilter's
    (runs written before issue 27's fix). std has RLlib's SMALL_NUMBER added, as the filter
    divides by it."""
    from ray.rllib.utils.filter import RunningStat
    from ray.rllib.utils.numpy import SMALL_NUMBER

    from train.rllib_module import SharedMeanStdFilter

    shared = SharedMeanStdFilter.KEY in filter_state
    keys = [SharedMeanStdFilter.KEY] if shared else agents
    means, stds = [], []
    for key in keys:
        (stats,) = filter_state[key]["running_stats"]
        rs = RunningStat.from_state(stats)
        means.append(np.asarray(rs.mean, dtype=np.float64)[:local_dim])
        stds.append(np.asarray(rs.std, dtype=np.float64)[:local_dim] + SMALL_NUMBER)
    mean, std = np.stack(means), np.stack(stds)
    if shared:
        mean, std = mean[0], std[0]
    return mean, std, filter_state[keys[0]]["clip_by_value"]


def _policy(module, filter_state: dict, env_config: dict) -> RLlibPolicy:
    import calt_env
    from train.ppo import as_tuples

    par = calt_env.parallel_env(env_config["scenario"], **as_tuples(env_config["overrides"]))
    mean, std, clip = _filter_stats(filter_state, par.possible_agents, par.task_spec.obs_dim)
    return RLlibPolicy(module, mean, std, clip, len(par.possible_agents))


def policy_from_algorithm(algorithm) -> RLlibPolicy:
    """The RLlibPolicy of a live Algorithm: its learner's module, and the filter statistics
    of its local env runner (synchronized with the remote ones after every iteration, and
    the ones a checkpoint stores)."""
    from ray.rllib.core import COMPONENT_ENV_TO_MODULE_CONNECTOR

    module = algorithm.get_module(MODULE_ID)
    runner = algorithm.env_runner_group.local_env_runner
    pipeline = runner.get_state(components=COMPONENT_ENV_TO_MODULE_CONNECTOR)
    (stats,) = [v for k, v in pipeline[COMPONENT_ENV_TO_MODULE_CONNECTOR].items() if "MeanStd" in k]
    return _policy(module, stats, algorithm.config.env_config)


def load_rllib_policy(run_dir: Path | str) -> RLlibPolicy:
    """The calt_env Policy of a run folder written by train_rllib (no Ray cluster needed):
    the shared RLModule and the observation statistics restored from the run's last
    checkpoint (a run written before issue 27's fix: its per-agent MeanStdFilter's).
    `policy.run` holds run.json and `policy.env_overrides` the config overrides its
    observations need, as train.ppo's load_policy gives them.

        policy = load_rllib_policy("runs/m")
        record = rollout(policy, policy.run["scenario"], seed=0, n_envs=10,
                         **policy.env_overrides)
    """
    from gymnasium import spaces
    from ray.rllib.connectors.env_to_module import MeanStdFilter
    from ray.rllib.core.rl_module.rl_module import RLModule

    import calt_env
    from train.ppo import as_tuples
    from train.rllib_module import SharedMeanStdFilter

    run_dir = Path(run_dir).resolve()  # RLlib reads a relative checkpoint path as a bad URI
    run = json.loads((run_dir / "run.json").read_text())
    ckpt = run_dir / run["checkpoint"]
    module = RLModule.from_checkpoint(ckpt / "learner_group" / "learner" / "rl_module" / MODULE_ID)
    module.eval()
    agents = calt_env.parallel_env(run["scenario"], **as_tuples(run["overrides"])).possible_agents
    space = spaces.Dict({a: module.observation_space for a in agents})
    connectors = ckpt / "env_runner" / "env_to_module_connector"
    if (connectors / FILTER_DIR).is_dir():
        stats = SharedMeanStdFilter(input_observation_space=space)
        stats.restore_from_path(connectors / FILTER_DIR)
    else:
        # (MeanStdFilter(input_observation_space=...) fails in RLlib 2.61: the space is set
        # before clip_by_value; setting it afterwards works.)
        stats = MeanStdFilter(multi_agent=True)
        stats.input_observation_space = space
        stats.restore_from_path(connectors / LEGACY_FILTER_DIR)
    policy = _policy(module, stats.get_state(), run)
    policy.run, policy.env_overrides = run, as_tuples(run["overrides"])
    return policy
