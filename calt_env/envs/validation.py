"""Checks of user actions: every bad input raises ValueError that names it."""

from __future__ import annotations

from typing import Any

import numpy as np

from calt_env.task_kernel import all_finite_c64


def as_action_array(
    value: Any, shape: tuple[int, ...], name: str = "action", finite: bool = True
) -> np.ndarray:
    """`value` as a C-contiguous float64 array of `shape` (a copy), or ValueError naming
    `name`.

    Rejects non-numeric values (bool, complex, strings, bytes, dates, objects that are not
    numbers), a wrong shape, and (unless finite=False: for a caller whose step refuses
    them itself, TransportBatch._advance) NaN or inf. Does not clip.
    """
    try:
        arr = np.asarray(value)
        if arr.dtype.kind not in "iufO":  # no bool, complex, string, bytes or dates
            raise TypeError(f"dtype {arr.dtype}")
        arr = arr.astype(np.float64, order="C")  # a copy, C-contiguous: all_finite_c64
    except (TypeError, ValueError, OverflowError) as exc:
        raise ValueError(f"{name}: not a numeric array: {value!r}") from exc
    if arr.shape != shape:
        raise ValueError(f"{name}: expected shape {shape}, got {arr.shape}")
    if finite and not all_finite_c64(arr):
        raise ValueError(f"{name}: contains NaN or inf: {arr}")
    return arr
