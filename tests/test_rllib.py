"""train.rllib: RLlib PPO (IPPO, MAPPO) on a local Ray, kept small (Ray start-up is slow);
its observation normalization (one for all agents, issue 27) and its RLlibSettings.

Runs in the venv with the `rllib` extra (make test-rllib); skipped where Ray is absent.
"""

from __future__ import annotations

import contextlib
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
from train.rllib_settings import RLlibSettings, resolve_settings  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
TINY = dict(train_batch=200, minibatch=100, epochs=1, verbose=True)
PROBE = np.random.default_rng(3).normal(size=(4, 2, 11))  # (B, N, obs_dim) of paper-5.1
PROBE[..., 9:11] = [[0.0, 2.0], [0.0, -2.0]]  # paper-5.1's squeeze setpoints, N
SQUEEZE_Y = calt_env.parallel_env("paper-5.1").task_spec.obs_layout["squeeze_setpoint"].start + 1


def paper_reset_obs() -> np.ndarray:
    """(1, 2, obs_dim) observations of paper-5.1 after a reset: the two agents' differ only
    in their squeeze setpoints, (0, +2) and (0, -2) N."""
    env = calt_env.parallel_env("paper-5.1")
    obs, _ = env.reset(seed=0)
    return np.stack([obs[a] for a in env.possible_agents])[None].astype(np.float64)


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
    env runner also records its actions and normalized observations on PROBE before the
    algorithm stops, and the IPPO run without one samples episodes with its env runner
    (their observations are the normalized ones the module trains on)."""
    out, probe = {}, {}

    def record(algorithm):
        policy = rllib.policy_from_algorithm(algorithm)
        policy.reset(calt_env.parallel_env("paper-5.1").task_spec, n_envs=len(PROBE))
        probe["actions"] = policy.act(PROBE)
        probe["normalized"] = policy.normalize(PROBE)

    def sample(algorithm):
        runner = algorithm.env_runner_group.local_env_runner
        episodes = runner.sample(num_timesteps=100, explore=False, force_reset=True)
        probe["sampled"] = {
            agent: np.concatenate([ep.agent_episodes[agent].get_observations() for ep in episodes])
            for agent in ("am_0", "am_1")
        }

    callbacks = {("mappo", 1): record, ("ippo", 0): sample}
    for algo in rllib.ALGOS:
        for runners in (0, 1):
            run_dir = tmp_path_factory.mktemp(f"{algo}-{runners}")
            callback = callbacks.get((algo, runners))
            start = time.perf_counter()
            run = rllib.train_rllib(
                algo, "paper-5.1", run_dir, seed=0, iterations=1, env_runners=runners,
                callback=callback, **TINY,
            )  # fmt: skip
            run["test_wall_s"] = time.perf_counter() - start
            out[algo, runners] = run
    out["probe"], out["normalized"] = probe["actions"], probe["normalized"]
    out["sampled"] = probe["sampled"]
    return out


@pytest.mark.parametrize("algo", rllib.ALGOS)
@pytest.mark.parametrize("runners", [0, 1])
def test_one_iteration_writes_the_run_folder(runs, algo, runners, capsys):
    run = runs[algo, runners]
    run_dir = Path(run["run_dir"])
    assert run["iterations"] == 1 and run["settings"]["env_runners"] == runners
    assert run["env_steps"] >= TINY["train_batch"]
    assert run["timesteps"] == 2 * run["env_steps"]  # paper-5.1 has N = 2 agents
    rows = list(csv.DictReader((run_dir / "metrics.csv").open()))
    assert len(rows) == 1 and int(rows[0]["agent_steps"]) == run["timesteps"]
    assert np.isfinite(float(rows[0]["agent_steps_per_s"]))
    assert (Path(run["checkpoint"]) / "rllib_checkpoint.json").exists()
    assert list((run_dir / "tb").glob("events.out.tfevents.*"))
    stored = json.loads((run_dir / "run.json").read_text())
    assert stored["algo"] == algo
    # Every setting is logged, the keyword ones as given, the rest at their defaults.
    settings = RLlibSettings(env_runners=runners, train_batch=200, minibatch=100, epochs=1)
    assert stored["settings"] == settings.as_dict()
    assert RLlibSettings.from_dict(stored["settings"]) == settings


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
    """The observation statistics survive the checkpoint: the policy restored in a new
    process normalizes PROBE and acts on it exactly as the live algorithm's policy did."""
    code = (
        "import sys, numpy as np, calt_env\n"
        "from train.rllib import load_rllib_policy\n"
        "p = load_rllib_policy(sys.argv[1])\n"
        "p.reset(calt_env.parallel_env('paper-5.1').task_spec, n_envs=4)\n"
        "probe = np.random.default_rng(3).normal(size=(4, 2, 11))\n"
        "probe[..., 9:11] = [[0.0, 2.0], [0.0, -2.0]]\n"
        "np.save(sys.argv[2], np.concatenate([p.act(probe), p.normalize(probe)], axis=-1))\n"
    )
    out = Path(runs["mappo", 1]["run_dir"]) / "restored.npy"
    subprocess.run(
        [sys.executable, "-c", code, runs["mappo", 1]["run_dir"], str(out)],
        cwd=ROOT, check=True, timeout=120,
    )  # fmt: skip
    restored = np.load(out)
    actions, normalized = restored[..., :3], restored[..., 3:]
    assert actions.shape == (4, 2, 3) and np.abs(actions).max() > 0
    np.testing.assert_array_equal(actions, runs["probe"])
    np.testing.assert_array_equal(normalized, runs["normalized"])


