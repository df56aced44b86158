"""The RL benchmark's numbers: the scripted rows' per-episode metrics, each learner's means,
scores and paired statistics against the tuned law, and the payload-mass bins.

Scores put 0 at the adaptive law tuned on validation and 1 at the true-mass law with its gain
tuned on validation, each the mean return over the same test episodes, so a score above 0
beats the tuned adaptive law (train/stats.py). Beside rliable's IQM over seeds, every learner
is compared with the tuned law per episode: d[s, e] = R[s, e] - R_law[e], with a two-level
bootstrap interval (seeds x episodes), in score units. benchmarks/rl_report.py renders them.
"""

from __future__ import annotations

import functools
from typing import Any

import numpy as np

from benchmarks.rl import FULL
from benchmarks.rl_jobs import LONG_HORIZON, score_policy
from train.protocol import SETTINGS, VALIDATION_SEED, Setting, adaptive_gains

ZERO, PAPER_LAW, LAW = "zero", "adaptive", "adaptive_tuned"
PAPER_REF, REF = "known_mass", "known_mass_tuned"
MASS_BINS = 4


@functools.cache
def tuned_gain(key: str, episodes: int = 32, grid: tuple[float, ...] | None = None) -> float:
    """The true-mass law's gain with the best mean return on `episodes` validation episodes
    (grid: gains to try; None: known_mass.GAIN_GRID)."""
    from calt_env.baselines.known_mass import tune_gain_on_reward

    s = SETTINGS[key]
    return tune_gain_on_reward(s.scenario, VALIDATION_SEED, episodes, grid, **s.overrides)[0]


def baseline_rows(
    setting: Setting, seed: int, episodes: int, tuning: dict[str, Any] = FULL,
    long: bool = True,
) -> dict[str, dict[str, Any]]:  # fmt: skip
    """Per-episode metrics of the scripted policies on the `seed` episodes (and, with long,
    at LONG_HORIZON times the horizon): the zero action, the adaptive law with the paper's
    gains and tuned on validation, the true-mass law with the paper's gain and tuned."""
    from calt_env import scenarios
    from calt_env.baselines import KnownMassController, ZeroPolicy
    from calt_env.baselines.tuning import AdaptiveGains
    from calt_env.evaluation import episode_masses

    config = scenarios.make(setting.scenario, **setting.overrides)
    gain = tuned_gain(setting.key, tuning["tune_episodes"], tuning["tune_grid"])
    paper = AdaptiveGains.paper(config.action_mode)
    tuned = adaptive_gains(setting.key)
    masses = episode_masses(config, seed, episodes)
    policies = {
        ZERO: (lambda m: ZeroPolicy(), "zero action"),
        PAPER_LAW: (
            lambda m: paper.controller(config.n_agents),
            f"adaptive law, paper's gains (Mhat(0) = {paper.initial_estimate:g} kg, "
            f"K = {paper.gain:g})",
        ),
        LAW: (
            lambda m: tuned.controller(config.n_agents),
            f"adaptive law, tuned on validation (Mhat(0) = {tuned.initial_estimate:.3g} kg, "
            f"gamma x{tuned.gamma_scale:g}, K = {tuned.gain:.3g})",
        ),
        PAPER_REF: (
            lambda m: KnownMassController(m),
            f"true-mass law, paper gain K = {paper.gain:g}",
        ),
        REF: (
            lambda m: KnownMassController(m, gain=gain),
            f"true-mass law, gain tuned on validation (K = {gain:.3g})",
        ),
    }
    rows = {}
    for name, (make, label) in policies.items():
        row = {
            "label": label,
            "episodes": score_policy(make(masses), setting, episodes, setting.overrides, seed=seed),
        }
        if long:  # the same episodes (the same draws), twice as long
            row["long_episodes"] = score_policy(
                make(masses), setting, episodes, setting.overrides, LONG_HORIZON, seed
            )
        rows[name] = row
    return rows


def episode_values(episodes: dict[str, list], key: str) -> np.ndarray:
    """One metric of every episode (episodes,), None as NaN."""
    return np.array([np.nan if v is None else v for v in episodes[key]], dtype=float)


def _nanmean(values: np.ndarray) -> float:
    finite = values[np.isfinite(values)]
    return float(finite.mean()) if finite.size else float("nan")


def summarize(runs: list[dict[str, list]]) -> dict[str, float]:
    """Means over the pooled episodes of runs (steady-state figures over the episodes that
    were not terminated, settling time over the settled ones)."""
    pooled = {k: np.concatenate([episode_values(r, k) for r in runs]) for k in runs[0]}
    out = {k: _nanmean(v) for k, v in pooled.items()}
    out["settled_fraction"] = float(np.isfinite(pooled["velocity_settling_time"]).mean())
    out["worst_success"] = min(_nanmean(episode_values(r, "success")) for r in runs)
    return out


def compare(runs: list[dict[str, list]], law: dict, ref: dict, reps: int) -> dict[str, Any]:
    """Each run's score (runs,) and their IQM with rliable's CI; the paired comparison with
    the tuned law: the mean per-episode return difference with its two-level CI, in return
    units and in score units (over the span R_ref - R_law, taken as fixed), the share of
    (seed, episode) pairs won and the seeds whose mean difference is above 0. Where the
    reference does not beat the law (span <= 0) scores are NaN: the scale means nothing."""
    from train.stats import iqm_with_ci, paired_difference_ci

    law_r, ref_r = episode_values(law, "return"), episode_values(ref, "return")
    returns = np.stack([episode_values(r, "return") for r in runs])  # (runs, episodes)
    span = float(ref_r.mean() - law_r.mean())
    diff = returns - law_r[None]
    out: dict[str, Any] = {"span": span, "returns": paired_difference_ci(diff, reps=reps)}
    if span > 0.0:
        out["scores"] = (returns.mean(axis=1) - law_r.mean()) / span
        out["iqm"] = iqm_with_ci({"x": out["scores"][:, None]}, reps)["x"]
        out["paired"] = tuple(v / span for v in out["returns"])
    else:
        out["scores"] = np.full(len(runs), np.nan)
        out["iqm"] = out["paired"] = (np.nan, np.nan, np.nan)
    out["won"] = float((diff > 0).mean())
    out["seeds_above"] = int((diff.mean(axis=1) > 0).sum())
    return out


def mass_bins(setting: Setting) -> np.ndarray | None:
    """Edges (MASS_BINS + 1,) of equal-width payload-mass bins, or None for a fixed mass."""
    low, high = setting.overrides.get("payload_mass", (None, None))
    return None if low is None else np.linspace(low, high, MASS_BINS + 1)


def bin_comparisons(
    runs: list[dict], law: dict, ref: dict, edges: np.ndarray, reps: int
) -> list[tuple[float, float, float]]:
    """The paired difference with the tuned law per mass bin, in score units of the whole
    setting's span, with its two-level CI (bins without an episode: NaN)."""
    from train.stats import paired_difference_ci

    mass = np.array(law["payload_mass"])
    which = np.clip(np.searchsorted(edges, mass, side="right") - 1, 0, len(edges) - 2)
    law_r = episode_values(law, "return")
    span = float(episode_values(ref, "return").mean() - law_r.mean())
    diff = np.stack([episode_values(r, "return") for r in runs]) - law_r[None]
    out = []
    for k in range(len(edges) - 1):
        inside = which == k
        if not inside.any() or span <= 0.0:
            out.append((np.nan, np.nan, np.nan))
            continue
        out.append(tuple(v / span for v in paired_difference_ci(diff[:, inside], reps=reps)))
    return out
