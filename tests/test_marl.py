"""train.marl: BenchMARL's learners with the project's validation curve, model selection and
restore, the reward scale of the calt task, and the RL benchmark's pipeline with them.

Runs in the venv with the `benchmarl` extra (make test-benchmarl); skipped elsewhere.
"""

from __future__ import annotations

import csv
import json
import os
import subprocess
import sys
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
import torch

pytest.importorskip("benchmarl")

import calt_env  # noqa: E402
from calt_env.benchmarl import CaltTask  # noqa: E402
from train import marl  # noqa: E402
from train.curve import evaluate_policy  # noqa: E402
from train.protocol import SETTINGS, VALIDATION_SEED  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
TINY = marl.MarlSettings(n_envs=2, n_steps=32, batch_size=64, n_epochs=2, learning_rate=3e-3)


@pytest.fixture(scope="module")
def mappo_run(tmp_path_factory):
    """A tiny MAPPO run on (d) (N = 4): 3 rollouts of 2 x 32 frames, 4 evaluations."""
    out = tmp_path_factory.mktemp("mappo")
    run = marl.train("d", "mappo", 3 * 2 * 32 * 4, 0, out, TINY, eval_freq=256, eval_episodes=2)
    return out, run


def _curve(out: Path) -> list[dict]:
    with (out / "eval.csv").open() as f:
        return list(csv.DictReader(f))


def test_the_run_folder_and_the_best_model_on_the_validation_curve(mappo_run):
    out, run = mappo_run
    assert json.loads((out / "run.json").read_text()) == run
    assert run["timesteps"] == 768 and run["learner"] == "mappo"
    rows = _curve(out)
    assert [int(r["timesteps"]) for r in rows] == [0, 256, 512, 768]
    returns = [float(r["return"]) for r in rows]
    best = returns.index(max(returns))
    assert run["selected"] == {"rule": "best", "timesteps": int(rows[best]["timesteps"]),
                               "validation_return": pytest.approx(returns[best])}  # fmt: skip
    assert (out / "policy.pt").is_file() and (out / "last_policy.pt").is_file()
    assert not (out / "best").exists()
    # the kept actor scores its curve row again: the weights saved are those evaluated
    policy = marl.load_policy(out)
    again = evaluate_policy(policy, "ring", SETTINGS["d"].overrides, 2, VALIDATION_SEED)
    assert again["return"] == pytest.approx(returns[best], abs=1e-6)


def test_a_restored_policy_acts_the_same_in_a_new_process(mappo_run):
    out, _ = mappo_run
    policy = marl.load_policy(out)
    env = calt_env.parallel_env("ring", **SETTINGS["d"].overrides)
    (obs_dim,) = env.observation_space(env.possible_agents[0]).shape
    obs = np.random.default_rng(3).normal(size=(5, 4, obs_dim)).astype(np.float32)
    mine = policy.act(obs)
    assert mine.shape == (5, 4, 3) and np.all(np.abs(mine) <= 1.0)
    np.save(out / "obs.npy", obs)
    script = (
        "import sys, numpy as np\n"
        "from train.marl import load_policy\n"
        "p = load_policy(sys.argv[1])\n"
        "np.save(sys.argv[2], p.act(np.load(sys.argv[3])))\n"
    )
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    subprocess.run(
        [sys.executable, "-W", "ignore", "-c", script, str(out), str(out / "act.npy"),
         str(out / "obs.npy")], check=True, cwd=ROOT, env=env, timeout=300,
    )  # fmt: skip
    np.testing.assert_array_equal(np.load(out / "act.npy"), mine)


def test_the_last_policy_keeps_its_observation_statistics(mappo_run):
    """Experiment.run closes its collector (deleting its env): the statistics are read from
    the transform train() held, so last_policy.pt has them, the final ones."""
    out, run = mappo_run
    last = torch.load(out / "last_policy.pt", weights_only=False)["normalization"]
    kept = torch.load(out / "policy.pt", weights_only=False)["normalization"]
    env = calt_env.parallel_env("ring", **SETTINGS["d"].overrides)
    assert last is not None and kept is not None
    assert last["mean"].shape == env.observation_space("am_0").shape
    assert np.all(last["var"] > 0.0)
    assert np.any(last["mean"] != 0.0)  # moved from the transform's initial statistics
    if run["selected"]["timesteps"] < run["timesteps"]:  # an earlier model kept
        assert not np.array_equal(last["mean"], kept["mean"])  # its statistics are older
    else:  # the last model kept: the same statistics
        np.testing.assert_array_equal(last["mean"], kept["mean"])
        np.testing.assert_array_equal(last["var"], kept["var"])


