"""The Gymnasium single-learner ids: registration, checkers, pickling, horizons, the partner
view, and the batched vector env (gymnasium.make_vec) with SAME_STEP autoreset."""

from __future__ import annotations

import dataclasses
import json
import pickle
import subprocess
import sys
import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env as gym_check_env
from gymnasium.vector import AutoresetMode, SyncVectorEnv
from stable_baselines3.common.env_checker import check_env as sb3_check_env

import calt_env
from calt_env.baselines import AdaptiveController
from calt_env.envs.gym import TransportGymEnv, TransportVectorEnv
from calt_env.evaluation import rollout
from tests.helpers import spy_steps

CENTRAL = "calt_env/CooperativeTransport-v0"
PARTNER = "calt_env/PartnerTransport-v0"
IDS = (CENTRAL, PARTNER)
OBS_DIM = 11  # one agent's default observation
CHECK_CASES = [
    ("paper-5.1", {}),
    ("ring", {"n_agents": 3}),
    ("randomized", {"action_mode": "force"}),
]
CHECK_IDS = ["paper-5.1", "ring-3", "randomized-force"]


def _obs_dim(env_id: str, n_agents: int) -> int:
    return n_agents * OBS_DIM if env_id == CENTRAL else OBS_DIM


# --- registration ----------------------------------------------------------------------------
@pytest.mark.parametrize("env_id", IDS)
def test_registered_on_import(env_id):
    assert env_id in gym.registry
    assert env_id in calt_env.GYM_IDS
    spec = gym.spec(env_id)
    assert spec.max_episode_steps == 200
    assert spec.vector_entry_point is not None
    env = gym.make(env_id)
    assert isinstance(env.unwrapped, TransportGymEnv)
    assert env.spec.max_episode_steps == 200


def test_the_registered_partner_view_supplies_the_adaptive_partner():
    """calt_env.registration gives the partner view its default partner, a new
    AdaptiveController per env (make and make_vec alike); a given partner is kept, and the
    adapters of calt_env.envs, constructed directly, have no default."""
    envs = [gym.make(PARTNER).unwrapped for _ in range(2)]
    partners = [env.view.partner for env in envs]
    assert all(type(p) is AdaptiveController for p in partners)
    assert partners[0] is not partners[1]  # its mass estimates are per env
    assert type(gym.make_vec(PARTNER, num_envs=2).view.partner) is AdaptiveController
    mine = AdaptiveController()
    assert gym.make(PARTNER, partner=mine).unwrapped.view.partner is mine
    assert type(gym.make(CENTRAL, view="partner").unwrapped.view.partner) is AdaptiveController
    with pytest.raises(ValueError, match="partner: the partner view needs a partner policy"):
        TransportGymEnv(view="partner")
    with pytest.raises(ValueError, match="partner: the partner view needs a partner policy"):
        TransportVectorEnv(num_envs=2, view="partner")
    # gymnasium.make still reads the render modes (a list mode is wrapped, not refused)
    frames = gym.make(PARTNER, render_mode="rgb_array_list")
    frames.reset(seed=0)
    assert frames.render_mode == "rgb_array_list"


def test_module_colon_id_imports_the_package_in_a_fresh_interpreter():
    code = (
        "import json, sys\n"
        "import gymnasium as gym\n"
        "before = 'calt_env' in sys.modules\n"
        "shapes = {}\n"
        f"for env_id in {list(IDS)!r}:\n"
        "    env = gym.make('calt_env:' + env_id)\n"
        "    obs, _ = env.reset(seed=0)\n"
        "    shapes[env_id] = [list(obs.shape), env.spec.max_episode_steps]\n"
        "print(json.dumps({'before': before, 'after': 'calt_env' in sys.modules,"
        " 'shapes': shapes}))\n"
    )
    proc = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=120, check=False
    )
    assert proc.returncode == 0, proc.stderr
    result = json.loads(proc.stdout.strip().splitlines()[-1])
    assert result["before"] is False
    assert result["after"] is True
    assert result["shapes"] == {CENTRAL: [[2 * OBS_DIM], 200], PARTNER: [[OBS_DIM], 200]}


