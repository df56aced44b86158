"""Shared by the benchmark commands: what they ran on, and writing their doc sections."""

from __future__ import annotations

import os
import platform
import time
from pathlib import Path

import numpy as np


class Timer:
    """Wraps a callable and sums the seconds spent in it."""

    def __init__(self, fn) -> None:
        self.fn, self.seconds = fn, 0.0

    def __call__(self, *args, **kwargs):
        start = time.perf_counter()
        try:
            return self.fn(*args, **kwargs)
        finally:
            self.seconds += time.perf_counter() - start


def describe() -> str:
    """One line: processor, core count, Python and numpy versions, BLAS threads."""
    try:
        from threadpoolctl import threadpool_info

        threads = ", ".join(f"{i['internal_api']} {i['num_threads']}" for i in threadpool_info())
    except ImportError:
        threads = "threadpoolctl not installed"
    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as f:
            cpu = next(line.split(":", 1)[1].strip() for line in f if "model name" in line)
    except (OSError, StopIteration):
        pass
    return (
        f"{cpu}; {os.cpu_count()} cores; Python {platform.python_version()}; "
        f"numpy {np.__version__}; threads: {threads}"
    )


def cpu_times() -> tuple[int, int] | None:
    """(stolen, total) CPU time of all cores since boot, in clock ticks, from /proc/stat:
    stolen is the time the hypervisor ran something else while a core had work. None where
    /proc/stat is not there to read (not Linux)."""
    try:
        with open("/proc/stat") as f:
            fields = f.readline().split()
    except OSError:
        return None
    if len(fields) < 9 or fields[0] != "cpu":
        return None
    ticks = [int(x) for x in fields[1:9]]  # user nice system idle iowait irq softirq steal
    return ticks[7], sum(ticks)


def steal_text(before: tuple[int, int] | None, after: tuple[int, int] | None) -> str:
    """The share of CPU time stolen by the hypervisor between two cpu_times() readings."""
    if before is None or after is None:
        return "not known here (no /proc/stat)"
    if after[1] <= before[1]:
        return "not known (no time passed between the readings)"
    return f"{(after[0] - before[0]) / (after[1] - before[1]):.1%} of CPU time"


def write_section(path: Path, start: str, end: str, body: str) -> None:
    """Put `body` (which begins with `start` and ends with `end`) into the markdown file at
    `path`, replacing the previous section between those markers, or appending it."""
    doc = path.read_text() if path.exists() else "# Benchmarks\n"
    if start in doc and end in doc:
        head, rest = doc.split(start, 1)
        doc = head + body + rest.split(end, 1)[1]
    else:
        doc = doc.rstrip("\n") + "\n\n" + body + "\n"
    path.write_text(doc)


def publish(body: str, path: Path | None, start: str, end: str) -> None:
    """Print a benchmark's section (`body`, from `start` to `end`) and, when `path` is given,
    write it into that markdown file (write_section)."""
    print(body)
    if path:
        write_section(path, start, end, body)
