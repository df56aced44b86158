"""train/residual.py: the residual on the adaptive law vanishes where its gate is zero, the
training wrapper and the evaluation policy compose the same actions, and a trained residual
run restores as a Policy."""

from __future__ import annotations

import numpy as np
import pytest
import torch

import calt_env
from calt_env.baselines.tuning import AdaptiveGains
from calt_env.evaluation import metrics, rollout
from train.residual import ResidualLaw, ResidualPolicy, ResidualSettings, make_residual_vec_env

SCENARIO = "paper-5.1"
OVERRIDES = {  # setting (b): the altitude inverse reaches down for heavy payloads
    "payload_mass": (0.2, 2.0),
    "inverse_coordinates": (0, 1, 2),
    "initial_position_noise": 0.01,
}


class ConstantModel:
    """An SB3-like model whose residual is the same everywhere."""

    def __init__(self, value: float) -> None:
        self.value = value

    def predict(self, obs, deterministic=True):
        return np.full((obs.shape[0], 3), self.value, dtype=np.float32), None


def test_settings_refuse_bad_values():
    with pytest.raises(ValueError, match="gate"):
        ResidualSettings(gate="sometimes")
    with pytest.raises(ValueError, match="bound"):
        ResidualSettings(bound=0.0)
    with pytest.raises(ValueError, match="force_scale"):
        ResidualSettings(force_scale=float("nan"))
    with pytest.raises(ValueError, match="unknown residual setting"):
        ResidualSettings.from_dict({"bound": 0.3, "colour": "red"})


def test_zero_residual_is_the_adaptive_law_exactly():
    """With a zero residual the composed policy is the adaptive law: identical rewards and
    estimates over whole seeded episodes."""
    gains = AdaptiveGains(0.6, 1.0, 0.1)
    settings = ResidualSettings(**gains.as_dict())
    law = rollout(gains.controller(2), SCENARIO, seed=3, n_envs=6, **OVERRIDES)
    composed = rollout(ResidualPolicy(ConstantModel(0.0), None, settings), SCENARIO, seed=3,
                       n_envs=6, **OVERRIDES)  # fmt: skip
    np.testing.assert_array_equal(composed.reward, law.reward)
    np.testing.assert_array_equal(composed.mass_estimates, law.mass_estimates)


def test_the_force_gate_is_zero_at_the_law_equilibrium():
    """The force gate is the law's own force error: open while the estimate is wrong (the
    start), closed once the law has settled (the end of a 6 s episode of the law alone), so a
    residual cannot move the law's equilibrium."""
    settings = ResidualSettings(gate="force", initial_estimate=0.25, gain=0.2)
    gains = settings.law
    record = rollout(gains.controller(2), SCENARIO, seed=1, n_envs=4, duration=6.0, **OVERRIDES)
    spec = calt_env.make_vec_env(SCENARIO, n_envs=1, **OVERRIDES).task_spec
    law = ResidualLaw(settings, spec, n_envs=4)
    early = law.gate(_observation(record, spec, k=1))
    assert early.min() > 0.2  # open at the start: Mhat(0) = 0.25 kg is wrong
    law.controller.mass_estimates[:] = record.mass_estimates[-1]
    late = law.gate(_observation(record, spec))
    assert late.max() < 0.01, late


def test_the_time_gate_hands_back_to_the_law():
    """A saturated residual (+1 everywhere) under the time gate moves the transient only: the
    episodes succeed and end at v_d with the gate closed."""
    settings = ResidualSettings(gate="time", initial_estimate=0.25, gain=0.2)
    record = rollout(ResidualPolicy(ConstantModel(1.0), None, settings), SCENARIO, seed=1,
                     n_envs=4, duration=6.0, **OVERRIDES)  # fmt: skip
    plain = rollout(settings.law.controller(2), SCENARIO, seed=1, n_envs=4, duration=6.0,
                    **OVERRIDES)  # fmt: skip
    assert metrics(record)["success"].min() == 1.0
    assert not np.allclose(record.payload_velocity[10], plain.payload_velocity[10])  # it acted
    v_err = np.linalg.norm(record.payload_velocity[-1] - record.desired_velocity[-1], axis=-1)
    assert v_err.max() < 0.01
    spec = calt_env.make_vec_env(SCENARIO, n_envs=1, **OVERRIDES).task_spec
    law = ResidualLaw(settings, spec, n_envs=4)
    law.steps[:] = record.time.size - 1
    assert law.gate(_observation(record, spec)).max() < 1e-9


