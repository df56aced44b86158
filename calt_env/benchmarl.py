"""BenchMARL: the RL benchmark's settings and the named scenarios as a BenchMARL task family.

| | |
| --- | --- |
| environment name | "calt" (tasks "calt/setting_a", ..., "calt/ring") |
| TaskClass | CaltClass: builds calt_env.torchrl.TransportTorchEnv with return_state=True |
| Task enum | CaltTask: one member per task, its config in benchmarl_conf/task/calt/NAME.yaml |
| actions | continuous only ((agents, action) in [-1, 1]^3 per agent) |
| group | one, "agents", PettingZoo's ids am_0 ... am_{N-1} |
| state | "state" (10 + 17 N): MAPPO's critic reads it |

The tasks: `setting_a` ... `setting_d`, the four settings of the RL benchmark
(train/protocol.py SETTINGS: a scenario with its overrides, the horizon as max_steps), and
`paper_5_1`, `paper_5_2`, `ring` and `randomized`, the named scenarios as they are. Each
task's YAML file (calt_env/benchmarl_conf/task/calt/) writes every field out: `scenario`,
`n_agents`, `max_steps`, `overrides` (TransportConfig fields), `infos` (add the ParallelEnv's
numeric infos under ("agents", "info"), which BenchMARL logs as means) and `render` (build
the env with render_mode "rgb_array", so that BenchMARL records evaluation videos of
environment 0). The number of environments is the experiment's (on_policy_n_envs_per_worker,
evaluation_episodes).

Needs benchmarl 1.5 (torchrl < 0.12; the `benchmarl` extra, .venv-benchmarl: `make
setup-benchmarl`). This module imports benchmarl and torchrl on import: import it only where
it is used.

    >>> from calt_env.benchmarl import CaltTask, register
    >>> register()   # task_config_registry, Hydra's schemas and search path: task=calt/ring
    >>> task = CaltTask.RING.get_from_yaml()   # or .get_task({...}) with a config of your own

## Seeds
BenchMARL builds every environment with the experiment's seed: its evaluation env (num_envs
= evaluation_episodes) and its collection env (on_policy_n_envs_per_worker) would both seed
environment b with seed + b and start from the same episodes. The callable that
`CaltClass.get_env_fun` returns gives each env it builds seeds of its own:

- called without arguments, as BenchMARL calls it (all in the experiment's process), it
  seeds the new env with seed + offset, offset the number of environments that env
  functions of this task object have built before in this process (CaltClass.seeds_used):
  BenchMARL's evaluation env takes seed ... seed + E - 1, its collection env the next B
  seeds. A Hydra run builds a new task object, so a run is reproducible from its seed;
  BenchMARL's Benchmark passes one task object to all its experiments, whose later
  experiments then take later seeds (pass the Task member, CaltTask.RING, for a new task
  object per experiment).
- called with worker=i (torchrl's ParallelEnv or SerialEnv with `create_env_kwargs=[{"worker":
  i} for i in range(n)]`, or any pool that knows its worker's index), it seeds with seed +
  i * num_envs whatever else was built: a worker process holds a copy of the task object,
  whose counter would give every worker the same seeds.

Every env built records its first seed as `env.calt_seed` (env b then draws from the stream
of calt_seed + b; see TransportTorchEnv, "Resets and seeds").
"""

from __future__ import annotations

import copy
import dataclasses
import sys
import types
from collections.abc import Callable
from dataclasses import MISSING, dataclass, field
from pathlib import Path
from typing import Any

from calt_env.extras import require

require("benchmarl", "calt_env.benchmarl")

from benchmarl.environments.common import Task, TaskClass  # noqa: E402
from benchmarl.utils import _read_yaml_config  # noqa: E402
from tensordict import TensorDictBase  # noqa: E402
from torchrl.data import Composite  # noqa: E402
from torchrl.envs import EnvBase  # noqa: E402

from calt_env import scenarios  # noqa: E402
from calt_env.torchrl import GROUP, TransportTorchEnv  # noqa: E402

ENV_NAME = "calt"
CONF_DIR = Path(__file__).with_name("benchmarl_conf")  # Hydra's search path entry
TASK_DIR = CONF_DIR / "task" / ENV_NAME  # one YAML file per task


