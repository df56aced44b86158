"""The SB3 VecEnv of calt_env.make_vec_env (B environments x N agents, environment-major):
SB3's wrappers, per-environment autoreset, truncation flags, seeding, equality with a
reference adapter over the PettingZoo ParallelEnv, the SuperSuit path it replaces, and
SB3Predictor with evaluate_policy."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest
import supersuit as ss
from stable_baselines3 import PPO
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.vec_env import VecCheckNan, VecMonitor, VecNormalize
from stable_baselines3.common.vec_env.base_vec_env import VecEnv

import calt_env
from calt_env.baselines import AdaptiveController, ZeroPolicy
from calt_env.policy import SB3Predictor
from calt_env.task import REASONS
from tests.helpers import spy_steps


def _rollout(venv: VecEnv, actions: np.ndarray, reset: bool = True):
    """obs (T+1, E, d), rewards, dones (T, E), infos (T lists) under fixed actions."""
    obs = [venv.reset()] if reset else []
    rewards, dones, infos = [], [], []
    for a in actions:
        o, r, d, i = venv.step(a)
        obs.append(o)
        rewards.append(r)
        dones.append(d)
        infos.append(i)
    return np.array(obs), np.array(rewards), np.array(dones), infos


# --- SB3 wrappers, spaces --------------------------------------------------------------------
@pytest.mark.parametrize(
    ("scenario", "kw", "n_envs"),
    [
        ("paper-5.1", {"max_steps": 60}, 3),
        ("ring", {"n_agents": 4, "max_steps": 60}, 2),
        ("randomized", {"action_mode": "force", "max_steps": 60}, 4),
    ],
    ids=["paper-5.1", "ring-4", "randomized-force"],
)
def test_sb3_wrappers_step_random_actions(scenario, kw, n_envs):
    venv = calt_env.make_vec_env(scenario, n_envs=n_envs, seed=0, **kw)
    N = venv.config.n_agents
    assert venv.num_envs == n_envs * N
    assert venv.observation_space.dtype == np.float32
    assert venv.action_space.dtype == np.float32
    assert venv.observation_space.shape == (venv.task_spec.obs_dim,)
    assert venv.action_space.shape == (3,)
    wrapped = VecNormalize(VecMonitor(VecCheckNan(venv, raise_exception=True)), gamma=0.99)
    obs = wrapped.reset()
    assert obs.shape == (n_envs * N, venv.task_spec.obs_dim)
    rng = np.random.default_rng(0)
    episodes = 0
    for _ in range(150):
        actions = rng.uniform(-1.0, 1.0, (wrapped.num_envs, 3)).astype(np.float32)
        obs, rewards, dones, infos = wrapped.step(actions)
        assert obs.shape == (n_envs * N, venv.task_spec.obs_dim)
        assert rewards.shape == dones.shape == (n_envs * N,)
        assert dones.dtype == np.bool_
        assert np.all(np.isfinite(obs)) and np.all(np.isfinite(rewards))
        assert len(infos) == n_envs * N
        episodes += sum("episode" in info for info in infos)
    assert episodes > 0  # VecMonitor saw whole episodes end
    # NaN actions are caught by VecCheckNan before they reach the env
    with pytest.raises(ValueError):
        wrapped.step(np.full((wrapped.num_envs, 3), np.nan, np.float32))


def test_raw_step_types_and_bad_actions():
    venv = calt_env.make_vec_env("paper-5.1", n_envs=2, seed=0)
    obs = venv.reset()
    assert obs.dtype == np.float32
    obs, rewards, dones, infos = venv.step(np.zeros((4, 3), np.float32))
    assert obs.dtype == rewards.dtype == np.float32
    assert dones.dtype == np.bool_
    assert infos == [{}, {}, {}, {}]
    for bad in (np.zeros((2, 3)), np.zeros((4, 2)), np.full((4, 3), np.inf)):
        with pytest.raises(ValueError):
            venv.step(bad)


@pytest.mark.parametrize("overrides", [{}, {"force_noise": 0.2}], ids=["plain", "noisy"])
def test_a_non_finite_action_raises_from_step_wait_and_changes_nothing(overrides):
    venv = calt_env.make_vec_env("paper-5.1", n_envs=2, seed=0, **overrides)
    twin = calt_env.make_vec_env("paper-5.1", n_envs=2, seed=0, **overrides)
    venv.reset(), twin.reset()
    rng = np.random.default_rng(1)
    for _ in range(3):
        actions = rng.uniform(-1.0, 1.0, (4, 3)).astype(np.float32)
        venv.step(actions), twin.step(actions)
    bad = np.zeros((4, 3), np.float32)
    bad[3, 1] = np.nan
    venv.step_async(bad)  # dtype and shape pass here; the value is the step's to refuse
    with pytest.raises(ValueError, match="contains NaN or inf"):
        venv.step_wait()
    with pytest.raises(RuntimeError, match="without step_async"):
        venv.step_wait()  # the refused actions are not kept for another try
    actions = rng.uniform(-1.0, 1.0, (4, 3)).astype(np.float32)
    for got, want in zip(venv.step(actions), twin.step(actions)):  # as if never sent
        if isinstance(want, np.ndarray):
            np.testing.assert_array_equal(got, want)
        else:
            assert got == want


# --- autoreset and truncation ----------------------------------------------------------------
CONFIG = dict(max_steps=30, max_deformation=0.05)  # paper-5.1, short episodes, a tight limit


def _mixed_actions(rng: np.random.Generator, B: int, N: int, shaky: tuple[int, ...]):
    """Zero for calm environments (they run to max_steps), large random for `shaky` ones
    (they tear the payload loose early)."""
    actions = np.zeros((B, N, 3), np.float32)
    for b in shaky:
        actions[b] = rng.uniform(-1.0, 1.0, (N, 3))
    return actions.reshape(B * N, 3)


def test_each_environment_auto_resets_on_its_own():
    B, N, T = 4, 2, 100
    venv = calt_env.make_vec_env("paper-5.1", n_envs=B, seed=0, **CONFIG)
    seen = spy_steps(venv.batch)
    obs = venv.reset()
    first = obs.copy()
    vel = venv.obs_layout["velocity"]
    calm = calt_env.make_vec_env("paper-5.1", n_envs=1, seed=0, **CONFIG)
    calm_obs = calm.reset()
    rng = np.random.default_rng(2)
    counts = {"terminated": 0, "truncated": 0}
    steps_in_episode = np.zeros(B, dtype=int)
    for _ in range(T):
        obs, _, dones, infos = venv.step(_mixed_actions(rng, B, N, shaky=(1, 3)))
        calm_obs, _, calm_dones, _ = calm.step(np.zeros((N, 3), np.float32))
        last = seen[-1].reshape(B * N, -1)  # what the batch observed before any reset
        steps_in_episode += 1
        for b in range(B):
            rows = slice(b * N, (b + 1) * N)
            ended = dones[rows]
            assert ended.all() or not ended.any()  # an environment's agents end together
            if not ended.any():
                assert infos[b * N : (b + 1) * N] == [{}] * N
                np.testing.assert_array_equal(obs[rows], last[rows])
                continue
            truncated = steps_in_episode[b] == CONFIG["max_steps"]
            for k in range(b * N, (b + 1) * N):
                np.testing.assert_array_equal(infos[k]["terminal_observation"], last[k])
                assert infos[k]["TimeLimit.truncated"] is bool(truncated)
                reason = REASONS[infos[k]["termination_code"]]
                assert reason == "max_steps" if truncated else reason != "max_steps"
            counts["truncated" if truncated else "terminated"] += 1
            # the next obs is the start of a new episode: at rest, at t = 0, as at reset()
            np.testing.assert_array_equal(obs[rows], first[rows])
            assert np.all(obs[rows][:, vel] == 0.0)
            assert venv.batch.sim.steps[b] == 0 and venv.batch.sim.time[b] == 0.0
            steps_in_episode[b] = 0
        # calm environments 0 and 2 are not disturbed by the resets of 1 and 3
        for b in (0, 2):
            np.testing.assert_array_equal(obs[b * N : (b + 1) * N], calm_obs)
            assert (dones[b * N] == calm_dones[0]).all()
    assert counts["terminated"] >= 4  # several terminations in the shaky environments
    assert counts["truncated"] >= 6  # environments 0 and 2 at t = 30, 60, 90


def test_truncation_and_termination_in_the_same_step_are_told_apart():
    """Env 0 (shaky) is torn loose at the step where env 1 (calm) hits max_steps."""
    B, N = 2, 2
    # find when a shaky env 0 terminates, then set max_steps to that step
    probe = calt_env.make_vec_env("paper-5.1", n_envs=B, seed=0, max_deformation=0.05)
    probe.reset()
    rng = np.random.default_rng(5)
    actions = []
    for _ in range(200):
        actions.append(_mixed_actions(rng, B, N, shaky=(0,)))
        _, _, dones, infos = probe.step(actions[-1])
        if dones[0]:
            assert infos[0]["TimeLimit.truncated"] is False
            break
    else:
        pytest.fail("the shaky environment was never torn loose")
    t = len(actions)
    assert t > 1 and not dones[2]
    venv = calt_env.make_vec_env("paper-5.1", n_envs=B, seed=0, max_deformation=0.05, max_steps=t)
    venv.reset()
    for a in actions:
        _, _, dones, infos = venv.step(a)
    assert dones.all()
    assert [info["TimeLimit.truncated"] for info in infos] == [False, False, True, True]
    assert REASONS[infos[0]["termination_code"]] == "deformation_limit"
    assert REASONS[infos[2]["termination_code"]] == "max_steps"


# --- seeding -----------------------------------------------------------------------------------
def _random_actions(seed: int, T: int, entries: int) -> np.ndarray:
    return np.random.default_rng(seed).uniform(-0.3, 0.3, (T, entries, 3)).astype(np.float32)


def test_seed_argument_reproduces_rollouts():
    actions = _random_actions(0, 120, 6)
    runs = [
        _rollout(calt_env.make_vec_env("randomized", n_envs=3, seed=11, max_steps=40), actions)
        for _ in range(2)
    ]
    np.testing.assert_array_equal(runs[0][0], runs[1][0])
    np.testing.assert_array_equal(runs[0][1], runs[1][1])
    np.testing.assert_array_equal(runs[0][2], runs[1][2])
    assert runs[0][2].any()  # autoresets happened (and drew the same new episodes)
    other = _rollout(calt_env.make_vec_env("randomized", n_envs=3, seed=12, max_steps=40), actions)
    assert not np.array_equal(runs[0][0][0], other[0][0])  # a different seed, other episodes
    # the seed applies to the first reset only; a second reset() continues the Generator
    venv = calt_env.make_vec_env("randomized", n_envs=3, seed=11, max_steps=40)
    assert np.array_equal(venv.reset(), runs[0][0][0])
    assert not np.array_equal(venv.reset(), runs[0][0][0])


def test_vecenv_seed_then_reset_reproduces_rollouts():
    actions = _random_actions(1, 100, 4)
    venv = calt_env.make_vec_env("randomized", n_envs=2, max_steps=40)
    venv.seed(21)
    a = _rollout(venv, actions)
    venv.seed(21)
    b = _rollout(venv, actions)
    fresh = calt_env.make_vec_env("randomized", n_envs=2, seed=21, max_steps=40)
    c = _rollout(fresh, actions)
    for x, y in ((a, b), (a, c)):
        for k in range(3):
            np.testing.assert_array_equal(x[k], y[k])
    venv.seed(22)
    d = _rollout(venv, actions)
    assert not np.array_equal(a[0][0], d[0][0])
    assert not np.array_equal(a[1], d[1])


# --- a reference adapter over the ParallelEnv ----------------------------------------------
class ParallelReferenceVecEnv(VecEnv):
    """The obvious SB3 VecEnv over B separate calt_env.parallel_env instances, stepped
    one by one through their dict API (SB3's DummyVecEnv takes one gymnasium.Env per entry,
    which a shared-step multi-agent env cannot be split into). Entry b * N + i is agent i of
    environment b; an ended environment is reset at once, with terminal_observation and
    TimeLimit.truncated in each of its agents' infos. Environment b is seeded seed + b."""

    render_mode = None

    def __init__(self, scenario: str, n_envs: int, seed: int | None = None, **overrides: Any):
        self.envs = [calt_env.parallel_env(scenario, **overrides) for _ in range(n_envs)]
        self.agents = self.envs[0].possible_agents
        first = self.agents[0]
        super().__init__(
            n_envs * len(self.agents),
            self.envs[0].observation_space(first),
            self.envs[0].action_space(first),
        )
        self._first_seed = seed
        self._actions = None

    def reset(self) -> np.ndarray:
        seed = self._seeds[0] if self._seeds[0] is not None else self._first_seed
        self._first_seed = None
        rows = []
        for b, env in enumerate(self.envs):
            obs, _ = env.reset(seed=None if seed is None else seed + b)
            rows += [obs[a] for a in self.agents]
        self._reset_seeds()
        return np.stack(rows)

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = actions

    def step_wait(self):
        N = len(self.agents)
        obs_rows, rewards, dones, infos = [], [], [], []
        for b, env in enumerate(self.envs):
            actions = {a: self._actions[b * N + i] for i, a in enumerate(self.agents)}
            obs, reward, term, trunc, info = env.step(actions)
            ended = False
            for a in self.agents:
                done = term[a] or trunc[a]
                ended |= done
                rewards.append(reward[a])
                dones.append(done)
                if done:
                    infos.append(
                        {
                            "terminal_observation": obs[a].copy(),
                            "TimeLimit.truncated": trunc[a] and not term[a],
                            "termination_code": info[a]["termination_code"],
                        }
                    )
                else:
                    infos.append({})
            if ended:
                obs, _ = env.reset()
            obs_rows += [obs[a] for a in self.agents]
        return np.stack(obs_rows), np.array(rewards, np.float32), np.array(dones), infos

    def close(self) -> None:
        for env in self.envs:
            env.close()

    def get_attr(self, attr_name, indices=None):
        return [getattr(self, attr_name) for _ in self._get_indices(indices)]

    def set_attr(self, attr_name, value, indices=None):
        setattr(self, attr_name, value)

    def env_method(self, method_name, *args, indices=None, **kwargs):
        return [getattr(self, method_name)(*args, **kwargs) for _ in self._get_indices(indices)]

    def env_is_wrapped(self, wrapper_class, indices=None):
        return [False for _ in self._get_indices(indices)]


