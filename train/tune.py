"""Tune PPO's hyperparameters for one benchmark setting with Optuna, in the style of RL
Baselines3 Zoo: TPE sampling, median pruning on intermediate evaluations.

    python -m train.tune --setting b --learner integral --trials 12 [--timesteps 400000]

Each trial trains one run on a tuning seed (TUNING_SEED + trial number, disjoint from the
benchmark's training seeds) and is scored by its mean return on the validation episodes
(train.protocol.VALIDATION_SEED), never on the held-out test episodes. The best parameters
are merged into train/hyperparameters.json under [setting][learner] after every trial (a
stopped study keeps its best so far, with the number of trials done), which train.ppo
(--setting) and the RL benchmark (python -m benchmarks.rl) read.

    python -m train.tune --setting b --learner adaptive

    python -m train.tune --setting b --learner residual --trials 2 --timesteps 1200000

    python -m train.tune --setting b --learner residual --search ppo --trials 10 \
        --timesteps 1200000

tunes the adaptive law instead (Mhat_i(0), gamma, K: calt_env.baselines.tuning, on the same
validation episodes), for its row of the table and for the residual learner built on it;
the second picks the residual's gate (RESIDUAL_SHAPES) by the validation return of --trials
seeds each, after the adaptive law is tuned; the third tunes the residual learner's PPO
hyperparameters (on the chosen law and gate) with --trials Optuna trials, each trained on
RESIDUAL_PPO_SEEDS tuning seeds and scored by the worst of their validation returns (the
residual must not lose to the law it corrects on any seed), into [setting][residual].
"""

from __future__ import annotations

import argparse
import json
import shutil
import tempfile
import time
from pathlib import Path
from typing import Any

from train.protocol import (
    ADAPTIVE_ENTRY,
    HYPERPARAMETERS,
    LEARNERS,
    RESIDUAL_ENTRY,
    SETTINGS,
    VALIDATION_SEED,
    setting,
)

TUNING_SEED = 1_000  # trial k trains with seed TUNING_SEED + k


def merge_entry(out: Path, key: str, name: str, entry: dict[str, Any]) -> None:
    """Write `entry` into the hyperparameter file `out` as [key][name], keeping the rest."""
    table = json.loads(out.read_text()) if out.exists() else {}
    table.setdefault(key, {})[name] = entry
    out.write_text(json.dumps(table, indent=2, sort_keys=True) + "\n")


def sample(trial) -> dict[str, Any]:
    """One point of the search space (PPOSettings field names)."""
    return {
        "learning_rate": trial.suggest_float("learning_rate", 1e-4, 3e-3, log=True),
        "lr_schedule": trial.suggest_categorical("lr_schedule", ["linear", "constant"]),
        "n_steps": trial.suggest_categorical("n_steps", [128, 256, 512]),
        "batch_size": trial.suggest_categorical("batch_size", [512, 1024, 2048]),
        "n_epochs": trial.suggest_categorical("n_epochs", [5, 10, 20]),
        "gamma": trial.suggest_categorical("gamma", [0.98, 0.99, 0.995]),
        "gae_lambda": trial.suggest_categorical("gae_lambda", [0.9, 0.95, 0.98]),
        "clip_range": trial.suggest_categorical("clip_range", [0.1, 0.2, 0.3]),
        "log_std_init": trial.suggest_float("log_std_init", -3.0, -0.5),
        "net_width": trial.suggest_categorical("net_width", [64, 128, 256]),
    }


