"""Paper-style figures and an animation from a RolloutRecord (matplotlib, headless Agg).

Each function draws environment `env` of the record and writes one file. Every figure and
every GIF frame has a title: what it shows, and `label` (say, the scenario's name; default:
the number of agents and the payload mass).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from calt_env.evaluation import RolloutRecord


def _figure(n_rows: int = 1, n_cols: int = 1, size=(6.4, 4.0), projection: str | None = None):
    from calt_env.extras import require

    require("plot", "calt_env.plots")
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=size, dpi=100, layout="constrained")
    FigureCanvasAgg(fig)
    kw = {"projection": projection} if projection else {}
    axes = [fig.add_subplot(n_rows, n_cols, k + 1, **kw) for k in range(n_rows * n_cols)]
    return fig, axes


def _title(record: RolloutRecord, env: int, what: str, label: str | None) -> str:
    if label is None:
        N = record.agent_velocity.shape[2]
        label = f"{N} agents, M_c = {record.payload_mass[env]:.3g} kg"
    return f"{what} ({label})"


def _live(record: RolloutRecord, env: int) -> slice:
    return slice(0, int(record.alive[:, env].sum()) or 1)


def plot_velocities(
    record: RolloutRecord, path: Path, env: int = 0, label: str | None = None
) -> None:
    """x, y, z velocity of every agent's end-effector, of the payload, and v_d."""
    k, t = _live(record, env), record.time
    fig, axes = _figure(3, 1, size=(6.4, 6.0))
    N = record.agent_velocity.shape[2]
    for axis, ax in enumerate(axes):
        for i in range(N):
            ax.plot(t[k], record.agent_velocity[k, env, i, axis], lw=1, label=f"agent {i + 1}")
        ax.plot(t[k], record.payload_velocity[k, env, axis], lw=2, label="payload")
        ax.plot(t[k], record.desired_velocity[k, env, axis], "k--", lw=1, label="$v_d$")
        ax.set_ylabel(f"$\\dot{{{'xyz'[axis]}}}$ (m/s)")
    axes[0].legend(loc="best", fontsize=8, ncols=2)
    axes[-1].set_xlabel("t (s)")
    fig.suptitle(_title(record, env, "End-effector and payload velocities", label))
    fig.savefig(path)


def plot_mass_estimates(
    record: RolloutRecord, path: Path, env: int = 0, label: str | None = None
) -> None:
    """Each agent's estimate Mhat_i, their sum, and the true mass."""
    if record.mass_estimates is None:
        raise ValueError("plot_mass_estimates: the record's policy keeps no mass estimates")
    k, t = _live(record, env), record.time
    fig, (ax,) = _figure()
    for i in range(record.mass_estimates.shape[2]):
        ax.plot(t[k], record.mass_estimates[k, env, i], lw=1, label=f"$\\hat M_{i + 1}$")
    ax.plot(t[k], record.mass_estimates[k, env].sum(axis=-1), lw=2, label="$\\sum \\hat M_i$")
    ax.axhline(record.payload_mass[env], color="k", ls="--", lw=1, label="$M_c$")
    ax.set_xlabel("t (s)")
    ax.set_ylabel("mass (kg)")
    ax.legend(loc="best", fontsize=8)
    fig.suptitle(_title(record, env, "Mass estimates", label))
    fig.savefig(path)


def plot_contact_forces(
    record: RolloutRecord, path: Path, env: int = 0, label: str | None = None
) -> None:
    """Contact forces per axis for every agent; the z panel adds their sum and M_c g."""
    k, t = _live(record, env), record.time
    fig, axes = _figure(3, 1, size=(6.4, 6.0))
    f = record.contact_force[k, env]  # (T, N, 3)
    for axis, ax in enumerate(axes):
        for i in range(f.shape[1]):
            ax.plot(t[k], f[:, i, axis], lw=1, label=f"agent {i + 1}")
        ax.set_ylabel(f"$f_{'xyz'[axis]}$ (N)")
    axes[2].plot(t[k], f[:, :, 2].sum(axis=-1), lw=2, label="$\\sum f_z$")
    axes[2].axhline(
        record.payload_mass[env] * record.gravity, color="k", ls="--", lw=1, label="$M_c g$"
    )
    axes[2].legend(loc="best", fontsize=8)
    axes[-1].set_xlabel("t (s)")
    fig.suptitle(_title(record, env, "Contact forces", label))
    fig.savefig(path)


