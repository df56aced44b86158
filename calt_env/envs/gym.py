"""Gymnasium single-learner views of the transport task, single and vectorized.

A *view* says how one learner sees the (B, N) batch:
  - `CentralizedView`: one agent controls all N arms; observations and actions concatenated.
  - `PartnerView`: one learning arm (am_0); the other arms run a scripted partner policy
    (the registered PartnerTransport-v0 supplies the paper's AdaptiveController, see
    calt_env.registration; constructed here, the view needs one).
`TransportGymEnv` (gym.Env, B = 1) and `TransportVectorEnv` (gymnasium VectorEnv over the
batched simulation, no copies of the env) both drive a `TransportBatch` through a view.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from calt_env.batch import BatchStep, TransportBatch
from calt_env.checks import integer
from calt_env.config import TransportConfig
from calt_env.envs.info import state_info
from calt_env.envs.validation import as_action_array
from calt_env.policy import Policy
from calt_env.render import LazyRenderer, validate_render_mode
from calt_env.task import MAX_STEPS, REASONS, TaskSpec, action_space, observation_space


class CentralizedView:
    """One learner for all N arms: obs (B, N * obs_dim), action (B, 3 N), mean reward."""

    def __init__(self, spec: TaskSpec) -> None:
        self.spec = spec
        self.obs_dim = spec.n_agents * spec.obs_dim
        self.act_dim = spec.n_agents * 3

    def reset(self, n_envs: int, seed: int | None) -> None:
        pass

    def reset_envs(self, mask: np.ndarray) -> None:
        pass

    def observe(self, obs: np.ndarray) -> np.ndarray:
        return obs.reshape(obs.shape[0], -1)

    def actions(self, learner: np.ndarray, obs: np.ndarray) -> np.ndarray:
        return learner.reshape(learner.shape[0], self.spec.n_agents, 3)

    def reward(self, reward: np.ndarray) -> np.ndarray:
        """The mean of the agents' rewards (B,), added agent by agent: numpy's mean over the
        short last axis of (B, N) runs its inner loop once per row, which took 0.39 ms at
        B = 16384 here against 0.04 ms for N whole-column additions (the same sums, in the
        same order below N = 8)."""
        total = reward[:, 0].copy()
        for agent in range(1, reward.shape[1]):
            total += reward[:, agent]
        return total / reward.shape[1]


class PartnerView:
    """Arm `learner` (default am_0) learns; the others follow `partner` (a batched Policy)."""

    def __init__(self, spec: TaskSpec, partner: Policy, learner: int = 0) -> None:
        if not 0 <= learner < spec.n_agents:
            raise ValueError(f"learner: must be in 0..{spec.n_agents - 1}, got {learner}")
        self.spec, self.partner, self.learner = spec, partner, learner
        self.obs_dim, self.act_dim = spec.obs_dim, 3

    def reset(self, n_envs: int, seed: int | None) -> None:
        self.partner.reset(self.spec, n_envs=n_envs, seed=seed)

    def reset_envs(self, mask: np.ndarray) -> None:
        if hasattr(self.partner, "reset_envs"):
            self.partner.reset_envs(mask)
        else:  # a stateless partner: nothing to restart
            pass

    def observe(self, obs: np.ndarray) -> np.ndarray:
        return obs[:, self.learner]

    def actions(self, learner: np.ndarray, obs: np.ndarray) -> np.ndarray:
        action = np.array(self.partner.act(obs), dtype=float)  # (B, N, 3)
        action[:, self.learner] = learner
        return action

    def reward(self, reward: np.ndarray) -> np.ndarray:
        return reward[:, self.learner]


def make_view(kind: str, spec: TaskSpec, partner: Policy | None = None):
    if kind == "centralized":
        if partner is not None:
            raise ValueError("partner: only the partner view takes a partner policy")
        return CentralizedView(spec)
    if kind == "partner":
        if partner is None:
            raise ValueError(
                "partner: the partner view needs a partner policy (gymnasium.make of "
                "calt_env/PartnerTransport-v0 gives the paper's AdaptiveController, "
                "calt_env.baselines.adaptive)"
            )
        return PartnerView(spec, partner)
    raise ValueError(f"view: unknown kind {kind!r}; allowed: 'centralized', 'partner'")


def _step_info(batch: TransportBatch, out: BatchStep, b: int) -> dict[str, Any]:
    """Per-environment info: the PettingZoo infos' quantities (calt_env.envs.info), stacked
    over agents, and the agents' rewards (N,)."""
    state = state_info(batch.sim, b)
    rewards = out.reward[b].copy() if out is not None else np.zeros(batch.sim.q.shape[1])
    return {
        "termination_code": int(out.reason[b]) if out is not None else 0,
        "payload_velocity": state.pop("payload_velocity"),  # first: the order since v0
        **state,
        "agent_rewards": rewards,
    }


