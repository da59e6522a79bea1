"""Road courses: a smooth centreline with real widths and marks, Frenet conversions, generators.

A road is stored as its centreline sampled densely in arc length ``s`` [m]: position (x, y) [m],
heading theta [rad] and curvature kappa [1/m] (positive = turning left). Everything else (marks,
Frenet conversions, the camera's ground truth) is derived from these samples.

Frenet frame: ``(s, d)`` = (station along the centreline, lateral offset), ``d`` positive to the
LEFT of the driving direction. ``to_world(s, d)`` and ``to_frenet(x, y)`` are inverse to each other
for points closer to the centreline than the local radius of curvature.

Track file format (TOML), documented here because it is the user's interface::

    [track]
    name = "gentle"          # optional, defaults to the file stem
    closed = true            # a circuit: the centreline must close on itself
    lane_width_m = 3.0       # the road has two lanes; road width = 2 * lane_width_m
    start_s_m = 0.0          # optional: where episodes start

    [marks]                  # optional, these are the defaults
    width_m = 0.15           # width of every painted mark
    dash_m = 3.0             # dashed centre mark: painted length ...
    gap_m = 6.0              # ... and gap length

    # The centreline, in exactly one of three ways:
    # 1. segments, chained from (x0_m, y0_m, heading0_rad) (all optional, default 0):
    [[segment]]
    kind = "straight"        # length_m
    length_m = 60.0
    [[segment]]
    kind = "arc"             # length_m and radius_m (positive = left turn, negative = right)
    length_m = 62.8
    radius_m = 40.0
    [[segment]]
    kind = "clothoid"        # length_m, curvature linear from curvature_start_1pm
                             # to curvature_end_1pm
    length_m = 20.0
    curvature_start_1pm = 0.0
    curvature_end_1pm = 0.025
    # 2. control points of a (periodic, when closed) cubic spline:
    [centreline]
    points_m = [[0.0, 0.0], [100.0, 0.0], [100.0, 80.0], [0.0, 80.0]]
    # 3. the seeded procedural generator:
    [generator]
    seed = 7
    length_m = 600.0
    max_curvature_1pm = 0.04
    max_curvature_rate_1pm2 = 0.004
"""

from __future__ import annotations

import math
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any, ClassVar

import numpy as np
from numpy.typing import NDArray
from scipy.interpolate import CubicSpline
from scipy.spatial import cKDTree

from common.config import Config, setting
from common.config_fields import named_problem, shown
from simulator_pc.errors import ConfigError, TrackFileError

FloatArray = NDArray[np.float64]

#: Arc-length spacing of the stored centreline samples [m]. The chord error at the tightest
#: built-in radius (20 m) is ds^2 / (8 R) = 0.4 mm, far below a pixel.
SAMPLE_SPACING_M = 0.25

BUILTIN_TRACKS = ("gentle", "mixed", "twisty")

#: Longest course [m], and so longest segment, a track file or the generator may ask for:
#: 100 km is 400,000 centreline samples (a few MB); far beyond it a typo like ``length_m = 1e12``
#: would try to allocate terabytes.
MAX_TRACK_LENGTH_M = 100_000.0


@dataclass(frozen=True)
class MarkSpec:
    """The painted marks of a road: two solid edge lines and a dashed centre line."""

    width_m: float = 0.15
    dash_m: float = 3.0
    gap_m: float = 6.0

    def __post_init__(self) -> None:
        if not (0.01 <= self.width_m <= 1.0):
            raise ValueError(f"mark width_m must be in [0.01, 1.0], got {self.width_m}")
        if self.dash_m <= 0 or self.gap_m < 0:
            raise ValueError(f"dash_m must be > 0 and gap_m >= 0, got {self.dash_m}, {self.gap_m}")

    @property
    def period_m(self) -> float:
        """Length of one dash plus one gap [m]."""
        return self.dash_m + self.gap_m


@dataclass(frozen=True)
class Mark:
    """One painted line: its centre offset ``d_m`` from the road centreline and whether dashed."""

    name: str
    d_m: float
    width_m: float
    dashed: bool

    @property
    def left_edge_d_m(self) -> float:
        return self.d_m + self.width_m / 2

    @property
    def right_edge_d_m(self) -> float:
        return self.d_m - self.width_m / 2


