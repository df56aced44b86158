"""The batched task engine that every API adapter shares: simulation + task + randomness.

`TransportBatch` turns normalized actions (B, N, 3) into observations, rewards and episode
ends for B environments at once. The PettingZoo env (B = 1), the Gymnasium envs, the SB3
VecEnv and the evaluation harness all drive this one object, so validation, clipping,
scaling and the order of observe / reward / terminate exist once.
"""

from __future__ import annotations

import os
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from calt_env import task_kernel
from calt_env.checks import integer
from calt_env.config import TransportConfig
from calt_env.kept import KeepsArrays
from calt_env.sim import TransportSim
from calt_env.task import MAX_STEPS, REASONS, TransportTask

# By reason code (calt_env.task.REASONS): whether the episode terminated, or was truncated.
# A lookup per step costs a third of what the comparisons it replaces did (0.6 against
# 2.4 us at B = 16), about 4 % of a make_vec_env step there.
_TERMINATED = np.array([0 < code < MAX_STEPS for code in range(len(REASONS))])
_TRUNCATED = np.array([code == MAX_STEPS for code in range(len(REASONS))])


@dataclass
class BatchStep:
    """The outcome of one step: obs (B, N, obs_dim) float32, reward (B, N), terminated and
    truncated (B,) bool, reason (B,) codes of calt_env.task.REASONS, action (B, N, 3) clipped."""

    obs: np.ndarray
    reward: np.ndarray
    terminated: np.ndarray
    truncated: np.ndarray
    reason: np.ndarray
    action: np.ndarray

    @classmethod
    def of_reasons(cls, obs, reward, reason, action) -> BatchStep:
        """The step whose terminated and truncated follow from its reason codes."""
        return cls(obs, reward, _TERMINATED[reason], _TRUNCATED[reason], reason, action)


NOT_FINITE = "action: contains NaN or inf"
_announced = False


def kernel_ready(layout_code: int) -> bool:
    """Whether the step kernel for this layout code (kernel.layout_code) is compiled in this
    process, or numba's on-disk cache holds step kernels (of some layout: its index is one
    file for all; True when numba's internals cannot tell: then nothing is announced)."""
    dispatcher = task_kernel.kernels(layout_code)[1]
    if dispatcher.signatures:
        return True
    try:
        return os.path.exists(dispatcher._cache._cache_file._index_path)
    except AttributeError:
        return True


def announce_first_compile(layout_code: int, stream=None) -> bool:
    """Print one line to stderr (once per process) when the step kernel for this layout code
    (kernel.layout_code) is not compiled yet, so that the first use's compile (tens of
    seconds) is not a silent wait. Returns whether it printed."""
    global _announced
    if _announced:
        return False
    _announced = True
    if kernel_ready(layout_code):
        return False
    print(
        "calt_env: compiling the simulation kernels on first use (about a minute of CPU, once; "
        "numba caches them for later runs)",
        file=stream or sys.stderr,
        flush=True,
    )
    return True


