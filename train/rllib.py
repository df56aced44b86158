"""Train the environment on Ray RLlib's PPO (new API stack): IPPO or MAPPO, one shared actor.

    python -m train.rllib --algo mappo --scenario paper-5.1 --iterations 50 \
        --env-runners 2 --envs-per-runner 1 --seed 0 --out runs/rllib-mappo \
        [--timesteps 400000] [--set payload_mass=(0.2,2.0)] [--address 127.0.0.1:6379] \
        [--lr 3e-4 --minibatch 256 ...: any field of train.rllib_settings.RLlibSettings]

Algorithms (one RLModule "shared" acts for every agent, from its local observation):
  ippo   RLlib's default PPO RLModule; actor and critic see the agent's local observation.
  mappo  the same actor; the critic sees the agent's local observation concatenated with the
         global state env.state() (the "agent-specific global state" of MAPPO). RLlib 2.61
         ships no MAPPO; its master branch has an example whose critic takes the concatenated
         observations of all agents and needs one module per agent. Here the env wrapper
         appends env.state() to each agent's observation and the RLModule's actor reads only
         the local slice, so RLlib's own PPO learner, GAE connector and env runners do the rest.
Observations pass through train.rllib_module.SharedMeanStdFilter: one running mean and std
over all agents' observations (RLlib's MeanStdFilter(multi_agent=True) keeps one per agent,
which normalized each agent's constant squeeze setpoint to 0), the counterpart of train.ppo's
VecNormalize; the evaluation policy (load_rllib_policy, policy_from_algorithm) applies the
same statistics, frozen.

Hyperparameters (the sampling layout included) are one train.rllib_settings.RLlibSettings:
train_rllib(settings=...), or its fields as keywords, or --FIELD on the command line; run.json
stores all of them under "settings".

Writes into --out: run.json, metrics.csv (one row per iteration), checkpoint/ (the last
RLlib checkpoint; checkpoints/iter_K every --checkpoint-every iterations) and tb/ (RLlib's
every numeric entry of RLlib's result, as TensorBoard scalars). --timesteps counts agent-steps,
as train.ppo does. Without --address Ray starts locally with --num-cpus logical CPUs.

    from train.rllib import load_rllib_policy
    policy = load_rllib_policy("runs/rllib-mappo")   # a calt_env Policy, deterministic

The parts live beside it: train.rllib_env (the MultiAgentEnv, the RLModule spec, the
observation filter), train.rllib_cluster (probing and joining Ray), train.rllib_policy (a
run as a calt_env Policy); this module builds the config, trains and holds the command line.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from train.arguments import add_overrides_argument

# The `X as X` imports below re-export: train.rllib keeps offering every name it had before its
# parts moved out (train.rllib_env, train.rllib_cluster, train.rllib_policy); callers and
# tests use them, and RLlib pickled references such as train.rllib.observation_filter into
# the checkpoints of runs written before.
from train.curve import append_csv
from train.rllib_cluster import (
    RAY_GCS_CONNECT_TIMEOUT,
    ClusterUnreachableError,
    check_address,
    init_ray,
)
from train.rllib_env import MODULE_ID, make_multi_agent_env, module_spec, observation_filter
from train.rllib_policy import FILTER_DIR as FILTER_DIR
from train.rllib_policy import LEGACY_FILTER_DIR as LEGACY_FILTER_DIR
from train.rllib_policy import RLlibPolicy as RLlibPolicy
from train.rllib_policy import _filter_stats as _filter_stats
from train.rllib_policy import load_rllib_policy as load_rllib_policy
from train.rllib_policy import policy_from_algorithm as policy_from_algorithm
from train.rllib_settings import RLlibSettings, resolve_settings

ALGOS = ("ippo", "mappo")
ENV_NAME = "calt_env_rllib"


# --- config -------------------------------------------------------------------------------
def build_config(
    algo: str,
    scenario: str,
    overrides: dict[str, Any],
    seed: int,
    settings: RLlibSettings | dict[str, Any] | None = None,
    **hyperparameters: Any,
):
    """RLlib PPOConfig of one run, its hyperparameters from `settings` (RLlibSettings, a dict
    of its fields, or None: the defaults) with any of its fields given as keywords on top,
    as train_rllib takes them. Fixed here, as train.ppo has them: no KL penalty, no
    value-loss clipping (SB3 has none), gradients clipped by their global norm."""
    from ray.rllib.algorithms.ppo import PPOConfig
    from ray.rllib.core.rl_module.multi_rl_module import MultiRLModuleSpec
    from ray.tune.registry import register_env

    import calt_env

    if algo not in ALGOS:
        raise ValueError(f"algo: must be one of {ALGOS}, got {algo!r}")
    hp = resolve_settings(settings, **hyperparameters)
    register_env(ENV_NAME, make_multi_agent_env)
    env_config = {
        "scenario": scenario,
        "overrides": dict(overrides),
        "critic": "state" if algo == "mappo" else "local",
        "reward_scale": hp.reward_scale,
    }
    local_dim = calt_env.parallel_env(scenario, **overrides).task_spec.obs_dim
    spec = module_spec(algo, local_dim, hp)
    return (
        PPOConfig()
        .environment(ENV_NAME, env_config=env_config)
        .framework("torch")
        .env_runners(
            env_runner_cls=_batched_runner() if hp.batched else None,
            num_env_runners=hp.env_runners,
            num_envs_per_env_runner=hp.envs_per_runner,
            num_cpus_per_env_runner=1,
            env_to_module_connector=observation_filter,
        )
        .multi_agent(
            policies={MODULE_ID},
            policy_mapping_fn=lambda agent_id, episode, **kw: MODULE_ID,
        )
        .rl_module(rl_module_spec=MultiRLModuleSpec(rl_module_specs={MODULE_ID: spec}))
        .training(
            train_batch_size_per_learner=hp.train_batch,
            minibatch_size=hp.minibatch,
            num_epochs=hp.epochs,
            lr=hp.lr,
            gamma=hp.gamma,
            lambda_=hp.lambda_,
            clip_param=hp.clip_param,
            vf_loss_coeff=hp.vf_loss_coeff,
            entropy_coeff=hp.entropy_coeff,
            grad_clip=hp.grad_clip,
            grad_clip_by="global_norm",
            use_kl_loss=False,
            vf_clip_param=float("inf"),  # SB3 does not clip the value loss
        )
        .debugging(seed=seed, log_level="ERROR")
    )


def _batched_runner():
    from train.rllib_batched import BatchedMultiAgentEnvRunner

    return BatchedMultiAgentEnvRunner


# --- training -----------------------------------------------------------------------------
def _row(result: dict, iteration: int, start: float, last: tuple[float, int]) -> dict:
    runners = result.get("env_runners", {})
    agent_steps = _total(runners)
    now = time.perf_counter()
    rate = (agent_steps - last[1]) / max(now - last[0], 1e-9)
    return {
        "iteration": iteration,
        "env_steps": int(runners.get("num_env_steps_sampled_lifetime", 0)),
        "agent_steps": agent_steps,
        "episode_return_mean": _num(runners.get("episode_return_mean")),
        "episode_len_mean": _num(runners.get("episode_len_mean")),
        "agent_steps_per_s": round(rate, 1),
        "wall_clock_s": round(now - start, 2),
    }


def _total(runners: dict) -> int:
    value = runners.get("num_agent_steps_sampled_lifetime", 0)
    return int(sum(value.values())) if isinstance(value, dict) else int(value)


def _num(value) -> float:
    try:
        return round(float(value), 4)
    except (TypeError, ValueError):
        return float("nan")


def train_rllib(
    algo: str = "mappo",
    scenario: str = "paper-5.1",
    out: Path | str = Path("runs/rllib"),
    seed: int = 0,
    overrides: dict[str, Any] | None = None,
    iterations: int | None = None,
    timesteps: int | None = None,
    settings: RLlibSettings | dict[str, Any] | None = None,
    address: str | None = None,
    num_cpus: int | None = None,
    threads: int = 1,
    checkpoint_every: int = 0,
    verbose: bool = True,
    callback=None,
    on_iteration=None,
    **hyperparameters: Any,
) -> dict[str, Any]:
    """Train one RLlib run and write its folder; returns the contents of run.json.

    settings: the run's hyperparameters (train.rllib_settings.RLlibSettings, a dict of its
    fields, or None: its defaults); `hyperparameters`, any of its fields as keywords
    (train_batch=2048, lr=3e-4, ...: the call form of train.benchmark), override those. An
    unknown keyword raises ValueError listing the fields. Stops after `iterations`, or once
    `timesteps` agent-steps were sampled (one of them, or 10 iterations when neither is
    given). The returned dict is run.json's contents plus "run_dir" and "checkpoint"
    (absolute paths). `callback(algorithm)`, if given, runs after the last checkpoint is
    saved, before the algorithm stops; `on_iteration(algorithm, row)` after every iteration,
    row being that iteration's metrics.csv row (a learning curve's evaluation, say). Ray is
    shut down at the end only if this call started it; `threads` is torch's in the driver.
    """
    import ray
    import torch

    hp = resolve_settings(settings, **hyperparameters)  # before anything is written
    if iterations is None and timesteps is None:
        iterations = 10
    out = Path(out)
    overrides = dict(overrides or {})
    if address is not None:
        check_address(address)  # before anything is written or started
    torch.set_num_threads(threads)
    out.mkdir(parents=True, exist_ok=True)
    (out / "metrics.csv").unlink(missing_ok=True)
    env_vars = {"NUMBA_NUM_THREADS": "1", "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
    started = init_ray(address, num_cpus or max(1, hp.env_runners) + 1, env_vars)
    config = build_config(algo, scenario, overrides, seed, hp)
    from torch.utils.tensorboard import SummaryWriter

    writer = SummaryWriter(str(out / "tb"))
    algorithm = config.build_algo()
    start = time.perf_counter()
    last = (start, 0)
    iteration, row = 0, {}
    try:
        while True:
            result = algorithm.train()
            iteration += 1
            row = _row(result, iteration, start, last)
            last = (time.perf_counter(), row["agent_steps"])
            append_csv(out / "metrics.csv", row)
            _log_scalars(writer, result, row["agent_steps"])
            if verbose:
                print(_progress_line(algo, row), flush=True)
            if on_iteration is not None:
                on_iteration(algorithm, row)
            if checkpoint_every and iteration % checkpoint_every == 0:
                algorithm.save_to_path(str((out / "checkpoints" / f"iter_{iteration}").resolve()))
            if iterations is not None and iteration >= iterations:
                break
            if timesteps is not None and row["agent_steps"] >= timesteps:
                break
        checkpoint = (out / "checkpoint").resolve()
        algorithm.save_to_path(str(checkpoint))
        wall = time.perf_counter() - start
        run = {
            "algo": algo,
            "scenario": scenario,
            "overrides": overrides,
            "seed": seed,
            "iterations": iteration,
            "timesteps": row.get("agent_steps", 0),
            "env_steps": row.get("env_steps", 0),
            "settings": hp.as_dict(),
            "observation_filter": "one mean and std over all agents (SharedMeanStdFilter)",
            "critic_input": "local observation + env.state()" if algo == "mappo" else "local",
            "wall_clock_s": round(wall, 2),
            "agent_steps_per_s": round(row.get("agent_steps", 0) / max(wall, 1e-9), 1),
            "ray_version": ray.__version__,
            "checkpoint": "checkpoint",  # relative to the run folder
        }
        (out / "run.json").write_text(json.dumps(run, indent=2, default=_jsonable))
        if callback is not None:
            callback(algorithm)
    finally:
        writer.close()
        algorithm.stop()
        if started:
            ray.shutdown()
    return {**run, "run_dir": str(out.resolve()), "checkpoint": str(checkpoint)}


def _log_scalars(writer, result: dict, step: int, prefix: str = "") -> None:
    """Every numeric entry of RLlib's nested result dict, as TensorBoard scalars."""
    for key, value in result.items():
        name = f"{prefix}{key}"
        if isinstance(value, dict):
            _log_scalars(writer, value, step, name + "/")
        elif isinstance(value, (int, float, np.number)) and not isinstance(value, bool):
            writer.add_scalar(name, float(value), step)