@pytest.mark.parametrize("env_id", IDS)
def test_scenario_and_overrides_as_kwargs(env_id):
    env = gym.make(env_id, scenario="ring", n_agents=4)
    obs, _ = env.reset(seed=0)
    assert obs.shape == (_obs_dim(env_id, 4),)
    assert env.observation_space.shape == obs.shape
    assert env.action_space.shape == ((12,) if env_id == CENTRAL else (3,))
    assert env.unwrapped.config.n_agents == 4
    obs, *_ = env.step(env.action_space.sample())
    assert obs.shape == (_obs_dim(env_id, 4),)
    # an override reaches the config; an unknown keyword is refused
    env = gym.make(env_id, scenario="paper-5.1", action_mode="force", max_deformation=0.1)
    assert env.unwrapped.config.action_mode == "force"
    assert env.unwrapped.config.max_deformation == 0.1
    with pytest.raises(ValueError):
        gym.make(env_id, scenario="paper-5.1", no_such_field=1)


# --- checkers ------------------------------------------------------------------------------
@pytest.mark.parametrize(("scenario", "kw"), CHECK_CASES, ids=CHECK_IDS)
@pytest.mark.parametrize("env_id", IDS)
def test_gymnasium_env_checker_without_warnings(env_id, scenario, kw):
    env = gym.make(env_id, scenario=scenario, **kw)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        gym_check_env(env.unwrapped)


@pytest.mark.parametrize("env_id", IDS)
def test_sb3_env_checker_and_step_types(env_id):
    env = gym.make(env_id, scenario="randomized")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        sb3_check_env(env, warn=True)
    assert env.observation_space.dtype == np.float32
    assert env.action_space.dtype == np.float32
    obs, info = env.reset(seed=0)
    assert obs.dtype == np.float32 and isinstance(info, dict)
    for _ in range(5):
        obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
        assert obs.dtype == np.float32
        assert env.observation_space.contains(obs)
        assert type(reward) is float
        assert type(terminated) is bool and type(truncated) is bool
        assert isinstance(info, dict)


@pytest.mark.parametrize("env_id", IDS)
def test_pickle_round_trip_continues_identically(env_id):
    env = gym.make(env_id, scenario="randomized")
    env.reset(seed=7)
    rng = np.random.default_rng(0)
    for _ in range(25):
        env.step(rng.uniform(-0.3, 0.3, env.action_space.shape).astype(np.float32))
    clone = pickle.loads(pickle.dumps(env))
    assert clone.unwrapped.batch is not env.unwrapped.batch  # a copy, not a shared sim
    ended = False
    n = 0
    while not ended:
        action = rng.uniform(-0.3, 0.3, env.action_space.shape).astype(np.float32)
        a, b = env.step(action), clone.step(action)
        np.testing.assert_array_equal(a[0], b[0])
        assert a[1:4] == b[1:4]
        np.testing.assert_array_equal(a[4]["payload_velocity"], b[4]["payload_velocity"])
        ended = a[2] or a[3]
        n += 1
    assert n > 1  # both reached the same end: the TimeLimit's count travelled too


# --- horizons ------------------------------------------------------------------------------
@pytest.mark.parametrize("env_id", IDS)
def test_make_gym_uses_the_scenarios_horizon(env_id):
    env = calt_env.make_gym(env_id, "paper-5.2")
    assert env.spec.max_episode_steps == 600
    assert env.unwrapped.config.max_steps == 600
    env.reset(seed=0)
    steps, terminated, truncated = 0, False, False
    while not (terminated or truncated):
        _, _, terminated, truncated, _ = env.step(np.zeros(env.action_space.shape, np.float32))
        steps += 1
    assert (steps, terminated, truncated) == (600, False, True)
    # plain gymnasium.make keeps the registered 200 steps, as documented
    assert gym.make(env_id, scenario="paper-5.2").spec.max_episode_steps == 200