def _assert_same_transitions(a, b):
    obs_a, rew_a, done_a, info_a = a
    obs_b, rew_b, done_b, info_b = b
    np.testing.assert_array_equal(obs_a, obs_b)
    np.testing.assert_array_equal(rew_a, rew_b)
    np.testing.assert_array_equal(done_a, done_b)
    assert rew_a.dtype == rew_b.dtype and done_a.dtype == done_b.dtype
    for t, (row_a, row_b) in enumerate(zip(info_a, info_b)):
        for k, (x, y) in enumerate(zip(row_a, row_b)):
            # Monitor's statistics are checked in test_episode_statistics_as_a_monitor
            x, y = ({key: v for key, v in d.items() if key != "episode"} for d in (x, y))
            assert set(x) == set(y), (t, k)
            if "terminal_observation" in x:
                np.testing.assert_array_equal(x["terminal_observation"], y["terminal_observation"])
                assert x["TimeLimit.truncated"] is y["TimeLimit.truncated"]
                assert x["termination_code"] == y["termination_code"]


@pytest.mark.parametrize(
    ("scenario", "n_envs", "kw", "shaky"),
    [
        ("paper-5.1", 3, CONFIG, (1,)),
        ("randomized", 1, {"max_steps": 40, "max_deformation": 0.08}, ()),
    ],
    ids=["paper-5.1-B3", "randomized-B1"],
)
def test_matches_reference_adapter_over_parallel_env(scenario, n_envs, kw, shaky):
    N = 2
    rng = np.random.default_rng(3)
    actions = np.stack(
        [
            _mixed_actions(rng, n_envs, N, shaky)
            + rng.uniform(-0.2, 0.2, (n_envs * N, 3)).astype(np.float32)
            for _ in range(130)
        ]
    )
    ours = _rollout(calt_env.make_vec_env(scenario, n_envs=n_envs, seed=4, **kw), actions)
    reference = _rollout(ParallelReferenceVecEnv(scenario, n_envs, seed=4, **kw), actions)
    _assert_same_transitions(ours, reference)
    flags = [
        info["TimeLimit.truncated"]
        for row in ours[3]
        for info in row
        if "TimeLimit.truncated" in info
    ]
    assert len(flags) >= 3 * N  # several episodes ended ...
    if shaky:
        assert True in flags and False in flags  # ... by truncation and by termination


