"""Checks of user actions: every bad input raises ValueError that names it."""

from __future__ import annotations

from typing import Any

import numpy as np

from calt_env.task_kernel import all_finite


def as_action_array(value: Any, shape: tuple[int, ...], name: str = "action") -> np.ndarray:
    """`value` as a float64 array of `shape`, or ValueError naming `name`.

    Rejects non-numeric values (bool, complex, strings, bytes, dates, objects that are not
    numbers), a wrong shape, and NaN or inf. Does not clip.
    """
    try:
        arr = np.asarray(value)
        if arr.dtype.kind not in "iufO":  # no bool, complex, string, bytes or dates
            raise TypeError(f"dtype {arr.dtype}")
        arr = arr.astype(float)
    except (TypeError, ValueError, OverflowError) as exc:
        raise ValueError(f"{name}: not a numeric array: {value!r}") from exc
    if arr.shape != shape:
        raise ValueError(f"{name}: expected shape {shape}, got {arr.shape}")
    if not all_finite(arr):
        raise ValueError(f"{name}: contains NaN or inf: {arr}")
    return arr
