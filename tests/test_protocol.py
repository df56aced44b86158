"""The RL benchmark's protocol (train/protocol.py), statistics (train/stats.py), the tuned
reference, the LSTM fast path, and `python -m benchmarks.rl --quick` end to end."""

from __future__ import annotations

import csv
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
    """Every setting draws each episode's initial state and payload mass (and a stiffness
    factor on (a) and (c)): no two of the held-out episodes are alike, none equals a
    validation or a training episode, and each has a mass (and stiffness) of its own."""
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
    batch = TransportBatch(config, n_envs=protocol.TEST_EPISODES)
    batch.reset(protocol.TEST_SEED)
    assert np.unique(batch.sim.params.payload_mass).size == protocol.TEST_EPISODES
    stiffness = batch.sim.params.stiffness[:, 0]
    varied = "stiffness_scale_range" in s.overrides
    assert np.unique(stiffness).size == (protocol.TEST_EPISODES if varied else 1)
    assert varied == (key in ("a", "c"))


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


def test_rliable_intervals_are_reproducible_and_leave_numpy_alone():
    """The same scores and seed give the same interval (rliable resamples runs with numpy's
    global RNG, not with the random_state passed to it), another seed another one, and the
    caller's global numpy stream is where it was."""
    x = {"x": np.random.default_rng(0).normal(size=(40, 1))}
    np.random.seed(123)  # noqa: NPY002 (the legacy global stream rliable reads)
    before = np.random.get_state()[1].copy()  # noqa: NPY002
    first = stats.iqm_with_ci(x, reps=500)["x"]
    assert stats.iqm_with_ci(x, reps=500)["x"] == first
    assert stats.iqm_with_ci(x, reps=500, seed=7)["x"] != first
    np.testing.assert_array_equal(np.random.get_state()[1], before)  # noqa: NPY002
    curve = np.random.default_rng(1).normal(size=(5, 4))
    low = stats.iqm_curve_with_ci(curve, reps=200)[1]
    np.testing.assert_array_equal(stats.iqm_curve_with_ci(curve, reps=200)[1], low)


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
    """The whole pipeline, tiny: training runs on spawned workers, held-out evaluation at
    both horizons, the paired statistics, the mass bins, the curves and the doc section;
    a second invocation with --reuse takes every run again."""
    from benchmarks import rl, rl_report

    doc = tmp_path / "doc.md"
    doc.write_text("# title\n")
    argv = [
        "--quick", "--only", "b", "--learners", "integral,residual", "--workers", "1",
        "--runs", str(tmp_path / "runs"), "--models", str(tmp_path / "models"),
        "--doc", str(doc),
    ]  # fmt: skip
    rl.main(argv)
    text = doc.read_text()
    assert text.startswith("# title")
    assert rl_report.START in text and rl_report.END in text
    for label in ("PPO + error integral", "PPO residual", "tuned on validation",
                  "paired vs tuned law", "worst bin", "at twice the horizon",
                  "Model scored, taken at this share"):  # fmt: skip
        assert label in text, label
    assert (tmp_path / "learning_curve_b.png").stat().st_size > 0
    kept = sorted(p.name for p in (tmp_path / "models").iterdir())
    assert kept == ["b_integral_s0", "b_integral_s1", "b_residual_s0", "b_residual_s1",
                    "invocation.json"]  # fmt: skip
    result = json.loads((tmp_path / "models" / "b_residual_s1" / "result.json").read_text())
    assert result["run"]["seed"] == 1 and result["run"]["test_seed"] == protocol.TEST_SEED
    assert result["run"]["residual"]["initial_estimate"] == pytest.approx(
        protocol.adaptive_gains("b").initial_estimate
    )
    assert len(result["episodes"]["return"]) == rl.QUICK["episodes"]
    assert len(result["long_episodes"]["return"]) == rl.QUICK["episodes"]
    origin = result["run"]["provenance"]
    assert set(origin) == {"commit", "versions", "env_fingerprint", "training_code"}
    selected = result["run"]["selected"]  # the best model on the validation curve is scored
    with (tmp_path / "models" / "b_residual_s1" / "eval.csv").open() as f:
        best = max(csv.DictReader(f), key=lambda row: float(row["return"]))
    assert selected["rule"] == "best" and selected["timesteps"] == int(best["timesteps"])
    before = (tmp_path / "runs" / "b_residual_s0" / "model.zip").stat().st_mtime_ns
    rl.main([*argv, "--reuse"])
    assert (tmp_path / "runs" / "b_residual_s0" / "model.zip").stat().st_mtime_ns == before
    # every run reused and scored again: the same section, the figures of the invocation
    # that trained them (the reusing one trained nothing and is not recorded)
    assert doc.read_text() == text
    records = json.loads((tmp_path / "runs" / "invocation.json").read_text())["invocations"]
    assert len(records) == 1 and len(records[0]["trained"]) == 4
    # --report-only: the same section from the stored results, nothing trained or scored
    scored = (tmp_path / "runs" / "b_residual_s0" / "result.json").stat().st_mtime_ns
    doc.write_text("# title\n")
    rl.main([*argv, "--report-only"])
    assert (tmp_path / "runs" / "b_residual_s0" / "result.json").stat().st_mtime_ns == scored
    assert doc.read_text() == text
    rebuilt = doc.read_text()
    doc.write_text("# title\n")  # the same from the copy in --models
    models = ["--runs", str(tmp_path / "models"), "--models", str(tmp_path / "models")]
    rl.main([*argv[:-6], *models, "--doc", str(doc), "--report-only"])
    assert doc.read_text() == rebuilt
    (tmp_path / "runs" / "b_integral_s1" / "result.json").unlink()
    with pytest.raises(SystemExit, match="b_integral_s1.*missing"):
        rl.main([*argv, "--report-only"])


