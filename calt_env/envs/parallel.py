"""PettingZoo ParallelEnv over the batched simulation with B = 1."""

from __future__ import annotations

from typing import Any

import numpy as np
from gymnasium import spaces
from pettingzoo import ParallelEnv

from calt_env.batch import TransportBatch
from calt_env.config import TransportConfig
from calt_env.envs.info import INFO_KEYS as INFO_KEYS  # the keys of infos[agent]
from calt_env.envs.info import agent_infos
from calt_env.envs.validation import as_action_array
from calt_env.render import LazyRenderer, validate_render_mode
from calt_env.task import OBS_LIMIT, REASONS, TaskSpec, action_space, observation_space


def agent_names(n_agents: int) -> list[str]:
    """Agent ids "am_0" ... "am_{N-1}"."""
    return [f"am_{i}" for i in range(n_agents)]


def validate_actions(actions: Any, agents: list[str]) -> np.ndarray:
    """Stack a dict of per-agent actions into (N, 3) float64, or raise ValueError.

    Missing or unknown agent keys, a wrong shape, or a NaN / inf value each raise a
    ValueError that names the agent. Values are not clipped here.
    """
    if not isinstance(actions, dict):
        raise ValueError(
            f"actions: expected a dict keyed by agent id, got {type(actions).__name__}"
        )
    missing = [a for a in agents if a not in actions]
    unknown = [a for a in actions if a not in agents]
    if missing or unknown:
        raise ValueError(f"actions: missing agent(s) {missing}, unknown agent(s) {unknown}")
    return np.stack([as_action_array(actions[a], (3,), f"actions[{a!r}]") for a in agents])