class TransportGymEnv(gym.Env):
    """Cooperative aerial transport as a single-learner Gymnasium env (one environment).

    ## Description
    See calt_env.TransportParallelEnv. `view="centralized"` (CooperativeTransport-v0): one
    agent controls all N arms. `view="partner"` (PartnerTransport-v0): the agent is am_0 and
    its partners run `partner`, any batched Policy (through gymnasium.make, the paper's
    AdaptiveController unless given; constructed directly, the partner view needs one).

    ## Observation
    Box(-OBS_LIMIT, OBS_LIMIT) with OBS_LIMIT = 1e6, float32 (finite bounds; observations
    saturate there). centralized: the N per-agent observations concatenated, shape
    (N obs_dim,), agent-major (`obs_layout` gives one agent's slices); partner: am_0's own
    (obs_dim,).

    ## Action
    centralized: Box(-1, 1, (3 N,)), agent-major; partner: Box(-1, 1, (3,)). Clipped.

    ## Rewards
    centralized: the mean of the agents' rewards; partner: am_0's reward.

    ## Episode end
    As the ParallelEnv: terminated on a limit or a non-finite state, truncated at max_steps.
    info["termination_code"] is the reason's code (0 while running), `termination_reasons`
    its names; the other info values report the raw state, NaN included on a non-finite
    step.
    The registered ids declare max_episode_steps = 200, paper-5.1's 2 s, and gymnasium.make
    wraps that TimeLimit around any scenario unless told otherwise: for paper-5.2 (600
    steps) pass `max_episode_steps=600`, or use `calt_env.make_gym(id, scenario)`, which
    passes the scenario's own max_steps.

    ## Arguments
    scenario, render_mode, view, partner, and any TransportConfig field.

    ## Version history
    v0: first release.
    """

    metadata = {"render_modes": ["rgb_array", "human"], "render_fps": 25}
    termination_reasons = REASONS  # code -> name of info["termination_code"]

    def __init__(
        self,
        scenario: str | TransportConfig = "paper-5.1",
        render_mode: str | None = None,
        view: str = "centralized",
        partner: Policy | None = None,
        **overrides: Any,
    ) -> None:
        validate_render_mode(render_mode, self.metadata["render_modes"])
        self.batch = TransportBatch.from_scenario(scenario, n_envs=1, **overrides)
        self.config = self.batch.config
        self.render_mode = render_mode
        self.task_spec = self.batch.spec
        self.obs_layout = self.task_spec.obs_layout
        self.view = make_view(view, self.task_spec, partner)
        self.observation_space = observation_space(self.view.obs_dim)
        self.action_space = action_space(self.view.act_dim)
        self._obs = np.zeros((1, self.config.n_agents, self.task_spec.obs_dim), np.float32)
        self._ended = True
        self._renderer = LazyRenderer(self.config, render_mode)

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        self._obs = self.batch.reset(seed)
        self.view.reset(1, seed)
        self._ended = False
        return self.view.observe(self._obs)[0], _step_info(self.batch, None, 0)

    def step(self, action: Any):
        if self._ended:
            raise RuntimeError("step() called with no episode running; call reset() first")
        learner = as_action_array(action, (self.view.act_dim,))[None]
        out = self.batch.step(self.view.actions(learner, self._obs))
        self._obs = out.obs
        terminated, truncated = bool(out.terminated[0]), bool(out.truncated[0])
        self._ended = terminated or truncated
        if self.render_mode == "human":
            self.render()
        return (
            self.view.observe(out.obs)[0],
            float(self.view.reward(out.reward)[0]),
            terminated,
            truncated,
            _step_info(self.batch, out, 0),
        )

    def render(self):
        return self._renderer.draw(self.batch.sim, env_index=0)

    def close(self) -> None:
        self._renderer.close()