def test_training_observations_keep_each_agents_squeeze_setpoint(runs):
    """Issue 27: the observations the shared module trains on (sampled by the env runner
    through train.rllib's env-to-module connector) keep the sign of each agent's squeeze
    setpoint. RLlib's MeanStdFilter(multi_agent=True), one filter per agent, normalized this
    feature, constant per agent, to exactly 0 for both agents."""
    y0 = runs["sampled"]["am_0"][:, SQUEEZE_Y]
    y1 = runs["sampled"]["am_1"][:, SQUEEZE_Y]
    assert len(y0) >= 50 and len(y1) == len(y0)
    # One mean and std over both agents (about 0 and 2 N): +2 N -> +1, -2 N -> -1.
    np.testing.assert_allclose(y0, 1.0, atol=0.05)
    np.testing.assert_allclose(y1, -1.0, atol=0.05)


@pytest.mark.parametrize("key", [("ippo", 0), ("mappo", 1)])
def test_evaluation_policy_tells_the_agents_apart(runs, key):
    """The restored policy is one function for every agent (one filter per agent made it a
    different one per agent: swapping two agents' observations did not swap their actions),
    and its normalization keeps the setpoints apart (the per-agent filters mapped both to
    0), so two agents whose observations differ only in their setpoints act differently.
    ("mappo", 1) sampled in a remote env runner: its statistics reached the checkpoint
    through RLlib's merge of the runners' filter states."""
    policy = rllib.load_rllib_policy(runs[key]["run_dir"])
    obs = paper_reset_obs()
    policy.reset(calt_env.parallel_env("paper-5.1").task_spec, n_envs=1)
    actions = policy.act(obs)
    swapped = obs[:, ::-1]  # am_1's observation given to am_0 and the other way round
    np.testing.assert_allclose(policy.act(swapped), actions[:, ::-1], rtol=0, atol=1e-6)
    assert np.abs(actions[0, 0] - actions[0, 1]).max() > 1e-4
    assert policy.mean.shape == policy.std.shape == (obs.shape[-1],)
    x = policy.normalize(obs)
    assert x[0, 0, SQUEEZE_Y] == pytest.approx(1.0, abs=0.05)
    assert x[0, 1, SQUEEZE_Y] == pytest.approx(-1.0, abs=0.05)
    np.testing.assert_array_equal(policy.normalize(swapped), x[:, ::-1])


def paper_space():
    """The multi-agent observation space of train.rllib's paper-5.1 env (a gymnasium Dict)."""
    from gymnasium import spaces

    return spaces.Dict(rllib.make_multi_agent_env({"scenario": "paper-5.1"}).observation_spaces)