# --- the partner view ----------------------------------------------------------------------
def _am0_controller(spec) -> AdaptiveController:
    """AdaptiveController for agent am_0 alone: the law is decentralized, so a one-agent
    controller fed am_0's observation reproduces am_0's action of the N-agent controller."""
    one = dataclasses.replace(
        spec, n_agents=1, squeeze_setpoints=np.asarray(spec.squeeze_setpoints)[:1]
    )
    controller = AdaptiveController()
    controller.reset(one, n_envs=1)
    return controller


@pytest.mark.parametrize(("scenario", "seed"), [("paper-5.1", 0), ("randomized", 3)])
def test_partner_view_matches_adaptive_rollout(scenario, seed):
    env = calt_env.make_gym(PARTNER, scenario, max_steps=150)
    obs, _ = env.reset(seed=seed)
    learner = _am0_controller(env.unwrapped.task_spec)
    velocity = [env.unwrapped.batch.sim.payload_velocity[0].copy()]
    rewards = []
    ended = False
    while not ended:
        action = learner.act(obs[None, None])[0, 0]
        obs, reward, terminated, truncated, info = env.step(action)
        velocity.append(info["payload_velocity"])
        rewards.append(reward)
        ended = terminated or truncated
    record = rollout(AdaptiveController(), scenario, seed=seed, max_steps=150)
    assert record.alive[-1, 0]
    np.testing.assert_allclose(np.array(velocity), record.payload_velocity[:, 0], atol=1e-12)
    np.testing.assert_allclose(rewards, record.reward[1:, 0, 0], atol=1e-12)
    # the comparison is sensitive: a passive learner (action 0) gives another trajectory
    env.reset(seed=seed)
    passive = [env.unwrapped.batch.sim.payload_velocity[0].copy()]
    for _ in range(150):
        _, _, terminated, truncated, info = env.step(np.zeros(3, np.float32))
        passive.append(info["payload_velocity"])
        if terminated or truncated:
            break
    n = len(passive)
    assert not np.allclose(np.array(passive), record.payload_velocity[:n, 0], atol=1e-3)


# --- the vector env ------------------------------------------------------------------------
@pytest.mark.parametrize("env_id", IDS)
def test_make_vec_is_the_batched_vector_env(env_id):
    B = 3
    venv = gym.make_vec(env_id, num_envs=B, scenario="ring", n_agents=4)
    assert type(venv) is TransportVectorEnv
    assert not isinstance(venv, SyncVectorEnv)
    assert venv.batch.n_envs == B  # one batched simulation, not B copies of the env
    assert venv.metadata["autoreset_mode"] == AutoresetMode.SAME_STEP
    dim = _obs_dim(env_id, 4)
    assert venv.single_observation_space.shape == (dim,)
    assert venv.observation_space.shape == (B, dim)
    assert venv.action_space.shape == (B, 12 if env_id == CENTRAL else 3)
    assert venv.observation_space.dtype == np.float32
    obs, infos = venv.reset(seed=0)
    assert obs.shape == (B, dim) and obs.dtype == np.float32
    obs, reward, terminated, truncated, infos = venv.step(venv.action_space.sample())
    assert obs.shape == (B, dim) and obs.dtype == np.float32
    assert reward.shape == (B,) and reward.dtype == np.float64
    assert terminated.shape == truncated.shape == (B,)
    assert terminated.dtype == truncated.dtype == np.bool_
    venv.close()


class _LearnerController:
    """The AdaptiveController's action for what the learner controls, batched: all N arms
    (centralized) or am_0 alone (partner); restarts the estimates of envs that reset."""

    def __init__(self, env_id: str, spec, n_envs: int) -> None:
        self.central = env_id == CENTRAL
        if self.central:
            self.controller = AdaptiveController()
            self.controller.reset(spec, n_envs=n_envs)
        else:
            one = dataclasses.replace(
                spec, n_agents=1, squeeze_setpoints=np.asarray(spec.squeeze_setpoints)[:1]
            )
            self.controller = AdaptiveController()
            self.controller.reset(one, n_envs=n_envs)
        self.n_agents = spec.n_agents

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        B = obs.shape[0]
        per_agent = obs.reshape(B, self.n_agents if self.central else 1, -1)
        return self.controller.act(per_agent).reshape(B, -1).astype(np.float32)

    def reset_envs(self, mask: np.ndarray) -> None:
        self.controller.reset_envs(mask)


