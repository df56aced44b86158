"""BenchMARL's MAPPO, IPPO and MASAC on a benchmark setting, as the RL table's learners.

    python -m train.marl --algorithm mappo --setting d --timesteps 622592 --seed 0 --out runs/m

BenchMARL trains (its Experiment, on the calt task of the setting: calt_env.benchmarl); this
module adds what the table needs of every learner (train.ppo's run folder):

* the learning curve: every `eval_freq` agent-steps (and before the first update, and at
  the end) the current policy, deterministic, is scored by calt_env.evaluation on the
  validation episodes (train/curve.py, as for SB3), into eval.csv;
* the model kept: the best on that curve or the last (train/curve.py's rules), its actor's
  weights saved in policy.pt with the configs that rebuild it;
* run.json with the settings, budget and provenance; and `load_policy(run_dir)`, the kept
  actor as a calt_env Policy in any process.

Hyperparameters (MarlSettings): every SB3 PPO value of the setting's tuned entry that
BenchMARL has a knob for (learning rate, gamma, GAE lambda, clip, epochs, minibatch, rollout
shape, gradient clip, entropy, net width and depth) is taken over, so a MARL learner rolls
out the same agent-steps per update as PPO; BenchMARL's own defaults for the rest. Its
differences from SB3 PPO: a constant learning rate and no advantage normalization
(BenchMARL's ClipPPOLoss). The preprocessing is SB3's (`normalize`, on by default):
VecNormalize's observation standardization and reward scaling by a running return's std,
with statistics pooled over environments and agents as SB3's VecNormalize pools them
(calt_env.normalization.SharedNormalization, the calt task's `normalize`); MAPPO's critic
also sees the state standardized. Per-agent statistics would erase each agent's constant
squeeze setpoint, the RLlib failure docs/training.md describes. The observation
statistics at each evaluation are frozen into the policy scored and saved with the actor
(policy.pt), as SB3 saves its VecNormalize. With `normalize` off, rewards are multiplied by
`reward_scale` instead (the first table's runs: 0.1).

Needs the `benchmarl` extra (.venv-benchmarl: `make setup-benchmarl`).

Size: about 450 lines, over the project's 400. The policy side (ActorPolicy, the saver,
load_policy) is the cut to make, but this file's syntax tree is part of the MARL
training-code hash (train/provenance.py), so moving code retrains every BenchMARL run of
the table; it is split at the next change that retrains them anyway (as train/ppo.py).
"""

from __future__ import annotations

import argparse
import copy
import json
import math
import tempfile
import time
from dataclasses import asdict, dataclass, fields
from pathlib import Path
from typing import Any

import numpy as np

from train.protocol import TEST_SEED, VALIDATION_SEED

ALGORITHMS = ("mappo", "ippo", "masac")
ON_POLICY = ("mappo", "ippo")
POLICY_FILE = "policy.pt"


@dataclass(frozen=True)
class MarlSettings:
    """A BenchMARL learner's hyperparameters. n_envs x n_steps frames (environment steps of
    all N agents) per rollout; epochs passes over it in minibatches of batch_size agent-steps
    (on-policy), or updates_per_rollout SAC updates of batch_size agent-steps (off-policy;
    None: BenchMARL's ratio, 1,000 updates per 6,000 frames)."""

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

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if value is None and f.name == "updates_per_rollout":
                continue
            if f.type in ("int", int, "int | None") and (
                isinstance(value, bool) or not isinstance(value, int) or value < 1
            ):
                raise ValueError(f"{f.name}: must be an integer >= 1, got {value!r}")
        for name in ("normalize", "normalize_rewards"):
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
        fields; those BenchMARL lacks are dropped) and `extra` MarlSettings fields."""
        known = {f.name for f in fields(cls)}
        return cls(**{**{k: v for k, v in ppo.items() if k in known}, **extra})


def frames(agent_steps: int, n_agents: int) -> int:
    """BenchMARL's frames (environment steps) for a budget of agent-steps."""
    return agent_steps // n_agents


def _configs(algorithm: str, hp: MarlSettings, n_agents: int, total_frames: int, out: Path):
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


