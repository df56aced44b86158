"""Agent-steps per second: numpy TransportSim.step vs the numba kernel (advance + observe).

`python -m benchmarks.kernel_speed [--mode velocity|force] [--coordinates 0,1,5] [--seconds 1]`

Ring scenario, N = 4, at B = 1, 64, 4096. The numpy column is the whole TransportSim.step
(failure check, velocity-error integral, RK4 sub-steps, observation). The kernel columns are
kernel.advance followed by kernel.observe on the same state, with 1 and 2 numba threads;
"fused" is kernel.advance_observe (one call) at the larger thread count. Each run restarts
from the reset state every RESTART steps, so that a held random command does not drift the
arms into (slower, damped) singular configurations. Each figure is the best of 3 timed runs
of about `--seconds`; on a shared machine (see the load average printed) the figures are
noisy and the 2-thread ones can be worse than the 1-thread ones.
"""

from __future__ import annotations

import argparse
import os
import time

import numba
import numpy as np

from calt_env import scenarios
from calt_env.physics import kernel
from calt_env.sim import TransportSim

SIZES = (1, 64, 4096)
THREADS = (1, 2)
RESTART = 50  # steps between restarts from the reset state


def _best_rate(run, restore, B: int, N: int, seconds: float) -> float:
    """Agent-steps/s of `run()` (one control step), calibrated to ~`seconds`, best of 3."""

    def timed(n: int) -> float:
        total = 0.0
        for i in range(n):
            if i % RESTART == 0:
                restore()
            start = time.perf_counter()
            run()
            total += time.perf_counter() - start
        return total

    timed(2)  # warm up (and compile)
    n = 1
    while (elapsed := timed(n)) < 0.1 * seconds:
        n *= 4
    n = max(1, int(n * seconds / elapsed))
    return B * N * n / min(timed(n) for _ in range(3))


def _sim(cfg, B: int):
    sim = TransportSim(cfg, n_envs=B)
    sim.reset(np.random.default_rng(0))
    saved = [a.copy() for a in (sim.q, sim.payload_position, sim.payload_velocity, sim._v_ee)]
    shape = sim.q.shape[:2] + (3,)
    command = 0.1 * cfg.action_scale * np.random.default_rng(1).uniform(-1.0, 1.0, shape)
    return sim, saved, command


def numpy_rate(cfg, B: int, seconds: float) -> float:
    sim, saved, command = _sim(cfg, B)

    def restore() -> None:
        sim.q, sim.payload_position, sim.payload_velocity, sim._v_ee = (a.copy() for a in saved)

    return _best_rate(lambda: sim.step(command), restore, B, cfg.n_agents, seconds)


def kernel_rate(cfg, B: int, seconds: float, fused: bool = False) -> float:
    sim, saved, command = _sim(cfg, B)
    p = sim.params
    N = cfg.n_agents
    state = [a.copy() for a in saved]
    coords = np.asarray(p.coordinates, dtype=np.int64)
    kind = kernel.CONTACT_KINDS[cfg.contact_model]
    out = tuple(np.empty((B, N, 3)) for _ in range(5)) + (np.empty((B, N)),)
    dynamics = (
        command, p.offsets, p.stiffness, p.payload_mass, p.agent_mass, p.arm.axes, p.arm.links,
        coords, kind, p.force_level, sim._project_velocity, p.gravity, p.singular_threshold,
        p.max_damping, sim.h, sim.n_substeps,
    )
    q, xc, vc, vee = state
    observation = (
        q, xc, vee, command, p.offsets, p.stiffness, p.arm.axes, p.arm.links, coords, kind,
        p.force_level, p.singular_threshold, p.max_damping, *out,
    )

    def restore() -> None:
        for a, b in zip(state, saved):
            a[...] = b

    if fused:
        return _best_rate(
            lambda: kernel.advance_observe(*state, *dynamics, out), restore, B, N, seconds
        )

    def run() -> None:
        kernel.advance(*state, *dynamics)
        kernel.observe(*observation)

    return _best_rate(run, restore, B, N, seconds)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--mode", choices=("velocity", "force"), default="velocity")
    parser.add_argument("--coordinates", default=None, help="e.g. 0,1,5 (default: the mode's)")
    parser.add_argument("--seconds", type=float, default=1.0, help="per timed run")
    args = parser.parse_args(argv)
    overrides = {"action_mode": args.mode}
    if args.coordinates:
        overrides["inverse_coordinates"] = tuple(int(c) for c in args.coordinates.split(","))
    cfg = scenarios.make("ring", n_agents=4, **overrides)
    threads = [t for t in THREADS if t <= numba.config.NUMBA_NUM_THREADS]
    print(
        f"ring N=4, {args.mode} mode, coordinates {cfg.coordinates}, {cfg.n_substeps} RK4 "
        f"sub-steps per step; numba {numba.__version__}, {numba.config.NUMBA_NUM_THREADS} "
        f"threads available; load average {os.getloadavg()[0]:.2f} on {os.cpu_count()} CPUs"
    )
    header = f"{'B':>6} {'numpy step':>12}"
    for t in threads:
        header += f" {f'kernel {t} thr':>14} {'ratio':>7}"
    header += f" {f'fused {threads[-1]} thr':>14} {'ratio':>7}"
    print(header + "   (agent-steps/s)")
    for B in SIZES:
        ref = numpy_rate(cfg, B, args.seconds)
        line = f"{B:>6} {ref:>12.3g}"
        for t in threads:
            numba.set_num_threads(t)
            rate = kernel_rate(cfg, B, args.seconds)
            line += f" {rate:>14.3g} {rate / ref:>6.0f}x"
        rate = kernel_rate(cfg, B, args.seconds, fused=True)
        line += f" {rate:>14.3g} {rate / ref:>6.0f}x"
        print(line, flush=True)
    print(f"threading layer: {numba.threading_layer()}")


if __name__ == "__main__":
    main()
