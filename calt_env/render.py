"""Frames of the transport scene: quadrotors, arms, springs and payload (matplotlib, lazy).

"rgb_array" draws off-screen with the Agg canvas and returns an (H, W, 3) uint8 array;
"human" shows the same figure in a pyplot window.
"""

from __future__ import annotations

import numpy as np

from calt_env.config import TransportConfig
from calt_env.sim import TransportSim


class TransportRenderer:
    """Draws one environment of a TransportSim; `close()` frees the figure."""

    def __init__(self, config: TransportConfig, mode: str, size_px: tuple[int, int] = (480, 480)):
        self.config, self.mode = config, mode
        if mode == "human":
            import matplotlib.pyplot as plt

            self._plt = plt
            self.fig = plt.figure(figsize=(size_px[0] / 80, size_px[1] / 80), dpi=80)
        else:
            from matplotlib.backends.backend_agg import FigureCanvasAgg
            from matplotlib.figure import Figure

            self._plt = None
            self.fig = Figure(figsize=(size_px[0] / 80, size_px[1] / 80), dpi=80)
            FigureCanvasAgg(self.fig)
        self.ax = self.fig.add_subplot(projection="3d")

    def draw(self, sim: TransportSim, env_index: int = 0) -> np.ndarray | None:
        """Draw environment `env_index`; an (H, W, 3) uint8 array in "rgb_array" mode."""
        b, ax = env_index, self.ax
        ax.cla()
        quad = np.nan_to_num(sim.q[b, :, 0:3])  # (N, 3)
        elbow = np.nan_to_num(sim.elbow_position[b])
        tip = np.nan_to_num(sim.ee_position[b])
        centre = np.nan_to_num(sim.payload_position[b])
        anchor = centre + sim.params.offsets[b]
        ax.scatter(*quad.T, s=80, c="tab:blue", marker="X", label="quadrotor")
        for i in range(quad.shape[0]):  # drawing only: one polyline per arm
            arm = np.stack([quad[i], elbow[i], tip[i]])
            ax.plot(*arm.T, c="tab:gray", lw=2)
            ax.plot(*np.stack([tip[i], anchor[i]]).T, c="tab:red", lw=1)
        ax.scatter(*centre, s=200, c="tab:orange", label="payload")
        ax.scatter(*anchor.T, s=10, c="tab:orange")
        span = max(0.5, float(np.ptp(np.vstack([quad, tip]), axis=0).max()))
        mid = np.vstack([quad, tip]).mean(axis=0)
        for setter, m in zip((ax.set_xlim, ax.set_ylim, ax.set_zlim), mid):
            setter(m - span, m + span)
        ax.set_xlabel("x (m)")
        ax.set_ylabel("y (m)")
        ax.set_zlabel("z (m)")
        ax.set_title(f"t = {sim.time[b]:.2f} s")
        if self.mode == "human":
            self._plt.pause(1e-3)
            return None
        self.fig.canvas.draw()
        return np.asarray(self.fig.canvas.buffer_rgba())[..., :3].copy()

    def close(self) -> None:
        if self._plt is not None:
            self._plt.close(self.fig)
        self.fig.clear()


def validate_render_mode(mode: str | None, allowed: list[str]) -> None:
    """ValueError unless `mode` is None or one of `allowed`."""
    if mode is not None and mode not in allowed:
        raise ValueError(f"render_mode: {mode!r} is not one of {allowed}")


def _require_plot(mode: str) -> None:
    from calt_env.extras import require

    require("plot", f"rendering (render_mode={mode!r})")


class LazyRenderer:
    """What an env holds: draws on demand, creates the figure on the first frame, and
    pickles without it (figures do not pickle; a new one is made when next drawn). A mode
    needs matplotlib: checked here unless `check` is False (then at the first frame)."""

    def __init__(self, config: TransportConfig, mode: str | None, check: bool = True) -> None:
        if mode is not None and check:  # fail at construction, not at the first frame
            _require_plot(mode)
        self.config, self.mode = config, mode
        self._renderer: TransportRenderer | None = None

    def draw(self, sim: TransportSim, env_index: int = 0) -> np.ndarray | None:
        if self.mode is None:
            return None
        if self._renderer is None:
            _require_plot(self.mode)
            self._renderer = TransportRenderer(self.config, self.mode)
        return self._renderer.draw(sim, env_index)

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None

    def __getstate__(self) -> dict:
        return {"config": self.config, "mode": self.mode, "_renderer": None}
