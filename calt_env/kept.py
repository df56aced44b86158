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


class KeepsArrays:
    """A mixin: the attributes named in `kept` are bound once (in __init__), then written
    into (see the module docstring). Instances pickle and copy as before."""

    kept: ClassVar[frozenset[str]] = frozenset()

    def __setattr__(self, name: str, value: Any) -> None:
        if name in self.kept and name in self.__dict__:
            array = self.__dict__[name]
            if value is not array:
                try:
                    array[...] = value
                except (TypeError, ValueError) as exc:
                    raise ValueError(f"{name}: {exc}") from exc
            return
        object.__setattr__(self, name, value)
