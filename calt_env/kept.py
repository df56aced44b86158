"""Arrays the kernels hold: attributes that are bound once and then only written into.

The step kernels are handed the same array objects at every step, and a TransportBatch calls
the compiled step for their numba types directly (calt_env/batch.py, `_advance`). An array
attribute that could be replaced by another array, of another dtype or memory layout, would
break both. `KeepsArrays` makes assignment to such an attribute write into the array
instead: `sim.q = x` copies x into sim.q (numpy's rules: x is cast to its dtype and
broadcast to its shape, else ValueError naming the attribute), so the object, its dtype,
shape and layout never change. Reading one stays a plain attribute lookup (a descriptor
would cost a Python call at every read, several per step).
"""

from __future__ import annotations

from typing import Any, ClassVar

import numpy as np


class KeepsArrays:
    """A mixin: the attributes named in `kept` are bound once (in __init__), then written
    into (see the module docstring), and cannot be deleted. Instances pickle and copy as
    before (neither goes through __setattr__)."""

    kept: ClassVar[frozenset[str]] = frozenset()

    def __setattr__(self, name: str, value: Any) -> None:
        if name in self.kept and name in self.__dict__:
            array = self.__dict__[name]
            if value is not array:
                source = np.asarray(value)
                if source.dtype.kind not in "biuf":  # None would be cast to NaN
                    raise ValueError(f"{name}: not a numeric array: {value!r}")
                try:
                    array[...] = source
                except (TypeError, ValueError) as exc:
                    raise ValueError(f"{name}: {exc}") from exc
            return
        object.__setattr__(self, name, value)

    def __delattr__(self, name: str) -> None:
        if name in self.kept:
            raise AttributeError(f"{name}: the kernels hold this array; it cannot be deleted")
        object.__delattr__(self, name)
