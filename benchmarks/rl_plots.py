"""The RL benchmark's learning curves: each learner's validation score against agent-steps,
IQM over seeds with its 95 % band (docs/learning_curve_<setting>.png)."""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np

from train.protocol import ALL_LEARNERS, Setting


def plot_curves(setting: Setting, results: dict[str, list[dict]], scale: tuple[float, float],
                path: Path, reps: int = 1_000) -> None:  # fmt: skip
    """Validation score against agent-steps: IQM over seeds with its 95 % CI band; scale is
    the (tuned law, tuned true-mass law) mean validation returns. The score axis is
    symmetric-logarithmic (linear on [-1, 1], where the two laws' lines 0 and 1 lie): the
    learners' scores span from about 1 to -1e4 across settings and learners, and a linear axis
    showed either the laws' band or the worst learner, not both."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    from train.stats import iqm_curve_with_ci

    if not scale[1] > scale[0]:
        return  # the true-mass law does not beat the tuned law on validation: no scale
    fig = Figure(figsize=(8.4, 4.2), dpi=100, layout="constrained")
    FigureCanvasAgg(fig)
    ax = fig.add_subplot()
    lowest, highest = -1.0, 1.0
    for learner, runs in results.items():
        curves = [_read_curve(Path(r["job"]["run_dir"]) / "eval.csv") for r in runs]
        grid = np.unique(np.concatenate([c[0] for c in curves]))
        values = np.stack([np.interp(grid, steps, ret) for steps, ret in curves])
        mid, low, high = iqm_curve_with_ci((values - scale[0]) / (scale[1] - scale[0]), reps=reps)
        (line,) = ax.plot(grid, mid, label=f"{ALL_LEARNERS[learner]} ({len(runs)} seeds)")
        ax.fill_between(grid, low, high, color=line.get_color(), alpha=0.25)
        lowest, highest = min(lowest, float(np.min(low))), max(highest, float(np.max(high)))
    ax.axhline(0.0, color="tab:red", ls=":", lw=1.5, label="adaptive law, tuned (0)")
    ax.axhline(1.0, color="k", ls="--", lw=1, label="true-mass law, tuned gain (1)")
    ax.set_yscale("symlog", linthresh=1.0)
    ax.set_ylim(1.5 * lowest, 1.5 * highest)
    ax.grid(True, which="major", axis="y", alpha=0.3)
    ax.set_xlabel("agent-steps")
    ax.set_ylabel("validation score (IQM, 95 % CI; symlog)")
    ax.set_title(f"({setting.key}) {setting.title}")
    fig.legend(loc="outside right upper", fontsize=7)
    fig.savefig(path)


def _read_curve(path: Path) -> tuple[np.ndarray, np.ndarray]:
    with path.open() as f:
        rows = list(csv.DictReader(f))
    return (
        np.array([float(r["timesteps"]) for r in rows]),
        np.array([float(r["return"]) for r in rows]),
    )
