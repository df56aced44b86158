"""The sampled-loop stability check of the adaptive law (baselines/stability.py, issue 27).

The model's rates are checked against the env itself: the decay (or growth) rate of the
payload's bounce, measured on a rollout of AdaptiveController by a matrix pencil fitted to
the payload's velocity, which needs no model (the loop is linear, so the samples are a sum of
damped exponentials). The env is the sampled loop: it must match the sampled rate closely,
and the continuous one where dt is small.
"""

from __future__ import annotations

import dataclasses
import doctest
import re
import warnings
from pathlib import Path

import numpy as np
import pytest

from calt_env import scenarios
from calt_env.baselines import AdaptiveController, loop_model, stability
from calt_env.baselines.stability import (
    SampledLoopUnstableWarning,
    check_sampled_loop,
    linear_loop_growth,
    loop_growth,
)
from calt_env.config import TransportConfig
from calt_env.evaluation import rollout
from calt_env.task import TaskSpec

ROOT = Path(__file__).resolve().parents[1]
STIFF = {"action_mode": "force", "stiffness": 2.5e5}  # the authors' spring, force level


def spec_with_plant(config: TransportConfig) -> TaskSpec:
    """The env's TaskSpec, which carries its config (TaskSpec.config) for the check."""
    spec = TaskSpec.from_config(config)
    assert spec.config is config
    return spec


def bounce_rate(signal: np.ndarray, dt: float, rel: float = 1e-5) -> float:
    """ln|z| / dt (1/s) of the fastest-turning pole z of a matrix pencil on signal (T,)
    sampled every dt s. The order is the count of singular values above rel of the largest:
    the float32 observations leave a noise floor near 3e-7 of it, whose poles are spurious."""
    window = signal.size // 3
    H = np.lib.stride_tricks.sliding_window_view(np.asarray(signal, dtype=float), window + 1)
    U, S, Vh = np.linalg.svd(H[:, :-1], full_matrices=False)
    r = int(np.count_nonzero(rel * S[0] < S))
    poles = np.linalg.eigvals((U[:, :r].T @ H[:, 1:] @ Vh[:r].T) / S[:r, None])
    z = poles[np.argmax(np.abs(np.angle(poles)))]
    return float(np.log(np.abs(z)) / dt)


def measured_rates(overrides: dict, duration: float, every: int = 1) -> dict[str, float]:
    """The bounce rates (1/s) of the vertical (z) and a horizontal (x) axis in a rollout of
    AdaptiveController on paper-5.1, from 0.5 s on (every `every`-th sample). Along x the
    agents start at rest under v_d = 0.2 m/s, which excites the bounce; along y the squeeze
    setpoints are antisymmetric and leave the payload still."""
    config = scenarios.make("paper-5.1", **overrides)
    record = rollout(AdaptiveController(), config, seed=0, duration=duration)
    assert record.alive[-1].all()
    start = int(round(0.5 / config.dt))
    error = record.payload_velocity - record.desired_velocity
    velocity = error[start::every, 0]  # (T, 3) m/s
    step = config.dt * every
    return {"vertical": bounce_rate(velocity[:, 2], step),
            "horizontal": bounce_rate(velocity[:, 0], step)}  # fmt: skip


# --- the figure ---------------------------------------------------------------------
def test_the_authors_stiffness_grows_sampled_and_decays_continuous():
    """k = 2.5e5 N/m, dt = 0.01 s, Gamma = 80 N s/m, agents 6 kg, payload 0.5 kg, gamma =
    (0.6, 0.4): the sampled loop grows at +0.021 1/s, the continuous one decays."""
    growth = loop_growth(scenarios.make("paper-5.1", **STIFF))
    assert growth.gain == (80.0, 80.0) and growth.gamma == (0.6, 0.4)
    assert growth.dt == 0.01 and growth.agent_mass == (6.0, 6.0) and growth.payload_mass == 0.5
    assert growth.sampled == pytest.approx(0.021, abs=5e-4)
    assert growth.vertical[1] == pytest.approx(0.0209, abs=1e-4)
    assert growth.continuous == pytest.approx(-0.267, abs=1e-3)
    assert growth.only_sampled_grows
    # the growing mode is the payload's bounce, sqrt(N k / M_c) = 1000 rad/s and a little more
    assert growth.frequency == pytest.approx(1020.6, rel=1e-3)


def test_the_defaults_decay_sampled_too():
    for overrides in ({}, {"action_mode": "force"}):
        growth = loop_growth(scenarios.make("paper-5.1", **overrides))
        assert growth.sampled < 0.0 and growth.continuous < 0.0
        assert not growth.only_sampled_grows


def test_a_lower_gain_only_slows_the_growth_and_a_short_period_removes_it():
    """At omega dt = 10.2 rad the sign of the sampled damping is set by omega dt, not by the
    gain: Gamma / 10 grows ten times slower; dt = 1.5 ms (omega dt = 1.5) decays."""
    config = scenarios.make("paper-5.1", **STIFF)
    base = loop_growth(config).sampled
    assert 0.0 < loop_growth(config, gain=8.0).sampled < 0.15 * base
    assert loop_growth(config.replace(dt=0.0015)).sampled < -0.1