def _observation(record, spec, k: int = -1) -> np.ndarray:
    """The noise-free observation fields the gate reads, at sample k (B, N, obs_dim)."""
    layout = spec.obs_layout
    obs = np.zeros(record.contact_force.shape[1:3] + (spec.obs_dim,))
    obs[..., layout["contact_force"]] = record.contact_force[k]
    obs[..., layout["squeeze_setpoint"]] = record.squeeze_setpoints
    return obs


def test_training_wrapper_composes_what_the_policy_does():
    """The VecEnv the learner trains on and the Policy it is evaluated as give the same
    composed actions (hence rewards) for the same residuals, episode ends included."""
    torch.set_num_threads(1)
    settings = ResidualSettings(initial_estimate=0.6, gain=0.1, gate="force")
    overrides = {**OVERRIDES, "max_steps": 30}
    venv = make_residual_vec_env(calt_env.make_vec_env(SCENARIO, n_envs=3, seed=5, **overrides),
                                 settings)  # fmt: skip
    obs = venv.reset()
    assert obs.shape == (6, venv.venv.task_spec.obs_dim + 2)
    rng = np.random.default_rng(0)
    residuals = rng.uniform(-1, 1, (70, 6, 3)).astype(np.float32)
    rewards, ends = [], 0
    dim = venv.venv.task_spec.obs_dim
    for r in residuals:
        estimates = venv.law.mass_estimates.copy()  # after the last step's law update
        obs, reward, dones, infos = venv.step(r)
        rewards.append(reward)
        for k in np.flatnonzero(dones):
            ends += 1
            terminal = infos[k]["terminal_observation"]
            assert terminal.shape == obs.shape[1:]
            # the terminal observation carries the estimate the episode ended with ...
            assert terminal[dim] == pytest.approx(estimates.reshape(-1)[k], rel=1e-6)
            # ... and the next episode starts from Mhat(0) with its clock restarted
            assert obs[k, dim] == pytest.approx(settings.initial_estimate, rel=1e-6)
            assert venv.law.steps[k // 2] == 1.0
    assert ends == 12  # every env ended twice (30-step episodes) in 70 steps

    class Replay:
        def __init__(self) -> None:
            self.k = 0

        def predict(self, flat, deterministic=True):
            out = residuals[self.k]
            self.k += 1
            return out, None

    record = rollout(ResidualPolicy(Replay(), None, settings), SCENARIO, seed=5, n_envs=3,
                     **overrides)  # fmt: skip
    # rollout has no autoreset: compare the first episode (30 steps) of each env
    got = np.array(rewards[:30]).reshape(30, 3, 2)
    np.testing.assert_allclose(got, record.reward[1:], rtol=1e-6, atol=1e-6)


def test_a_trained_residual_run_restores_as_a_policy(tmp_path):
    from train.ppo import load_policy, train

    torch.set_num_threads(1)
    residual = ResidualSettings(initial_estimate=0.6, gain=0.1).as_dict()
    train(SCENARIO, 1024, 0, tmp_path, "none", OVERRIDES, {"n_envs": 4, "n_steps": 64},
          eval_freq=512, eval_episodes=2, progress_bar=False, residual=residual)  # fmt: skip
    policy = load_policy(tmp_path)
    assert isinstance(policy, ResidualPolicy)
    assert policy.run["residual"] == residual
    record = rollout(policy, SCENARIO, seed=2, n_envs=3, **policy.env_overrides)
    assert np.isfinite(metrics(record)["return"]).all()
    assert record.mass_estimates is not None and np.all(record.mass_estimates[-1] > 0.0)