def plot_trajectory_2d(
    record: RolloutRecord, path: Path, env: int = 0, label: str | None = None
) -> None:
    """Top view (x, y) of the end-effectors and the payload."""
    k = _live(record, env)
    fig, (ax,) = _figure(size=(5.0, 5.0))
    for i in range(record.agent_position.shape[2]):
        ax.plot(*record.agent_position[k, env, i, :2].T, lw=1, label=f"agent {i + 1}")
    ax.plot(*record.payload_position[k, env, :2].T, lw=2, label="payload")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_aspect("equal", adjustable="datalim")
    ax.legend(loc="best", fontsize=8)
    fig.suptitle(_title(record, env, "Top view", label))
    fig.savefig(path)


def plot_trajectory_3d(
    record: RolloutRecord, path: Path, env: int = 0, label: str | None = None
) -> None:
    """3D paths of the quadrotors, the end-effectors and the payload."""
    k = _live(record, env)
    fig, (ax,) = _figure(size=(6.0, 5.0), projection="3d")
    for i in range(record.agent_position.shape[2]):
        ax.plot(*record.agent_position[k, env, i].T, lw=1, label=f"end-effector {i + 1}")
        ax.plot(*record.q[k, env, i, :3].T, lw=1, ls=":", label=f"quadrotor {i + 1}")
    ax.plot(*record.payload_position[k, env].T, lw=2, label="payload")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_zlabel("z (m)")
    ax.legend(loc="best", fontsize=7)
    fig.suptitle(_title(record, env, "Trajectories", label))
    fig.savefig(path)


def animate(
    record: RolloutRecord, path: Path, env: int = 0, fps: int = 25, label: str | None = None
) -> None:
    """A 3D GIF of the run: quadrotors, arms (base to tip), springs and the payload."""
    from matplotlib.animation import FuncAnimation, PillowWriter

    k = _live(record, env)
    dt = record.time[1] - record.time[0] if record.time.size > 1 else 1.0
    frames = np.arange(k.stop)[:: max(1, int(round(1.0 / (fps * dt))))]
    fig, (ax,) = _figure(size=(5.0, 5.0), projection="3d")
    quad, tip = record.q[k, env, :, :3], record.agent_position[k, env]
    centre = record.payload_position[k, env]
    points = np.concatenate([quad.reshape(-1, 3), tip.reshape(-1, 3), centre])
    lo, hi = points.min(axis=0) - 0.1, points.max(axis=0) + 0.1

    def draw(n: int):
        ax.cla()
        ax.set_xlim(lo[0], hi[0])
        ax.set_ylim(lo[1], hi[1])
        ax.set_zlim(lo[2], hi[2])
        ax.scatter(*quad[n].T, marker="X", s=60, c="tab:blue")
        for i in range(quad.shape[1]):  # drawing only
            ax.plot(*np.stack([quad[n, i], tip[n, i]]).T, c="tab:gray", lw=2)
            ax.plot(*np.stack([tip[n, i], centre[n]]).T, c="tab:red", lw=1)
        ax.scatter(*centre[n], s=150, c="tab:orange")
        ax.set_xlabel("x (m)")
        ax.set_ylabel("y (m)")
        ax.set_zlabel("z (m)")
        ax.set_title(_title(record, env, f"t = {record.time[n]:.2f} s", label))
        return []

    FuncAnimation(fig, draw, frames=frames, blit=False).save(path, writer=PillowWriter(fps=fps))