class TransportParallelEnv(ParallelEnv):
    """N aerial manipulators carrying one flexible payload of unknown mass.

    ## Description
    Thapa, Bai & Acosta (IFAC 2018): each agent is a quadrotor with a 2-DOF arm whose
    end-effector holds the payload through a spring-like contact. The team must move the
    payload at the desired velocity v_d(t) while each agent regulates its squeeze force,
    without knowing the payload's mass or the contact stiffness.

    ## Observation
    Per agent, float32 in [-OBS_LIMIT, OBS_LIMIT], local only, in this order (`obs_layout`
    names the slices; the optional fields follow in the order listed):

    | field                   | size | unit | present when                     |
    |-------------------------|------|------|----------------------------------|
    | velocity                | 3    | m/s  | always (end-effector velocity)   |
    | contact_force           | 3    | N    | always (optional sensor noise)   |
    | desired_velocity        | 3    | m/s  | always (v_d(t))                  |
    | squeeze_setpoint        | 2    | N    | always ((f_x^d, f_y^d))          |
    | configuration           | 8    | m, rad | observe_configuration (q_i)    |
    | attitude                | 5    | rad  | observe_attitude (q_i[3:8])      |
    | time                    | 1    | s    | observe_time                     |
    | velocity_error_integral | 3    | m    | observe_velocity_error_integral  |

    ## Action
    Box(-1, 1, (3,), float32), clipped, scaled by v_max to an end-effector velocity command
    (action_mode "velocity") or by f_max to an applied force F_i (action_mode "force").

    ## Rewards
    Per agent: -(w_payload_velocity |x_c' - v_d|^2 + w_agent_velocity |x_i' - v_d|^2 +
    w_squeeze |f_i,xy - f_i^d|^2 + w_action |a_i|^2), clipped to [-max_step_cost, 0]. A
    terminating step k of max_steps T also costs max_step_cost (T - k + 1) +
    termination_penalty (10 and 100 by default): at least what the rest of the episode could
    cost at the reward floor, so that ending an episode early never pays.

    ## Episode end
    All agents together. Terminated when a deformation exceeds max_deformation, two
    quadrotors come closer than min_separation, a roll exceeds max_roll, or the state stops
    being finite; truncated after max_steps. infos[agent]["termination_code"] is its code (0
    while running; an int, so that every info value is numeric, as TorchRL's wrapper needs)
    and `env.termination_reasons[code]` its name. The other info values report the raw
    state: on the non_finite step they hold its NaN or inf (observations and state() never
    do: they read 0 there).

    ## Arguments
    scenario: a name from calt_env.scenarios.names() or a TransportConfig; render_mode:
    None, "rgb_array" or "human"; any TransportConfig field as a keyword override.

    ## Version history
    v0: first release.
    """

    termination_reasons = REASONS  # code -> name (None: running) of infos' termination_code
    metadata = {
        "render_modes": ["rgb_array", "human"],
        "name": "calt_env_transport_v0",
        "is_parallelizable": True,
        "render_fps": 25,
    }

    def __init__(
        self,
        scenario: str | TransportConfig = "paper-5.1",
        render_mode: str | None = None,
        **overrides: Any,
    ) -> None:
        validate_render_mode(render_mode, self.metadata["render_modes"])
        self.batch = TransportBatch.from_scenario(scenario, n_envs=1, **overrides)
        self.config = self.batch.config
        self.render_mode = render_mode
        self.sim = self.batch.sim
        self.task_spec: TaskSpec = self.batch.spec
        self.obs_layout: dict[str, slice] = self.task_spec.obs_layout
        self.possible_agents = agent_names(self.config.n_agents)
        self.agents: list[str] = []
        dim = self.task_spec.obs_dim
        self._observation_spaces = {a: observation_space(dim) for a in self.possible_agents}
        self._action_spaces = {a: action_space(3) for a in self.possible_agents}
        self.state_space = observation_space(self._state_dim())
        self._ended = True
        self._renderer = LazyRenderer(self.config, render_mode)
        self._action_buffer = np.zeros((1, self.config.n_agents, 3))

    # --- spaces -------------------------------------------------------------------------
    def observation_space(self, agent: str) -> spaces.Box:
        return self._observation_spaces[agent]

    def action_space(self, agent: str) -> spaces.Box:
        return self._action_spaces[agent]

    # --- episode ------------------------------------------------------------------------
    def reset(
        self, seed: int | None = None, options: dict | None = None
    ) -> tuple[dict[str, np.ndarray], dict[str, dict]]:
        obs = self.batch.reset(seed)[0]
        self.agents = list(self.possible_agents)
        self._ended = False
        return self._per_agent(obs), self._infos(0)

    def step(self, actions: dict[str, Any]) -> tuple[dict, dict, dict, dict, dict]:
        if self._ended:
            raise RuntimeError("step() called with no episode running; call reset() first")
        stacked = self._stack_actions(actions)
        try:
            out = self.batch.step(stacked)
        except ValueError as exc:  # a NaN or inf: name the agent (the fast path did not look)
            try:
                validate_actions(actions, self.possible_agents)
            except ValueError as named:
                raise named from None
            raise exc
        term, trunc = bool(out.terminated[0]), bool(out.truncated[0])
        agents = self.agents
        rewards = dict(zip(agents, out.reward[0].tolist()))
        terminations = dict.fromkeys(agents, term)
        truncations = dict.fromkeys(agents, trunc)
        infos = self._infos(int(out.reason[0]))
        observations = self._per_agent(out.obs[0])
        if term or trunc:
            self._ended = True
            self.agents = []
        if self.render_mode == "human":
            self.render()
        return observations, rewards, terminations, truncations, infos

    def _stack_actions(self, actions: Any) -> np.ndarray:
        """actions as (1, N, 3) float64. The common case (a dict of float arrays of shape
        (3,), one per agent) fills a reused buffer without checks: the step's kernel rejects
        NaN and inf itself. Anything else goes through validate_actions."""
        if type(actions) is dict and len(actions) == len(self.possible_agents):
            buffer = self._action_buffer
            for i, agent in enumerate(self.possible_agents):
                value = actions.get(agent)
                if type(value) is not np.ndarray or value.shape != (3,) or value.dtype.kind != "f":
                    break
                buffer[0, i] = value
            else:
                return buffer
        return validate_actions(actions, self.possible_agents)[None]

    # --- centralized critic -------------------------------------------------------------
    def _state_dim(self) -> int:
        return 3 + 3 + 3 + 1 + self.config.n_agents * (8 + 3 + 3 + 3)

    def state(self) -> np.ndarray:
        """Global state (float32) for a centralized critic: payload position and velocity,
        v_d, t, then every agent's q (8), end-effector position, velocity and contact force.
        Saturated at +-OBS_LIMIT like the observation; a non-finite entry reads 0."""
        return batch_state(self.sim)[0]

    # --- rendering ----------------------------------------------------------------------
    def render(self) -> np.ndarray | None:
        return self._renderer.draw(self.sim, env_index=0)

    def close(self) -> None:
        self._renderer.close()

    # --- helpers ------------------------------------------------------------------------
    def _per_agent(self, rows: np.ndarray) -> dict[str, np.ndarray]:
        return dict(zip(self.possible_agents, rows))

    def _infos(self, code: int) -> dict[str, dict]:
        """Per agent: fresh copies (rows of one copy per field), never views of the state."""
        return agent_infos(self.sim, 0, code, self.possible_agents)


def batch_state(sim) -> np.ndarray:
    """The global state of every environment of a TransportSim, (B, 10 + 17 N) float32: what
    ParallelEnv.state() returns for one (payload position and velocity, v_d, t, then every
    agent's q, end-effector position, velocity and contact force), saturated at +-OBS_LIMIT
    like the observation, a non-finite entry reading 0."""
    B = sim.q.shape[0]
    parts = [
        sim.payload_position,
        sim.payload_velocity,
        sim.desired_velocity(),
        sim.time[:, None],
        sim.q.reshape(B, -1),
        sim.ee_position.reshape(B, -1),
        sim.ee_velocity.reshape(B, -1),
        sim.contact_force.reshape(B, -1),
    ]
    state = np.concatenate(parts, axis=1)  # float64: saturate before float32 could overflow
    state = np.where(np.isfinite(state), np.clip(state, -OBS_LIMIT, OBS_LIMIT), 0.0)
    return state.astype(np.float32)