@dataclass
class TaskConfig:
    """A calt task's config, as its YAML file and Hydra give it (Hydra checks the types).

    scenario: a name of calt_env.scenarios.names(); n_agents and max_steps (the horizon):
    None for the scenario's own; overrides: other TransportConfig fields (ranges as lists);
    infos: the ParallelEnv's numeric infos under ("agents", "info"); render: render_mode
    "rgb_array" (BenchMARL's evaluation videos); reward_scale (> 0): the learner sees
    ("agents", "reward") times it (a TorchRL RewardScaling; BenchMARL has no reward
    normalization of its own, and the termination cost, the rest of the episode at the
    reward floor, would otherwise dominate a critic's loss); normalize: SB3 VecNormalize's
    preprocessing with statistics pooled over environments and agents
    (calt_env.normalization.SharedNormalization: observations and state standardized,
    rewards divided by the running std of a return discounted by normalize_gamma, unless
    normalize_rewards is false).
    """

    scenario: str = MISSING
    n_agents: int | None = None
    max_steps: int | None = None
    overrides: dict[str, Any] = field(default_factory=dict)
    infos: bool = False
    render: bool = False
    reward_scale: float = 1.0
    normalize: bool = False
    normalize_gamma: float = 0.99
    normalize_rewards: bool = True


class CaltEnvFactory:
    """The callable of CaltClass.get_env_fun: builds one TransportTorchEnv per call, each
    with seeds of its own (module docstring, "Seeds"). Picklable, unlike a lambda.

    Its attributes are private: torchrl's CloudpickleWrapper (ParallelEnv's) copies the
    wrapped callable's __dict__ onto itself, and a public `kwargs` would replace its own.
    """

    def __init__(
        self, task: CaltClass, num_envs: int, seed: int | None, device: Any, kwargs: dict
    ) -> None:
        self._task, self._num_envs, self._seed, self._device = task, num_envs, seed, device
        self._env_kwargs = kwargs

    def __call__(self, worker: int | None = None) -> TransportTorchEnv:
        if worker is not None and (
            isinstance(worker, bool) or not isinstance(worker, int) or worker < 0
        ):
            raise ValueError(f"worker: expected an integer >= 0, got {worker!r}")
        seed = None
        if self._seed is not None:
            if worker is None:
                offset = self._task.seeds_used
                self._task.seeds_used += self._num_envs
            else:
                offset = worker * self._num_envs
            seed = self._seed + offset
        env = TransportTorchEnv(
            num_envs=self._num_envs, return_state=True, seed=seed, device=self._device,
            **copy.deepcopy(self._env_kwargs),
        )  # fmt: skip
        env.calt_seed = seed
        return env