def _task(scenario_task: str, hp: MarlSettings, max_steps: int | None = None):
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


def _actor(experiment):
    """The experiment's policy without its exploration layers: what acts deterministically."""
    return experiment.policy


def _normalization(experiment) -> dict[str, Any] | None:
    """The observation statistics of the experiment's collecting env now (a frozen copy),
    None without a SharedNormalization."""
    from calt_env.normalization import SharedNormalization

    collector = getattr(experiment, "collector", None)
    transform = getattr(getattr(collector, "env", None), "transform", None)
    for t in [] if transform is None else list(transform):
        if isinstance(t, SharedNormalization):
            return t.snapshot()
    return None


def train(
    setting_key: str,
    algorithm: str,
    timesteps: int,
    seed: int,
    out: Path | str,
    hp: MarlSettings | dict[str, Any] | None = None,
    eval_freq: int = 50_000,
    eval_episodes: int = 32,
    select: str = "best",
    log=None,
) -> dict[str, Any]:
    """Train one BenchMARL learner on setting `setting_key` (train.protocol.SETTINGS) for
    `timesteps` agent-steps (a whole number of rollouts: ValueError otherwise) and write the
    run folder (module docstring); returns run.json's contents."""
    import torch
    from benchmarl.experiment import Experiment

    from train.curve import Selection
    from train.protocol import SETTINGS
    from train.provenance import MARL_TRAINING_CODE, provenance

    hp = hp if isinstance(hp, MarlSettings) else MarlSettings(**dict(hp or {}))
    if seed in (VALIDATION_SEED, TEST_SEED):
        raise ValueError(f"seed: {seed} is an evaluation seed; training seeds must differ")
    setting = SETTINGS[setting_key]
    n_agents = setting.overrides.get("n_agents", 2)
    rollout = hp.n_envs * hp.n_steps * n_agents
    if timesteps < rollout or timesteps % rollout:
        raise ValueError(
            f"timesteps: {timesteps} agent-steps is not a whole number of rollouts of {rollout}"
        )
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "eval.csv").unlink(missing_ok=True)
    origin = provenance(setting.scenario, setting.overrides, MARL_TRAINING_CODE)
    torch.set_num_threads(1)
    selection = Selection(select, out / "best")
    task_name = f"SETTING_{setting_key.upper()}"
    algo, model, critic, config = _configs(
        algorithm, hp, n_agents, frames(timesteps, n_agents), out / "benchmarl"
    )
    (out / "benchmarl").mkdir(exist_ok=True)

    saved = {"algorithm": algorithm, "task": task_name, "hyperparameters": asdict(hp)}
    curve = ValidationCurve(setting_key, timesteps, eval_freq, eval_episodes, out, selection, log)
    experiment = Experiment(
        task=_task(task_name, hp), algorithm_config=algo, model_config=model,
        critic_model_config=critic, seed=seed, config=config, callbacks=[curve],
    )  # fmt: skip
    start = time.perf_counter()
    experiment.run()
    wall = time.perf_counter() - start
    # KNOWN BUG (found in review after the table was trained; fixed with the next MARL
    # retrain, since any code change here changes the MARL training-code hash): Experiment.run
    # closes its collector, which deletes collector.env, so _normalization finds no transform
    # here and last_policy.pt (and policy.pt under --select last) are saved without their
    # observation statistics; load_policy would then act on raw observations. The table's
    # models are the best on the curve, saved with their statistics during the run.
    _Saver(experiment).save(out / "last_policy.pt", saved)
    kept = selection.folder / POLICY_FILE if selection.rule == "best" else None
    if kept is not None and kept.exists():
        state = torch.load(kept, weights_only=False)
        torch.save({**saved, "state": state["state"], "normalization": state["normalization"]},
                   out / POLICY_FILE)  # fmt: skip
        kept.unlink()
        selection.folder.rmdir()
    else:
        selection.rule = "last"
        _Saver(experiment).save(out / POLICY_FILE, saved)
    run = {
        "scenario": setting.scenario,
        "overrides": setting.overrides,
        "memory": "none",
        "learner": algorithm,
        "seed": seed,
        "eval_seed": VALIDATION_SEED,
        "test_seed": TEST_SEED,
        "timesteps": int(experiment.total_frames * n_agents),
        "hyperparameters": asdict(hp),
        "residual": None,
        "selected": selection.as_dict(int(experiment.total_frames * n_agents)),
        "provenance": origin,
        "wall_clock_s": round(wall, 2),
        "fps": round(experiment.total_frames * n_agents / wall, 1),
        "timers": {k: round(v, 2) for k, v in curve.timers.items()},
    }
    text = json.dumps(run, indent=2)
    (out / "run.json").write_text(text)
    return json.loads(text)  # what load_policy reads back: ranges as lists


