"""numba's threading layer for the batched kernels, and one threaded caller at a time.

The layer is chosen deliberately: `tbb` where the `tbb` package is installed (a dependency on
Linux x86-64), else `workqueue`, numba's own thread pool; never `omp`.
  * numba's `omp` layer binds to the libgomp that torch has loaded. A threaded kernel call
    then changes torch's thread count (a seeded PPO run stops being reproducible, and on a
    busy 2-core machine training slows 10x or more), and after it `fork()` kills the child
    ("fork() called from a process already using GNU OpenMP") or hangs a fork-based Pool.
  * `workqueue` ships with numba, leaves torch, BLAS and OpenMP alone, and survives fork().
    But its workers sleep between launches, and a launch wakes them: on this project's
    2-core KVM machine a worker that slept through a gap of 5 ms between two launches took
    about 0.9 ms to start, so a threaded step of 1.6 ms of work ran no faster than the serial
    one (docs/architecture.md keeps the measurements). Between two env steps there is
    always such a gap (the policy, the caller's Python), so batches of 1024-4096
    environments lost most of the second core.
  * `tbb` runs a share of the loop on the calling thread and keeps its worker spinning for a
    moment after a launch before it sleeps, so the next launch finds it awake; it is fork-
    and thread-safe, and leaves torch and OpenMP alone. Its cost: the spin burns some CPU
    on the other core after each threaded call (0.4 ms per call in that benchmark).
    pip's tbb wheel puts libtbb.so.12 in the environment's lib/, which the loader does not
    search, so it is loaded here by path before numba's first launch. fork() is safe from
    the thread that launched the kernels (numba stops the tbb workers first); numba warns
    on a fork from another thread, and the child's tbb state is then not to be trusted.
`call` lets one caller at a time use the threads (workqueue aborts the process when two
Python threads launch at once; tbb would not, but one code path serves both layers): a
concurrent caller runs the serial build of the same kernel instead (the same result, bit
for bit, no waiting).

A user who sets NUMBA_THREADING_LAYER (or numba.config.THREADING_LAYER before importing
calt_env) keeps that choice. numba fixes the layer at the first threaded launch in a
process, so a process that ran other threaded numba code first keeps the layer it chose.
"""

from __future__ import annotations

import ctypes
import importlib.metadata
import os
import sys
import threading
import warnings
from collections.abc import Callable
from typing import Any

import numba

PREFERRED, FALLBACK = "tbb", "workqueue"


def _load_tbb() -> bool:
    """Whether numba's tbb layer can load: libtbb.so.12 of the `tbb` distribution loaded by
    path (numba's tbbpool extension then finds it by its soname) and numba's own check of
    its version passed. Anything going wrong here means no tbb, never a failed import."""
    if not sys.platform.startswith("linux"):
        return False
    try:
        files = importlib.metadata.files("tbb") or []
    except importlib.metadata.PackageNotFoundError:
        return False
    try:
        with warnings.catch_warnings():  # numba warns before it refuses an old tbb
            warnings.simplefilter("ignore")
            for library in (f for f in files if f.name == "libtbb.so.12"):
                ctypes.CDLL(str(library.locate()))
            from numba.np.ufunc import parallel, tbbpool  # noqa: F401 (loads or raises)

            parallel._check_tbb_version_compatible()
    except Exception:  # noqa: BLE001 (an old tbb, a numba without this check, a bad file)
        return False
    return True


# Loaded whenever the package is installed, so that a user's own choice of tbb loads too.
_TBB_LOADS = _load_tbb()


def _layer_for(choice: str) -> str:
    """The layer numba will pick for the setting `choice` (numba.config.THREADING_LAYER)."""
    choice = choice.lower()
    if choice in ("tbb", "safe"):
        return "tbb"
    if choice in ("default", "threadsafe", "forksafe"):  # numba's orders on Linux
        return "tbb" if _TBB_LOADS else ("workqueue" if choice == "forksafe" else "omp")
    return choice


def _choose() -> str:
    """The layer this process will use: the one numba's threads run on already (launched
    before calt_env was imported), the user's, or PREFERRED if it loads, else FALLBACK."""
    try:
        return numba.threading_layer()
    except ValueError:  # no threads launched yet
        pass
    if "NUMBA_THREADING_LAYER" in os.environ or numba.config.THREADING_LAYER != "default":
        return _layer_for(str(numba.config.THREADING_LAYER))
    layer = PREFERRED if _TBB_LOADS else FALLBACK
    numba.config.THREADING_LAYER = layer
    return layer


LAYER = _choose()

_LOCK = threading.Lock()


def call(
    threaded: Callable[..., Any], serial: Callable[..., Any], *args: Any, chunk: int = 0
) -> Any:
    """threaded(*args) if no other thread is inside a threaded kernel, else serial(*args).

    chunk: the threaded kernel's prange is cut into pieces of `chunk` iterations
    (numba.set_parallel_chunksize, for this call only; the setting is per Python thread).
    0, numba's default, splits the loop into one equal share per thread up front. Under
    tbb the pieces are balanced between the threads by work stealing, so a thread whose
    core is busy with another process does less of the loop rather than hold up the call;
    workqueue still gives each thread an equal share of them."""
    if _LOCK.acquire(blocking=False):
        try:
            previous = numba.set_parallel_chunksize(chunk)
            try:
                return threaded(*args)
            finally:
                numba.set_parallel_chunksize(previous)
        finally:
            _LOCK.release()
    return serial(*args)