def test_every_learner_of_a_setting_trains_the_same_whole_rollouts():
    """Equal footing: one budget per setting, a whole number of rollouts of every learner
    (so no last rollout overshoots), at least the setting's budget."""
    from benchmarks import rl

    args = rl.parse_args(["--only", "b,d", "--seeds", "1"])
    jobs = rl.plan(args)
    for key in ("b", "d"):
        n_agents = protocol.SETTINGS[key].overrides.get("n_agents", 2)
        mine = [j for j in jobs if j.setting == key]
        assert {j.learner for j in mine} == set(protocol.LEARNERS)
        assert len({j.timesteps for j in mine}) == 1
        steps = mine[0].timesteps
        assert steps >= protocol.SETTINGS[key].timesteps
        for job in mine:
            assert steps % rl.rollout_size(job.hyperparameters, n_agents) == 0
        (residual,) = [j for j in mine if j.learner == "residual"]
        assert residual.residual == protocol.residual_settings(key)
    assert rl.budget(1000, [256, 384]) == 1536 and rl.budget(100, [256]) == 256


def test_masac_runs_on_the_settings_of_masac_only():
    """--masac-only restricts MASAC (and nothing else) to its settings; an unknown setting
    there fails naming the option."""
    from benchmarks import rl

    args = rl.parse_args(["--only", "a,b,d", "--learners", "none,ippo,masac", "--seeds", "1",
                          "--masac-only", "b,d"])  # fmt: skip
    planned = {(j.setting, j.learner) for j in rl.plan(args)}
    assert planned == {(k, name) for k in "abd" for name in ("none", "ippo")} | {
        ("b", "masac"), ("d", "masac")
    }
    assert rl.learners_of(args, "a") == ["none", "ippo"]
    # MASAC's minibatch is BenchMARL's off-policy one (128 frames of N agent-steps) and its
    # learning rate constant; IPPO's minibatch PPO's, with SB3's decay and advantage scaling
    from train.marl_settings import SAC_MINIBATCH

    by_learner = {(j.setting, j.learner): j.hyperparameters for j in rl.plan(args)}
    assert by_learner["d", "masac"]["batch_size"] == SAC_MINIBATCH * 4
    assert by_learner["b", "masac"]["batch_size"] == SAC_MINIBATCH * 2
    assert by_learner["b", "masac"]["lr_schedule"] == "constant"
    assert not by_learner["b", "masac"]["normalize_advantage"]
    assert by_learner["b", "ippo"]["batch_size"] == protocol.tuned_hyperparameters("b", "none")[
        "batch_size"
    ]
    assert by_learner["b", "ippo"]["lr_schedule"] == "linear"
    assert by_learner["b", "ippo"]["normalize_advantage"]
    every = rl.parse_args(["--only", "a,b", "--learners", "masac", "--seeds", "1"])
    assert {j.setting for j in rl.plan(every)} == {"a", "b"}
    with pytest.raises(SystemExit):
        rl.parse_args(["--masac-only", "z"])