# --- SuperSuit ---------------------------------------------------------------------------------
def _supersuit_venv(n: int = 2, **kw):
    return ss.concat_vec_envs_v1(
        ss.pettingzoo_env_to_vec_env_v1(calt_env.parallel_env(**kw)),
        num_vec_envs=n,
        base_class="stable_baselines3",
    )


def test_supersuit_path_steps_like_make_vec_env():
    venv = _supersuit_venv(2, max_steps=25)
    assert venv.num_envs == 4
    ours = calt_env.make_vec_env("paper-5.1", n_envs=2, max_steps=25)
    actions = _random_actions(6, 60, 4)
    theirs = _rollout(venv, actions)
    mine = _rollout(ours, actions)
    # stepping works and, on the deterministic scenario, follows the same dynamics
    np.testing.assert_allclose(theirs[0], mine[0], atol=1e-6)
    np.testing.assert_allclose(theirs[1], mine[1], atol=1e-6)
    np.testing.assert_array_equal(theirs[2], mine[2])
    for row_t, row_m in zip(theirs[3], mine[3]):
        for x, y in zip(row_t, row_m):
            if "terminal_observation" in y:
                np.testing.assert_allclose(
                    x["terminal_observation"], y["terminal_observation"], atol=1e-6
                )
    venv.close()


