"""Train SB3 PPO with one policy shared by every agent, on the batched per-agent VecEnv.

    python -m train.ppo --scenario paper-5.1 --timesteps 500000 --seed 0 --out runs/a
    python -m train.ppo --setting b --memory integral --seed 0 --out runs/b
    python -m train.ppo --out runs/m --set "payload_mass=(0.2, 2.0)" --learning-rate 1e-4

Writes into --out: model.zip, vecnormalize.pkl (the observation statistics the model needs),
run.json (everything needed to rebuild the env and rerun), eval.csv (the learning curve:
calt_env.evaluation metrics at every evaluation), checkpoints/, tb/ (TensorBoard).
Timesteps count agent-steps (entries of the VecEnv). torch uses 1 thread by default: on a
2-core machine two threads collapse when another process holds a core.

Memory: an unknown mass needs integral action, which a memoryless policy lacks.
  --memory integral  observes int (x_i' - v_d) dt (observe_velocity_error_integral=True);
  --memory recurrent RecurrentPPO (sb3-contrib) with an LSTM policy.
A trained run acts again with train.ppo.load_policy(run_dir) (model + its VecNormalize
statistics; PPO.load alone would act on unnormalized observations).

Why one module of about 500 lines (settings, trainer, loader, CLI): the RL table's stored runs
are reusable only while the training-code hash (train/provenance.py, this file's syntax tree
among others) is unchanged, so moving its code retrains all 80 runs; it is split at the next
change that retrains them anyway.
"""

from __future__ import annotations

import argparse
import ast
import json
import shutil
import time
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path
from typing import Any

import numpy as np

from train.curve import SELECTIONS, Selection, make_eval_callback, policy_of
from train.protocol import TEST_SEED, VALIDATION_SEED

MEMORY = ("none", "integral", "recurrent")
EVAL_SEED = TEST_SEED  # the held-out episodes: never used while training or tuning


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


def parse_overrides(items: list[str]) -> dict[str, Any]:
    """KEY=VALUE pairs; VALUE is a Python literal (numbers, tuples, strings)."""
    out = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or not key:
            raise ValueError(f"--set: expected KEY=VALUE, got {item!r}")
        try:
            out[key] = ast.literal_eval(value)
        except (ValueError, SyntaxError):
            out[key] = value  # a bare string such as a contact model name
    return out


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


