"""The geometry of the camera's usual rendering path (`Camera._scene_in_front`), compiled.

From the stations of a frame's strips to the fixed-point polygon vertices OpenCV fills, in one
pass: interpolate the centreline row [x, y, cos, sin, 1] at each vertex's station, turn it into
the road point at the vertex's lateral offset and map it into fill coordinates (one 5x3 matrix),
project, erode every vertex a quarter pixel into its strip along the side's image normal (and
along the side at its ends), clamp far outside the image and round to fixed point.

`front_polygons_reference` states it in numpy, in the same float64 operations and order, so the
two give the same vertices (``tests/simulator_pc/test_camera.py``); ``RLSTEER_NO_JIT=1`` runs
it. The kernel is kept because it pays (``docs/decisions.md``).
"""

from __future__ import annotations

import math
from typing import Any, NamedTuple

import numpy as np
from numpy.typing import NDArray

from common.jit import NO_JIT, kernel

FloatArray = NDArray[np.float64]
IndexArray = NDArray[np.intp]


class RoadTable(NamedTuple):
    """The road's centreline sampled every ``ds`` (`simulator_pc.road.Road`)."""

    table: FloatArray
    """(N, 5) rows [x, y, cos theta, sin theta, 1] at s = k ds."""
    steps: FloatArray
    """(N, 5) differences to the next row."""
    inv_ds: float
    """1 / ds [1/m]."""
    length_m: float
    closed: bool
    """A closed course: stations wrap modulo ``length_m``."""


class FrontVertices(NamedTuple):
    """Per padded vertex of the rings (`camera._FrontLayout`), and which of them are real."""

    station: IndexArray
    """Index into the stations of each padded vertex."""
    d_m: FloatArray
    """Lateral offset of each padded vertex [m]."""
    end_sign: FloatArray
    """+1 at a side's first vertex, -1 at its last, else 0."""
    real: IndexArray
    """The padded positions of the ring vertices in order (each has neighbours i - 1, i + 1)."""
    first: IndexArray
    """The padded positions of the strips' start edges."""


class FrontView(NamedTuple):
    """The camera's pose and the map from its ground frame into fixed-point fill coordinates."""

    px: float
    py: float
    yaw: float
    """Pose: position [m] and heading [rad]."""
    ground_to_fill: FloatArray
    """(2, 3): (forward, left) of the camera's ground frame -> fill coordinates ..."""
    fill_const: FloatArray
    """(3,): ... plus this constant row (the 1 of the homogeneous point)."""
    erode: float
    """How far every vertex moves into its strip [fixed-point units]."""
    lim: float
    """Vertices are clamped to +-lim [fixed-point units]."""


def _fill_rows(px: float, py: float, yaw: float, g2f: FloatArray, const: FloatArray) -> FloatArray:
    """The (5, 3) matrix taking a road-point row [x, y, d cos, d sin, 1] to fill coordinates."""
    cy, sy = math.cos(yaw), math.sin(yaw)
    ground = np.array(
        [[cy, -sy], [sy, cy], [sy, cy], [-cy, sy], [-(px * cy + py * sy), px * sy - py * cy]]
    )
    fill: FloatArray = ground[:, 0:1] * g2f[0] + ground[:, 1:2] * g2f[1]
    fill[4] += const
    return fill


def front_polygons_reference(
    stations: FloatArray,
    road: tuple[Any, ...],
    vertices: tuple[Any, ...],
    view: tuple[Any, ...],
    xyz: FloatArray,
    uv: FloatArray,
    out: NDArray[np.int32],
) -> tuple[float, float]:
    """The numpy form of the pass: the fields of `RoadTable`, `FrontVertices` and `FrontView`
    (as tuples or as themselves), results and scratch contents as `front_polygons`."""
    table, steps, inv_ds, length_m, closed = road
    station, d_m, end_sign, real, first = vertices
    px, py, yaw, ground_to_fill, fill_const, erode, lim = view
    v = station.shape[0]
    s = stations[station]
    if closed:
        s = np.mod(s, length_m)
    u = s * inv_ds
    k = np.clip(u.astype(np.intp), 0, table.shape[0] - 2)
    rows = table[k] + (u - k)[:, None] * steps[k]
    rows[:, 2:4] *= d_m[:, None]
    fill = _fill_rows(px, py, yaw, ground_to_fill, fill_const)
    p = rows[:, 0:1] * fill[0] + rows[:, 1:2] * fill[1] + rows[:, 2:3] * fill[2]
    xyz[:v] = p + rows[:, 3:4] * fill[3] + rows[:, 4:5] * fill[4]
    uv[:v] = xyz[:v, :2] / xyz[:v, 2:3]
    t = uv[real + 1] - uv[real - 1]
    t *= (erode / np.maximum(np.hypot(t[:, 0], t[:, 1]), 1e-12))[:, None]
    sign = end_sign[real]
    pu = uv[real, 0] - t[:, 1] + sign * t[:, 0]
    pv = uv[real, 1] + t[:, 0] + sign * t[:, 1]
    for col, value in ((0, pu), (1, pv)):
        out[:, col] = np.rint(np.minimum(np.maximum(value, -lim), lim)).astype(np.int32)
    return float(xyz[:v, 2].min()), float(xyz[first, 2].max())