def feed(connector, steps: int = 20, seed: int = 0) -> dict[str, np.ndarray]:
    """Pass one paper-5.1 episode of small random actions through an env-to-module
    connector, as an env runner does after the reset and every step; the agents' last
    observations as it left them."""
    from gymnasium import spaces
    from ray.rllib.env.multi_agent_episode import MultiAgentEpisode

    env = rllib.make_multi_agent_env({"scenario": "paper-5.1"})
    rng = np.random.default_rng(seed)
    obs, infos = env.reset(seed=seed)
    episode = MultiAgentEpisode(
        observations=[obs], infos=[infos], observation_space=spaces.Dict(env.observation_spaces),
        action_space=spaces.Dict(env.action_spaces),
        agent_module_ids=dict.fromkeys(env.possible_agents, rllib.MODULE_ID),
    )  # fmt: skip
    connector(rl_module=None, batch={}, episodes=[episode])
    for _ in range(steps):
        act = {a: rng.uniform(-0.3, 0.3, 3).astype(np.float32) for a in env.possible_agents}
        obs, rew, term, trunc, infos = env.step(act)
        episode.add_env_step(obs, act, rew, infos=infos, terminateds=term, truncateds=trunc)
        connector(rl_module=None, batch={}, episodes=[episode])
    return {a: episode.agent_episodes[a].get_observations(indices=-1) for a in obs}


def per_agent_filter():
    """RLlib's per-agent MeanStdFilter on paper-5.1, as train.rllib built it before issue 27."""
    from ray.rllib.connectors.env_to_module import MeanStdFilter

    connector = MeanStdFilter(multi_agent=True)
    connector.input_observation_space = paper_space()
    return connector


def test_shared_filter_pools_the_agents_and_round_trips_its_state():
    """SharedMeanStdFilter on multi-agent episodes of paper-5.1: one RunningStat fed by both
    agents, the setpoint's sign kept (RLlib's per-agent MeanStdFilter, beside it, zeroes
    it); its state restored into a new filter normalizes identically."""
    from train.rllib_module import SharedMeanStdFilter

    shared = SharedMeanStdFilter(input_observation_space=paper_space())
    out = feed(shared)
    assert out["am_0"][SQUEEZE_Y] > 0.9 and out["am_1"][SQUEEZE_Y] < -0.9
    zeroed = feed(per_agent_filter())
    assert zeroed["am_0"][SQUEEZE_Y] == zeroed["am_1"][SQUEEZE_Y] == 0.0  # the old filter

    state = shared.get_state()
    assert list(state) == [SharedMeanStdFilter.KEY]
    (stats,) = state[SharedMeanStdFilter.KEY]["running_stats"]
    assert stats["num_pushes"] == 2 * 21  # both agents, the reset and 20 steps
    frozen = SharedMeanStdFilter(input_observation_space=paper_space(), update_stats=False)
    frozen.set_state(state)
    x = np.random.default_rng(1).normal(size=11).astype(np.float32)
    a, b = (f._filters[SharedMeanStdFilter.KEY](x, update=False) for f in (shared, frozen))
    np.testing.assert_array_equal(a, b)
    mean, std, clip = rllib._filter_stats(state, ["am_0", "am_1"], 11)
    np.testing.assert_allclose(np.clip((x - mean) / std, -clip, clip), a, rtol=1e-5, atol=1e-6)


def test_runs_written_before_the_fix_still_load(runs, tmp_path):
    """A checkpoint whose statistics are RLlib's per-agent MeanStdFilter's (train.rllib
    before issue 27; made here from a new run, its filter directory swapped) loads with
    them: (N, obs_dim), the setpoint feature normalized to 0 (the bug)."""
    import shutil

    run_dir = tmp_path / "legacy"
    shutil.copytree(runs["ippo", 0]["run_dir"], run_dir)
    connectors = run_dir / "checkpoint" / "env_runner" / "env_to_module_connector"
    shutil.rmtree(connectors / rllib.FILTER_DIR)
    legacy = per_agent_filter()
    feed(legacy)
    legacy.save_to_path(connectors / rllib.LEGACY_FILTER_DIR)

    policy = rllib.load_rllib_policy(run_dir)
    assert policy.mean.shape == (2, 11)
    obs = paper_reset_obs()
    np.testing.assert_array_equal(policy.normalize(obs)[..., SQUEEZE_Y], 0.0)
    policy.reset(calt_env.parallel_env("paper-5.1").task_spec, n_envs=1)
    assert np.all(np.isfinite(policy.act(obs)))


