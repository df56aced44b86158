"""RLlib PPO's training speed beside SB3 PPO's, on one setting, in one run.

    python -m benchmarks.rllib_speed [--iterations 3] [--write docs/benchmarks.md]

Setting: paper-5.1 (N = 2), PPO with 4,000 agent-steps (2,000 env-steps) per update, 10
epochs, minibatches of 256, a 64-64 tanh MLP, 1 torch thread. SB3: PPO("MlpPolicy") on
make_vec_env(16) behind VecNormalize, n_steps = 125, as train.ppo builds it. RLlib
(train.rllib.build_config): IPPO with 1 and 2 env runners (1 env each), 1 runner with 4 and
with 16 envs, each both as RLlib's loop over env copies and as one TransportBatch
(train.rllib_batched, --batched), and MAPPO with 1 runner. Each RLlib row's
agent-steps/s is taken over the iterations after the first (which holds the warm-up); the
sampling share columns come from RLlib's own timers of the last iteration. Needs the
`rllib` and `train` extras (make setup-rllib). Writes its section between its markers.
"""

from __future__ import annotations

import argparse
import os
import time
from pathlib import Path

from benchmarks.report import describe, publish

START, END = "<!-- rllib-speed:start -->", "<!-- rllib-speed:end -->"
SCENARIO = "paper-5.1"
TRAIN_BATCH, MINIBATCH, EPOCHS = 2000, 256, 10  # env-steps; agent-steps; passes
# (algo, env runners, envs per runner, batched: the runner's envs as one TransportBatch)
ROWS = (
    ("ippo", 1, 1, False),
    ("ippo", 2, 1, False),
    ("ippo", 1, 4, False),
    ("ippo", 1, 4, True),
    ("ippo", 1, 16, False),
    ("ippo", 1, 16, True),
    ("mappo", 1, 1, False),
)


def sb3_fps(iterations: int) -> tuple[float, float]:
    """SB3 PPO agent-steps/s over `iterations` updates after a warm-up update: of the whole
    training, and of its rollouts alone."""
    import torch
    from stable_baselines3 import PPO
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.vec_env import VecMonitor, VecNormalize

    import calt_env

    torch.set_num_threads(1)
    venv = calt_env.make_vec_env(SCENARIO, n_envs=16, seed=0)
    venv = VecNormalize(VecMonitor(venv), norm_obs=True, norm_reward=True, gamma=0.99)
    n_steps = 2 * TRAIN_BATCH // venv.num_envs  # 4,000 agent-steps per update
    model = PPO(
        "MlpPolicy", venv, n_steps=n_steps, batch_size=MINIBATCH, n_epochs=EPOCHS,
        learning_rate=3e-4, gamma=0.99, gae_lambda=0.95, seed=0, device="cpu", verbose=0,
    )  # fmt: skip
    per_update = n_steps * venv.num_envs
    model.learn(per_update)  # warm-up: numba, torch

    class RolloutTimer(BaseCallback):
        seconds = 0.0

        def _on_rollout_start(self) -> None:
            self.t0 = time.perf_counter()

        def _on_rollout_end(self) -> None:
            RolloutTimer.seconds += time.perf_counter() - self.t0

        def _on_step(self) -> bool:
            return True

    start = time.perf_counter()
    model.learn(per_update * iterations, callback=RolloutTimer(), reset_num_timesteps=False)
    work = per_update * iterations
    return work / (time.perf_counter() - start), work / RolloutTimer.seconds


def rllib_rates(algo: str, runners: int, envs: int, batched: bool, iterations: int) -> dict:
    """agent-steps/s of training, and the env's share of a runner's sampling time."""
    import ray

    from train.rllib import build_config, init_ray

    init_ray(None, runners + 1, {"NUMBA_NUM_THREADS": "1", "OMP_NUM_THREADS": "1"})
    try:
        config = build_config(
            algo, SCENARIO, {}, 0, env_runners=runners, envs_per_runner=envs,
            train_batch=TRAIN_BATCH, minibatch=MINIBATCH, epochs=EPOCHS, batched=batched,
        )  # fmt: skip
        algorithm = config.build_algo()
        algorithm.train()  # warm-up iteration
        first = _agent_steps(algorithm.train())
        start = time.perf_counter()
        for _ in range(iterations - 1):
            result = algorithm.train()
        wall = time.perf_counter() - start
        rate = (_agent_steps(result) - first) / wall
        timers, runner = result["timers"], result["env_runners"]
        sample = float(timers["env_runner_sampling_timer"])
        learn = float(timers["learner_update_timer"])
        # env_step_timer times one (vector) step of one runner: envs env-steps.
        vector_steps = int(runner["num_env_steps_sampled"]) / (max(1, runners) * envs)
        env_share = float(runner["env_step_timer"]) * vector_steps / float(runner["sample"])
        algorithm.stop()
    finally:
        ray.shutdown()
    return {
        "rate": rate,
        "sample_share": sample / (sample + learn),
        "sample_rate": 2 * TRAIN_BATCH / sample,
        "env_share": env_share,
    }


