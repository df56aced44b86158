"""calt_env.torchrl.TransportTorchEnv: TorchRL's conformance check, bit-identity of every
environment with the ParallelEnv through TorchRL's PettingZooWrapper, partial resets,
seeds and bad input (that it leaves thread counts alone: tests/test_threads.py, with every
other front end)."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest
import torch
from torchrl.envs.libs.pettingzoo import PettingZooWrapper  # a dev dependency: no skip
from torchrl.envs.utils import check_env_specs

import calt_env
from calt_env.torchrl import SCALAR_INFOS, VECTOR_INFOS, TransportTorchEnv

# scenario, overrides: noise-free (bit-identity with single envs holds without sensor noise)
NOISE_FREE = {
    "paper-5.1": {},
    "ring": {"n_agents": 3},
    "randomized": {"force_noise": 0.0},  # random masses, stiffness, starts and v_d per episode
}


def _actions(steps: int, B: int, N: int, seed: int = 0) -> torch.Tensor:
    """(steps, B, N, 3) float32 actions, uniform in [-1, 1]."""
    rng = np.random.default_rng(seed)
    return torch.from_numpy(rng.uniform(-1.0, 1.0, (steps, B, N, 3)).astype(np.float32))


def _drive(env, group: str, actions: torch.Tensor, td) -> list:
    """Step env with the given actions (steps, *batch, N, 3) through step_and_maybe_reset,
    from the reset tensordict td; the step tensordicts (root and "next"), cloned."""
    records = []
    for a in actions:
        td.set((group, "action"), a)
        td, td_next = env.step_and_maybe_reset(td)
        records.append(td.clone())
        td = td_next
    return records


def _wrapper(scenario: str, **overrides) -> PettingZooWrapper:
    return PettingZooWrapper(
        calt_env.parallel_env(scenario, **overrides), use_mask=False, return_state=True
    )


@pytest.mark.parametrize("scenario", calt_env.scenarios.names())
@pytest.mark.parametrize("extras", [False, True])
def test_check_env_specs_on_every_scenario(scenario, extras):
    env = TransportTorchEnv(scenario, num_envs=3, return_state=extras, infos=extras, seed=0)
    check_env_specs(env)
    td = env.reset()
    assert ("state" in td) == extras
    assert (("agents", "info") in td.keys(True)) == extras
    B, N = 3, env.n_agents
    assert env.group_map == {"agents": [f"am_{i}" for i in range(N)]}
    assert td["agents", "observation"].shape == (B, N, env.task_spec.obs_dim)
    assert td["agents", "observation"].dtype == torch.float32
    assert env.full_action_spec["agents", "action"].shape == (B, N, 3)
    assert env.full_reward_spec["agents", "reward"].shape == (B, N, 1)
    for key in ("done", "terminated", "truncated"):
        assert env.full_done_spec[key].shape == (B, 1)
        assert env.full_done_spec["agents", key].shape == (B, N, 1)
    if extras:
        assert td["state"].shape == (B, 10 + 17 * N) and td["state"].dtype == torch.float32


def _compare_with_wrapper(scenario, overrides, B, steps, seed, infos=True):
    """Env b of the batch against a PettingZooWrapper reset with seed + b, under the same
    actions, step by step; returns the batch's records (to check what the run covered)."""
    env = TransportTorchEnv(scenario, num_envs=B, return_state=True, infos=infos, **overrides)
    N = env.n_agents
    actions = _actions(steps, B, N, seed=seed)
    env.set_seed(seed)
    ours = torch.stack(_drive(env, "agents", actions, env.reset()))  # (steps, B)
    keys = ["observation", ("next", "observation"), ("next", "reward"), ("next", "done"),
            ("next", "terminated"), ("next", "truncated")]  # fmt: skip
    if infos:
        keys += [("next", "info", k) for k in VECTOR_INFOS + SCALAR_INFOS]
    for b in range(B):
        single = _wrapper(scenario, **overrides)
        (group,) = single.group_map
        theirs = torch.stack(_drive(single, group, actions[:, b], single.reset(seed=seed + b)))
        for key in keys:
            key = key if isinstance(key, tuple) else (key,)
            if key[0] == "next":
                mine, other = ours[("next", "agents") + key[1:]], theirs[("next", group) + key[1:]]
            else:
                mine, other = ours[("agents",) + key], theirs[(group,) + key]
            assert torch.equal(mine[:, b], other), (b, key)
        for key in ("state", ("next", "state"), ("next", "done"), ("next", "terminated"),
                    ("next", "truncated")):  # fmt: skip
            assert torch.equal(ours[key][:, b], theirs[key]), (b, key)
    return ours


