"""PPO's settings for the SB3 learners: the hyperparameters, the learning-rate schedule, the
memory options and the model they build (train/ppo.py trains it).

Memory: an unknown mass needs integral action, which a memoryless policy lacks.
  "integral"  observes int (x_i' - v_d) dt (observe_velocity_error_integral=True);
  "recurrent" RecurrentPPO (sb3-contrib) with an LSTM policy.
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields
from typing import Any

MEMORY = ("none", "integral", "recurrent")


@dataclass
class PPOSettings:
    """PPO's hyperparameters (SB3 names). The defaults were measured to beat SB3's on this
    task: with a fixed learning rate and log_std 0 the policy's std collapsed while the clip
    fraction climbed and the return degraded with more budget (docs/benchmarks.md)."""

    n_envs: int = field(default=16, metadata={"help": "environments (x N agents = entries)"})
    n_steps: int = field(default=256, metadata={"help": "rollout steps per entry and update"})
    batch_size: int = field(default=1024, metadata={"help": "minibatch size (agent-steps)"})
    n_epochs: int = field(default=10, metadata={"help": "passes over each rollout"})
    learning_rate: float = field(default=3e-4, metadata={"help": "initial learning rate"})
    lr_schedule: str = field(
        default="linear", metadata={"help": "'linear' (decays to 0) or 'constant'"}
    )
    gamma: float = field(default=0.99, metadata={"help": "discount"})
    gae_lambda: float = field(default=0.95, metadata={"help": "GAE lambda"})
    clip_range: float = field(default=0.2, metadata={"help": "PPO clip range"})
    ent_coef: float = field(default=0.0, metadata={"help": "entropy bonus"})
    vf_coef: float = field(default=0.5, metadata={"help": "value-loss weight"})
    max_grad_norm: float = field(default=0.5, metadata={"help": "gradient clip"})
    log_std_init: float = field(default=-2.0, metadata={"help": "initial log std of actions"})
    net_width: int = field(default=64, metadata={"help": "units per hidden layer"})
    net_depth: int = field(default=2, metadata={"help": "hidden layers (actor and critic)"})
    lstm_hidden_size: int = field(default=64, metadata={"help": "LSTM units (recurrent)"})

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if f.type in ("int", int) and (not isinstance(value, int) or value < 1):
                raise ValueError(f"{f.name}: must be an integer >= 1, got {value!r}")
        if self.lr_schedule not in ("linear", "constant"):
            raise ValueError(f"lr_schedule: 'linear' or 'constant', got {self.lr_schedule!r}")
        for name in ("learning_rate", "clip_range", "max_grad_norm"):
            if not getattr(self, name) > 0.0:
                raise ValueError(f"{name}: must be > 0, got {getattr(self, name)!r}")
        if not (0.0 < self.gamma <= 1.0 and 0.0 < self.gae_lambda <= 1.0):
            raise ValueError("gamma, gae_lambda: must lie in (0, 1]")

    @classmethod
    def from_dict(cls, values: dict[str, Any]) -> PPOSettings:
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(values) - known)
        if unknown:
            raise ValueError(f"unknown PPO setting(s) {unknown}; known: {sorted(known)}")
        return cls(**values)


def env_overrides(overrides: dict[str, Any], memory: str) -> dict[str, Any]:
    """The config overrides of a run, with the memory option's observation switched on."""
    if memory not in MEMORY:
        raise ValueError(f"memory: must be one of {MEMORY}, got {memory!r}")
    out = dict(overrides)
    if memory == "integral":
        out["observe_velocity_error_integral"] = True
    return out


class LinearDecay:
    """A learning rate decaying linearly from `initial` to 0 over the budget, never below 0.

    SB3 calls it with progress_remaining = 1 - num_timesteps / total_timesteps, computed after
    each rollout. A budget that is not a multiple of the rollout ends with num_timesteps above
    the total, so the raw `initial * progress` turns negative on the last update (Adam would
    then climb the loss); the progress is clamped to [0, 1] here. A class, not a lambda, so a
    saved model.zip names what it ran.
    """

    def __init__(self, initial: float) -> None:
        self.initial = float(initial)

    def __call__(self, progress_remaining: float) -> float:
        return self.initial * min(1.0, max(0.0, float(progress_remaining)))

    def __repr__(self) -> str:
        return f"LinearDecay({self.initial:g})"


def build_model(memory: str, venv, seed: int, tb_log: str | None, hp: PPOSettings):
    """PPO (MlpPolicy) or RecurrentPPO (an LSTM policy) with the settings hp."""
    lr = hp.learning_rate
    schedule = LinearDecay(lr) if hp.lr_schedule == "linear" else lr
    layers = [hp.net_width] * hp.net_depth
    policy_kwargs: dict[str, Any] = dict(
        log_std_init=hp.log_std_init, net_arch=dict(pi=layers, vf=layers)
    )
    common = dict(
        n_steps=hp.n_steps,
        batch_size=min(hp.batch_size, hp.n_steps * venv.num_envs),
        n_epochs=hp.n_epochs,
        learning_rate=schedule,
        gamma=hp.gamma,
        gae_lambda=hp.gae_lambda,
        clip_range=hp.clip_range,
        ent_coef=hp.ent_coef,
        vf_coef=hp.vf_coef,
        max_grad_norm=hp.max_grad_norm,
        seed=seed,
        tensorboard_log=tb_log,
        verbose=0,
        device="cpu",
    )
    if memory == "recurrent":
        from sb3_contrib import RecurrentPPO

        from train.policies import FastLstmPolicy

        policy_kwargs["lstm_hidden_size"] = hp.lstm_hidden_size
        return RecurrentPPO(FastLstmPolicy, venv, policy_kwargs=policy_kwargs, **common)
    from stable_baselines3 import PPO

    return PPO("MlpPolicy", venv, policy_kwargs=policy_kwargs, **common)


def check_run_inputs(scenario: str, memory: str, overrides: dict[str, Any]) -> dict[str, Any]:
    """The env overrides of a run, after checking that they build a config (ValueError
    naming the problem otherwise): nothing is written before this passes."""
    from calt_env import scenarios

    env_kw = env_overrides(overrides, memory)
    scenarios.make(scenario, **env_kw)
    return env_kw