def _progress_line(algo: str, row: dict) -> str:
    return (
        f"[{algo}] iter {row['iteration']:4d}  env-steps {row['env_steps']:8d}  "
        f"agent-steps {row['agent_steps']:9d}  return {row['episode_return_mean']:10.2f}  "
        f"{row['agent_steps_per_s']:7.0f} agent-steps/s  {row['wall_clock_s']:7.1f} s"
    )


def _jsonable(value):
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, tuple):
        return list(value)
    raise TypeError(f"not JSON serializable: {value!r}")


# --- command line -------------------------------------------------------------------------
def add_settings_arguments(parser: argparse.ArgumentParser) -> None:
    """One --FIELD option per RLlibSettings field (its help and default), as CleanRL builds
    its CLI from its Args dataclass: --train-batch, --lambda, --hiddens 64,64, --batched."""
    from dataclasses import fields

    defaults = RLlibSettings()
    group = parser.add_argument_group("hyperparameters (train.rllib_settings.RLlibSettings)")
    for f in fields(RLlibSettings):
        flag = "--" + f.name.rstrip("_").replace("_", "-")
        default = getattr(defaults, f.name)
        help_ = f"{f.metadata['help']} (default {default})"
        if isinstance(default, bool):
            group.add_argument(flag, dest=f.name, action="store_true", help=help_)
        elif isinstance(default, tuple):
            group.add_argument(flag, dest=f.name, type=_int_tuple, default=default, help=help_)
        else:
            group.add_argument(flag, dest=f.name, type=type(default), default=default, help=help_)