def test_reuse_takes_only_a_run_of_heads_env_and_training_code():
    """--reuse takes a stored run trained as the job asks on an env with HEAD's fingerprint
    by HEAD's training code; another budget, hyperparameter, setting definition, env
    fingerprint or training-code hash is trained again."""
    from dataclasses import asdict, replace

    from benchmarks import rl, rl_store
    from train import provenance
    from train.ppo import env_overrides

    job = rl.Job(
        setting="b", learner="integral", seed=1, timesteps=1000, run_dir="runs/x",
        hyperparameters={"learning_rate": 1e-3, "net_width": 128}, residual=None,
        eval_freq=100, eval_episodes=4, test_episodes=10, reuse=True,
    )  # fmt: skip
    setting = protocol.SETTINGS["b"]
    env_kw = env_overrides(setting.overrides, "integral")
    origin = {
        "env_fingerprint": provenance.env_fingerprint(setting.scenario, env_kw),
        "training_code": provenance.training_code_hash(),
        "versions": provenance.versions(),
    }
    run = {"scenario": setting.scenario, "overrides": dict(setting.overrides),
           "provenance": origin}  # fmt: skip
    stored = json.loads(json.dumps({"job": asdict(job), "run": run}))
    assert rl_store.reusable(stored, replace(job, test_episodes=50, reuse=False), setting)
    assert not rl_store.reusable(stored, replace(job, timesteps=2000), setting)
    other = replace(job, hyperparameters={"learning_rate": 3e-4, "net_width": 128})
    assert not rl_store.reusable(stored, other, setting)
    changed = replace(setting, overrides={**setting.overrides, "observe_attitude": True})
    assert not rl_store.reusable(stored, job, changed)
    stale = json.loads(json.dumps(stored))
    stale["run"]["provenance"]["env_fingerprint"] = "0" * 16
    assert not rl_store.reusable(stale, job, setting)
    stale = json.loads(json.dumps(stored))
    stale["run"]["provenance"]["training_code"] = "0" * 16
    assert not rl_store.reusable(stale, job, setting)
    stale = json.loads(json.dumps(stored))
    stale["run"]["provenance"]["versions"]["stable-baselines3"] = "0.0.1"
    assert not rl_store.reusable(stale, job, setting)
    assert not rl_store.reusable({"job": stored["job"]}, job, setting)  # no run.json


def test_fingerprints_see_behaviour_not_formatting(tmp_path, monkeypatch):
    """The env fingerprint changes with the env's behaviour and not otherwise; the code hash
    ignores docstrings and comments and sees a changed statement."""
    from train import provenance

    s = protocol.SETTINGS["b"]
    fp = provenance.env_fingerprint(s.scenario, s.overrides)
    assert provenance.env_fingerprint(s.scenario, dict(s.overrides)) == fp
    assert provenance.env_fingerprint(s.scenario, {**s.overrides, "w_action": 0.02}) != fp
    # Defaults no 60-step rollout reaches: the horizon and the cost cap (the termination lump).
    assert provenance.env_fingerprint(s.scenario, {**s.overrides, "max_steps": 401}) != fp
    capped = {**s.overrides, "max_step_cost": 12.0}
    assert provenance.env_fingerprint(s.scenario, capped) != fp
    code = tmp_path / "m.py"
    code.write_text('def f(x):\n    """Doc."""\n    return x + 1  # one\n')
    monkeypatch.setattr(provenance, "ROOT", tmp_path)
    first = provenance.training_code_hash(("m.py",))
    code.write_text('def f(x):\n    """Another doc."""\n\n    return x + 1  # two\n')
    assert provenance.training_code_hash(("m.py",)) == first
    code.write_text('def f(x):\n    """Doc."""\n    return x + 2\n')
    assert provenance.training_code_hash(("m.py",)) != first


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
        for learner in protocol.LEARNERS:
            assert isinstance(protocol.tuned_hyperparameters(key, learner), dict)


