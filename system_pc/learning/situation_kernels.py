"""The situation database's tail scan (`system_pc.learning.situations.SituationDatabase`).

The situations added since the KD-tree was last built are searched linearly, once per frame.
`nearest_scan_reference` is the scan in numpy, the readable statement of the contract;
`nearest_scan` is the same compiled (`common.jit.kernel`; the reference itself under
``RLSTEER_NO_JIT=1``), kept because it saves over half of the kNN match stage at the tail
sizes a learning run has (measured: docs/decisions.md). Its own module, so the
situation database does not pay for compiling perception's kernels.
"""

from __future__ import annotations

import math

import numpy as np

from common.jit import kernel


def nearest_scan_reference(
    rows: np.ndarray, q: np.ndarray, d_out: np.ndarray, i_out: np.ndarray
) -> int:
    """The ``k = len(d_out)`` rows of ``rows`` nearest to ``q``, in numpy.

    Writes the Euclidean distances, ascending, to ``d_out`` and the row numbers to ``i_out``
    (equal distances: the lower row first) and returns how many (``min(k, len(rows))``); -1
    (nothing written) when the arguments do not fit together. The squares are summed over the
    dimensions in order, one column at a time: the same on any CPU (numpy's einsum groups the
    sum by the CPU's vector width, so its last bit can differ; at 4 dimensions these sums equal
    scipy's cKDTree's bit for bit).
    """
    k = d_out.shape[0]
    if k < 1 or i_out.shape[0] < k or q.shape[0] != rows.shape[1]:
        return -1
    diff = rows - q
    squares = diff * diff
    acc = np.zeros(rows.shape[0])
    for j in range(rows.shape[1]):
        acc += squares[:, j]
    dist = np.sqrt(acc)
    order = np.argsort(dist, kind="stable")[:k]
    n = order.shape[0]
    d_out[:n] = dist[order]
    i_out[:n] = order
    return int(n)


@kernel(
    "int64(float64[:, ::1], float64[::1], float64[::1], int64[::1])",
    reference=nearest_scan_reference,
)
def nearest_scan(
    rows: np.ndarray, q: np.ndarray, d_out: np.ndarray, i_out: np.ndarray
) -> int:  # pragma: no cover - compiled
    """`nearest_scan_reference`, compiled: one pass keeping the k nearest in insertion order."""
    n_rows, dim = rows.shape
    k = d_out.shape[0]
    if k < 1 or i_out.shape[0] < k or q.shape[0] != dim:
        return -1
    n = 0
    for i in range(n_rows):
        acc = 0.0
        for j in range(dim):
            t = rows[i, j] - q[j]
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


__all__ = ["nearest_scan", "nearest_scan_reference"]