class ValidationCurve:
    """A BenchMARL callback (duck-typed: Experiment only calls its hooks) that scores the
    policy on the validation episodes before the first update, every eval_freq agent-steps
    and at the end of the budget, writes eval.csv and offers each scored actor to
    `selection`. Picklable without its experiment and log (BenchMARL pickles its callbacks
    into config.pkl)."""

    def __init__(self, setting_key: str, timesteps: int, eval_freq: int, episodes: int,
                 out: Path, selection, log=None) -> None:  # fmt: skip
        self.setting_key, self.timesteps, self.eval_freq = setting_key, timesteps, eval_freq
        self.episodes, self.out, self.selection, self.log = episodes, out, selection, log
        self.experiment = None
        self.next_eval, self.steps, self.start = 0, 0, time.perf_counter()
        # seconds spent collecting, in BenchMARL's updates and in these evaluations
        self.timers = {"collection_s": 0.0, "training_s": 0.0, "evaluation_s": 0.0}
        self._mark = time.perf_counter()

    def __getstate__(self) -> dict[str, Any]:
        return {k: v for k, v in self.__dict__.items() if k not in ("experiment", "log")}

    def __getattr__(self, name: str):
        if name.startswith("on_"):  # the hooks this curve does not use
            return lambda *args, **kwargs: None
        raise AttributeError(name)

    def on_setup(self) -> None:
        self.start = time.perf_counter()
        self.evaluate()
        self._mark = time.perf_counter()

    def on_batch_collected(self, batch) -> None:
        now = time.perf_counter()
        self.timers["collection_s"] += now - self._mark
        self._mark = now

    def on_train_end(self, training_td, group: str) -> None:
        now = time.perf_counter()
        self.timers["training_s"] += now - self._mark
        self._mark = now
        n_agents = len(self.experiment.group_map[group])
        self.steps = int(self.experiment.total_frames) * n_agents
        if self.steps >= self.next_eval or self.steps >= self.timesteps:
            self.evaluate()

    def evaluate(self) -> None:
        from train.curve import append_csv, evaluate_policy
        from train.protocol import SETTINGS

        began = time.perf_counter()
        setting = SETTINGS[self.setting_key]
        policy = ActorPolicy(_actor(self.experiment), _normalization(self.experiment))
        summary = evaluate_policy(
            policy, setting.scenario, setting.overrides, self.episodes, VALIDATION_SEED
        )
        self.selection.offer(_Saver(self.experiment), _NoStats(), self.steps, summary["return"])
        wall = time.perf_counter() - self.start
        row = {"timesteps": self.steps, "wall_clock_s": round(wall, 2), **summary}
        append_csv(self.out / "eval.csv", row)
        self.next_eval = self.steps + self.eval_freq
        self.timers["evaluation_s"] += time.perf_counter() - began
        self._mark = time.perf_counter()
        if self.log is not None:
            self.log(f"{self.steps:>10,}/{self.timesteps:,} agent-steps  eval return "
                     f"{summary['return']:9.2f}  success {summary['success']:4.0%}")  # fmt: skip


class _NoStats:
    """The observation statistics of a BenchMARL actor: none (train.curve.Selection saves
    a model's beside it)."""

    def save(self, path: str) -> None:
        pass


