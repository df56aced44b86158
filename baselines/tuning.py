"""Tuning the adaptive law on the benchmark's reward, as carefully as a learner is tuned.

The paper's Mhat_i(0) = 0.1 kg, gamma = (0.6, 0.4) and K = 0.1 m/(s N) were chosen for its own
0.5 kg payload; a benchmark that draws 0.2-2 kg, or four agents, and tunes every learner must
tune these too. `tune_adaptive_on_reward` searches the three on seeded (validation) episodes:

  1. Mhat_i(0) x gamma scale at the action mode's default gain (the paper's K, or Gamma = 80);
  2. the gain over the true-mass law's grid (known_mass.GAIN_GRID), at the best of 1;
  3. Mhat_i(0) x gamma scale again at the best gain.

Every candidate is scored by its mean return over the same episodes (the reward a learner
maximizes). About 150 rollouts of 32 episodes: a minute or two for a setting here.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from calt_env.baselines.adaptive import PAPER_INITIAL_ESTIMATE, AdaptiveController
from calt_env.baselines.gains import DEFAULT_FORCE_GAIN, DEFAULT_VELOCITY_GAIN, default_gamma
from calt_env.baselines.known_mass import GAIN_GRID

# Mhat_i(0) candidates, as fractions of the heaviest payload's per-agent share M_max / N
# (the paper's 0.1 kg is always tried too); gamma as factors on default_gamma(N).
ESTIMATE_FRACTIONS = tuple(np.linspace(0.0, 1.5, 13))
GAMMA_SCALES = (0.25, 0.5, 1.0, 2.0, 4.0)


@dataclass(frozen=True)
class AdaptiveGains:
    """The adaptive law's three free choices.

    initial_estimate: Mhat_i(0), kg, the same for every agent.
    gamma_scale: factor on default_gamma(N) (the paper's 0.6, 0.4, 0.6, ...), kg s / m^2.
    gain: K_i in m/(s N) (velocity mode) or Gamma_i in N s/m (force mode).
    """

    initial_estimate: float
    gamma_scale: float
    gain: float

    def controller(self, n_agents: int) -> AdaptiveController:
        """The AdaptiveController with these gains for N agents."""
        return AdaptiveController(
            gamma=self.gamma_scale * default_gamma(n_agents),
            gain=self.gain,
            initial_estimate=self.initial_estimate,
        )

    def as_dict(self) -> dict[str, float]:
        return {k: float(v) for k, v in asdict(self).items()}

    @classmethod
    def paper(cls, action_mode: str) -> AdaptiveGains:
        """The paper's choice (Sec. 6): Mhat_i(0) = 0.1 kg, gamma as printed, default gain."""
        gain = DEFAULT_VELOCITY_GAIN if action_mode == "velocity" else DEFAULT_FORCE_GAIN
        return cls(PAPER_INITIAL_ESTIMATE, 1.0, gain)


def tune_adaptive_on_reward(
    scenario, seed: int, episodes: int = 32, duration: float | None = None, **overrides: Any
) -> tuple[AdaptiveGains, dict[AdaptiveGains, float]]:
    """The AdaptiveGains with the highest mean return on `episodes` episodes of `seed` (use
    the validation episodes, never a table's test episodes), by the three-stage coordinate
    search of this module's docstring; duration (s) sets the horizon as in rollout().
    Returns (best, {gains: mean return}) over every candidate tried."""
    from calt_env import scenarios
    from calt_env.evaluation import metrics, rollout

    config = scenarios.make(scenario, **overrides)
    n = config.n_agents
    share = config.payload_mass_range[1] / n  # kg
    fractions = (round(float(f * share), 4) for f in ESTIMATE_FRACTIONS)
    estimates = sorted({PAPER_INITIAL_ESTIMATE, *fractions})
    returns: dict[AdaptiveGains, float] = {}

    def score(gains: AdaptiveGains) -> float:
        if gains not in returns:
            record = rollout(
                gains.controller(n), config, seed=seed, n_envs=episodes, duration=duration
            )
            returns[gains] = float(metrics(record)["return"].mean())
        return returns[gains]

    def best_of(candidates: list[AdaptiveGains]) -> AdaptiveGains:
        return max(candidates, key=score)

    gain = AdaptiveGains.paper(config.action_mode).gain
    best = best_of([AdaptiveGains(m, s, gain) for m in estimates for s in GAMMA_SCALES])
    grid = sorted({*(float(k) for k in GAIN_GRID[config.action_mode]), gain})
    best = best_of([AdaptiveGains(best.initial_estimate, best.gamma_scale, k) for k in grid])
    best = best_of([AdaptiveGains(m, s, best.gain) for m in estimates for s in GAMMA_SCALES])
    return best, returns
