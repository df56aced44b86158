"""Shared by the benchmark commands: what they ran on, and writing their doc sections."""

from __future__ import annotations

import os
import platform
from pathlib import Path

import numpy as np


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
