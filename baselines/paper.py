"""Reproduce Sec. 5.1 and 5.2 of the paper with the AdaptiveController on the full AM model.

`python -m calt_env.baselines paper --out DIR [--video]` writes the figures (PNG), a results table
(results.md) and, with --video, a GIF per scenario into DIR, and prints the table.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from calt_env import plots
from calt_env.baselines.adaptive import AdaptiveController
from calt_env.evaluation import RolloutRecord, rollout, settling_time

# Durations: the authors' code runs 5.1 for 2 s; Sec. 5.2 shows about 6 s.
PAPER_RUNS = (("paper-5.1", 2.0), ("paper-5.2", 6.0))
FIGURES = (
    ("velocities", plots.plot_velocities),
    ("mass_estimates", plots.plot_mass_estimates),
    ("contact_forces", plots.plot_contact_forces),
    ("trajectory_2d", plots.plot_trajectory_2d),
    ("trajectory_3d", plots.plot_trajectory_3d),
)
VELOCITY_TOL = 0.02  # of |v_d|
MASS_TOL = 0.01  # of M_c
FORCE_TOL = 0.02  # N: 1 % of the 2 N squeeze
WEIGHT_TOL = 0.01  # of M_c g


@dataclass
class Row:
    """One reported quantity: the paper's claim, the value reached and when it settled."""

    scenario: str
    quantity: str
    paper: str
    reached: str
    settled_at: float  # s, inf if it never settled
    tolerance: str

    @property
    def ok(self) -> bool:
        return bool(np.isfinite(self.settled_at))


def paper_rows(scenario: str, record: RolloutRecord) -> list[Row]:
    """The quantities Sec. 5 reports, each beside the value reached and its settling time."""
    r, env = record, 0
    t, live = r.time, r.alive[:, env : env + 1]
    last = int(live.sum()) - 1
    v_d = r.desired_velocity[:, env]  # (T, 3)
    speed_band = VELOCITY_TOL * np.linalg.norm(v_d, axis=-1)[:, None]

    def settle(err: np.ndarray, band) -> float:
        band = np.broadcast_to(np.asarray(band, dtype=float), err.shape)
        return float(settling_time(t, err[:, None], band[:, None], live)[0])

    def vec(v: np.ndarray) -> str:
        return "(" + ", ".join(f"{x:.3f}" for x in v) + ")"

    rows = []
    N = r.agent_velocity.shape[2]
    for i in range(N):
        err = np.linalg.norm(r.agent_velocity[:, env, i] - v_d, axis=-1)
        rows.append(
            Row(
                scenario,
                f"agent {i + 1} velocity",
                f"-> v_d = {vec(v_d[last])}",
                vec(r.agent_velocity[last, env, i]),
                settle(err, speed_band[:, 0]),
                "2 % of speed",
            )
        )
    err = np.linalg.norm(r.payload_velocity[:, env] - v_d, axis=-1)
    rows.append(
        Row(
            scenario,
            "payload velocity",
            f"-> v_d = {vec(v_d[last])}",
            vec(r.payload_velocity[last, env]),
            settle(err, speed_band[:, 0]),
            "2 % of speed",
        )
    )
    mass = r.payload_mass[env]
    total = r.mass_estimates[:, env].sum(axis=-1)
    rows.append(
        Row(
            scenario,
            "sum of estimates",
            f"-> {mass:.3f} kg",
            f"{total[last]:.4f} kg",
            settle(np.abs(total - mass), MASS_TOL * mass),
            "1 % of M_c",
        )
    )
    f = r.contact_force[:, env]  # (T, N, 3)
    for i in range(N):
        rows.append(
            Row(
                scenario,
                f"agent {i + 1} f_x",
                "-> 0 N",
                f"{f[last, i, 0]:.4f} N",
                settle(np.abs(f[:, i, 0]), FORCE_TOL),
                f"{FORCE_TOL} N",
            )
        )
    for i in range(N):
        target = r.squeeze_setpoints[i, 1]
        rows.append(
            Row(
                scenario,
                f"agent {i + 1} f_y",
                f"-> {target:+.1f} N",
                f"{f[last, i, 1]:+.4f} N",
                settle(np.abs(f[:, i, 1] - target), FORCE_TOL),
                f"{FORCE_TOL} N",
            )
        )
    weight = mass * r.gravity
    fz = f[:, :, 2].sum(axis=-1)
    rows.append(
        Row(
            scenario,
            "sum of f_z",
            f"-> M_c g = {weight:.3f} N",
            f"{fz[last]:.4f} N",
            settle(np.abs(fz - weight), WEIGHT_TOL * weight),
            "1 % of M_c g",
        )
    )
    return rows


def format_table(rows: list[Row]) -> str:
    """A markdown table of the rows."""
    lines = [
        "| scenario | quantity | paper | reached | settled at | tolerance | within |",
        "| --- | --- | --- | --- | --- | --- | --- |",
    ]
    for row in rows:
        when = f"{row.settled_at:.2f} s" if row.ok else "never"
        lines.append(
            f"| {row.scenario} | {row.quantity} | {row.paper} | {row.reached} | {when} | "
            f"{row.tolerance} | {'yes' if row.ok else 'NO'} |"
        )
    return "\n".join(lines)


def command_line(out: Path, video: bool = False, seed: int = 0) -> str:
    """The command that reproduces a run with these options (for the "Generated by" line)."""
    parts = ["python -m calt_env.baselines paper", f"--out {out}"]
    if seed != 0:
        parts.append(f"--seed {seed}")
    if video:
        parts.append("--video")
    return " ".join(parts)


def reproduce(
    out: Path,
    video: bool = False,
    seed: int = 0,
    progress: Callable[[str], None] | None = None,
) -> list[Row]:
    """Run both paper scenarios, write figures, results.md (and GIFs); return the rows.

    progress, if given, receives a line before each long stage (simulation, figures, GIF).
    """
    say = progress or (lambda message: None)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    rows: list[Row] = []
    number = 2
    for scenario, duration in PAPER_RUNS:
        say(f"{scenario}: simulating {duration:g} s")
        record = rollout(AdaptiveController(), scenario, seed=seed, duration=duration)
        say(f"{scenario}: {len(FIGURES)} figures")
        for name, draw in FIGURES:
            draw(record, out / f"fig{number:02d}_{scenario}_{name}.png", label=scenario)
            number += 1
        if video:
            gif = out / f"{scenario}.gif"
            say(f"{scenario}: GIF {gif} (about 30 s)")
            plots.animate(record, gif, label=scenario)
        rows.extend(paper_rows(scenario, record))
    table = format_table(rows)
    header = (
        "# The paper reproduced\n\n"
        f"Generated by `{command_line(out, video, seed)}`: the AdaptiveController\n"
        "(corrected sign, K = 0.1, gamma = (0.6, 0.4), Mhat(0) = 0.1 kg) on the full\n"
        f"aerial-manipulator model, dt = 0.01 s, seed {seed}. 'settled at' is the time after\n"
        "which the quantity stays within the tolerance to the end of the run.\n\n"
    )
    figures = "\n".join(f"- ![{p.stem}]({p.name})" for p in sorted(out.glob("fig*.png")))
    (out / "results.md").write_text(header + table + "\n\n## Figures\n\n" + figures + "\n")
    return rows