@pytest.mark.parametrize("scenario", sorted(NOISE_FREE))
def test_every_env_equals_a_single_env_seeded_seed_plus_b_across_truncations(scenario):
    """max_steps = 20 over 50 steps: two auto-resets per environment, each drawn from the
    environment's own stream (the randomized scenario draws mass, stiffness, start and v_d
    at each reset)."""
    ours = _compare_with_wrapper(scenario, {**NOISE_FREE[scenario], "max_steps": 20}, 3, 50, 4)
    assert ours["next", "truncated"].sum() == 2 * 3  # the run covered the episode ends


def test_every_env_equals_a_single_env_across_terminations_at_different_steps():
    """paper-5.2's fast turn under random actions tears the payload loose within a few dozen
    steps, at a different step in each environment: partial resets, each from its own
    stream, while the others run on."""
    ours = _compare_with_wrapper("paper-5.2", {}, 3, 120, 0)
    terminated = ours["next", "terminated"][..., 0]  # (steps, B)
    assert (terminated.sum(0) >= 2).all()  # every env terminated twice
    first = [int(np.flatnonzero(terminated[:, b].numpy())[0]) for b in range(3)]
    assert len(set(first)) > 1, first  # not all at once: a partial reset happened


def test_without_infos_the_same_numbers():
    _compare_with_wrapper("paper-5.1", {"max_steps": 7}, 2, 10, 3, infos=False)


def test_sim_reset_each_draws_what_one_reset_per_row_draws():
    """randomized draws everything at a reset: mass, stiffness, start noise, v_d."""
    from calt_env.sim import TransportSim

    config = calt_env.scenarios.make("randomized")
    each, one_by_one = TransportSim(config, 6), TransportSim(config, 6)
    for sim in (each, one_by_one):
        sim.reset(np.random.default_rng(0))
    rows = np.array([4, 1, 5])
    each.reset_each([np.random.default_rng(10 + b) for b in rows], rows)
    for b in rows:
        mask = np.zeros(6, dtype=bool)
        mask[b] = True
        one_by_one.reset(np.random.default_rng(10 + b), mask)
    for name, value in _sim_rows(each, slice(None)).items():
        assert np.array_equal(value, _sim_rows(one_by_one, slice(None))[name]), name
    with pytest.raises(ValueError, match="rngs"):
        each.reset_each([np.random.default_rng(0)], rows)


def _sim_rows(env_or_sim, rows) -> dict:
    s = getattr(env_or_sim, "batch", None)
    s = env_or_sim if s is None else s.sim
    arrays = {name: getattr(s, name) for name in sorted(s.kept)}
    arrays["payload_mass"] = s.params.payload_mass
    arrays["stiffness"] = s.params.stiffness
    arrays["offsets"] = s.params.offsets
    arrays["schedule_params"] = s.schedule_params
    return {k: v[rows].copy() for k, v in arrays.items() if v.ndim and v.shape[0] == s.n_envs}


@pytest.mark.parametrize(
    "mask_key, shape",
    [("_reset", (4, 1)), ("_reset", (4,)), (("agents", "_reset"), (4, 2, 1))],
)
def test_partial_reset_leaves_the_other_envs_untouched(mask_key, shape):
    env = TransportTorchEnv("randomized", num_envs=4, seed=0, return_state=True, infos=True)
    td = env.reset()
    for a in _actions(5, 4, 2, seed=1):  # no episode ends in 5 steps
        td["agents", "action"] = a
        _, td = env.step_and_maybe_reset(td)
    kept = [0, 2, 3]
    before_sim = _sim_rows(env, kept)
    before_obs = td["agents", "observation"].clone()
    handed_out = td["agents", "observation"]  # the tensor the last step returned
    reset = torch.zeros(4, dtype=torch.bool)
    reset[1] = True
    td.set(mask_key, reset.reshape(4, *([1] * (len(shape) - 1))).expand(shape).clone())
    out = env.reset(td)
    after_sim = _sim_rows(env, kept)
    for name, value in before_sim.items():
        assert np.array_equal(value, after_sim[name], equal_nan=True), name
    assert torch.equal(out["agents", "observation"][kept], before_obs[kept])
    assert torch.equal(handed_out, before_obs)  # a partial reset writes no earlier output
    assert env.batch.sim.steps[1] == 0 and (env.batch.sim.steps[kept] == 5).all()
    assert not torch.equal(out["agents", "observation"][1], before_obs[1])
    assert not out["done"].any() and not out["agents", "done"].any()