class _FakeExperiment:
    """What SB3Knobs reads of a BenchMARL Experiment: total_frames, optimizers, losses."""

    def __init__(self) -> None:
        self.total_frames = 0
        weights = torch.nn.Parameter(torch.zeros(3))
        self.optimizers = {"agents": {"loss_objective": torch.optim.Adam([weights], lr=1.0)}}
        self.losses = {"agents": SimpleNamespace(normalize_advantage=False)}


def test_the_sb3_knobs_decay_the_learning_rate_and_normalize_advantages():
    from train.marl_settings import SB3Knobs

    hp = marl.MarlSettings(learning_rate=2e-3, lr_schedule="linear", normalize_advantage=True)
    knobs, experiment = SB3Knobs(hp, total_frames=400), _FakeExperiment()
    knobs.experiment = experiment
    knobs.on_setup()
    assert experiment.losses["agents"].normalize_advantage is True
    rates = []
    for frames in (100, 200, 300, 400, 500):  # SB3: progress after each rollout, never < 0
        experiment.total_frames = frames
        knobs.on_batch_collected(None)
        rates.append(experiment.optimizers["agents"]["loss_objective"].param_groups[0]["lr"])
    assert rates == pytest.approx([1.5e-3, 1e-3, 5e-4, 0.0, 0.0])
    constant = SB3Knobs(marl.MarlSettings(learning_rate=2e-3), total_frames=400)
    constant.experiment = experiment = _FakeExperiment()
    constant.on_setup()
    experiment.total_frames = 200
    constant.on_batch_collected(None)
    assert experiment.optimizers["agents"]["loss_objective"].param_groups[0]["lr"] == 1.0
    assert experiment.losses["agents"].normalize_advantage is False
    with pytest.raises(ValueError, match="lr_schedule"):
        marl.MarlSettings(lr_schedule="cosine")
    with pytest.raises(ValueError, match="normalize_advantage"):
        marl.MarlSettings(normalize_advantage=1)


def test_an_ippo_run_with_the_sb3_knobs(tmp_path, monkeypatch):
    """In a real BenchMARL run, every optimizer step of the first rollout's updates runs at
    half the rate (progress 1/2 of 2 rollouts) and the last rollout's at 0, and the PPO
    loss standardizes advantages while it trains."""
    from torchrl.objectives import ClipPPOLoss

    hp = marl.MarlSettings(**{**TINY.__dict__, "lr_schedule": "linear",
                              "normalize_advantage": True})  # fmt: skip
    steps, flags = [], []
    adam_step, loss_forward = torch.optim.Adam.step, ClipPPOLoss.forward

    def step(self, *args, **kwargs):
        steps.append(self.param_groups[0]["lr"])
        return adam_step(self, *args, **kwargs)

    def forward(self, *args, **kwargs):
        flags.append(self.normalize_advantage)
        return loss_forward(self, *args, **kwargs)

    monkeypatch.setattr(torch.optim.Adam, "step", step)
    monkeypatch.setattr(ClipPPOLoss, "forward", forward)
    run = marl.train("b", "ippo", 2 * 2 * 32 * 2, 0, tmp_path, hp, eval_freq=10**6,
                     eval_episodes=2)  # fmt: skip
    monkeypatch.undo()
    assert run["hyperparameters"]["lr_schedule"] == "linear"
    assert run["hyperparameters"]["normalize_advantage"] is True
    half = len(steps) // 2
    assert len(steps) > 0 and len(steps) % 2 == 0
    assert steps[:half] == pytest.approx([hp.learning_rate / 2] * half)
    assert steps[half:] == [0.0] * half
    assert flags and all(flags)
    env = calt_env.parallel_env(SETTINGS["b"].scenario, **SETTINGS["b"].overrides)
    obs = np.zeros((1, 2, *env.observation_space("am_0").shape), np.float32)
    assert marl.load_policy(tmp_path).act(obs).shape == (1, 2, 3)


