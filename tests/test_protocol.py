"""The RL benchmark's protocol (train/protocol.py), statistics (train/stats.py), the tuned
reference, the LSTM fast path, and `python -m train.benchmark --quick` end to end."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
from rliable import metrics as rl_metrics

from calt_env import scenarios
from calt_env.baselines.known_mass import tune_gain_on_reward
from calt_env.batch import TransportBatch
from train import protocol, stats


@pytest.mark.parametrize("key", list(protocol.SETTINGS))
def test_test_episodes_all_differ(key):
    """Every setting draws each episode's initial state (and in (b) its mass): no two of the
    held-out episodes are alike, and none equals a validation or a training episode."""
    s = protocol.SETTINGS[key]
    config = scenarios.make(s.scenario, **s.overrides)

    def starts(seed: int, n: int) -> np.ndarray:
        batch = TransportBatch(config, n_envs=n)
        batch.reset(seed)
        return np.concatenate(
            [batch.sim.q.reshape(n, -1), batch.sim.payload_position.reshape(n, -1)], axis=1
        )

    test = starts(protocol.TEST_SEED, protocol.TEST_EPISODES)
    gaps = np.linalg.norm(test[:, None] - test[None], axis=-1)
    assert np.all(gaps[~np.eye(len(test), dtype=bool)] > 1e-6)
    for seed in (protocol.VALIDATION_SEED, *protocol.TRAIN_SEEDS):
        other = starts(seed, 16)
        assert np.min(np.linalg.norm(test[:, None] - other[None], axis=-1)) > 1e-6
    if key == "b":
        batch = TransportBatch(config, n_envs=protocol.TEST_EPISODES)
        batch.reset(protocol.TEST_SEED)
        assert np.unique(batch.sim.params.payload_mass).size == protocol.TEST_EPISODES


def test_seeds_are_disjoint():
    assert protocol.TEST_SEED not in protocol.TRAIN_SEEDS
    assert protocol.VALIDATION_SEED not in protocol.TRAIN_SEEDS
    assert protocol.TEST_SEED != protocol.VALIDATION_SEED


def test_tuned_hyperparameters_fall_back_per_setting(tmp_path):
    path = tmp_path / "hp.json"
    assert protocol.tuned_hyperparameters("b", "none", path) == {}
    path.write_text(json.dumps({"b": {"integral": {"params": {"learning_rate": 1e-3}}}}))
    assert protocol.tuned_hyperparameters("b", "integral", path) == {"learning_rate": 1e-3}
    assert protocol.tuned_hyperparameters("b", "recurrent", path) == {"learning_rate": 1e-3}
    assert protocol.tuned_hyperparameters("a", "integral", path) == {}
    with pytest.raises(ValueError, match="setting"):
        protocol.setting("e")


@pytest.mark.parametrize("runs", [1, 2, 5, 8])
def test_statistics_equal_rliable(runs):
    rng = np.random.default_rng(runs)
    x, y = rng.random((runs, 3)), rng.random((1, 3))
    assert stats.iqm(x) == pytest.approx(rl_metrics.aggregate_iqm(x), abs=1e-12)
    assert stats.improvement_probability(x, y) == pytest.approx(
        rl_metrics.probability_of_improvement(x, y), abs=1e-12
    )


def test_intervals_cover_and_order():
    x = np.array([[0.9], [1.0], [1.1], [1.2], [1.3]])
    point, low, high = stats.iqm_with_ci({"x": x}, reps=500)["x"]
    assert low <= point <= high and point == pytest.approx(1.1)
    assert stats.probability_of_improvement(x, np.array([[0.5]]), reps=500) == (1.0, 1.0, 1.0)
    p, lo, hi = stats.probability_of_improvement(x, np.array([[1.05]]), reps=500)
    assert p == pytest.approx(0.6) and lo < 0.6 < hi
    np.testing.assert_allclose(stats.normalized_score([-10.0, -5.0], -10.0, -5.0), [0.0, 1.0])
    with pytest.raises(ValueError, match="reference"):
        stats.normalized_score(1.0, -1.0, -2.0)


def test_tuned_reference_beats_paper_gain_on_validation():
    best, returns = tune_gain_on_reward("paper-5.1", 7, 4, grid=(0.1, 0.3, 3.0))
    assert best == 0.3 and returns[0.3] > returns[0.1] > returns[3.0]


def test_lstm_fast_path_equals_the_loop():
    """One LSTM call over sequences whose starts sit at position 0 equals sb3-contrib's
    per-step loop, values and gradients."""
    from sb3_contrib.common.recurrent.policies import RecurrentActorCriticPolicy

    from train.policies import FastLstmPolicy

    torch.manual_seed(0)
    lstm = torch.nn.LSTM(5, 7)
    n_seq, length = 4, 6
    features = torch.randn(n_seq * length, 5, requires_grad=True)
    starts = torch.zeros(n_seq, length)
    starts[[0, 2], 0] = 1.0
    states = (torch.randn(1, n_seq, 7), torch.randn(1, n_seq, 7))
    outputs = []
    for cls in (FastLstmPolicy, RecurrentActorCriticPolicy):
        out, (h, c) = cls._process_sequence(features, states, starts.flatten(), lstm)
        (grad,) = torch.autograd.grad(out.sum() + h.sum(), features)
        outputs.append((out.detach(), h.detach(), grad))
    for fast, loop in zip(*outputs, strict=True):
        torch.testing.assert_close(fast, loop, rtol=1e-6, atol=1e-6)


@pytest.mark.timeout(900)
def test_benchmark_quick_pipeline(tmp_path):
    """The whole pipeline, tiny: training runs on spawned workers, held-out evaluation,
    the intervals, the curves and the doc section."""
    from train import benchmark

    doc = tmp_path / "doc.md"
    doc.write_text("# title\n")
    benchmark.main(
        [
            "--quick",
            "--only",
            "b",
            "--learners",
            "integral,recurrent",
            "--workers",
            "1",
            "--runs",
            str(tmp_path / "runs"),
            "--models",
            str(tmp_path / "models"),
            "--doc",
            str(doc),
        ]
    )
    text = doc.read_text()
    assert text.startswith("# title")
    assert benchmark.START in text and benchmark.END in text
    for label in ("PPO + error integral", "RecurrentPPO (LSTM)", "adaptive law", "tuned on reward"):
        assert label in text
    assert (tmp_path / "learning_curve_b.png").stat().st_size > 0
    kept = sorted(p.name for p in (tmp_path / "models").iterdir())
    assert kept == ["b_integral_s0", "b_integral_s1", "b_recurrent_s0", "b_recurrent_s1"]
    result = json.loads((tmp_path / "models" / "b_integral_s1" / "result.json").read_text())
    assert result["run"]["seed"] == 1 and result["run"]["test_seed"] == protocol.TEST_SEED
    assert len(result["episodes"]["return"]) == benchmark.QUICK["episodes"]


def test_benchmark_names_the_missing_extra_for_rllib_learners(capsys):
    """Without Ray, asking for an RLlib learner is a one-line error naming the extra and the
    learners that would run; the SB3 learners alone still parse."""
    try:
        import ray  # noqa: F401
    except ImportError:
        pass
    else:
        pytest.skip("Ray is installed here (the error path needs its absence)")
    from train import benchmark

    with pytest.raises(SystemExit):
        benchmark.parse_args(["--only", "b", "--learners", "none,mappo"])
    err = capsys.readouterr().err
    assert "rllib" in err and "--learners none" in err
    args = benchmark.parse_args(["--only", "b,d", "--learners", "none"])
    assert args.learners == ["none"]


def test_rllib_learners_run_on_their_settings_only():
    from train import benchmark

    outside = next(k for k in protocol.SETTINGS if k not in protocol.RLLIB_SETTINGS)
    assert benchmark.learners_of(outside, ["none", "ippo"]) == ["none"]
    inside = protocol.RLLIB_SETTINGS[0]
    assert benchmark.learners_of(inside, ["none", "ippo"]) == ["none", "ippo"]


def test_each_learner_trains_for_its_share_of_the_setting_budget():
    from train import benchmark

    args = benchmark.parse_args(["--only", "b,d", "--seeds", "1", "--learners", "none,recurrent"])
    steps = {(job.setting, job.learner): job.timesteps for job in benchmark.plan(args)}
    for key in ("b", "d"):
        budget = protocol.SETTINGS[key].timesteps
        assert steps[key, "none"] == budget
        assert steps[key, "recurrent"] == int(budget * protocol.RECURRENT_SHARE)
        for learner in protocol.RLLIB_LEARNERS:
            assert benchmark.budget_share(key, learner) == protocol.RLLIB_SHARE[key]
    assert protocol.RLLIB_SHARE["d"] > protocol.RLLIB_SHARE["b"]
    assert set(protocol.RLLIB_SETTINGS) == set(protocol.RLLIB_SHARE) <= set(protocol.SETTINGS)


def test_benchmark_refuses_a_learner_that_would_run_nowhere(capsys):
    from train import benchmark

    outside = next(k for k in protocol.SETTINGS if k not in protocol.RLLIB_SETTINGS)
    with pytest.raises(SystemExit):
        benchmark.parse_args(["--only", outside, "--learners", "none,ippo"])
    assert "ippo run on settings" in capsys.readouterr().err


def test_same_as_entries_resolve_and_broken_links_are_named(tmp_path):
    path = tmp_path / "hp.json"
    params = {"learning_rate": 1e-3}
    table = {
        "b": {"integral": {"params": params}},
        "a": {"integral": {"same_as": ["b", "integral"], "note": "transferred"}},
        "c": {"integral": {"same_as": ["b", "none"]}},
        "d": {"integral": {"same_as": ["a", "integral"]}},
    }
    path.write_text(json.dumps(table))
    assert protocol.tuned_hyperparameters("a", "recurrent", path) == params
    assert "tuned on (b)" in protocol.hyperparameter_source("a", "none", path)
    assert "tuned on this setting" in protocol.hyperparameter_source("b", "none", path)
    assert "defaults" in protocol.hyperparameter_source("a", "none", tmp_path / "absent.json")
    with pytest.raises(ValueError, match="c/integral same_as .* names no entry"):
        protocol.tuned_hyperparameters("c", "integral", path)
    with pytest.raises(ValueError, match="may not chain"):
        protocol.tuned_hyperparameters("d", "integral", path)


def test_the_shipped_hyperparameter_file_resolves_for_every_setting_and_learner():
    for key in protocol.SETTINGS:
        for learner in protocol.ALL_LEARNERS:
            assert isinstance(protocol.tuned_hyperparameters(key, learner), dict)


def test_reuse_takes_only_a_run_trained_as_the_job_asks():
    """A job compared with its own JSON round trip is the same (test episodes aside: a
    reused run is scored again); another budget, hyperparameter, scenario or config override
    of the setting (its definition changed since the run) is not."""
    from dataclasses import asdict, replace

    from train import benchmark

    job = benchmark.Job(
        setting="b", learner="integral", seed=1, timesteps=1000, run_dir="runs/x",
        hyperparameters={"learning_rate": 1e-3, "net_width": 128}, eval_freq=100,
        eval_episodes=4, test_episodes=10, reuse=True,
    )  # fmt: skip
    setting = protocol.SETTINGS["b"]
    run = {"scenario": setting.scenario, "overrides": dict(setting.overrides)}
    stored = json.loads(json.dumps({"job": asdict(job), "run": run}))
    assert benchmark._same_job(stored, asdict(replace(job, test_episodes=50, reuse=False)), setting)
    assert not benchmark._same_job(stored, asdict(replace(job, timesteps=2000)), setting)
    other = replace(job, hyperparameters={"learning_rate": 3e-4, "net_width": 128})
    assert not benchmark._same_job(stored, asdict(other), setting)
    changed = replace(setting, overrides={**setting.overrides, "observe_attitude": True})
    assert not benchmark._same_job(stored, asdict(job), changed)
    assert not benchmark._same_job(stored, asdict(job), replace(setting, scenario="ring"))
    assert not benchmark._same_job({"job": stored["job"]}, asdict(job), setting)  # no run.json
