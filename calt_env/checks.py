"""Type checks shared by the configuration, the schedules and the simulation: each returns
the value as a plain Python type or raises ValueError naming the field.

numpy scalars are accepted wherever Python numbers are; strings are never numbers, bools
are never integers or numbers, and only bools are flags.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np


def is_number(value: Any) -> bool:
    """A real number: int, float or a numpy integer / float scalar; not bool, not complex."""
    if isinstance(value, (bool, np.bool_)):
        return False
    return isinstance(value, (int, float, np.integer, np.floating))


def number(name: str, value: Any, *, minimum: float | None = None, strict: bool = False,
           finite: bool = True) -> float:  # fmt: skip
    """`value` as a float: a real number, finite unless `finite` is False, and >= minimum
    (> minimum when `strict`)."""
    ok = is_number(value)
    if ok:
        value = float(value)
        ok = (math.isfinite(value) or (not finite and not math.isnan(value))) and (
            minimum is None or (value > minimum if strict else value >= minimum)
        )
    if not ok:
        bound = "" if minimum is None else f" {'>' if strict else '>='} {minimum:g}"
        kind = "a finite number" if finite else "a number"
        raise ValueError(f"{name}: must be {kind}{bound}, got {value!r}")
    return value


def integer(name: str, value: Any, *, minimum: int, maximum: int | None = None) -> int:
    """`value` as an int in [minimum, maximum]; a bool or a float such as 2.0 is rejected."""
    ok = isinstance(value, (int, np.integer)) and not isinstance(value, (bool, np.bool_))
    ok = ok and minimum <= value and (maximum is None or value <= maximum)
    if not ok:
        upper = f" and <= {maximum}" if maximum is not None else ""
        raise ValueError(f"{name}: must be an integer >= {minimum}{upper}, got {value!r}")
    return int(value)


def flag(name: str, value: Any) -> bool:
    """`value` as a bool: only True or False (numpy's included), not 'yes', 1 or None."""
    if not isinstance(value, (bool, np.bool_)):
        raise ValueError(f"{name}: must be True or False, got {value!r}")
    return bool(value)


def choice(name: str, value: Any, allowed: tuple[str, ...], what: str = "value") -> str:
    """`value` if it is one of the strings `allowed` (an unhashable value is rejected too)."""
    if not isinstance(value, str) or value not in allowed:
        raise ValueError(f"{name}: unknown {what} {value!r}; allowed: {allowed}")
    return value


def float_array(name: str, value: Any) -> np.ndarray:
    """`value` (a number or a nested sequence of numbers) as a float64 array. Strings,
    bools, None, complex and ragged sequences raise ValueError naming `name`."""
    if isinstance(value, (str, bytes)):
        raise ValueError(f"{name}: expected numbers, got the string {value!r}")
    try:
        arr = np.asarray(value)
    except (TypeError, ValueError, OverflowError) as exc:
        raise ValueError(f"{name}: expected numbers, got {value!r}") from exc
    if arr.dtype.kind not in "iuf":
        raise ValueError(f"{name}: expected numbers, got {value!r}")
    return arr.astype(float)