def test_settings_validate_and_refuse_unknown_keys(tmp_path):
    defaults = RLlibSettings()
    assert (defaults.gamma, defaults.lambda_, defaults.clip_param) == (0.99, 0.95, 0.2)
    assert defaults.minibatch <= defaults.train_batch and defaults.epochs <= 10
    # train.benchmark passes **job.hyperparameters with these keys: all of them are fields.
    bench = {"reward_scale": 0.01, "env_runners": 0, "envs_per_runner": 8,
             "train_batch": 2048, "minibatch": 256, "epochs": 10, "lr": 3e-4}  # fmt: skip
    stored = RLlibSettings.from_dict(bench).as_dict()
    assert {k: stored[k] for k in bench} == bench
    assert RLlibSettings.from_dict({"hiddens": [32, 32]}).hiddens == (32, 32)  # JSON lists
    assert resolve_settings({"lr": 1e-3}, epochs=3) == RLlibSettings(lr=1e-3, epochs=3)
    for bad, match in [
        ({"epochs": 0}, r"epochs: must be an integer >= 1"),
        ({"env_runners": -1}, r"env_runners: must be an integer >= 0"),
        ({"train_batch": 100, "minibatch": 200}, r"minibatch: must lie in \[1, train_batch"),
        ({"gamma": 0.0}, r"gamma: must lie in \(0, 1\]"),
        ({"lambda_": 1.5}, r"lambda_: must lie in \[0, 1\]"),
        ({"lr": -1e-3}, r"lr: must be > 0"),
        ({"entropy_coeff": -0.1}, r"entropy_coeff: must be >= 0"),
        ({"reward_scale": float("nan")}, r"reward_scale: must be finite"),
        ({"hiddens": []}, r"hiddens: must be a non-empty sequence"),
        ({"batched": 1}, r"batched: must be True or False"),
        ({"lrr": 1e-3}, r"unknown RLlib setting\(s\) \['lrr'\]; known: .*'lr'"),
    ]:
        with pytest.raises(ValueError, match=match):
            RLlibSettings.from_dict(bad)
    with pytest.raises(ValueError, match=r"unknown RLlib setting\(s\) \['minibatches'\]"):
        rllib.train_rllib("ippo", out=tmp_path / "run", minibatches=2)
    assert not (tmp_path / "run").exists()


@pytest.mark.parametrize("algo", rllib.ALGOS)
def test_module_follows_the_settings(algo):
    """hiddens and log_std_init reach both modules; the defaults are the former constants."""
    from gymnasium import spaces

    from train.rllib_module import LOG_STD_INIT

    assert RLlibSettings().log_std_init == LOG_STD_INIT and RLlibSettings().hiddens == (64, 64)
    spec = rllib.module_spec(algo, 11, RLlibSettings(log_std_init=-2.0, hiddens=(32, 16)))
    spec.observation_space = spaces.Box(-1.0, 1.0, (30 if algo == "mappo" else 11,), np.float32)
    spec.action_space = spaces.Box(-1.0, 1.0, (3,), np.float32)
    module = spec.build()
    linears = [m for m in module.modules() if isinstance(m, torch.nn.Linear)]
    assert {m.out_features for m in linears} >= {32, 16}
    last = [m for m in module.pi.modules() if isinstance(m, torch.nn.Linear)][-1]
    assert last.bias[3:].tolist() == [-2.0] * 3 and not last.weight[3:].any()


def test_command_line_options_come_from_the_settings():
    import argparse
    from dataclasses import fields

    parser = argparse.ArgumentParser()
    rllib.add_settings_arguments(parser)
    args = parser.parse_args(["--lambda", "0.9", "--hiddens", "32,16", "--batched",
                              "--train-batch", "512", "--minibatch", "128"])  # fmt: skip
    settings = RLlibSettings(**{f.name: getattr(args, f.name) for f in fields(RLlibSettings)})
    assert settings == RLlibSettings(lambda_=0.9, hiddens=(32, 16), batched=True,
                                     train_batch=512, minibatch=128)  # fmt: skip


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


def run_with_address(address: str, out: Path) -> tuple[subprocess.CompletedProcess, float]:
    """`python -m train.rllib --address ADDRESS` of one iteration; the process and its wall
    time. A minute at most: a probe that lets a wrong address through to ray.init would wait
    far longer, and the TimeoutExpired fails the test."""
    start = time.perf_counter()
    proc = subprocess.run(
        [sys.executable, "-m", "train.rllib", "--address", address,
         "--iterations", "1", "--out", str(out)],
        cwd=ROOT, capture_output=True, text=True, timeout=60,
        env={**os.environ, "PYTHONPATH": str(ROOT)},
    )  # fmt: skip
    return proc, time.perf_counter() - start