@pytest.mark.parametrize("env_id", IDS)
def test_vector_autoreset_same_step(env_id):
    """Envs 0 and 2 run the adaptive law (truncate at max_episode_steps), env 1 shakes at
    random (terminates early): an ended env reports its last obs, then starts afresh."""
    B, H = 3, 20
    venv = gym.make_vec(env_id, num_envs=B, max_episode_steps=H, max_deformation=0.05)
    seen = spy_steps(venv.batch)
    obs, _ = venv.reset(seed=0)
    reset_obs = obs.copy()
    np.testing.assert_array_equal(reset_obs[0], reset_obs[1])  # paper-5.1: deterministic
    controller = _LearnerController(env_id, venv.task_spec, B)
    rng = np.random.default_rng(1)
    dim = venv.single_action_space.shape[0]
    ended_kinds = {"terminated": 0, "truncated": 0}
    for t in range(1, 3 * H + 1):
        actions = controller(obs)
        actions[1] = rng.uniform(-1.0, 1.0, dim)
        obs, _, terminated, truncated, infos = venv.step(actions)
        ended = terminated | truncated
        last = venv.view.observe(seen[-1])
        assert not terminated[0] and not terminated[2]
        assert truncated[0] == truncated[2] == (t % H == 0)
        assert not (terminated & truncated).any()
        if not ended.any():
            assert "final_obs" not in infos
            np.testing.assert_array_equal(obs, last)
            continue
        controller.reset_envs(ended)
        np.testing.assert_array_equal(infos["_final_obs"], ended)
        for b in range(B):
            if ended[b]:
                np.testing.assert_array_equal(infos["final_obs"][b], last[b])
                np.testing.assert_array_equal(obs[b], reset_obs[b])  # a fresh episode
                assert venv.batch.sim.steps[b] == 0
                ended_kinds["terminated" if terminated[b] else "truncated"] += 1
            else:
                assert infos["final_obs"][b] is None
                np.testing.assert_array_equal(obs[b], last[b])  # unaffected by the reset
    assert ended_kinds["terminated"] >= 2 and ended_kinds["truncated"] >= 6


def test_vector_final_info_as_documented():
    """TransportVectorEnv's docstring: infos["final_info"] carries an ended env's info."""
    venv = gym.make_vec(CENTRAL, num_envs=2, max_episode_steps=3)
    venv.reset(seed=0)
    for _ in range(3):
        _, _, terminated, truncated, infos = venv.step(np.zeros((2, 6), np.float32))
    assert truncated.all()
    assert "final_info" in infos, sorted(infos)
    np.testing.assert_array_equal(infos["_final_info"], terminated | truncated)


def _single_transitions(env, seed: int, actions: np.ndarray):
    """(obs, reward, terminated, truncated) of a single env over consecutive episodes."""
    rows = []
    obs, _ = env.reset(seed=seed)
    for a in actions:
        next_obs, reward, terminated, truncated, _ = env.step(a)
        rows.append((obs, reward, terminated, truncated, next_obs))
        obs = env.reset()[0] if terminated or truncated else next_obs
    return rows


def _vector_transitions(venv, seed: int, actions: np.ndarray):
    rows = []
    obs, _ = venv.reset(seed=seed)
    for a in actions:
        new_obs, reward, terminated, truncated, infos = venv.step(a[None])
        ended = terminated[0] or truncated[0]
        next_obs = infos["final_obs"][0] if ended else new_obs[0]
        rows.append((obs[0], reward[0], terminated[0], truncated[0], next_obs))
        obs = new_obs
    return rows


def _assert_same_transitions(single, vector):
    assert len(single) == len(vector)
    ends = 0
    for k, (a, b) in enumerate(zip(single, vector)):
        np.testing.assert_array_equal(a[0], b[0], err_msg=f"obs at step {k}")
        assert a[1] == b[1], f"reward at step {k}"
        assert (a[2], a[3]) == (bool(b[2]), bool(b[3])), f"end flags at step {k}"
        np.testing.assert_array_equal(a[4], b[4], err_msg=f"next obs at step {k}")
        ends += a[2] or a[3]
    assert ends >= 2  # several episodes, autoreset included