def test_supersuit_known_defects_remain():
    """What make_vec_env exists to fix, asserted as SuperSuit 3.x behaves today."""
    venv = _supersuit_venv(2)
    # 1. PPO(seed=...) calls venv.seed(), which the ConcatVecEnv underneath lacks
    with pytest.raises(AttributeError, match="'ConcatVecEnv' object has no attribute 'seed'"):
        PPO("MlpPolicy", venv, seed=0, n_steps=8, batch_size=8, device="cpu")
    # ... whereas on make_vec_env it is accepted
    PPO("MlpPolicy", calt_env.make_vec_env(n_envs=2), seed=0, n_steps=8, batch_size=8)
    # 2. at truncation (max_steps) the infos never say TimeLimit.truncated, so SB3 treats the
    #    time limit as a true terminal state; and they are the reset's infos, not the last
    #    step's (termination_reason None instead of "max_steps")
    venv = _supersuit_venv(2, max_steps=20)
    venv.reset()
    for t in range(1, 21):
        _, _, dones, infos = venv.step(np.zeros((4, 3), np.float32))
        assert dones.all() == (t == 20)
        assert not any("TimeLimit.truncated" in info for info in infos)
    assert all("terminal_observation" in info for info in infos)
    assert [REASONS[info["termination_code"]] for info in infos] == [None] * 4
    venv.close()
    # the same step on make_vec_env
    ours = calt_env.make_vec_env("paper-5.1", n_envs=2, max_steps=20)
    ours.reset()
    for _ in range(20):
        _, _, dones, infos = ours.step(np.zeros((4, 3), np.float32))
    assert dones.all()
    assert [info["TimeLimit.truncated"] for info in infos] == [True] * 4
    assert [REASONS[info["termination_code"]] for info in infos] == ["max_steps"] * 4


