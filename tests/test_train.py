"""train.ppo and train.evaluate: smoke runs (memoryless, integral, recurrent), the run folder,
seed reproducibility of trained policies, and parse_overrides."""

from __future__ import annotations

import csv
import json
import math
import time
from pathlib import Path

import numpy as np
import pytest
import torch

import calt_env
from train.evaluate import evaluate_run
from train.policies import ModelPolicy
from train.ppo import load, parse_overrides, train

SMOKE = dict(timesteps=4096, n_envs=4, eval_freq=1024, eval_episodes=4, progress_bar=False)
FILES = ("model.zip", "vecnormalize.pkl", "run.json", "eval.csv")
ROWS = ("AdaptiveController", "KnownMassController", "zero")
# metrics that are finite for every policy on every episode (settling times are NaN while
# a policy never settles; mass metrics are NaN for a policy without mass estimates)
FINITE = (
    "payload_velocity_rmse",
    "agent_velocity_rmse",
    "squeeze_force_rmse",
    "weight_error",
    "success",
    "settled_fraction",
    "return",
)


def _eval_rows(run_dir: Path) -> list[dict[str, str]]:
    with (run_dir / "eval.csv").open(newline="") as f:
        return list(csv.DictReader(f))


def _check_results(results: dict, label: str, episodes: int) -> None:
    assert list(results) == [label, *ROWS]
    for name, summary in results.items():
        for key in FINITE:
            assert math.isfinite(summary[key]), (name, key, summary[key])
        assert 0.0 <= summary["success"] <= 1.0
        assert summary["return"] <= 0.0
        assert all(isinstance(v, float) for v in summary.values()), name
    assert episodes >= 1


@pytest.fixture(scope="module")
def seed_runs(tmp_path_factory):
    """Three runs of the smoke budget: seed 0 twice (to different folders) and seed 1."""
    torch.set_num_threads(1)
    out = {}
    for name, seed in (("a", 0), ("b", 0), ("c", 1)):
        folder = tmp_path_factory.mktemp(f"run_{name}")
        start = time.perf_counter()
        run = train("paper-5.1", seed=seed, out=folder, **SMOKE)
        out[name] = (folder, run, time.perf_counter() - start)
    return out


def test_smoke_train_and_evaluate(seed_runs):
    folder, run, _ = seed_runs["a"]
    results, loaded_run = evaluate_run(folder, episodes=4)
    for name in FILES:
        assert (folder / name).is_file(), name
    assert json.loads((folder / "run.json").read_text()) == run == loaded_run
    assert run["scenario"] == "paper-5.1" and run["memory"] == "none" and run["seed"] == 0
    assert run["timesteps"] >= SMOKE["timesteps"]
    _check_results(results, "PPO (none)", 4)
    rows = _eval_rows(folder)
    steps = [int(r["timesteps"]) for r in rows]
    assert steps == sorted(set(steps))  # one row per evaluation, in order
    assert steps[-1] == run["timesteps"]
    assert set(range(SMOKE["eval_freq"], SMOKE["timesteps"] + 1, SMOKE["eval_freq"])) <= set(steps)
    for r in rows:
        assert math.isfinite(float(r["payload_velocity_rmse"]))
        assert math.isfinite(float(r["return"]))


def test_the_run_records_where_its_time_went(seed_runs):
    """train/phase_timer.py: collection, updates and evaluations each took time, and together
    no more than the run's wall time (which also holds saving the kept model)."""
    _, run, _ = seed_runs["a"]
    timers = run["timers"]
    assert set(timers) == {"collection_s", "training_s", "evaluation_s"}
    assert all(seconds > 0.0 for seconds in timers.values()), timers
    assert sum(timers.values()) <= run["wall_clock_s"] + 0.05
    # 4 rollouts of 4 envs x 2 agents x 256 steps, each updated over 10 epochs: the updates
    # are not free, and an evaluation of 4 episodes each 1,024 agent-steps is not either
    assert timers["training_s"] > 0.05 and timers["evaluation_s"] > 0.05


