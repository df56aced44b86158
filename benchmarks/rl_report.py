"""The RL benchmark's report: docs/benchmarks.md's section (its prose in
benchmarks/rl_template.md), rendered from the numbers of benchmarks/rl_scores.py (scripted
rows, scores, paired statistics against the tuned law, mass bins) and the curves of
benchmarks/rl_plots.py.
"""

from __future__ import annotations

import math
import os
from pathlib import Path
from typing import Any

import numpy as np

from benchmarks.report import write_section
from benchmarks.rl import FULL, QUICK, learners_of
from benchmarks.rl_jobs import LONG_HORIZON, horizon
from benchmarks.rl_plots import plot_curves
from benchmarks.rl_scores import (
    LAW,
    MASS_BINS,
    PAPER_LAW,
    PAPER_REF,
    REF,
    baseline_rows,
    bin_comparisons,
    compare,
    episode_values,
    mass_bins,
    summarize,
)  # fmt: skip
from benchmarks.rl_text import KEPT_TEXT, MARL_TEXT, hyperparameter_text, kept_text, speed_text
from train.protocol import (
    ALL_LEARNERS,
    MARL_LEARNERS,
    SETTINGS,
    TEST_SEED,
    TRAIN_SEEDS,
    VALIDATION_SEED,
    Setting,
    residual_source,
)

START, END = "<!-- rl-benchmark:start -->", "<!-- rl-benchmark:end -->"
TEMPLATE = Path(__file__).with_name("rl_template.md")


def _ci(values: tuple[float, float, float], digits: int = 2) -> str:
    point, low, high = values
    if not math.isfinite(point):
        return "-"
    return f"{point:.{digits}f} [{low:.{digits}f}, {high:.{digits}f}]"


def _num(value: float, digits: int = 2) -> str:
    return "-" if not math.isfinite(value) else f"{value:.{digits}f}"


