"""Throughput of the batched simulation, side by side with its peers, in one run.

    python -m benchmarks.throughput [--quick] [--write docs/benchmarks.md] [--no-ppo]

Measures, in this one process:
  1. a single PettingZoo ParallelEnv step() for N = 2, 4, 8 ("ring"), both action modes;
  2. agent-steps/s of TransportBatch.step and of calt_env.make_vec_env for
     B in (1, 64, 1024, 4096, 16384) and N in (2, 4, 8) ("ring", velocity mode);
  3. the same shapes on VMAS's "transport" scenario on CPU, timed in turn with ours window
     by window, and one env of MPE2's simple_spread (optional: skipped with a message when
     vmas / mpe2 are not installed);
  4. PPO training fps on make_vec_env against SuperSuit's path, and the env's share of that
     run's wall time (its VecEnv.step, step_async then step_wait, timed inside the run);
  5. the per-agent-step time of TransportBatch.step on one thread with each physics path
     (propagator "exact", which hands an agent to RK4 sub-steps where its closed form does
     not hold, and "rk4"), and the share of steps and agent-steps on RK4 under
     the random actions (also per B, N in the batched table).
It prints a table with the ratios and writes it, with a scaling plot, between this
command's markers in --write. Thread counts of torch and numpy are recorded.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

import calt_env
from benchmarks.report import Timer, cpu_times, describe, publish, steal_text
from calt_env.cli import CliParser, command_line, positive, run_cli, writable_file
from calt_env.extras import require

START, END = "<!-- throughput:start -->", "<!-- throughput:end -->"
BATCHES = (1, 64, 1024, 4096, 16384)
AGENTS = (2, 4, 8)
MODES = ("velocity", "force")


WINDOWS = 3  # timing windows per measurement; the fastest is reported, for every env alike


def rate(fn, work: float, budget: float) -> float:
    """work / second of fn(): the best of WINDOWS windows of about budget / WINDOWS s each,
    after one warm-up call. On a shared 2-core machine a neighbour's burst slows single
    windows by up to 2x; the best window is the figure that repeats from run to run."""
    return rates({"fn": (fn, work)}, budget)["fn"]


def rates(steppers: dict[str, tuple], budget: float) -> dict[str, float]:
    """{name: work / second of fn()} for steppers {name: (fn, work)}: after one warm-up call
    of each, WINDOWS rounds in which every fn in turn gets one window of about budget /
    WINDOWS s; each one's best window is reported. Interleaved, the envs compared in a row
    of the table share the machine's slow and fast phases (a neighbour's burst, a slower
    minute, which here swing single figures by up to 2x), instead of one env taking a slow
    minute that the next one misses."""
    for fn, _ in steppers.values():
        fn()
    best = dict.fromkeys(steppers, 0.0)
    for _ in range(WINDOWS):
        for name, (fn, work) in steppers.items():
            calls, start = 0, time.perf_counter()
            while True:
                fn()
                calls += 1
                elapsed = time.perf_counter() - start
                if elapsed >= budget / WINDOWS:
                    break
            best[name] = max(best[name], work * calls / elapsed)
    return best


# Every env, ours and the peers, steps under the same protocol: a pool of POOL random actions
# drawn uniformly over the whole action space before timing, cycled, with ended episodes
# reset as the env's API does it. (A random policy is what RL training starts from. Small or
# zero actions flatter every env: VMAS transport ran 3x faster under zero actions here, as
# its agents never touched the package, and ours 1.6x, as the arms never approached their
# singularity.)
POOL = 16


def _cycle(pool: list):
    """A function returning the pool's items in turn, forever."""
    index = [0]

    def next_item():
        index[0] = (index[0] + 1) % len(pool)
        return pool[index[0]]

    return next_item


