"""The reward never pays for ending an episode early (calt_env/task_kernel.py::_reward_env).

A policy that ends the episode at once, by pulling the payload apart or by driving the
quadrotors into each other, must score below the zero policy on the same episodes, in every
named scenario and for the ring at N = 2, 4, 8 and 16.
"""

from __future__ import annotations

import numpy as np
import pytest

import calt_env
from calt_env import scenarios
from calt_env.baselines import ZeroPolicy
from calt_env.evaluation import metrics, rollout


class Ending:
    """Every agent drives its end-effector at full speed along (+1) or against (-1) its
    squeeze setpoint's direction, which points at the payload: -1 tears the payload loose,
    +1 brings the quadrotors together."""

    def __init__(self, sign: float) -> None:
        self.sign = sign

    def reset(self, spec, n_envs, seed=None) -> None:
        self.spec = spec

    def act(self, obs: np.ndarray) -> np.ndarray:
        setpoint = obs[..., self.spec.obs_layout["squeeze_setpoint"]].astype(float)
        direction = setpoint / np.linalg.norm(setpoint, axis=-1, keepdims=True)
        action = np.zeros(obs.shape[:-1] + (3,))
        action[..., :2] = self.sign * direction
        return action


CASES = [(name, {}) for name in scenarios.names()] + [
    ("ring", {"n_agents": n}) for n in (2, 4, 8, 16)
]


@pytest.mark.parametrize(("scenario", "overrides"), CASES)
@pytest.mark.parametrize("sign", [-1.0, 1.0], ids=["tear", "collide"])
def test_ending_early_scores_below_doing_nothing(scenario, overrides, sign):
    B = 3
    zero = metrics(rollout(ZeroPolicy(), scenario, seed=5, n_envs=B, **overrides))
    ended = rollout(Ending(sign), scenario, seed=5, n_envs=B, **overrides)
    config = scenarios.make(scenario, **overrides)
    steps = ended.alive.sum(axis=0)  # samples while running, t = 0 included
    assert np.all(steps - 1 < config.max_steps // 2), "the policy did not end the episode"
    assert all(r not in (None, "max_steps") for r in ended.termination_reason)
    m = metrics(ended)
    assert np.all(m["return"] < zero["return"]), (m["return"], zero["return"])


def test_terminating_step_pays_the_rest_of_the_episode_at_the_floor():
    """At terminating step k of T, each agent's reward is -min(c, cap) - cap (T - k + 1)
    - termination_penalty, with c the step's own cost: here c is below the cap, so the step
    cost is recovered from a run whose limits are wide enough not to end it."""
    cap, penalty, T = 3.0, 7.0, 100
    kw = dict(max_steps=T, max_step_cost=cap, termination_penalty=penalty)
    runs = {}
    for max_roll in (0.15, 3.0):
        env = calt_env.parallel_env("paper-5.1", max_roll=max_roll, **kw)
        env.reset(seed=0)
        trace = []
        for _ in range(T):
            _, r, terms, _, _ = env.step({a: np.array([0.0, 0.0, 1.0]) for a in env.agents})
            trace.append(list(r.values()))
            if any(terms.values()):
                break
        runs[max_roll] = np.array(trace)
    ended, running = runs[0.15], runs[3.0]
    k = len(ended)
    assert k < T
    np.testing.assert_allclose(ended[:-1], running[: k - 1])
    own = running[k - 1]
    assert np.all(own > -cap)
    np.testing.assert_allclose(ended[-1], own - cap * (T - k + 1) - penalty)


def test_step_cost_is_capped():
    """A huge velocity error costs at most max_step_cost per agent-step."""
    env = calt_env.parallel_env("paper-5.2", max_step_cost=0.5, max_roll=3.0)
    env.reset(seed=0)
    _, rewards, terms, _, _ = env.step({a: np.array([-1.0, -1.0, 0.0]) for a in env.agents})
    assert not any(terms.values())
    assert all(r == -0.5 for r in rewards.values())


@pytest.mark.parametrize("value", [0.0, -1.0, float("nan"), float("inf")])
def test_max_step_cost_must_be_positive_and_finite(value):
    with pytest.raises(ValueError, match="max_step_cost"):
        scenarios.make("paper-5.1", max_step_cost=value)