# --- SB3Predictor with evaluate_policy ---------------------------------------------------------
def test_sb3_predictor_evaluate_policy_adaptive_beats_zero():
    B = 2
    results = {}
    for name, policy in (("adaptive", AdaptiveController()), ("zero", ZeroPolicy())):
        venv = calt_env.make_vec_env("paper-5.1", n_envs=B, seed=0)
        predictor = SB3Predictor(policy, venv.task_spec, n_envs=B, seed=0)
        mean, std = evaluate_policy(
            predictor, venv, n_eval_episodes=2 * B * 2, deterministic=True, warn=False
        )
        results[name] = mean
        assert np.isfinite(mean) and np.isfinite(std)
    assert results["adaptive"] > results["zero"]
    assert results["adaptive"] < 0.0  # rewards are costs


def test_sb3_predictor_restarts_estimates_of_reset_environments():
    """episode_start restarts the adaptive estimates of the environments that reset: the
    second episode replays the first (paper-5.1 is deterministic)."""
    B, N = 2, 2
    venv = calt_env.make_vec_env("paper-5.1", n_envs=B, seed=0, max_steps=50)
    predictor = SB3Predictor(AdaptiveController(), venv.task_spec, n_envs=B)
    obs = venv.reset()
    starts = np.ones(B * N, dtype=bool)
    history = []
    for _ in range(100):
        action, _ = predictor.predict(obs, episode_start=starts)
        history.append(action)
        obs, _, starts, _ = venv.step(action)
    history = np.array(history)
    np.testing.assert_array_equal(history[:50], history[50:])
    # without episode_start the estimates carry over and the second episode differs
    predictor = SB3Predictor(AdaptiveController(), venv.task_spec, n_envs=B)
    obs = venv.reset()
    carried = []
    for _ in range(100):
        action, _ = predictor.predict(obs)
        carried.append(action)
        obs, *_ = venv.step(action)
    assert not np.allclose(np.array(carried)[50:], history[50:])


