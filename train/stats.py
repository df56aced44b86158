"""Interval statistics of the RL benchmark, with rliable (Agarwal et al., NeurIPS 2021).

Scores are normalized returns between two references, so settings with very different
return scales can be read (and aggregated) side by side:

    score = (R - R_low) / (R_high - R_low),

each R the mean return over the same held-out episodes; the RL benchmark puts 0 at the tuned
adaptive law and 1 at the tuned true-mass law, so a score above 0 beats the adaptive law. A
score matrix is shaped (runs, settings): a run is one training seed; a scripted controller is
one run. rliable's intervals (iqm_with_ci) are stratified-bootstrap percentile intervals over
runs: they say how much the result depends on the training seed, with the episodes fixed.

A comparison with a deterministic controller on the same episodes is paired: the per-episode
differences d[s, e] = R_learner[s, e] - R_law[e] (seed s, episode e) vary with the seed and
with the episode, and `paired_difference_ci` resamples both (a two-level bootstrap), so its
interval also covers which episodes were drawn.
"""

from __future__ import annotations

import contextlib
import warnings
from collections.abc import Mapping

import numpy as np

CONFIDENCE = 0.95
REPS = 5_000  # bootstrap replications
BOOTSTRAP_SEED = 0


def iqm(scores: np.ndarray) -> float:
    """The interquartile mean of all entries: rliable's metrics.aggregate_iqm (scipy's
    trim_mean cutting 25 % at each end), without scipy's per-call overhead, which made a
    bootstrap of 5,000 replications take seconds per policy."""
    flat = np.sort(np.asarray(scores, dtype=float).ravel())
    cut = int(0.25 * flat.size)
    return float(flat[cut : flat.size - cut].mean())


def improvement_probability(x: np.ndarray, y: np.ndarray) -> float:
    """rliable's metrics.probability_of_improvement (the Mann-Whitney U statistic over
    n_x n_y, per setting, averaged over settings), vectorized; x (n_x, settings),
    y (n_y, settings)."""
    x, y = np.asarray(x, dtype=float), np.asarray(y, dtype=float)
    above = (x[:, None, :] > y[None, :, :]).mean(axis=(0, 1))
    ties = (x[:, None, :] == y[None, :, :]).mean(axis=(0, 1))
    return float((above + 0.5 * ties).mean())


def normalized_score(
    returns: np.ndarray | float, zero: np.ndarray | float, reference: np.ndarray | float
) -> np.ndarray:
    """(R - R_zero) / (R_reference - R_zero), elementwise; ValueError if the reference does
    not beat the zero policy (the scale would be meaningless)."""
    zero, reference = np.asarray(zero, dtype=float), np.asarray(reference, dtype=float)
    if np.any(reference <= zero):
        raise ValueError("reference: its return must exceed the zero policy's")
    return (np.asarray(returns, dtype=float) - zero) / (reference - zero)


def _random_state(seed: int):
    warnings.filterwarnings("ignore", "random_state is deprecated", FutureWarning)
    return np.random.RandomState(seed)  # what rliable passes on to arch


@contextlib.contextmanager
def _seeded_global_numpy(seed: int):
    """numpy's global RandomState seeded with `seed` inside, restored after: rliable's
    StratifiedBootstrap draws its resampled runs with np.random.choice, not with the
    random_state it is given (rliable 1.2), so without this its intervals changed from one
    call to the next."""
    saved = np.random.get_state()  # noqa: NPY002 (the legacy global state rliable reads)
    np.random.seed(seed)  # noqa: NPY002
    try:
        yield
    finally:
        np.random.set_state(saved)  # noqa: NPY002


def iqm_with_ci(
    scores: Mapping[str, np.ndarray], reps: int = REPS, seed: int = BOOTSTRAP_SEED
) -> dict[str, tuple[float, float, float]]:
    """name -> (IQM, CI low, CI high) of each (runs, settings) score matrix."""
    from rliable import library as rly

    with _seeded_global_numpy(seed):
        point, interval = rly.get_interval_estimates(
            {k: np.asarray(v, dtype=float) for k, v in scores.items()},
            lambda x: np.array([iqm(x)]),
            reps=reps,
            confidence_interval_size=CONFIDENCE,
            random_state=_random_state(seed),
        )
    return {
        k: (float(point[k][0]), float(interval[k][0, 0]), float(interval[k][1, 0])) for k in point
    }


def probability_of_improvement(
    x: np.ndarray, y: np.ndarray, reps: int = REPS, seed: int = BOOTSTRAP_SEED
) -> tuple[float, float, float]:
    """P(X > Y) with its CI: the chance that a run of X scores above a run of Y on a setting,
    averaged over settings; x (runs_x, settings), y (runs_y, settings)."""
    from rliable import library as rly

    with _seeded_global_numpy(seed):
        point, interval = rly.get_interval_estimates(
            {"pair": (np.asarray(x, dtype=float), np.asarray(y, dtype=float))},
            lambda a, b: np.array([improvement_probability(a, b)]),
            reps=reps,
            confidence_interval_size=CONFIDENCE,
            random_state=_random_state(seed),
        )
    return float(point["pair"][0]), float(interval["pair"][0, 0]), float(interval["pair"][1, 0])


def iqm_curve_with_ci(
    curves: np.ndarray, reps: int = 1_000, seed: int = BOOTSTRAP_SEED
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """IQM over runs at each evaluation point, with its CI: curves (runs, points) of one
    setting. Returns (iqm, low, high), each (points,)."""
    from rliable import library as rly

    curves = np.asarray(curves, dtype=float)
    frames = curves[:, None, :]  # (runs, 1 setting, points)
    with _seeded_global_numpy(seed):
        point, interval = rly.get_interval_estimates(
            {"curve": frames},
            lambda x: np.array([iqm(x[..., t]) for t in range(x.shape[-1])]),
            reps=reps,
            confidence_interval_size=CONFIDENCE,
            random_state=_random_state(seed),
        )
    return point["curve"], interval["curve"][0], interval["curve"][1]


def paired_difference_ci(
    differences: np.ndarray, reps: int = REPS, seed: int = BOOTSTRAP_SEED
) -> tuple[float, float, float]:
    """(mean, CI low, CI high) of the mean paired difference d (seeds, episodes), by a
    two-level percentile bootstrap: each replication draws seeds with replacement and, shared
    by them (the episodes are the same for every seed), episodes with replacement. NaN
    entries are refused (ValueError): a comparison must cover every episode."""
    d = np.asarray(differences, dtype=float)
    if d.ndim != 2 or d.size == 0:
        raise ValueError(
            f"differences: expected a non-empty (seeds, episodes) array, got {d.shape}"
        )
    if not np.all(np.isfinite(d)):
        raise ValueError("differences: every entry must be finite")
    rng = np.random.default_rng(seed)
    n_seeds, n_episodes = d.shape
    means = np.empty(reps)
    chunk = max(1, 2_000_000 // max(1, n_seeds * n_episodes))
    for start in range(0, reps, chunk):  # bounded memory: chunk x seeds x episodes entries
        n = min(chunk, reps - start)
        s_idx = rng.integers(0, n_seeds, (n, n_seeds, 1))
        e_idx = rng.integers(0, n_episodes, (n, 1, n_episodes))
        means[start : start + n] = d[s_idx, e_idx].mean(axis=(1, 2))
    tail = 100.0 * (1.0 - CONFIDENCE) / 2.0
    low, high = np.percentile(means, [tail, 100.0 - tail])
    return float(d.mean()), float(low), float(high)