class Road:
    """A road course: centreline samples, widths and marks, with Frenet conversions."""

    def __init__(
        self,
        s: FloatArray,
        x: FloatArray,
        y: FloatArray,
        theta: FloatArray,
        kappa: FloatArray,
        *,
        closed: bool,
        lane_width_m: float = 3.0,
        marks: MarkSpec | None = None,
        name: str = "road",
        start_s_m: float = 0.0,
    ) -> None:
        n = len(s)
        if n < 4 or not all(len(a) == n for a in (x, y, theta, kappa)):
            raise ValueError("a road needs at least 4 consistent centreline samples")
        if not (1.5 <= lane_width_m <= 10.0):
            raise ValueError(f"lane_width_m must be in [1.5, 10], got {lane_width_m}")
        self.s = np.asarray(s, dtype=np.float64)
        self.x = np.asarray(x, dtype=np.float64)
        self.y = np.asarray(y, dtype=np.float64)
        self.theta = np.unwrap(np.asarray(theta, dtype=np.float64))
        self.kappa = np.asarray(kappa, dtype=np.float64)
        self.closed = closed
        self.lane_width_m = float(lane_width_m)
        self.mark_spec = marks or MarkSpec()
        self.name = name
        self.start_s_m = float(start_s_m)
        self._tree = cKDTree(np.column_stack([self.x, self.y]))
        spacing = np.diff(self.s)
        if not np.allclose(spacing, spacing[0], rtol=1e-6, atol=1e-9):
            raise ValueError("centreline samples must be equally spaced in s")
        self._ds = float(spacing[0])
        # Python-float copies for the scalar hot path (`centreline_at`, once or more per step)
        self._xl, self._yl, self._tl = self.x.tolist(), self.y.tolist(), self.theta.tolist()
        self._sl = self.s.tolist()
        self._length = float(self.s[-1])
        self._last = n - 2
        #: Per sample [x, y, cos theta, sin theta, 1], and the steps to the next sample: the
        #: camera interpolates whole rows of it at once (a point at offset d is linear in the row).
        self.centreline_table = np.column_stack(
            [self.x, self.y, np.cos(self.theta), np.sin(self.theta), np.ones(n)]
        )
        self.centreline_steps = np.diff(self.centreline_table, axis=0)

    # -- geometry ---------------------------------------------------------------------------
    @property
    def length_m(self) -> float:
        return float(self.s[-1])

    @property
    def ds_m(self) -> float:
        """Spacing of the centreline samples in s [m]."""
        return self._ds

    @property
    def width_m(self) -> float:
        """Road width from edge to edge [m]: two lanes."""
        return 2.0 * self.lane_width_m

    @property
    def half_width_m(self) -> float:
        return self.lane_width_m

    @property
    def marks(self) -> tuple[Mark, Mark, Mark]:
        """Left edge, centre (dashed), right edge; edge lines are painted inside the road."""
        w = self.mark_spec.width_m
        h = self.half_width_m
        return (
            Mark("left", h - w / 2, w, False),
            Mark("centre", 0.0, w, True),
            Mark("right", -h + w / 2, w, False),
        )

    @property
    def max_abs_curvature_1pm(self) -> float:
        return float(np.max(np.abs(self.kappa)))

    def wrap_s(self, s: FloatArray | float) -> FloatArray:
        """Station into [0, length) on a circuit; clipped to [0, length] on an open road."""
        s_arr = np.asarray(s, dtype=np.float64)
        if self.closed:
            return np.mod(s_arr, self.length_m)
        return np.clip(s_arr, 0.0, self.length_m)

    def _interp(self, s: FloatArray, values: FloatArray) -> FloatArray:
        return np.interp(self.wrap_s(s), self.s, values)

    def heading_at(self, s: FloatArray | float) -> FloatArray:
        """Road heading [rad] at station s (unwrapped along the course)."""
        s_arr = np.asarray(s, dtype=np.float64)
        th = self._interp(s_arr, self.theta)
        if self.closed:
            # heading accumulates 2*pi per lap; keep the value continuous for s beyond a lap
            laps = np.floor(s_arr / self.length_m)
            th = th + laps * (self.theta[-1] - self.theta[0])
        return th

    def curvature_at(self, s: FloatArray | float) -> FloatArray:
        return self._interp(np.asarray(s, dtype=np.float64), self.kappa)

    def to_world(
        self, s: FloatArray | float, d: FloatArray | float
    ) -> tuple[FloatArray, FloatArray]:
        """Frenet (s, d) -> world (x, y)."""
        s_arr = np.asarray(s, dtype=np.float64)
        d_arr = np.asarray(d, dtype=np.float64)
        sw = self.wrap_s(s_arr)
        cx = np.interp(sw, self.s, self.x)
        cy = np.interp(sw, self.s, self.y)
        th = np.interp(sw, self.s, self.theta)
        return cx - d_arr * np.sin(th), cy + d_arr * np.cos(th)

    def to_frenet(
        self, x: FloatArray | float, y: FloatArray | float
    ) -> tuple[FloatArray, FloatArray]:
        """World (x, y) -> Frenet (s, d) by the nearest centreline sample and two refinements."""
        px = np.atleast_1d(np.asarray(x, dtype=np.float64))
        py = np.atleast_1d(np.asarray(y, dtype=np.float64))
        _, idx = self._tree.query(np.column_stack([px, py]))
        s = self.s[idx].copy()
        for _ in range(2):
            sw = self.wrap_s(s)
            cx = np.interp(sw, self.s, self.x)
            cy = np.interp(sw, self.s, self.y)
            th = np.interp(sw, self.s, self.theta)
            ex, ey = px - cx, py - cy
            s = sw + ex * np.cos(th) + ey * np.sin(th)
        s = self.wrap_s(s)
        cx = np.interp(s, self.s, self.x)
        cy = np.interp(s, self.s, self.y)
        th = np.interp(s, self.s, self.theta)
        d = -(px - cx) * np.sin(th) + (py - cy) * np.cos(th)
        if np.ndim(x) == 0 and np.ndim(y) == 0:
            return s[0], d[0]
        return s, d

    def centreline_at(self, s: float) -> tuple[float, float, float]:
        """Centreline (x, y, theta) at one station s by linear interpolation: scalar and fast."""
        s = s % self._length if self.closed else min(max(s, 0.0), self._length)
        i = min(int(s / self._ds), self._last)
        f = (s - self._sl[i]) / self._ds
        x0, y0, t0 = self._xl[i], self._yl[i], self._tl[i]
        return (
            x0 + f * (self._xl[i + 1] - x0),
            y0 + f * (self._yl[i + 1] - y0),
            t0 + f * (self._tl[i + 1] - t0),
        )

    def to_frenet_near(self, x: float, y: float, s_hint: float) -> tuple[float, float]:
        """World -> Frenet for a point known to be near station ``s_hint`` (a tracked vehicle).

        Three projections onto the local tangent from the hint; falls back to the global
        search (`to_frenet`) when the point is far from where the hint says.
        """
        s = s_hint
        for _ in range(3):
            cx, cy, th = self.centreline_at(s)
            c, sn = math.cos(th), math.sin(th)
            ds = (x - cx) * c + (y - cy) * sn
            s += ds
            if abs(ds) < 1e-7:
                break
        cx, cy, th = self.centreline_at(s)
        d = -(x - cx) * math.sin(th) + (y - cy) * math.cos(th)
        if abs(s - s_hint) > 10.0 or abs(d) > 2.0 * self.width_m:
            s2, d2 = self.to_frenet(x, y)
            return float(s2), float(d2)
        # the scalar form of wrap_s (same floored modulo as np.mod)
        return float(s % self._length if self.closed else min(max(s, 0.0), self._length)), float(d)

    def heading_error(self, s: float, yaw_rad: float) -> float:
        """Vehicle yaw minus road heading at s, wrapped to (-pi, pi]; positive = pointing left."""
        e = yaw_rad - self.centreline_at(s)[2]
        return float(math.atan2(math.sin(e), math.cos(e)))

    def progress(self, s_from: float, s_to: float) -> float:
        """Signed distance travelled along the road from s_from to s_to, across the seam."""
        ds = s_to - s_from
        if self.closed:
            L = self.length_m
            ds = (ds + L / 2) % L - L / 2
        return ds

    def is_dash(self, s: FloatArray | float) -> NDArray[np.bool_]:
        """True where the dashed centre mark is painted at station s."""
        phase = np.mod(np.asarray(s, dtype=np.float64), self.mark_spec.period_m)
        return phase < self.mark_spec.dash_m

    # -- construction -----------------------------------------------------------------------
    @classmethod
    def from_curvature(
        cls,
        kappa: FloatArray,
        *,
        ds: float = SAMPLE_SPACING_M,
        x0: float = 0.0,
        y0: float = 0.0,
        theta0: float = 0.0,
        closed: bool = False,
        **kwargs: Any,
    ) -> Road:
        """Integrate a curvature profile (samples every ``ds`` metres) into a centreline.

        Heading is integrated with the trapezoid rule and position with the heading at mid-step,
        exact for arcs up to O(ds^3).
        """
        kappa = np.asarray(kappa, dtype=np.float64)
        n = len(kappa)
        s = np.arange(n) * ds
        theta = theta0 + np.concatenate([[0.0], np.cumsum((kappa[1:] + kappa[:-1]) / 2 * ds)])
        mid = (theta[1:] + theta[:-1]) / 2
        # chord length of an arc of length ds with heading change dth: ds * sinc(dth/2)
        dth = np.diff(theta)
        chord: FloatArray = ds * np.sinc(dth / (2 * np.pi)).astype(np.float64)
        x = x0 + np.concatenate([[0.0], np.cumsum(chord * np.cos(mid))])
        y = y0 + np.concatenate([[0.0], np.cumsum(chord * np.sin(mid))])
        if closed:
            # Segment lengths are rounded to whole samples: spread the small closure residual
            # (checked by the caller) linearly along the lap so the circuit closes exactly.
            frac = s / s[-1]
            x = x - (x[-1] - x[0]) * frac
            y = y - (y[-1] - y[0]) * frac
            turn = theta[-1] - theta[0]
            theta = theta - (turn - 2 * np.pi * np.sign(turn)) * frac
        s64 = np.asarray(s, dtype=np.float64)
        return cls(s64, x, y, np.asarray(theta, dtype=np.float64), kappa, closed=closed, **kwargs)

    @classmethod
    def from_points(
        cls, points: FloatArray, *, closed: bool, ds: float = SAMPLE_SPACING_M, **kwargs: Any
    ) -> Road:
        """A cubic spline through control points (periodic when closed), resampled by arc length."""
        pts = np.asarray(points, dtype=np.float64)
        if pts.ndim != 2 or pts.shape[1] != 2 or len(pts) < (3 if closed else 2):
            raise ValueError("control points must be an (n, 2) array with n >= 3 (closed) or 2")
        if closed:
            pts = np.vstack([pts, pts[:1]])
        seg = np.hypot(*np.diff(pts, axis=0).T)
        if np.any(seg < 1e-6):
            raise ValueError("control points must be distinct")
        u = np.concatenate([[0.0], np.cumsum(seg)])
        spline = CubicSpline(u, pts, bc_type="periodic" if closed else "natural")
        # fine parameter grid, then resample uniformly in true arc length
        uf = np.linspace(0.0, u[-1], max(200, int(u[-1] / ds * 4)))
        d1 = spline(uf, 1)
        speed = np.hypot(d1[:, 0], d1[:, 1])
        arc = np.concatenate([[0.0], np.cumsum((speed[1:] + speed[:-1]) / 2 * np.diff(uf))])
        n = max(8, int(round(arc[-1] / ds)))
        s = np.linspace(0.0, arc[-1], n + 1)
        us = np.interp(s, arc, uf)
        p = spline(us)
        d1 = spline(us, 1)
        d2 = spline(us, 2)
        theta = np.unwrap(np.arctan2(d1[:, 1], d1[:, 0]))
        kappa = (d1[:, 0] * d2[:, 1] - d1[:, 1] * d2[:, 0]) / np.hypot(d1[:, 0], d1[:, 1]) ** 3
        return cls(s, p[:, 0], p[:, 1], theta, kappa, closed=closed, **kwargs)