def test_train_integral_memory(tmp_path):
    torch.set_num_threads(1)
    run = train(
        "paper-5.1",
        timesteps=1024,
        n_envs=2,
        seed=0,
        out=tmp_path,
        memory="integral",
        eval_freq=10_000,
        eval_episodes=2,
        progress_bar=False,
    )
    assert run["memory"] == "integral"
    model, normalizer, _ = load(tmp_path)
    assert model.observation_space.shape == (14,)
    assert normalizer.observation_space.shape == (14,)
    assert normalizer.obs_rms.mean.shape == (14,)
    results, _ = evaluate_run(tmp_path, episodes=2)
    _check_results(results, "PPO (integral)", 2)
    for name in FILES:
        assert (tmp_path / name).is_file(), name


def test_train_recurrent_memory(tmp_path):
    torch.set_num_threads(1)
    run = train(
        "paper-5.1",
        timesteps=256,
        n_envs=1,
        seed=0,
        out=tmp_path,
        memory="recurrent",
        n_steps=32,
        eval_freq=10_000,
        eval_episodes=2,
        progress_bar=False,
    )
    assert run["memory"] == "recurrent"
    model, _, _ = load(tmp_path)
    assert type(model).__name__ == "RecurrentPPO"
    assert model.observation_space.shape == (11,)
    results, _ = evaluate_run(tmp_path, episodes=2)
    _check_results(results, "PPO (recurrent)", 2)
    for name in FILES:
        assert (tmp_path / name).is_file(), name


def _observations() -> np.ndarray:
    """A batch of real per-agent observations (randomized episodes, random actions)."""
    venv = calt_env.make_vec_env("randomized", n_envs=4, seed=0)
    obs = [venv.reset()]
    rng = np.random.default_rng(0)
    for _ in range(10):
        obs.append(venv.step(rng.uniform(-1, 1, (venv.num_envs, 3)).astype(np.float32))[0])
    return np.concatenate(obs)


