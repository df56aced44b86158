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
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import socket
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from train.curve import append_csv
from train.ppo import add_overrides_argument
from train.rllib_settings import RLlibSettings, resolve_settings

ALGOS = ("ippo", "mappo")
MODULE_ID = "shared"
ENV_NAME = "calt_env_rllib"
# The connector directories of the observation statistics in a checkpoint's
# env_runner/env_to_module_connector/: this module's, and RLlib's per-agent MeanStdFilter of
# runs written before issue 27's fix (they still load, with their per-agent statistics).
FILTER_DIR, LEGACY_FILTER_DIR = "SharedMeanStdFilter", "MeanStdFilter"


class ClusterUnreachableError(ConnectionError):
    """--address names no Ray cluster one can connect to: nothing answers there, something
    that is not a Ray head answers, or ray.init could not connect."""


# --- environment ------------------------------------------------------------------------
def make_multi_agent_env(env_config: dict[str, Any]):
    """An RLlib MultiAgentEnv over calt_env.parallel_env.

    env_config: scenario, overrides (dict), critic ("local" or "state"), reward_scale
    (default 1; rewards are multiplied by it, RLlib having no reward normalization of its
    own). With critic "state", each agent's observation is its local observation followed by
    env.state().
    """
    from ray.rllib.env.multi_agent_env import MultiAgentEnv

    import calt_env
    from calt_env.task import action_space, observation_space

    class CaltMultiAgentEnv(MultiAgentEnv):
        def __init__(self, config: dict[str, Any]) -> None:
            super().__init__()
            self.par_env = calt_env.parallel_env(
                config.get("scenario", "paper-5.1"), **config.get("overrides", {})
            )
            self.with_state = config.get("critic", "local") == "state"
            self.reward_scale = float(config.get("reward_scale", 1.0))
            self.local_dim = self.par_env.task_spec.obs_dim
            dim = self.local_dim + (self.par_env.state_space.shape[0] if self.with_state else 0)
            self.possible_agents = list(self.par_env.possible_agents)
            self.agents = list(self.possible_agents)
            self.observation_spaces = {a: observation_space(dim) for a in self.possible_agents}
            self.action_spaces = {a: action_space(3) for a in self.possible_agents}

        def _obs(self, obs: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
            if not self.with_state:
                return obs
            state = self.par_env.state()
            return {a: np.concatenate([o, state]) for a, o in obs.items()}

        def reset(self, *, seed=None, options=None):
            obs, infos = self.par_env.reset(seed=seed, options=options)
            self.agents = list(self.par_env.agents)
            return self._obs(obs), infos

        def step(self, action_dict):
            actions = {a: np.asarray(v, dtype=np.float64) for a, v in action_dict.items()}
            obs, rewards, terms, truncs, infos = self.par_env.step(actions)
            if self.reward_scale != 1.0:
                rewards = {a: r * self.reward_scale for a, r in rewards.items()}
            terms["__all__"] = all(terms.values())
            truncs["__all__"] = all(truncs.values())
            self.agents = list(self.par_env.agents)
            return self._obs(obs), rewards, terms, truncs, infos

    return CaltMultiAgentEnv(env_config)


# --- the RLModules -----------------------------------------------------------------------
def module_spec(algo: str, local_dim: int, settings: RLlibSettings):
    """RLModuleSpec of the shared module: IPPO's train.rllib_module.LocalCriticRLModule (actor
    and critic apart, as SB3's MlpPolicy has them) or MAPPO's CentralCriticRLModule; hidden
    layers settings.hiddens (tanh), log std starting at settings.log_std_init."""
    from dataclasses import asdict

    from ray.rllib.core.rl_module.default_model_config import DefaultModelConfig
    from ray.rllib.core.rl_module.rl_module import RLModuleSpec

    from train.rllib_module import CentralCriticRLModule, LocalCriticRLModule

    if algo == "mappo":
        return RLModuleSpec(
            module_class=CentralCriticRLModule,
            model_config={
                "local_dim": local_dim,
                "hiddens": list(settings.hiddens),
                "log_std_init": settings.log_std_init,
            },
        )
    default = DefaultModelConfig(
        fcnet_hiddens=list(settings.hiddens), fcnet_activation="tanh", vf_share_layers=False
    )
    return RLModuleSpec(
        module_class=LocalCriticRLModule,
        model_config={**asdict(default), "log_std_init": settings.log_std_init},
    )


def observation_filter(env=None, spaces=None, device=None):
    """The env-to-module connector of every run: one observation normalization for all
    agents (train.rllib_module.SharedMeanStdFilter). The signature is RLlib's
    env_to_module_connector factory's; its arguments are not needed."""
    from train.rllib_module import SharedMeanStdFilter

    return SharedMeanStdFilter()


# --- Ray ----------------------------------------------------------------------------------
# What a client sends first on an HTTP/2 connection (RFC 9113, section 3.4): the connection
# preface and a SETTINGS frame, here an empty one (length 0, type 0x4, no flags, stream 0).
HTTP2_PREFACE = b"PRI * HTTP/2.0\r\n\r\nSM\r\n\r\n"
HTTP2_EMPTY_SETTINGS = b"\x00\x00\x00\x04\x00\x00\x00\x00\x00"
HTTP2_SETTINGS = 0x4
# Ray's own knobs that bound ray.init(address=HOST:PORT) once the probe passed, each set only
# if the environment does not set it: one GCS connection attempt (Ray's default, 20 of them
# about 40 s each, kept a driver waiting for minutes), and 10 s, not 30 s, for the GCS to
# answer that attempt. RAY_py_gcs_connect_timeout_s is read when ray is imported: main()
# sets it beforehand; RAY_gcs_server_port_wait_time_s is read by ray.init itself.
RAY_CONNECT_ATTEMPTS = ("RAY_gcs_server_port_wait_time_s", "1")
RAY_GCS_CONNECT_TIMEOUT = ("RAY_py_gcs_connect_timeout_s", "10")


def _split_address(address: str) -> tuple[str, int]:
    """(host, port) of HOST:PORT or ray://HOST:PORT; [IPv6] hosts lose their brackets."""
    target = address.removeprefix("ray://")
    host, sep, port = target.rpartition(":")
    if not sep or not host or not port.isdigit():
        raise ValueError(f"--address: expected HOST:PORT (or ray://HOST:PORT), got {address!r}")
    return host.strip("[]"), int(port)


def _read_upto(sock: socket.socket, n: int, deadline: float) -> bytes:
    """Up to n bytes from sock: fewer if the peer closes first; raises TimeoutError when the
    deadline (time.monotonic()) passes before n bytes came."""
    data = b""
    while len(data) < n:
        remaining = deadline - time.monotonic()
        if remaining <= 0:
            raise TimeoutError
        sock.settimeout(remaining)
        chunk = sock.recv(n - len(data))
        if not chunk:
            break
        data += chunk
    return data


def _is_http2_settings(header: bytes) -> bool:
    """Whether 9 bytes are the header of a server's first HTTP/2 frame: SETTINGS (type 0x4),
    not an acknowledgement (flag 0x1 clear), on stream 0, its length a multiple of 6."""
    if len(header) != 9:
        return False
    length = int.from_bytes(header[:3], "big")
    stream = int.from_bytes(header[5:9], "big") & 0x7FFF_FFFF
    return header[3] == HTTP2_SETTINGS and not header[4] & 0x1 and stream == 0 and length % 6 == 0


def _tls_enabled() -> bool:
    """Whether Ray's gRPC uses TLS here (RAY_USE_TLS, read as Ray reads it)."""
    return os.environ.get("RAY_USE_TLS", "0").lower() in ("1", "true")


def _http2_refusal(sock: socket.socket, timeout: float) -> str | None:
    """None when the peer of a connected sock answers the HTTP/2 client preface and an empty
    SETTINGS frame with a SETTINGS frame within `timeout` seconds; else what it did instead."""
    deadline = time.monotonic() + timeout
    try:
        sock.sendall(HTTP2_PREFACE + HTTP2_EMPTY_SETTINGS)
        header = _read_upto(sock, 9, deadline)
    except TimeoutError:
        return f"it accepted a connection but sent nothing back within {timeout:g} s"
    except OSError as exc:
        return f"it broke the connection ({exc})"
    if _is_http2_settings(header):
        return None
    if not header:
        return "it closed the connection without answering"
    sock.settimeout(0.2)
    with contextlib.suppress(OSError):  # a little more of the answer, for the message
        header += sock.recv(40 - len(header))
    first_line = header.split(b"\n")[0].strip()
    return f"it answered {first_line!r}"


def check_address(address: str, timeout: float = 5.0) -> None:
    """Raise ClusterUnreachableError within about 2 * `timeout` seconds (connection, answer)
    unless host:port of a Ray address answers as a Ray head's port does; Ray is neither
    started nor imported.

    A Ray head's GCS port (and the Ray Client server of ray://) is a gRPC server, i.e. HTTP/2:
    the probe sends the HTTP/2 client preface and an empty SETTINGS frame and requires the
    first bytes back to be the header of a SETTINGS frame. A closed port, a listener that
    answers otherwise (an HTTP/1.x server answers "HTTP/1." text or closes) or one that stays
    silent fails here, in one message, where ray.init(address=...) would retry for minutes.
    It tells gRPC from the rest, not a GCS from other gRPC servers (a raylet's port passes).
    With RAY_USE_TLS set only the TCP connection is checked (the GCS then speaks TLS first).
    "auto" and "local" are left to Ray.
    """
    if address in ("auto", "local"):
        return
    host, port = _split_address(address)
    try:
        sock = socket.create_connection((host, port), timeout=timeout)
    except OSError as exc:
        raise ClusterUnreachableError(
            f"no Ray cluster answers at {address} ({exc}); start one with "
            f"`ray start --head --port={port}` or leave out --address to run Ray locally"
        ) from None
    with sock:
        refusal = None if _tls_enabled() else _http2_refusal(sock, timeout)
    if refusal is not None:
        raise ClusterUnreachableError(
            f"{address} is not a Ray cluster: {refusal}, where a Ray head's GCS port answers "
            f"gRPC (HTTP/2) at once; give the address `ray start --head` prints, or leave out "
            f"--address to run Ray locally"
        )


def init_ray(address: str | None, num_cpus: int, env_vars: dict[str, str]) -> bool:
    """Connect to the cluster at `address`, or start Ray locally; False when Ray was already
    initialized in this process (then the caller leaves it running).

    With an address, check_address probes it first, ray.init makes one connection attempt
    (RAY_CONNECT_ATTEMPTS, unless the environment sets that knob) and a failure of ray.init
    to connect raises ClusterUnreachableError with Ray's message.
    """
    import ray

    if ray.is_initialized():
        return False
    runtime_env = {"env_vars": env_vars}
    if address is None:
        ray.init(
            address="local",  # a new local instance, even if a cluster runs on this machine
            num_cpus=num_cpus,
            include_dashboard=False,
            log_to_driver=False,
            runtime_env=runtime_env,
        )
        return True
    check_address(address)
    knob, value = RAY_CONNECT_ATTEMPTS
    preset = knob in os.environ
    os.environ.setdefault(knob, value)
    try:
        ray.init(address=address, log_to_driver=False, runtime_env=runtime_env)
    except (OSError, RuntimeError) as exc:  # Ray raises ConnectionError or RuntimeError
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise ClusterUnreachableError(
            f"could not connect to the Ray cluster at {address}: {first}"
        ) from None
    finally:
        if not preset:
            del os.environ[knob]
    return True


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


# --- evaluation: a restored checkpoint as a calt_env Policy ---------------------------------
class RLlibPolicy:
    """The shared RLModule of an RLlib run acting for all B x N agents (deterministic: the
    mean of its Gaussian, clipped to [-1, 1]).

    Observations go through the run's frozen observation statistics, as in training: mean
    and std (obs_dim,), one normalization for every agent (SharedMeanStdFilter), or
    (N, obs_dim), one per agent, for a run written before issue 27's fix. The actor reads
    only the local observation, so the policy runs from calt_env.evaluation.rollout's
    (B, N, obs_dim) arrays (decentralized execution).
    """

    def __init__(
        self, module, mean: np.ndarray, std: np.ndarray, clip: float | None, n_agents: int
    ) -> None:
        import torch

        self.module, self.torch = module, torch
        self.mean, self.std, self.clip = mean, std, clip  # (obs_dim,) or (N, obs_dim) each
        self.n_agents = n_agents
        self.local_dim = mean.shape[-1]
        self.full_dim = int(module.observation_space.shape[0])
        self.spec = None

    def reset(self, spec, n_envs: int, seed: int | None = None) -> None:
        if spec.obs_dim != self.local_dim or spec.n_agents != self.n_agents:
            raise ValueError(
                f"policy trained on N = {self.n_agents}, obs_dim = {self.local_dim}; "
                f"got N = {spec.n_agents}, obs_dim = {spec.obs_dim}"
            )
        self.spec, self.n_envs = spec, n_envs

    def reset_envs(self, mask: np.ndarray) -> None:  # memoryless
        pass

    def normalize(self, obs: np.ndarray) -> np.ndarray:
        """(B, N, obs_dim) local observations as the module saw them in training:
        clip((obs - mean) / std, -clip, clip)."""
        x = (np.asarray(obs, dtype=np.float64) - self.mean) / self.std
        return np.clip(x, -self.clip, self.clip) if self.clip else x

    def act(self, obs: np.ndarray) -> np.ndarray:
        from ray.rllib.core.columns import Columns

        x = self.normalize(obs)
        B, N, _ = x.shape
        flat = np.zeros((B * N, self.full_dim), dtype=np.float32)
        flat[:, : self.local_dim] = x.reshape(B * N, -1)  # the actor reads only this slice
        with self.torch.no_grad():
            out = self.module.forward_inference({Columns.OBS: self.torch.from_numpy(flat)})
        logits = out[Columns.ACTION_DIST_INPUTS].numpy()
        mean = logits[:, : logits.shape[1] // 2]
        return np.clip(mean.astype(float), -1.0, 1.0).reshape(B, N, -1)


def _filter_stats(filter_state: dict, agents: list[str], local_dim: int):
    """(mean, std, clip) of an observation filter's state, the local slice only: (obs_dim,)
    each for SharedMeanStdFilter's single entry, (N, obs_dim) for a per-agent MeanStdFilter's
    (runs written before issue 27's fix). std has RLlib's SMALL_NUMBER added, as the filter
    divides by it."""
    from ray.rllib.utils.filter import RunningStat
    from ray.rllib.utils.numpy import SMALL_NUMBER

    from train.rllib_module import SharedMeanStdFilter

    shared = SharedMeanStdFilter.KEY in filter_state
    keys = [SharedMeanStdFilter.KEY] if shared else agents
    means, stds = [], []
    for key in keys:
        (stats,) = filter_state[key]["running_stats"]
        rs = RunningStat.from_state(stats)
        means.append(np.asarray(rs.mean, dtype=np.float64)[:local_dim])
        stds.append(np.asarray(rs.std, dtype=np.float64)[:local_dim] + SMALL_NUMBER)
    mean, std = np.stack(means), np.stack(stds)
    if shared:
        mean, std = mean[0], std[0]
    return mean, std, filter_state[keys[0]]["clip_by_value"]


def _policy(module, filter_state: dict, env_config: dict) -> RLlibPolicy:
    import calt_env
    from train.ppo import as_tuples

    par = calt_env.parallel_env(env_config["scenario"], **as_tuples(env_config["overrides"]))
    mean, std, clip = _filter_stats(filter_state, par.possible_agents, par.task_spec.obs_dim)
    return RLlibPolicy(module, mean, std, clip, len(par.possible_agents))


def policy_from_algorithm(algorithm) -> RLlibPolicy:
    """The RLlibPolicy of a live Algorithm: its learner's module, and the filter statistics
    of its local env runner (synchronized with the remote ones after every iteration, and
    the ones a checkpoint stores)."""
    from ray.rllib.core import COMPONENT_ENV_TO_MODULE_CONNECTOR

    module = algorithm.get_module(MODULE_ID)
    runner = algorithm.env_runner_group.local_env_runner
    pipeline = runner.get_state(components=COMPONENT_ENV_TO_MODULE_CONNECTOR)
    (stats,) = [v for k, v in pipeline[COMPONENT_ENV_TO_MODULE_CONNECTOR].items() if "MeanStd" in k]
    return _policy(module, stats, algorithm.config.env_config)


def load_rllib_policy(run_dir: Path | str) -> RLlibPolicy:
    """The calt_env Policy of a run folder written by train_rllib (no Ray cluster needed):
    the shared RLModule and the observation statistics restored from the run's last
    checkpoint (a run written before issue 27's fix: its per-agent MeanStdFilter's).
    `policy.run` holds run.json and `policy.env_overrides` the config overrides its
    observations need, as train.ppo's load_policy gives them.

        policy = load_rllib_policy("runs/m")
        record = rollout(policy, policy.run["scenario"], seed=0, n_envs=10,
                         **policy.env_overrides)
    """
    from gymnasium import spaces
    from ray.rllib.connectors.env_to_module import MeanStdFilter
    from ray.rllib.core.rl_module.rl_module import RLModule

    import calt_env
    from train.ppo import as_tuples
    from train.rllib_module import SharedMeanStdFilter

    run_dir = Path(run_dir).resolve()  # RLlib reads a relative checkpoint path as a bad URI
    run = json.loads((run_dir / "run.json").read_text())
    ckpt = run_dir / run["checkpoint"]
    module = RLModule.from_checkpoint(ckpt / "learner_group" / "learner" / "rl_module" / MODULE_ID)
    module.eval()
    agents = calt_env.parallel_env(run["scenario"], **as_tuples(run["overrides"])).possible_agents
    space = spaces.Dict({a: module.observation_space for a in agents})
    connectors = ckpt / "env_runner" / "env_to_module_connector"
    if (connectors / FILTER_DIR).is_dir():
        stats = SharedMeanStdFilter(input_observation_space=space)
        stats.restore_from_path(connectors / FILTER_DIR)
    else:
        # (MeanStdFilter(input_observation_space=...) fails in RLlib 2.61: the space is set
        # before clip_by_value; setting it afterwards works.)
        stats = MeanStdFilter(multi_agent=True)
        stats.input_observation_space = space
        stats.restore_from_path(connectors / LEGACY_FILTER_DIR)
    policy = _policy(module, stats.get_state(), run)
    policy.run, policy.env_overrides = run, as_tuples(run["overrides"])
    return policy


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

    from train.ppo import parse_overrides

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