# --- Monitor's episode statistics, step before reset, counts -----------------------------------
def test_episode_statistics_as_a_monitor():
    """Ended entries carry info["episode"] = {r, l, t} exactly as VecMonitor computes them."""
    B, N, T = 2, 2, 15
    ours = calt_env.make_vec_env("randomized", n_envs=B, seed=3, max_steps=T)
    monitored = VecMonitor(calt_env.make_vec_env("randomized", n_envs=B, seed=3, max_steps=T))
    ours.reset(), monitored.reset()
    rng = np.random.default_rng(0)
    seen = 0
    for _ in range(2 * T + 3):
        action = rng.uniform(-1, 1, (B * N, 3)).astype(np.float32)
        _, _, dones, infos = ours.step(action)
        _, _, _, reference = monitored.step(action)
        for k in range(B * N):
            assert ("episode" in infos[k]) == bool(dones[k])
            if dones[k]:
                seen += 1
                assert infos[k]["episode"]["l"] == reference[k]["episode"]["l"] == T
                assert np.isclose(infos[k]["episode"]["r"], reference[k]["episode"]["r"])
                assert infos[k]["episode"]["t"] >= 0.0
    assert seen == 2 * B * N


def test_episode_returns_and_lengths_restart_with_each_environments_episode():
    """Episodes that end at different steps (torn early, or cut at max_steps): each ended
    entry reports the float64 sum of exactly the float32 rewards it was handed since its
    own episode began, and that episode's length; a reset() mid-episode restarts both."""
    B, N = 4, 2
    venv = calt_env.make_vec_env("paper-5.1", n_envs=B, seed=0, **CONFIG)
    venv.reset()
    rng = np.random.default_rng(5)
    sums, lengths, ends = np.zeros(B * N), np.zeros(B * N, dtype=int), 0
    for t in range(3 * CONFIG["max_steps"]):
        if t == 7:
            venv.reset()
            sums[:], lengths[:] = 0.0, 0
        _, rewards, dones, infos = venv.step(_mixed_actions(rng, B, N, shaky=(0, 2)))
        assert rewards.dtype == np.float32
        sums += rewards
        lengths += 1
        for k in np.flatnonzero(dones):
            assert infos[k]["episode"]["r"] == sums[k]  # the same float64 sum, exactly
            assert infos[k]["episode"]["l"] == lengths[k]
            ends += 1
        sums[dones], lengths[dones] = 0.0, 0
    assert ends > 4 * B * N  # the shaky environments ended several times, the calm ones too


