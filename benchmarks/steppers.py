"""The envs the throughput benchmark times, each as a stepper for benchmarks.timing.rates.

A stepper is (fn, work): fn() advances the env once under the next action of a pool of
POOL random actions (ended episodes reset as the env's API does it) and does `work` units
(agent-steps, or env-steps for the single envs). Peers that are not installed give None.
Also: the paths the exact propagator took, per-path step times on one thread, the scripted
controller's batched rollout, and PPO's fps with the env's share of its wall time.
"""

from __future__ import annotations

import time

import numpy as np

import calt_env
from benchmarks.report import Timer
from benchmarks.timing import POOL, WINDOWS, cycle, rate


def parallel_env_stepper(n_agents: int, mode: str):
    """(fn, 1) for `rates`: one ParallelEnv step; a new episode starts when one ends."""
    env = calt_env.parallel_env("ring", n_agents=n_agents, action_mode=mode, max_steps=10**9)
    env.reset(seed=0)
    rng = np.random.default_rng(0)
    actions = cycle(
        [
            {a: rng.uniform(-1.0, 1.0, 3).astype(np.float32) for a in env.possible_agents}
            for _ in range(POOL)
        ]
    )

    def step():
        if not env.agents:
            env.reset()
        env.step(actions())

    return step, 1.0


def batch_rate(
    B: int,
    N: int,
    budget: float,
    propagator: str = "exact",
    scale: float = 1.0,
    antithetic: bool = False,
) -> tuple[float, dict[str, float]]:
    """(agent-steps/s of TransportBatch.step, ended environments reset by autoreset(); the
    paths its steps took, warm-up included: see batch_paths). Actions uniform in [-scale,
    scale]; antithetic: the pool's second half is the first half negated, so that a cycle
    of the pool moves every end-effector back where it started (a pool's mean would
    otherwise drift the arms towards their singularity, the further the more steps the
    budget allows)."""
    step, work, batch = batch_stepper(B, N, propagator, scale, antithetic)
    per_second = rate(step, work, budget)
    return per_second, batch_paths(batch)