@pytest.mark.parametrize("env_id", IDS)
def test_vector_b1_reproduces_single_env_paper(env_id):
    """gymnasium.make vs gymnasium.make_vec, deterministic scenario, two 200-step episodes."""
    actions = np.random.default_rng(0).uniform(-0.2, 0.2, (450, 6 if env_id == CENTRAL else 3))
    actions = actions.astype(np.float32)
    single = _single_transitions(gym.make(env_id), 5, actions)
    vector = _vector_transitions(gym.make_vec(env_id, num_envs=1), 5, actions)
    _assert_same_transitions(single, vector)


@pytest.mark.parametrize("env_id", IDS)
def test_vector_b1_reproduces_single_env_randomized(env_id):
    """calt_env.make_gym vs make_gym_vec on a randomized scenario with the same seed."""
    actions = np.random.default_rng(1).uniform(-0.3, 0.3, (200, 6 if env_id == CENTRAL else 3))
    actions = actions.astype(np.float32)
    single = _single_transitions(calt_env.make_gym(env_id, "randomized", max_steps=60), 9, actions)
    vector = _vector_transitions(
        calt_env.make_gym_vec(env_id, 1, "randomized", max_steps=60), 9, actions
    )
    _assert_same_transitions(single, vector)


def test_vector_b1_reproduces_gym_make_randomized():
    """gymnasium.make(id, scenario="randomized") and gymnasium.make_vec(id, 1, same) with
    the same seed should draw the same episode (both truncate at the registered 200)."""
    actions = np.zeros((60, 6), np.float32)
    single = _single_transitions(gym.make(CENTRAL, scenario="randomized"), 3, actions)
    vector = _vector_transitions(gym.make_vec(CENTRAL, 1, scenario="randomized"), 3, actions)
    np.testing.assert_array_equal(single[0][0], vector[0][0], err_msg="first reset obs")
    for k, (a, b) in enumerate(zip(single, vector)):
        np.testing.assert_array_equal(a[4], b[4], err_msg=f"obs after step {k}")


def test_vector_keeps_a_shorter_max_steps_override():
    """gymnasium.make(id, max_steps=50) ends at 50 (the env's own limit inside the 200-step
    TimeLimit); gymnasium.make_vec(id, max_steps=50) should end there too."""
    single = gym.make(CENTRAL, max_steps=50)
    single.reset(seed=0)
    steps = 1
    while not any(single.step(np.zeros(6, np.float32))[2:4]):
        steps += 1
    assert steps == 50
    venv = gym.make_vec(CENTRAL, num_envs=2, max_steps=50)
    venv.reset(seed=0)
    for t in range(1, 51):
        _, _, terminated, truncated, _ = venv.step(np.zeros((2, 6), np.float32))
        assert not terminated.any()
        assert truncated.all() == (t == 50), f"step {t}: truncated={truncated}"


@pytest.mark.parametrize("env_id", IDS)
def test_bad_actions_raise_value_error(env_id):
    B = 2
    venv = gym.make_vec(env_id, num_envs=B)
    env = gym.make(env_id)
    dim = venv.single_action_space.shape[0]
    venv.reset(seed=0)
    env.reset(seed=0)
    nan = np.zeros((B, dim), np.float32)
    nan[1, 0] = np.nan
    for bad in (nan, np.zeros((B, dim + 1)), np.zeros(dim), np.zeros((B + 1, dim))):
        with pytest.raises(ValueError):
            venv.step(bad)
    for bad in (nan[1], np.zeros(dim + 1), np.full(dim, np.inf), np.zeros((1, dim))):
        with pytest.raises(ValueError):
            env.step(bad)
    # a refused action leaves the episode intact: the same good step still works
    obs, *_ = venv.step(np.zeros((B, dim), np.float32))
    assert np.all(np.isfinite(obs))