def parallel_env_stepper(n_agents: int, mode: str):
    """(fn, 1) for `rates`: one ParallelEnv step; a new episode starts when one ends."""
    env = calt_env.parallel_env("ring", n_agents=n_agents, action_mode=mode, max_steps=10**9)
    env.reset(seed=0)
    rng = np.random.default_rng(0)
    actions = _cycle(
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
    actions = _cycle(pool)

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
    actions = _cycle([rng.uniform(-1.0, 1.0, (B * N, 3)).astype(np.float32) for _ in range(POOL)])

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
    actions = _cycle([rng.uniform(-1.0, 1.0, shape).astype(np.float32) for _ in range(POOL)])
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
    actions = _cycle([[env.get_random_action(agent) for agent in env.agents] for _ in range(POOL)])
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
    actions = _cycle(
        [{a: env.action_space(a).sample() for a in env.possible_agents} for _ in range(POOL)]
    )

    def step():
        if not env.agents:
            env.reset()
        env.step(actions())

    return step, 1.0


def ppo_rates(timesteps: int) -> tuple[float, float | None, float, float]:
    """(fps on make_vec_env, fps on SuperSuit's path or None, the env's share of our PPO
    run's wall time, timed inside it, and the same share from its step timed alone)."""
    import torch
    from stable_baselines3 import PPO

    torch.set_num_threads(1)
    venv = calt_env.make_vec_env("paper-5.1", n_envs=16, seed=0)
    model = PPO("MlpPolicy", venv, n_steps=64, batch_size=512, seed=0, device="cpu")
    env_time = _time_env_steps(venv)
    inside = _clock_env(venv)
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


def _clock_env(venv) -> Timer:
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


def threads() -> str:
    import torch

    return f"torch {torch.get_num_threads()} thread(s); {describe()}"


def main(argv: list[str] | None = None) -> int:
    parser = CliParser(prog="python -m benchmarks.throughput", description=__doc__)
    parser.add_argument("--quick", action="store_true", help="short timing budgets")
    parser.add_argument(
        "--budget", type=float, default=None, help="seconds per measurement (None: 1.5, 0.3)"
    )
    parser.add_argument("--no-ppo", action="store_true", help="skip the PPO fps measurement")
    parser.add_argument("--ppo-timesteps", type=int, default=32_768, help="PPO agent-steps")
    parser.add_argument("--write", type=Path, default=None, help="markdown file to update")
    args = parser.parse_args(argv)
    return run_cli(lambda: _run(args, command_line(parser.prog, argv)), parser.prog)


def _run(args: argparse.Namespace, command: str) -> None:
    if args.budget is not None:
        positive(args.budget, "--budget")
    positive(args.ppo_timesteps, "--ppo-timesteps")
    writable_file(args.write, "--write")
    require("train", "python -m benchmarks.throughput (make_vec_env, PPO)")
    if args.write:
        require("plot", "python -m benchmarks.throughput --write (the scaling figure)")
    budget = args.budget or (0.3 if args.quick else 1.5)

    lines = [
        START,
        "## Throughput",
        "",
        f"Generated by `{command}`.",
        f"Machine: {threads()}.",
        "",
    ]

    header_end = len(lines)  # the targets table goes here once everything is measured
    cpu_before = cpu_times()
    parallel_n2: list[float] = []
    vec_4096_4 = floor_4096_4 = vmas_4096_4 = None
    share = None
    steppers = {(N, mode): parallel_env_stepper(N, mode) for N in AGENTS for mode in MODES}
    mpe2 = mpe2_stepper()
    if mpe2 is not None:
        steppers["mpe2"] = mpe2
    measured = rates(steppers, budget)  # interleaved, as the batched rows below
    mpe = measured.get("mpe2")
    lines += [
        "### One ParallelEnv step (ring scenario)",
        "",
        "| N | mode | env-steps/s | vs. MPE2 simple_spread |",
        "| --- | --- | --- | --- |",
    ]
    for N in AGENTS:
        for mode in MODES:
            r = measured[(N, mode)]
            if N == 2:
                parallel_n2.append(r)
            ratio = f"{r / mpe:.2f}x" if mpe else "mpe2 not installed"
            lines.append(f"| {N} | {mode} | {r:,.0f} | {ratio} |")
    lines += [
        "",
        f"MPE2 simple_spread, one env: {mpe:,.0f} env-steps/s, timed interleaved with the"
        " six ParallelEnv figures (a window of each per round)."
        if mpe
        else "MPE2 not installed (`pip install mpe2`): no peer figure.",
        "",
    ]

    curves: dict[int, list[tuple[int, float]]] = {N: [] for N in AGENTS}
    lines += [
        "### Batched simulation, agent-steps/s (ring, velocity mode)",
        "",
        "TransportBatch: the fused task step (physics, observation, reward, termination) with"
        " autoreset(). Info floor: building the B x N empty info dicts an SB3 VecEnv returns,"
        f" and nothing else. Every env steps under a pool of {POOL} uniformly random actions."
        f" A row's envs are timed interleaved, {WINDOWS} rounds of one window each, the best"
        " window reported: they share the machine's slow and fast phases.",
        "",
        "| B | N | TransportBatch | gymnasium.make_vec | make_vec_env | VMAS transport"
        " | batch / VMAS | make_vec / VMAS | make_vec_env / VMAS | info floor / VMAS"
        " | steps not all exact | agent-steps on RK4 |",
        "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    batch_ratios: list[float] = []
    vec_ratios: list[float] = []
    gym_ratios: list[float] = []
    fallback: list[float] = []
    agent_fallback: list[float] = []
    for N in AGENTS:
        for B in BATCHES:
            step, work, batch = batch_stepper(B, N)
            steppers = {
                "ours": (step, work),
                "gym_vec": gym_vec_stepper(B, N),
                "vec": vec_env_stepper(B, N),
                "floor": info_floor_stepper(B, N),
            }
            vmas = vmas_stepper(B, N)
            if vmas is not None:
                steppers["peer"] = vmas
            measured = rates(steppers, budget)
            ours, gym_vec, vec = measured["ours"], measured["gym_vec"], measured["vec"]
            floor, peer = measured["floor"], measured.get("peer")
            paths = batch_paths(batch)
            fallback.append(1.0 - paths["exact"])
            agent_fallback.append(paths["rk4_agents"])
            del steppers, batch, vmas  # free this cell's envs before the next one's
            curves[N].append((B, vec))
            if (B, N) == (4096, 4):
                vec_4096_4, floor_4096_4, vmas_4096_4 = vec, floor, peer
            peer_text = f"{peer:,.0f}" if peer else "not installed"
            if peer:
                batch_ratios.append(ours / peer)
                vec_ratios.append(vec / peer)
                gym_ratios.append(gym_vec / peer)
            batch_ratio = f"{ours / peer:.2f}x" if peer else "-"
            gym_ratio = f"{gym_vec / peer:.2f}x" if peer else "-"
            ratio = f"{vec / peer:.2f}x" if peer else "-"
            floor_ratio = f"{floor / peer:.1f}x" if peer else "-"
            lines.append(
                f"| {B} | {N} | {ours:,.0f} | {gym_vec:,.0f} | {vec:,.0f} | {peer_text}"
                f" | {batch_ratio} | {gym_ratio} | {ratio} | {floor_ratio}"
                f" | {fallback[-1]:.2%} | {agent_fallback[-1]:.2%} |"
            )
            print(lines[-1], flush=True)
    lines += [
        "",
        "The exact velocity-level propagator (docs/physics.md) moves each agent in closed form"
        " where that holds and hands the others to RK4 sub-steps, under the random actions:"
        " steps not all exact, the share of environment-steps with at least one agent on RK4,"
        f" {min(fallback):.2%} to {max(fallback):.2%} over the grid; agent-steps on RK4, the"
        f" share of agents there, {min(agent_fallback):.2%} to {max(agent_fallback):.2%}.",
        "",
        "### Per-agent-step time of each physics path, one thread (ring, B = 1024)",
        "",
        f"TransportBatch.step with numba on one thread. Actions uniform in +-{SMALL_ACTIONS:g},"
        " a pool whose second half negates the first (no drift): the arms stay off their"
        " singularity and the exact propagator takes its closed form"
        " at every step (share given), so both paths run on the same inputs. Random actions:"
        " the exact propagator as run, with its agents on RK4, beside RK4 alone.",
        "",
        "| N | exact path, ns | RK4, ns | RK4 / exact | closed-form steps |"
        " random actions: exact as run, ns | RK4, ns | RK4 / exact | agent-steps on RK4 |",
        "| --- | --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    for N in AGENTS:
        t = path_times(N, budget)
        lines.append(
            f"| {N} | {t['exact']:.0f} | {t['rk4_small']:.0f} | {t['rk4_small'] / t['exact']:.2f}x"
            f" | {t['small_exact_share']:.2%} | {t['as_run']:.0f} | {t['rk4']:.0f}"
            f" | {t['rk4'] / t['as_run']:.2f}x | {t['rk4_agents']:.2%} |"
        )
        print(lines[-1], flush=True)
    lines.append("")

    if not args.no_ppo:
        ours, theirs, share, share_alone = ppo_rates(args.ppo_timesteps)
        lines += [
            "### PPO training (paper-5.1, 16 envs x 2 agents, 1 torch thread)",
            "",
            "| VecEnv | PPO fps | ratio |",
            "| --- | --- | --- |",
            f"| calt_env.make_vec_env | {ours:,.0f} | 1.00x |",
        ]
        if theirs:
            lines.append(f"| SuperSuit concat_vec_envs | {theirs:,.0f} | {theirs / ours:.2f}x |")
        lines += [
            "",
            f"Environment share of PPO wall time on make_vec_env: {share:.1%}, the env's"
            " VecEnv.step (step_async, then step_wait) timed inside the run (the policy's"
            " actions, episodes ending, caches the policy has just used). Its step timed"
            f" alone under zero actions (best of {WINDOWS} windows of 200 steps) times the"
            f" run's rate gives {share_alone:.1%}: the figure earlier runs reported, which"
            " understates it.",
            "",
        ]

    steal = steal_text(cpu_before, cpu_times())
    lines[header_end:header_end] = [
        f"Hypervisor steal over the run (/proc/stat): {steal}. Figures from different runs"
        " do not compare: only the ratios within one run do.",
        "",
        *_targets(
            min(parallel_n2) / mpe if mpe else None,
            vec_4096_4 / vmas_4096_4 if vmas_4096_4 and vec_4096_4 else None,
            floor_4096_4 / vmas_4096_4 if vmas_4096_4 and floor_4096_4 else None,
            share,
        ),
        *_grid_targets(
            min(batch_ratios) if batch_ratios else None,
            min(gym_ratios) if gym_ratios else None,
            min(vec_ratios) if vec_ratios else None,
        ),
    ]
    if args.write:
        plot = args.write.parent / "throughput_scaling.png"
        _plot(curves, plot)
        lines += [f"![scaling]({plot.name})", ""]
    lines.append(END)
    publish("\n".join(lines), args.write, START, END)


def _targets(
    parallel: float | None, vec: float | None, floor: float | None, share: float | None
) -> list[str]:
    """The issue's three targets against this run's ratios (None: not measured)."""

    def row(target: str, value: float | None, text: str, ok: bool) -> str:
        verdict = "not measured" if value is None else ("met" if ok else "not met")
        return f"| {target} | {text if value is not None else '-'} | {verdict} |"

    floor_note = "-"
    if floor is not None and floor < 10:
        floor_note = "below 10x: no SB3 VecEnv of 16,384 entries meets the target here"
    elif floor is not None:
        floor_note = f"the dicts alone take {10 / floor:.0%} of the time a 10x step may take"
    return [
        "### Targets, from this run",
        "",
        "| target | this run | verdict |",
        "| --- | --- | --- |",
        row(
            "ParallelEnv step, N = 2 (slower mode), >= 10x MPE2 simple_spread",
            parallel,
            f"{parallel or 0:.1f}x",
            (parallel or 0) >= 10,
        ),
        row(
            "environment share of PPO wall time < 2 %",
            share,
            f"{share or 0:.1%}",
            share is not None and share < 0.02,
        ),
        f"| (withdrawn in issue 12: make_vec_env >= 10x VMAS) B = 4096, N = 4 | "
        f"{f'{vec:.2f}x' if vec is not None else '-'} | the info-dict floor alone is "
        f"{f'{floor:.1f}x' if floor is not None else '-'} VMAS: {floor_note} |",
        "",
    ]


def _grid_targets(batch: float | None, gym_vec: float | None, vec: float | None) -> list[str]:
    """Issue 12's targets over the whole B x N grid: the minimum ratios to VMAS transport."""

    def row(target: str, value: float | None, goal: float) -> str:
        if value is None:
            return f"| {target} | - | not measured |"
        return f"| {target} | {value:.2f}x | {'met' if value >= goal else 'not met'} |"

    return [
        "### Targets (issue 12), minimum over the B x N grid, from this run",
        "",
        "| target | this run | verdict |",
        "| --- | --- | --- |",
        row("TransportBatch >= 2x VMAS transport at every B and N", batch, 2.0),
        row("gymnasium.make_vec >= 2x VMAS transport at every B and N", gym_vec, 2.0),
        row("make_vec_env >= 1.2x VMAS transport at every B and N", vec, 1.2),
        "",
    ]


def _plot(curves: dict[int, list[tuple[int, float]]], path: Path) -> None:
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(6.4, 4.0), dpi=100, layout="constrained")
    FigureCanvasAgg(fig)
    ax = fig.add_subplot()
    for N, points in curves.items():
        ax.loglog(*zip(*points), marker="o", label=f"N = {N}")
    ax.set_xlabel("B (environments)")
    ax.set_ylabel("agent-steps/s (make_vec_env)")
    ax.legend()
    fig.savefig(path)


if __name__ == "__main__":
    sys.exit(main())