class TransportVectorEnv(VectorEnv):
    """B environments of one task as a Gymnasium VectorEnv, backed by the batched simulation.

    Autoreset mode SAME_STEP: an environment that ends is reset within the same step();
    infos["final_obs"] (object array) and infos["_final_obs"] (mask) carry its last
    observation, and infos["final_info"] its info. Made by gymnasium.make_vec with the
    registered vector entry point, or directly. `max_episode_steps`, which make_vec fills
    in from the registration, truncates each environment at that step count, exactly as
    gymnasium.make's TimeLimit does; the scenario's own max_steps still applies too.
    `reset(seed=[s_0, ..., s_{B-1}])` seeds each environment on its own (Gymnasium's
    convention): environment b starts as TransportGymEnv.reset(seed=s_b) would; an int
    seeds the one Generator that all B environments draw from. infos["termination_code"]
    (B,) int64 codes; `termination_reasons[code]` names them.
    """

    metadata = {
        "render_modes": ["rgb_array"],
        "render_fps": 25,
        "autoreset_mode": AutoresetMode.SAME_STEP,
    }
    termination_reasons = REASONS  # code -> name of infos["termination_code"] (B,) int64

    def __init__(
        self,
        num_envs: int = 1,
        scenario: str | TransportConfig = "paper-5.1",
        view: str = "centralized",
        partner: Policy | None = None,
        max_episode_steps: int | None = None,
        render_mode: str | None = None,
        **overrides: Any,
    ) -> None:
        num_envs = integer("num_envs", num_envs, minimum=1)  # Gymnasium's name for n_envs
        if max_episode_steps is not None:
            max_episode_steps = integer("max_episode_steps", max_episode_steps, minimum=1)
        self.batch = TransportBatch.from_scenario(scenario, n_envs=int(num_envs), **overrides)
        self.config = self.batch.config
        self.max_episode_steps = max_episode_steps  # a TimeLimit, as gymnasium.make's
        self.num_envs = int(num_envs)
        self.render_mode = render_mode
        self.task_spec = self.batch.spec
        self.view = make_view(view, self.task_spec, partner)
        self.single_observation_space = observation_space(self.view.obs_dim)
        self.single_action_space = action_space(self.view.act_dim)
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self._obs = None
        self._renderer = LazyRenderer(self.config, "rgb_array" if render_mode else None)

    def reset(self, *, seed: int | list[int] | None = None, options: dict | None = None):
        self._obs = self.batch.reset(seed)
        self.view.reset(self.num_envs, None if isinstance(seed, list) else seed)
        return self.view.observe(self._obs), {}

    def step(self, actions: Any):
        if self._obs is None:
            raise RuntimeError("step() called before reset()")
        learner = as_action_array(actions, (self.num_envs, self.view.act_dim), "actions")
        out = self.batch.step(self.view.actions(learner, self._obs))
        terminated, truncated, reason = out.terminated.copy(), out.truncated.copy(), out.reason
        if self.max_episode_steps is not None:  # TimeLimit: truncated at the limit step,
            limit = self.batch.sim.steps >= self.max_episode_steps  # terminated or not
            truncated |= limit
            reason = np.where(limit & ~terminated, MAX_STEPS, reason)
        ended = terminated | truncated
        infos: dict[str, Any] = {  # the step's own fresh arrays; final_info copies them
            "termination_code": np.asarray(reason, dtype=np.int64),
            "agent_rewards": out.reward,
        }
        obs = out.obs
        if ended.any():
            final_obs = np.full(self.num_envs, None, dtype=object)
            final_info = {
                "termination_code": infos["termination_code"].copy(),
                "agent_rewards": infos["agent_rewards"].copy(),
            }
            last = self.view.observe(out.obs)
            for b in np.flatnonzero(ended):  # Gymnasium's layout: one array per ended env
                final_obs[b] = last[b]
            infos["final_obs"], infos["_final_obs"] = final_obs, ended.copy()
            infos["final_info"], infos["_final_info"] = final_info, ended.copy()
            obs = self.batch.autoreset(out, ended)
            self.view.reset_envs(ended)
        self._obs = obs
        return (
            self.view.observe(obs),
            self.view.reward(out.reward).astype(np.float64),
            terminated,
            truncated,
            infos,
        )

    def render(self):
        return self._renderer.draw(self.batch.sim, env_index=0)

    def close_extras(self, **kwargs: Any) -> None:
        # Gymnasium's VectorEnv.__del__ closes an instance whose __init__ raised (a bad
        # n_envs) too: it has no renderer then, and nothing to close.
        renderer = getattr(self, "_renderer", None)
        if renderer is not None:
            renderer.close()
