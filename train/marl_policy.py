"""A trained BenchMARL actor as a calt_env Policy: acting (ActorPolicy), saving it with its
observation statistics (PolicySaver), and rebuilding it from its run folder in any process
(load_policy).

policy.pt holds the actor's weights, the configs that rebuild it (algorithm, task,
hyperparameters) and the observation statistics it acts behind (a
SharedNormalization.snapshot(), None without normalization), as SB3 saves its VecNormalize.
"""

from __future__ import annotations

import json
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

from train.marl_settings import MarlSettings, benchmarl_configs, calt_task

POLICY_FILE = "policy.pt"


class ActorPolicy:
    """A BenchMARL actor (a TensorDictModule reading ("agents", "observation")) as a
    calt_env Policy: deterministic actions (B, N, 3) in [-1, 1] for observations (B, N, obs),
    standardized first with `normalization` (a SharedNormalization.snapshot(); None: as is)."""

    def __init__(self, actor, normalization: dict[str, Any] | None = None) -> None:
        self.actor, self.normalization = actor, normalization

    def reset(self, spec, n_envs: int, seed: int | None = None) -> None:
        self.n_envs = n_envs

    def act(self, obs: np.ndarray) -> np.ndarray:
        import torch
        from tensordict import TensorDict
        from torchrl.envs.utils import ExplorationType, set_exploration_type

        if self.normalization is not None:
            from calt_env.normalization import normalize_observation

            obs = normalize_observation(obs, self.normalization)
        x = torch.as_tensor(np.asarray(obs, dtype=np.float32))
        td = TensorDict({("agents", "observation"): x}, batch_size=[x.shape[0]])
        with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
            action = self.actor(td).get(("agents", "action"))
        return np.clip(action.numpy().astype(float), -1.0, 1.0)


def actor_of(experiment):
    """The experiment's policy without its exploration layers: what acts deterministically."""
    return experiment.policy


def find_normalization(experiment):
    """The SharedNormalization of the experiment's collecting env (the transform itself,
    whose statistics keep changing while it trains), None without one. Read it before
    Experiment.run: closing the collector at the end of run deletes its env."""
    from calt_env.normalization import SharedNormalization

    collector = getattr(experiment, "collector", None)
    transform = getattr(getattr(collector, "env", None), "transform", None)
    for t in [] if transform is None else list(transform):
        if isinstance(t, SharedNormalization):
            return t
    return None


class NoStats:
    """The observation statistics of a BenchMARL actor for train.curve.Selection, which
    saves a model's beside it: none here (PolicySaver keeps them in policy.pt)."""

    def save(self, path: str) -> None:
        pass


class PolicySaver:
    """Offers an experiment's actor to train.curve.Selection as a model with `save`: the
    actor's weights with the statistics of `normalization` (a SharedNormalization, None:
    none) at the moment of saving."""

    def __init__(self, experiment, normalization=None) -> None:
        self.experiment, self.normalization = experiment, normalization

    def save(self, path: Path, extra: dict[str, Any] | None = None) -> None:
        import torch

        path = Path(path).with_name(POLICY_FILE) if path.name == "model.zip" else Path(path)
        stats = None if self.normalization is None else self.normalization.snapshot()
        torch.save({**(extra or {}), "state": actor_of(self.experiment).state_dict(),
                    "normalization": stats}, path)  # fmt: skip


def load_policy(run_dir: Path | str) -> ActorPolicy:
    """The kept actor of a train.marl run as a calt_env Policy, rebuilt in this process from
    its configs (a BenchMARL Experiment of 1 environment, never run) and its saved weights.
    `policy.run` holds run.json and `policy.env_overrides` the setting's overrides."""
    import torch
    from benchmarl.experiment import Experiment

    from train.ppo_runs import as_tuples

    run_dir = Path(run_dir)
    if not (run_dir / "run.json").is_file() or not (run_dir / POLICY_FILE).is_file():
        raise ValueError(f"run: {run_dir} is not a train.marl run folder (no run.json/policy.pt)")
    run = json.loads((run_dir / "run.json").read_text())
    saved = torch.load(run_dir / POLICY_FILE, weights_only=False)
    hp = MarlSettings(
        **{"normalize": False, "normalize_rewards": False, **saved["hyperparameters"]}
    )  # fmt: skip (older runs: off)
    n_agents = run["overrides"].get("n_agents", 2)
    with tempfile.TemporaryDirectory() as scratch:
        algo, model, critic, config = benchmarl_configs(
            saved["algorithm"], hp, n_agents, hp.n_steps, Path(scratch)
        )
        config.on_policy_n_envs_per_worker = config.off_policy_n_envs_per_worker = 1
        config.off_policy_memory_size = 1
        config.max_n_frames = config.on_policy_collected_frames_per_batch  # one, never run
        experiment = Experiment(
            task=calt_task(saved["task"], hp, max_steps=2), algorithm_config=algo,
            model_config=model, critic_model_config=critic, seed=0, config=config,
        )  # fmt: skip
        actor = actor_of(experiment)
        actor.load_state_dict(saved["state"])
        experiment.close()
    policy = ActorPolicy(actor, saved.get("normalization"))
    policy.run = run
    policy.env_overrides = as_tuples(run["overrides"])
    return policy
