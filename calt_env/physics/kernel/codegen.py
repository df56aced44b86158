"""numba setup of the physics kernels: `jit`, the decorator every kernel here and in
calt_env/task_kernel.py is compiled with; `fma`, an explicit fused multiply-add; SOURCE_KEY,
the hash of this package's source that keys the cache of every entry point (the package
docstring states the rule).

`jit` compiles with error_model="numpy": a float division by zero gives inf or NaN, as in
numpy, and an integer // or % by zero 0, where numba's default ("python") raises
ZeroDivisionError. No divisor whose quotient is used is zero on a valid input: the integer
divisions are by N >= 1 or by constants, and the float ones are guarded by a test beside
them or by the config's validation (thresholds, damping and masses finite and > 0). The
branch-free code of the groups (`_lane_stage`, `_exact_lanes`, `_derive_lanes`, and
`_turn_series`, `_exact_turn` and `_angle_rates` in them) also computes the cases it then
drops, which may divide by zero: there the numpy model is needed for the result, not only
for speed. Were a used divisor ever zero, the task step would end that episode as
NON_FINITE rather than stop halfway through its environments (the bare simulation carries
the NaN in its state). The default model also puts a branch to a raise after every
division, past which numba's reference-count pruning gives up (docs/architecture.md,
"Physics kernel package").
"""

from __future__ import annotations

import hashlib
from collections.abc import Iterable
from pathlib import Path

from numba import njit
from numba.core import types
from numba.extending import intrinsic


def jit(**options):
    """numba's njit with the error model above (options: cache, inline, parallel)."""
    return njit(error_model="numpy", **options)


@intrinsic
def fma(typingctx, a, b, c):
    """a * b + c rounded once (LLVM's llvm.fma: one fused multiply-add instruction on a CPU
    that has it, a correctly rounded library call on one that does not), for float64 a, b, c.
    Written out where it pays, never left to the compiler: numba's fastmath "contract" lets
    LLVM fuse per compilation context, so two kernels inlining the same function stopped
    agreeing bit for bit (docs/architecture.md); an explicit fma rounds the same everywhere."""
    if not all(isinstance(x, types.Float) for x in (a, b, c)):
        return None
    signature = types.float64(types.float64, types.float64, types.float64)

    def codegen(context, builder, sig, args):  # numba has cast the arguments to float64
        return builder.fma(*args)

    return signature, codegen


# The files whose source every cached entry point is keyed on: this package's modules, and
# contact.py, whose contact-kind codes the kernels read.
SOURCES = (*sorted(Path(__file__).parent.glob("*.py")), Path(__file__).parents[1] / "contact.py")


def source_key(paths: Iterable[Path]) -> int:
    """A number that changes with the names and contents of the files `paths` (a positive
    int64, so that numba can hold it in a closure cell)."""
    digest = hashlib.sha256()
    for path in paths:
        digest.update(Path(path).name.encode() + b"\0" + Path(path).read_bytes() + b"\0")
    return int(digest.hexdigest()[:15], 16)


SOURCE_KEY = source_key(SOURCES)
