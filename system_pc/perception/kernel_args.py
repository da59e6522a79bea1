"""Arguments of perception's compiled kernels: arrays as they take them, records as numba types.

A kernel is compiled eagerly for one signature (`common.jit.kernel`): an array of another dtype,
layout or a read-only one would be a ``TypeError``. `kernel_array` hands over an array as the
signatures declare it. A kernel takes its arguments grouped into plain tuples with a documented
layout (unpacked by name at the top of the kernel); `tuple_type` spells such a tuple as its numba
type. Plain tuples, not `typing.NamedTuple`: numba unboxes a named tuple ~0.8 µs slower a call
(`docs/decisions.md`), and the guided search calls a dozen kernels a frame.
"""

from __future__ import annotations

from typing import Any

import numpy as np


def kernel_array(a: Any, dtype: Any = np.float64) -> np.ndarray:
    """``a`` as the compiled kernels take it: C-contiguous, writeable (a copy only if needed).

    The usual case, an array that already is, returns at once (``np.require`` takes ~3 us a
    call, and a road fit makes nine)."""
    if type(a) is np.ndarray and a.dtype == dtype:
        flags = a.flags
        if flags.c_contiguous and flags.writeable:
            return a
    return np.require(a, dtype=dtype, requirements=("C", "W"))


def tuple_type(*members: Any) -> Any:
    """The numba type of a plain tuple with these member types (a ``UniTuple`` when they are
    all one type, as numba types it). Only called to compile."""
    from numba import types

    if all(m == members[0] for m in members):
        return types.UniTuple(members[0], len(members))
    return types.Tuple(list(members))


__all__ = ["kernel_array", "tuple_type"]