def _batched_verdict(rows: list[tuple]) -> str:
    """One sentence: one TransportBatch per runner against RLlib's env copies, per width."""
    rate = {(algo, r, e, batched): m for algo, r, e, batched, m in rows}
    parts = []
    for (algo, r, e, batched), m in rate.items():
        copies = rate.get((algo, r, e, False))
        if batched and copies:
            parts.append(
                f"{r} x {e}: {m['rate'] / copies['rate']:.2f}x the training rate and "
                f"{m['sample_rate'] / copies['sample_rate']:.2f}x the sampling rate of the copies"
            )
    if not parts:
        return "No row compares one TransportBatch with RLlib's env copies."
    return (
        "One TransportBatch per env runner (train.rllib_batched; `--batched`) against "
        "RLlib's loop over env copies: " + "; ".join(parts) + "."
    )


def _agent_steps(result: dict) -> int:
    value = result["env_runners"]["num_agent_steps_sampled_lifetime"]
    return int(sum(value.values())) if isinstance(value, dict) else int(value)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog="python -m benchmarks.rllib_speed", description=__doc__)
    parser.add_argument("--iterations", type=int, default=3, help="timed updates per row + 1")
    parser.add_argument("--write", type=Path, default=None)
    args = parser.parse_args(argv)
    import ray

    load_before = os.getloadavg()
    sb3, sb3_sampling = sb3_fps(args.iterations - 1)
    rows = [(*row, rllib_rates(*row, args.iterations)) for row in ROWS]
    load_after = os.getloadavg()
    lines = [
        START,
        "## RLlib beside SB3: training speed",
        "",
        f"`python -m benchmarks.rllib_speed`: {SCENARIO} (N = 2), {2 * TRAIN_BATCH:,} "
        f"agent-steps per PPO update, {EPOCHS} epochs, minibatch {MINIBATCH}, 64-64 MLP, "
        f"1 torch thread; Ray {ray.__version__}, local. {describe()}.",
        "",
        f"Load average (1 min) {load_before[0]:.2f} before, {load_after[0]:.2f} after (one "
        "training process makes about 1, a run with an env runner about 2).",
        "",
        "| trainer | env runners x envs | agent-steps/s | ratio to SB3 | sampling share "
        "| agent-steps/s while sampling | env share of sampling |",
        "| --- | --- | --- | --- | --- | --- | --- |",
        f"| SB3 PPO (make_vec_env, 16 envs) | 1 process | {sb3:,.0f} | 1.00x | "
        f"{sb3 / sb3_sampling:.0%} | {sb3_sampling:,.0f} | |",
    ]
    for algo, r, e, batched, m in rows:
        kind = "one TransportBatch" if batched else "copies"
        lines.append(
            f"| RLlib {algo.upper()} | {r} x {e} ({kind}) | {m['rate']:,.0f} | "
            f"{m['rate'] / sb3:.3f}x "
            f"| {m['sample_share']:.0%} | {m['sample_rate']:,.0f} | {m['env_share']:.0%} |"
        )
    lines += [
        "",
        "agent-steps/s: the whole training loop (sampling and PPO updates). Sampling share: "
        "the time spent collecting rollouts over the total (RLlib: its sampling and learner "
        "timers of the last iteration; SB3: collect_rollouts), and the rate while sampling. "
        "Env share: RLlib's env_step_timer (one MultiAgentEnv.step of the "
        "calt_env ParallelEnv, or of the runner's vector of them) times the steps, over the "
        "runner's sampling time; the rest is RLlib's per-step work (connectors, module "
        "inference, episode bookkeeping).",
        "",
        "On one 2-core machine RLlib is for scale-out, not for speed: its per-step overhead "
        "in the env runner dominates, and a second env runner competes with the learner for "
        "the same two cores.",
        "",
        _batched_verdict(rows),
        END,
    ]
    publish("\n".join(lines), args.write, START, END)


if __name__ == "__main__":
    main()