class CaltClass(TaskClass):
    """A calt task: TransportTorchEnv (batched, one group "agents", with "state") built from
    the task's config (TaskConfig's fields)."""

    def __init__(self, name: str, config: dict[str, Any] | None) -> None:
        super().__init__(name, config)
        self.seeds_used = 0  # environments built by this task's env functions, this process

    def env_kwargs(self) -> dict[str, Any]:
        """TransportTorchEnv's keywords from the config: scenario, infos, render_mode and the
        TransportConfig overrides (n_agents and max_steps where the config sets them)."""
        config = self.config
        _check_keys(self.name, config)
        if "scenario" not in config:
            raise ValueError(f"task {self.name.lower()}: the config names no scenario")
        overrides = dict(config.get("overrides") or {})
        for key in ("n_agents", "max_steps"):
            if config.get(key) is not None:
                if key in overrides:
                    raise ValueError(f"{key}: set both in the task config and in its overrides")
                overrides[key] = config[key]
        return {
            "scenario": config["scenario"],
            "infos": bool(config.get("infos", False)),
            "render_mode": "rgb_array" if config.get("render", False) else None,
            **overrides,
        }

    def transport_config(self):
        """The resolved TransportConfig of the task (ValueError names a bad field)."""
        kwargs = self.env_kwargs()
        for key in ("infos", "render_mode"):
            kwargs.pop(key)
        return scenarios.make(kwargs.pop("scenario"), **kwargs)

    def get_env_fun(
        self,
        num_envs: int,
        continuous_actions: bool,
        seed: int | None,
        device: Any,
    ) -> Callable[[], EnvBase]:
        if not continuous_actions:
            raise ValueError("calt tasks have continuous actions only")
        self.transport_config()  # a bad config fails here, before any env is built
        return CaltEnvFactory(self, num_envs, seed, device, self.env_kwargs())

    def supports_continuous_actions(self) -> bool:
        return True

    def supports_discrete_actions(self) -> bool:
        return False

    def has_state(self) -> bool:
        return True

    def has_render(self, env: EnvBase) -> bool:
        return getattr(env, "render_mode", None) is not None

    def max_steps(self, env: EnvBase) -> int:
        return self.transport_config().max_steps

    def group_map(self, env: EnvBase) -> dict[str, list[str]]:
        return copy.deepcopy(env.group_map)

    def observation_spec(self, env: EnvBase) -> Composite:
        spec = env.full_observation_spec_unbatched.clone()
        for key in list(spec.keys()):
            if key != GROUP:
                del spec[key]
        for key in list(spec[GROUP].keys()):
            if key != "observation":
                del spec[(GROUP, key)]
        return spec

    def info_spec(self, env: EnvBase) -> Composite | None:
        spec = env.full_observation_spec_unbatched
        if (GROUP, "info") not in spec.keys(include_nested=True):
            return None
        info = spec[(GROUP, "info")].clone()
        return Composite({GROUP: Composite({"info": info}, shape=info.shape)})

    def state_spec(self, env: EnvBase) -> Composite | None:
        return Composite({"state": env.full_observation_spec_unbatched["state"].clone()})

    def action_spec(self, env: EnvBase) -> Composite:
        return env.full_action_spec_unbatched.clone()

    def action_mask_spec(self, env: EnvBase) -> Composite | None:
        return None

    def get_env_transforms(self, env: EnvBase) -> list:
        """A RewardScaling of ("agents", "reward") when the config's reward_scale is not 1,
        then a SharedNormalization when its normalize is on."""
        scale = self.config.get("reward_scale", 1.0)
        if isinstance(scale, bool) or not (isinstance(scale, (int, float)) and 0 < scale < 1e12):
            raise ValueError(f"reward_scale: must be a number > 0, got {scale!r}")
        normalize = self.config.get("normalize", False)
        if not isinstance(normalize, bool):
            raise ValueError(f"normalize: must be true or false, got {normalize!r}")
        transforms = []
        if scale != 1.0:
            from torchrl.envs.transforms import RewardScaling

            transforms.append(
                RewardScaling(loc=0.0, scale=float(scale), in_keys=[(GROUP, "reward")])
            )
        if normalize:
            from calt_env.normalization import SharedNormalization

            gamma = self.config.get("normalize_gamma", 0.99)
            if isinstance(gamma, bool) or not (isinstance(gamma, (int, float)) and 0 < gamma <= 1):
                raise ValueError(f"normalize_gamma: must lie in (0, 1], got {gamma!r}")
            obs_dim = env.observation_spec[GROUP, "observation"].shape[-1]
            state = env.observation_spec.get("state", None)
            state_dim = None if state is None else state.shape[-1]
            rewards = self.config.get("normalize_rewards", True)
            if not isinstance(rewards, bool):
                raise ValueError(f"normalize_rewards: must be true or false, got {rewards!r}")
            transforms.append(
                SharedNormalization(obs_dim, float(gamma), state_dim, rewards=rewards)
            )
        return transforms

    @staticmethod
    def env_name() -> str:
        return ENV_NAME

    @staticmethod
    def log_info(batch: TensorDictBase) -> dict[str, float]:
        """Of the episodes that ended in the batch: how many, and the fraction that ended at
        a limit (terminated: torn payload, collision, roll) rather than at max_steps."""
        terminated = batch.get(("next", "terminated"), None)
        done = batch.get(("next", "done"), None)
        if terminated is None or done is None:
            return {}
        ended = int(done.sum())
        if ended == 0:
            return {"collection/calt/episodes_ended": 0.0}
        return {
            "collection/calt/episodes_ended": float(ended),
            "collection/calt/terminated_fraction": float(terminated.sum()) / ended,
        }