def test_paired_difference_ci_resamples_seeds_and_episodes():
    """The two-level bootstrap: its point is the mean; a difference that is the same for
    every seed and episode has a zero-width interval; episode spread alone (one seed) or
    seed spread alone widens it; it covers 0 for symmetric noise and excludes 0 for a clear
    shift; NaN is refused."""
    rng = np.random.default_rng(0)
    same = np.full((5, 100), 0.3)
    assert stats.paired_difference_ci(same, reps=500) == pytest.approx((0.3, 0.3, 0.3))
    noisy = rng.normal(0.0, 1.0, (5, 100))
    mean, low, high = stats.paired_difference_ci(noisy, reps=2000)
    assert low < mean < high and low < 0.0 < high
    assert 0.1 < high - low < 0.6  # about 4 x 1 / sqrt(500)
    seeds_only = np.repeat(np.array([[-1.0], [0.0], [1.0], [2.0], [3.0]]), 100, axis=1)
    _, low, high = stats.paired_difference_ci(seeds_only, reps=2000)
    assert high - low > 1.0  # the seed level alone spreads it
    shifted = noisy + 1.0
    assert stats.paired_difference_ci(shifted, reps=2000)[1] > 0.5
    # shared episode effects (the episodes are the same for every seed): the interval must
    # reflect the spread over episodes, 3.92 sd / sqrt(100) = 0.39 wide; resampling seeds
    # only gives about 0.02, episodes drawn anew per seed about 0.16
    episodes = rng.normal(0.0, 1.0, 100)
    shared = episodes[None] + 0.1 * rng.normal(0.0, 1.0, (5, 100))
    _, low, high = stats.paired_difference_ci(shared, reps=4000)
    assert 0.3 < high - low < 0.5, high - low
    one_seed = rng.normal(0.0, 1.0, (1, 100))  # the episode level alone
    _, low, high = stats.paired_difference_ci(one_seed, reps=4000)
    assert 0.3 < high - low < 0.5, high - low
    with pytest.raises(ValueError, match="finite"):
        stats.paired_difference_ci(np.array([[0.0, np.nan]]))


def test_rllib_comparison_budget_is_whole_updates_of_both_learners():
    """benchmarks.rllib_compare trains SB3 PPO and RLlib on the same agent-steps: a whole
    number of SB3 rollouts and of RLlib updates, the smallest such count at or above the
    asked budget."""
    import math

    from benchmarks import rl, rllib_compare
    from train.rllib_settings import RLlibSettings

    for key in ("b", "d"):
        n_agents = protocol.SETTINGS[key].overrides.get("n_agents", 2)
        sb3 = rl.rollout_size(protocol.tuned_hyperparameters(key, "none"), n_agents)
        rllib = RLlibSettings(**rllib_compare.LAYOUT).train_batch * n_agents
        step = math.lcm(sb3, rllib)
        got = rllib_compare.equal_budget(key, 400_000)
        assert got % sb3 == 0 and got % rllib == 0
        assert 400_000 <= got < 400_000 + step


def test_tune_merges_an_entry_and_keeps_the_rest(tmp_path):
    """train.tune writes each study's result as [setting][name] of the hyperparameter file,
    replacing that entry only."""
    from train.tune import merge_entry

    out = tmp_path / "hp.json"
    merge_entry(out, "b", "integral", {"params": {"learning_rate": 1e-3}})
    merge_entry(out, "b", "adaptive_law", {"params": {"gain": 0.1}})
    merge_entry(out, "a", "integral", {"same_as": ["b", "integral"]})
    merge_entry(out, "b", "integral", {"params": {"learning_rate": 5e-4}})
    assert json.loads(out.read_text()) == {
        "a": {"integral": {"same_as": ["b", "integral"]}},
        "b": {"adaptive_law": {"params": {"gain": 0.1}},
              "integral": {"params": {"learning_rate": 5e-4}}},
    }  # fmt: skip
    assert protocol.tuned_hyperparameters("a", "none", out) == {"learning_rate": 5e-4}


