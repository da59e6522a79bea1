"""The System-PC's own model of its camera: image size, focal length, mounting; pixel <-> ground.

Perception turns image columns of road marks into metres on the ground, so it needs the camera's
geometry. That geometry is *configuration* of the System-PC (a TOML table, `from_mapping`), never
read from the simulator at run time: the same code must run behind a real framegrabber with a
real camera, whose height and pitch somebody measured — or calibrated from a few frames of a
straight road with `calibrate_straight_road`.

Model: a pinhole camera without lens distortion and without roll, pitched down by ``pitch_deg``
and yawed left by ``yaw_deg``, its centre ``height_m`` above a flat ground, mounted
``forward_m`` ahead of and ``lateral_m`` to the left of the vehicle's reference point (the rear
axle centre, the point the simulator's lateral offset refers to).

Frames and conventions (shared with the rest of rlsteer):

- vehicle frame: x forward, y LEFT, origin at the reference point, metres;
- image: continuous coordinates, pixel (u, v) covers [u, u+1) x [v, v+1), so the principal point
  of a centred camera is (W/2, H/2) and the centre of pixel row ``r`` is ``v = r + 0.5``.

For a camera without roll the ground under one image row is a straight line and the map from
the column to the ground point along it is *affine*: ``P(u) = g0 + u * g1`` (`row_line`). The mark
search and the road model use that to stay cheap and exact.
"""

from __future__ import annotations

import math
import tomllib
from collections.abc import Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import ClassVar

import numpy as np
from numpy.typing import ArrayLike, NDArray

