"""Bai & Wen (2010), law (11), with the true payload mass: the oracle reference."""

from __future__ import annotations

import numpy as np

from calt_env.baselines.gains import DEFAULT_FORCE_GAIN, DEFAULT_VELOCITY_GAIN
from calt_env.checks import float_array
from calt_env.policy import force_feedback_action
from calt_env.task import TaskSpec

# Gains tried by tune_gain_on_reward: a log grid around each level's default.
GAIN_GRID = {
    "velocity": tuple(np.geomspace(0.02, 2.0, 21)),  # K_i, m/(s N)
    "force": tuple(np.geomspace(10.0, 800.0, 21)),  # Gamma_i, N s/m
}


class KnownMassController:
    """f_i^d = (f_ix^d, f_iy^d, M_c g / N): each agent carries an equal share of the weight.

    Velocity mode: (54) x_i' = K_i (f_i^d - f_i) + v_d. Force mode: (11)
    F_i = -Gamma_i (x_i' - v_d) + f_i^d. `payload_mass` (kg) is the true mass, given by the
    caller, a scalar or one per environment (B,); that is what makes this an oracle.
    `gain` is K_i or Gamma_i (scalar or (N,)); None picks the default of the action mode.
    """

    def __init__(self, payload_mass: float | np.ndarray, gain: float | np.ndarray | None = None):
        self.payload_mass = float_array("payload_mass", payload_mass)  # "0.5" is refused
        if self.payload_mass.ndim > 1:
            raise ValueError(
                f"payload_mass: expected a scalar or one mass per environment (B,), got shape "
                f"{self.payload_mass.shape}"
            )
        if np.any(self.payload_mass <= 0.0) or not np.all(np.isfinite(self.payload_mass)):
            raise ValueError(f"payload_mass: must be finite and > 0 kg, got {payload_mass!r}")
        self.gain = gain
        self.spec: TaskSpec | None = None

    def reset(self, spec: TaskSpec, n_envs: int, seed: int | None = None) -> None:
        self.spec = spec
        if self.payload_mass.ndim == 1 and self.payload_mass.shape != (n_envs,):
            raise ValueError(
                f"payload_mass: expected a scalar or shape ({n_envs},), got "
                f"{self.payload_mass.shape}"
            )

    def act(self, obs: np.ndarray) -> np.ndarray:
        if self.spec is None:
            raise RuntimeError("KnownMassController.act() before reset(spec, ...)")
        spec = self.spec
        share = self.payload_mass * spec.gravity / spec.n_agents  # () or (B,)
        z = share[..., None] if share.ndim else share
        return force_feedback_action(obs, spec, z, _gain(self.gain, spec))


def _gain(gain, spec: TaskSpec):
    if gain is None:
        return DEFAULT_VELOCITY_GAIN if spec.action_mode == "velocity" else DEFAULT_FORCE_GAIN
    gain = np.asarray(gain, dtype=float)
    if np.any(gain <= 0.0) or not np.all(np.isfinite(gain)):
        raise ValueError(f"gain: must be finite and > 0, got {gain!r}")
    return gain


def tune_gain_on_reward(
    scenario, seed: int, episodes: int = 32, grid: tuple[float, ...] | None = None, **overrides
) -> tuple[float, dict[float, float]]:
    """The gain of KnownMassController with the highest mean return on `episodes` seeded
    episodes of the scenario (a reference tuned on the benchmark's own reward, as a learner
    would be), and every gain's mean return. Tune on validation episodes, never on the test
    episodes a table reports. grid: gains to try (default GAIN_GRID of the action mode).
    Returns (best gain, {gain: mean return})."""
    from calt_env import scenarios
    from calt_env.evaluation import episode_masses, metrics, rollout

    config = scenarios.make(scenario, **overrides)
    masses = episode_masses(config, seed, episodes)
    grid = GAIN_GRID[config.action_mode] if grid is None else grid
    returns = {}
    for gain in grid:
        record = rollout(KnownMassController(masses, gain=gain), config, seed=seed, n_envs=episodes)
        returns[float(gain)] = float(metrics(record)["return"].mean())
    best = max(returns, key=returns.__getitem__)
    return best, returns
