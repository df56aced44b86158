"""The RL benchmark: learners against the paper's adaptive law, over seeds, with intervals.

    python -m train.benchmark [--workers 2] [--only a,b] [--learners none,integral]
        [--seeds 5] [--scale 1.0] [--reuse] [--quick]

The protocol (train/protocol.py):
  * settings (a)-(d), each drawing every episode's initial condition (and in (b) the mass);
  * learners: PPO memoryless, PPO with the velocity-error integral observation, RecurrentPPO
    (SB3; hyperparameters from train/hyperparameters.json, python -m train.tune, where an
    entry names them, else train.ppo.PPOSettings' defaults), and RLlib's IPPO and MAPPO
    (train.rllib; on the settings of RLLIB_SHARE only, with that share of the budget; they
    need the `rllib` extra, i.e. run this from .venv-rllib);
  * TRAIN_SEEDS training runs per (setting, learner); the final policy of each is scored on
    the TEST_SEED held-out episodes, the same ones every scripted controller is scored on;
    learning curves and the tuned reference's gain use the VALIDATION_SEED episodes;
  * scores normalized (0: zero policy, 1: the true-mass law with its gain tuned on the
    reward); IQM with stratified-bootstrap 95 % intervals over training seeds, and the
    probability of improvement over the adaptive law (train/stats.py, rliable).
It writes a section of --doc (between its markers), learning curves (PNG beside it), and the
trained models with their run.json under --models. `--quick` runs the same pipeline tiny.
"""

from __future__ import annotations

import argparse
import csv
import functools
import json
import math
import os
import shutil
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from benchmarks.report import write_section
from train.protocol import (
    ALL_LEARNERS,
    RECURRENT_SHARE,
    RLLIB_LEARNERS,
    RLLIB_SETTINGS,
    RLLIB_SHARE,
    SETTINGS,
    TEST_EPISODES,
    TEST_SEED,
    TRAIN_SEEDS,
    VALIDATION_SEED,
    Setting,
    hyperparameter_source,
    tuned_hyperparameters,
)

START, END = "<!-- rl-benchmark:start -->", "<!-- rl-benchmark:end -->"
ADAPTIVE, ZERO, PAPER_REF, TUNED_REF = "adaptive", "zero", "known_mass", "known_mass_tuned"
# Per-episode metrics kept for every policy (calt_env.evaluation.metrics).
KEPT = (
    "return",
    "success",
    "steady_state_velocity_error",
    "payload_velocity_rmse",
    "velocity_settling_time",
)
QUICK = dict(
    seeds=2, episodes=4, eval_episodes=2, timesteps=1024, n_envs=2, n_steps=32, reps=200,
    tune_episodes=4, tune_grid=(0.1, 0.3, 1.0),
    rllib=dict(envs_per_runner=1, train_batch=256, minibatch=64, epochs=1),
)  # fmt: skip
FULL = dict(reps=5_000, tune_episodes=32, tune_grid=None)
# The relative cost of each learner's agent-step, by which the longest jobs start first.
STEP_COST = {"recurrent": 3.0, **dict.fromkeys(RLLIB_LEARNERS, 10.0)}


def budget_share(key: str, learner: str) -> float:
    """The share of setting `key`'s budget that `learner` trains for."""
    if learner in RLLIB_LEARNERS:
        return RLLIB_SHARE[key]
    return RECURRENT_SHARE if learner == "recurrent" else 1.0


@dataclass(frozen=True)
class Job:
    """One training run and its held-out evaluation."""

    setting: str
    learner: str
    seed: int
    timesteps: int
    run_dir: str
    hyperparameters: dict
    eval_freq: int
    eval_episodes: int
    test_episodes: int
    reuse: bool