def test_partial_reset_draws_what_a_single_env_draws():
    """After a partial reset of env 1 only, env 1's next episode is its stream's second."""
    env = TransportTorchEnv("randomized", num_envs=3, seed=10, force_noise=0.0)
    td = env.reset()  # env 1: the first episode of seed 11's stream
    td = env.reset(td.set("_reset", torch.tensor([[False], [True], [False]])))
    single = calt_env.parallel_env("randomized", force_noise=0.0)
    single.reset(seed=11)
    obs, _ = single.reset()  # the stream's second episode
    assert np.array_equal(td["agents", "observation"][1].numpy(), np.stack(list(obs.values())))


def _run_with(maybe_reset, steps: int = 90, transform: bool = False) -> list:
    """paper-5.2 (terminations at different steps in each of 3 environments) stepped as
    step_and_maybe_reset does, its reset step done by maybe_reset(env, td); with transform,
    under a TransformedEnv with a StepCounter. The tensordicts after each reset step, and
    how many of those steps restarted some environments but not all."""
    from torchrl.envs import StepCounter, TransformedEnv

    env = TransportTorchEnv("paper-5.2", num_envs=3, return_state=True, infos=True, seed=2)
    if transform:
        env = TransformedEnv(env, StepCounter())
    td, out, partial = env.reset(), [], 0
    for a in _actions(steps, 3, 2, seed=5):
        td["agents", "action"] = a
        td = env._step_mdp(env.step(td))
        partial += 0 < int(td["done"].sum()) < 3
        td = maybe_reset(env, td)
        out.append(td.clone())
    return out, partial


def test_maybe_reset_gives_what_torchrls_generic_reset_gives():
    """TransportTorchEnv.maybe_reset (no masked merge) against EnvBase.maybe_reset (the
    "_reset" mask, reset() and its merge), every entry, across partial resets; and the
    generic path under a TransformedEnv runs the same numbers."""
    from torchrl.envs import EnvBase

    ours, partial = _run_with(lambda env, td: env.maybe_reset(td))
    generic, _ = _run_with(EnvBase.maybe_reset)
    assert partial >= 3  # the runs covered partial resets
    for mine, theirs in zip(ours, generic, strict=True):
        assert set(mine.keys(True, True)) == set(theirs.keys(True, True))
        assert mine.get("_reset", None) is None
        for key in theirs.keys(True, True):
            assert torch.equal(mine[key], theirs[key]), key
        assert not mine["done"].any()
    transformed, _ = _run_with(lambda env, td: env.maybe_reset(td), transform=True)
    for mine, theirs in zip(ours, transformed, strict=True):
        for key in mine.keys(True, True):
            assert torch.equal(mine[key], theirs[key]), key


def test_rollout_with_a_random_policy_and_auto_resets():
    env = TransportTorchEnv("ring", num_envs=4, n_agents=4, max_steps=10, seed=0)
    data = env.rollout(25, break_when_any_done=False)
    assert data.batch_size == (4, 25)
    assert data["next", "agents", "observation"].shape == (4, 25, 4, env.task_spec.obs_dim)
    assert data["next", "agents", "reward"].shape == (4, 25, 4, 1)
    assert data["next", "truncated"].sum() == 4 * 2
    assert torch.isfinite(data["next", "agents", "reward"]).all()
    actions = data["agents", "action"]
    assert actions.abs().max() <= 1.0
    # after each truncation the next root observation is a fresh episode's first
    assert (
        data["next", "agents", "observation"][:, 9] != data["agents", "observation"][:, 10]
    ).any()