def _int_tuple(text: str) -> tuple[int, ...]:
    return tuple(int(part) for part in text.split(",") if part.strip())


def main(argv: list[str] | None = None) -> None:
    from dataclasses import fields

    from train.arguments import parse_overrides

    parser = argparse.ArgumentParser(
        prog="python -m train.rllib",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("--algo", choices=ALGOS, default="mappo")
    parser.add_argument("--scenario", default="paper-5.1")
    add_overrides_argument(parser)
    parser.add_argument("--iterations", type=int, default=None)
    parser.add_argument("--timesteps", type=int, default=None, help="agent-steps")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument(
        "--address", default=None, help="HOST:PORT of a running Ray cluster (default: local)"
    )
    parser.add_argument("--num-cpus", type=int, default=None, help="local Ray's logical CPUs")
    parser.add_argument("--threads", type=int, default=1, help="torch threads of the learner")
    parser.add_argument("--checkpoint-every", type=int, default=0, help="iterations (0: last)")
    add_settings_arguments(parser)
    args = parser.parse_args(argv)
    if args.address not in (None, "auto", "local") and "ray" not in sys.modules:
        os.environ.setdefault(*RAY_GCS_CONNECT_TIMEOUT)  # read when ray is imported
    try:
        settings = RLlibSettings(**{f.name: getattr(args, f.name) for f in fields(RLlibSettings)})
        run = train_rllib(
            algo=args.algo,
            scenario=args.scenario,
            out=args.out,
            seed=args.seed,
            overrides=parse_overrides(args.overrides),
            iterations=args.iterations,
            timesteps=args.timesteps,
            settings=settings,
            address=args.address,
            num_cpus=args.num_cpus,
            threads=args.threads,
            checkpoint_every=args.checkpoint_every,
        )
    except (ClusterUnreachableError, ValueError) as exc:
        parser.exit(2, f"train.rllib: {exc}\n")  # one line, no traceback, status 2
    print(json.dumps(run, indent=2, default=_jsonable))


if __name__ == "__main__":
    os.environ.setdefault("RAY_DEDUP_LOGS", "0")
    main()
