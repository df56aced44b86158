"""calt_env.envs.info: one builder of the info the adapters report. The PettingZoo env's
infos and the Gymnasium env's info hold its quantities (the keys in their orders), equal
to the simulation's arrays, in fresh arrays that no later step writes into."""

from __future__ import annotations

import numpy as np
import pytest

import calt_env
from calt_env.envs.info import INFO_KEYS, SCALAR_INFOS, STATE_INFO, VECTOR_INFOS, state_info

GYM_KEYS = ("termination_code", "payload_velocity", "end_effector_position", "contact_force",
            "deformation", "jacobian_condition", "agent_rewards")  # fmt: skip


def test_the_keys_are_the_state_quantities_and_the_termination_code():
    assert INFO_KEYS[:-1] == tuple(STATE_INFO) and INFO_KEYS[-1] == "termination_code"
    assert set(SCALAR_INFOS) | set(VECTOR_INFOS) == set(INFO_KEYS)
    assert not set(SCALAR_INFOS) & set(VECTOR_INFOS)


def _stepped(env, steps: int = 5):
    """The env's infos after `steps` steps under fixed actions, and its simulation."""
    rng = np.random.default_rng(3)
    infos = None
    for _ in range(steps):
        actions = {a: rng.uniform(-1, 1, 3).astype(np.float32) for a in env.agents}
        *_, infos = env.step(actions)
    return infos, env.sim


@pytest.mark.parametrize("n_agents", [2, 4])
def test_the_parallel_env_infos_are_fresh_rows_of_the_state(n_agents):
    env = calt_env.parallel_env("ring", n_agents=n_agents)
    env.reset(seed=1)
    infos, sim = _stepped(env)
    state = state_info(sim, 0)
    arrays = []
    for i, agent in enumerate(env.possible_agents):
        info = infos[agent]
        assert tuple(info) == INFO_KEYS
        assert type(info["jacobian_condition"]) is float and info["termination_code"] == 0
        for key in STATE_INFO:
            want = state[key] if key == "payload_velocity" else state[key][i]
            np.testing.assert_array_equal(info[key], want)
        arrays += [info[k] for k in VECTOR_INFOS]
    for a in arrays:  # none a view of the state, none shared between agents
        assert not any(np.shares_memory(a, sim_array) for sim_array in sim.state_arrays())
        assert not any(np.shares_memory(a, sim_array) for sim_array in sim.derived_arrays())
        assert sum(np.shares_memory(a, b) for b in arrays) == 1
    kept = {a: {k: np.copy(v) for k, v in info.items()} for a, info in infos.items()}
    _stepped(env, 1)  # a later step writes the state, not these infos
    for agent, info in infos.items():
        for key, value in info.items():
            np.testing.assert_array_equal(value, kept[agent][key])


def test_the_gymnasium_info_stacks_the_parallel_env_infos_in_its_own_order():
    env = calt_env.make_gym("calt_env/CooperativeTransport-v0", "ring", n_agents=3)
    twin = calt_env.parallel_env("ring", n_agents=3)
    _, info = env.reset(seed=2)
    twin.reset(seed=2)
    assert tuple(info) == GYM_KEYS  # the Gymnasium env's order since v0
    rng = np.random.default_rng(0)
    for _ in range(4):
        action = rng.uniform(-1, 1, 9).astype(np.float32)
        *_, info = env.step(action)
        *_, infos = twin.step(dict(zip(twin.possible_agents, action.reshape(3, 3))))
    assert tuple(info) == GYM_KEYS
    rows = [infos[a] for a in twin.possible_agents]
    for key in STATE_INFO:
        stacked = rows[0][key] if key == "payload_velocity" else [r[key] for r in rows]
        np.testing.assert_array_equal(info[key], stacked)
    assert info["termination_code"] == rows[0]["termination_code"]
    sim = env.unwrapped.batch.sim
    assert not np.shares_memory(info["contact_force"], sim.contact_force)


def test_state_info_of_every_environment_and_its_dtype():
    batch = calt_env.make_vec_env("ring", n_envs=3, seed=0, n_agents=2).batch
    batch.reset(5)
    every = state_info(batch.sim)
    for b in range(3):
        one = state_info(batch.sim, b)
        for key in STATE_INFO:
            np.testing.assert_array_equal(every[key][b], one[key])
    f32 = state_info(batch.sim, dtype=np.float32)
    assert all(v.dtype == np.float32 for v in f32.values())
    assert f32["end_effector_position"].shape == (3, 2, 3)
    assert f32["payload_velocity"].shape == (3, 3) and f32["jacobian_condition"].shape == (3, 2)