# -- generators -----------------------------------------------------------------------------
@dataclass(frozen=True)
class GeneratorConfig(Config):
    """Limits of the seeded procedural generator."""

    section: ClassVar[str] = "generator"
    error: ClassVar[type[Exception]] = ConfigError

    seed: int = 0
    length_m: float = setting(600.0, ge=50.0, le=MAX_TRACK_LENGTH_M)
    max_curvature_1pm: float = setting(0.04, gt=0.0, le=0.2)
    max_curvature_rate_1pm2: float = setting(0.004, gt=0.0)
    closed: bool = True


def generate_road(config: GeneratorConfig, **kwargs: Any) -> Road:
    """A seeded random course within curvature and curvature-rate limits.

    Open roads integrate a random, rate-limited curvature profile (a chain of clothoids).
    Circuits place control points on a randomly perturbed circle whose circumference is the
    wanted length and fit a periodic spline; the radius perturbation is shrunk until the
    curvature and curvature-rate limits hold, so the result always honours them.
    """
    rng = np.random.default_rng(config.seed)
    if not config.closed:
        ds = SAMPLE_SPACING_M
        n = int(config.length_m / ds) + 1
        kappa = np.zeros(n)
        target = 0.0
        k = 0.0
        for i in range(1, n):
            if rng.random() < ds / 40.0:  # a new target curvature every ~40 m
                target = rng.uniform(-1, 1) * config.max_curvature_1pm
            step = config.max_curvature_rate_1pm2 * ds
            k = k + float(np.clip(target - k, -step, step))
            kappa[i] = k
        return Road.from_curvature(kappa, ds=ds, closed=False, **kwargs)

    n_pts = max(8, int(config.length_m / 35.0))
    base_r = config.length_m / (2 * np.pi)
    angles = np.linspace(0, 2 * np.pi, n_pts, endpoint=False)
    jitter_a = rng.uniform(-0.3, 0.3, n_pts) * (2 * np.pi / n_pts)
    bumps = rng.uniform(-1, 1, n_pts)
    for amp in np.linspace(0.45, 0.0, 19):
        radii = base_r * (1 + amp * bumps)
        a = angles + jitter_a * (amp > 0)
        pts = np.column_stack([radii * np.cos(a), radii * np.sin(a)])
        road = Road.from_points(pts, closed=True, **kwargs)
        rate = np.max(np.abs(np.diff(road.kappa))) / SAMPLE_SPACING_M
        if (
            road.max_abs_curvature_1pm <= config.max_curvature_1pm
            and rate <= config.max_curvature_rate_1pm2
        ):
            return road
    raise ValueError(
        f"no circuit of length {config.length_m} m fits max curvature "
        f"{config.max_curvature_1pm} 1/m (a circle needs {1 / base_r:.4f} 1/m)"
    )


