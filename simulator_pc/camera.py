"""A pinhole camera on the vehicle: perspective rendering of the road and its ground truth.

Frames: the vehicle frame has x forward, y left, z up, origin at the rear axle centre. The camera
sits at (``forward_m``, ``lateral_m``, ``height_m``) and is pitched down by ``pitch_deg``. Camera
coordinates are X right, Y down, Z forward (optical axis). Image coordinates are continuous: pixel
(u, v) covers [u, u+1) x [v, v+1), so its centre is (u + 0.5, v + 0.5) and the principal point is
the image centre. The camera's intrinsics, mounting and colours are its `CameraConfig`
(`simulator_pc.camera_config`).

Rendering is polygon based: every painted region (the asphalt, both edge lines, each dash of the
centre line) is a strip between two lateral offsets over a station interval. The strip is sampled
in world space, transformed into the camera, projected, filled by OpenCV at twice the resolution
with sub-pixel vertices and area-averaged down (anti-aliasing by supersampling). Colour frames are
filled with class codes and mapped to colours after the averaging (one channel instead of three).

The simulator renders every step, so the hot path avoids per-frame Python work: all strips are
one flat batch of vertices (index layouts cached), road points come from one matrix product, and
in the usual case nothing is clipped: every strip side starts at a station just below the picture
and in front of the camera, so the start edges are out of view (`Camera._scene_in_front`). Any
other pose (off the road, looking back, a camera that sees the ground below its near plane) takes
the general path that clips against a near plane, exactly in 3-D so straight edges stay straight
(`Camera._scene_clipped`). The usual path's vertex geometry (stations to fixed-point polygon
vertices) is one compiled pass (`simulator_pc.camera_kernels.front_polygons`), about half of a
frame's render time in numpy (bench/simulator.py; docs/decisions.md).

The ground-truth projection intersects the same projected mark edges with the centre line of
every image row; perception is tested against it.
"""

from __future__ import annotations

import bisect
import math
from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from simulator_pc.camera_config import CameraConfig
from simulator_pc.camera_kernels import FrontVertices, FrontView, RoadTable, front_polygons
from simulator_pc.road import Road

FloatArray = NDArray[np.float64]

_SHIFT = 4  # sub-pixel bits for cv2.fillPoly
_SCALE = float(1 << _SHIFT)
_SS = 2  # supersampling factor: polygons are filled at 2x and area-averaged (anti-aliasing)
# cv2.fillPoly fills every pixel whose centre lies within about half a pixel of the polygon, so
# a fill is one supersampled pixel too wide: strips are eroded sideways by half a supersampled
# pixel (a quarter of a native one) before filling.
_ERODE_PX = 0.5 / _SS
_NEAR_M = 0.3  # near clipping plane [m]
_ERODE_FIX = _ERODE_PX * _SS * _SCALE  # the erosion in fixed-point units of the supersampled fill
# Longest station step along a dash [m]: its chord error on the tightest built-in radius (20 m)
# is 0.25^2 / (8 * 20) = 0.4 mm, 0.05 px 2 m ahead (a 0.5 m step already costs 0.2 px there).
_DASH_STEP_M = 0.25


@dataclass(frozen=True)
class MarkTruth:
    """Ground truth of one image: for every row, the image columns of each mark's two edges.

    ``edges[m, v, 0]`` is the column (continuous) of the left image edge of mark ``m`` (0 = left
    edge line, 1 = dashed centre line, 2 = right edge line) on the centre line of row ``v``;
    ``edges[m, v, 1]`` its right image edge. NaN where the mark is not visible on that row (above
    the horizon, outside the image, a gap of the dashed line, or behind the camera).
    """

    edges: FloatArray
    names: tuple[str, ...] = ("left", "centre", "right")

    def centre_columns(self) -> FloatArray:
        """Column of each mark's centre per row, shape (3, H)."""
        return np.mean(self.edges, axis=2)

    def visible(self) -> NDArray[np.bool_]:
        return np.all(np.isfinite(self.edges), axis=2)