class _Saver:
    """Offers an experiment's actor to train.curve.Selection as a model with `save`."""

    def __init__(self, experiment) -> None:
        self.experiment = experiment

    def save(self, path: Path, extra: dict[str, Any] | None = None) -> None:
        import torch

        path = Path(path).with_name(POLICY_FILE) if path.name == "model.zip" else Path(path)
        torch.save({**(extra or {}), "state": _actor(self.experiment).state_dict(),
                    "normalization": _normalization(self.experiment)}, path)  # fmt: skip


def load_policy(run_dir: Path | str) -> ActorPolicy:
    """The kept actor of a train.marl run as a calt_env Policy, rebuilt in this process from
    its configs (a BenchMARL Experiment of 1 environment, never run) and its saved weights.
    `policy.run` holds run.json and `policy.env_overrides` the setting's overrides."""
    import torch
    from benchmarl.experiment import Experiment

    from train.ppo import as_tuples

    run_dir = Path(run_dir)
    if not (run_dir / "run.json").is_file() or not (run_dir / POLICY_FILE).is_file():
        raise ValueError(f"run: {run_dir} is not a train.marl run folder (no run.json/policy.pt)")
    run = json.loads((run_dir / "run.json").read_text())
    saved = torch.load(run_dir / POLICY_FILE, weights_only=False)
    hp = MarlSettings(**{"normalize": False, "normalize_rewards": False,
                         **saved["hyperparameters"]})  # fmt: skip (older runs: off)
    n_agents = run["overrides"].get("n_agents", 2)
    with tempfile.TemporaryDirectory() as scratch:
        algo, model, critic, config = _configs(
            saved["algorithm"], hp, n_agents, hp.n_steps, Path(scratch)
        )
        config.on_policy_n_envs_per_worker = config.off_policy_n_envs_per_worker = 1
        config.off_policy_memory_size = 1
        config.max_n_frames = config.on_policy_collected_frames_per_batch  # one, never run
        experiment = Experiment(
            task=_task(saved["task"], hp, max_steps=2), algorithm_config=algo,
            model_config=model, critic_model_config=critic, seed=0, config=config,
        )  # fmt: skip
        actor = _actor(experiment)
        actor.load_state_dict(saved["state"])
        experiment.close()
    policy = ActorPolicy(actor, saved.get("normalization"))
    policy.run = run
    policy.env_overrides = as_tuples(run["overrides"])
    return policy


def main(argv: list[str] | None = None) -> None:
    from calt_env.cli import CliParser
    from train.protocol import SETTINGS, tuned_hyperparameters

    parser = CliParser(prog="python -m train.marl", description=__doc__,
                       formatter_class=argparse.RawDescriptionHelpFormatter)  # fmt: skip
    parser.add_argument("--algorithm", choices=ALGORITHMS, required=True)
    parser.add_argument("--setting", choices=sorted(SETTINGS), required=True)
    parser.add_argument("--timesteps", type=int, required=True, help="agent-steps to train")
    parser.add_argument("--seed", type=int, default=0, help="training seed")
    parser.add_argument("--out", type=Path, required=True, help="run folder to write")
    parser.add_argument("--eval-freq", type=int, default=50_000, help="agent-steps")
    parser.add_argument("--select", choices=("best", "last"), default="best")
    parser.add_argument("--hp", type=json.loads, default={}, metavar="JSON",
                        help='MarlSettings fields over the tuned ones, e.g. {"normalize": false}')
    args = parser.parse_args(argv)
    try:
        if not isinstance(args.hp, dict):
            raise ValueError(f"--hp: expected a JSON object, got {args.hp!r}")
        unknown = sorted(set(args.hp) - {f.name for f in fields(MarlSettings)})
        if unknown:
            raise ValueError(f"--hp: unknown MarlSettings fields {unknown}")
        hp = MarlSettings.from_ppo(tuned_hyperparameters(args.setting, "none"), **args.hp)
        run = train(args.setting, args.algorithm, args.timesteps, args.seed, args.out, hp,
                    eval_freq=args.eval_freq, select=args.select,
                    log=lambda line: print(line, flush=True))  # fmt: skip
    except ValueError as exc:
        parser.error(str(exc))
    print(json.dumps(run, indent=2))


if __name__ == "__main__":
    main()