from common.config import Config, setting
from system_pc.errors import PerceptionConfigError

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class CameraModel(Config):
    """Intrinsics and mounting of the System-PC's camera. Angles in degrees, lengths in metres.

    ``focal_length_px`` overrides ``hfov_deg`` when given (a calibrated camera knows its focal
    length; a configured one its field of view). ``cx_px`` / ``cy_px`` default to the image
    centre.
    """

    section: ClassVar[str] = "camera"
    error: ClassVar[type[Exception]] = PerceptionConfigError

    width_px: int = setting(320, ge=16, le=4096)
    height_px: int = setting(240, ge=12, le=4096)
    hfov_deg: float = setting(70.0, ge=5.0, le=170.0)
    focal_length_px: float | None = setting(None, gt=0.0)
    cx_px: float | None = None
    cy_px: float | None = None
    height_m: float = setting(1.3, ge=0.05, le=20.0)
    pitch_deg: float = setting(8.0, ge=-30.0, le=80.0)
    """Downward pitch of the optical axis [deg]."""
    yaw_deg: float = setting(0.0, ge=-45.0, le=45.0)
    """Mounting yaw [deg], positive = the camera looks to the left of the vehicle's axis."""
    forward_m: float = 1.5
    """Camera position ahead of the vehicle reference point (rear axle) [m]."""
    lateral_m: float = 0.0
    """Camera position to the left of the vehicle centre line [m]."""
    homography: tuple[float, ...] | None = None
    """Optional 3x3 (9 values, row-major) map from the ideal pinhole image to the observed one:
    a camera filming a monitor sees the screen in slight perspective (`calibration`). Stored
    normalised (``H[2, 2] = 1``)."""

    def check(self) -> None:
        if self.homography is not None:
            if len(self.homography) != 9:
                raise self.invalid("homography", "must be 9 numbers (a 3x3 matrix, row-major)")
            hom = np.asarray(self.homography, dtype=np.float64).reshape(3, 3)
            if abs(hom[2, 2]) < 1e-12 or abs(np.linalg.det(hom)) < 1e-9:
                raise self.invalid("homography", "must be an invertible 3x3 matrix")
            normalised = tuple(float(v) for v in (hom / hom[2, 2]).ravel())
            object.__setattr__(self, "homography", normalised)
        if self.horizon_v_px >= self.height_px - 1:
            raise self.invalid(
                "pitch_deg", "the camera sees no ground: pitch it down or widen the view"
            )

    # -- derived values ---------------------------------------------------------------------
    @property
    def focal_px(self) -> float:
        """Focal length [px]: the configured one, else from the horizontal field of view."""
        if self.focal_length_px is not None:
            return self.focal_length_px
        return (self.width_px / 2.0) / math.tan(math.radians(self.hfov_deg) / 2.0)

    @property
    def principal_u_px(self) -> float:
        return self.width_px / 2.0 if self.cx_px is None else self.cx_px

    @property
    def principal_v_px(self) -> float:
        return self.height_px / 2.0 if self.cy_px is None else self.cy_px

    @property
    def horizon_v_px(self) -> float:
        """Image row (continuous) of the horizon of a flat ground plane."""
        return self.principal_v_px - self.focal_px * math.tan(math.radians(self.pitch_deg))

    @property
    def shape(self) -> tuple[int, int]:
        """(height, width) of the images this model describes."""
        return (self.height_px, self.width_px)

    # -- pixel -> ground ----------------------------------------------------------------------
    def _camera_ground(self, u: FloatArray, v: FloatArray) -> tuple[FloatArray, FloatArray]:
        """(forward, left) [m] of the ground point of pixel (u, v) in the camera's own level
        frame."""
        f = self.focal_px
        pitch = math.radians(self.pitch_deg)
        cp, sp = math.cos(pitch), math.sin(pitch)
        a = (v - self.principal_v_px) / f
        b = (u - self.principal_u_px) / f
        denom = a * cp + sp  # downward component of the ray
        with np.errstate(divide="ignore", invalid="ignore"):
            t = np.where(denom > 1e-9, self.height_m / np.where(denom > 1e-9, denom, 1.0), np.nan)
        return t * (cp - a * sp), -t * b

    @property
    def homography_matrix(self) -> FloatArray | None:
        return None if self.homography is None else np.asarray(self.homography).reshape(3, 3)

    def ideal_of_observed(self, u: ArrayLike, v: ArrayLike) -> tuple[FloatArray, FloatArray]:
        """Observed image point -> ideal pinhole image point (identity without a homography)."""
        uu = np.asarray(u, dtype=np.float64)
        vv = np.asarray(v, dtype=np.float64)
        hom = self.homography_matrix
        if hom is None:
            return uu, vv
        return _apply(np.asarray(np.linalg.inv(hom), dtype=np.float64), uu, vv)

    def observed_of_ideal(self, u: ArrayLike, v: ArrayLike) -> tuple[FloatArray, FloatArray]:
        uu = np.asarray(u, dtype=np.float64)
        vv = np.asarray(v, dtype=np.float64)
        hom = self.homography_matrix
        if hom is None:
            return uu, vv
        return _apply(hom, uu, vv)

    def ground_of_pixel(self, u: ArrayLike, v: ArrayLike) -> tuple[FloatArray, FloatArray]:
        """Vehicle-frame ground point (x forward, y left) [m] of image point (u, v); NaN above
        the horizon."""
        uu, vv = self.ideal_of_observed(u, v)
        fwd, left = self._camera_ground(uu, vv)
        yaw = math.radians(self.yaw_deg)
        cy, sy = math.cos(yaw), math.sin(yaw)
        return self.forward_m + fwd * cy - left * sy, self.lateral_m + fwd * sy + left * cy

    def row_line(self, v: ArrayLike) -> tuple[FloatArray, FloatArray]:
        """Ground line under image rows v: ``ground(u, v) = g0 + u * g1`` (both of shape (..., 2)).

        Exact for a camera without roll: along one row the ray's downward component is constant,
        so the ground point is affine in u. NaN for rows at or above the horizon.
        """
        vv = np.asarray(v, dtype=np.float64)
        if self.homography is None:
            x0, y0 = self.ground_of_pixel(np.zeros_like(vv), vv)
            x1, y1 = self.ground_of_pixel(np.ones_like(vv), vv)
            g0 = np.stack([x0, y0], axis=-1)
            g1 = np.stack([x1 - x0, y1 - y0], axis=-1)
            return g0, g1
        # through a homography the map along a row is projective; its least-squares affine fit
        # over the row deviates by a fraction of a pixel for the slight perspective of a monitor
        us = np.linspace(0.0, float(self.width_px), 9)
        gx, gy = self.ground_of_pixel(
            us[None, :] + 0.0 * vv.reshape(-1, 1), np.broadcast_to(vv.reshape(-1, 1), (vv.size, 9))
        )
        A = np.stack([np.ones_like(us), us], axis=1)
        pinv = np.linalg.pinv(A)
        cx = gx @ pinv.T
        cy = gy @ pinv.T
        g0 = np.stack([cx[:, 0], cy[:, 0]], axis=-1).reshape(vv.shape + (2,))
        g1 = np.stack([cx[:, 1], cy[:, 1]], axis=-1).reshape(vv.shape + (2,))
        return g0, g1

    @property
    def ground_homography(self) -> FloatArray:
        """3x3 map of observed pixels (u, v, 1) to vehicle-frame ground points (x, y, 1),
        homogeneous.

        The pinhole's ground intersection is linear in homogeneous coordinates: a ray
        ``(b, a, 1)`` (b = (u - cx)/f, a = (v - cy)/f) meets the ground at
        ``[fwd, left, w] = [h (cos p - a sin p), -h b, a cos p + sin p]``; yaw and mounting are
        a rigid motion, the monitor's perspective a homography: so is the product. Normalised
        so that w > 0 below the horizon.
        """
        f = self.focal_px
        cx, cy = self.principal_u_px, self.principal_v_px
        pitch = math.radians(self.pitch_deg)
        cp, sp = math.cos(pitch), math.sin(pitch)
        h = self.height_m
        kinv = np.array([[1.0 / f, 0.0, -cx / f], [0.0, 1.0 / f, -cy / f], [0.0, 0.0, 1.0]])
        pin = np.array([[0.0, -h * sp, h * cp], [-h, 0.0, 0.0], [0.0, cp, sp]])
        yaw = math.radians(self.yaw_deg)
        cyw, syw = math.cos(yaw), math.sin(yaw)
        mount = np.array([[cyw, -syw, self.forward_m], [syw, cyw, self.lateral_m], [0.0, 0.0, 1.0]])
        hom = self.homography_matrix
        g = np.eye(3) if hom is None else np.linalg.inv(hom)
        m = mount @ pin @ kinv @ g
        if m[2] @ np.array([self.principal_u_px, float(self.height_px), 1.0]) < 0:
            m = -m
        return np.asarray(m, dtype=np.float64)

    def row_ground(self, v: ArrayLike) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Exact ground of image rows v: ``ground(u) = (g0 + u g1) / (1 + c u)``: (g0, g1, c).

        c = 0 for a camera without a homography (the map along a row is then affine, `row_line`).
        Rows at or above the horizon give NaN.
        """
        vv = np.asarray(v, dtype=np.float64)
        m = self.ground_homography
        q = m[:, 1][None, :] * vv.reshape(-1, 1) + m[:, 2][None, :]  # (n, 3): the u = 0 point
        qw = q[:, 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            ok = qw > 1e-12
            qw = np.where(ok, qw, np.nan)
            g0 = q[:, :2] / qw[:, None]
            g1 = m[None, :2, 0] / qw[:, None]
            c = m[2, 0] / qw
        shape = vv.shape
        return g0.reshape(shape + (2,)), g1.reshape(shape + (2,)), c.reshape(shape)

    def metres_per_px(self, v: ArrayLike) -> FloatArray:
        """Ground distance [m] covered by one pixel step along image rows v (NaN above the
        horizon)."""
        _, g1 = self.row_line(v)
        return np.hypot(g1[..., 0], g1[..., 1])

    # -- ground -> pixel ----------------------------------------------------------------------
    def pixel_of_ground(self, x_m: ArrayLike, y_m: ArrayLike) -> tuple[FloatArray, FloatArray]:
        """Image point (u, v) of vehicle-frame ground point(s); NaN behind the camera."""
        x = np.asarray(x_m, dtype=np.float64) - self.forward_m
        y = np.asarray(y_m, dtype=np.float64) - self.lateral_m
        yaw = math.radians(self.yaw_deg)
        cy, sy = math.cos(yaw), math.sin(yaw)
        fwd = x * cy + y * sy
        left = -x * sy + y * cy
        pitch = math.radians(self.pitch_deg)
        cp, sp = math.cos(pitch), math.sin(pitch)
        h = self.height_m
        zc = fwd * cp + h * sp
        yc = -fwd * sp + h * cp
        f = self.focal_px
        with np.errstate(divide="ignore", invalid="ignore"):
            ok = zc > 1e-6
            zs = np.where(ok, zc, 1.0)
            u = np.where(ok, self.principal_u_px + f * (-left) / zs, np.nan)
            v = np.where(ok, self.principal_v_px + f * yc / zs, np.nan)
        return self.observed_of_ideal(u, v)

    def row_of_distance(self, distance_m: ArrayLike) -> FloatArray:
        """Image row (continuous) that sees the ground ``distance_m`` ahead of the camera, on its
        axis."""
        d = np.asarray(distance_m, dtype=np.float64)
        yaw = math.radians(self.yaw_deg)
        x = self.forward_m + d * math.cos(yaw)
        y = self.lateral_m + d * math.sin(yaw)
        return self.pixel_of_ground(x, y)[1]

    # -- construction -------------------------------------------------------------------------
    def scaled(self, width_px: int, height_px: int) -> CameraModel:
        """The same camera sampled at another resolution (a framegrabber set to another size)."""
        sx = width_px / self.width_px
        sy = height_px / self.height_px
        return replace(
            self,
            width_px=width_px,
            height_px=height_px,
            focal_length_px=None if self.focal_length_px is None else self.focal_length_px * sx,
            cx_px=None if self.cx_px is None else self.cx_px * sx,
            cy_px=None if self.cy_px is None else self.cy_px * sy,
        )

    @classmethod
    def from_toml(cls, path: str | Path, table: str = "camera") -> CameraModel:
        """Read the ``[camera]`` table (or ``table``) of a TOML file."""
        p = Path(path)
        try:
            data = tomllib.loads(p.read_text(encoding="utf-8"))
        except OSError as exc:
            raise PerceptionConfigError(f"{p}: cannot read camera config: {exc}") from exc
        except tomllib.TOMLDecodeError as exc:
            raise PerceptionConfigError(f"{p}: malformed TOML: {exc}") from exc
        section = data.get(table)
        if section is None:
            raise PerceptionConfigError(f"{p}: no [{table}] table")
        try:
            return cls.from_mapping(section)
        except PerceptionConfigError as exc:
            raise PerceptionConfigError(f"{p}: {exc}") from exc


def _apply(hom: FloatArray, u: FloatArray, v: FloatArray) -> tuple[FloatArray, FloatArray]:
    w = hom[2, 0] * u + hom[2, 1] * v + hom[2, 2]
    return (hom[0, 0] * u + hom[0, 1] * v + hom[0, 2]) / w, (
        hom[1, 0] * u + hom[1, 1] * v + hom[1, 2]
    ) / w


# -------------------------------------------------------------------------------------------
# Calibration from frames of a straight road


@dataclass(frozen=True)
class StraightRoadCalibration:
    """Result of `calibrate_straight_road`: the refined model and how well the data supported it."""

    camera: CameraModel
    vanishing_v_px: float
    vanishing_u_px: float
    n_lines: int
    residual_px: float
    """RMS distance of the line intersections from the common vanishing point [px]."""


def fit_image_line(rows_v: ArrayLike, cols_u: ArrayLike) -> tuple[float, float]:
    """Least-squares line ``u = a + b * v`` through image points (one mark's trace)."""
    v = np.asarray(rows_v, dtype=np.float64)
    u = np.asarray(cols_u, dtype=np.float64)
    ok = np.isfinite(v) & np.isfinite(u)
    if np.count_nonzero(ok) < 2 or np.ptp(v[ok]) <= 0:
        raise PerceptionConfigError("a mark trace needs at least two points on different rows")
    b, a = np.polyfit(v[ok], u[ok], 1)
    return float(a), float(b)


def calibrate_straight_road(
    frames: Sequence[Sequence[tuple[float, float]]],
    mark_spacing_m: float,
    base: CameraModel,
) -> StraightRoadCalibration:
    """Pitch and height from image lines of parallel marks on a straight, flat road.

    ``frames``: for every frame, the image lines ``u = a + b v`` of the visible marks, ordered
    left to right, of marks ``mark_spacing_m`` apart on the ground (e.g. an edge line and the
    centre line: lane width minus nothing — both measured mark centre to mark centre).

    Parallel ground lines meet at the vanishing point on the horizon, whatever the vehicle's
    offset or heading, so the horizon row gives the pitch: ``tan(pitch) = (cy - v_h) / f``. The
    image distance of two neighbouring marks grows linearly with the row,
    ``du/dv = spacing * cos(pitch) / (height * cos(heading))``, which gives the height (the
    heading error of a vehicle driving a straight road is small and averages out over frames).
    The focal length and principal point stay as configured (they come from the lens).
    """
    if mark_spacing_m <= 0:
        raise PerceptionConfigError(f"mark_spacing_m must be > 0, got {mark_spacing_m}")
    points: list[tuple[float, float]] = []
    slopes: list[float] = []
    n_lines = 0
    for lines in frames:
        arr = np.asarray(lines, dtype=np.float64).reshape(-1, 2)
        n_lines += len(arr)
        for i in range(len(arr)):
            for j in range(i + 1, len(arr)):
                (a1, b1), (a2, b2) = arr[i], arr[j]
                if abs(b1 - b2) < 1e-6:
                    continue
                v = (a2 - a1) / (b1 - b2)
                points.append((a1 + b1 * v, v))
        # neighbouring marks: slope of the gap between them per image row
        for i in range(len(arr) - 1):
            slopes.append(float(arr[i + 1, 1] - arr[i, 1]))
    if len(points) < 1 or not slopes:
        raise PerceptionConfigError("calibration needs frames with at least two visible marks")
    pts = np.asarray(points)
    med = np.median(pts, axis=0)
    resid = np.hypot(pts[:, 0] - med[0], pts[:, 1] - med[1])
    keep = resid <= max(3.0 * np.median(resid), 1.0)
    vp = pts[keep].mean(axis=0)
    f = base.focal_px
    pitch = math.atan2(base.principal_v_px - vp[1], f)
    slope = float(np.median(slopes))
    if slope <= 0:
        raise PerceptionConfigError("the mark lines do not diverge towards the image bottom")
    height = mark_spacing_m * math.cos(pitch) / slope
    # the vanishing point's column gives the camera yaw relative to the road direction; only a
    # mean over frames of straight driving separates it from the heading error: kept as configured
    cam = replace(base, pitch_deg=math.degrees(pitch), height_m=height)
    rms = float(np.sqrt(np.mean(resid[keep] ** 2)))
    return StraightRoadCalibration(cam, float(vp[1]), float(vp[0]), n_lines, rms)
