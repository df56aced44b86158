"""calt_env.benchmarl and train.benchmarl: the BenchMARL tasks' specs and configs, the seed
offsets of the envs BenchMARL builds, tiny MAPPO and IPPO experiments through the Python
API, and the Hydra launcher.

Runs in the venv with the `benchmarl` extra (make test-benchmarl: benchmarl 1.5 needs
torchrl < 0.12); skipped where BenchMARL is absent.
"""

from __future__ import annotations

import dataclasses
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("benchmarl")

from benchmarl.algorithms import IppoConfig, MappoConfig  # noqa: E402
from benchmarl.experiment import Experiment, ExperimentConfig  # noqa: E402
from benchmarl.models.mlp import MlpConfig  # noqa: E402
from torchrl.envs import ParallelEnv, SerialEnv  # noqa: E402
from torchrl.envs.utils import check_env_specs  # noqa: E402

import calt_env  # noqa: E402
from calt_env import scenarios  # noqa: E402
from calt_env.benchmarl import TASK_DIR, CaltClass, CaltTask, register, task_names  # noqa: E402
from train.protocol import SETTINGS  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
SCENARIO_TASKS = {"PAPER_5_1": "paper-5.1", "PAPER_5_2": "paper-5.2", "RING": "ring",
                  "RANDOMIZED": "randomized"}  # fmt: skip


def _fields(config) -> str:
    """A TransportConfig's every field, comparable (as train.provenance hashes them)."""
    return json.dumps(dataclasses.asdict(config), sort_keys=True, default=repr)


def _first_obs(scenario: str, seed: int, **overrides) -> np.ndarray:
    """(N, obs_dim) float32: the ParallelEnv's first observations reset with seed."""
    env = calt_env.parallel_env(scenario, **overrides)
    obs, _ = env.reset(seed=seed)
    return np.stack([obs[a] for a in env.possible_agents]).astype(np.float32)


def test_one_yaml_file_per_task_and_the_registry():
    assert {p.stem for p in TASK_DIR.glob("*.yaml")} == {t.name.lower() for t in CaltTask}
    assert {f"SETTING_{k.upper()}" for k in SETTINGS} | set(SCENARIO_TASKS) == {
        t.name for t in CaltTask
    }
    register()
    register()  # idempotent
    from benchmarl.environments import task_config_registry

    for name, task in zip(task_names(), CaltTask):
        assert task_config_registry[name] is task
    assert CaltTask.env_name() == "calt"


@pytest.mark.parametrize("key", sorted(SETTINGS))
def test_the_setting_tasks_are_train_protocols_settings(key):
    setting = SETTINGS[key]
    task = CaltTask[f"SETTING_{key.upper()}"].get_from_yaml()
    assert task.config["scenario"] == setting.scenario
    expected = scenarios.make(setting.scenario, **setting.overrides)
    assert _fields(task.transport_config()) == _fields(expected)
    assert task.config["max_steps"] == expected.max_steps  # the horizon, written out


@pytest.mark.parametrize("name", sorted(SCENARIO_TASKS))
def test_the_scenario_tasks_are_the_named_scenarios(name):
    task = CaltTask[name].get_from_yaml()
    assert task.config["overrides"] == {}
    assert _fields(task.transport_config()) == _fields(scenarios.make(SCENARIO_TASKS[name]))


@pytest.mark.parametrize("member", list(CaltTask), ids=lambda t: t.name.lower())
def test_every_task_builds_an_env_whose_specs_pass(member):
    task = member.get_from_yaml()
    assert isinstance(task, CaltClass)
    assert task.supports_continuous_actions() and not task.supports_discrete_actions()
    env = task.get_env_fun(num_envs=3, continuous_actions=True, seed=0, device="cpu")()
    check_env_specs(env)
    config = task.transport_config()
    N = config.n_agents
    assert env.batch_size == (3,) and env.n_agents == N
    assert task.max_steps(env) == config.max_steps == task.config["max_steps"]
    assert task.group_map(env) == {"agents": [f"am_{i}" for i in range(N)]}
    obs = task.observation_spec(env)
    assert set(obs.keys(True, True)) == {("agents", "observation")}
    assert obs["agents", "observation"].shape == (N, env.task_spec.obs_dim)  # unbatched
    assert task.state_spec(env)["state"].shape == (10 + 17 * N,)
    assert task.action_spec(env)["agents", "action"].shape == (N, 3)
    assert task.info_spec(env) is None and task.action_mask_spec(env) is None
    assert not task.has_render(env)