@dataclass(frozen=True)
class _ClipLayout:
    """The rings of the clipping path, flattened into one vertex array (`Camera._clip_layout`).

    Rings 0..2 are the asphalt and the two edge lines over the n window stations, rings 3.. the
    k dashes over m stations each; a ring runs along its d_a side forward and back along its d_b
    side, so vertex i and vertex 2n-1-i of a ring are across the strip from each other.
    """

    station: NDArray[np.intp]
    """Per vertex: index of its station."""
    d_m: FloatArray
    """Per vertex: lateral offset [m]."""
    prv: NDArray[np.intp]
    """Per vertex: previous vertex on the same side (itself at the side's start)."""
    nxt: NDArray[np.intp]
    """Per vertex: next vertex on the same side (itself at the side's end)."""
    partner: NDArray[np.intp]
    """Per vertex: the vertex across the strip."""
    ring_next: NDArray[np.intp]
    """Per vertex: next vertex around its ring (cyclic)."""
    ends: NDArray[np.intp]
    """The end vertices of every side."""
    end_sign: FloatArray
    """+1 at a side's start, -1 at its end: direction of the end's inward move along the side."""
    starts: NDArray[np.intp]
    """First vertex of every ring, then the total vertex count."""


@dataclass(frozen=True)
class _FrontLayout:
    """The rings of the in-front path (`Camera._front_layout`), with padded sides.

    Every side gets a copy of its first vertex before it and of its last after it, so central
    differences over the whole vertex array are the right one-sided ones at the side ends.
    Stations index [window grid | the six strip sides' own first stations | dash stations].
    """

    station: NDArray[np.intp]
    """Per padded vertex: index of its station."""
    d_m: FloatArray
    """Per padded vertex: its lateral offset [m] (the centreline row [x, y, cos, sin, 1] times
    [1, 1, d, d, 1] is the road point's row)."""
    end_sign: FloatArray
    """Per padded vertex: +1 at a side's first vertex, -1 at its last, else 0."""
    real: NDArray[np.intp]
    """The padded positions of the real vertices, in ring order."""
    first: NDArray[np.intp]
    """The padded positions of the strip sides' first stations (the start edges)."""
    starts: NDArray[np.intp]
    """First real vertex of every ring, then the total count."""


