"""A pinhole camera on the vehicle: perspective rendering of the road and its ground truth.

Frames: the vehicle frame has x forward, y left, z up, origin at the rear axle centre. The camera
sits at (``forward_m``, ``lateral_m``, ``height_m``) and is pitched down by ``pitch_deg``. Camera
coordinates are X right, Y down, Z forward (optical axis). Image coordinates are continuous: pixel
(u, v) covers [u, u+1) x [v, v+1), so its centre is (u + 0.5, v + 0.5) and the principal point is
the image centre.

Rendering is polygon based: every painted region (the asphalt, both edge lines, each dash of the
centre line) is a strip between two lateral offsets over a station interval. The strip is sampled
in world space, transformed into the camera, clipped against a near plane (exact, in 3-D, so
straight edges stay straight), projected, filled by OpenCV at twice the resolution with
sub-pixel vertices and area-averaged down (anti-aliasing by supersampling). That keeps one 320x240 frame well under a millisecond.

The ground-truth projection intersects the same projected mark edges with the centre line of
every image row; perception is tested against it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from simulator_pc.errors import CameraConfigError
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


@dataclass(frozen=True)
class Palette:
    """Colours (BGR) of the scene; grey renders use their luma."""

    sky: tuple[int, int, int] = (225, 200, 160)
    grass: tuple[int, int, int] = (55, 115, 65)
    asphalt: tuple[int, int, int] = (85, 85, 85)
    mark: tuple[int, int, int] = (235, 235, 235)


@dataclass(frozen=True)
class CameraConfig:
    """Camera intrinsics and mounting. Default 320x240; up to PAL 768x576."""

    width_px: int = 320
    height_px: int = 240
    hfov_deg: float = 70.0
    height_m: float = 1.3
    pitch_deg: float = 8.0
    """Downward pitch of the optical axis [deg]."""
    forward_m: float = 1.5
    """Mounting position ahead of the rear axle [m]."""
    lateral_m: float = 0.0
    """Mounting position to the left of the vehicle centre line [m]."""
    color: str = "bgr"
    """"bgr" (H x W x 3) or "gray" (H x W)."""
    view_distance_m: float = 60.0
    palette: Palette = field(default_factory=Palette)

    def __post_init__(self) -> None:
        if not (32 <= self.width_px <= 768 and 24 <= self.height_px <= 576):
            raise CameraConfigError(
                f"image size must be within 32x24 .. 768x576 (PAL), got {self.width_px}x{self.height_px}"
            )
        if not (10.0 <= self.hfov_deg <= 150.0):
            raise CameraConfigError(f"hfov_deg must be in [10, 150], got {self.hfov_deg}")
        if not (0.2 <= self.height_m <= 6.0):
            raise CameraConfigError(f"height_m must be in [0.2, 6], got {self.height_m}")
        if not (-10.0 <= self.pitch_deg <= 60.0):
            raise CameraConfigError(f"pitch_deg must be in [-10, 60], got {self.pitch_deg}")
        if self.color not in ("bgr", "gray"):
            raise CameraConfigError(f"color must be 'bgr' or 'gray', got {self.color!r}")
        if not (10.0 <= self.view_distance_m <= 500.0):
            raise CameraConfigError(f"view_distance_m must be in [10, 500], got {self.view_distance_m}")
        if self.horizon_v_px >= self.height_px:
            raise CameraConfigError("the camera sees no ground: pitch it down or widen the view")

    @property
    def focal_px(self) -> float:
        return (self.width_px / 2.0) / math.tan(math.radians(self.hfov_deg) / 2.0)

    @property
    def cx_px(self) -> float:
        return self.width_px / 2.0

    @property
    def cy_px(self) -> float:
        return self.height_px / 2.0

    @property
    def horizon_v_px(self) -> float:
        """Image row (continuous) of the horizon of a flat ground plane."""
        return self.cy_px - self.focal_px * math.tan(math.radians(self.pitch_deg))

    @property
    def channels(self) -> int:
        return 3 if self.color == "bgr" else 1

    @property
    def shape(self) -> tuple[int, ...]:
        if self.color == "bgr":
            return (self.height_px, self.width_px, 3)
        return (self.height_px, self.width_px)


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
        pal = c.palette
        if c.color == "gray":
            def luma(bgr: tuple[int, int, int]) -> tuple[int, int, int]:
                g = int(round(0.114 * bgr[0] + 0.587 * bgr[1] + 0.299 * bgr[2]))
                return (g, g, g)
            self._colors = {k: luma(getattr(pal, k)) for k in ("sky", "grass", "asphalt", "mark")}
        else:
            self._colors = {k: getattr(pal, k) for k in ("sky", "grass", "asphalt", "mark")}
        self._index_cache: dict[int, tuple[NDArray[np.intp], NDArray[np.intp], NDArray[np.intp]]] = {}
        self._horizon_row = int(np.clip(math.ceil(c.horizon_v_px), 0, c.height_px))
        # Only the ground (rows from the horizon down) is filled at 2x and downsampled; the sky
        # above is constant and copied from a template.
        self._ground_v0 = self._horizon_row * _SS
        ss_shape = ((c.height_px - self._horizon_row) * _SS, c.width_px * _SS) + c.shape[2:]

        def colour(key: str) -> Any:
            return self._colors[key] if c.channels == 3 else self._colors[key][0]

        self._ground = np.empty(ss_shape, dtype=np.uint8)
        self._ground[:] = colour("grass")
        self._sky = np.empty(c.shape, dtype=np.uint8)
        self._sky[:] = colour("sky")

    # -- geometry ---------------------------------------------------------------------------
    def camera_pose(self, x_m: float, y_m: float, yaw_rad: float) -> tuple[float, float, float]:
        """World position and yaw of the camera for a vehicle pose."""
        c = self.config
        cy, sy = math.cos(yaw_rad), math.sin(yaw_rad)
        return (x_m + c.forward_m * cy - c.lateral_m * sy, y_m + c.forward_m * sy + c.lateral_m * cy, yaw_rad)

    def world_to_camera(
        self, wx: FloatArray, wy: FloatArray, pose: tuple[float, float, float]
    ) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Ground points (z = 0) in world coordinates -> camera coordinates (X right, Y down, Z fwd)."""
        px, py, yaw = pose
        dx, dy = wx - px, wy - py
        cy, sy = math.cos(yaw), math.sin(yaw)
        fwd = dx * cy + dy * sy
        left = -dx * sy + dy * cy
        h = self.config.height_m
        zc = fwd * self._cp + h * self._sp
        yc = -fwd * self._sp + h * self._cp
        return -left, yc, zc

    def project(self, xc: FloatArray, yc: FloatArray, zc: FloatArray) -> tuple[FloatArray, FloatArray]:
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
    def _polygons(
        self, xc: FloatArray, yc: FloatArray, zc: FloatArray
    ) -> list[NDArray[np.int32] | None]:
        """Clip K rings of M vertices against the near plane, project, convert to fixed point.

        Sutherland-Hodgman against the plane Z = near, vectorised over all edges of all rings:
        edge i emits vertex i if it is in front of the plane, then the crossing point if the
        edge crosses it. Returns one polygon per ring for cv2.fillPoly, None for a vanished ring.
        """
        c = self.config
        inside = zc >= _NEAR_M
        if inside.all():
            keep = None
        else:
            def nxt(a: NDArray[Any]) -> NDArray[Any]:
                return np.concatenate([a[:, 1:], a[:, :1]], axis=1)

            cross = inside != nxt(inside)
            nz = nxt(zc)
            with np.errstate(divide="ignore", invalid="ignore"):
                t = np.where(cross, (_NEAR_M - zc) / (nz - zc), 0.0)
            k = len(xc)
            xc = np.stack([xc, xc + t * (nxt(xc) - xc)], axis=2).reshape(k, -1)
            yc = np.stack([yc, yc + t * (nxt(yc) - yc)], axis=2).reshape(k, -1)
            zc = np.stack([zc, np.full(zc.shape, _NEAR_M)], axis=2).reshape(k, -1)
            keep = np.stack([inside, cross], axis=2).reshape(k, -1)
            zc = np.where(keep, zc, 1.0)
        lim = 8 * _SS * max(c.width_px, c.height_px)
        # supersampled continuous coordinates, shifted onto OpenCV's fill convention
        u = np.clip((c.cx_px + self._f * xc / zc) * _SS - 0.5, -lim, lim)
        v = np.clip((c.cy_px + self._f * yc / zc) * _SS - 0.5 - self._ground_v0, -lim, lim)
        pts = np.rint(np.stack([u, v], axis=2) * _SCALE).astype(np.int32)
        if keep is None:
            return list(pts)
        out: list[NDArray[np.int32] | None] = []
        for ring, kept in zip(pts, keep, strict=True):
            out.append(ring[kept] if np.count_nonzero(kept) >= 3 else None)
        return out

    def _rings(
        self, road: Road, s: FloatArray, d_pairs: FloatArray, pose: tuple[float, float, float]
    ) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Camera coordinates of strips: s has shape (K, N) or (N,), d_pairs (K, 2) = (d_a, d_b).

        Ring k runs along d_a forward and back along d_b: shape (K, 2N).
        """
        s2 = np.broadcast_to(s, (len(d_pairs), np.shape(s)[-1]))
        sw = road.wrap_s(s2)
        cx = np.interp(sw, road.s, road.x)
        cy = np.interp(sw, road.s, road.y)
        th = np.interp(sw, road.s, road.theta)
        sn, cs = np.sin(th), np.cos(th)
        ring_c_x = np.concatenate([cx, cx[:, ::-1]], axis=1)
        ring_c_y = np.concatenate([cy, cy[:, ::-1]], axis=1)
        ring_sn = np.concatenate([sn, sn[:, ::-1]], axis=1)
        ring_cs = np.concatenate([cs, cs[:, ::-1]], axis=1)
        n = s2.shape[1]
        d = np.repeat(d_pairs, n, axis=1)
        xc, yc, zc = self.world_to_camera(ring_c_x - d * ring_sn, ring_c_y + d * ring_cs, pose)
        return self._erode(xc, yc, zc, n)

    def _ring_indices(self, n: int) -> tuple[NDArray[np.intp], NDArray[np.intp], NDArray[np.intp]]:
        """Per ring vertex: previous and next vertex on its own side, and its partner across."""
        cached = self._index_cache.get(n)
        if cached is None:
            i = np.arange(2 * n)
            side_start = np.where(i < n, 0, n)
            side_end = side_start + n - 1
            cached = (np.maximum(i - 1, side_start), np.minimum(i + 1, side_end), 2 * n - 1 - i)
            self._index_cache[n] = cached
        return cached

    def _erode(self, xc: FloatArray, yc: FloatArray, zc: FloatArray, n: int) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Move every ring vertex ``_ERODE_PX`` pixels inwards in the image, along the normal.

        Each ring is side A (n vertices) then side B reversed. The image-space normal of a side
        is taken from its projected tangent and oriented towards the other side; the end vertices
        of a side also move along its tangent, so dashes shrink at their ends too. Moving (X, Y)
        by (du, dv) * Z / f moves the projection by exactly (du, dv) pixels.
        """
        prv, nxt, partner = self._ring_indices(n)
        z = np.maximum(zc, _NEAR_M)
        u, v = xc / z, yc / z  # normalised image coordinates (pixels / f)
        tu, tv = u[:, nxt] - u[:, prv], v[:, nxt] - v[:, prv]
        norm = np.maximum(np.hypot(tu, tv), 1e-12)
        tu /= norm
        tv /= norm
        inward = np.sign(-tv * (u[:, partner] - u) + tu * (v[:, partner] - v))
        du, dv = -tv * inward, tu * inward
        ends = (0, n - 1, n, 2 * n - 1)
        for idx, sign in zip(ends, (1.0, -1.0, 1.0, -1.0), strict=True):
            du[:, idx] += sign * tu[:, idx]
            dv[:, idx] += sign * tv[:, idx]
        k = _ERODE_PX / self._f
        return xc + du * (k * zc), yc + dv * (k * zc), zc

    # -- rendering --------------------------------------------------------------------------
    def render(
        self, road: Road, x_m: float, y_m: float, yaw_rad: float, s_hint: float | None = None
    ) -> NDArray[np.uint8]:
        """The camera image for a vehicle pose (rear axle at x, y heading yaw).

        ``s_hint`` is the station of the camera's foot point when the caller already knows it.
        """
        pose = self.camera_pose(x_m, y_m, yaw_rad)
        if s_hint is None:
            s_hint = float(road.to_frenet(pose[0], pose[1])[0])
        s = s_hint + self._offsets
        if not road.closed:
            s = s[(s >= 0.0) & (s <= road.length_m)]
        img = self._ground.copy()
        if len(s) < 2:
            return self._compose(img)
        h = road.half_width_m
        left, centre, right = road.marks
        spec = road.mark_spec
        first = math.floor(s[0] / spec.period_m) * spec.period_m
        starts = np.arange(first, s[-1], spec.period_m)
        a = np.maximum(starts, s[0])
        b = np.minimum(starts + spec.dash_m, s[-1])
        a, b = a[b > a], b[b > a]
        # every ring gets the same number of stations, so strips and dashes go in one batch
        n = len(s)
        frac = np.linspace(0.0, 1.0, n)
        grid = np.vstack([np.broadcast_to(s, (3, n)), a[:, None] + (b - a)[:, None] * frac[None, :]])
        pairs = np.vstack(
            [
                [[h, -h], [left.left_edge_d_m, left.right_edge_d_m], [right.left_edge_d_m, right.right_edge_d_m]],
                np.tile([centre.left_edge_d_m, centre.right_edge_d_m], (len(a), 1)),
            ]
        )
        polys = self._polygons(*self._rings(road, grid, pairs, pose))
        dash_polys: list[NDArray[np.int32] | None] = []
        col = self._colors
        if polys[0] is not None:
            cv2.fillPoly(img, [polys[0]], col["asphalt"], lineType=cv2.LINE_8, shift=_SHIFT)
        marks = [p for p in polys[1:] + dash_polys if p is not None]
        if marks:
            cv2.fillPoly(img, marks, col["mark"], lineType=cv2.LINE_8, shift=_SHIFT)
        return self._compose(img)

    def _compose(self, ground: NDArray[np.uint8]) -> NDArray[np.uint8]:
        """Sky template on top, the area-averaged ground below the horizon row."""
        c = self.config
        out = self._sky.copy()
        hr = self._horizon_row
        if hr < c.height_px:
            out[hr:] = cv2.resize(ground, (c.width_px, c.height_px - hr), interpolation=cv2.INTER_AREA)
        return out

    def ground_truth(self, road: Road, x_m: float, y_m: float, yaw_rad: float, s_hint: float | None = None) -> MarkTruth:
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
