"""Train SB3 PPO with one policy shared by every agent, on the batched per-agent VecEnv.

    python -m train.ppo --scenario paper-5.1 --timesteps 500000 --seed 0 --out runs/a
    python -m train.ppo --setting b --memory integral --seed 0 --out runs/b
    python -m train.ppo --out runs/m --set "payload_mass=(0.2, 2.0)" --learning-rate 1e-4

Writes into --out: model.zip, vecnormalize.pkl (the observation statistics the model needs),
run.json (everything needed to rebuild the env and rerun, and where the wall time went:
collection, updates, evaluations), eval.csv (the learning curve: calt_env.evaluation metrics
at every evaluation), checkpoints/, tb/ (TensorBoard). Timesteps count agent-steps (entries
of the VecEnv). torch uses 1 thread by default: on a 2-core machine two threads collapse
when another process holds a core.

Memory (train/ppo_settings.py): an unknown mass needs integral action, which a memoryless
policy lacks.
  --memory integral  observes int (x_i' - v_d) dt (observe_velocity_error_integral=True);
  --memory recurrent RecurrentPPO (sb3-contrib) with an LSTM policy.
A trained run acts again with train.ppo.load_policy(run_dir) (train/ppo_runs.py: model + its
VecNormalize statistics).

The pieces: ppo_settings.py (hyperparameters, schedule, model), ppo_runs.py (the run folder:
keeping and loading), arguments.py (the shared flags), phase_timer.py (the time split); this
module trains and holds the command line. Their names stay importable from here.
"""

from __future__ import annotations

import argparse
import json
import time
from dataclasses import asdict
from pathlib import Path
from typing import Any

import numpy as np

from train.arguments import (
    add_overrides_argument,
    add_ppo_arguments,
    parse_overrides,
    ppo_settings_from_args,
)
from train.curve import SELECTIONS, Selection, make_eval_callback
from train.ppo_runs import as_tuples, jsonable, keep_selected, load, load_policy
from train.ppo_settings import (
    MEMORY,
    LinearDecay,
    PPOSettings,
    build_model,
    check_run_inputs,
    env_overrides,
)
from train.protocol import TEST_SEED, VALIDATION_SEED

EVAL_SEED = TEST_SEED  # the held-out episodes: never used while training or tuning
__all__ = [
    "EVAL_SEED", "MEMORY", "LinearDecay", "PPOSettings", "as_tuples", "build_model",
    "env_overrides", "load", "load_policy", "main", "parse_overrides", "train",
]  # fmt: skip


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
    from train.phase_timer import PhaseTimer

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
    callbacks = PhaseTimer(CallbackList(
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
    ))  # fmt: skip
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
        "timers": {k: round(v, 2) for k, v in callbacks.timers.items()},
    }
    (out / "run.json").write_text(json.dumps(run, indent=2, default=jsonable))
    return run


def _has_progress_bar() -> bool:
    try:
        import rich  # noqa: F401
        import tqdm  # noqa: F401
    except ImportError:
        return False
    return True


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
    print(json.dumps(run, indent=2, default=jsonable))


if __name__ == "__main__":
    main()
