"""train.rllib: RLlib PPO (IPPO, MAPPO) on a local Ray, kept small (Ray start-up is slow).

Runs in the venv with the `rllib` extra (make test-rllib); skipped where Ray is absent.
"""

from __future__ import annotations

import csv
import json
import os
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("ray.rllib")
torch = pytest.importorskip("torch")

import calt_env  # noqa: E402
from train import rllib  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
TINY = dict(train_batch=200, minibatch=100, epochs=1, verbose=True)
PROBE = np.random.default_rng(3).normal(size=(4, 2, 11))  # (B, N, obs_dim) of paper-5.1


@pytest.fixture(scope="module")
def ray_local():
    import ray

    env_vars = {"NUMBA_NUM_THREADS": "1", "OMP_NUM_THREADS": "1"}
    ray.init(address="local", num_cpus=2, include_dashboard=False, log_to_driver=False,
             runtime_env={"env_vars": env_vars})  # fmt: skip
    yield
    ray.shutdown()


@pytest.fixture(scope="module")
def runs(ray_local, tmp_path_factory):
    """One iteration of each algorithm with 0 and with 1 env runner; the MAPPO run with an
    env runner also records its actions on PROBE before the algorithm stops."""
    out, probe = {}, {}

    def record(algorithm):
        policy = rllib.policy_from_algorithm(algorithm)
        policy.reset(calt_env.parallel_env("paper-5.1").task_spec, n_envs=len(PROBE))
        probe["actions"] = policy.act(PROBE)

    for algo in rllib.ALGOS:
        for runners in (0, 1):
            run_dir = tmp_path_factory.mktemp(f"{algo}-{runners}")
            callback = record if (algo, runners) == ("mappo", 1) else None
            start = time.perf_counter()
            run = rllib.train_rllib(
                algo, "paper-5.1", run_dir, seed=0, iterations=1, env_runners=runners,
                callback=callback, **TINY,
            )  # fmt: skip
            run["test_wall_s"] = time.perf_counter() - start
            out[algo, runners] = run
    out["probe"] = probe["actions"]
    return out


@pytest.mark.parametrize("algo", rllib.ALGOS)
@pytest.mark.parametrize("runners", [0, 1])
def test_one_iteration_writes_the_run_folder(runs, algo, runners, capsys):
    run = runs[algo, runners]
    run_dir = Path(run["run_dir"])
    assert run["iterations"] == 1 and run["env_runners"] == runners
    assert run["env_steps"] >= TINY["train_batch"]
    assert run["timesteps"] == 2 * run["env_steps"]  # paper-5.1 has N = 2 agents
    rows = list(csv.DictReader((run_dir / "metrics.csv").open()))
    assert len(rows) == 1 and int(rows[0]["agent_steps"]) == run["timesteps"]
    assert np.isfinite(float(rows[0]["agent_steps_per_s"]))
    assert (Path(run["checkpoint"]) / "rllib_checkpoint.json").exists()
    assert list((run_dir / "tb").glob("events.out.tfevents.*"))
    assert json.loads((run_dir / "run.json").read_text())["algo"] == algo


def test_mappo_critic_sees_the_global_state(runs):
    """The critic's input is [local observation, env.state()]; the actor reads only the
    local part. Fails if the critic gets only the local observation."""
    from ray.rllib.core.columns import Columns

    env = calt_env.parallel_env("paper-5.1")
    local_dim, state_dim = env.task_spec.obs_dim, env.state_space.shape[0]
    module = rllib.load_rllib_policy(runs["mappo", 0]["run_dir"]).module
    assert module.observation_space.shape == (local_dim + state_dim,)
    assert module.vf[0].in_features == local_dim + state_dim

    # The env wrapper appends the real env.state() to each agent's observation.
    wrapped = rllib.make_multi_agent_env({"scenario": "paper-5.1", "critic": "state"})
    obs, _ = wrapped.reset(seed=5)
    env.reset(seed=5)
    for row in obs.values():
        np.testing.assert_array_equal(row[local_dim:], env.state())
    actions = {a: np.full(3, 0.3, np.float32) for a in env.possible_agents}
    obs, *_ = wrapped.step(actions)
    env.step(actions)
    np.testing.assert_array_equal(obs["am_0"][local_dim:], env.state())

    # Changing only the state part changes the value and leaves the action alone.
    x = torch.from_numpy(np.random.default_rng(0).normal(size=(8, local_dim + state_dim)))
    y = x.clone().float()
    y[:, local_dim:] += 1.0
    x = x.float()
    with torch.no_grad():
        vx, vy = module.compute_values({Columns.OBS: x}), module.compute_values({Columns.OBS: y})
        ax = module.forward_inference({Columns.OBS: x})[Columns.ACTION_DIST_INPUTS]
        ay = module.forward_inference({Columns.OBS: y})[Columns.ACTION_DIST_INPUTS]
    assert (vx - vy).abs().min() > 1e-6
    torch.testing.assert_close(ax, ay, rtol=0, atol=0)

    ippo = rllib.load_rllib_policy(runs["ippo", 0]["run_dir"]).module
    assert ippo.observation_space.shape == (local_dim,)