def test_infos_and_render_from_the_config():
    config = dict(CaltTask.RING.get_from_yaml().config, n_agents=3, infos=True, render=True)
    task = CaltTask.RING.get_task(config)
    env = task.get_env_fun(2, True, 0, "cpu")()
    check_env_specs(env)
    info = task.info_spec(env)
    assert info["agents", "info", "contact_force"].shape == (3, 3)
    assert info["agents", "info", "termination_code"].shape == (3,)
    assert task.has_render(env) and env.render_mode == "rgb_array"


def test_bad_task_configs_fail_naming_the_field(tmp_path):
    import yaml

    base = CaltTask.PAPER_5_1.get_from_yaml().config
    with pytest.raises(ValueError, match="n_agents"):
        CaltTask.PAPER_5_1.get_task(dict(base, n_agents=3)).get_env_fun(2, True, 0, "cpu")
    with pytest.raises(ValueError, match="payload_mass"):
        bad = dict(base, overrides={"payload_mass": -1.0})
        CaltTask.PAPER_5_1.get_task(bad).get_env_fun(2, True, 0, "cpu")
    with pytest.raises(ValueError, match="max_steps: set both"):
        bad = dict(base, overrides={"max_steps": 10})
        CaltTask.PAPER_5_1.get_task(bad).get_env_fun(2, True, 0, "cpu")
    with pytest.raises(ValueError, match=r"unknown config keys \['n_agent'\]"):
        CaltTask.PAPER_5_1.get_task(dict(base, n_agent=2)).get_env_fun(2, True, 0, "cpu")
    path = tmp_path / "task.yaml"
    path.write_text(yaml.safe_dump(dict(base, n_agent=2)))
    with pytest.raises(ValueError, match=r"unknown config keys \['n_agent'\]"):
        CaltTask.PAPER_5_1.get_from_yaml(str(path))
    with pytest.raises(ValueError, match="continuous"):
        CaltTask.PAPER_5_1.get_from_yaml().get_env_fun(2, False, 0, "cpu")


def test_benchmarls_envs_get_seeds_of_their_own():
    """BenchMARL builds its evaluation env and then its collection env with one seed: the
    second takes the seeds after the first's, and env b runs as the ParallelEnv reset with
    its seed + b."""
    task = CaltTask.SETTING_B.get_from_yaml()
    evaluation = task.get_env_fun(num_envs=3, continuous_actions=True, seed=5, device="cpu")
    collection = task.get_env_fun(num_envs=4, continuous_actions=True, seed=5, device="cpu")
    first, second = evaluation(), collection()
    assert (first.calt_seed, second.calt_seed, task.seeds_used) == (5, 8, 7)
    setting = SETTINGS["b"]
    for env in (first, second):
        obs = env.reset()["agents", "observation"].numpy()
        for b in range(env.num_envs):
            expected = _first_obs(setting.scenario, env.calt_seed + b, **setting.overrides)
            np.testing.assert_array_equal(obs[b], expected)
    assert not np.array_equal(first.reset()["agents", "observation"][0],
                              second.reset()["agents", "observation"][0])  # fmt: skip
    # a new task object (a new Hydra run) starts again from the seed: reproducible
    again = CaltTask.SETTING_B.get_from_yaml().get_env_fun(3, True, 5, "cpu")()
    assert again.calt_seed == 5
    assert CaltTask.SETTING_B.get_from_yaml().get_env_fun(3, True, None, "cpu")().calt_seed is None


def test_workers_get_seeds_from_their_index_in_and_out_of_process():
    task = CaltTask.SETTING_B.get_from_yaml()
    fun = task.get_env_fun(num_envs=2, continuous_actions=True, seed=5, device="cpu")
    assert [fun(worker=i).calt_seed for i in range(3)] == [5, 7, 9]
    assert task.seeds_used == 0  # the worker's index, not the counter
    for bad in (-1, 1.5, True):
        with pytest.raises(ValueError, match="worker"):
            fun(worker=bad)
    setting = SETTINGS["b"]
    expected = np.stack([
        np.stack([_first_obs(setting.scenario, 5 + 2 * w + b, **setting.overrides)
                  for b in range(2)])
        for w in range(2)
    ])  # fmt: skip
    kwargs = [{"worker": w} for w in range(2)]
    serial = SerialEnv(2, fun, create_env_kwargs=kwargs)
    np.testing.assert_array_equal(serial.reset()["agents", "observation"].numpy(), expected)
    serial.close()
    # worker processes: each holds a copy of the task, so only the index tells them apart
    parallel = ParallelEnv(2, fun, create_env_kwargs=kwargs)
    try:
        np.testing.assert_array_equal(parallel.reset()["agents", "observation"].numpy(), expected)
    finally:
        parallel.close()