# -- track files ----------------------------------------------------------------------------
def _field(table: Any, key: str, path: Path, where: str, kind: Any, default: Any = ...) -> Any:
    """``table[key]`` checked against ``kind`` (`common.config_fields` rules: a float field takes
    an integer too, only finite values, a bool field only true/false); integers come back as
    floats for float fields."""
    if not isinstance(table, dict):
        raise TrackFileError(
            f"{path}: field '{where.rstrip('.')}' must be a table, got {shown(table)}"
        )
    if key not in table:
        if default is ...:
            raise TrackFileError(f"{path}: field '{where}{key}' is missing")
        return default
    value = table[key]
    problem = named_problem(value, kind, f"{where}{key}")
    if problem is not None:
        raise TrackFileError(f"{path}: field '{problem[0]}': {problem[1]}")
    return float(value) if kind is float else value


_SEGMENT_KEYS: dict[str, frozenset[str]] = {
    "straight": frozenset({"kind", "length_m"}),
    "arc": frozenset({"kind", "length_m", "radius_m"}),
    "clothoid": frozenset({"kind", "length_m", "curvature_start_1pm", "curvature_end_1pm"}),
}
_TABLE_KEYS: dict[str, frozenset[str]] = {
    "": frozenset({"track", "marks", "segment", "centreline", "generator"}),
    "track.": frozenset(
        {"name", "closed", "lane_width_m", "start_s_m", "x0_m", "y0_m", "heading0_rad"}
    ),
    "marks.": frozenset({"width_m", "dash_m", "gap_m"}),
    "centreline.": frozenset({"points_m"}),
    "generator.": frozenset({"seed", "length_m", "max_curvature_1pm", "max_curvature_rate_1pm2"}),
}