def test_set_seed_reproduces_and_distinguishes():
    def run(seed):
        env = TransportTorchEnv("randomized", num_envs=3, max_steps=8)  # with sensor noise
        env.set_seed(seed)
        return torch.stack(_drive(env, "agents", _actions(20, 3, 2), env.reset()))

    a, b, c = run(5), run(5), run(6)
    assert (a == b).all()
    assert not torch.equal(a["next", "agents", "observation"], c["next", "agents", "observation"])
    # the seed argument and reset(seed=...) seed the same way
    env = TransportTorchEnv("randomized", num_envs=3, max_steps=8, seed=5)
    assert torch.equal(env.reset()["agents", "observation"], a["agents", "observation"][0])
    assert torch.equal(env.reset(seed=5)["agents", "observation"], a["agents", "observation"][0])


def test_bad_input_raises_value_errors_naming_the_field():
    with pytest.raises(ValueError, match="num_envs"):
        TransportTorchEnv("paper-5.1", num_envs=0)
    with pytest.raises(ValueError, match="num_envs"):
        TransportTorchEnv("paper-5.1", num_envs=2.0)
    with pytest.raises(ValueError, match="scenario"):
        TransportTorchEnv("no-such-scenario", num_envs=2)
    with pytest.raises(ValueError, match="max_stepz"):
        TransportTorchEnv("paper-5.1", num_envs=2, max_stepz=3)
    with pytest.raises(ValueError, match="seed"):
        TransportTorchEnv("paper-5.1", num_envs=2, seed=-1)
    with pytest.raises(ValueError, match="return_state"):
        TransportTorchEnv("paper-5.1", num_envs=2, return_state="yes")
    with pytest.raises(ValueError, match="render_mode"):
        TransportTorchEnv("paper-5.1", num_envs=2, render_mode="human")
    env = TransportTorchEnv("paper-5.1", num_envs=2, seed=0)
    with pytest.raises(RuntimeError, match="reset"):
        env.step(_with_action(env.fake_tensordict(), (2, 2, 3)))
    td = env.reset()
    steps = env.batch.sim.steps.copy()
    for shape in [(2, 2, 2), (2, 1, 3), (2, 3)]:  # (2, 1, 3) would broadcast: refused too
        with pytest.raises(ValueError, match="action"):
            env.step(_with_action(td, shape))
    nan = torch.zeros(2, 2, 3)
    nan[1, 0, 2] = float("nan")
    with pytest.raises(ValueError, match="action"):
        env.step(td.set(("agents", "action"), nan))
    assert np.array_equal(env.batch.sim.steps, steps)  # nothing changed
    with pytest.raises(ValueError, match="action"):
        env.step(td.exclude(("agents", "action")))


def _with_action(td, shape):
    """td with an ("agents", "action") entry of the given shape (the agents sub-tensordict
    rebuilt with batch size (B,), as its (B, N) would refuse some shapes)."""
    from tensordict import TensorDict

    out = td.exclude("agents")
    out["agents"] = TensorDict({"action": torch.zeros(shape)}, batch_size=td.batch_size)
    return out


def test_render_draws_env_0_and_none_without_a_mode():
    pytest.importorskip("matplotlib")
    env = TransportTorchEnv("paper-5.1", num_envs=2, seed=0, render_mode="rgb_array")
    env.reset()
    frame = env.render()
    assert frame.dtype == np.uint8 and frame.ndim == 3 and frame.shape[2] == 3
    env.close()
    quiet = TransportTorchEnv("paper-5.1", num_envs=2, seed=0)
    quiet.reset()
    assert quiet.render() is None


def test_the_factory_and_the_lazy_import():
    env = calt_env.torchrl_env("ring", num_envs=2, n_agents=5, seed=0)
    assert isinstance(env, TransportTorchEnv) and env.batch_size == (2,)
    assert env.reset()["agents", "observation"].shape[:2] == (2, 5)
    code = (
        "import sys, calt_env\nprint('torchrl' in sys.modules, 'calt_env.torchrl' in sys.modules)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.split() == ["False", "False"]
