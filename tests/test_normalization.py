"""calt_env.normalization: SB3 VecNormalize's preprocessing for the batched TorchRL env, with
statistics pooled over environments and agents (BenchMARL's learners train behind it)."""

from __future__ import annotations

import numpy as np
import pytest

torch = pytest.importorskip("torch")
pytest.importorskip("torchrl")

from torchrl.envs import TransformedEnv  # noqa: E402
from torchrl.envs.utils import check_env_specs  # noqa: E402

from calt_env.normalization import (  # noqa: E402
    EPSILON,
    SharedNormalization,
    normalize_observation,
)
from calt_env.torchrl import TransportTorchEnv  # noqa: E402

B, N, STEPS, GAMMA = 6, 4, 40, 0.9


def _actions(env, steps: int) -> list[torch.Tensor]:
    gen = torch.Generator().manual_seed(3)
    shape = env.full_action_spec["agents", "action"].shape
    return [torch.rand(shape, generator=gen) * 2 - 1 for _ in range(steps)]


def _raw_and_normalized(steps: int = STEPS):
    """The same seeded episodes stepped bare and behind a SharedNormalization."""
    raw_env = TransportTorchEnv("ring", num_envs=B, n_agents=N, seed=0, return_state=True)
    env = TransportTorchEnv("ring", num_envs=B, n_agents=N, seed=0, return_state=True)
    obs_dim = env.observation_spec["agents", "observation"].shape[-1]
    norm = SharedNormalization(obs_dim, GAMMA, state_dim=env.observation_spec["state"].shape[-1])
    wrapped = TransformedEnv(env, norm)
    raw = [raw_env.reset()]
    out = [wrapped.reset()]
    for action in _actions(env, steps):
        raw.append(raw_env.step(raw[-1].set(("agents", "action"), action))["next"].clone())
        out.append(wrapped.step(out[-1].set(("agents", "action"), action))["next"].clone())
    return raw, out, norm


def test_the_statistics_are_pooled_over_environments_and_agents():
    raw, out, norm = _raw_and_normalized()
    # every observation seen: the reset's and each step's, all environments and agents
    seen = np.concatenate(
        [td["agents", "observation"].numpy().reshape(B * N, -1) for td in raw]
    ).astype(np.float64)
    assert seen.shape == ((STEPS + 1) * B * N, norm.obs.mean.shape[0])
    np.testing.assert_allclose(norm.obs.mean.numpy(), seen.mean(0), rtol=1e-6, atol=1e-9)
    # (the prior count of 1e-4 at variance 1 leaves about 1e-7 of its own)
    np.testing.assert_allclose(norm.obs.var.numpy(), seen.var(0), rtol=1e-5, atol=1e-6)
    states = np.concatenate([td["state"].numpy() for td in raw]).astype(np.float64)
    np.testing.assert_allclose(norm.state.mean.numpy(), states.mean(0), rtol=1e-6, atol=1e-9)


def test_each_observation_is_standardized_with_the_statistics_of_its_step():
    raw_env = TransportTorchEnv("ring", num_envs=B, n_agents=N, seed=0)
    env = TransportTorchEnv("ring", num_envs=B, n_agents=N, seed=0)
    norm = SharedNormalization(env.observation_spec["agents", "observation"].shape[-1], GAMMA)
    wrapped = TransformedEnv(env, norm)
    td_raw, td = raw_env.reset(), wrapped.reset()
    for action in _actions(env, 5):
        td_raw = raw_env.step(td_raw.set(("agents", "action"), action))["next"]
        td = wrapped.step(td.set(("agents", "action"), action))["next"]
        expected = normalize_observation(td_raw["agents", "observation"].numpy(), norm.snapshot())
        np.testing.assert_allclose(td["agents", "observation"].numpy(), expected, atol=1e-5)


def test_agents_keep_their_different_squeeze_setpoints():
    """The feature that is constant per agent and differs between agents (what per-agent
    statistics would map to 0) stays apart after the shared standardization."""
    _, out, _ = _raw_and_normalized(5)
    setpoint = out[-1]["agents", "observation"][..., 9:11].numpy()  # (B, N, 2): f_d
    assert np.ptp(setpoint, axis=1).max() > 0.5


def test_rewards_are_divided_by_the_running_returns_standard_deviation():
    raw, out, norm = _raw_and_normalized()
    returns = np.zeros((B, N))
    history = []
    for td_raw, td in zip(raw[1:], out[1:], strict=True):
        r = td_raw["agents", "reward"].numpy()[..., 0].astype(np.float64)
        returns = returns * GAMMA + r
        history.append(returns.reshape(-1).copy())
        pooled = np.concatenate(history)
        expected = r / np.sqrt(pooled.var() + EPSILON)
        np.testing.assert_allclose(td["agents", "reward"].numpy()[..., 0], expected, rtol=1e-4)
        returns = np.where(td_raw["agents", "done"].numpy()[..., 0], 0.0, returns)
    assert norm.ret.count.item() == pytest.approx(STEPS * B * N, abs=1e-3)


def test_frozen_statistics_do_not_move_and_forward_updates_nothing():
    _, out, norm = _raw_and_normalized(3)
    before = norm.snapshot()
    td = out[-1].clone()
    norm.forward(td)
    np.testing.assert_array_equal(norm.snapshot()["mean"], before["mean"])
    norm.updating = False
    wrapped = TransformedEnv(
        TransportTorchEnv("ring", num_envs=B, n_agents=N, seed=1, return_state=True), norm
    )
    wrapped.rollout(5)
    np.testing.assert_array_equal(norm.snapshot()["var"], before["var"])


def test_the_specs_pass_behind_the_transform():
    env = TransportTorchEnv("paper-5.1", num_envs=3, seed=0, return_state=True)
    spec = env.observation_spec
    norm = SharedNormalization(spec["agents", "observation"].shape[-1], 0.99,
                               spec["state"].shape[-1])  # fmt: skip
    check_env_specs(TransformedEnv(env, norm), seed=0)


@pytest.mark.parametrize(
    ("kwargs", "field"), [({"gamma": 0.0}, "gamma"), ({"gamma": 0.9, "clip": -1.0}, "clip")]
)
def test_bad_settings_fail_naming_the_field(kwargs, field):
    with pytest.raises(ValueError, match=field):
        SharedNormalization(11, **kwargs)
