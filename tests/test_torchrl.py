"""TorchRL's PettingZooWrapper (the layer BenchMARL builds on) wraps the ParallelEnv: it turns
every info value into a tensor, so every info value must be numeric."""

from __future__ import annotations

from torchrl.envs.libs.pettingzoo import PettingZooWrapper  # a dev dependency: no skip
from torchrl.envs.utils import check_env_specs

import calt_env


def test_torchrl_wrapper_specs_and_rollout_on_the_ring():
    env = PettingZooWrapper(calt_env.parallel_env("ring", n_agents=4), use_mask=False)
    check_env_specs(env)
    td = env.rollout(50)
    assert td.batch_size == (50,)
    group = env.group_map  # all four agents in one group
    (name,) = group
    assert len(group[name]) == 4
    assert td["next", name, "observation"].shape == (50, 4, env.observation_spec[name,
        "observation"].shape[-1])  # fmt: skip
    codes = td["next", name, "info", "termination_code"]
    assert codes.shape == (50, 4) and (codes >= 0).all()
