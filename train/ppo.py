"""Train SB3 PPO with one policy shared by every agent, on the batched per-agent VecEnv.

    python -m train.ppo --scenario paper-5.1 --timesteps 200000 --n-envs 16 --seed 0 \
        --out runs/paper-5.1 [--memory none|integral|recurrent] [--set payload_mass=(0.2,2.0)]

Writes into --out: model.zip, vecnormalize.pkl (the observation statistics the model needs),
run.json (everything needed to rebuild the env and rerun), eval.csv (the learning curve:
calt_env.evaluation metrics at every evaluation), checkpoints/, tb/ (TensorBoard).
Timesteps count agent-steps (entries of the VecEnv). torch uses 1 thread by default: on a
2-core machine two threads collapse when another process holds a core.

Memory: an unknown mass needs integral action, which a memoryless policy lacks.
  --memory integral  observes int (x_i' - v_d) dt (observe_velocity_error_integral=True);
  --memory recurrent RecurrentPPO (sb3-contrib) with an LSTM policy.
"""

from __future__ import annotations

import argparse
import ast
import csv
import json
import time
from pathlib import Path
from typing import Any

import numpy as np

MEMORY = ("none", "integral", "recurrent")
EVAL_SEED = 10_000  # evaluation episodes never share seeds with training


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


def build_model(memory: str, venv, seed: int, tb_log: str | None, n_steps: int, **kwargs):
    """PPO (MlpPolicy) or RecurrentPPO (MlpLstmPolicy) with this project's defaults."""
    common = dict(
        n_steps=n_steps,
        batch_size=min(512, n_steps * venv.num_envs),
        n_epochs=10,
        learning_rate=3e-4,
        gamma=0.99,
        gae_lambda=0.95,
        seed=seed,
        tensorboard_log=tb_log,
        verbose=0,
        device="cpu",
    )
    common.update(kwargs)
    if memory == "recurrent":
        from sb3_contrib import RecurrentPPO

        return RecurrentPPO("MlpLstmPolicy", venv, **common)
    from stable_baselines3 import PPO

    return PPO("MlpPolicy", venv, **common)


def evaluate_model(model, normalizer, scenario: str, overrides: dict, episodes: int, seed: int):
    """calt_env.evaluation metrics of the model's deterministic policy on seeded episodes."""
    from calt_env.evaluation import metrics, rollout, summarize
    from train.policies import ModelPolicy

    record = rollout(
        ModelPolicy(model, normalizer), scenario, seed=seed, n_envs=episodes, **overrides
    )
    return summarize(metrics(record))


def make_eval_callback(scenario, overrides, eval_freq, episodes, csv_path: Path):
    """An SB3 callback that logs calt_env.evaluation metrics to TensorBoard and eval.csv."""
    from stable_baselines3.common.callbacks import BaseCallback

    class EvalMetrics(BaseCallback):
        def __init__(self) -> None:
            super().__init__()
            self.next_eval = 0
            self.last_eval = -1
            self.start = time.perf_counter()

        def _on_step(self) -> bool:
            if self.num_timesteps >= self.next_eval:
                self.next_eval += eval_freq
                self.evaluate()
            return True

        def _on_training_end(self) -> None:
            if self.last_eval != self.num_timesteps:
                self.evaluate()

        def evaluate(self) -> None:
            self.last_eval = self.num_timesteps
            normalizer = self.model.get_vec_normalize_env()
            summary = evaluate_model(
                self.model, normalizer, scenario, overrides, episodes, EVAL_SEED
            )
            for key, value in summary.items():
                self.logger.record(f"eval/{key}", value)
            row = {
                "timesteps": self.num_timesteps,
                "wall_clock_s": round(time.perf_counter() - self.start, 2),
                **summary,
            }
            new = not csv_path.exists()
            with csv_path.open("a", newline="") as f:
                writer = csv.DictWriter(f, fieldnames=list(row))
                if new:
                    writer.writeheader()
                writer.writerow(row)

    return EvalMetrics()