def _predict(run_dir: Path, obs: np.ndarray) -> np.ndarray:
    model, normalizer, _ = load(run_dir)
    action, _ = model.predict(normalizer.normalize_obs(obs), deterministic=True)
    policy = ModelPolicy(model, normalizer)
    policy.reset(calt_env.make_vec_env().task_spec, n_envs=obs.shape[0] // 2)
    np.testing.assert_array_equal(
        policy.act(obs.reshape(-1, 2, obs.shape[-1])).reshape(-1, 3), action
    )
    return action


def test_same_seed_same_actions_different_seed_different(seed_runs):
    obs = _observations()
    a, b, c = (_predict(seed_runs[k][0], obs) for k in ("a", "b", "c"))
    assert a.shape == (obs.shape[0], 3)
    assert np.array_equal(a, b)
    assert not np.array_equal(a, c)
    stats = [load(seed_runs[k][0])[1].obs_rms for k in ("a", "b", "c")]
    np.testing.assert_array_equal(stats[0].mean, stats[1].mean)
    assert not np.array_equal(stats[0].mean, stats[2].mean)
    assert (
        _eval_rows(seed_runs["a"][0])[-1]["return"] == _eval_rows(seed_runs["b"][0])[-1]["return"]
    )


# --- parse_overrides -------------------------------------------------------------------------
def test_parse_overrides_values():
    out = parse_overrides(
        ["payload_mass=(0.2, 2.0)", "contact_model=stiffening", "n_agents=3", "force_noise=0.05"]
    )
    assert out == {
        "payload_mass": (0.2, 2.0),
        "contact_model": "stiffening",
        "n_agents": 3,
        "force_noise": 0.05,
    }
    assert type(out["n_agents"]) is int and type(out["payload_mass"]) is tuple
    assert parse_overrides([]) == {}
    # the parsed values are accepted by the config
    cfg = calt_env.scenarios.make("ring", **out)
    assert cfg.payload_mass == (0.2, 2.0) and cfg.contact_model == "stiffening"
    # a later repetition wins, as argparse's append order implies
    assert parse_overrides(["max_steps=10", "max_steps=20"]) == {"max_steps": 20}


@pytest.mark.parametrize("item", ["payload_mass", "=0.5", "", "payload_mass:0.5"])
def test_parse_overrides_bad_input(item):
    with pytest.raises(ValueError):
        parse_overrides([item])


@pytest.mark.parametrize("memory", ["none", "recurrent"])
def test_learning_rate_never_negative_on_an_overshooting_budget(tmp_path, memory):
    """A budget that is not a multiple of the rollout (here 4 envs x 2 agents x 32 steps =
    256 agent-steps; 1,000 asked, 1,024 trained) ends with SB3's progress below 0: the last
    update's learning rate must be clamped at 0, not negative (Adam would climb the loss)."""
    from train.ppo import PPOSettings

    torch.set_num_threads(1)
    hp = PPOSettings(n_envs=4, n_steps=32, batch_size=128, n_epochs=1, lr_schedule="linear")
    train(
        "paper-5.1", 1_000, 0, tmp_path, memory, hp=hp, eval_freq=10**6, eval_episodes=1,
        progress_bar=False,
    )  # fmt: skip
    model, _, run = load(tmp_path)
    assert run["timesteps"] == 1_024  # the overshoot this test is about
    lrs = [group["lr"] for group in model.policy.optimizer.param_groups]
    assert all(lr == 0.0 for lr in lrs), lrs  # 3e-4 * (1 - 1024 / 1000) < 0 before the fix


def test_linear_decay_clamps_progress():
    from train.ppo import LinearDecay

    schedule = LinearDecay(3e-4)
    assert schedule(1.0) == pytest.approx(3e-4)
    assert schedule(0.5) == pytest.approx(1.5e-4)
    assert schedule(-0.038) == 0.0
    assert schedule(1.2) == pytest.approx(3e-4)


def test_select_best_keeps_the_best_validated_model_and_its_statistics(tmp_path):
    """select="best": model.zip is the evaluated model with the best validation return (the
    earliest on a tie), saved with the statistics it was evaluated with, so scoring it again
    on the validation episodes gives that curve row's return; the final model stays beside it
    (last_model.zip), and scoring it gives the curve's last row."""
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import VecNormalize

    import calt_env
    from train.curve import evaluate_model
    from train.ppo import PPOSettings
    from train.protocol import VALIDATION_SEED

    torch.set_num_threads(1)
    hp = PPOSettings(n_envs=4, n_steps=32, batch_size=128, n_epochs=2, learning_rate=3e-3)
    run = train(
        "paper-5.1", 2_048, 0, tmp_path, hp=hp, eval_freq=512, eval_episodes=3,
        progress_bar=False, select="best",
    )  # fmt: skip
    rows = _eval_rows(tmp_path)
    returns = [float(r["return"]) for r in rows]
    best = returns.index(max(returns))
    chosen = run["selected"]
    assert chosen["rule"] == "best"
    assert chosen["timesteps"] == int(rows[best]["timesteps"])
    assert chosen["validation_return"] == pytest.approx(returns[best], abs=1e-12)
    assert not (tmp_path / "best").exists()
    model, normalizer, _ = load(tmp_path)
    again = evaluate_model(model, normalizer, "paper-5.1", {}, 3, VALIDATION_SEED)
    assert again["return"] == pytest.approx(returns[best], abs=1e-9)
    last = PPO.load(tmp_path / "last_model.zip", device="cpu")
    stats = VecNormalize.load(
        str(tmp_path / "last_vecnormalize.pkl"), calt_env.make_vec_env("paper-5.1", n_envs=1)
    )
    stats.training, stats.norm_reward = False, False
    final = evaluate_model(last, stats, "paper-5.1", {}, 3, VALIDATION_SEED)
    assert final["return"] == pytest.approx(returns[-1], abs=1e-9)


def test_select_last_is_the_default_and_rejects_unknown_rules(tmp_path):
    torch.set_num_threads(1)
    with pytest.raises(ValueError, match="select"):
        train("paper-5.1", 256, 0, tmp_path, select="first", progress_bar=False)
    run = train(
        "paper-5.1", 256, 0, tmp_path, n_envs=2, n_steps=64, eval_freq=10**6,
        eval_episodes=1, progress_bar=False,
    )  # fmt: skip
    assert run["selected"] == {"rule": "last", "timesteps": run["timesteps"]}
    assert not (tmp_path / "last_model.zip").exists()
