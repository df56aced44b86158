"""The timing protocol every throughput figure follows: best windows, interleaved envs, a
pool of random actions.

Shared by benchmarks.throughput and benchmarks.torchrl_speed (and the developer tools).
"""

from __future__ import annotations

import time

WINDOWS = 3  # timing windows per measurement; the fastest is reported, for every env alike

# Every env, ours and the peers, steps under the same protocol: a pool of POOL random actions
# drawn uniformly over the whole action space before timing, cycled, with ended episodes
# reset as the env's API does it. (A random policy is what RL training starts from. Small or
# zero actions flatter every env: VMAS transport ran 3x faster under zero actions here, as
# its agents never touched the package, and ours 1.6x, as the arms never approached their
# singularity.)
POOL = 16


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


def cycle(pool: list):
    """A function returning the pool's items in turn, forever."""
    index = [0]

    def next_item():
        index[0] = (index[0] + 1) % len(pool)
        return pool[index[0]]

    return next_item
