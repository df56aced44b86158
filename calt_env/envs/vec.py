"""An SB3 VecEnv over the batched simulation: one entry per agent, one shared policy.

Entry b * N + i is agent i of environment b (environment-major). Every entry sees only its
agent's local observation, so a single policy trained on it executes decentrally. Unlike
SuperSuit's pettingzoo -> SB3 path it: auto-resets each environment on its own with
`terminal_observation` set for each of its N entries; marks truncation with
`TimeLimit.truncated` (so PPO bootstraps from the terminal value); and implements `seed()`.

Each ended entry's info also carries Monitor's episode statistics, `info["episode"] = {"r":
return, "l": length, "t": seconds since the first reset}`, and `env_is_wrapped(Monitor)`
answers True: SB3 logs ep_rew_mean / ep_len_mean and `evaluate_policy` reads the returns
without a VecMonitor. (A VecMonitor around it recomputes the same numbers, and warns that
it overwrites Monitor's.) `termination_code` is the
reason's code; `termination_reasons[code]` its name.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from typing import Any

import numpy as np
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.vec_env.base_vec_env import VecEnv, VecEnvIndices

from calt_env.batch import BatchStep, TransportBatch
from calt_env.checks import integer
from calt_env.config import TransportConfig
from calt_env.envs.validation import as_action_array
from calt_env.render import LazyRenderer
from calt_env.task import REASONS, action_space, observation_space


class TransportVecEnv(VecEnv):
    """B environments x N agents as an SB3 VecEnv with B * N entries.

    scenario and overrides as for calt_env.parallel_env; seed: the Generator seed of the
    first reset (SB3's `seed()` sets the next one, as `PPO(..., seed=...)` does).
    `task_spec` and `obs_layout` describe one entry's observation.
    """

    render_mode = None
    termination_reasons = REASONS  # code -> name of info["termination_code"]

    def __init__(
        self,
        scenario: str | TransportConfig = "paper-5.1",
        n_envs: int = 1,
        seed: int | None = None,
        **overrides: Any,
    ) -> None:
        n_envs = integer("n_envs", n_envs, minimum=1)
        self.batch = TransportBatch.from_scenario(scenario, n_envs=int(n_envs), **overrides)
        self.config = self.batch.config
        self.n_envs = int(n_envs)
        self.n_agents = self.config.n_agents
        self.task_spec = self.batch.spec
        self.obs_layout = self.task_spec.obs_layout
        super().__init__(
            num_envs=self.n_envs * self.n_agents,
            observation_space=observation_space(self.task_spec.obs_dim),
            action_space=action_space(3),
        )
        self._first_seed = seed
        self._actions: np.ndarray | None = None
        self._started = False  # step before the first reset() is an error
        self._clipped = np.empty((self.n_envs, self.n_agents, 3))  # scratch of batch._advance
        self._reward = np.empty((self.n_envs, self.n_agents))
        self._reason = np.empty(self.n_envs, np.int64)
        self._env_of_entry = np.repeat(np.arange(self.n_envs), self.n_agents)  # (B * N,)
        self._t_start = time.time()
        self._renderer = LazyRenderer(self.config, "rgb_array", check=False)

    # --- the VecEnv protocol ------------------------------------------------------------
    def reset(self) -> np.ndarray:
        seed = self._seeds[0] if self._seeds[0] is not None else self._first_seed
        self._first_seed = None
        obs = self.batch.reset(seed)
        self._reset_seeds()
        self._reset_options()
        if not self._started:
            self._t_start = time.time()
        self._started = True
        return self._entries(obs)

    def step_async(self, actions: np.ndarray) -> None:
        """Take the actions (B * N, 3) of the next step. A wrong dtype or shape raises
        ValueError here; a NaN or inf raises it from step_wait, with nothing changed."""
        if not self._started:
            raise RuntimeError("step() called before reset()")
        # NaN or inf: ValueError from step_wait, whose batch step refuses it unchanged
        self._actions = as_action_array(actions, (self.num_envs, 3), "actions", finite=False)

    def step_wait(self):
        if self._actions is None:
            raise RuntimeError("step_wait() without step_async(actions)")
        B, N = self.n_envs, self.n_agents
        reward, reason = self._reward, self._reason  # kept from step to step, never handed out
        actions, self._actions = self._actions.reshape(B, N, 3), None
        # dtype, shape and layout checked by as_action_array; NaN or inf: ValueError here
        rewards = np.empty(self.num_envs, np.float32)  # the kernel rounds them
        obs, n_ended = self.batch._advance(actions, self._clipped, reward, reason, rewards)
        infos: list[dict[str, Any]] = [{} for _ in range(self.num_envs)]
        if not n_ended:  # most steps: a new all-False dones, no lookups
            return self._entries(obs), rewards, np.zeros(self.num_envs, bool), infos
        out = BatchStep.of_reasons(obs, reward, reason, self._clipped)
        ended = out.terminated | out.truncated  # (B,)
        dones = ended[self._env_of_entry]  # (B * N,): an index costs less than np.repeat
        self._fill_ended(infos, out, ended, self._entries(obs))
        return self._entries(self.batch.autoreset(out, ended)), rewards, dones, infos

    def close(self) -> None:
        self._renderer.close()

    def get_attr(self, attr_name: str, indices: VecEnvIndices = None) -> list[Any]:
        """All entries share one simulation: its attribute, once per entry."""
        value = getattr(self, attr_name)
        return [value for _ in self._get_indices(indices)]

    def set_attr(self, attr_name: str, value: Any, indices: VecEnvIndices = None) -> None:
        if indices is not None and len(list(self._get_indices(indices))) != self.num_envs:
            raise ValueError("set_attr: the entries share one simulation; set all or none")
        setattr(self, attr_name, value)

    def env_method(
        self, method_name: str, *method_args, indices: VecEnvIndices = None, **method_kwargs
    ) -> list[Any]:
        result = getattr(self, method_name)(*method_args, **method_kwargs)
        return [result for _ in self._get_indices(indices)]

    def env_is_wrapped(self, wrapper_class: type, indices: VecEnvIndices = None) -> list[bool]:
        """True for Monitor only: the entries report its episode statistics themselves."""
        wrapped = issubclass(wrapper_class, Monitor)
        return [wrapped for _ in self._get_indices(indices)]

    def get_images(self) -> Sequence[np.ndarray | None]:
        return [self._renderer.draw(self.batch.sim, env_index=0)]

    # --- helpers ------------------------------------------------------------------------
    def _fill_ended(self, infos: list, out, ended: np.ndarray, obs: np.ndarray) -> None:
        """The info dict of every entry of an ended environment: its terminal observation,
        whether the episode was cut by the time limit, the termination code and Monitor's
        episode statistics. The ended entries' observations are copied out in one gather;
        each dict holds its own row of that copy (no two entries share a row, and nothing
        the env writes later reaches it). Python scalars come from tolist()."""
        N = self.n_agents
        rows = np.flatnonzero(ended)
        entries = (rows[:, None] * N + np.arange(N)).reshape(-1)
        terminal = obs[entries]  # a copy: fancy indexing
        bootstrap = np.repeat((out.truncated & ~out.terminated)[rows], N).tolist()
        codes = np.repeat(out.reason[rows], N).tolist()
        returns = self.batch.episode_return.reshape(-1)[entries].tolist()
        lengths = np.repeat(self.batch.sim.steps[rows], N).tolist()
        elapsed = round(time.time() - self._t_start, 6)
        for i, k in enumerate(entries.tolist()):
            infos[k] = {
                "terminal_observation": terminal[i],
                "TimeLimit.truncated": bootstrap[i],
                "termination_code": codes[i],
                "episode": {"r": returns[i], "l": lengths[i], "t": elapsed},
            }

    def _entries(self, obs: np.ndarray) -> np.ndarray:
        """(B, N, obs_dim) -> (B * N, obs_dim), environment-major."""
        return obs.reshape(self.num_envs, -1)
