"""A BenchMARL learner's settings (MarlSettings) and what they become: BenchMARL's algorithm,
model and experiment configs, the calt task of a setting, and SB3Knobs, the callback that
applies the two settings BenchMARL's configs have no field for (a decaying learning rate,
advantage normalization)."""

from __future__ import annotations

import copy
import math
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any

ALGORITHMS = ("mappo", "ippo", "masac")
ON_POLICY = ("mappo", "ippo")
LR_SCHEDULES = ("constant", "linear")
FROM_PPO_EXCLUDED = ("lr_schedule",)
# What the RL table's on-policy learners take from SB3's PPO beside its values: the
# learning rate's decay to 0 and per-minibatch advantage normalization (SB3's defaults;
# chosen on validation pilots of (d), docs/training.md "Why SB3's preprocessing and SB3's
# optimization").
ON_POLICY_AS_SB3 = {"lr_schedule": "linear", "normalize_advantage": True}
# MASAC's minibatch, frames: BenchMARL's off-policy default. With PPO's 1,024 agent-steps one
# SAC update took 47 ms here and one run of (b) at PPO's budget 80 min.
SAC_MINIBATCH = 128


@dataclass(frozen=True)
class MarlSettings:
    """A BenchMARL learner's hyperparameters. n_envs x n_steps frames (environment steps of
    all N agents) per rollout; epochs passes over it in minibatches of batch_size agent-steps
    (on-policy), or updates_per_rollout SAC updates of batch_size agent-steps (off-policy;
    None: BenchMARL's ratio, 1,000 updates per 6,000 frames). lr_schedule "linear": the
    learning rate decays to 0 over the budget as SB3's PPO schedule does (SB3Knobs);
    normalize_advantage: each minibatch's advantages standardized, as SB3's PPO does
    (on-policy learners; BenchMARL's ClipPPOLoss leaves them as they are)."""

    n_envs: int = 16
    n_steps: int = 256
    batch_size: int = 1024
    n_epochs: int = 10
    learning_rate: float = 3e-4
    gamma: float = 0.99
    gae_lambda: float = 0.95
    clip_range: float = 0.2
    ent_coef: float = 0.0
    max_grad_norm: float = 0.5
    net_width: int = 64
    net_depth: int = 2
    reward_scale: float = 1.0
    normalize: bool = True
    normalize_rewards: bool = True
    updates_per_rollout: int | None = None
    memory_size: int = 1_000_000
    lr_schedule: str = "constant"
    normalize_advantage: bool = False

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if value is None and f.name == "updates_per_rollout":
                continue
            if f.type in ("int", int, "int | None") and (
                isinstance(value, bool) or not isinstance(value, int) or value < 1
            ):
                raise ValueError(f"{f.name}: must be an integer >= 1, got {value!r}")
        if self.lr_schedule not in LR_SCHEDULES:
            raise ValueError(f"lr_schedule: one of {LR_SCHEDULES}, got {self.lr_schedule!r}")
        for name in ("normalize", "normalize_rewards", "normalize_advantage"):
            if not isinstance(getattr(self, name), bool):
                raise ValueError(f"{name}: must be True or False, got {getattr(self, name)!r}")
        for name in ("learning_rate", "clip_range", "max_grad_norm", "reward_scale"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise ValueError(f"{name}: must be finite and > 0, got {value!r}")
        if not (0.0 < self.gamma <= 1.0 and 0.0 < self.gae_lambda <= 1.0):
            raise ValueError("gamma, gae_lambda: must lie in (0, 1]")

    @classmethod
    def from_ppo(cls, ppo: dict[str, Any], **extra: Any) -> MarlSettings:
        """The settings of a MARL learner from a tuned PPO entry (train.ppo.PPOSettings
        fields; those BenchMARL lacks are dropped, and its lr_schedule, which is chosen for
        the MARL learners apart: FROM_PPO_EXCLUDED) and `extra` MarlSettings fields."""
        known = {f.name for f in fields(cls)} - set(FROM_PPO_EXCLUDED)
        return cls(**{**{k: v for k, v in ppo.items() if k in known}, **extra})


def table_settings(
    ppo: dict[str, Any], algorithm: str, n_agents: int, **extra: Any
) -> MarlSettings:
    """The settings the RL table trains `algorithm` with on a setting of n_agents agents
    whose tuned PPO entry is `ppo`: PPO's values where BenchMARL has the knob (from_ppo);
    MAPPO and IPPO also SB3's decay and advantage normalization (ON_POLICY_AS_SB3); MASAC
    BenchMARL's off-policy minibatch (SAC_MINIBATCH frames), its constant learning rate and
    update ratio; then `extra` fields over them."""
    if algorithm not in ALGORITHMS:
        raise ValueError(f"algorithm: must be one of {ALGORITHMS}, got {algorithm!r}")
    if algorithm in ON_POLICY:
        own: dict[str, Any] = dict(ON_POLICY_AS_SB3)
    else:
        own = {"batch_size": SAC_MINIBATCH * n_agents}
    return MarlSettings.from_ppo(ppo, **{**own, **extra})


def frames(agent_steps: int, n_agents: int) -> int:
    """BenchMARL's frames (environment steps) for a budget of agent-steps."""
    return agent_steps // n_agents


def benchmarl_configs(
    algorithm: str, hp: MarlSettings, n_agents: int, total_frames: int, out: Path
):
    """BenchMARL's algorithm, model and experiment configs for `hp`."""
    import torch
    from benchmarl.algorithms import IppoConfig, MappoConfig, MasacConfig
    from benchmarl.experiment import ExperimentConfig
    from benchmarl.models.mlp import MlpConfig

    if algorithm not in ALGORITHMS:
        raise ValueError(f"algorithm: must be one of {ALGORITHMS}, got {algorithm!r}")
    kind = {"mappo": MappoConfig, "ippo": IppoConfig, "masac": MasacConfig}[algorithm]
    algo = kind.get_from_yaml()
    if algorithm in ON_POLICY:
        algo.clip_epsilon, algo.entropy_coef, algo.lmbda = (
            hp.clip_range,
            hp.ent_coef,
            hp.gae_lambda,
        )
    model = MlpConfig.get_from_yaml()
    model.num_cells, model.activation_class = [hp.net_width] * hp.net_depth, torch.nn.Tanh
    rollout = hp.n_envs * hp.n_steps  # frames
    config = ExperimentConfig.get_from_yaml()
    config.max_n_frames = total_frames
    config.lr, config.gamma, config.clip_grad_val = hp.learning_rate, hp.gamma, hp.max_grad_norm
    minibatch = max(1, hp.batch_size // n_agents)  # frames: each holds every agent's step
    config.on_policy_collected_frames_per_batch = config.off_policy_collected_frames_per_batch = (
        rollout
    )
    config.on_policy_n_envs_per_worker = config.off_policy_n_envs_per_worker = hp.n_envs
    config.on_policy_n_minibatch_iters, config.on_policy_minibatch_size = hp.n_epochs, minibatch
    config.off_policy_n_optimizer_steps = hp.updates_per_rollout or max(1, rollout // 6)
    config.off_policy_train_batch_size, config.off_policy_memory_size = minibatch, hp.memory_size
    config.evaluation, config.render, config.loggers, config.create_json = False, False, [], False
    config.checkpoint_interval, config.checkpoint_at_end = 0, False
    config.save_folder = str(out)
    return algo, model, copy.deepcopy(model), config


def calt_task(scenario_task: str, hp: MarlSettings, max_steps: int | None = None):
    """The calt task (a CaltTask member's name, e.g. "SETTING_D") with hp's reward scale and
    normalization (the running return discounted by hp.gamma)."""
    from calt_env.benchmarl import CaltTask

    member = CaltTask[scenario_task]
    config = dict(member.get_from_yaml().config, reward_scale=hp.reward_scale,
                  normalize=hp.normalize, normalize_gamma=hp.gamma,
                  normalize_rewards=hp.normalize_rewards)  # fmt: skip
    if max_steps is not None:
        config["max_steps"] = max_steps
    return member.get_task(config)


class SB3Knobs:
    """A BenchMARL callback (duck-typed, as train.marl.ValidationCurve) for the settings
    BenchMARL's configs lack. lr_schedule "linear": after each collection (before its
    updates) every optimizer's learning rate is hp.learning_rate x (1 - frames so far /
    total frames), as SB3 sets progress_remaining after each rollout (the last update so
    runs at 0). normalize_advantage: the PPO losses standardize each minibatch's advantages
    (torchrl's ClipPPOLoss option, which BenchMARL hard-codes off)."""

    def __init__(self, hp: MarlSettings, total_frames: int) -> None:
        self.hp, self.total_frames = hp, total_frames
        self.experiment = None

    def __getstate__(self) -> dict[str, Any]:
        return {k: v for k, v in self.__dict__.items() if k != "experiment"}

    def __getattr__(self, name: str):
        if name.startswith("on_"):  # the hooks these knobs do not use
            return lambda *args, **kwargs: None
        raise AttributeError(name)

    def on_setup(self) -> None:
        """Turn advantage normalization on in every group's loss (normalize_advantage)."""
        if self.hp.normalize_advantage:
            for loss in self.experiment.losses.values():
                if not hasattr(loss, "normalize_advantage"):
                    raise ValueError("normalize_advantage: an on-policy (PPO) learner's option")
                loss.normalize_advantage = True

    def on_batch_collected(self, batch) -> None:
        """Set every optimizer's rate for the updates on this batch (lr_schedule "linear").
        BenchMARL has counted the batch's frames into experiment.total_frames already."""
        if self.hp.lr_schedule != "linear":
            return
        progress = 1.0 - self.experiment.total_frames / self.total_frames
        rate = self.hp.learning_rate * min(1.0, max(0.0, progress))
        for optimizers in self.experiment.optimizers.values():
            for optimizer in optimizers.values():
                for group in optimizer.param_groups:
                    group["lr"] = rate