def assert_one_line_failure(proc: subprocess.CompletedProcess, elapsed: float, text: str) -> None:
    """Exit status 2 within 30 s, stderr one line "train.rllib: ..." containing `text`."""
    assert proc.returncode == 2, proc.stderr
    assert "Traceback" not in proc.stderr
    assert proc.stderr.strip().splitlines() == [proc.stderr.strip()]
    assert proc.stderr.startswith("train.rllib: ") and text in proc.stderr
    assert elapsed < 30.0


def test_unreachable_address_fails_fast_with_a_clear_message(tmp_path):
    with socket.socket() as s:  # a loopback port with nobody listening
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    proc, elapsed = run_with_address(f"127.0.0.1:{port}", tmp_path / "run")
    assert_one_line_failure(proc, elapsed, f"no Ray cluster answers at 127.0.0.1:{port}")
    assert not (tmp_path / "run").exists()


@pytest.fixture
def http_404_server():
    """A loopback HTTP/1 server that answers every GET with 404; its port."""
    import threading
    from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer

    class NotFound(BaseHTTPRequestHandler):
        def do_GET(self) -> None:
            self.send_error(404)

        def log_message(self, *args) -> None:  # quiet
            pass

    server = ThreadingHTTPServer(("127.0.0.1", 0), NotFound)
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    port = server.server_address[1]
    with socket.create_connection(("127.0.0.1", port), timeout=5) as conn:  # it is one
        conn.sendall(b"GET / HTTP/1.1\r\nHost: x\r\nConnection: close\r\n\r\n")
        assert conn.recv(64).startswith(b"HTTP/1.0 404")
    yield port
    server.shutdown()
    server.server_close()


@pytest.fixture
def silent_listener():
    """A loopback TCP listener that accepts connections and never sends a byte; its port."""
    import threading

    listener = socket.socket()
    listener.bind(("127.0.0.1", 0))
    listener.listen()
    held: list[socket.socket] = []

    def accept() -> None:
        with contextlib.suppress(OSError):  # the listener closed
            while True:
                held.append(listener.accept()[0])

    threading.Thread(target=accept, daemon=True).start()
    yield listener.getsockname()[1]
    listener.close()
    for conn in held:
        conn.close()


@pytest.mark.parametrize("server", ["http_404_server", "silent_listener"])
def test_address_that_is_not_a_ray_cluster_fails_fast(server, request, tmp_path):
    """A port where something listens that is no Ray head: an HTTP server answering 404 (the
    TCP-only probe let it through and ray.init then hung for minutes) or a listener that
    never answers. Exit status 2 in one line, within seconds, before anything is written."""
    port = request.getfixturevalue(server)
    proc, elapsed = run_with_address(f"127.0.0.1:{port}", tmp_path / "run")
    assert_one_line_failure(proc, elapsed, f"127.0.0.1:{port} is not a Ray cluster")
    assert not (tmp_path / "run").exists()
    with pytest.raises(rllib.ClusterUnreachableError, match="is not a Ray cluster"):
        rllib.check_address(f"127.0.0.1:{port}", timeout=1.0)


def test_address_probe_accepts_a_real_gcs(ray_local):
    """The GCS of the local Ray that ray.init(address="local") started answers the HTTP/2
    probe, by its address and as ray://; a raylet's port (gRPC too) passes as well: the probe
    tells gRPC from other listeners, not the GCS from other gRPC servers."""
    import ray

    gcs = ray.get_runtime_context().gcs_address
    start = time.perf_counter()
    rllib.check_address(gcs)
    rllib.check_address(f"ray://{gcs}")
    assert time.perf_counter() - start < 2.0
    node = ray._private.worker.global_worker.node
    rllib.check_address(f"{node.node_ip_address}:{node.node_manager_port}")


def test_address_format_is_checked():
    with pytest.raises(ValueError, match="HOST:PORT"):
        rllib.check_address("nonsense")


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
    assert run["settings"]["batched"] is True and run["timesteps"] > 0
    policy = rllib.load_rllib_policy(tmp_path)
    policy.reset(calt_env.parallel_env("paper-5.1").task_spec, n_envs=len(PROBE))
    assert np.all(np.isfinite(policy.act(PROBE)))