def tune(
    key: str,
    learner: str,
    trials: int,
    timesteps: int,
    evaluations: int = 5,
    eval_episodes: int = 32,
    out: Path = HYPERPARAMETERS,
    log=print,
) -> dict[str, Any]:
    """Run the study and merge its best parameters into `out`; returns what was written."""
    import optuna

    from train.ppo import train

    chosen = setting(key)
    work = Path(tempfile.mkdtemp(prefix=f"tune_{key}_{learner}_"))

    def objective(trial) -> float:
        params = sample(trial)
        last = {"return": float("nan")}

        def on_eval(step: int, summary: dict) -> bool:
            last.update(summary)
            trial.report(summary["return"], step)
            return not trial.should_prune()

        train(
            chosen.scenario,
            timesteps,
            TUNING_SEED + trial.number,
            work / f"trial_{trial.number}",
            learner,
            chosen.overrides,
            params,
            eval_freq=max(1, timesteps // evaluations),
            eval_episodes=eval_episodes,
            progress_bar=False,
            on_eval=on_eval,
        )
        shutil.rmtree(work / f"trial_{trial.number}", ignore_errors=True)
        if trial.should_prune():
            raise optuna.TrialPruned()
        return last["return"]

    def report(study, trial) -> None:
        log(
            f"trial {trial.number}: {trial.state.name.lower()} "
            f"value {trial.value if trial.value is not None else float('nan'):.3f}  "
            f"best {study.best_value:.3f}  params {trial.params}"
        )
        save(study, len(study.trials))  # a stopped study keeps what it found

    optuna.logging.set_verbosity(optuna.logging.WARNING)
    study = optuna.create_study(
        direction="maximize",
        sampler=optuna.samplers.TPESampler(seed=0, n_startup_trials=min(5, trials)),
        pruner=optuna.pruners.MedianPruner(n_startup_trials=3, n_warmup_steps=timesteps // 3),
    )
    start = time.perf_counter()

    def save(study, done: int) -> dict[str, Any]:
        if not any(t.state == optuna.trial.TrialState.COMPLETE for t in study.trials):
            return {}
        entry = {
            "params": study.best_params,
            "validation_return": round(study.best_value, 4),
            "trials_done": done,
            "trials": trials,
            "timesteps_per_trial": timesteps,
            "wall_clock_s": round(time.perf_counter() - start, 1),
            "command": f"python -m train.tune --setting {key} --learner {learner} "
            f"--trials {trials} --timesteps {timesteps}",
        }
        merge_entry(out, key, learner, entry)
        return entry

    study.optimize(objective, n_trials=trials, callbacks=[report])
    shutil.rmtree(work, ignore_errors=True)
    return save(study, len(study.trials))


def tune_adaptive(key: str, episodes: int = 32, out: Path = HYPERPARAMETERS) -> dict[str, Any]:
    """Tune the adaptive law's Mhat_i(0), gamma and gain on setting `key`'s validation
    episodes (calt_env.baselines.tuning) and merge them into `out` under
    [key][ADAPTIVE_ENTRY]; returns what was written. Deterministic: the same episodes and
    grid give the same gains."""
    import numpy as np

    from calt_env.baselines.tuning import tune_adaptive_on_reward
    from calt_env.evaluation import metrics, rollout

    chosen = setting(key)
    start = time.perf_counter()
    best, returns = tune_adaptive_on_reward(
        chosen.scenario, VALIDATION_SEED, episodes, **chosen.overrides
    )
    n_agents = chosen.overrides.get("n_agents", 2)
    record = rollout(
        best.controller(n_agents), chosen.scenario, seed=VALIDATION_SEED, n_envs=episodes,
        **chosen.overrides,
    )  # fmt: skip
    m = metrics(record)
    settle = m["velocity_settling_time"]
    entry = {
        "params": best.as_dict(),
        "validation_return": round(returns[best], 4),
        "validation_success": float(m["success"].mean()),
        "validation_settled": float(np.isfinite(settle).mean()),
        "longest_settling_time_s": float(np.max(settle)),
        "horizon_s": float(record.time[-1]),
        "candidates": len(returns),
        "episodes": episodes,
        "wall_clock_s": round(time.perf_counter() - start, 1),
        "command": f"python -m train.tune --setting {key} --learner adaptive",
    }
    merge_entry(out, key, ADAPTIVE_ENTRY, entry)
    return entry


# The residual shapes compared by tune_residual_shape: the force gate (zero at the law's
# equilibrium) and the time gate (zero once the transient is over), each bounded at 0.3.
RESIDUAL_SHAPES = (
    {"bound": 0.3, "gate": "force", "force_scale": 1.0},
    {"bound": 0.3, "gate": "time", "time_constant": 0.25},
)


def tune_residual_shape(
    key: str, timesteps: int, seeds: int = 2, workers: int = 2, out: Path = HYPERPARAMETERS,
    log=print,
) -> dict[str, Any]:  # fmt: skip
    """Train the residual learner with each of RESIDUAL_SHAPES on `seeds` tuning seeds
    (TUNING_SEED + k) for `timesteps` agent-steps, score each final policy by its mean return
    on the validation episodes, and merge the shape with the best mean into `out` under
    [key][RESIDUAL_ENTRY]. The test episodes are never seen."""
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor

    from train.protocol import residual_settings, tuned_hyperparameters

    base = residual_settings(key, out)
    jobs = [
        (key, {**base, **shape}, tuned_hyperparameters(key, "residual", out), TUNING_SEED + k,
         timesteps)
        for shape in RESIDUAL_SHAPES for k in range(seeds)
    ]  # fmt: skip
    start = time.perf_counter()
    context = multiprocessing.get_context("spawn")
    with ProcessPoolExecutor(max_workers=workers, mp_context=context) as pool:
        scores = list(pool.map(_residual_trial, jobs))
    table = []
    for i, shape in enumerate(RESIDUAL_SHAPES):
        values = scores[i * seeds : (i + 1) * seeds]
        table.append({"params": shape, "validation_returns": values, "mean": sum(values) / seeds})
        log(f"residual {shape}: validation returns {values}")
    best = max(table, key=lambda row: row["mean"])
    entry = {
        "params": best["params"],
        "compared": table,
        "seeds": [TUNING_SEED + k for k in range(seeds)],
        "timesteps_per_run": timesteps,
        "wall_clock_s": round(time.perf_counter() - start, 1),
        "command": f"python -m train.tune --setting {key} --learner residual --timesteps "
        f"{timesteps} --trials {seeds}",
    }
    merge_entry(out, key, RESIDUAL_ENTRY, entry)
    return entry


RESIDUAL_PPO_SEEDS = 2  # tuning seeds per trial of tune_residual_ppo


def tune_residual_ppo(
    key: str, trials: int, timesteps: int, workers: int = 1, out: Path = HYPERPARAMETERS,
    log=print,
) -> dict[str, Any]:  # fmt: skip
    """An Optuna study (TPE, the search space of `sample`) of the residual learner's PPO
    hyperparameters on setting `key`, its law and gate those of residual_settings(key): each
    trial trains RESIDUAL_PPO_SEEDS runs (tuning seeds TUNING_SEED + RESIDUAL_PPO_SEEDS *
    trial + k, disjoint from the benchmark's) for `timesteps` agent-steps and scores the
    worst of their final policies' mean returns on the 32 validation episodes. The best
    parameters are merged into `out` under [key]["residual"] after every trial. The test
    episodes are never seen."""
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor

    import optuna

    from train.protocol import residual_settings

    residual = residual_settings(key, out)
    from calt_env import scenarios

    chosen = setting(key)
    config = scenarios.make(chosen.scenario, **chosen.overrides)
    horizon_s = config.max_steps * config.dt
    start = time.perf_counter()
    context = multiprocessing.get_context("spawn")
    pool = ProcessPoolExecutor(max_workers=workers, mp_context=context)

    def objective(trial) -> float:
        params = sample(trial)
        seeds = [TUNING_SEED + RESIDUAL_PPO_SEEDS * trial.number + k
                 for k in range(RESIDUAL_PPO_SEEDS)]  # fmt: skip
        jobs = [(key, residual, params, seed, timesteps) for seed in seeds]
        values = list(pool.map(_residual_trial, jobs))
        trial.set_user_attr("validation_returns", values)
        return min(values)

    def save(study) -> dict[str, Any]:
        done = [t for t in study.trials if t.state == optuna.trial.TrialState.COMPLETE]
        if not done:
            return {}
        best = study.best_trial
        entry = {
            "params": best.params,
            "validation_return_worst_seed": round(best.value, 4),
            "validation_returns": best.user_attrs["validation_returns"],
            "objective": f"the worst of {RESIDUAL_PPO_SEEDS} tuning seeds' mean validation return",
            "trials_done": len(done),
            "trials": trials,
            "timesteps_per_trial": timesteps,
            "horizon_s": horizon_s,
            "residual": residual,
            "compared": [
                {"params": t.params, "validation_returns": t.user_attrs["validation_returns"]}
                for t in done
            ],
            "wall_clock_s": round(time.perf_counter() - start, 1),
            "command": f"python -m train.tune --setting {key} --learner residual --search ppo "
            f"--trials {trials} --timesteps {timesteps}",
        }
        merge_entry(out, key, "residual", entry)
        return entry

    def report(study, trial) -> None:
        log(f"trial {trial.number}: returns {trial.user_attrs.get('validation_returns')} "
            f"best {study.best_value:.3f}  params {trial.params}")  # fmt: skip
        save(study)

    optuna.logging.set_verbosity(optuna.logging.WARNING)
    study = optuna.create_study(
        direction="maximize",
        sampler=optuna.samplers.TPESampler(seed=0, n_startup_trials=min(5, trials)),
    )
    try:
        study.optimize(objective, n_trials=trials, callbacks=[report])
    finally:
        pool.shutdown()
    return save(study)


def _residual_trial(job) -> float:
    """One residual run of tune_residual_shape; its final policy's mean validation return."""
    import numba
    import torch

    from train.curve import evaluate_policy
    from train.ppo import load_policy, train

    key, residual, hp, seed, timesteps = job
    torch.set_num_threads(1)
    numba.set_num_threads(1)
    chosen = setting(key)
    work = Path(tempfile.mkdtemp(prefix=f"tune_residual_{key}_"))
    try:
        train(
            chosen.scenario, timesteps, seed, work, "none", chosen.overrides, hp,
            eval_freq=timesteps, eval_episodes=4, progress_bar=False, residual=residual,
        )  # fmt: skip
        policy = load_policy(work)
        summary = evaluate_policy(policy, chosen.scenario, policy.env_overrides, 32,
                                  VALIDATION_SEED)  # fmt: skip
        return round(summary["return"], 4)
    finally:
        shutil.rmtree(work, ignore_errors=True)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(
        prog="python -m train.tune",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("--setting", required=True, help=f"one of {','.join(SETTINGS)}")
    parser.add_argument(
        "--learner",
        default="integral",
        help=f"one of {','.join(LEARNERS)}, or 'adaptive' (the adaptive law's gains)",
    )
    parser.add_argument("--trials", type=int, default=12, help="Optuna trials")
    parser.add_argument("--timesteps", type=int, default=400_000, help="agent-steps per trial")
    parser.add_argument("--evaluations", type=int, default=5, help="evaluations per trial")
    parser.add_argument("--out", type=Path, default=HYPERPARAMETERS, help="hyperparameter file")
    parser.add_argument(
        "--search",
        choices=("shape", "ppo"),
        default="shape",
        help="with --learner residual: its gate (shape) or its PPO hyperparameters (ppo)",
    )
    parser.add_argument("--workers", type=int, default=1, help="training processes (residual)")
    args = parser.parse_args(argv)
    if args.setting not in SETTINGS:
        parser.error(f"--setting: unknown {args.setting!r}; known: {','.join(SETTINGS)}")
    if args.learner == "adaptive":
        print(json.dumps(tune_adaptive(args.setting, out=args.out), indent=2))
        return
    if args.learner == "residual" and args.search == "ppo":
        entry = tune_residual_ppo(args.setting, args.trials, args.timesteps, args.workers,
                                  out=args.out)  # fmt: skip
        print(json.dumps(entry, indent=2))
        return
    if args.learner == "residual":  # the residual's shape (its PPO part is tuned as PPO's)
        entry = tune_residual_shape(args.setting, args.timesteps, args.trials, out=args.out)
        print(json.dumps(entry, indent=2))
        return
    if args.learner not in LEARNERS:
        parser.error(f"--learner: unknown {args.learner!r}; known: {','.join(LEARNERS)}")
    if args.trials < 1 or args.timesteps < 1:
        parser.error("--trials and --timesteps must be >= 1")
    entry = tune(args.setting, args.learner, args.trials, args.timesteps, args.evaluations,
                 out=args.out)  # fmt: skip
    print(json.dumps(entry, indent=2))


if __name__ == "__main__":
    main()
