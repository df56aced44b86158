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
out the same agent-steps per update as PPO; BenchMARL's own defaults for the rest.
MarlSettings' own defaults keep BenchMARL's constant learning rate and no advantage
normalization (BenchMARL's ClipPPOLoss); `lr_schedule="linear"` and `normalize_advantage`
(applied by marl_settings.SB3Knobs) make them SB3's, and the table and this command line
turn both on for MAPPO and IPPO (`table_settings`; `--hp` overrides). The preprocessing is
SB3's (`normalize`, on by default):
VecNormalize's observation standardization and reward scaling by a running return's std,
with statistics pooled over environments and agents as SB3's VecNormalize pools them
(calt_env.normalization.SharedNormalization, the calt task's `normalize`); MAPPO's critic
also sees the state standardized. Per-agent statistics would erase each agent's constant
squeeze setpoint, the RLlib failure docs/training.md describes. The observation
statistics at each evaluation are frozen into the policy scored and saved with the actor
(policy.pt), as SB3 saves its VecNormalize. With `normalize` off, rewards are multiplied by
`reward_scale` instead (the first table's runs: 0.1).

Needs the `benchmarl` extra (.venv-benchmarl: `make setup-benchmarl`).

The pieces: marl_settings.py (the settings, BenchMARL's configs, the calt task, SB3Knobs),
marl_policy.py (the actor as a Policy, saved and loaded); this module trains and holds the
curve and the command line. The names in `__all__` stay importable from here.
"""

from __future__ import annotations

import argparse
import json
import time
from dataclasses import asdict, fields
from pathlib import Path
from typing import Any

from train.marl_policy import (
    POLICY_FILE,
    ActorPolicy,
    NoStats,
    PolicySaver,
    actor_of,
    find_normalization,
    load_policy,
)
from train.marl_settings import (
    ALGORITHMS,
    ON_POLICY,
    MarlSettings,
    SB3Knobs,
    benchmarl_configs,
    calt_task,
    frames,
    table_settings,
)
from train.protocol import TEST_SEED, VALIDATION_SEED

__all__ = [
    "ALGORITHMS", "ON_POLICY", "POLICY_FILE", "ActorPolicy", "MarlSettings", "ValidationCurve",
    "frames", "load_policy", "main", "table_settings", "train",
]  # fmt: skip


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
    algo, model, critic, config = benchmarl_configs(
        algorithm, hp, n_agents, frames(timesteps, n_agents), out / "benchmarl"
    )
    (out / "benchmarl").mkdir(exist_ok=True)

    saved = {"algorithm": algorithm, "task": task_name, "hyperparameters": asdict(hp)}
    curve = ValidationCurve(setting_key, timesteps, eval_freq, eval_episodes, out, selection, log)
    knobs = SB3Knobs(hp, frames(timesteps, n_agents))
    experiment = Experiment(
        task=calt_task(task_name, hp), algorithm_config=algo, model_config=model,
        critic_model_config=critic, seed=seed, config=config, callbacks=[knobs, curve],
    )  # fmt: skip
    # The statistics' transform, held before run(): closing the collector deletes its env.
    normalization = find_normalization(experiment)
    if hp.normalize and normalization is None:
        raise RuntimeError("normalize: the collecting env has no SharedNormalization")
    saver = PolicySaver(experiment, normalization)
    start = time.perf_counter()
    experiment.run()
    wall = time.perf_counter() - start
    saver.save(out / "last_policy.pt", saved)
    kept = selection.folder / POLICY_FILE if selection.rule == "best" else None
    if kept is not None and kept.exists():
        state = torch.load(kept, weights_only=False)
        torch.save({**saved, "state": state["state"], "normalization": state["normalization"]},
                   out / POLICY_FILE)  # fmt: skip
        kept.unlink()
        selection.folder.rmdir()
    else:
        selection.rule = "last"
        saver.save(out / POLICY_FILE, saved)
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
        self.experiment = self.normalization = None  # on_setup finds the SharedNormalization
        self.next_eval, self.steps, self.start = 0, 0, time.perf_counter()
        # seconds spent collecting, in BenchMARL's updates and in these evaluations
        self.timers = {"collection_s": 0.0, "training_s": 0.0, "evaluation_s": 0.0}
        self._mark = time.perf_counter()

    def __getstate__(self) -> dict[str, Any]:
        dropped = ("experiment", "log", "normalization")
        return {k: v for k, v in self.__dict__.items() if k not in dropped}

    def __getattr__(self, name: str):
        if name.startswith("on_"):  # the hooks this curve does not use
            return lambda *args, **kwargs: None
        raise AttributeError(name)

    def on_setup(self) -> None:
        # the collector's statistics, held: Experiment.run deletes the collector's env
        self.normalization = find_normalization(self.experiment)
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
        stats = None if self.normalization is None else self.normalization.snapshot()
        policy = ActorPolicy(actor_of(self.experiment), stats)
        summary = evaluate_policy(
            policy, setting.scenario, setting.overrides, self.episodes, VALIDATION_SEED
        )
        saver = PolicySaver(self.experiment, self.normalization)
        self.selection.offer(saver, NoStats(), self.steps, summary["return"])
        wall = time.perf_counter() - self.start
        row = {"timesteps": self.steps, "wall_clock_s": round(wall, 2), **summary}
        append_csv(self.out / "eval.csv", row)
        self.next_eval = self.steps + self.eval_freq
        self.timers["evaluation_s"] += time.perf_counter() - began
        self._mark = time.perf_counter()
        if self.log is not None:
            self.log(f"{self.steps:>10,}/{self.timesteps:,} agent-steps  eval return "
                     f"{summary['return']:9.2f}  success {summary['success']:4.0%}")  # fmt: skip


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
                        help="MarlSettings fields over the table's (train.marl.table_settings), "
                        'e.g. {"normalize": false}')
    args = parser.parse_args(argv)
    try:
        if not isinstance(args.hp, dict):
            raise ValueError(f"--hp: expected a JSON object, got {args.hp!r}")
        unknown = sorted(set(args.hp) - {f.name for f in fields(MarlSettings)})
        if unknown:
            raise ValueError(f"--hp: unknown MarlSettings fields {unknown}")
        n_agents = SETTINGS[args.setting].overrides.get("n_agents", 2)
        ppo = tuned_hyperparameters(args.setting, "none")
        hp = table_settings(ppo, args.algorithm, n_agents, **args.hp)
        run = train(args.setting, args.algorithm, args.timesteps, args.seed, args.out, hp,
                    eval_freq=args.eval_freq, select=args.select,
                    log=lambda line: print(line, flush=True))  # fmt: skip
    except ValueError as exc:
        parser.error(str(exc))
    print(json.dumps(run, indent=2))


if __name__ == "__main__":
    main()