class Camera:
    """Renders the road as seen from a vehicle pose."""

    def __init__(self, config: CameraConfig | None = None) -> None:
        self.config = config or CameraConfig()
        c = self.config
        self._pitch = math.radians(c.pitch_deg)
        self._cp, self._sp = math.cos(self._pitch), math.sin(self._pitch)
        self._f = c.focal_px
        # station offsets ahead of the camera: finer near the vehicle, where projections are large
        near = np.arange(-4.0, 20.0, 1.0)
        far = np.arange(20.0, c.view_distance_m + 1e-9, 2.0)
        self._offsets = np.concatenate([near, far])
        self._offsets_list = self._offsets.tolist()
        pal = c.palette
        if c.color == "gray":

            def luma(bgr: tuple[int, int, int]) -> tuple[int, int, int]:
                g = int(round(0.114 * bgr[0] + 0.587 * bgr[1] + 0.299 * bgr[2]))
                return (g, g, g)

            self._colors = {k: luma(getattr(pal, k)) for k in ("sky", "grass", "asphalt", "mark")}
        else:
            self._colors = {k: getattr(pal, k) for k in ("sky", "grass", "asphalt", "mark")}
        self._layouts: dict[tuple[Any, ...], _ClipLayout | _FrontLayout] = {}
        self._weights: dict[int, FloatArray] = {}
        self._horizon_row = int(np.clip(math.ceil(c.horizon_v_px), 0, c.height_px))
        # Only the ground (rows from the horizon down) is filled at 2x and downsampled; the sky
        # above is a constant fill. Grey frames are filled with their luma, colour frames with
        # class codes mapped to colours after averaging (see `_compose`).
        self._ground_v0 = self._horizon_row * _SS
        if c.color == "gray":
            self._lut: NDArray[np.int32] | None = None
            codes = {k: self._colors[k][0] for k in ("grass", "asphalt", "mark")}
            self._sky_value: Any = self._colors["sky"][0]
            self._grass_value: Any = codes["grass"]
        else:
            codes = {"grass": 0, "asphalt": 4, "mark": 20}
            self._lut = self._colour_table()
            # colour rows are copied from templates: a broadcast 3-value fill is far slower
            self._sky_value = np.empty((self._horizon_row, c.width_px, 3), dtype=np.uint8)
            self._sky_value[:] = self._colors["sky"]
            self._grass_value = np.empty(
                (c.height_px - self._horizon_row, c.width_px, 3), dtype=np.uint8
            )
            self._grass_value[:] = self._colors["grass"]
        self._code_asphalt = codes["asphalt"]
        self._code_mark = codes["mark"]
        self._ground = np.full(
            ((c.height_px - self._horizon_row) * _SS, c.width_px * _SS),
            codes["grass"],
            dtype=np.uint8,
        )
        # Scratch images reused by every render (only the returned frame is new): fresh large
        # arrays each frame cost page faults that outweigh the drawing at 640x480.
        ground_rows = c.height_px - self._horizon_row
        self._ground_buf = np.empty_like(self._ground)
        self._codes_buf = np.empty((ground_rows, c.width_px), dtype=np.uint8)
        self._bgra_buf = np.empty((ground_rows, c.width_px), dtype=np.int32)
        # Forward distances (camera heading frame) of the near plane and of the ground seen on
        # the image's bottom edge: a road point between them is in front of the camera and out of
        # the picture. The in-front path aims at the middle of that band and accepts start
        # points up to 0.1 m short of the bottom edge (pixels more than the erosion moves them).
        near_fwd = (_NEAR_M - c.height_m * self._sp) / self._cp
        bottom = float(
            self.ground_point_of_pixel(np.array([c.cx_px]), np.array([float(c.height_px)]))[0][0]
        )
        self._front_fwd_m: float | None = None
        self._front_max_z = 0.0
        if np.isfinite(bottom) and bottom - 0.1 > near_fwd + 0.5:
            self._front_fwd_m = (near_fwd + bottom - 0.1) / 2.0
            self._front_max_z = (bottom - 0.1) * self._cp + c.height_m * self._sp
        # Camera ground frame (forward F, left L, 1) -> fill coordinates: camera X = -L,
        # Y = h cos(pitch) - F sin(pitch), Z = F cos(pitch) + h sin(pitch), then X' = s X + u0 Z,
        # Y' = s Y + v0 Z with the fixed-point scale s and the principal point (u0, v0) of the
        # supersampled ground image, shifted onto OpenCV's fill convention.
        scale = self._f * _SS * _SCALE
        u0 = (c.cx_px * _SS - 0.5) * _SCALE
        v0 = (c.cy_px * _SS - 0.5 - self._ground_v0) * _SCALE
        to_fill = np.array([[scale, 0.0, 0.0], [0.0, scale, 0.0], [u0, v0, 1.0]])
        self._ground_to_fill = np.array([[0.0, -self._sp, self._cp], [-1.0, 0.0, 0.0]]) @ to_fill
        self._fill_const = np.array([0.0, c.height_m * self._cp, c.height_m * self._sp]) @ to_fill
        self._lim_fix = 8.0 * _SS * max(c.width_px, c.height_px) * _SCALE
        self._xyz_buf = np.empty((0, 3))  # scratch of `front_polygons`, grown on demand
        self._uv_buf = np.empty((0, 2))
        self._sides_road: Road | None = None
        self._sides: tuple[float, ...] = ()

    def _colour_table(self) -> NDArray[np.int32]:
        """Averaged class code (n_asphalt + 5 n_mark of 4 samples) -> the BGR colour's bytes.

        Every entry holds the B, G, R bytes (and a spare one) of one colour in memory order, so
        one table look-up gives 4 bytes per pixel and a BGRA -> BGR conversion packs them.
        """
        table = np.zeros((256, 4), dtype=np.uint8)
        g, a, m = (np.array(self._colors[k], dtype=np.int64) for k in ("grass", "asphalt", "mark"))
        for nm in range(5):
            for na in range(5 - nm):
                ng = 4 - na - nm
                # the same rounding as area-averaging four uint8 samples: (sum + 2) // 4
                table[na + 5 * nm, :3] = (ng * g + na * a + nm * m + 2) // 4
        return table.view(np.int32)

    # -- geometry ---------------------------------------------------------------------------
    def camera_pose(self, x_m: float, y_m: float, yaw_rad: float) -> tuple[float, float, float]:
        """World position and yaw of the camera for a vehicle pose."""
        c = self.config
        cy, sy = math.cos(yaw_rad), math.sin(yaw_rad)
        return (
            x_m + c.forward_m * cy - c.lateral_m * sy,
            y_m + c.forward_m * sy + c.lateral_m * cy,
            yaw_rad,
        )

    def world_to_camera(
        self, wx: FloatArray, wy: FloatArray, pose: tuple[float, float, float]
    ) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Ground points (z = 0) in world coordinates -> camera coordinates (X right, Y down,
        Z fwd)."""
        px, py, yaw = pose
        dx, dy = wx - px, wy - py
        cy, sy = math.cos(yaw), math.sin(yaw)
        fwd = dx * cy + dy * sy
        left = -dx * sy + dy * cy
        h = self.config.height_m
        zc = fwd * self._cp + h * self._sp
        yc = -fwd * self._sp + h * self._cp
        return -left, yc, zc

    def project(
        self, xc: FloatArray, yc: FloatArray, zc: FloatArray
    ) -> tuple[FloatArray, FloatArray]:
        c = self.config
        return c.cx_px + self._f * xc / zc, c.cy_px + self._f * yc / zc

    def ground_point_of_pixel(self, u: FloatArray, v: FloatArray) -> tuple[FloatArray, FloatArray]:
        """Inverse projection onto the ground: (forward, left) [m] from the camera foot point.

        NaN above the horizon. Perception uses the same maths from its own configuration.
        """
        c = self.config
        a = (np.asarray(v, dtype=np.float64) - c.cy_px) / self._f
        b = (np.asarray(u, dtype=np.float64) - c.cx_px) / self._f
        denom = a * self._cp + self._sp  # ray's downward component
        with np.errstate(divide="ignore", invalid="ignore"):
            t = np.where(denom > 1e-9, c.height_m / denom, np.nan)
        fwd = t * (self._cp - a * self._sp)
        left = -t * b
        return fwd, left

    # -- polygons ---------------------------------------------------------------------------
    def _clip_layout(
        self, n: int, k: int, m: int, d_pairs: tuple[tuple[float, float], ...]
    ) -> _ClipLayout:
        """Vertex layout of the clipping path (cached: it changes only with the window size)."""
        key = ("clip", n, k, m, d_pairs)
        cached = self._layouts.get(key)
        if isinstance(cached, _ClipLayout):
            return cached
        si, dd, prv, nxt, partner, ring_nxt, ends, esign, starts = (
            [],
            [],
            [],
            [],
            [],
            [],
            [],
            [],
            [],
        )
        v0 = 0
        for r in range(3 + k):
            length, first, (da, db) = (
                (n, 0, d_pairs[r]) if r < 3 else (m, n + (r - 3) * m, d_pairs[3])
            )
            j = np.arange(length)
            si.append(np.concatenate([first + j, first + j[::-1]]))
            dd.append(np.repeat([da, db], length))
            i = np.arange(2 * length)
            side_start = np.where(i < length, 0, length)
            prv.append(v0 + np.maximum(i - 1, side_start))
            nxt.append(v0 + np.minimum(i + 1, side_start + length - 1))
            partner.append(v0 + 2 * length - 1 - i)
            ring_nxt.append(v0 + (i + 1) % (2 * length))
            ends.append(v0 + np.array([0, length - 1, length, 2 * length - 1]))
            esign.append(np.array([1.0, -1.0, 1.0, -1.0]))
            starts.append(v0)
            v0 += 2 * length
        cat = np.concatenate
        layout = _ClipLayout(
            station=cat(si),
            d_m=cat(dd).astype(np.float64),
            prv=cat(prv),
            nxt=cat(nxt),
            partner=cat(partner),
            ring_next=cat(ring_nxt),
            ends=cat(ends),
            end_sign=cat(esign),
            starts=np.array(starts + [v0]),
        )
        self._cache_layout(key, layout)
        return layout

    def _front_layout(
        self, n: int, js: tuple[int, ...], k: int, m: int, d_sides: tuple[float, ...]
    ) -> _FrontLayout:
        """Vertex layout of the in-front path (cached by window size and side starts).

        Strip side i (0..5: asphalt left/right, left line left/right, right line left/right)
        runs from its own first station (index n + i) over the grid stations js[i]..n-1; the
        second side of every ring is reversed. Dash q's sides both run over its m stations.
        """
        key = ("front", n, js, k, m, d_sides)
        cached = self._layouts.get(key)
        if isinstance(cached, _FrontLayout):
            return cached
        sides: list[tuple[list[int], float]] = []
        for i in range(6):
            st = [n + i, *range(js[i], n)]
            sides.append((st if i % 2 == 0 else st[::-1], d_sides[i]))
        for q in range(k):
            st = list(range(n + 6 + q * m, n + 6 + (q + 1) * m))
            sides.append((st, d_sides[6]))
            sides.append((st[::-1], d_sides[7]))
        station: list[int] = []
        dvals: list[float] = []
        sign: list[float] = []
        real: list[int] = []
        first: list[int] = []
        starts = [0]
        for i, (st, d) in enumerate(sides):
            p0 = len(station)
            station += [st[0], *st, st[-1]]
            dvals += [d] * (len(st) + 2)
            sign += [0.0, 1.0, *([0.0] * (len(st) - 2)), -1.0, 0.0]
            real += range(p0 + 1, p0 + 1 + len(st))
            if i < 6:  # the strip's own first station: first on a left side, last on a right one
                first.append(p0 + 1 if i % 2 == 0 else p0 + len(st))
            if i % 2 == 1:
                starts.append(len(real))
        layout = _FrontLayout(
            station=np.array(station, dtype=np.intp),
            d_m=np.array(dvals, dtype=np.float64),
            end_sign=np.array(sign, dtype=np.float64),
            real=np.array(real, dtype=np.intp),
            first=np.array(first, dtype=np.intp),
            starts=np.array(starts, dtype=np.intp),
        )
        self._cache_layout(key, layout)
        return layout

    def _cache_layout(self, key: tuple[Any, ...], layout: _ClipLayout | _FrontLayout) -> None:
        if len(self._layouts) > 256:
            self._layouts.clear()
        self._layouts[key] = layout

    def _polygons_clipped(
        self, lay: _ClipLayout, xyz: FloatArray
    ) -> list[NDArray[np.int32] | None]:
        """Erode, clip against the near plane, project and convert the rings to fixed point.

        The general path, for any pose; ``xyz`` are the vertices in fill coordinates (see
        `_fill_matrix`). Erosion moves every vertex ``_ERODE_PX`` pixels inwards in the image
        along its side's image-space normal (oriented towards the other side); the end vertices
        of a side also move along its tangent, so dashes shrink at their ends too. Moving (X, Y)
        by (du, dv) * Z moves the projection by exactly (du, dv).

        Clipping is Sutherland-Hodgman against the plane Z = near, exact in 3-D (straight edges
        stay straight), vectorised over all edges of all rings: edge i emits vertex i if it is in
        front of the plane, then the crossing point if the edge crosses it. Returns one polygon
        per ring for cv2.fillPoly, None for a vanished ring.
        """
        z = xyz[:, 2]
        uv = xyz[:, :2] / np.maximum(z, _NEAR_M)[:, None]  # projections (of the clamped depth)
        t = uv[lay.nxt] - uv[lay.prv]
        t /= np.maximum(np.hypot(t[:, 0], t[:, 1]), 1e-12)[:, None]
        w = uv[lay.partner] - uv
        inward = np.sign(t[:, 0] * w[:, 1] - t[:, 1] * w[:, 0])
        du = -t[:, 1] * inward
        dv = t[:, 0] * inward
        du[lay.ends] += lay.end_sign * t[lay.ends, 0]
        dv[lay.ends] += lay.end_sign * t[lay.ends, 1]
        kz = _ERODE_FIX * z
        p = np.stack([xyz[:, 0] + du * kz, xyz[:, 1] + dv * kz, z], axis=1)
        inside = z >= _NEAR_M
        bounds = lay.starts
        if not inside.all():
            pn = p[lay.ring_next]
            cross = inside != inside[lay.ring_next]
            dz = pn[:, 2] - z
            dz[~cross] = 1.0
            tc = (_NEAR_M - z) / dz
            crossing = p + tc[:, None] * (pn - p)
            crossing[:, 2] = _NEAR_M
            keep = np.stack([inside, cross], axis=1).ravel()
            p = np.stack([p, crossing], axis=1).reshape(-1, 3)[keep]
            counts = np.add.reduceat(keep, 2 * bounds[:-1])
            bounds = np.concatenate([[0], np.cumsum(counts)])
        return self._split(p[:, :2] / p[:, 2:3], bounds)

    def _split(self, uv_px: FloatArray, bounds: NDArray[np.intp]) -> list[NDArray[np.int32] | None]:
        """Fixed-point polygons from projected vertices (clamped far outside the image)."""
        np.maximum(uv_px, -self._lim_fix, out=uv_px)
        np.minimum(uv_px, self._lim_fix, out=uv_px)
        pts = np.rint(uv_px).astype(np.int32)
        b = bounds.tolist()
        return [pts[b[r] : b[r + 1]] if b[r + 1] - b[r] >= 3 else None for r in range(len(b) - 1)]

    def _nearest_station(
        self, road: Road, px: float, py: float, yaw: float, s_hint: float
    ) -> tuple[float, float] | None:
        """A station whose centreline point lies between the near plane and the bottom row.

        Returns it with tan(road heading - camera heading), or None when the camera cannot see
        the road that way (a steep camera that sees the ground below the near plane, the road
        across the view). Newton steps on the forward distance towards the middle of the band.
        """
        if self._front_fwd_m is None:
            return None
        target = self._front_fwd_m
        cyaw, syaw = math.cos(yaw), math.sin(yaw)
        s = s_hint
        for _ in range(4):
            x, y, th = road.centreline_at(s)
            g = math.cos(th - yaw)  # d(forward)/ds
            if g < 0.3:
                return None
            err = target - ((x - px) * cyaw + (y - py) * syaw)
            if abs(err) < 0.1:
                # far from the foot point: the camera is off the road; keep the clipped window
                return (s, math.sin(th - yaw) / g) if abs(s - s_hint) < 10.0 else None
            s += err / g
        return None

    def _fill_matrix(self, px: float, py: float, yaw: float) -> FloatArray:
        """Rows [x, y, d cos theta, d sin theta, 1] of road points -> fill coordinates.

        Fill coordinates (X', Y', Z) are the camera coordinates mapped so that X'/Z, Y'/Z are
        the fixed-point positions in the supersampled ground image; Z is the camera depth.
        A road point at offset d from the centreline point (x, y) of heading theta lies at
        (x - d sin theta, y + d cos theta), linear in the row.
        """
        cy, sy = math.cos(yaw), math.sin(yaw)
        # forward and left of the camera, in its heading frame (the ground frame of the camera)
        ground = np.array(
            [[cy, -sy], [sy, cy], [sy, cy], [-cy, sy], [-(px * cy + py * sy), px * sy - py * cy]]
        )
        m = ground @ self._ground_to_fill
        m[4] += self._fill_const
        return m

    # -- rendering --------------------------------------------------------------------------
    def render(
        self, road: Road, x_m: float, y_m: float, yaw_rad: float, s_hint: float | None = None
    ) -> NDArray[np.uint8]:
        """The camera image for a vehicle pose (rear axle at x, y heading yaw): a new array.

        ``s_hint`` is the station of the camera's foot point when the caller already knows it.
        Not for concurrent use from several threads (scratch buffers are shared).
        """
        c = self.config
        px, py, yaw = self.camera_pose(x_m, y_m, yaw_rad)
        if s_hint is None:
            s_hint = float(road.to_frenet(px, py)[0])
        out = np.empty(c.shape, dtype=np.uint8)
        hr = self._horizon_row
        out[:hr] = self._sky_value
        polys = self._scene_in_front(road, px, py, yaw, s_hint)
        if polys is None:
            polys = self._scene_clipped(road, px, py, yaw, s_hint)
        if not polys:
            out[hr:] = self._grass_value
            return out
        ground = self._ground_buf
        np.copyto(ground, self._ground)
        if polys[0] is not None:
            cv2.fillPoly(ground, [polys[0]], self._code_asphalt, lineType=cv2.LINE_8, shift=_SHIFT)
        marks = [p for p in polys[1:] if p is not None]
        if marks:
            cv2.fillPoly(ground, marks, self._code_mark, lineType=cv2.LINE_8, shift=_SHIFT)
        self._compose(ground, out)
        return out

    @staticmethod
    def _dashes(road: Road, s_lo: float, s_hi: float) -> tuple[list[tuple[float, float]], int]:
        """The dashes [a, b) = [j * period, j * period + dash) cut to [s_lo, s_hi], and the
        number of stations each is sampled with (every _DASH_STEP_M at most: straight to far
        below a pixel on curves)."""
        spec = road.mark_spec
        period, dash = spec.period_m, spec.dash_m
        dashes = []
        j = math.floor(s_lo / period)
        while j * period < s_hi:
            a, b = max(j * period, s_lo), min(j * period + dash, s_hi)
            if b > a:
                dashes.append((a, b))
            j += 1
        return dashes, min(max(2, math.ceil(dash / _DASH_STEP_M) + 1), 64)

    @staticmethod
    def _rows(road: Road, s: FloatArray) -> FloatArray:
        """Centreline rows [x, y, cos theta, sin theta, 1] at stations s, linearly interpolated."""
        u = (np.mod(s, road.length_m) if road.closed else s) * (1.0 / road.ds_m)
        i = u.astype(np.intp)
        np.minimum(i, len(road.s) - 2, out=i)
        rows: FloatArray = road.centreline_table[i] + (u - i)[:, None] * road.centreline_steps[i]
        return rows

    def _strip_sides(self, road: Road) -> tuple[float, ...]:
        """Lateral offsets [m] of the strip sides: asphalt left/right, left line left/right, right
        line left/right, centre line left/right (remembered for the last road rendered)."""
        if road is not self._sides_road:
            h = road.half_width_m
            left, centre, right = road.marks
            self._sides = (
                h, -h,
                left.left_edge_d_m, left.right_edge_d_m,
                right.left_edge_d_m, right.right_edge_d_m,
                centre.left_edge_d_m, centre.right_edge_d_m,
            )  # fmt: skip
            self._sides_road = road
        return self._sides

    def _scene_in_front(
        self, road: Road, px: float, py: float, yaw: float, s_hint: float
    ) -> list[NDArray[np.int32] | None] | None:
        """Polygons of the road started just below the picture, where nothing needs clipping.

        Every strip side starts at its own station whose point lies between the near plane and
        the ground seen on the bottom row: each start edge is then out of the picture and every
        vertex in front of the camera. None when that does not hold (then `_scene_clipped`).
        """
        start = self._nearest_station(road, px, py, yaw, s_hint)
        if start is None:
            return None
        s_c, tan_e = start
        grid = s_hint + self._offsets
        n = len(grid)
        d_sides = self._strip_sides(road)
        # first order: the point at offset d has the centre point's forward distance d tan(e) on
        firsts = [s_c + d * tan_e for d in d_sides[:6]]
        if not road.closed and (min(firsts) < 0.0 or float(grid[-1]) > road.length_m):
            return None  # an end of an open road is in view
        js = tuple(bisect.bisect_right(self._offsets_list, f - s_hint + 0.25) for f in firsts)
        if max(js) >= n - 1:
            return None
        dashes, m = self._dashes(road, s_c, float(grid[-1]))
        lay = self._front_layout(n, js, len(dashes), m, d_sides)
        parts = [grid, np.array(firsts)]
        if dashes:
            parts.append((np.array(dashes) @ self._dash_weights(m)).ravel())
        stations = np.concatenate(parts)
        nv = len(lay.station)
        if self._xyz_buf.shape[0] < nv:
            self._xyz_buf = np.empty((2 * nv, 3))
            self._uv_buf = np.empty((2 * nv, 2))
        pts = np.empty((len(lay.real), 2), dtype=np.int32)
        table = RoadTable(road.centreline_table, road.centreline_steps, 1.0 / road.ds_m,
                          float(road.length_m), bool(road.closed))  # fmt: skip
        vertices = FrontVertices(lay.station, lay.d_m, lay.end_sign, lay.real, lay.first)
        view = FrontView(float(px), float(py), float(yaw), self._ground_to_fill, self._fill_const,
                         _ERODE_FIX, float(self._lim_fix))  # fmt: skip
        z_min, z_first = front_polygons(
            stations, table, vertices, view, self._xyz_buf, self._uv_buf, pts
        )
        if z_min < _NEAR_M or z_first > self._front_max_z:
            return None
        b = lay.starts.tolist()
        return [pts[b[r] : b[r + 1]] if b[r + 1] - b[r] >= 3 else None for r in range(len(b) - 1)]

    def _scene_clipped(
        self, road: Road, px: float, py: float, yaw: float, s_hint: float
    ) -> list[NDArray[np.int32] | None]:
        """Polygons of the road from a few metres behind the camera on, clipped: any pose.

        An empty list when no road is in view.
        """
        s = s_hint + self._offsets
        if not road.closed:
            s = s[(s >= 0.0) & (s <= road.length_m)]
        n = len(s)
        if n < 2:
            return []
        dashes, m = self._dashes(road, float(s[0]), float(s[-1]))
        h = road.half_width_m
        left, centre, right = road.marks
        pairs = (
            (h, -h),
            (left.left_edge_d_m, left.right_edge_d_m),
            (right.left_edge_d_m, right.right_edge_d_m),
            (centre.left_edge_d_m, centre.right_edge_d_m),
        )
        lay = self._clip_layout(n, len(dashes), m, pairs)
        if dashes:
            s = np.concatenate([s, (np.array(dashes) @ self._dash_weights(m)).ravel()])
        q = self._rows(road, s)[lay.station]
        q[:, 2:4] *= lay.d_m[:, None]
        return self._polygons_clipped(lay, q @ self._fill_matrix(px, py, yaw))

    def _dash_weights(self, m: int) -> FloatArray:
        """(2, m): [a, b] @ weights = m stations evenly from a to b."""
        w = self._weights.get(m)
        if w is None:
            frac = np.linspace(0.0, 1.0, m)
            w = self._weights[m] = np.stack([1.0 - frac, frac])
        return w

    def _compose(self, ground: NDArray[np.uint8], out: NDArray[np.uint8]) -> None:
        """Area-average the supersampled ground into the rows below the horizon of ``out``.

        Grey frames are filled with their luma and averaged straight into place. Colour frames
        are filled with class codes (grass 0, asphalt 4, mark 20): the average of a 2x2 block is
        then n_asphalt + 5 n_mark, which a table maps to exactly the colour that averaging the
        colours would give, for a third of the filling and averaging work.
        """
        c = self.config
        hr = self._horizon_row
        if hr >= c.height_px:
            return
        size = (c.width_px, c.height_px - hr)
        if self._lut is None:
            cv2.resize(ground, size, dst=out[hr:], interpolation=cv2.INTER_AREA)
            return
        q = cv2.resize(ground, size, dst=self._codes_buf, interpolation=cv2.INTER_AREA)
        bgra = cv2.LUT(q, self._lut, dst=self._bgra_buf).view(np.uint8).reshape(size[1], size[0], 4)
        cv2.cvtColor(bgra, cv2.COLOR_BGRA2BGR, dst=out[hr:])

    def ground_truth(
        self, road: Road, x_m: float, y_m: float, yaw_rad: float, s_hint: float | None = None
    ) -> MarkTruth:
        """Where each mark's edges appear on the centre line of every image row."""
        c = self.config
        pose = self.camera_pose(x_m, y_m, yaw_rad)
        if s_hint is None:
            s_hint = float(road.to_frenet(pose[0], pose[1])[0])
        s = s_hint + np.arange(-4.0, c.view_distance_m + 1e-9, 0.25)
        if not road.closed:
            s = s[(s >= 0.0) & (s <= road.length_m)]
        rows = np.arange(c.height_px) + 0.5
        edges = np.full((3, c.height_px, 2), np.nan)
        if len(s) < 2:
            return MarkTruth(edges)
        for m, mark in enumerate(road.marks):
            # the image-left edge of a mark is its edge of larger d (further left on the road)
            for k, d in enumerate((mark.left_edge_d_m, mark.right_edge_d_m)):
                wx, wy = road.to_world(s, np.full(len(s), d))
                xc, yc, zc = self.world_to_camera(wx, wy, pose)
                ok = zc >= _NEAR_M
                u, v = np.full(len(s), np.nan), np.full(len(s), np.nan)
                u[ok], v[ok] = self.project(xc[ok], yc[ok], zc[ok])
                u0, u1, v0, v1 = u[:-1], u[1:], v[:-1], v[1:]
                s0, s1 = s[:-1], s[1:]
                seg_ok = np.isfinite(v0) & np.isfinite(v1) & (v0 != v1)
                # crossings of every segment with every row centre line: (rows, segments)
                with np.errstate(invalid="ignore", divide="ignore"):
                    t = (rows[:, None] - v0[None, :]) / (v1 - v0)[None, :]
                hit = seg_ok[None, :] & (t >= 0.0) & (t < 1.0)
                first = np.where(hit.any(axis=1), np.argmax(hit, axis=1), -1)
                has = first >= 0
                idx = first[has]
                tt = t[has, idx]
                uu = u0[idx] + tt * (u1[idx] - u0[idx])
                if mark.dashed:
                    painted = road.is_dash(s0[idx] + tt * (s1[idx] - s0[idx]))
                    uu = np.where(painted, uu, np.nan)
                edges[m, has, k] = uu
        # outside the image counts as not visible; rows above the horizon never see the ground
        out = ~((edges >= 0.0) & (edges <= c.width_px))
        edges[out] = np.nan
        edges[:, rows < c.horizon_v_px, :] = np.nan
        return MarkTruth(edges)