def test_invocation_records_over_several_sittings(tmp_path):
    """The table built over invocations: each run belongs to the latest invocation that
    trained it, invocations whose runs were all trained again drop out, the single-record
    file of earlier versions owns what it does not list as reused, and --adopt copies another
    invocation's runs with its record."""
    from benchmarks import rl_store

    path = tmp_path / "invocation.json"
    path.write_text(json.dumps({"wall_s": 600.0, "loads": [2.0], "reused": ["runs/a_none_s1"]}))
    names = {"a_none_s0", "a_none_s1", "a_mappo_s0"}
    marl = {"wall_s": 60.0, "loads": [1.0], "trained": ["a_mappo_s0"], "reused": []}
    rl_store.record_invocation(path, marl, names)
    wall, loads, reused, count = rl_store.invocation_figures(path, names)
    assert (wall, loads, reused, count) == (660.0, [2.0, 1.0], {"a_none_s1"}, 2)
    again = {"wall_s": 5.0, "loads": [], "trained": [], "reused": sorted(names)}
    rl_store.record_invocation(path, again, names)  # trained nothing: not recorded
    assert rl_store.invocation_figures(path, names) == (660.0, [2.0, 1.0], {"a_none_s1"}, 2)
    redo = {"wall_s": 70.0, "loads": [3.0], "trained": ["a_mappo_s0"], "reused": []}
    rl_store.record_invocation(path, redo, names)  # the first MAPPO record owns nothing now
    assert rl_store.invocation_figures(path, names)[:2] == (670.0, [2.0, 3.0])
    # --adopt: the runs of another --models folder, with their record
    source, models = tmp_path / "marl", tmp_path / "models"
    (source / "b_ippo_s0").mkdir(parents=True)
    (source / "b_ippo_s0" / "result.json").write_text("{}")
    flat = {"loads": [], "reused": []}  # the single-record file of earlier versions
    (source / rl_store.INVOCATION).write_text(json.dumps({"wall_s": 9.0, **flat}))
    (models / "b_none_s0").mkdir(parents=True)
    (models / "b_none_s0" / "result.json").write_text("{}")
    (models / rl_store.INVOCATION).write_text(json.dumps({"wall_s": 100.0, **flat}))
    assert rl_store.adopt(source, models) == ["b_ippo_s0"]
    both = {"b_none_s0", "b_ippo_s0"}
    # both single-record files: each keeps its own folder's runs
    assert rl_store.invocation_figures(models / rl_store.INVOCATION, both) == (109.0, [], set(), 2)
    records = json.loads((models / rl_store.INVOCATION).read_text())["invocations"]
    assert [r["trained"] for r in records] == [["b_none_s0"], ["b_ippo_s0"]]
    with pytest.raises(ValueError, match="no run folder"):
        rl_store.adopt(tmp_path / "empty", models)


def test_benchmarl_learners_take_their_own_seed_count_and_ppos_rollout():
    from benchmarks import rl

    args = rl.parse_args(["--only", "d", "--learners", "none,mappo", "--marl-seeds", "3"])
    jobs = rl.plan(args)
    seeds = {k: sorted(j.seed for j in jobs if j.learner == k) for k in ("none", "mappo")}
    assert seeds == {"none": [0, 1, 2, 3, 4], "mappo": [0, 1, 2]}
    assert len({j.timesteps for j in jobs}) == 1  # one budget, a whole number of rollouts
    mappo = next(j for j in jobs if j.learner == "mappo").hyperparameters
    ppo = next(j for j in jobs if j.learner == "none").hyperparameters
    assert rl.rollout_size(mappo, 4, "mappo") == rl.rollout_size(ppo, 4, "none")
    with pytest.raises(SystemExit):
        rl.parse_args(["--marl-seeds", "9"])