def train(
    scenario: str,
    timesteps: int,
    n_envs: int,
    seed: int,
    out: Path,
    memory: str = "none",
    overrides: dict[str, Any] | None = None,
    threads: int = 1,
    n_steps: int = 64,
    eval_freq: int = 50_000,
    eval_episodes: int = 32,
    checkpoint_freq: int = 100_000,
    progress_bar: bool = True,
) -> dict[str, Any]:
    """Train one model and write the run folder; returns the contents of run.json."""
    import numba
    import torch
    from stable_baselines3.common.callbacks import CallbackList, CheckpointCallback
    from stable_baselines3.common.vec_env import VecMonitor, VecNormalize

    import calt_env

    torch.set_num_threads(threads)
    numba.set_num_threads(min(threads, numba.config.NUMBA_NUM_THREADS))  # the env kernel too
    env_kw = env_overrides(overrides or {}, memory)
    out.mkdir(parents=True, exist_ok=True)
    (out / "eval.csv").unlink(missing_ok=True)
    venv = calt_env.make_vec_env(scenario, n_envs=n_envs, seed=seed, **env_kw)
    venv = VecNormalize(VecMonitor(venv), norm_obs=True, norm_reward=True, gamma=0.99)
    model = build_model(memory, venv, seed, str(out / "tb"), n_steps)
    callbacks = CallbackList(
        [
            CheckpointCallback(
                save_freq=max(1, checkpoint_freq // venv.num_envs),
                save_path=str(out / "checkpoints"),
                save_vecnormalize=True,
            ),
            make_eval_callback(scenario, env_kw, eval_freq, eval_episodes, out / "eval.csv"),
        ]
    )
    start = time.perf_counter()
    model.learn(
        total_timesteps=timesteps,
        callback=callbacks,
        progress_bar=progress_bar and _has_progress_bar(),
    )
    wall = time.perf_counter() - start
    model.save(out / "model.zip")
    venv.save(str(out / "vecnormalize.pkl"))
    run = {
        "scenario": scenario,
        "overrides": overrides or {},
        "memory": memory,
        "seed": seed,
        "timesteps": int(model.num_timesteps),
        "n_envs": n_envs,
        "n_steps": n_steps,
        "threads": threads,
        "wall_clock_s": round(wall, 2),
        "fps": round(model.num_timesteps / wall, 1),
    }
    (out / "run.json").write_text(json.dumps(run, indent=2, default=_jsonable))
    return run


def load(run_dir: Path):
    """(model, normalizer, run) of a run folder; the normalizer is frozen for evaluation."""
    from stable_baselines3.common.vec_env import VecNormalize

    import calt_env

    run = json.loads((run_dir / "run.json").read_text())
    env_kw = env_overrides(as_tuples(run["overrides"]), run["memory"])
    if run["memory"] == "recurrent":
        from sb3_contrib import RecurrentPPO

        model = RecurrentPPO.load(run_dir / "model.zip", device="cpu")
    else:
        from stable_baselines3 import PPO

        model = PPO.load(run_dir / "model.zip", device="cpu")
    venv = calt_env.make_vec_env(run["scenario"], n_envs=1, **env_kw)
    normalizer = VecNormalize.load(str(run_dir / "vecnormalize.pkl"), venv)
    normalizer.training, normalizer.norm_reward = False, False
    return model, normalizer, run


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


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(
        prog="python -m train.ppo",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("--scenario", default="paper-5.1")
    parser.add_argument("--timesteps", type=int, default=200_000)
    parser.add_argument("--n-envs", type=int, default=16)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument("--memory", choices=MEMORY, default="none")
    parser.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="a TransportConfig override (repeatable)",
    )
    parser.add_argument(
        "--threads", type=int, default=1, help="torch and numba threads (default 1)"
    )
    parser.add_argument("--n-steps", type=int, default=64, help="rollout steps per entry")
    parser.add_argument("--eval-freq", type=int, default=50_000)
    parser.add_argument("--eval-episodes", type=int, default=32)
    parser.add_argument("--checkpoint-freq", type=int, default=100_000)
    parser.add_argument("--no-progress", action="store_true")
    args = parser.parse_args(argv)
    run = train(
        args.scenario,
        args.timesteps,
        args.n_envs,
        args.seed,
        args.out,
        args.memory,
        parse_overrides(args.overrides),
        args.threads,
        args.n_steps,
        args.eval_freq,
        args.eval_episodes,
        args.checkpoint_freq,
        not args.no_progress,
    )
    print(json.dumps(run, indent=2, default=_jsonable))


if __name__ == "__main__":
    main()
