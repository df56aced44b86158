"""Figures and GIF frames say what they show: a title with the label (the scenario), and
axis labels on every GIF frame."""

from __future__ import annotations

import pytest

from calt_env import plots
from calt_env.baselines import AdaptiveController
from calt_env.evaluation import rollout


@pytest.fixture(scope="module")
def record():
    return rollout(AdaptiveController(), "paper-5.1", seed=0, duration=0.2)


def _capture(monkeypatch) -> list:
    figures = []
    make = plots._figure

    def figure(*args, **kwargs):
        fig, axes = make(*args, **kwargs)
        figures.append(fig)
        return fig, axes

    monkeypatch.setattr(plots, "_figure", figure)
    return figures


@pytest.mark.parametrize(
    "draw",
    [
        plots.plot_velocities,
        plots.plot_mass_estimates,
        plots.plot_contact_forces,
        plots.plot_trajectory_2d,
        plots.plot_trajectory_3d,
    ],
)
def test_every_figure_has_a_title_naming_the_label(draw, record, tmp_path, monkeypatch):
    figures = _capture(monkeypatch)
    draw(record, tmp_path / "f.png", label="paper-5.1")
    (fig,) = figures
    assert "paper-5.1" in fig.get_suptitle()
    draw(record, tmp_path / "g.png")  # default label: agents and mass
    assert "2 agents, M_c = 0.5 kg" in figures[-1].get_suptitle()


def test_gif_frames_have_axis_labels_and_a_title(record, tmp_path, monkeypatch):
    figures = _capture(monkeypatch)
    plots.animate(record, tmp_path / "a.gif", label="paper-5.1")
    (ax,) = figures[0].axes
    assert (ax.get_xlabel(), ax.get_ylabel(), ax.get_zlabel()) == ("x (m)", "y (m)", "z (m)")
    assert "paper-5.1" in ax.get_title() and "t = " in ax.get_title()
    assert (tmp_path / "a.gif").stat().st_size > 0