def train(
    scenario: str,
    timesteps: int,
    seed: int,
    out: Path | str,
    memory: str = "none",
    overrides: dict[str, Any] | None = None,
    hp: PPOSettings | dict[str, Any] | None = None,
    threads: int = 1,
    eval_freq: int = 50_000,
    eval_episodes: int = 32,
    eval_seed: int = VALIDATION_SEED,
    checkpoint_freq: int = 100_000,
    progress_bar: bool = True,
    log=None,
    on_eval=None,
    n_envs: int | None = None,
    n_steps: int | None = None,
    residual: dict[str, Any] | None = None,
    select: str = "last",
) -> dict[str, Any]:
    """Train one model and write the run folder; returns the contents of run.json.

    hp: PPOSettings (or a dict of its fields); n_envs / n_steps override its fields.
    residual: train.residual.ResidualSettings fields: the policy learns a residual on the
    adaptive law (train/residual.py) instead of the whole action; None: the whole action.
    The learning curve (eval.csv) is evaluated on the `eval_seed` episodes (the validation
    set), never on the held-out TEST_SEED ones. log: a callable taking a progress line;
    on_eval(timesteps, summary) -> False stops training early. select: the model the run
    keeps as model.zip (train.curve.SELECTIONS): "last", or "best" on the validation curve
    (the final model is then also kept, as last_model.zip / last_vecnormalize.pkl).
    """
    import numba
    import torch
    from stable_baselines3.common.callbacks import CallbackList, CheckpointCallback
    from stable_baselines3.common.vec_env import VecNormalize

    import calt_env

    hp = hp if isinstance(hp, PPOSettings) else PPOSettings.from_dict(dict(hp or {}))
    if n_envs is not None or n_steps is not None:
        hp = PPOSettings(
            **{**asdict(hp), "n_envs": n_envs or hp.n_envs, "n_steps": n_steps or hp.n_steps}
        )
    out = Path(out)  # docs/training.md passes a str
    selection = Selection(select, out / "best")
    if seed in (eval_seed, TEST_SEED):
        raise ValueError(f"seed: {seed} is an evaluation seed; training seeds must differ")
    env_kw = check_run_inputs(scenario, memory, overrides or {})
    from train.provenance import provenance

    origin = provenance(scenario, env_kw)  # before training: the code that trains
    residual_settings = None
    if residual is not None:
        from train.residual import ResidualSettings

        residual_settings = ResidualSettings.from_dict(dict(residual))
        if memory == "recurrent":
            raise ValueError("residual: a residual on the adaptive law is trained with PPO")
    torch.set_num_threads(threads)
    numba.set_num_threads(min(threads, numba.config.NUMBA_NUM_THREADS))  # the env kernel too
    out.mkdir(parents=True, exist_ok=True)
    (out / "eval.csv").unlink(missing_ok=True)
    venv = calt_env.make_vec_env(scenario, n_envs=hp.n_envs, seed=seed, **env_kw)
    if residual_settings is not None:
        from train.residual import make_residual_vec_env

        venv = make_residual_vec_env(venv, residual_settings)
    # Rewards are not clipped after normalizing: a termination costs the rest of the
    # episode at the reward floor, and clipping it would make ending early look cheap.
    # make_vec_env reports Monitor's episode statistics itself (no VecMonitor needed).
    venv = VecNormalize(venv, norm_obs=True, norm_reward=True, gamma=hp.gamma, clip_reward=np.inf)
    model = build_model(memory, venv, seed, str(out / "tb"), hp)
    callbacks = CallbackList(
        [
            CheckpointCallback(
                save_freq=max(1, checkpoint_freq // venv.num_envs),
                save_path=str(out / "checkpoints"),
                save_vecnormalize=True,
            ),
            make_eval_callback(
                scenario, env_kw, eval_freq, eval_episodes, out / "eval.csv", eval_seed,
                timesteps, log, on_eval, residual_settings, selection,
            ),
        ]
    )  # fmt: skip
    start = time.perf_counter()
    model.learn(
        total_timesteps=timesteps,
        callback=callbacks,
        progress_bar=progress_bar and _has_progress_bar(),
    )
    wall = time.perf_counter() - start
    keep_selected(model, venv, out, selection)
    run = {
        "scenario": scenario,
        "overrides": overrides or {},
        "memory": memory,
        "seed": seed,
        "eval_seed": eval_seed,
        "test_seed": TEST_SEED,
        "timesteps": int(model.num_timesteps),
        "n_envs": hp.n_envs,
        "n_steps": hp.n_steps,
        "hyperparameters": asdict(hp),
        "residual": None if residual_settings is None else residual_settings.as_dict(),
        "selected": selection.as_dict(model.num_timesteps),
        "threads": threads,
        "provenance": origin,
        "wall_clock_s": round(wall, 2),
        "fps": round(model.num_timesteps / wall, 1),
    }
    (out / "run.json").write_text(json.dumps(run, indent=2, default=_jsonable))
    return run


def keep_selected(model, venv, out: Path, selection: Selection) -> None:
    """Write the kept model as out/model.zip and out/vecnormalize.pkl: the final one
    ("last"), or the best evaluated one ("best"), the final one then beside it as
    last_model.zip and last_vecnormalize.pkl."""
    if selection.rule == "last" or selection.timesteps < 0:  # no finite validation return
        selection.rule = "last"
        model.save(out / "model.zip")
        venv.save(str(out / "vecnormalize.pkl"))
        return
    model.save(out / "last_model.zip")
    venv.save(str(out / "last_vecnormalize.pkl"))
    for name in ("model.zip", "vecnormalize.pkl"):
        shutil.move(selection.folder / name, out / name)
    selection.folder.rmdir()


def load(run_dir: Path):
    """(model, normalizer, run) of a run folder; the normalizer is frozen for evaluation."""
    from stable_baselines3.common.vec_env import VecNormalize

    import calt_env

    run_dir = Path(run_dir)
    if not (run_dir / "run.json").is_file() or not (run_dir / "model.zip").is_file():
        raise ValueError(f"run: {run_dir} is not a train.ppo run folder (no run.json/model.zip)")
    run = json.loads((run_dir / "run.json").read_text())
    env_kw = env_overrides(as_tuples(run["overrides"]), run["memory"])
    if run["memory"] == "recurrent":
        from sb3_contrib import RecurrentPPO

        model = RecurrentPPO.load(run_dir / "model.zip", device="cpu")
    else:
        from stable_baselines3 import PPO

        model = PPO.load(run_dir / "model.zip", device="cpu")
    venv = calt_env.make_vec_env(run["scenario"], n_envs=1, **env_kw)
    if run.get("residual") is not None:
        from train.residual import ResidualSettings, make_residual_vec_env

        venv = make_residual_vec_env(venv, ResidualSettings.from_dict(run["residual"]))
    normalizer = VecNormalize.load(str(run_dir / "vecnormalize.pkl"), venv)
    normalizer.training, normalizer.norm_reward = False, False
    return model, normalizer, run


def load_policy(run_dir: Path):
    """A trained run ready to act: a calt_env Policy (train.policies.ModelPolicy) with the
    model and its frozen observation statistics. `policy.run` holds run.json, and
    `policy.env_overrides` the config overrides its observations need.

        policy = load_policy("runs/a")
        record = rollout(policy, policy.run["scenario"], seed=0, n_envs=10,
                         **policy.env_overrides)
    """
    model, normalizer, run = load(run_dir)
    residual = run.get("residual")
    if residual is not None:
        from train.residual import ResidualSettings

        residual = ResidualSettings.from_dict(residual)
    policy = policy_of(model, normalizer, residual)
    policy.run = run
    policy.env_overrides = env_overrides(as_tuples(run["overrides"]), run["memory"])
    return policy


def as_tuples(value):
    """JSON turns tuples into lists; config ranges want tuples back."""
    if isinstance(value, dict):
        return {k: as_tuples(v) for k, v in value.items()}
    if isinstance(value, list):
        return tuple(as_tuples(v) for v in value)
    return value


def _jsonable(value):
    if isinstance(value, np.generic):
        return value.item()
    raise TypeError(f"not JSON serializable: {value!r}")


def _has_progress_bar() -> bool:
    try:
        import rich  # noqa: F401
        import tqdm  # noqa: F401
    except ImportError:
        return False
    return True


def add_overrides_argument(parser: argparse.ArgumentParser) -> None:
    """--set KEY=VALUE (repeatable) into args.overrides, for parse_overrides."""
    parser.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="a TransportConfig override, a Python literal (repeatable)",
    )