def test_restored_checkpoint_acts_as_before_in_a_new_process(runs):
    code = (
        "import sys, numpy as np, calt_env\n"
        "from train.rllib import load_rllib_policy\n"
        "p = load_rllib_policy(sys.argv[1])\n"
        "p.reset(calt_env.parallel_env('paper-5.1').task_spec, n_envs=4)\n"
        "probe = np.random.default_rng(3).normal(size=(4, 2, 11))\n"
        "np.save(sys.argv[2], p.act(probe))\n"
    )
    out = Path(runs["mappo", 1]["run_dir"]) / "restored.npy"
    subprocess.run(
        [sys.executable, "-c", code, runs["mappo", 1]["run_dir"], str(out)],
        cwd=ROOT, check=True, timeout=120,
    )  # fmt: skip
    restored = np.load(out)
    assert restored.shape == (4, 2, 3) and np.abs(restored).max() > 0
    np.testing.assert_array_equal(restored, runs["probe"])


def test_restored_policy_runs_in_the_evaluation_harness(runs, monkeypatch):
    from calt_env.evaluation import metrics, rollout, summarize

    run_dir = Path(runs["ippo", 1]["run_dir"])
    monkeypatch.chdir(run_dir.parent)  # a relative run folder, as train.benchmark passes
    policy = rllib.load_rllib_policy(run_dir.name)
    assert policy.run["algo"] == "ippo" and policy.env_overrides == {}
    summary = summarize(metrics(rollout(policy, "paper-5.1", seed=10_000, n_envs=3)))
    assert np.isfinite(summary["payload_velocity_rmse"])
    with pytest.raises(ValueError, match="trained on N = 2"):
        rollout(policy, "ring", seed=0, n_envs=1, n_agents=4)


def test_train_evaluate_scores_an_rllib_run_beside_the_baselines(runs):
    from train.evaluate import evaluate_run

    results, run = evaluate_run(Path(runs["mappo", 0]["run_dir"]), episodes=2)
    assert list(results)[0] == "RLlib MAPPO" and "AdaptiveController" in results
    assert np.isfinite(results["RLlib MAPPO"]["payload_velocity_rmse"])


def test_unreachable_address_fails_fast_with_a_clear_message(tmp_path):
    with socket.socket() as s:  # a loopback port with nobody listening
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    start = time.perf_counter()
    proc = subprocess.run(
        [sys.executable, "-m", "train.rllib", "--address", f"127.0.0.1:{port}",
         "--iterations", "1", "--out", str(tmp_path / "run")],
        cwd=ROOT, capture_output=True, text=True, timeout=120,
        env={**os.environ, "PYTHONPATH": str(ROOT)},
    )  # fmt: skip
    elapsed = time.perf_counter() - start
    assert proc.returncode != 0
    assert f"no Ray cluster answers at 127.0.0.1:{port}" in proc.stderr
    assert "Traceback" not in proc.stderr
    assert elapsed < 30.0
    assert not (tmp_path / "run").exists()


def test_address_format_is_checked():
    with pytest.raises(ValueError, match="HOST:PORT"):
        rllib.check_address("nonsense")