def _no_unknown(table: Mapping[str, Any], allowed: frozenset[str], path: Path, where: str) -> None:
    """A misspelt key would silently fall back to a default: name it instead."""
    unknown = sorted(str(k) for k in table if k not in allowed)
    if unknown:
        raise TrackFileError(
            f"{path}: unknown field(s) {', '.join(repr(where + k) for k in unknown)}; "
            f"known here: {', '.join(sorted(allowed))}"
        )


def _segments_to_curvature(segments: list[Any], path: Path) -> FloatArray:
    ds = SAMPLE_SPACING_M
    parts: list[FloatArray] = [np.zeros(1)]
    total = 0.0
    for i, seg in enumerate(segments):
        where = f"segment[{i}]."
        if not isinstance(seg, dict):
            raise TrackFileError(f"{path}: field 'segment[{i}]' must be a table")
        kind = _field(seg, "kind", path, where, str)
        if kind in _SEGMENT_KEYS:
            _no_unknown(seg, _SEGMENT_KEYS[kind], path, where)
        length = _field(seg, "length_m", path, where, float)
        if not (0 < length <= MAX_TRACK_LENGTH_M):
            raise TrackFileError(
                f"{path}: field '{where}length_m' must be > 0 and "
                f"<= {MAX_TRACK_LENGTH_M:.0f} m, got {length}"
            )
        total += length
        if total > MAX_TRACK_LENGTH_M:
            raise TrackFileError(
                f"{path}: field '{where}length_m': the segments add up to more than "
                f"{MAX_TRACK_LENGTH_M:.0f} m"
            )
        n = max(1, int(round(length / ds)))
        if kind == "straight":
            k = np.zeros(n)
        elif kind == "arc":
            radius = _field(seg, "radius_m", path, where, float)
            if abs(radius) < 5.0:
                raise TrackFileError(
                    f"{path}: field '{where}radius_m' must satisfy |radius| >= 5 m, got {radius}"
                )
            k = np.full(n, 1.0 / radius)
        elif kind == "clothoid":
            k0 = _field(seg, "curvature_start_1pm", path, where, float)
            k1 = _field(seg, "curvature_end_1pm", path, where, float)
            if max(abs(k0), abs(k1)) > 0.2:
                raise TrackFileError(f"{path}: field '{where}curvature_*_1pm' must be within ±0.2")
            k = np.linspace(k0, k1, n + 1)[1:]
        else:
            raise TrackFileError(
                f"{path}: field '{where}kind' must be straight, arc or clothoid, got {kind!r}"
            )
        parts.append(k)
    return np.concatenate(parts)