def _signature() -> Any:
    """numba's signature of `_front_polygons` (None under ``NO_JIT``: numba is not imported)."""
    if NO_JIT:
        return None
    from numba import types

    f64, vec, mat, idx = types.float64, types.float64[::1], types.float64[:, ::1], types.intp[::1]
    road = types.Tuple((mat, mat, f64, f64, types.boolean))
    vertices = types.Tuple((idx, vec, vec, idx, idx))
    view = types.Tuple((f64, f64, f64, mat, vec, f64, f64))
    return types.UniTuple(f64, 2)(vec, road, vertices, view, mat, mat, types.int32[:, ::1])


def front_polygons(
    stations: FloatArray,
    road: RoadTable,
    vertices: FrontVertices,
    view: FrontView,
    xyz: FloatArray,
    uv: FloatArray,
    out: NDArray[np.int32],
) -> tuple[float, float]:
    """Fill the rings' vertices into ``out`` (len(real), 2); returns (min depth, max start depth).

    ``stations`` [m]; ``xyz``, ``uv``: scratch of at least (V, 3) and (V, 2) for V padded
    vertices. The caller rejects the frame when the depths say a vertex is behind the near plane
    or a start edge is in view. The groups go to the compiled pass as plain tuples, which
    numba's dispatcher types on its fast path (a NamedTuple on a slow one, at every call).
    """
    return _front_polygons(stations, tuple(road), tuple(vertices), tuple(view), xyz, uv, out)


@kernel(_signature(), reference=front_polygons_reference)
def _front_polygons(
    stations: FloatArray,
    road: tuple[Any, ...],
    vertices: tuple[Any, ...],
    view: tuple[Any, ...],
    xyz: FloatArray,
    uv: FloatArray,
    out: NDArray[np.int32],
) -> tuple[float, float]:
    """`front_polygons` compiled: the groups' fields as plain tuples."""
    table, steps, inv_ds, length_m, closed = road
    station, d_m, end_sign, real, first = vertices
    px, py, yaw, g2f, fill_const, erode, lim = view
    cy, sy = math.cos(yaw), math.sin(yaw)
    # rows of [x, y, d cos, d sin, 1] -> (forward, left) of the camera, then -> fill coordinates
    ground = ((cy, -sy), (sy, cy), (sy, cy), (-cy, sy), (-(px * cy + py * sy), px * sy - py * cy))
    fill = np.empty((5, 3))
    for r in range(5):
        for c in range(3):
            fill[r, c] = ground[r][0] * g2f[0, c] + ground[r][1] * g2f[1, c]
    for c in range(3):
        fill[4, c] += fill_const[c]
    n_rows = table.shape[0]
    v = station.shape[0]
    z_min = math.inf
    for i in range(v):
        s = stations[station[i]]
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
            xyz[i, c] = (
                r0 * fill[0, c] + r1 * fill[1, c] + r2 * fill[2, c] + r3 * fill[3, c]
                + r4 * fill[4, c]
            )  # fmt: skip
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
        sign = end_sign[i]
        pu = uv[i, 0] - tv + sign * tu
        pv = uv[i, 1] + tu + sign * tv
        out[j, 0] = np.int32(np.rint(min(max(pu, -lim), lim)))
        out[j, 1] = np.int32(np.rint(min(max(pv, -lim), lim)))
    return z_min, z_first


__all__ = [
    "FrontVertices",
    "FrontView",
    "RoadTable",
    "front_polygons",
    "front_polygons_reference",
]