# --- the model against the env --------------------------------------------------------------
def test_the_measured_bounce_decays_at_the_continuous_rate_where_dt_is_small():
    """Force mode, default stiffness (100 N/m): the env's bounce decays at the sampled rate
    to 0.1 % and, at dt = 1 ms, at the continuous rate to 2 % (the two differ by 0.9 % there,
    by 9 % at the env's dt = 0.01 s). Measured on every 10th sample (the pencil's size)."""
    config = scenarios.make("paper-5.1", action_mode="force", dt=0.001)
    growth = loop_growth(config)
    measured = measured_rates({"action_mode": "force", "dt": 0.001}, duration=6.0, every=10)
    for axis in ("vertical", "horizontal"):
        continuous, sampled = getattr(growth, axis)
        assert measured[axis] == pytest.approx(sampled, rel=1e-3)
        assert measured[axis] == pytest.approx(continuous, rel=0.02)
        assert continuous < 0.0


def test_the_measured_velocity_mode_bounce_is_the_sampled_one():
    """Velocity mode, paper-5.1 at dt = 0.01 s: the observed velocity is the one the previous
    command realized, one step late. With that delay the model's oscillatory pair matches the
    env to 1e-4 (measured: 2e-6); without it the model gives -5.10 1/s for -5.38."""
    growth = loop_growth(scenarios.make("paper-5.1"))
    measured = measured_rates({}, duration=2.0)
    for axis in ("vertical", "horizontal"):
        assert measured[axis] == pytest.approx(getattr(growth, axis)[1], rel=1e-4)
    assert measured["vertical"] == pytest.approx(-5.381, abs=1e-3)


def test_the_measured_bounce_grows_at_the_authors_stiffness():
    """The env itself grows where the model says the sampled loop does (k = 2.5e5 N/m, dt =
    0.01 s, 100 sub-steps): the bounce's rate matches the sampled one to 2 %, and the
    continuous model decays."""
    growth = loop_growth(scenarios.make("paper-5.1", **STIFF))
    measured = measured_rates(STIFF, duration=6.0)
    for axis in ("vertical", "horizontal"):
        continuous, sampled = getattr(growth, axis)
        assert measured[axis] == pytest.approx(sampled, rel=0.02)
        assert measured[axis] > 0.0 > continuous


def test_the_sampled_rate_tends_to_the_continuous_one():
    """The gap shrinks with dt (about in proportion once dt resolves the loop: velocity mode
    at k = 2.5e5 N/m needs K k dt < 2, dt < 80 us) and is below 1e-4 of the rate at 1 us."""
    cases = [{}, {"action_mode": "force"}, STIFF, {"stiffness": 2.5e5}]
    for overrides in cases:
        config = scenarios.make("paper-5.1", **overrides)
        gaps = []
        for dt in (1e-4, 1e-5, 1e-6):
            growth = loop_growth(config.replace(dt=dt))
            gaps.append(abs(growth.sampled - growth.continuous))
        assert gaps[2] < gaps[1] < gaps[0], (overrides, gaps)
        assert gaps[2] < 1e-4 * abs(growth.continuous), (overrides, gaps)


def test_the_matrix_exponential_matches_scipy():
    from scipy.linalg import expm

    rng = np.random.default_rng(0)
    for scale in (1e-3, 1.0, 30.0):
        a = scale * rng.normal(size=(7, 7))
        assert np.allclose(loop_model.expm(a), expm(a), rtol=1e-11, atol=1e-13)
    # the plant of the stiff loop over one control step: a 1000 rad/s oscillator, 10 rad
    k, M = 2.5e5, 0.5
    a = np.array([[0.0, 1.0], [-2 * k / M, 0.0]]) * 0.01
    assert np.allclose(loop_model.expm(a), expm(a), rtol=1e-10, atol=1e-12)


def test_only_the_weight_split_and_translation_are_removed():
    """The reduced vertical loop keeps 2N + 2 of its 3N + 1 force-mode states (2N + 1 of the
    plant and N estimates, less the N - 1 splits of the weight) and no neutral eigenvalue."""
    for n in (2, 4):
        args = ("force", 0.01, np.full(n, 80.0), np.full(n, 0.5), np.full(n, 100.0),
                np.full(n, 6.0), 0.25 * n)  # fmt: skip
        A, Phi = loop_model.loop_matrices(*args)
        assert A.shape == Phi.shape == (2 * n + 2, 2 * n + 2)
        assert np.abs(np.linalg.eigvals(A)).min() > 1e-3
        assert np.abs(np.linalg.eigvals(Phi) - 1.0).min() > 1e-6


# --- the warning -----------------------------------------------------------------------------
def test_reset_warns_once_at_the_authors_stiffness():
    spec = spec_with_plant(scenarios.make("paper-5.1", **STIFF))
    controller = AdaptiveController()
    for _ in range(2):  # once per reset
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            controller.reset(spec, n_envs=3)
        flagged = [w for w in caught if issubclass(w.category, SampledLoopUnstableWarning)]
        assert len(flagged) == 1
        text = str(flagged[0].message)
        for part in ("+0.021 1/s", "-0.267 1/s", "dt = 0.01 s", "Gamma = 80", "250000 N/m",
                     "sub-steps do not help", "Gamma / 10"):  # fmt: skip
            assert part in text, (part, text)
        assert flagged[0].filename == __file__  # stacklevel names reset's caller