def run_job(job: Job) -> dict[str, Any]:
    """Train one run (or, with --reuse, take a finished run trained as `job` asks) and score
    its final policy on the held-out episodes. A reused run is scored again, so that every
    row of a table comes from the same evaluation code. Runs in a worker process with one
    torch and one numba thread."""
    import numba
    import torch

    from calt_env.evaluation import metrics, rollout

    torch.set_num_threads(1)
    numba.set_num_threads(1)  # the evaluations too (RLlib's runs sample in this process)
    run_dir = Path(job.run_dir)
    result_path = run_dir / "result.json"
    setting = SETTINGS[job.setting]
    stored = None
    if job.reuse and result_path.exists():
        stored = json.loads(result_path.read_text())
        if not _same_job(stored, asdict(job), setting):
            stored = None
    start = time.perf_counter()
    if stored is None:
        result_path.unlink(missing_ok=True)  # an interrupted retrain must not look finished
        train_job = train_rllib_job if job.learner in RLLIB_LEARNERS else train_sb3_job
        policy = train_job(job, setting)
        wall = round(time.perf_counter() - start, 1)
    else:
        policy = load_job_policy(job)
        wall = stored["wall_clock_s"]  # the training run's own time
    record = rollout(
        policy, setting.scenario, seed=TEST_SEED, n_envs=job.test_episodes, **policy.env_overrides
    )
    per_episode = metrics(record)
    result = {
        "job": asdict(job),
        "run": policy.run,
        "wall_clock_s": wall,
        "episodes": {k: [_finite_or_none(v) for v in per_episode[k]] for k in KEPT},
    }
    result_path.write_text(json.dumps(result))
    return {**result, "reused": stored is not None}


def load_job_policy(job: Job):
    """The final policy of a finished run folder, SB3's or RLlib's."""
    if job.learner in RLLIB_LEARNERS:
        from train.rllib import load_rllib_policy

        return load_rllib_policy(job.run_dir)
    from train.ppo import load_policy

    return load_policy(job.run_dir)


def _same_job(stored: dict, job: dict, setting: Setting) -> bool:
    """True when a stored result (result.json: its job and its run's run.json) was trained as
    `job` on `setting` would be: the same setting, learner, seed, budget, hyperparameters and
    curve evaluations, and the same scenario and config overrides (a setting whose
    definition changed is trained again), both sides as JSON gives them back. Only then does
    --reuse take it; the test episodes do not matter, as a reused run is scored again."""
    ignore = ("reuse", "run_dir", "test_episodes")

    def as_json(value) -> str:  # tuples as lists, keys sorted: as result.json holds them
        return json.dumps(json.loads(json.dumps(value)), sort_keys=True)

    def key(values: dict) -> str:
        return as_json({k: v for k, v in values.items() if k not in ignore})

    run = stored.get("run", {})
    return (
        key(stored["job"]) == key(job)
        and run.get("scenario") == setting.scenario
        and as_json(run.get("overrides")) == as_json(setting.overrides)
    )


def train_sb3_job(job: Job, setting: Setting):
    """Train one SB3 run (train.ppo); its final policy."""
    from train.ppo import train

    train(
        setting.scenario,
        job.timesteps,
        job.seed,
        job.run_dir,
        job.learner,
        setting.overrides,
        job.hyperparameters,
        eval_freq=job.eval_freq,
        eval_episodes=job.eval_episodes,
        progress_bar=False,
    )
    return load_job_policy(job)