def test_the_settings_and_the_budget_are_checked(tmp_path):
    with pytest.raises(ValueError, match="n_envs"):
        marl.MarlSettings(n_envs=0)
    with pytest.raises(ValueError, match="reward_scale"):
        marl.MarlSettings(reward_scale=float("nan"))
    assert marl.MarlSettings.from_ppo({"learning_rate": 1e-4, "lr_schedule": "linear"}) == (
        marl.MarlSettings(learning_rate=1e-4)
    )
    with pytest.raises(ValueError, match="whole number of rollouts"):
        marl.train("d", "mappo", 1000, 0, tmp_path, TINY)
    with pytest.raises(ValueError, match="algorithm"):
        marl.train("d", "qmix", 256, 0, tmp_path, TINY)


def test_the_reward_scale_scales_what_the_learner_sees():
    config = CaltTask.SETTING_B.get_from_yaml().config
    plain = CaltTask.SETTING_B.get_task(dict(config, max_steps=5))
    scaled = CaltTask.SETTING_B.get_task(dict(config, max_steps=5, reward_scale=0.1))
    rewards = []
    for task in (plain, scaled):
        env = task.get_env_fun(num_envs=2, continuous_actions=True, seed=7, device="cpu")()
        from torchrl.envs import TransformedEnv

        env = TransformedEnv(env)
        for transform in task.get_env_transforms(env):
            env.append_transform(transform)

        def hold(td):  # a fixed action: the two rollouts differ by the scale only
            return td.set(("agents", "action"), torch.full((2, 2, 3), 0.3))

        out = env.rollout(3, policy=hold, break_when_any_done=False)
        rewards.append(out.get(("next", "agents", "reward")).numpy())
    assert np.all(rewards[0] < 0)
    np.testing.assert_allclose(rewards[1], 0.1 * rewards[0], rtol=1e-6)
    bad = CaltTask.SETTING_B.get_task(dict(config, reward_scale=-1.0))
    with pytest.raises(ValueError, match="reward_scale"):
        bad.get_env_transforms(None)


def test_the_benchmark_pipeline_with_benchmarl_learners(tmp_path):
    """benchmarks.rl --quick with MAPPO and IPPO beside an SB3 learner: trained on the
    same whole rollouts, scored on the same test episodes, reported in one section, and
    taken again with --reuse."""
    from benchmarks import rl

    doc = tmp_path / "doc.md"
    doc.write_text("# title\n")
    argv = [
        "--quick", "--only", "d", "--learners", "none,mappo,ippo", "--seeds", "1",
        "--workers", "1", "--runs", str(tmp_path / "runs"), "--models",
        str(tmp_path / "models"), "--doc", str(doc),
    ]  # fmt: skip
    rl.main(argv)
    text = doc.read_text()
    for label in ("BenchMARL MAPPO", "BenchMARL IPPO", "PPO, memoryless",
                  "where BenchMARL has the knob", "MAPPO against SB3 PPO (memoryless",
                  "collection"):  # fmt: skip
        assert label in text, label
    results = {p.parent.name: json.loads(p.read_text())
               for p in (tmp_path / "models").glob("*/result.json")}  # fmt: skip
    assert set(results) == {"d_none_s0", "d_mappo_s0", "d_ippo_s0"}
    assert len({r["run"]["timesteps"] for r in results.values()}) == 1
    assert (tmp_path / "models" / "d_mappo_s0" / "policy.pt").is_file()
    before = (tmp_path / "runs" / "d_mappo_s0" / "policy.pt").stat().st_mtime_ns
    rl.main([*argv, "--reuse"])
    assert (tmp_path / "runs" / "d_mappo_s0" / "policy.pt").stat().st_mtime_ns == before
    assert doc.read_text() == text  # scored again, the same section
