"""What a benchmark ran on: CPU, cores, library versions and thread counts."""

from __future__ import annotations

import os
import platform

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