def test_evaluate_policy_does_not_warn_and_uses_the_episode_returns():
    venv = calt_env.make_vec_env("paper-5.1", n_envs=2, seed=0, max_steps=20)
    predictor = SB3Predictor(ZeroPolicy(), venv.task_spec, n_envs=2)
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("error")
        returns, lengths = evaluate_policy(
            predictor, venv, n_eval_episodes=4, return_episode_rewards=True
        )
    assert lengths == [20] * 4
    assert all(np.isfinite(returns))


def test_ppo_logs_episode_statistics_without_vecmonitor():
    venv = calt_env.make_vec_env("paper-5.1", n_envs=1, seed=0, max_steps=8)
    model = PPO("MlpPolicy", venv, n_steps=16, batch_size=16, n_epochs=1, seed=0, device="cpu")
    model.learn(32)
    assert len(model.ep_info_buffer) > 0  # what ep_rew_mean / ep_len_mean are computed from
    assert model.ep_info_buffer[0]["l"] == 8


def test_step_before_reset_raises():
    venv = calt_env.make_vec_env("paper-5.1", n_envs=1)
    with pytest.raises(RuntimeError, match="reset"):
        venv.step(np.zeros((2, 3), np.float32))
    venv.reset()
    venv.step(np.zeros((2, 3), np.float32))


@pytest.mark.parametrize("n", [True, 2.0, 0, "2", None])
def test_make_vec_env_bad_n_envs(n):
    with pytest.raises(ValueError, match="n_envs"):
        calt_env.make_vec_env("paper-5.1", n_envs=n)


def test_sb3_predictor_given_entries_instead_of_environments():
    venv = calt_env.make_vec_env("paper-5.1", n_envs=3)
    predictor = SB3Predictor(ZeroPolicy(), venv.task_spec, n_envs=venv.num_envs)  # 6, not 3
    with pytest.raises(
        ValueError, match=r"n_envs counts environments.*n_envs=venv.num_envs // 2 = 3"
    ):
        predictor.predict(venv.reset())
    with pytest.raises(ValueError, match="n_envs"):
        SB3Predictor(ZeroPolicy(), venv.task_spec, n_envs=1.5)


def test_terminal_observations_share_nothing():
    """Each ended entry's terminal_observation is its own: writing into one changes neither
    another entry's, nor the observations the step returned, nor the next step's."""
    venv = calt_env.make_vec_env("ring", n_envs=3, n_agents=2, max_steps=2)
    venv.reset()
    venv.step(np.zeros((6, 3), np.float32))
    obs, _, dones, infos = venv.step(np.zeros((6, 3), np.float32))
    assert dones.all()
    terminal = [info["terminal_observation"].copy() for info in infos]
    returned = obs.copy()
    infos[0]["terminal_observation"][:] = 99.0
    for k in range(1, 6):
        np.testing.assert_array_equal(infos[k]["terminal_observation"], terminal[k])
    np.testing.assert_array_equal(obs, returned)
    next_obs, _, _, next_infos = venv.step(np.zeros((6, 3), np.float32))
    assert not (next_obs == 99.0).any()
    np.testing.assert_array_equal(infos[1]["terminal_observation"], terminal[1])
