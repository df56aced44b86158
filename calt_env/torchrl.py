"""TorchRL: B environments of one scenario as one batched EnvBase, as torchrl's VmasEnv
presents VMAS.

| | |
| --- | --- |
| batch_size | (B,) = (num_envs,) |
| group_map | {"agents": ["am_0", ..., "am_{N-1}"]}: one group, PettingZoo's agent ids |
| ("agents", "observation") | (B, N, obs_dim) float32 in [-OBS_LIMIT, OBS_LIMIT] |
| ("agents", "action") | (B, N, 3) float32 in [-1, 1] |
| ("agents", "reward") | (B, N, 1) float32 |
| ("agents", "done" / "terminated" / "truncated") | (B, N, 1) bool |
| "done", "terminated", "truncated" | (B, 1) bool |
| "state" (return_state=True) | (B, 10 + 17 N) float32 |
| ("agents", "info", key) (infos=True) | (B, N, 3) or (B, N) float32 |

Needs torchrl and tensordict (`pip install "calt-env[torchrl]"`); `calt_env.torchrl_env`
checks for them and builds the env. This module imports torchrl on import: import it only
where it is used.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Bounded, Categorical, Composite, Unbounded
from torchrl.envs import EnvBase

from calt_env.batch import _TERMINATED, _TRUNCATED, TransportBatch
from calt_env.checks import flag, integer
from calt_env.config import TransportConfig
from calt_env.envs.info import SCALAR_INFOS, VECTOR_INFOS, state_info
from calt_env.envs.parallel import agent_names, batch_state
from calt_env.render import LazyRenderer, validate_render_mode
from calt_env.task import OBS_LIMIT, REASONS

GROUP = "agents"  # the one group's name, as VmasEnv and BenchMARL call it
ACTION_KEY = (GROUP, "action")
# The info keys (calt_env.envs.info): VECTOR_INFOS (B, N, 3), SCALAR_INFOS (B, N) here.
_CPU = torch.device("cpu")
# The constructor without its checks (tensordict >= 0.5 has it; torchrl uses it itself).
_NEW_UNSAFE = getattr(TensorDict, "_new_unsafe", None)


class TransportTorchEnv(EnvBase):
    """N aerial manipulators carrying one payload, B environments at once, as a TorchRL env.

    ## Description
    The task of calt_env.parallel_env (observation, action, reward, episode end: see
    TransportParallelEnv), stepped for all B environments by one TransportBatch: one
    group "agents" of N agents, PettingZoo's ids am_0 ... am_{N-1}, every agent's entries
    in one (B, N, ...) tensor, as torchrl's VmasEnv gives VMAS. All agents of an
    environment end together, so an agent's done flags equal its environment's.

    ## Keys
    | key | shape, dtype | meaning |
    | --- | --- | --- |
    | ("agents", "observation") | (B, N, obs_dim) float32 | local observation (below) |
    | ("agents", "action") | (B, N, 3) float32 | in [-1, 1], clipped (below) |
    | ("agents", "reward") | (B, N, 1) float32 | per agent (TransportTask) |
    | ("agents", flag) | (B, N, 1) bool | the environment's flags, per agent |
    | flag: "done", "terminated", "truncated" | (B, 1) bool | done = terminated or truncated |
    | "state" | (B, 10 + 17 N) float32 | return_state=True: batch_state |
    | ("agents", "info", key) | (B, N, 3) float32 | infos=True: VECTOR_INFOS |
    | ("agents", "info", key) | (B, N) float32 | infos=True: SCALAR_INFOS |

    Observation: end-effector velocity (3, m/s), contact force (3, N), v_d(t) (3, m/s),
    squeeze setpoint (2, N), then the optional fields; `obs_layout` names the slices.
    Action: times v_max, an end-effector velocity command in m/s (action_mode "velocity"),
    or times f_max, a force in N ("force"). terminated: a limit was hit (deformation,
    collision, roll, a non-finite state); truncated: max_steps. State: what
    ParallelEnv.state() gives for each environment (payload position and velocity, v_d, t,
    then every agent's q, end-effector position, velocity and contact force). Infos:
    end_effector_position m, payload_velocity m/s, contact_force N, deformation m,
    jacobian_condition, termination_code (a code of `termination_reasons`, 0 while
    running): the keys and shapes TorchRL's PettingZooWrapper gives for the ParallelEnv,
    with the batch dimension in front. State and infos are computed only when asked for.

    ## Resets and seeds
    `reset()` with a `"_reset"` mask (B, 1) or (B,) (or ("agents", "_reset") (B, N, 1)),
    as `step_and_maybe_reset` and the collectors pass it, starts new episodes in the masked
    environments only: the others' state and observations stay as they were, bit for bit.
    Every environment draws its resets from a Generator of its own. `set_seed(seed)` (or
    `seed=` here, or `reset(seed=seed)`) seeds environment b's with seed + b, so that from
    the next reset on environment b runs as `calt_env.parallel_env(...)` reset with
    seed + b would, its later episodes too (its own stream, whatever the other environments
    do). Sensor noise (force_noise > 0, the "randomized" scenario) is drawn at each step
    from one Generator shared by the batch (seeded with the whole sequence of seeds): this
    bit-identity with single environments holds for noise-free scenarios; with noise, the
    episodes are reproducible from the seed but not those of single environments.

    ## Arguments
    | argument | type | default | meaning |
    | --- | --- | --- | --- |
    | scenario | str or TransportConfig | "paper-5.1" | a name of calt_env.scenarios.names() |
    | num_envs | int >= 1 | 1 | B |
    | device | torch device | "cpu" | where the tensors go (the simulation runs on the CPU) |
    | return_state | bool | False | add "state" |
    | infos | bool | False | add ("agents", "info", ...) |
    | seed | int >= 0 or None | None | set_seed(seed) at construction |
    | render_mode | None or "rgb_array" | None | render() draws environment 0 |
    | **overrides | | | TransportConfig fields, e.g. n_agents=4, max_steps=100 |

    A bad value raises ValueError naming the field; so does an action of another shape
    than (B, N, 3) at `step`, or a NaN or inf in it (with nothing changed).

    ## Example
    >>> from calt_env.torchrl import TransportTorchEnv
    >>> env = TransportTorchEnv("ring", num_envs=8, n_agents=4, seed=0)
    >>> data = env.rollout(100, break_when_any_done=False)   # random actions, auto-resets
    >>> data["next", "agents", "observation"].shape
    torch.Size([8, 100, 4, 11])
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 25}
    termination_reasons = REASONS  # code -> name of ("agents", "info", "termination_code")
    batch_locked = True

    def __init__(
        self,
        scenario: str | TransportConfig = "paper-5.1",
        num_envs: int = 1,
        *,
        device: Any = "cpu",
        return_state: bool = False,
        infos: bool = False,
        seed: int | None = None,
        render_mode: str | None = None,
        **overrides: Any,
    ) -> None:
        B = integer("num_envs", num_envs, minimum=1)
        return_state, infos = flag("return_state", return_state), flag("infos", infos)
        validate_render_mode(render_mode, self.metadata["render_modes"])
        batch = TransportBatch.from_scenario(scenario, n_envs=B, **overrides)
        config = batch.config
        device = torch.device("cpu" if device is None else device)
        super().__init__(device=device, batch_size=torch.Size([B]))
        self.config = config
        self.batch = batch
        self.task_spec = self.batch.spec
        self.obs_layout = self.task_spec.obs_layout
        self.num_envs, self.n_agents = B, config.n_agents
        self.agent_names = agent_names(config.n_agents)
        self.group_map = {GROUP: list(self.agent_names)}
        self.return_state, self.infos = return_state, infos
        self.render_mode = render_mode
        self._renderer = LazyRenderer(config, render_mode)
        self._make_specs()
        N = config.n_agents
        self._action_shape = torch.Size([B, N, 3])
        self._agent_batch = torch.Size([B, N])
        self._on_cpu = self.device.type == "cpu"
        # Kept from step to step, never handed out (the batch's step scratch, as in vec.py).
        self._action = np.empty((B, N, 3))
        self._clipped = np.empty((B, N, 3))
        self._reward = np.empty((B, N))
        self._reason = np.empty(B, np.int64)
        # The observations of the last step or reset (B, N, obs_dim), None before the first
        # reset: the rows a partial reset keeps. Each is a new array, shared with the tensor
        # handed out, and never written once handed out.
        self._obs: np.ndarray | None = None
        self._rngs: list[np.random.Generator] = []
        self._seed_generators(None if seed is None else integer("seed", seed, minimum=0))

    # --- specs --------------------------------------------------------------------------
    def _make_specs(self) -> None:
        B, N, D = self.num_envs, self.n_agents, self.task_spec.obs_dim
        device, f32 = self.device, torch.float32
        agents = Composite(
            observation=Bounded(-OBS_LIMIT, OBS_LIMIT, (B, N, D), device=device, dtype=f32),
            shape=(B, N),
            device=device,
        )
        if self.infos:
            fields = {k: Unbounded((B, N, 3), device=device, dtype=f32) for k in VECTOR_INFOS}
            fields |= {k: Unbounded((B, N), device=device, dtype=f32) for k in SCALAR_INFOS}
            agents["info"] = Composite(fields, shape=(B, N), device=device)
        observation = Composite({GROUP: agents}, shape=(B,), device=device)
        if self.return_state:
            width = 10 + 17 * N
            observation["state"] = Bounded(-OBS_LIMIT, OBS_LIMIT, (B, width), device=device,
                                           dtype=f32)  # fmt: skip
        self.full_observation_spec = observation
        action = Bounded(-1.0, 1.0, (B, N, 3), device=device, dtype=f32)
        self.full_action_spec = Composite(
            {GROUP: Composite(action=action, shape=(B, N), device=device)},
            shape=(B,),
            device=device,
        )
        reward = Unbounded((B, N, 1), device=device, dtype=f32)
        self.full_reward_spec = Composite(
            {GROUP: Composite(reward=reward, shape=(B, N), device=device)},
            shape=(B,),
            device=device,
        )

        def flags(shape: tuple[int, ...]) -> dict:
            return {
                k: Categorical(2, shape, device=device, dtype=torch.bool)
                for k in ("done", "terminated", "truncated")
            }

        self.full_done_spec = Composite(
            {**flags((B, 1)), GROUP: Composite(flags((B, N, 1)), shape=(B, N), device=device)},
            shape=(B,),
            device=device,
        )

    # --- seeds --------------------------------------------------------------------------
    def _set_seed(self, seed: int | None) -> None:
        """Seed environment b's Generator with seed + b (None: fresh entropy); the new
        streams start at the next reset."""
        self._seed_generators(None if seed is None else integer("seed", seed, minimum=0))

    def _seed_generators(self, seed: int | None) -> None:
        B = self.num_envs
        if seed is None:
            self._rngs = [np.random.default_rng(s) for s in np.random.SeedSequence().spawn(B)]
            self.batch.rng = np.random.default_rng()
            return
        seeds = [seed + b for b in range(B)]
        self._rngs = [np.random.default_rng(s) for s in seeds]
        # the sensor noise's, as TransportBatch.reset(seed=list) seeds it
        self.batch.rng = np.random.default_rng(seeds)

    # --- episode ------------------------------------------------------------------------
    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs: Any) -> TensorDictBase:
        seed = kwargs.pop("seed", None)
        if seed is not None:
            self._seed_generators(integer("seed", seed, minimum=0))
        return self._restart(self._rows_to_reset(tensordict))

    def maybe_reset(self, tensordict: TensorDictBase) -> TensorDictBase:
        """EnvBase.maybe_reset's contract: the environments whose "done" is set in
        `tensordict` (step_mdp's output of this env's step, as step_and_maybe_reset passes
        it) start new episodes, the others keep their entries; returns `tensordict`.

        TorchRL's generic path writes a "_reset" mask, calls reset() and merges its output
        into `tensordict` with a masked `where` over every entry. This env's reset output
        already holds every environment's entries (the running ones' unchanged, bit for
        bit), so here it replaces them: the same entries as the merge gives (entries the reset
        does not give, such as the action, are 0 in the restarted rows, as the merge pads
        them), without the merge's pass over every entry. Under a TransformedEnv, TorchRL's
        own path runs (the transforms see the reset).
        """
        done = tensordict.get("done", None)
        if done is None or tuple(done.shape) != (self.num_envs, 1):
            return super().maybe_reset(tensordict)
        rows = self._masked_rows(done)
        if rows.size == 0:
            return tensordict
        if rows.size == self.num_envs:
            return tensordict.update(self._restart(None))
        fresh = self._restart(rows)
        # What the merge pads: entries the reset does not give (the action) are 0 in the
        # restarted rows, here in new tensors rather than written into the given ones.
        index, given = torch.from_numpy(rows).to(self.device), set(fresh.keys(True, True))
        for key in tensordict.keys(True, True):
            if key not in given:
                value = tensordict.get(key)
                if isinstance(value, torch.Tensor):
                    tensordict.set(key, value.index_fill(0, index, 0))
        return tensordict.update(fresh)

    def _restart(self, rows: np.ndarray | None) -> TensorDictBase:
        """New episodes in the environments rows (n,) (None: all); the reset tensordict of
        every environment, the others' entries as they were."""
        if rows is None or self._obs is None:
            rows = np.arange(self.num_envs)
            obs = np.empty((self.num_envs, self.n_agents, self.task_spec.obs_dim), np.float32)
        else:
            obs = self._obs.copy()  # the rows kept; the copy handed out is never written
        sim, task, rngs = self.batch.sim, self.batch.task, self._rngs
        # each environment draws from its own Generator, as a single env's reset would
        sim.reset_each([rngs[b] for b in rows], rows)
        if task.has_noise:  # the first observation's sensor noise, from the same streams
            for b in rows:
                task.observe(sim, rngs[b], np.array([b]), out=obs)
        else:  # nothing drawn
            task.observe(sim, self.batch.rng, rows, out=obs)
        self._obs = obs
        code = np.zeros(self.num_envs, np.int64) if self.infos else None
        return self._output(obs, None, *self._no_flags(), code)

    def _no_flags(self) -> tuple[torch.Tensor, torch.Tensor]:
        """All-False done / terminated / truncated, (3, B, 1) and (3, B, N, 1) bool: new
        tensors each time (a consumer may write into the ones it was given)."""
        B, N = self.num_envs, self.n_agents
        return torch.zeros((3, B, 1), dtype=torch.bool), torch.zeros((3, B, N, 1), dtype=torch.bool)

    def _rows_to_reset(self, tensordict: TensorDictBase | None) -> np.ndarray | None:
        """The environments a `"_reset"` (or ("agents", "_reset")) entry asks to reset,
        (n,) indices; None for all (no entry, or all True)."""
        if tensordict is None:
            return None
        reset = tensordict.get("_reset", None)
        if reset is None:
            reset = tensordict.get((GROUP, "_reset"), None)
            if reset is None:
                return None
        rows = self._masked_rows(reset)
        return None if rows.size == self.num_envs else rows

    def _masked_rows(self, mask: torch.Tensor) -> np.ndarray:
        """The environments (n,) whose entries of a bool mask (B, ...) hold any True."""
        return np.flatnonzero(mask.detach().cpu().numpy().reshape(self.num_envs, -1).any(-1))

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        action = tensordict.get(ACTION_KEY, None)
        if action is None:
            raise ValueError(f"action: the input has no {ACTION_KEY} entry")
        if action.shape != self._action_shape:
            raise ValueError(
                f"action: expected {ACTION_KEY} of shape {tuple(self._action_shape)}, got"
                f" {tuple(action.shape)}"
            )
        if self._obs is None:
            raise RuntimeError("step() called before reset()")
        partial = tensordict.get("_step", None)
        if partial is not None and not partial.all():
            raise ValueError("_step: every environment steps at once (no partial steps)")
        np.copyto(self._action, action.detach().cpu().numpy())
        B, N = self.num_envs, self.n_agents
        reward32 = np.empty(B * N, np.float32)  # handed out: a new one at every step
        # NaN or inf: ValueError, with nothing changed (TransportBatch._advance)
        obs, n_ended = self.batch._advance(
            self._action, self._clipped, self._reward, self._reason, reward32
        )
        self._obs = obs
        if n_ended:
            terminated, truncated = _TERMINATED[self._reason], _TRUNCATED[self._reason]
            flags = torch.from_numpy(np.stack([terminated | truncated, terminated, truncated]))
            env_flags = flags.unsqueeze(-1)  # (3, B, 1)
            agent_flags = env_flags.unsqueeze(-1).expand(3, B, N, 1).contiguous()
        else:
            env_flags, agent_flags = self._no_flags()
        code = self._reason if self.infos else None
        return self._output(obs, reward32, env_flags, agent_flags, code)

    def _output(
        self,
        obs: np.ndarray,
        reward32: np.ndarray | None,
        env_flags: torch.Tensor,
        agent_flags: torch.Tensor,
        code: np.ndarray | None,
    ) -> TensorDictBase:
        """The tensordict of a step (reward32 (B * N,) float32) or a reset (None): flags
        (3, B, 1) and (3, B, N, 1) bool, done / terminated / truncated; code (B,) the
        termination codes of the infos (None: no infos)."""
        B, N = self.num_envs, self.n_agents
        agents = {
            "observation": torch.from_numpy(obs),
            "done": agent_flags[0],
            "terminated": agent_flags[1],
            "truncated": agent_flags[2],
        }
        if reward32 is not None:
            agents["reward"] = torch.from_numpy(reward32).view(B, N, 1)
        if code is not None:
            agents["info"] = self._tensordict(self._info_arrays(code), self._agent_batch)
        source = {
            GROUP: self._tensordict(agents, self._agent_batch),
            "done": env_flags[0],
            "terminated": env_flags[1],
            "truncated": env_flags[2],
        }
        if self.return_state:
            source["state"] = torch.from_numpy(batch_state(self.batch.sim))
        out = self._tensordict(source, self.batch_size)
        return out if self._on_cpu else out.to(self.device)

    def _tensordict(self, source: dict, batch_size: torch.Size) -> TensorDictBase:
        """A TensorDict of CPU tensors of the right shapes, on the CPU, without the
        constructor's checks where tensordict offers that (as torchrl's own helpers do: a
        third of the constructor's time)."""
        if _NEW_UNSAFE is not None:
            return _NEW_UNSAFE(source, batch_size=batch_size, device=_CPU)
        return TensorDict(source, batch_size=batch_size, device=_CPU)

    def _info_arrays(self, code: np.ndarray) -> dict[str, torch.Tensor]:
        """The ParallelEnv's infos of every environment and agent, float32 tensors (new
        arrays): (B, N, 3) for VECTOR_INFOS, (B, N) for SCALAR_INFOS; code (B,)."""
        B, N = self.num_envs, self.n_agents
        info = state_info(self.batch.sim, dtype=np.float32)  # (B, N, 3), (B, 3), (B, N)
        info["payload_velocity"] = np.broadcast_to(
            info["payload_velocity"][:, None], (B, N, 3)
        ).copy()
        info["termination_code"] = np.broadcast_to(code[:, None], (B, N)).astype(np.float32)
        return {key: torch.from_numpy(value) for key, value in info.items()}

    # --- rendering ----------------------------------------------------------------------
    def render(self) -> np.ndarray | None:
        """Environment 0 as an (H, W, 3) uint8 array (render_mode "rgb_array"), else None."""
        return self._renderer.draw(self.batch.sim, env_index=0)

    def close(self, *, raise_if_closed: bool = True) -> None:
        renderer = self.__dict__.get("_renderer")
        if renderer is not None:
            renderer.close()
        super().close(raise_if_closed=raise_if_closed)

    def __repr__(self) -> str:
        return (
            f"{type(self).__name__}(num_envs={self.num_envs}, n_agents={self.n_agents},"
            f" batch_size={self.batch_size}, device={self.device})"
        )
