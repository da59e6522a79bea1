"""The compiled geometry of the camera's usual rendering path (`Camera._scene_in_front`).

From the stations of a frame's strips to the fixed-point polygon vertices OpenCV fills, in one
pass: interpolate the centreline row [x, y, cos, sin, 1] at each vertex's station, turn it into
the road point at the vertex's lateral offset and map it into fill coordinates (one 5x3 matrix),
project, erode every vertex a quarter pixel into its strip along the side's image normal (and
along the side at its ends), clamp far outside the image and round to fixed point. As ~25 numpy
array calls this was about two thirds of a 320x240 render; the arithmetic is the same, in the
same order except the matrix product's sums (rounding only). Compiled for its one signature at
import and cached next to this file, like `system_pc.perception.kernels`.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

_SIGNATURE = (
    "UniTuple(float64, 2)(float64[::1], float64[:, ::1], float64[:, ::1], float64, float64, boolean,"
    " intp[::1], float64[::1], float64[::1], intp[::1], intp[::1], float64, float64, float64,"
    " float64[:, ::1], float64[::1], float64, float64, float64[:, ::1], float64[:, ::1], int32[:, ::1])"
)


@njit(_SIGNATURE, cache=True, nogil=True)
def front_polygons(
    stations: np.ndarray,
    table: np.ndarray,
    steps: np.ndarray,
    inv_ds: float,
    length_m: float,
    closed: bool,
    station_idx: np.ndarray,
    d_m: np.ndarray,
    end_sign: np.ndarray,
    real: np.ndarray,
    first: np.ndarray,
    px: float,
    py: float,
    yaw: float,
    ground_to_fill: np.ndarray,
    fill_const: np.ndarray,
    erode: float,
    lim: float,
    xyz: np.ndarray,
    uv: np.ndarray,
    out: np.ndarray,
) -> tuple[float, float]:  # pragma: no cover - compiled
    """Fill the rings' vertices into ``out`` (len(real), 2); returns (min depth, max start depth).

    ``stations`` [m]; ``table``/``steps``: the road's centreline rows and their differences;
    per padded vertex: ``station_idx`` into ``stations``, its offset ``d_m`` and ``end_sign``
    (+1 at a side's first vertex, -1 at its last, else 0; see `camera._FrontLayout`); ``real``:
    the padded positions of the ring vertices in order; ``first``: those of the strips' start
    edges. ``px``, ``py``, ``yaw``: the camera's pose; ``ground_to_fill`` (2, 3) and
    ``fill_const`` (3,) map its ground frame (forward, left, 1) into fill coordinates, so a
    road-point row [x, y, d cos, d sin, 1] maps through the (5, 3) matrix of
    `Camera._fill_matrix`, built here. ``xyz``, ``uv``: scratch of at
    least (V, 3) and (V, 2). The caller rejects the frame when the depths say a vertex is behind
    the near plane or a start edge is in view.
    """
    cy, sy = math.cos(yaw), math.sin(yaw)
    # rows of [x, y, d cos, d sin, 1] -> (forward, left) of the camera, then -> fill coordinates
    ground = ((cy, -sy), (sy, cy), (sy, cy), (-cy, sy), (-(px * cy + py * sy), px * sy - py * cy))
    fill = np.empty((5, 3))
    for r in range(5):
        for c in range(3):
            fill[r, c] = ground[r][0] * ground_to_fill[0, c] + ground[r][1] * ground_to_fill[1, c]
    for c in range(3):
        fill[4, c] += fill_const[c]
    n_rows = table.shape[0]
    v = station_idx.shape[0]
    z_min = math.inf
    for i in range(v):
        s = stations[station_idx[i]]
        if closed:
            s = s % length_m
        u = s * inv_ds
        k = int(u)
        if k > n_rows - 2:
            k = n_rows - 2
        if k < 0:
            k = 0
        fr = u - k
        r0 = table[k, 0] + fr * steps[k, 0]
        r1 = table[k, 1] + fr * steps[k, 1]
        r2 = (table[k, 2] + fr * steps[k, 2]) * d_m[i]
        r3 = (table[k, 3] + fr * steps[k, 3]) * d_m[i]
        r4 = table[k, 4] + fr * steps[k, 4]
        for c in range(3):
            xyz[i, c] = r0 * fill[0, c] + r1 * fill[1, c] + r2 * fill[2, c] + r3 * fill[3, c] + r4 * fill[4, c]
        z_min = min(z_min, xyz[i, 2])
    z_first = -math.inf
    for j in range(first.shape[0]):
        z_first = max(z_first, xyz[first[j], 2])
    for i in range(v):
        uv[i, 0] = xyz[i, 0] / xyz[i, 2]
        uv[i, 1] = xyz[i, 1] / xyz[i, 2]
    for j in range(real.shape[0]):
        i = real[j]  # a real vertex always has its padding neighbours i - 1 and i + 1
        tu = uv[i + 1, 0] - uv[i - 1, 0]
        tv = uv[i + 1, 1] - uv[i - 1, 1]
        scale = erode / max(math.hypot(tu, tv), 1e-12)
        tu *= scale
        tv *= scale
        pu = uv[i, 0] - tv + end_sign[i] * tu
        pv = uv[i, 1] + tu + end_sign[i] * tv
        out[j, 0] = np.int32(np.rint(min(max(pu, -lim), lim)))
        out[j, 1] = np.int32(np.rint(min(max(pv, -lim), lim)))
    return z_min, z_first


__all__ = ["front_polygons"]