def train_rllib_job(job: Job, setting: Setting):
    """Train one RLlib run (train.rllib, local Ray) with the learning curve train.ppo writes
    (eval.csv: validation episodes every eval_freq agent-steps and at the end); its final
    policy, restored from the run's checkpoint."""
    from train.ppo import append_csv, evaluate_policy
    from train.rllib import policy_from_algorithm, train_rllib

    curve = Path(job.run_dir) / "eval.csv"
    curve.unlink(missing_ok=True)
    state = {"next": 0, "last": -1, "row": {}, "start": time.perf_counter()}

    def evaluate(algorithm, steps: int) -> None:
        summary = evaluate_policy(
            policy_from_algorithm(algorithm), setting.scenario, setting.overrides,
            job.eval_episodes, VALIDATION_SEED,
        )  # fmt: skip
        wall = round(time.perf_counter() - state["start"], 2)
        append_csv(curve, {"timesteps": steps, "wall_clock_s": wall, **summary})
        state["last"] = steps

    def on_iteration(algorithm, row: dict) -> None:
        state["row"] = row
        steps = row["agent_steps"]
        if steps >= state["next"]:  # at most once per eval_freq, however long an iteration
            state["next"] = (steps // job.eval_freq + 1) * job.eval_freq
            evaluate(algorithm, steps)

    def at_end(algorithm) -> None:
        steps = state["row"].get("agent_steps", 0)
        if state["last"] != steps:
            evaluate(algorithm, steps)

    train_rllib(
        algo=job.learner,
        scenario=setting.scenario,
        out=job.run_dir,
        seed=job.seed,
        overrides=setting.overrides,
        timesteps=job.timesteps,
        verbose=False,
        callback=at_end,
        on_iteration=on_iteration,
        **job.hyperparameters,
    )
    return load_job_policy(job)


def _finite_or_none(value: float) -> float | None:
    return float(value) if math.isfinite(value) else None


def baseline_rows(
    setting: Setting, seed: int, episodes: int, tuning: dict[str, Any] = FULL
) -> dict[str, dict[str, Any]]:
    """Per-episode metrics of the scripted policies on the `seed` episodes, and the gain the
    tuned reference found on the validation episodes."""
    from calt_env import scenarios
    from calt_env.baselines import AdaptiveController, KnownMassController, ZeroPolicy
    from calt_env.baselines.known_mass import DEFAULT_FORCE_GAIN, DEFAULT_VELOCITY_GAIN
    from calt_env.evaluation import episode_masses, metrics, rollout

    config = scenarios.make(setting.scenario, **setting.overrides)
    gain = tuned_gain(setting.key, tuning["tune_episodes"], tuning["tune_grid"])
    paper_gain = DEFAULT_VELOCITY_GAIN if config.action_mode == "velocity" else DEFAULT_FORCE_GAIN
    masses = episode_masses(config, seed, episodes)
    policies = {
        ZERO: (ZeroPolicy(), "zero action"),
        ADAPTIVE: (AdaptiveController(), "adaptive law (paper, Sec. 3)"),
        PAPER_REF: (
            KnownMassController(masses),
            f"true-mass law, paper gain K = {paper_gain:g}",
        ),
        TUNED_REF: (
            KnownMassController(masses, gain=gain),
            f"true-mass law, gain tuned on reward (K = {gain:.3g})",
        ),
    }
    rows = {}
    for name, (policy, label) in policies.items():
        m = metrics(rollout(policy, config, seed=seed, n_envs=episodes))
        rows[name] = {
            "label": label,
            "episodes": {k: [_finite_or_none(v) for v in m[k]] for k in KEPT},
        }
    rows[TUNED_REF]["gain"] = gain
    return rows


@functools.cache
def tuned_gain(key: str, episodes: int = 32, grid: tuple[float, ...] | None = None) -> float:
    """The true-mass law's gain with the best mean return on `episodes` validation episodes
    (grid: gains to try; None: known_mass.GAIN_GRID)."""
    from calt_env.baselines.known_mass import tune_gain_on_reward

    s = SETTINGS[key]
    return tune_gain_on_reward(s.scenario, VALIDATION_SEED, episodes, grid, **s.overrides)[0]


def validation_scale(
    setting: Setting, episodes: int, tuning: dict[str, Any] = FULL
) -> tuple[float, float, float]:
    """Mean validation return of the zero policy, of the tuned reference and of the adaptive
    law on the `episodes` validation episodes the learning curves are evaluated on."""
    rows = baseline_rows(setting, VALIDATION_SEED, episodes, tuning)
    return tuple(_mean(rows[k]["episodes"]["return"]) for k in (ZERO, TUNED_REF, ADAPTIVE))


def _mean(values: list[float | None]) -> float:
    finite = [v for v in values if v is not None]
    return float(np.mean(finite)) if finite else float("nan")


def summarize_episodes(episodes: dict[str, list]) -> dict[str, float]:
    """Means over episodes (settling time over the settled ones, with the settled share)."""
    out = {k: _mean(v) for k, v in episodes.items()}
    settle = episodes["velocity_settling_time"]
    out["settled_fraction"] = sum(v is not None for v in settle) / len(settle)
    return out


def _fmt_ci(point: float, low: float, high: float, digits: int = 2) -> str:
    return f"{point:.{digits}f} [{low:.{digits}f}, {high:.{digits}f}]"


def setting_section(
    setting: Setting,
    baselines: dict,
    results: dict[str, list[dict]],
    curve_png: str,
    reps: int = FULL["reps"],
) -> tuple[str, dict[str, np.ndarray]]:
    """The markdown of one setting and its score columns {policy: (runs,)}."""
    from train.stats import iqm_with_ci, normalized_score, probability_of_improvement

    zero = _mean(baselines[ZERO]["episodes"]["return"])
    reference = _mean(baselines[TUNED_REF]["episodes"]["return"])
    scores: dict[str, np.ndarray] = {}
    rows: list[tuple[str, str, dict[str, float], int]] = []
    for name, row in baselines.items():
        summary = summarize_episodes(row["episodes"])
        scores[name] = normalized_score(np.array([summary["return"]]), zero, reference)
        rows.append((name, row["label"], summary, 1))
    for learner, runs in results.items():
        summaries = [summarize_episodes(r["episodes"]) for r in runs]
        returns = np.array([s["return"] for s in summaries])
        scores[learner] = normalized_score(returns, zero, reference)
        pooled = {k: [v for r in runs for v in r["episodes"][k]] for k in KEPT}
        summary = summarize_episodes(pooled)
        summary["worst_success"] = min(s["success"] for s in summaries)
        rows.append((learner, ALL_LEARNERS[learner], summary, len(runs)))
    iqm = iqm_with_ci({k: v[:, None] for k, v in scores.items()}, reps=reps)
    lines = [
        f"### ({setting.key}) {setting.title}",
        "",
        f"`{setting.scenario}` with `{_overrides_text(setting.overrides)}`. Agent-steps per "
        "training run: "
        + ", ".join(
            f"{ALL_LEARNERS[k]} {runs[0]['run']['timesteps']:,}" for k, runs in results.items()
        )
        + ". Hyperparameters: "
        + "; ".join(f"{ALL_LEARNERS[k]}: {hyperparameter_source(setting.key, k)}" for k in results)
        + ".",
        "",
        "| policy | runs | score IQM [95 % CI] | return | success (worst run) | "
        "steady-state error (m/s) | settled | settling (s) | P(better than adaptive) [95 % CI] |",
        "| --- | --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    adaptive = scores[ADAPTIVE][:, None]
    for name, label, s, n_runs in rows:
        point, low, high = iqm[name]
        worst = f" ({s['worst_success']:.0%})" if "worst_success" in s else ""
        if name in results:
            poi = _fmt_ci(*probability_of_improvement(scores[name][:, None], adaptive, reps=reps))
        else:
            poi = "-"
        settle = (
            "-" if math.isnan(s["velocity_settling_time"]) else f"{s['velocity_settling_time']:.2f}"
        )
        lines.append(
            f"| {label} | {n_runs} | {_fmt_ci(point, low, high)} | {s['return']:.2f} | "
            f"{s['success']:.0%}{worst} | {s['steady_state_velocity_error']:.4f} | "
            f"{s['settled_fraction']:.0%} | {settle} | {poi} |"
        )
    lines += ["", f"![learning curves]({curve_png})", ""]
    return "\n".join(lines), scores


def _overrides_text(overrides: dict) -> str:
    return ", ".join(f"{k}={v}" for k, v in overrides.items()) or "no overrides"


def aggregate_section(
    all_scores: dict[str, dict[str, np.ndarray]],
    learners: list[str],
    reps: int = FULL["reps"],
    results_learners: list[str] = (),
) -> str:
    """IQM over every (seed, setting) score, and P(better than adaptive) over settings, for
    the learners that ran on every setting (results_learners: all that ran, to name the
    others)."""
    from train.stats import iqm_with_ci, probability_of_improvement

    keys = sorted(all_scores)
    matrices = {}
    for name in [*learners, ADAPTIVE, PAPER_REF]:
        columns = [all_scores[k][name] for k in keys]
        runs = min(len(c) for c in columns)
        matrices[name] = np.stack([c[:runs] for c in columns], axis=1)  # (runs, settings)
    iqm = iqm_with_ci(matrices, reps=reps)
    left_out = [k for k in results_learners if k not in learners]
    lines = [
        f"### All settings ({', '.join(keys)})",
        "",
        *(
            [
                "Learners that ran on every setting; "
                + ", ".join(ALL_LEARNERS[k] for k in left_out)
                + " ran on some settings only and are in their sections alone.",
                "",
            ]
            if left_out
            else []
        ),
        "| policy | score IQM [95 % CI] | P(better than adaptive) [95 % CI] |",
        "| --- | --- | --- |",
    ]
    for name, matrix in matrices.items():
        poi = "-"
        if name in learners:
            poi = _fmt_ci(*probability_of_improvement(matrix, matrices[ADAPTIVE], reps=reps))
        label = ALL_LEARNERS.get(
            name, {ADAPTIVE: "adaptive law", PAPER_REF: "true-mass law, paper gain"}.get(name, name)
        )
        lines.append(f"| {label} | {_fmt_ci(*iqm[name])} | {poi} |")
    return "\n".join(lines) + "\n"


def plot_curves(
    setting: Setting,
    results: dict[str, list[dict]],
    scale: tuple[float, float, float],
    path: Path,
    reps: int = 1_000,
) -> None:
    """Validation score against agent-steps: IQM over seeds with its 95 % CI band; scale is
    validation_scale's (zero, reference, adaptive) returns, the adaptive law a line."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    from train.stats import iqm_curve_with_ci, normalized_score

    fig = Figure(figsize=(6.4, 4.0), dpi=100, layout="constrained")
    FigureCanvasAgg(fig)
    ax = fig.add_subplot()
    for learner, runs in results.items():
        curves = [_read_curve(Path(r["job"]["run_dir"]) / "eval.csv") for r in runs]
        grid = np.unique(np.concatenate([c[0] for c in curves]))
        values = np.stack([np.interp(grid, steps, ret) for steps, ret in curves])
        score = normalized_score(values, *scale[:2])
        mid, low, high = iqm_curve_with_ci(score, reps=reps)
        (line,) = ax.plot(grid, mid, label=f"{ALL_LEARNERS[learner]} ({len(runs)} seeds)")
        ax.fill_between(grid, low, high, color=line.get_color(), alpha=0.25)
    adaptive = float(normalized_score(np.array([scale[2]]), *scale[:2])[0])
    ax.axhline(adaptive, color="tab:red", ls=":", lw=1.5, label=f"adaptive law ({adaptive:.2f})")
    ax.axhline(1.0, color="k", ls="--", lw=1, label="true-mass law, tuned gain (1)")
    ax.axhline(0.0, color="tab:gray", ls="--", lw=1, label="zero action (0)")
    ax.set_xlabel("agent-steps")
    ax.set_ylabel("validation score (IQM, 95 % CI)")
    ax.set_ylim(-1.0, 1.2)
    ax.set_title(f"({setting.key}) {setting.title}")
    ax.legend(fontsize=7)
    fig.savefig(path)


def _read_curve(path: Path) -> tuple[np.ndarray, np.ndarray]:
    with path.open() as f:
        rows = list(csv.DictReader(f))
    return (
        np.array([float(r["timesteps"]) for r in rows]),
        np.array([float(r["return"]) for r in rows]),
    )


def learners_of(key: str, learners: list[str]) -> list[str]:
    """The learners that run on setting `key`: RLlib's on RLLIB_SETTINGS only."""
    return [k for k in learners if k not in RLLIB_LEARNERS or key in RLLIB_SETTINGS]


def plan(args) -> list[Job]:
    """Every (setting, learner, seed) job of this invocation, the longest first."""
    jobs = []
    for key in args.only:
        setting = SETTINGS[key]
        for learner in learners_of(key, args.learners):
            timesteps = args.timesteps or max(
                1, int(setting.timesteps * args.scale * budget_share(key, learner))
            )
            hp = tuned_hyperparameters(key, learner)
            if args.quick and learner in RLLIB_LEARNERS:
                hp.update(QUICK["rllib"])
            elif args.quick:
                hp.update(n_envs=QUICK["n_envs"], n_steps=QUICK["n_steps"])
            for seed in TRAIN_SEEDS[: args.seeds]:
                jobs.append(
                    Job(
                        setting=key,
                        learner=learner,
                        seed=seed,
                        timesteps=timesteps,
                        run_dir=str(args.runs / f"{key}_{learner}_s{seed}"),
                        hyperparameters=hp,
                        eval_freq=max(1, timesteps // args.curve_points),
                        eval_episodes=args.eval_episodes,
                        test_episodes=args.episodes,
                        reuse=args.reuse,
                    )
                )
    return sorted(jobs, key=lambda j: -j.timesteps * STEP_COST.get(j.learner, 1.0))


def run_jobs(jobs: list[Job], workers: int) -> tuple[list[dict], list[float]]:
    """Run the jobs on `workers` spawned processes (fork is avoided on purpose: torch's
    OpenMP state must not be inherited); print a line per finished job. Returns the results
    and the 1-minute load average seen at each finished job (how busy the machine was)."""
    import multiprocessing

    done, loads, failed = [], [], []
    start = time.perf_counter()
    context = multiprocessing.get_context("spawn")
    with ProcessPoolExecutor(max_workers=workers, mp_context=context) as pool:
        futures = {pool.submit(run_job, job): job for job in jobs}
        for future in as_completed(futures):
            job = futures[future]
            try:
                result = future.result()
            except Exception as exc:  # say so now; the other runs go on, the doc is not written
                failed.append(f"({job.setting}) {job.learner} seed {job.seed}: {exc!r}")
                print(f"[FAILED] {failed[-1]}", flush=True)
                continue
            done.append(result)
            if not result["reused"]:
                loads.append(os.getloadavg()[0])
            ret = _mean(result["episodes"]["return"])
            success = _mean(result["episodes"]["success"])
            print(
                f"[{len(done)}/{len(jobs)} {time.perf_counter() - start:7.0f} s] "
                f"({job.setting}) {job.learner:9s} seed {job.seed}: test return {ret:9.2f}, "
                f"success {success:.0%}, {result['wall_clock_s']:.0f} s",
                flush=True,
            )
    if failed:
        raise RuntimeError(f"{len(failed)} training run(s) failed: " + "; ".join(failed))
    return done, loads


def keep_models(results: list[dict], models: Path) -> None:
    """Copy each run's model, statistics, run.json, eval.csv and result.json to `models`
    (an RLlib run's checkpoint folder in place of model.zip and vecnormalize.pkl)."""
    for result in results:
        src = Path(result["job"]["run_dir"])
        dst = models / src.name
        dst.mkdir(parents=True, exist_ok=True)
        rllib = result["job"]["learner"] in RLLIB_LEARNERS
        model = ("checkpoint",) if rllib else ("model.zip", "vecnormalize.pkl")
        for name in (*model, "run.json", "eval.csv", "result.json"):
            if (src / name).is_dir():
                shutil.rmtree(dst / name, ignore_errors=True)
                shutil.copytree(src / name, dst / name)
            else:
                shutil.copy(src / name, dst / name)


def write_doc(
    args, sections: list[str], wall: float, results: list[dict], loads: list[float]
) -> None:
    quick = " --quick" if args.quick else ""
    total_steps = sum(r["run"]["timesteps"] for r in results)
    run_hours = sum(r["wall_clock_s"] for r in results) / 3600.0
    reused = sum(r.get("reused", False) for r in results)
    reused = f" ({reused} runs reused from an earlier invocation, with --reuse)" if reused else ""
    rllib = any(k in RLLIB_LEARNERS for k in args.learners)
    python = ".venv-rllib/bin/python" if rllib else "python"  # RLlib's pinned Gymnasium
    options = (
        f"--workers {args.workers} --only {','.join(args.only)} --learners "
        f"{','.join(args.learners)} --seeds {args.seeds} --scale {args.scale:g}{quick}"
    )
    body = "\n".join(
        [
            START,
            "## RL against the paper's adaptive controller",
            "",
            f"Generated by `{python} -m train.benchmark {options}` on this machine "
            f"({os.cpu_count()} cores, {args.workers} training processes with 1 thread each): "
            f"{len(results)} training runs, {total_steps:,} agent-steps in all. The runs took "
            f"{run_hours:.1f} process-hours (each run's own wall time, summed), about "
            f"{run_hours * 60 / args.workers:.0f} min of wall time on {args.workers} processes; "
            f"this invocation took {wall / 60:.0f} min{reused}. The 1-minute load average, "
            f"read as each run finished, was {min(loads, default=0):.1f} to "
            f"{max(loads, default=0):.1f} (mean {np.mean(loads) if loads else 0:.1f}; the "
            f"training processes alone make {args.workers}).",
            "",
            f"- **Seeds.** Training seeds {list(TRAIN_SEEDS[: args.seeds])}; learning curves and "
            f"the tuned reference's gain use the validation episodes (seed {VALIDATION_SEED}, "
            f"{args.eval_episodes} episodes); every row is scored on the same {args.episodes} "
            f"held-out test episodes (seed {TEST_SEED}). Each setting draws every episode's "
            "initial positions, angles and payload offset (and in (b) the mass), so the test "
            "episodes all differ. A run reused with --reuse is scored again by this invocation, "
            "so every row comes from the same evaluation code.",
            "- **Score.** Normalized return: 0 is the zero action, 1 the true-mass law with its "
            "gain tuned on the reward (a stronger reference than the paper's gain). Return is "
            "per agent and episode. A termination costs the rest of the episode at the reward "
            "floor, so ending early never pays.",
            "- **Statistics** (train/stats.py, rliable): the IQM over training seeds of each "
            "seed's mean score on the test episodes, with a stratified-bootstrap 95 % interval; "
            "P(better than adaptive) is the probability that a training seed scores above the "
            "(deterministic) adaptive law, with its bootstrap interval. Scripted rows are one "
            "run; their interval is a point.",
            "- **Metrics.** Steady-state error: mean |x_c' - v_d| over the last quarter of the "
            "episode. Settled: the share of episodes whose payload velocity enters and stays in "
            "max(5 % |v_d|, 0.01 m/s); settling averages those that settled. Success: no "
            "termination.",
            "- **Learners.** PPO (SB3) with one policy shared by the agents, local observations "
            "(on the paper's (x, y, roll) inverse these include the agent's own angles, "
            "observe_attitude: there a roll drifting to max_roll ends the episode, and a policy "
            "blind to it suicided on (d); train.protocol says more); "
            "each section names where its hyperparameters come from (train/hyperparameters.json, "
            "written by python -m train.tune, else train.ppo.PPOSettings' defaults)."
            + (
                f" RLlib (train.rllib, on settings {', '.join(RLLIB_SETTINGS)} only): PPO on the "
                "new API stack, one module shared by the agents, its log std starting at "
                "train.rllib_module.LOG_STD_INIT, train.protocol.RLLIB_HYPERPARAMETERS "
                "(untuned; rewards scaled by its reward_scale), observations through RLlib's "
                "MeanStdFilter, and a share of the "
                "setting's budget (train.protocol.RLLIB_SHARE: "
                + ", ".join(f"{k} {v:.2g}" for k, v in RLLIB_SHARE.items())
                + "; each section gives the "
                "agent-steps per run)."
                if rllib
                else ""
            )
            + f" Each run's run.json lists its settings (`{args.models}/<setting>_<learner>_s"
            "<seed>/`).",
            "",
            *sections,
            END,
        ]
    )
    write_section(args.doc, START, END, body)


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(
        prog="python -m train.benchmark",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("--only", default="a,b,c,d", help="settings (default %(default)s)")
    parser.add_argument(
        "--learners",
        default=",".join(ALL_LEARNERS),
        help="learners (default %(default)s; RLlib's run on settings "
        f"{','.join(RLLIB_SETTINGS)} only and need the rllib extra)",
    )
    parser.add_argument("--seeds", type=int, default=len(TRAIN_SEEDS), help="training seeds")
    parser.add_argument("--scale", type=float, default=1.0, help="factor on every budget")
    parser.add_argument("--timesteps", type=int, default=0, help="one budget for every run")
    parser.add_argument("--workers", type=int, default=2, help="training processes")
    parser.add_argument("--episodes", type=int, default=TEST_EPISODES, help="test episodes")
    parser.add_argument("--eval-episodes", type=int, default=32, help="validation episodes")
    parser.add_argument("--curve-points", type=int, default=10, help="evaluations per run")
    parser.add_argument("--runs", type=Path, default=Path("runs/benchmark"))
    parser.add_argument("--models", type=Path, default=Path("benchmarks/models"))
    parser.add_argument("--doc", type=Path, default=Path("docs/benchmarks.md"))
    parser.add_argument("--reuse", action="store_true", help="reuse finished runs in --runs")
    parser.add_argument("--quick", action="store_true", help="the same pipeline, tiny")
    args = parser.parse_args(argv)
    args.only = [k for k in args.only.split(",") if k]
    args.learners = [k for k in args.learners.split(",") if k]
    for key in args.only:
        if key not in SETTINGS:
            parser.error(f"--only: unknown setting {key!r}; known: {','.join(SETTINGS)}")
    for learner in args.learners:
        if learner not in ALL_LEARNERS:
            known = ",".join(ALL_LEARNERS)
            parser.error(f"--learners: unknown learner {learner!r}; known: {known}")
    rllib = [k for k in args.learners if k in RLLIB_LEARNERS]
    if rllib and any(k in RLLIB_SETTINGS for k in args.only):
        try:
            import ray  # noqa: F401
        except ImportError:
            sb3 = ",".join(k for k in args.learners if k not in RLLIB_LEARNERS)
            alternative = f"; or run the SB3 learners alone: --learners {sb3}" if sb3 else ""
            parser.error(
                f"--learners: {','.join(rllib)} need Ray RLlib, not installed in this venv; "
                "RLlib pins Gymnasium 1.2.2, so it has a venv of its own: make setup-rllib, "
                f"then .venv-rllib/bin/python -m train.benchmark{alternative}"
            )
    idle = [k for k in args.learners if not any(learners_of(s, [k]) for s in args.only)]
    if idle:
        parser.error(
            f"--learners: {','.join(idle)} run on settings {','.join(RLLIB_SETTINGS)} only, "
            f"none of which --only {','.join(args.only)} names"
        )
    if not 1 <= args.seeds <= len(TRAIN_SEEDS):
        parser.error(f"--seeds: must lie in 1..{len(TRAIN_SEEDS)}, got {args.seeds}")
    if args.quick:
        args.seeds = min(args.seeds, QUICK["seeds"])
        args.episodes, args.eval_episodes = QUICK["episodes"], QUICK["eval_episodes"]
        args.timesteps = args.timesteps or QUICK["timesteps"]
        args.curve_points = 2
    return args


def main(argv: list[str] | None = None) -> None:
    args = parse_args(argv)
    tuning = QUICK if args.quick else FULL
    start = time.perf_counter()
    jobs = plan(args)
    print(f"train.benchmark: {len(jobs)} training runs on {args.workers} processes", flush=True)
    results, loads = run_jobs(jobs, args.workers)
    keep_models(results, args.models)
    sections, all_scores = [], {}
    for key in args.only:
        setting = SETTINGS[key]
        by_learner = {
            learner: sorted(
                (
                    r
                    for r in results
                    if r["job"]["setting"] == key and r["job"]["learner"] == learner
                ),
                key=lambda r: r["job"]["seed"],
            )
            for learner in learners_of(key, args.learners)
        }
        baselines = baseline_rows(setting, TEST_SEED, args.episodes, tuning)
        curve = args.doc.parent / f"learning_curve_{key}.png"
        scale = validation_scale(setting, args.eval_episodes, tuning)
        plot_curves(setting, by_learner, scale, curve, reps=max(100, tuning["reps"] // 5))
        text, all_scores[key] = setting_section(
            setting, baselines, by_learner, curve.name, reps=tuning["reps"]
        )
        print(text, flush=True)
        sections.append(text)
    everywhere = [k for k in args.learners if all(k in learners_of(s, [k]) for s in args.only)]
    sections.append(
        aggregate_section(all_scores, everywhere, tuning["reps"], results_learners=args.learners)
    )
    write_doc(args, sections, time.perf_counter() - start, results, loads)


if __name__ == "__main__":
    main()
