"""train.rllib's hyperparameters as data: one validated, frozen `RLlibSettings`.

    from train.rllib_settings import RLlibSettings
    settings = RLlibSettings.from_dict({"lr": 3e-4, "minibatch": 256})  # the rest: defaults
    train_rllib("ippo", "paper-5.1", "runs/i", settings=settings)

The defaults follow the recipe of MAPPO (Yu et al. 2022, "The Surprising Effectiveness of PPO
in Cooperative Multi-Agent Games", its section 5 suggestions and appendix tables): few epochs,
large minibatches, gamma 0.99, GAE lambda 0.95, clip 0.2, a normalized value target. Each
field's note says where its default comes from. Where RLlib 2.61 lacks a piece of that recipe
(value normalization), the note says what stands in for it.

Fields (RLlib name in brackets where the name differs):

| field           | default  | unit, allowed range           | RLlib's PPOConfig option      |
|-----------------|----------|-------------------------------|-------------------------------|
| env_runners     | 1        | processes, >= 0 (0: driver)   | num_env_runners               |
| envs_per_runner | 1        | environments, >= 1            | num_envs_per_env_runner       |
| batched         | False    | bool                          | env_runner_cls                |
| train_batch     | 2048     | env-steps per update, >= 1    | train_batch_size_per_learner  |
| minibatch       | 2048     | agent-steps, 1..train_batch   | minibatch_size                |
| epochs          | 10       | passes per update, >= 1       | num_epochs                    |
| lr              | 5e-4     | > 0                           | lr                            |
| gamma           | 0.99     | (0, 1]                        | gamma                         |
| lambda_         | 0.95     | [0, 1]                        | lambda_                       |
| clip_param      | 0.2      | > 0                           | clip_param                    |
| vf_loss_coeff   | 0.5      | >= 0                          | vf_loss_coeff                 |
| entropy_coeff   | 0.0      | >= 0                          | entropy_coeff                 |
| grad_clip       | 0.5      | > 0 (global norm)             | grad_clip                     |
| reward_scale    | 0.01     | > 0 (rewards x it)            | - (train.rllib's env wrapper) |
| hiddens         | (64, 64) | units per layer, each >= 1    | - (the RLModule's MLPs)       |
| log_std_init    | -1.0     | finite                        | - (the RLModule's log std)    |

No Ray import: a benchmark driver may build and check settings without the `rllib` extra.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field, fields
from typing import Any

INT_MIN = {"env_runners": 0, "envs_per_runner": 1, "train_batch": 1, "minibatch": 1, "epochs": 1}
POSITIVE = ("lr", "clip_param", "grad_clip", "reward_scale")
NON_NEGATIVE = ("vf_loss_coeff", "entropy_coeff")


@dataclass(frozen=True)
class RLlibSettings:
    """The hyperparameters of one train.rllib run (the sampling layout included). Every
    field is checked on construction; ValueError names the field and its allowed range."""

    env_runners: int = field(
        default=1,
        metadata={"help": "env runner processes; 0 samples in the driver (train.rllib's "
                  "original default; the RLlib benchmark runs used 0: one core per run)"},
    )  # fmt: skip
    envs_per_runner: int = field(
        default=1, metadata={"help": "environments per env runner (train.rllib's original)"}
    )
    batched: bool = field(
        default=False,
        metadata={"help": "step each runner's environments as one TransportBatch "
                  "(train.rllib_batched) instead of RLlib's loop over copies; same samples"},
    )  # fmt: skip
    train_batch: int = field(
        default=2048,
        metadata={"help": "env-steps per PPO update (the RLlib benchmark runs' value; "
                  "MAPPO's batches are of this size, e.g. 128 rollout threads x 25 steps "
                  "on MPE)"},
    )  # fmt: skip
    minibatch: int = field(
        default=2048,
        metadata={"help": "agent-steps per minibatch of the shared module, <= train_batch "
                  "(RLlib's rule). The module gets N x train_batch agent-steps, so the "
                  "default makes N minibatches per epoch, 2 on paper-5.1: MAPPO's 'avoid "
                  "splitting the data' (1 minibatch on MPE, 1-2 on SMAC)"},
    )  # fmt: skip
    epochs: int = field(
        default=10,
        metadata={"help": "passes over each batch (MAPPO: 15 on easy tasks, 10 on most "
                  "SMAC maps, 5 on hard ones)"},
    )  # fmt: skip
    lr: float = field(
        default=5e-4, metadata={"help": "Adam learning rate, constant (MAPPO's SMAC value)"}
    )
    gamma: float = field(default=0.99, metadata={"help": "discount (MAPPO; SB3)"})
    lambda_: float = field(default=0.95, metadata={"help": "GAE lambda (MAPPO; SB3)"})
    clip_param: float = field(
        default=0.2, metadata={"help": "PPO ratio clip (MAPPO: 0.2 or less; SB3)"}
    )
    vf_loss_coeff: float = field(
        default=0.5,
        metadata={"help": "value-loss weight (SB3's, as train.ppo; MAPPO trains its "
                  "critic with an optimizer of its own)"},
    )  # fmt: skip
    entropy_coeff: float = field(
        default=0.0,
        metadata={"help": "entropy bonus (SB3's for continuous actions; MAPPO's 0.01 is "
                  "for its discrete ones)"},
    )  # fmt: skip
    grad_clip: float = field(
        default=0.5,
        metadata={"help": "global gradient-norm clip over actor and critic (SB3's, as "
                  "train.ppo; MAPPO clips each network at 10)"},
    )  # fmt: skip
    reward_scale: float = field(
        default=0.01,
        metadata={"help": "multiplies every reward. Stands in for MAPPO's value "
                  "normalization, which RLlib 2.61's PPO lacks: a termination costs "
                  "thousands (benchmark setting (b), 50k agent-steps: IPPO's validation "
                  "return -81 with 0.01, about -340 with 1)"},
    )  # fmt: skip
    hiddens: tuple[int, ...] = field(
        default=(64, 64),
        metadata={"help": "units per hidden layer of actor and critic, tanh (SB3's "
                  "MlpPolicy, as train.ppo; MAPPO's hidden size is 64 too)"},
    )  # fmt: skip
    log_std_init: float = field(
        default=-1.0,
        metadata={"help": "initial log std of the actions' Gaussian (train.rllib_module."
                  "LOG_STD_INIT: train/hyperparameters.json's tuned train.ppo value)"},
    )  # fmt: skip

    def __post_init__(self) -> None:
        for name, low in INT_MIN.items():
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < low:
                raise ValueError(f"{name}: must be an integer >= {low}, got {value!r}")
        if self.minibatch > self.train_batch:
            raise ValueError(
                f"minibatch: must lie in [1, train_batch = {self.train_batch}] (RLlib's "
                f"rule), got {self.minibatch}"
            )
        if not isinstance(self.batched, bool):
            raise ValueError(f"batched: must be True or False, got {self.batched!r}")
        for name in ("lr", "gamma", "lambda_", "clip_param", "vf_loss_coeff",
                     "entropy_coeff", "grad_clip", "reward_scale", "log_std_init"):  # fmt: skip
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                raise ValueError(f"{name}: must be a number, got {value!r}")
            if not math.isfinite(value):
                raise ValueError(f"{name}: must be finite, got {value!r}")
            object.__setattr__(self, name, float(value))
        for name in POSITIVE:
            if not getattr(self, name) > 0.0:
                raise ValueError(f"{name}: must be > 0, got {getattr(self, name)!r}")
        for name in NON_NEGATIVE:
            if not getattr(self, name) >= 0.0:
                raise ValueError(f"{name}: must be >= 0, got {getattr(self, name)!r}")
        if not 0.0 < self.gamma <= 1.0:
            raise ValueError(f"gamma: must lie in (0, 1], got {self.gamma!r}")
        if not 0.0 <= self.lambda_ <= 1.0:
            raise ValueError(f"lambda_: must lie in [0, 1], got {self.lambda_!r}")
        hiddens = self.hiddens
        if (
            not isinstance(hiddens, (tuple, list))
            or not hiddens
            or any(isinstance(h, bool) or not isinstance(h, int) or h < 1 for h in hiddens)
        ):
            raise ValueError(
                f"hiddens: must be a non-empty sequence of integers >= 1, got {hiddens!r}"
            )
        object.__setattr__(self, "hiddens", tuple(hiddens))  # a JSON list becomes a tuple

    @classmethod
    def from_dict(cls, values: dict[str, Any]) -> RLlibSettings:
        """Settings from a dict of field values (the rest: defaults); ValueError names any
        unknown key and lists the known ones."""
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(values) - known)
        if unknown:
            raise ValueError(f"unknown RLlib setting(s) {unknown}; known: {sorted(known)}")
        return cls(**values)

    def replace(self, **changes: Any) -> RLlibSettings:
        """A copy with `changes` applied, checked as from_dict checks them."""
        return RLlibSettings.from_dict({**asdict(self), **changes})

    def as_dict(self) -> dict[str, Any]:
        """The fields as a JSON-ready dict (hiddens as a list), as run.json stores them."""
        out = asdict(self)
        out["hiddens"] = list(self.hiddens)
        return out


def resolve_settings(
    settings: RLlibSettings | dict[str, Any] | None, **changes: Any
) -> RLlibSettings:
    """RLlibSettings from `settings` (None: the defaults; a dict: from_dict), with the field
    values `changes` (train_rllib's keyword form, e.g. lr=3e-4) applied on top."""
    if settings is None:
        base = RLlibSettings()
    elif isinstance(settings, RLlibSettings):
        base = settings
    elif isinstance(settings, dict):
        base = RLlibSettings.from_dict(settings)
    else:
        raise ValueError(
            f"settings: must be an RLlibSettings, a dict or None, got {type(settings).__name__}"
        )
    return base.replace(**changes) if changes else base