def batch_stepper(
    B: int, N: int, propagator: str = "exact", scale: float = 1.0, antithetic: bool = False
):
    """(step, B * N, the TransportBatch) for `rates`, as batch_rate times it, its path
    counts zeroed."""
    from calt_env.batch import TransportBatch

    config = calt_env.scenarios.make("ring", n_agents=N, max_steps=10**9, propagator=propagator)
    batch = TransportBatch(config, B)
    batch.reset(0)
    rng = np.random.default_rng(0)
    pool = [rng.uniform(-scale, scale, (B, N, 3)) for _ in range(POOL)]
    if antithetic:
        pool = pool[: POOL // 2] + [-a for a in pool[: POOL // 2]]
    actions = cycle(pool)

    def step():
        out = batch.step(actions())
        ended = out.terminated | out.truncated
        if ended.any():
            batch.autoreset(out, ended)

    batch.sim.path_counts[:] = 0
    return step, B * N, batch


def batch_paths(batch) -> dict[str, float]:
    """The paths a TransportBatch's steps took since its path counts were zeroed: the
    fractions of environment-steps all in closed form ("exact"), some agents on RK4
    ("mixed"), all on RK4 ("rk4"), and of agent-steps on RK4 sub-steps ("rk4_agents")."""
    from calt_env.physics import kernel

    N = batch.config.n_agents
    total = batch.sim.path_counts.sum(axis=0)
    steps = max(int(total[[kernel.EXACT, kernel.RK4, kernel.MIXED]].sum()), 1)
    paths = {
        "exact": total[kernel.EXACT] / steps,
        "mixed": total[kernel.MIXED] / steps,
        "rk4": total[kernel.RK4] / steps,
        "rk4_agents": total[kernel.RK4_AGENTS] / (steps * N),
    }
    return {k: float(v) for k, v in paths.items()}


# Actions of this scale, in an antithetic pool, keep the ring's arms away from their
# singularity, so that every step of the exact propagator takes its closed form: the two
# paths timed on the same inputs.
SMALL_ACTIONS = 0.05


def path_times(N: int, budget: float, B: int = 1024) -> dict[str, float]:
    """Per-agent-step times (ns) of TransportBatch.step on one numba thread, ring, B
    environments of N agents: under SMALL_ACTIONS, where the exact propagator always takes
    its closed form ("exact", "rk4_small": the two paths on the same inputs), and under the
    random actions ("as_run": the exact propagator with its RK4 agents, "rk4"), with the
    share of agent-steps the random actions put on RK4 ("rk4_agents")."""
    import numba

    threads_before = numba.get_num_threads()
    numba.set_num_threads(1)
    try:
        small, small_paths = batch_rate(B, N, budget, "exact", SMALL_ACTIONS, antithetic=True)
        rk4_small, _ = batch_rate(B, N, budget, "rk4", SMALL_ACTIONS, antithetic=True)
        as_run, paths = batch_rate(B, N, budget, "exact")
        rk4, _ = batch_rate(B, N, budget, "rk4")
    finally:
        numba.set_num_threads(threads_before)
    return {
        "exact": 1e9 / small,
        "rk4_small": 1e9 / rk4_small,
        "small_exact_share": small_paths["exact"],
        "as_run": 1e9 / as_run,
        "rk4": 1e9 / rk4,
        "rk4_agents": paths["rk4_agents"],
    }


def info_floor_stepper(B: int, N: int):
    """(fn, B * N) for `rates`: a VecEnv step that did nothing but build the B * N empty
    info dicts that SB3's VecEnv.step_wait must return, a ceiling for any SB3 VecEnv of
    this many entries."""
    n = B * N
    return (lambda: [{} for _ in range(n)]), n


def vec_env_stepper(B: int, N: int):
    """(fn, B * N) for `rates`: make_vec_env's step (it auto-resets ended environments
    itself)."""
    venv = calt_env.make_vec_env("ring", n_envs=B, seed=0, n_agents=N)
    venv.reset()
    rng = np.random.default_rng(0)
    actions = cycle([rng.uniform(-1.0, 1.0, (B * N, 3)).astype(np.float32) for _ in range(POOL)])

    def step():
        venv.step_async(actions())
        venv.step_wait()

    return step, B * N


def gym_vec_stepper(B: int, N: int):
    """(fn, B * N) for `rates`: the Gymnasium vector env, gymnasium.make_vec with the
    registered vector entry point (one joint action per environment; autoreset
    SAME_STEP)."""
    import gymnasium

    venv = gymnasium.make_vec(
        "calt_env/CooperativeTransport-v0",
        num_envs=B,
        vectorization_mode="vector_entry_point",
        scenario="ring",
        n_agents=N,
        max_steps=10**9,
        max_episode_steps=10**9,
    )
    venv.reset(seed=0)
    rng = np.random.default_rng(0)
    shape = venv.action_space.shape
    actions = cycle([rng.uniform(-1.0, 1.0, shape).astype(np.float32) for _ in range(POOL)])
    return (lambda: venv.step(actions())), B * N


def vmas_stepper(B: int, N: int):
    """(fn, B * N) for `rates`: VMAS transport on CPU (its step does not reset; its
    episodes end only when the package reaches the goal); None where vmas is not
    installed."""
    try:
        import torch
        import vmas
    except ImportError:
        return None
    env = vmas.make_env(
        "transport", num_envs=B, device="cpu", continuous_actions=True, n_agents=N, seed=0
    )
    env.reset()
    torch.manual_seed(0)
    actions = cycle([[env.get_random_action(agent) for agent in env.agents] for _ in range(POOL)])
    return (lambda: env.step(actions())), B * N


def mpe2_stepper():
    """(fn, 1) for `rates`: one step of one MPE2 simple_spread env, a new episode started
    when one ends; None where mpe2 is not installed."""
    import importlib

    for version in ("v4", "v3"):  # mpe2 1.2 ships v4, earlier releases v3
        try:
            simple_spread = importlib.import_module(f"mpe2.simple_spread_{version}")
            break
        except ImportError:
            continue
    else:
        return None
    env = simple_spread.parallel_env(continuous_actions=True, max_cycles=10**9)
    env.reset(seed=0)
    for i, agent in enumerate(env.possible_agents):
        env.action_space(agent).seed(i)
    actions = cycle(
        [{a: env.action_space(a).sample() for a in env.possible_agents} for _ in range(POOL)]
    )

    def step():
        if not env.agents:
            env.reset()
        env.step(actions())

    return step, 1.0


# The scripted-controller figure (from the baseline issue: 1,000 paper-5.1 episodes of 2 s
# in under 10 s, the AdaptiveController acting on every environment of one batch at once).
SCRIPTED_EPISODES = 1000
SCRIPTED_DURATION = 2.0  # s per episode
SCRIPTED_BUDGET = 10.0  # s for the SCRIPTED_EPISODES episodes


def scripted_stepper(episodes: int = SCRIPTED_EPISODES, duration: float = SCRIPTED_DURATION):
    """(fn, env-steps) for `rates`: one calt_env.evaluation.rollout of `episodes` paper-5.1
    episodes of `duration` s in one batch, the AdaptiveController driving them (a new
    controller and the same seed each call)."""
    from calt_env.baselines.adaptive import AdaptiveController
    from calt_env.evaluation import rollout

    steps = int(round(duration / calt_env.scenarios.make("paper-5.1").dt))

    def run():
        rollout(AdaptiveController(), "paper-5.1", seed=0, n_envs=episodes, duration=duration)

    return run, episodes * steps


def ppo_rates(timesteps: int) -> tuple[float, float | None, float, float]:
    """(fps on make_vec_env, fps on SuperSuit's path or None, the env's share of our PPO
    run's wall time, timed inside it, and the same share from its step timed alone)."""
    import torch
    from stable_baselines3 import PPO

    torch.set_num_threads(1)
    venv = calt_env.make_vec_env("paper-5.1", n_envs=16, seed=0)
    model = PPO("MlpPolicy", venv, n_steps=64, batch_size=512, seed=0, device="cpu")
    env_time = _time_env_steps(venv)
    inside = clock_env(venv)
    start = time.perf_counter()
    model.learn(timesteps)
    wall = time.perf_counter() - start
    share = inside.seconds / wall
    ours, share_alone = timesteps / wall, env_time * timesteps / wall
    try:
        import supersuit as ss
    except ImportError:
        return ours, None, share, share_alone
    sv = ss.concat_vec_envs_v1(
        ss.pettingzoo_env_to_vec_env_v1(calt_env.parallel_env()),
        num_vec_envs=16,
        base_class="stable_baselines3",
    )
    model = PPO("MlpPolicy", sv, n_steps=64, batch_size=512, device="cpu")  # no seed: raises
    start = time.perf_counter()
    model.learn(timesteps)
    return ours, timesteps / (time.perf_counter() - start), share, share_alone


def clock_env(venv) -> Timer:
    """A Timer on the VecEnv's step (step_async, then step_wait: what SB3's rollout calls),
    installed on this instance: its seconds from now on. One timer, not one on each half,
    so that less of the timer's own work is counted as the env's."""
    venv.step = Timer(venv.step)
    return venv.step


def _time_env_steps(venv, steps: int = 200) -> float:
    """Seconds of env time per entry-step (one agent-step), zero actions, measured on its
    own: the best of WINDOWS windows of `steps` steps, after one untimed window."""
    venv.reset()
    action = np.zeros((venv.num_envs, 3), np.float32)
    best = float("inf")
    for window in range(WINDOWS + 1):
        start = time.perf_counter()
        for _ in range(steps):
            venv.step_async(action)
            venv.step_wait()
        if window:
            best = min(best, (time.perf_counter() - start) / (steps * venv.num_envs))
    return best