class CaltTask(Task):
    """The calt tasks (BenchMARL's Task enum of an environment family): the RL benchmark's
    settings (a)-(d) of train/protocol.py and the named scenarios."""

    SETTING_A = None
    SETTING_B = None
    SETTING_C = None
    SETTING_D = None
    PAPER_5_1 = None
    PAPER_5_2 = None
    RING = None
    RANDOMIZED = None

    @staticmethod
    def associated_class():
        return CaltClass

    def get_from_yaml(self, path: str | None = None) -> CaltClass:
        """The task with its config from calt_env/benchmarl_conf/task/calt/NAME.yaml (or
        `path`), type-checked by TaskConfig; BenchMARL's own looks in benchmarl/conf."""
        if path is None:
            path = str(TASK_DIR / f"{self.name.lower()}.yaml")
        config = _read_yaml_config(path)
        _check_keys(self.name, config)
        return self.get_task(config=dataclasses.asdict(TaskConfig(**config)))


def _check_keys(name: str, config: dict[str, Any]) -> None:
    """ValueError naming the keys of a task config that TaskConfig lacks."""
    known = [f.name for f in dataclasses.fields(TaskConfig)]
    unknown = sorted(set(config) - set(known))
    if unknown:
        raise ValueError(f"task {name.lower()}: unknown config keys {unknown}; known: {known}")


def task_names() -> list[str]:
    """BenchMARL's names of the tasks, "calt/setting_a", ..."""
    return [f"{ENV_NAME}/{task.name.lower()}" for task in CaltTask]


def register() -> None:
    """Make the tasks known to BenchMARL (idempotent): task_config_registry (what
    benchmarl.hydra_config looks "calt/NAME" up in), each task's TaskConfig schema for Hydra
    (ConfigStore "task/calt_NAME_config", which its YAML file's defaults name), and this
    package's config folder on Hydra's search path, so that `task=calt/ring` resolves in
    BenchMARL's Hydra CLI (benchmarl.run.hydra_experiment, train.benchmarl)."""
    from benchmarl import environments

    if CaltTask not in environments.tasks:
        environments.tasks.append(CaltTask)
    # BenchMARL type-checks a task's config with the TaskConfig of the module
    # benchmarl.environments.<env>.<task> (environments/common.py, _get_task_config_class);
    # these aliases give it ours, instead of its "TaskConfig python dataclass not found".
    package = f"{environments.__name__}.{ENV_NAME}"
    if package not in sys.modules:
        sys.modules[package] = types.ModuleType(package, "calt tasks (calt_env.benchmarl)")
    for task in CaltTask:
        name = task.name.lower()
        environments.task_config_registry[f"{ENV_NAME}/{name}"] = task
        environments._task_class_registry[f"{ENV_NAME}_{name}"] = TaskConfig
        alias = types.ModuleType(f"{package}.{name}", "calt_env.benchmarl.TaskConfig")
        alias.TaskConfig = TaskConfig
        sys.modules[alias.__name__] = alias
        setattr(sys.modules[package], name, alias)
    try:
        from hydra.core.config_store import ConfigStore
    except ImportError:  # the Python API works without Hydra
        return
    store = ConfigStore.instance()
    for task in CaltTask:
        store.store(name=f"{ENV_NAME}_{task.name.lower()}_config", group="task", node=TaskConfig)
    from hydra.core.plugins import Plugins

    Plugins.instance().register(CaltSearchPathPlugin)


try:
    from hydra.plugins.search_path_plugin import SearchPathPlugin
except ImportError:  # no Hydra: register() leaves the search path alone
    pass
else:

    class CaltSearchPathPlugin(SearchPathPlugin):
        """Appends this package's config folder (CONF_DIR: task/calt/*.yaml) to Hydra's
        search path, beside BenchMARL's own conf (register() registers it)."""

        def manipulate_search_path(self, search_path) -> None:
            search_path.append(provider="calt-env", path=CONF_DIR.resolve().as_uri())