def setting_section(
    setting: Setting, baselines: dict, results: dict[str, list[dict]], curve_png: str, reps: int
) -> tuple[str, dict[str, np.ndarray]]:
    """The markdown of one setting and its score columns {policy: (runs,)} at the training
    horizon."""
    h = horizon(setting)
    law, ref = baselines[LAW], baselines[REF]
    rows = [(name, row["label"], [row], 1) for name, row in baselines.items()]
    rows += [(k, ALL_LEARNERS[k], runs, len(runs)) for k, runs in results.items()]
    steps = {k: runs[0]["run"]["timesteps"] for k, runs in results.items()}
    same = len(set(steps.values())) == 1
    lines = [
        f"### ({setting.key}) {setting.title}",
        "",
        f"`{setting.scenario}` with `{_overrides_text(setting.overrides)}`; horizon {h:g} s. "
        + (
            f"Every learner trained for {next(iter(steps.values())):,} agent-steps per run. "
            if same
            else "Agent-steps per run: "
            + ", ".join(f"{ALL_LEARNERS[k]} {v:,}" for k, v in steps.items())
            + ". "
        )
        + "PPO hyperparameters: "
        + "; ".join(f"{ALL_LEARNERS[k]}: {hyperparameter_text(setting.key, k)}" for k in results)
        + "."
        + (f" Residual's gate: {residual_source(setting.key)}." if "residual" in results else "")
        + kept_text(results)
        + speed_text(results),
        "",
        "Score span (the tuned true-mass law's mean test return above the tuned adaptive law's, "
        f"what a score of 1 is worth): {_span(law, ref, 'episodes')} at {h:g} s, "
        f"{_span(law, ref, 'long_episodes')} at {LONG_HORIZON * h:g} s.",
        "",
        f"At the training horizon ({h:g} s):",
        "",
        "| policy | runs | score IQM [95 % CI] | paired vs tuned law, score [95 % CI] | "
        "paired, return [95 % CI] | episodes won | seeds above | return | first 1 s | "
        "cost rate after settling (1/s) | success (worst run) |",
        "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    scores: dict[str, np.ndarray] = {}
    found: dict[str, dict[str, Any]] = {}  # each learner's figures, for the verdicts
    for name, label, runs, n in rows:
        episodes = [r["episodes"] for r in runs]
        c = compare(episodes, law["episodes"], ref["episodes"], reps)
        scores[name] = c["scores"]
        found[name] = {"short": c, "summary": summarize(episodes)}
        s = summarize(episodes)
        learner = name in results
        lines.append(
            f"| {label} | {n} | {_ci(c['iqm'])} | "
            + (f"{_ci(c['paired'], 3)} | {_ci(c['returns'])} | {c['won']:.0%} | "
               f"{c['seeds_above']}/{n}" if learner else "- | - | - | -")
            + f" | {s['return']:.2f} | {s['first_second_return']:.2f} | "
            f"{_num(s['steady_state_cost_rate'], 3)} | {s['success']:.0%}"
            + (f" ({s['worst_success']:.0%})" if learner else "")
            + " |"
        )  # fmt: skip
    lines += [
        "",
        f"Steady state, and at twice the horizon ({LONG_HORIZON * h:g} s, the same episodes "
        "run on):",
        "",
        "| policy | steady-state error (m/s) | settled | settling (s) | final mass error | "
        f"score at {LONG_HORIZON * h:g} s IQM [95 % CI] | paired vs tuned law at "
        f"{LONG_HORIZON * h:g} s [95 % CI] | success at {LONG_HORIZON * h:g} s |",
        "| --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    for name, label, runs, _ in rows:
        s = summarize([r["episodes"] for r in runs])
        long = [r["long_episodes"] for r in runs]
        c = compare(long, law["long_episodes"], ref["long_episodes"], reps)
        sl = summarize(long)
        found[name].update(long=c, long_summary=sl)
        lines.append(
            f"| {label} | {s['steady_state_velocity_error']:.4f} | {s['settled_fraction']:.0%} "
            f"| {_num(s['velocity_settling_time'])} | {_num(s['final_mass_error'], 4)} | "
            f"{_ci(c['iqm'])} | "
            + (_ci(c["paired"], 3) if name in results else "-")
            + f" | {sl['success']:.0%} |"
        )
    edges = mass_bins(setting)
    if edges is not None and results:
        heads = [f"{lo:.2f}-{hi:.2f} kg" for lo, hi in zip(edges[:-1], edges[1:], strict=True)]
        lines += [
            "",
            "Paired difference with the tuned adaptive law per payload-mass bin, in score units "
            "of the whole setting's span, with its two-level 95 % CI (about "
            f"{len(law['episodes']['return']) // MASS_BINS} test episodes per bin; above 0: the "
            "learner does better):",
            "",
            "| policy | horizon | " + " | ".join(heads) + " | worst bin |",
            "| --- | --- | " + " | ".join("---" for _ in heads) + " | --- |",
        ]
        for name, runs in results.items():
            for key, length in (("episodes", h), ("long_episodes", LONG_HORIZON * h)):
                bins = bin_comparisons([r[key] for r in runs], law[key], ref[key], edges, reps)
                points = [b[0] for b in bins]
                worst = (
                    f"{heads[int(np.nanargmin(points))]} ({np.nanmin(points):.3f})"
                    if np.isfinite(points).any()
                    else "-"
                )
                lines.append(
                    f"| {ALL_LEARNERS[name]} | {length:g} s | "
                    + " | ".join(_ci(b, 3) for b in bins)
                    + f" | {worst} |"
                )
    lines += ["", *verdicts(found, results, h), "", f"![learning curves]({curve_png})", ""]
    return "\n".join(lines), scores


def verdicts(found: dict[str, dict[str, Any]], results: dict, h: float) -> list[str]:
    """Each learner against the issue's bar, read off the tables: every learner's worst seed
    succeeds on >= 95 % of the episodes; a learner that beats the tuned law does so on every
    seed and with its paired CI above 0 at both horizons, with a steady-state error at most
    2x the law's and >= 95 % of its episodes settled."""
    law = found[LAW]["summary"]

    def mark(ok: bool) -> str:
        return "meets" if ok else "misses"

    lines = [
        "Against the bar (worst seed's success >= 95 %; beating the tuned law: above it on every "
        "seed and paired CI above 0 at both horizons, steady-state error <= 2x the law's, "
        ">= 95 % settled):",
        "",
    ]
    for name in results:
        f = found[name]
        s, c, cl = f["summary"], f["short"], f["long"]
        n = len(c["scores"])
        every = c["seeds_above"] == n and cl["seeds_above"] == n
        above = c["returns"][1] > 0 and cl["returns"][1] > 0
        error, law_error = s["steady_state_velocity_error"], law["steady_state_velocity_error"]
        lines.append(
            f"- {ALL_LEARNERS[name]}: success {mark(s['worst_success'] >= 0.95)} (worst seed "
            f"{s['worst_success']:.0%}); every seed above the law {mark(every)} "
            f"({c['seeds_above']}/{n} at {h:g} s, {cl['seeds_above']}/{n} at "
            f"{LONG_HORIZON * h:g} s); paired CI above 0 {mark(above)} ({_ci(c['returns'])} and "
            f"{_ci(cl['returns'])} in return); steady-state error {mark(error <= 2 * law_error)} "
            f"({error:.2g} m/s against the law's {law_error:.2g}); settled "
            f"{mark(s['settled_fraction'] >= 0.95)} ({s['settled_fraction']:.0%})."
        )
    ppo = found.get("none")
    for name in (k for k in results if k in MARL_LEARNERS and ppo is not None):
        mine, theirs = found[name]["short"]["iqm"], ppo["short"]["iqm"]
        where = "above" if mine[0] > theirs[2] else "below" if mine[0] < theirs[1] else "within"
        lines.append(
            f"- {ALL_LEARNERS[name]} against SB3 PPO (memoryless, the same observation): score "
            f"IQM {_ci(mine)} against {_ci(theirs)}, {where} PPO's interval."
        )
    return lines


def _span(law: dict, ref: dict, key: str) -> str:
    ref_mean = np.mean(episode_values(ref[key], "return"))
    span = float(ref_mean - np.mean(episode_values(law[key], "return")))
    return f"{span:.3g} per agent and episode" if span > 0 else f"{span:.3g} (no scale: scores -)"


def _overrides_text(overrides: dict) -> str:
    return ", ".join(f"{k}={v}" for k, v in overrides.items()) or "no overrides"


def aggregate_section(all_scores: dict[str, dict[str, np.ndarray]], learners: list[str],
                      reps: int) -> str:  # fmt: skip
    """IQM over every (seed, setting) score of the learners that ran on every setting."""
    from train.stats import iqm_with_ci

    keys = sorted(all_scores)
    matrices = {}
    for name in [*learners, PAPER_LAW, PAPER_REF]:
        columns = [all_scores[k][name] for k in keys]
        runs = min(len(c) for c in columns)
        matrices[name] = np.stack([c[:runs] for c in columns], axis=1)  # (runs, settings)
    iqm = iqm_with_ci(matrices, reps=reps)
    names = {PAPER_LAW: "adaptive law, paper's gains", PAPER_REF: "true-mass law, paper gain"}
    lines = [
        f"### All settings ({', '.join(keys)})",
        "",
        "IQM over every (seed, setting) score; 0 is the tuned adaptive law of each setting, 1 "
        "its tuned true-mass law.",
        "",
        "| policy | score IQM [95 % CI] |",
        "| --- | --- |",
    ]
    for name, value in iqm.items():
        lines.append(f"| {ALL_LEARNERS.get(name, names.get(name, name))} | {_ci(value)} |")
    return "\n".join(lines) + "\n"


def write(args, results: list[dict], loads: list[float], wall: float, invocations: int = 1) -> None:
    """Build every setting's section from the results and write --doc's section; wall (s),
    loads: the figures of the `invocations` training invocations that trained the runs (a
    result's "reused": trained before any recorded invocation)."""
    tuning = QUICK if args.quick else FULL
    sections, all_scores = [], {}
    for key in args.only:
        setting = SETTINGS[key]
        by_learner = {
            learner: sorted(
                (r for r in results
                 if r["job"]["setting"] == key and r["job"]["learner"] == learner),
                key=lambda r: r["job"]["seed"],
            )
            for learner in learners_of(args, key)
        }  # fmt: skip
        baselines = baseline_rows(setting, TEST_SEED, args.episodes, tuning)
        validation = baseline_rows(setting, VALIDATION_SEED, args.eval_episodes, tuning, False)
        scale = tuple(float(np.mean(episode_values(validation[k]["episodes"], "return")))
                      for k in (LAW, REF))  # fmt: skip
        curve = args.doc.parent / f"learning_curve_{key}.png"
        plot_curves(setting, by_learner, scale, curve, reps=max(100, tuning["reps"] // 5))
        text, all_scores[key] = setting_section(
            setting, baselines, by_learner, curve.name, tuning["reps"]
        )
        print(text, flush=True)
        sections.append(text)
    if len(args.only) > 1:
        everywhere = [name for name in args.learners
                      if all(name in learners_of(args, key) for key in args.only)]  # fmt: skip
        sections.append(aggregate_section(all_scores, everywhere, tuning["reps"]))
    total_steps = sum(r["run"]["timesteps"] for r in results)
    run_hours = sum(r["wall_clock_s"] for r in results) / 3600.0
    reused = sum(r.get("reused", False) for r in results)
    quick = " --quick" if args.quick else ""
    commits = sorted({r["run"].get("provenance", {}).get("commit", "unknown") for r in results})
    body = TEMPLATE.read_text().format(
        command=(
            f"python -m benchmarks.rl --workers {args.workers} --only {','.join(args.only)} "
            f"--learners {','.join(args.learners)} --seeds {args.seeds}"
            + (f" --marl-seeds {args.marl_seeds}" if args.marl_seeds != args.seeds else "")
            + (f" --masac-only {','.join(args.masac_only)}" if args.masac_only else "")
            + f" --scale {args.scale:g}"
            f"{quick}"
        ),
        cores=os.cpu_count(),
        workers=args.workers,
        runs=len(results),
        agent_steps=f"{total_steps:,}",
        process_hours=f"{run_hours:.1f}",
        wall_minutes=f"{run_hours * 60 / args.workers:.0f}",
        invocation_minutes=f"{wall / 60:.0f}" if math.isfinite(wall) else "an unrecorded",
        invocations=(
            "the training invocation"
            if invocations == 1
            else f"the {invocations} training invocations that trained them"
        ),
        reused=f" ({reused} runs trained before any recorded invocation)" if reused else "",
        load=(
            f"{min(loads, default=0):.1f} to {max(loads, default=0):.1f}"
            if loads
            else "not read (every run reused)"
        ),
        commits=", ".join(c[:12] + ("+dirty" if c.endswith("+dirty") else "") for c in commits),
        seeds=list(TRAIN_SEEDS[: args.seeds])
        if args.marl_seeds == args.seeds or not any(k in MARL_LEARNERS for k in args.learners)
        else f"{list(TRAIN_SEEDS[: args.seeds])} (BenchMARL's learners: "
        f"{list(TRAIN_SEEDS[: args.marl_seeds])})",
        validation_seed=VALIDATION_SEED,
        eval_episodes=args.eval_episodes,
        test_seed=TEST_SEED,
        episodes=args.episodes,
        long=f"{LONG_HORIZON:g}",
        models=args.models,
        marl=MARL_TEXT if any(k in MARL_LEARNERS for k in args.learners) else "",
        kept=KEPT_TEXT[getattr(args, "select", "last")].format(points=args.curve_points),
        sections="\n".join(sections),
    )
    write_section(args.doc, START, END, f"{START}\n{body.rstrip()}\n{END}")