@pytest.mark.timeout(900)
def test_benchmark_quick_pipeline_with_rllib_learners(tmp_path):
    """train.benchmark --quick with an RLlib learner: it trains on the RLlib settings only,
    writes a learning curve, is scored on the held-out episodes beside the SB3 learner and
    the baselines, keeps its checkpoint, and stays out of the all-settings aggregate (it did
    not run on every setting)."""
    from train import benchmark, protocol

    doc = tmp_path / "doc.md"
    doc.write_text("# title\n")
    benchmark.main(
        ["--quick", "--only", "a,b", "--learners", "none,ippo", "--seeds", "1", "--workers", "1",
         "--runs", str(tmp_path / "runs"), "--models", str(tmp_path / "models"),
         "--doc", str(doc)]
    )  # fmt: skip
    text = doc.read_text()
    section_a = text[text.index("### (a)") : text.index("### (b)")]
    section_b = text[text.index("### (b)") : text.index("### All settings")]
    aggregate = text[text.index("### All settings") :]
    label = protocol.RLLIB_LEARNERS["ippo"]
    assert label not in section_a
    assert f"| {label} | 1 |" in section_b  # its row, one run
    rows = [line for line in aggregate.splitlines() if line.startswith("| ")]
    assert any(line.startswith(f"| {protocol.LEARNERS['none']} |") for line in rows)
    assert not any(line.startswith(f"| {label} |") for line in rows)
    assert f"{label} ran on some settings only" in aggregate
    kept = sorted(p.name for p in (tmp_path / "models").iterdir())
    assert kept == ["a_none_s0", "b_ippo_s0", "b_none_s0"]
    run_dir = tmp_path / "models" / "b_ippo_s0"
    assert (run_dir / "checkpoint").is_dir()
    with (run_dir / "eval.csv").open() as f:
        curve = list(csv.DictReader(f))
    assert len(curve) >= 2 and all(np.isfinite(float(r["return"])) for r in curve)
    result = json.loads((run_dir / "result.json").read_text())
    assert result["run"]["algo"] == "ippo" and result["job"]["learner"] == "ippo"
    assert len(result["episodes"]["return"]) == benchmark.QUICK["episodes"]


@pytest.mark.parametrize("critic", ["local", "state"])
def test_batched_vector_env_matches_rllibs_loop_over_env_copies(critic):
    """TransportVectorMultiAgentEnv (one TransportBatch) and RLlib's SyncVectorMultiAgentEnv
    over copies of train.rllib's env give the same observations, rewards and ends, step by
    step through episode ends and RLlib's next-step autoreset (short episodes, random
    actions)."""
    from ray.rllib.env.vector.sync_vector_multi_agent_env import SyncVectorMultiAgentEnv

    from train.rllib_batched import TransportVectorMultiAgentEnv

    config = {"scenario": "ring", "overrides": {"n_agents": 3, "max_steps": 7},
              "critic": critic, "reward_scale": 0.5}  # fmt: skip
    B = 4
    batched = TransportVectorMultiAgentEnv(config, B)
    copies = SyncVectorMultiAgentEnv([lambda: rllib.make_multi_agent_env(config)] * B)
    assert batched.single_observation_space == copies.single_observation_space
    obs_b, _ = batched.reset(seed=5)
    obs_c, _ = copies.reset(seed=5)
    rng = np.random.default_rng(0)
    agents = batched.agents
    ends = 0
    for _ in range(20):
        for b in range(B):
            for a in agents:
                np.testing.assert_allclose(obs_b[b][a], obs_c[b][a], rtol=1e-6, atol=1e-6)
        actions = [{a: rng.uniform(-1, 1, 3).astype(np.float32) for a in agents} for _ in range(B)]
        obs_b, rew_b, term_b, trunc_b, _ = batched.step(actions)
        obs_c, rew_c, term_c, trunc_c, _ = copies.step(actions)
        for b in range(B):
            assert term_b[b] == term_c[b] and trunc_b[b] == trunc_c[b]
            for a in agents:
                assert rew_b[b][a] == pytest.approx(rew_c[b][a], rel=1e-6, abs=1e-9)
            ends += trunc_b[b]["__all__"] or term_b[b]["__all__"]
    assert ends >= B  # every environment went through at least one end and reset


def test_batched_env_runner_trains_one_iteration(ray_local, tmp_path):
    run = rllib.train_rllib("mappo", "paper-5.1", tmp_path, seed=0, iterations=1,
                            env_runners=0, envs_per_runner=4, batched=True, **TINY)  # fmt: skip
    assert run["batched"] is True and run["timesteps"] > 0
    policy = rllib.load_rllib_policy(tmp_path)
    policy.reset(calt_env.parallel_env("paper-5.1").task_spec, n_envs=len(PROBE))
    assert np.all(np.isfinite(policy.act(PROBE)))