def add_ppo_arguments(parser: argparse.ArgumentParser) -> None:
    """One --flag per PPOSettings field (default: the tuned value for --setting, else the
    field's default)."""
    group = parser.add_argument_group("PPO hyperparameters (defaults: PPOSettings)")
    for f in fields(PPOSettings):
        kind = {"int": int, "float": float, "str": str}[str(f.type)]
        group.add_argument(
            "--" + f.name.replace("_", "-"),
            type=kind,
            default=None,
            help=f"{f.metadata['help']} (default {f.default})",
        )


def ppo_settings_from_args(args: argparse.Namespace, base: dict[str, Any]) -> PPOSettings:
    """PPOSettings from `base` (e.g. tuned values) with every flag given on the command line."""
    values = dict(base)
    for f in fields(PPOSettings):
        if getattr(args, f.name) is not None:
            values[f.name] = getattr(args, f.name)
    return PPOSettings.from_dict(values)


def main(argv: list[str] | None = None) -> None:
    from calt_env.cli import CliParser
    from train.protocol import LEARNERS, residual_settings, setting, tuned_hyperparameters

    # CliParser: one-line errors; the help strings state their own defaults.
    parser = CliParser(
        prog="python -m train.ppo",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument(
        "--setting",
        default=None,
        help="a benchmark setting (a, b, c, d of train.protocol): its scenario, overrides "
        "and tuned hyperparameters (train/hyperparameters.json); flags still override",
    )
    parser.add_argument(
        "--scenario", default="paper-5.1", help="scenario name (default %(default)s)"
    )
    parser.add_argument(
        "--timesteps", type=int, default=500_000, help="agent-steps to train (default %(default)s)"
    )
    parser.add_argument("--seed", type=int, default=0, help="training seed (default %(default)s)")
    parser.add_argument("--out", type=Path, required=True, help="run folder to write")
    parser.add_argument(
        "--memory", choices=MEMORY, default="none", help="memory option (default %(default)s)"
    )
    add_overrides_argument(parser)
    parser.add_argument(
        "--threads", type=int, default=1, help="torch and numba threads (default %(default)s)"
    )
    parser.add_argument(
        "--eval-freq", type=int, default=50_000, help="agent-steps between evaluations"
    )
    parser.add_argument(
        "--eval-episodes", type=int, default=32, help="validation episodes per evaluation"
    )
    parser.add_argument(
        "--residual",
        action="store_true",
        help="learn a gated residual on the adaptive law (train/residual.py), with --memory "
        "none: the setting's tuned law and residual shape, else ResidualSettings' defaults",
    )
    parser.add_argument(
        "--select",
        choices=SELECTIONS,
        default="last",
        help="the model kept as model.zip: the last one, or the best on the validation "
        "curve (train/curve.py; default %(default)s)",
    )
    parser.add_argument("--checkpoint-freq", type=int, default=100_000, help="agent-steps")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    add_ppo_arguments(parser)
    args = parser.parse_args(argv)
    learner = "residual" if args.residual else args.memory
    try:
        if args.residual and args.memory != "none":
            raise ValueError(f"--residual: needs --memory none, got {args.memory!r}")
        overrides = parse_overrides(args.overrides)
        base: dict[str, Any] = {}
        residual = {} if args.residual else None
        scenario = args.scenario
        if args.setting is not None:
            chosen = setting(args.setting)
            scenario, overrides = chosen.scenario, {**chosen.overrides, **overrides}
            base = tuned_hyperparameters(args.setting, learner)
            if args.residual:
                residual = residual_settings(args.setting)
        hp = ppo_settings_from_args(args, base)
        check_run_inputs(scenario, args.memory, overrides)
    except ValueError as exc:
        parser.error(str(exc))
    print(f"train.ppo: {scenario} {overrides} {LEARNERS[learner]}", flush=True)
    run = train(
        scenario,
        args.timesteps,
        args.seed,
        args.out,
        args.memory,
        overrides,
        hp,
        threads=args.threads,
        eval_freq=args.eval_freq,
        eval_episodes=args.eval_episodes,
        checkpoint_freq=args.checkpoint_freq,
        progress_bar=not args.no_progress,
        log=lambda line: print(line, flush=True),
        residual=residual,
        select=args.select,
    )
    print(json.dumps(run, indent=2, default=_jsonable))


if __name__ == "__main__":
    main()
