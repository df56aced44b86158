"""What a threaded kernel call gains over the serial one, by numba threading layer, in one run.

    python -m benchmarks.thread_wakeup [--rounds 3] [--write docs/benchmarks.md]

numba fixes its threading layer once per process, so each layer is measured in child
processes (this command run with --child), alternated over --rounds rounds, and each figure
is the median over the rounds. In each child:
  * a synthetic loop: 16 iterations of pure arithmetic, about 1.5 ms of work in all,
    compiled serial and threaded, called after a gap of 0, 1 or 5 ms of busy Python (what the
    caller does between two env steps). The threaded call's speed-up over the serial one
    shows what waking the workers costs: 2x would be free;
  * TransportBatch (ring, velocity mode, N = 4, random actions, autoreset) at B = 1024 and
    4096: agent-steps/s with numba on 1 thread and on 2.
Layers: workqueue (numba's own pool, whose workers sleep between launches) and tbb (when
the `tbb` package is installed), the two calt_env.physics.threads may choose.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

from benchmarks.report import describe, publish
from calt_env.cli import CliParser, command_line, positive, run_cli, writable_file

START, END = "<!-- thread-wakeup:start -->", "<!-- thread-wakeup:end -->"
LAYERS = ("workqueue", "tbb")
GAPS_MS = (0.0, 1.0, 5.0)
BATCHES = (1024, 4096)
N_AGENTS = 4
CALLS = 40


def _synthetic(gap: float) -> tuple[float, float]:
    """(serial, threaded) seconds per call of the synthetic loop, each call after `gap` s of
    busy Python."""
    import numpy as np
    from numba import njit, prange

    def body(x, out, c):
        for i in range(c * 64, (c + 1) * 64):
            s = x[i]
            for _ in range(100):
                s = np.sin(s) + 0.5
            out[i] = s

    inner = njit(body)

    def loop(x, out):
        for c in prange(x.shape[0] // 64):
            inner(x, out, c)

    serial, threaded = njit(loop), njit(parallel=True)(loop)
    x = np.random.default_rng(0).random(16 * 64)
    out = np.empty_like(x)
    seconds = []
    for fn in (serial, threaded):
        fn(x, out)
        total = 0.0
        for _ in range(CALLS):
            start = time.perf_counter()
            while time.perf_counter() - start < gap:
                pass
            start = time.perf_counter()
            fn(x, out)
            total += time.perf_counter() - start
        seconds.append(total / CALLS)
    return seconds[0], seconds[1]


def _batch_rates(B: int) -> tuple[float, float]:
    """(1 thread, 2 threads) agent-steps/s of TransportBatch.step with autoreset."""
    import numba

    from benchmarks.steppers import batch_rate

    rates = []
    for n_threads in (1, 2):
        numba.set_num_threads(n_threads)
        rates.append(batch_rate(B, N_AGENTS, 1.5)[0])
    return rates[0], rates[1]


def _child() -> None:
    import numba

    from calt_env.physics import threads

    result = {"layer": threads.LAYER, "synthetic": {}, "batch": {}}
    for gap in GAPS_MS:
        result["synthetic"][str(gap)] = _synthetic(gap / 1e3)
    for B in BATCHES:
        result["batch"][str(B)] = _batch_rates(B)
    result["layer"] = numba.threading_layer()
    print(json.dumps(result))


def _measure(layer: str) -> dict | None:
    """One child's figures under `layer`; None when that layer did not load."""
    env = dict(os.environ, NUMBA_THREADING_LAYER=layer)
    done = subprocess.run(
        [sys.executable, "-m", "benchmarks.thread_wakeup", "--child"],
        env=env, capture_output=True, text=True, check=False,
    )  # fmt: skip
    if done.returncode != 0:
        print(f"{layer}: the child failed:\n{done.stderr}", file=sys.stderr)
        return None
    result = json.loads(done.stdout.strip().splitlines()[-1])
    if result["layer"] != layer:
        print(f"{layer}: not loaded here (numba ran {result['layer']})", file=sys.stderr)
        return None
    return result


def main(argv: list[str] | None = None) -> int:
    parser = CliParser(prog="python -m benchmarks.thread_wakeup", description=__doc__)
    parser.add_argument("--rounds", type=int, default=3, help="child processes per layer")
    parser.add_argument("--write", type=Path, default=None, help="markdown file to update")
    parser.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.child:
        _child()
        return 0
    return run_cli(lambda: _run(args, command_line(parser.prog, argv)), parser.prog)


def _run(args: argparse.Namespace, command: str) -> None:
    positive(args.rounds, "--rounds")
    writable_file(args.write, "--write")
    runs: dict[str, list[dict]] = {layer: [] for layer in LAYERS}
    for _ in range(args.rounds):
        for layer in LAYERS:
            result = _measure(layer)
            if result is not None:
                runs[layer].append(result)
    measured = [layer for layer in LAYERS if runs[layer]]
    missing = [layer for layer in LAYERS if not runs[layer]]

    def median(layer: str, key: str, item: str, index: int) -> float:
        return statistics.median(r[key][item][index] for r in runs[layer])

    lines = [
        START,
        "## Threads: what waking numba's workers costs (calt_env.physics.threads)",
        "",
        f"Generated by `{command}`. Machine: {describe()}. Medians over the child processes "
        "of each layer, alternated: "
        + ", ".join(f"{layer} {len(runs[layer])} of {args.rounds}" for layer in LAYERS)
        + ".",
        "",
        "Synthetic loop (16 iterations, about 1.5 ms of arithmetic), called after a gap of "
        "busy Python; speed-up of the threaded call over the serial one (2 cores: 2x at "
        "most).",
        "",
    ]

    def synthetic(layer: str, gap: float) -> str:
        serial = median(layer, "synthetic", str(gap), 0)
        threaded = median(layer, "synthetic", str(gap), 1)
        return f"{serial / threaded:.2f}x ({1e3 * threaded:.2f} ms)"

    def batch(layer: str, B: int) -> str:
        one, two = median(layer, "batch", str(B), 0), median(layer, "batch", str(B), 1)
        return f"{one / 1e6:.2f}M, {two / 1e6:.2f}M, {two / one:.2f}x"

    lines += _table(measured, [f"gap {g:g} ms" for g in GAPS_MS], GAPS_MS, synthetic)
    lines += [
        "",
        f"TransportBatch (ring, velocity mode, N = {N_AGENTS}, random actions, autoreset), "
        "agent-steps/s on 1 and 2 numba threads:",
        "",
    ]
    lines += _table(
        measured, [f"B = {B}: 1 thread, 2 threads, gain" for B in BATCHES], BATCHES, batch
    )
    if len(measured) == 2:
        B = BATCHES[-1]
        ratio = median("tbb", "batch", str(B), 1) / median("workqueue", "batch", str(B), 1)
        lines += ["", f"tbb / workqueue on 2 threads at B = {B}: {ratio:.2f}x."]
    if missing:
        lines += ["", f"Not measured (no child ran it; see stderr): {', '.join(missing)}."]
    lines += ["", END]
    publish("\n".join(lines), args.write, START, END)


def _table(layers: list[str], columns: list[str], keys, cell) -> list[str]:
    """A markdown table: a row per layer, a column per key, cell(layer, key) in each."""
    lines = ["| layer | " + " | ".join(columns) + " |", "| --- |" + " --- |" * len(columns)]
    for layer in layers:
        lines.append(f"| {layer} | " + " | ".join(cell(layer, key) for key in keys) + " |")
    return lines


if __name__ == "__main__":
    sys.exit(main())