def _experiment_config(tmp_path: Path, frames: int = 1_000) -> ExperimentConfig:
    config = ExperimentConfig.get_from_yaml()
    config.max_n_frames = frames
    config.on_policy_collected_frames_per_batch = frames // 2
    config.on_policy_n_envs_per_worker = 2
    config.on_policy_n_minibatch_iters = 1
    config.on_policy_minibatch_size = frames // 4
    config.evaluation_interval = frames // 2
    config.evaluation_episodes = 2
    config.render = False
    config.loggers = ["csv"]
    config.create_json = False
    config.save_folder = str(tmp_path)
    return config


@pytest.mark.parametrize("algorithm", ["mappo", "ippo"])
def test_a_tiny_experiment_runs_through_the_python_api(algorithm, tmp_path):
    algorithm_config = {"mappo": MappoConfig, "ippo": IppoConfig}[algorithm].get_from_yaml()
    config = dict(CaltTask.PAPER_5_1.get_from_yaml().config, max_steps=100,
                  infos=algorithm == "mappo")  # fmt: skip
    task = CaltTask.PAPER_5_1.get_task(config)
    experiment = Experiment(
        task=task,
        algorithm_config=algorithm_config,
        model_config=MlpConfig.get_from_yaml(),
        critic_model_config=MlpConfig.get_from_yaml(),
        seed=0,
        config=_experiment_config(tmp_path),
    )
    # the evaluation env took seeds 0, 1, the collection env 2, 3
    assert task.seeds_used == 4
    assert experiment.test_env.base_env.calt_seed == 0
    critic = experiment.losses["agents"].critic_network
    assert ("state" in critic.in_keys) == (algorithm == "mappo")  # MAPPO's critic: the state
    experiment.run()
    assert experiment.total_frames == 1_000 and experiment.n_iters_performed == 2
    scalars = {p.stem for p in tmp_path.rglob("scalars/*.csv")}
    assert {"eval_reward_episode_reward_mean", "collection_calt_terminated_fraction"} <= scalars
    if algorithm == "mappo":  # infos: BenchMARL logs their means
        assert "collection_agents_info_contact_force" in scalars


def test_hydra_resolves_the_tasks_and_their_overrides():
    from benchmarl.hydra_config import load_task_config_from_hydra
    from hydra import compose, initialize_config_module
    from hydra.errors import ConfigCompositionException

    register()
    with initialize_config_module(config_module="benchmarl.conf", version_base=None):
        cfg = compose("config", ["algorithm=mappo", "task=calt/ring", "task.n_agents=6",
                                 "+task.overrides.payload_mass=[0.5,1.0]"])  # fmt: skip
        with pytest.raises(ConfigCompositionException, match="task.n_agents=six"):
            compose("config", ["algorithm=mappo", "task=calt/ring", "task.n_agents=six"])
    task = load_task_config_from_hydra(cfg.task, "calt/ring")
    assert isinstance(task, CaltClass) and task.name == "RING"
    config = task.transport_config()
    assert config.n_agents == 6 and config.payload_mass == (0.5, 1.0)


def test_the_launcher_runs_benchmarls_hydra_cli(tmp_path):
    frames = 600
    (tmp_path / "runs").mkdir()  # BenchMARL makes the experiment's folder, not its parent
    args = [
        "algorithm=ippo",
        "task=calt/paper_5_1",
        "task.max_steps=60",
        f"experiment.max_n_frames={frames}",
        f"experiment.on_policy_collected_frames_per_batch={frames // 2}",
        "experiment.on_policy_n_envs_per_worker=2",
        "experiment.on_policy_n_minibatch_iters=1",
        f"experiment.on_policy_minibatch_size={frames // 4}",
        "experiment.evaluation=false",
        "experiment.loggers=[csv]",
        "experiment.create_json=false",
        f"experiment.save_folder={tmp_path / 'runs'}",
        f"hydra.run.dir={tmp_path / 'hydra'}",
    ]
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    out = subprocess.run([sys.executable, "-m", "train.benchmarl", *args], cwd=tmp_path, env=env,
                         capture_output=True, text=True, timeout=240)  # fmt: skip
    assert out.returncode == 0, out.stderr[-3000:]
    assert "Task: calt/paper_5_1" in out.stdout
    assert "TaskConfig python dataclass not found" not in out.stderr
    (run,) = (tmp_path / "runs").iterdir()
    assert run.name.startswith("ippo_paper_5_1_mlp")
    frames_logged = next(run.rglob("scalars/counters_total_frames.csv")).read_text().split()
    assert frames_logged[-1].split(",")[-1].startswith(str(frames))
    assert (tmp_path / "hydra" / ".hydra" / "overrides.yaml").exists()