def test_velocity_mode_at_the_authors_stiffness_warns_too():
    config = scenarios.make("paper-5.1", stiffness=2.5e5)
    with pytest.warns(SampledLoopUnstableWarning, match="overshoots within one step"):
        growth = check_sampled_loop(TaskSpec.from_config(config), 0.1, (0.6, 0.4), plant=config)
    assert growth.sampled > 100.0 and growth.continuous < 0.0


@pytest.mark.parametrize(
    "scenario, overrides",
    [("paper-5.1", {}), ("paper-5.1", {"action_mode": "force"}), ("paper-5.2", {}),
     ("ring", {"n_agents": 4}), ("ring", {"n_agents": 8, "action_mode": "force"}),
     ("randomized", {}), ("randomized", {"action_mode": "force"})],
)  # fmt: skip
def test_no_warning_at_the_benchmark_settings(scenario, overrides):
    spec = spec_with_plant(scenarios.make(scenario, **overrides))
    with warnings.catch_warnings():
        warnings.simplefilter("error", SampledLoopUnstableWarning)
        AdaptiveController().reset(spec, n_envs=2)
    assert not loop_growth(spec).only_sampled_grows


def test_no_check_without_the_plant():
    """A TaskSpec without its config holds no stiffness: reset cannot check it, and says
    nothing."""
    spec = dataclasses.replace(TaskSpec.from_config(scenarios.make("paper-5.1", **STIFF)),
                               config=None)  # fmt: skip
    with warnings.catch_warnings():
        warnings.simplefilter("error", SampledLoopUnstableWarning)
        AdaptiveController().reset(spec, n_envs=1)
    assert check_sampled_loop(spec, 80.0, (0.6, 0.4)) is None
    with pytest.raises(ValueError, match="stiffness, agent_mass, payload_mass"):
        loop_growth(spec)
    explicit = loop_growth(spec, stiffness=2.5e5, agent_mass=6.0, payload_mass=0.5)
    assert explicit == loop_growth(scenarios.make("paper-5.1", **STIFF))


def test_the_printed_sign_is_not_flagged():
    """The printed law grows in continuous time already: that is not the sampling's doing."""
    config = scenarios.make("paper-5.1", action_mode="force")
    growth = loop_growth(config, sign="printed")
    assert growth.continuous > 0.0 and not growth.only_sampled_grows


def test_bad_parameters_are_refused():
    with pytest.raises(ValueError, match="gain"):
        linear_loop_growth("force", 0.01, -1.0, 0.5, 100.0, 6.0, 0.5)
    with pytest.raises(ValueError, match="action_mode"):
        linear_loop_growth("thrust", 0.01, 1.0, 0.5, 100.0, 6.0, 0.5)
    with pytest.raises(ValueError, match="lengths"):
        linear_loop_growth("force", 0.01, (1.0, 2.0), (0.5, 0.5, 0.5), 100.0, 6.0, 0.5)
    with pytest.raises(ValueError, match="contact_model"):
        loop_growth(scenarios.make("paper-5.1", contact_model="stiffening", stiffness=1e4))
    with pytest.raises(ValueError, match="from the config"):
        loop_growth(scenarios.make("paper-5.1"), stiffness=1.0)


# --- the docs --------------------------------------------------------------------------------
def test_the_docstring_example_runs():
    result = doctest.testmod(stability, optionflags=doctest.NORMALIZE_WHITESPACE)
    assert result.attempted >= 1 and result.failed == 0


def test_the_figures_in_docs_are_the_report():
    """Every signed rate docs/paper.md quotes in its stability paragraph is one that
    `python -m calt_env.baselines.stability` prints (to the digits quoted)."""
    text = (ROOT / "docs" / "paper.md").read_text()
    paragraph = next(p for p in text.split("\n\n") if "calt_env.baselines.stability" in p)
    report = stability.report()
    printed = [float(x) for x in re.findall(r"[+-]\d+\.\d+", report)]
    quoted = re.findall(r"[+-]\d+\.\d+(?= 1/s)", paragraph)
    assert len(quoted) >= 4
    for figure in quoted:
        digits = len(figure.split(".")[1])
        assert any(round(x, digits) == float(figure) for x in printed), figure


def test_a_controller_of_some_agents_only_is_not_checked():
    """A one-agent view of a two-agent plant (the partner env's am_0 controller) cannot be
    analysed alone: reset neither warns nor fails."""
    import calt_env
    from calt_env.baselines import AdaptiveController

    spec = calt_env.make_vec_env("paper-5.1", n_envs=1, action_mode="force",
                                 stiffness=2.5e5).task_spec  # fmt: skip
    one = dataclasses.replace(spec, n_agents=1, squeeze_setpoints=spec.squeeze_setpoints[:1])
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        AdaptiveController().reset(one, n_envs=1)
