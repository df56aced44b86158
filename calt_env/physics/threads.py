"""numba's threading layer for the batched kernels, and one threaded caller at a time.

The layer is chosen deliberately: `workqueue`, numba's own thread pool.
  * numba's `omp` layer binds to the libgomp that torch has loaded. A threaded kernel call
    then changes torch's thread count (a seeded PPO run stops being reproducible, and on a
    busy 2-core machine training slows 10x or more), and after it `fork()` kills the child
    ("fork() called from a process already using GNU OpenMP") or hangs a fork-based Pool.
  * `tbb` would be fork- and thread-safe, but it is a large binary dependency, and numba
    needs a matching version of it.
  * `workqueue` ships with numba, leaves torch, BLAS and OpenMP alone, and survives fork().
    It is not thread-safe: two Python threads launching threaded kernels at once abort the
    process. `call` therefore lets one caller at a time use the threads; a concurrent caller
    runs the serial build of the same kernel instead (same result, no waiting).

A user who sets NUMBA_THREADING_LAYER (or numba.config.THREADING_LAYER before importing
calt_env) keeps that choice. numba fixes the layer at the first threaded launch in a
process, so a process that ran other threaded numba code first keeps the layer it chose.
"""

from __future__ import annotations

import os
import threading
from collections.abc import Callable
from typing import Any

import numba

LAYER = "workqueue"
if "NUMBA_THREADING_LAYER" not in os.environ and numba.config.THREADING_LAYER == "default":
    numba.config.THREADING_LAYER = LAYER

_LOCK = threading.Lock()


def call(threaded: Callable[..., Any], serial: Callable[..., Any], *args: Any) -> Any:
    """threaded(*args) if no other thread is inside a threaded kernel, else serial(*args)."""
    if _LOCK.acquire(blocking=False):
        try:
            return threaded(*args)
        finally:
            _LOCK.release()
    return serial(*args)