def parse_track(data: dict[str, Any], path: Path) -> Road:
    """Build a road from the parsed TOML of a track file (see the module docstring)."""
    road = _parse_track(data, path)
    if not (0.0 <= road.start_s_m <= road.length_m):
        raise TrackFileError(
            f"{path}: field 'track.start_s_m' must be in [0, {road.length_m:.1f}] "
            f"(the course length), got {road.start_s_m}"
        )
    return road


def _parse_track(data: dict[str, Any], path: Path) -> Road:
    track = data.get("track")
    if not isinstance(track, dict):
        raise TrackFileError(f"{path}: table '[track]' is missing")
    _no_unknown(data, _TABLE_KEYS[""], path, "")
    _no_unknown(track, _TABLE_KEYS["track."], path, "track.")
    closed = _field(track, "closed", path, "track.", bool)
    lane_width = _field(track, "lane_width_m", path, "track.", float, 3.0)
    if not (1.5 <= lane_width <= 10.0):
        raise TrackFileError(
            f"{path}: field 'track.lane_width_m' must be in [1.5, 10], got {lane_width}"
        )
    name = _field(track, "name", path, "track.", str, path.stem)
    start_s = _field(track, "start_s_m", path, "track.", float, 0.0)
    marks_t = data.get("marks", {})
    if not isinstance(marks_t, dict):
        raise TrackFileError(f"{path}: field 'marks' must be a table")
    _no_unknown(marks_t, _TABLE_KEYS["marks."], path, "marks.")
    try:
        marks = MarkSpec(
            width_m=_field(marks_t, "width_m", path, "marks.", float, 0.15),
            dash_m=_field(marks_t, "dash_m", path, "marks.", float, 3.0),
            gap_m=_field(marks_t, "gap_m", path, "marks.", float, 6.0),
        )
    except ValueError as exc:
        raise TrackFileError(f"{path}: table 'marks': {exc}") from exc
    kw: dict[str, Any] = {
        "lane_width_m": lane_width,
        "marks": marks,
        "name": name,
        "start_s_m": start_s,
    }
    ways = [k for k in ("segment", "centreline", "generator") if k in data]
    if len(ways) != 1:
        raise TrackFileError(
            f"{path}: give the centreline exactly one way "
            f"([[segment]], [centreline] or [generator]), got {ways or 'none'}"
        )
    way = ways[0]
    if way == "segment":
        segs = data["segment"]
        if not isinstance(segs, list) or not segs:
            raise TrackFileError(f"{path}: field 'segment' must be a non-empty array of tables")
        kappa = _segments_to_curvature(segs, path)
        raw = Road.from_curvature(kappa, closed=False)
        if closed:
            gap = math.hypot(raw.x[-1] - raw.x[0], raw.y[-1] - raw.y[0])
            turn = raw.theta[-1] - raw.theta[0]
            if gap > 0.5 or abs(abs(turn) - 2 * math.pi) > 0.02:
                raise TrackFileError(
                    f"{path}: field 'segment': a closed track must end where it starts "
                    f"(position gap {gap:.2f} m, total turn {math.degrees(turn):.1f} deg)"
                )
        return Road.from_curvature(
            kappa,
            x0=_field(track, "x0_m", path, "track.", float, 0.0),
            y0=_field(track, "y0_m", path, "track.", float, 0.0),
            theta0=_field(track, "heading0_rad", path, "track.", float, 0.0),
            closed=closed,
            **kw,
        )
    if way == "centreline":
        cl = data["centreline"]
        if isinstance(cl, dict):  # a non-table is named by _field below
            _no_unknown(cl, _TABLE_KEYS["centreline."], path, "centreline.")
        pts = _field(cl, "points_m", path, "centreline.", list[list[float]])
        try:
            arr = np.asarray(pts, dtype=np.float64)
        except (ValueError, TypeError) as exc:
            raise TrackFileError(
                f"{path}: field 'centreline.points_m': must be [x, y] pairs of numbers: {exc}"
            ) from exc
        if not np.all(np.isfinite(arr)):
            raise TrackFileError(
                f"{path}: field 'centreline.points_m': every coordinate must be a finite number"
            )
        if arr.ndim == 2 and arr.shape[1] == 2 and len(arr) > 1:
            polyline = float(
                np.sum(np.hypot(*np.diff(np.vstack([arr, arr[:1]]) if closed else arr, axis=0).T))
            )
            if polyline > MAX_TRACK_LENGTH_M:
                raise TrackFileError(
                    f"{path}: field 'centreline.points_m': the points span {polyline:.0f} m, "
                    f"more than {MAX_TRACK_LENGTH_M:.0f} m"
                )
        try:
            return Road.from_points(arr, closed=closed, **kw)
        except (ValueError, TypeError) as exc:
            raise TrackFileError(f"{path}: field 'centreline.points_m': {exc}") from exc
    gen = data["generator"]
    if not isinstance(gen, dict):
        raise TrackFileError(f"{path}: field 'generator' must be a table")
    _no_unknown(gen, _TABLE_KEYS["generator."], path, "generator.")
    try:
        cfg = GeneratorConfig(
            seed=_field(gen, "seed", path, "generator.", int, 0),
            length_m=_field(gen, "length_m", path, "generator.", float, 600.0),
            max_curvature_1pm=_field(gen, "max_curvature_1pm", path, "generator.", float, 0.04),
            max_curvature_rate_1pm2=_field(
                gen, "max_curvature_rate_1pm2", path, "generator.", float, 0.004
            ),
            closed=closed,
        )
        return generate_road(cfg, **kw)
    except ConfigError as exc:
        raise TrackFileError(f"{path}: {exc}") from exc
    except ValueError as exc:
        raise TrackFileError(f"{path}: table 'generator': {exc}") from exc


def load_track(path: str | Path) -> Road:
    """Read a TOML track file; any problem raises `TrackFileError` naming file, field and
    problem."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise TrackFileError(f"{p}: cannot read track file: {exc}") from exc
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise TrackFileError(f"{p}: not valid TOML: {exc}") from exc
    return parse_track(data, p)


def builtin_track(name: str) -> Road:
    """One of the built-in courses of rising difficulty: gentle, mixed, twisty."""
    if name not in BUILTIN_TRACKS:
        raise TrackFileError(
            f"unknown built-in track {name!r}; choose one of {', '.join(BUILTIN_TRACKS)}"
        )
    ref = resources.files("simulator_pc").joinpath("tracks", f"{name}.toml")
    with resources.as_file(ref) as p:
        return load_track(p)


def resolve_track(spec: str) -> Road:
    """A built-in name or a path to a track file."""
    if spec in BUILTIN_TRACKS:
        return builtin_track(spec)
    return load_track(spec)
