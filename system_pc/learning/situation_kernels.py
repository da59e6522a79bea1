"""The situation database's compiled tail scan (`system_pc.learning.situations.SituationDatabase`).

The situations added since the KD-tree was last built are searched linearly; as numpy
expressions (difference, einsum, square root, argpartition, lexsort) that took about 7 us a
query at a dozen situations, most of it call overhead; `nearest_scan` does it in one call of
about 1 us. Its own module, so the situation database does not pay for compiling perception's
kernels. Compiled for its one signature at import and cached next to this file, like
`system_pc.perception.kernels`.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit


@njit("int64(float64[:, ::1], int64, int64, float64[::1], int64, float64[::1], int64[::1])", cache=True, nogil=True)
def nearest_scan(
    vectors: np.ndarray, start: int, stop: int, q: np.ndarray, k: int, d_out: np.ndarray, i_out: np.ndarray
) -> int:  # pragma: no cover - compiled
    """The ``k`` rows of ``vectors[start:stop]`` nearest to ``q`` (the situation database's tail scan).

    Writes the Euclidean distances, ascending, to ``d_out`` and the row numbers to ``i_out``
    (equal distances: the lower row first) and returns how many (``min(k, stop - start)``);
    -1 (nothing written) when the arguments do not fit together. Distances are summed over the
    dimensions in order, with no fast-math: the same on any CPU (numpy's einsum groups the sum by
    the CPU's vector width, so its last bit can differ; at 4 dimensions these sums equal
    scipy's cKDTree's bit for bit).
    """
    n_rows, dim = vectors.shape
    if start < 0 or stop > n_rows or start > stop or k < 1 or q.shape[0] != dim or d_out.shape[0] < k or i_out.shape[0] < k:
        return -1
    n = 0
    for i in range(start, stop):
        acc = 0.0
        for j in range(dim):
            t = vectors[i, j] - q[j]
            acc += t * t
        d = math.sqrt(acc)
        if n == k and not d < d_out[k - 1]:
            continue
        p = n if n < k else k - 1  # the slot to fill: the end, or the farthest one (dropped)
        while p > 0 and d < d_out[p - 1]:
            d_out[p] = d_out[p - 1]
            i_out[p] = i_out[p - 1]
            p -= 1
        d_out[p] = d
        i_out[p] = i
        if n < k:
            n += 1
    return n


__all__ = ["nearest_scan"]