class TransportBatch(KeepsArrays):
    """B environments of one task, with the Generator that seeds them."""

    kept = frozenset({"episode_return", "_command"})  # the kernels' (kept.py)

    def __init__(self, config: TransportConfig, n_envs: int = 1) -> None:
        self.config = config
        self.sim = TransportSim(config, n_envs=n_envs)
        announce_first_compile(self.sim.layout_code)
        self.task = TransportTask(config)
        self.spec = self.task.spec
        self.n_envs = n_envs
        self.rng = np.random.default_rng()
        # The kernel's scratch for the physical command (B, N, 3): never handed out, so it
        # is kept from step to step (the outputs of a step are new arrays every time).
        self._command = np.empty((n_envs, config.n_agents, 3))
        self._obs_shape = (n_envs, config.n_agents, self.spec.obs_dim)
        # The kernel's scalars: action_scale, dt s and max_steps (the config is frozen).
        self._scalars = (float(config.action_scale), float(config.dt), int(config.max_steps))
        # The sum of each agent's float32-rounded rewards since its episode's first step,
        # (B, N): the kernel's; after a reset it holds the last episode's until a step.
        self.episode_return = np.zeros((n_envs, config.n_agents))
        self._reward32 = np.empty(n_envs * config.n_agents, np.float32)  # scratch
        # The serial step kernel's compiled code for this batch's argument types, called
        # without numba's dispatch (task_kernel.compiled_step), and what it was found for.
        self._direct = self._direct_sim = self._direct_task = None
        # see _advance: the step lets an agent go or draws noise before its kernel
        self._checks_first = config.failure_agent is not None or self.task.has_noise

    @classmethod
    def from_scenario(
        cls, scenario: str | TransportConfig, n_envs: int = 1, **overrides: Any
    ) -> TransportBatch:
        """The batch of B = n_envs environments of a scenario name (calt_env.scenarios) or a
        TransportConfig, with TransportConfig overrides: what every adapter starts from."""
        from calt_env import scenarios

        return cls(scenarios.make(scenario, **overrides), n_envs=n_envs)

    def __getstate__(self) -> dict:
        """Pickles without the compiled kernel (found again at the first step)."""
        state = self.__dict__.copy()
        state["_direct"] = state["_direct_sim"] = state["_direct_task"] = None
        return state

    def reset(
        self, seed: int | Sequence[int | None] | None = None, mask: np.ndarray | None = None
    ) -> np.ndarray:
        """Start new episodes (all, or where mask (B,) is True); a seed re-seeds the Generator.

        A sequence of B seeds follows Gymnasium's vector convention, one seed per
        environment: environment b starts exactly as a single environment reset with
        seed[b] would (None: drawn from the shared Generator), and the shared Generator that
        draws what follows (sensor noise, auto-resets) is seeded with the whole sequence.
        Returns the observations of every environment (B, N, obs_dim).
        """
        if isinstance(seed, (list, tuple, np.ndarray)):
            return self._reset_each(list(seed))
        if seed is not None:
            self.rng = np.random.default_rng(integer("seed", seed, minimum=0))
        self.sim.reset(self.rng, mask)
        return self.task.observe(self.sim, self.rng)

    def _reset_each(self, seeds: list) -> np.ndarray:
        if len(seeds) != self.n_envs:
            raise ValueError(
                f"seed: a list of seeds needs one per environment ({self.n_envs}), got {len(seeds)}"
            )
        for s in seeds:
            if s is not None:
                integer("seed", s, minimum=0)
        given = [int(s) for s in seeds if s is not None]
        self.rng = np.random.default_rng(given or None)
        obs = np.empty(self._obs_shape, np.float32)
        for b, s in enumerate(seeds):
            rng = self.rng if s is None else np.random.default_rng(int(s))
            mask = np.zeros(self.n_envs, dtype=bool)
            mask[b] = True
            self.sim.reset(rng, mask)
            self.task.observe(self.sim, rng, np.array([b]), out=obs)
        return obs

    def autoreset(self, out: BatchStep, ended: np.ndarray) -> np.ndarray:
        """Reset the environments where ended (B,) is True; observations (B, N, obs_dim) of
        every environment: fresh ones where reset, the step's own elsewhere (so a running
        environment keeps the sensor-noise sample its step drew)."""
        rows = np.flatnonzero(ended)
        self.sim.reset(self.rng, ended)
        return self.task.observe(self.sim, self.rng, rows, out=out.obs.copy())

    def step(self, action: np.ndarray) -> BatchStep:
        """Advance every environment under normalized actions (B, N, 3), clipped to [-1, 1].

        A NaN or inf raises ValueError before any integration, and before anything draws or
        changes; a wrong shape too. The whole step (physics, observation, reward,
        termination) is one call of the fused kernel of calt_env/task_kernel.py.
        """
        action = np.asarray(action, dtype=float)
        expected = (self.n_envs, self.config.n_agents, 3)
        if action.shape != expected:
            raise ValueError(f"action: expected shape {expected}, got {action.shape}")
        return self._step_checked(np.ascontiguousarray(action))

    def _step_checked(self, action: np.ndarray) -> BatchStep:
        """`step` of a C-contiguous float64 (B, N, 3) array (finiteness: see _advance)."""
        B, N = action.shape[:2]
        clipped = np.empty(action.shape)
        reward, reason = np.empty((B, N)), np.empty(B, np.int64)
        obs, _ = self._advance(action, clipped, reward, reason, self._reward32)
        return BatchStep.of_reasons(obs, reward, reason, clipped)

    def _advance(
        self,
        action: np.ndarray,
        clipped: np.ndarray,
        reward: np.ndarray,
        reason: np.ndarray,
        reward32: np.ndarray,
    ) -> tuple[np.ndarray, int]:
        """The step of a C-contiguous float64 action (B, N, 3) into the caller's arrays:
        clipped (B, N, 3), reward (B, N) float64, reason (B,) int64, reward32 (B * N,)
        float32 (the reward rounded, environment-major; episode_return sums it). Returns the new
        observations (B, N, obs_dim) float32 (a new array) and how many environments' episodes
        ended. ValueError, with nothing drawn or changed, where an entry of the action is
        not finite: the kernel refuses it before it writes anything, and where a step draws
        sensor noise or lets an agent go before the kernel, it is checked first. For the
        adapters that keep these arrays from step to step (the SB3 VecEnv: fewer calls per
        step). The types are a contract, not checked: an unthreaded batch hands them to
        the compiled kernel it found at its first step without numba's type checks, so an
        array of another dtype, rank or layout would be misread."""
        if self._checks_first and not task_kernel.all_finite_c64(action):
            raise ValueError(NOT_FINITE)
        sim = self.sim
        sim.apply_failure()
        v_d_next = sim.next_desired_velocity()
        noise = self.task.force_noise(self.rng, action.shape)
        obs = np.empty(self._obs_shape, np.float32)
        scale, dt, max_steps = self._scalars
        # The tuples at task_kernel's positions, INTEGRAL ... STEP_LIMIT and OBS ...
        # EPISODE_RETURN, written out (a tuple built per step by name would cost a
        # microsecond; tests/test_kernel_arguments.py holds the order to the positions).
        extra = (sim.velocity_error_integral, sim.attached_bytes, sim.desired_velocity_buffer(),
                 v_d_next, sim.time, sim.steps, noise, dt, max_steps)  # fmt: skip
        out = (obs, reward, reason, reward32, self.episode_return)
        task = self.task.kernel_arguments
        args = (action, scale, clipped, self._command, sim.physics_arguments(),
                sim.state_arrays(), sim.derived_arrays(), extra, task, out)  # fmt: skip
        # Every array here is this batch's, of types that never change (KeepsArrays, and
        # the callers' contract above), so the kernel found for them once serves every
        # step, while the simulation and the task's arguments are the ones it was found for.
        if self._direct_sim is sim and self._direct_task is task:
            ended = self._direct(*args)
        else:
            ended = task_kernel.step(*args, sim.layout_code)
            # None where the shape runs threaded: numba's dispatch then, at every step
            self._direct = task_kernel.compiled_step(sim.layout_code, args)
            self._direct_sim = self._direct_task = None
            if self._direct is not None:
                self._direct_sim, self._direct_task = sim, task
        if ended == task_kernel.REFUSED:
            raise ValueError(NOT_FINITE)
        sim.set_desired_velocity(v_d_next)
        return obs, ended
