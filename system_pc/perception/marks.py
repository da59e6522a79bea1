"""Road-mark extraction with edge operators, guided by a learned statistical database (paper §4).

The paper's System-PC finds the road marks "with edge operators" helped by "a self-created
statistical database storing the conditional probabilities of road mark positions", which makes
the extraction "faster and more reliable". This module is that part.

1. **Scan rows.** Marks are searched only on a few configurable image rows (`MarkConfig`: by
   ground distance ahead of the camera, or explicit rows), of one field of an interlaced picture
   (the analog link's two fields are 20-40 ms apart). The camera model says how wide a mark is
   on each row and where a row lies on the ground.
2. **Edge operators** (`find_candidates`). A mark is a bright stripe between a rising and a
   falling edge: two box-mean edge operators one mark-width apart, taking the smaller of the two
   contrasts (a step from asphalt to grass has only one edge), thresholded against the row's
   own robust noise level and brightness (so gain/offset drift, vignetting and flicker cancel).
   Each stripe's edges are then located to sub-pixel precision with a box derivative and a
   parabola through its peak; the mark's position is the middle of its edges. A mark cut by
   the image border is not measured.
3. **Road model** (`lane_model`): the marks' ground points are fitted with three concentric
   mark curves (offset d, heading psi, a piecewise-linear curvature profile), robustly.
4. **The statistical database** (`MarkStatistics`), learned online from confident frames:
   per mark and scan row, P(column) (prior), P(column | the mark on the scan row below)
   (vertical) and P(column | the column the previous frame's road model predicts) (temporal).
   The *guided search* (`MarkDetector._track`) evaluates the stripe operator only inside each
   mark's most probable window of the temporal distribution, accepts a weaker mark there (the
   database vouches for the place), drops picks improbable given the row below, and refits the
   road from the previous frame's. Only when that fails — or right after a jump — comes the
   *full search*: every stripe of every row votes in a Hough space of the road model
   (`lane_model.hough_hypotheses`), the hypotheses (and their label-shifted twins: one line
   could be any of the three marks) are refined and scored on positive and negative evidence (a
   solid edge line the model puts in view must be seen, the dashed centre need not), with the
   learned prior breaking ties between labellings.

``search="tracking"`` runs the guided search with fixed windows and no database, ``"full"`` the
full search on every frame: the baselines against which the database is measured
(`bench/perception_accuracy.py`). The statistics persist with the knowledge base through
`MarkStatistics.to_arrays()` / `from_arrays()`.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, fields
from typing import Any

import numpy as np
from numpy.typing import NDArray

from system_pc.errors import KnowledgeError, PerceptionConfigError, PerceptionInputError
from system_pc.perception import kernels
from system_pc.perception.camera_model import CameraModel
from system_pc.perception.lane_model import (
    CurvatureProfile,
    HoughGrid,
    LaneFit,
    LaneGeometry,
    RowPredictor,
    _kernel_array,
    fit_gated,
    fit_lane,
    hough_hypotheses,
    predict_columns,
)

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]
BoolArray = NDArray[np.bool_]

N_MARKS = 3
STATISTICS_SCHEMA = 1
SEARCH_MODES = ("statistics", "tracking", "full")


@dataclass(frozen=True)
class MarkConfig:
    """Settings of the mark search. Distances in metres ahead of the camera, sizes in pixels.

    - ``near_m`` / ``far_m`` / ``n_rows``: scan rows evenly spaced in the image between the rows
      that see the ground ``near_m`` and ``far_m`` ahead (ignored when ``rows_px`` is given).
    - ``rows_px``: explicit scan rows (image row indices), any order.
    - ``band_rows``: image lines averaged per scan row (odd). 1 by default: a mark crossing the
      row at a slant is smeared by averaging, which costs more precision than the noise it saves.
    - ``field``: ``"even"`` / ``"odd"``: scan only rows of that field, ``"both"``: any row. An
      interlaced capture combines two fields 20 ms apart (the analog link's "combing" takes the
      even lines from the current frame and the odd ones from the previous): one field gives
      one instant.
    - ``window_threshold_ratio``: inside a window of the guided search a candidate needs only
      this fraction of the full threshold (the database says where to look, so a weaker mark
      can be trusted there: the main reason the guided search finds more in noise).
    - ``threshold_sigma``: an edge must exceed this many robust noise sigmas of its row ...
    - ``min_contrast_rel``: ... and this fraction of the row's median brightness.
    - ``max_candidates_per_row``: the strongest edge pairs kept per row (bounds the work on noise).
    - ``sigma_px``: assumed 1-sigma column error of a detection (weights of the fit).
    - ``model_error_m``: lateral error of the road model 10 m ahead [m], growing with the square
      of the distance (weights far rows down: they mostly inform the curvature).
    - ``motion_prior``: while tracking, the fit also has a prior on offset and heading: the
      previous frame's, moved by the distance travelled (offset += s sin(psi), heading -=
      curvature s), with spreads ``offset_step_std_m`` and ``heading_step_std_rad`` for what the
      unknown steering did in one frame. A Kalman-style blend of frames: the analog link's
      per-frame picture wander averages out. Only when the distance travelled is known (without
      odometry the offset's motion is unknown and such a prior would only lag).
    - ``curvature_knot_m`` / ``curvature_knots``: the road's curvature ahead is piecewise linear
      over this many knots this far apart (`lane_model.CurvatureProfile`).
    - ``curvature_std_1pm``: prior spread of a knot's curvature from scratch. While tracking it
      is the previous frame's profile moved by the distance travelled since (when the caller
      knows it, e.g. speed x frame period) with spread ``curvature_track_std_1pm``, or unmoved
      with spread ``curvature_hold_std_1pm`` when the distance is not known.
    - ``curvature_slope_std_1pm`` / ``curvature_bend_std_1pm``: prior spread of the first and
      second differences of neighbouring knots (how fast a road's curvature may change).
    - ``gate_m``: association gate: a detection further than this from its mark curve is an outlier.
    - ``search``: ``"statistics"`` (default): windows from the statistical database around the
      previous frame's prediction, the fixed gate window where a cell has not learned enough
      yet, fall-back to the full search; ``"tracking"``: the same with fixed gate windows only
      (no database: the ablation baseline); ``"full"``: the full search on every frame.
    - ``statistics_bins``: column bins of the prior and vertical tables per row.
    - ``temporal_range_px``: +- range of the temporal table (frame-to-frame change) at 320 px
      width (scaled with the width).
    - ``min_count``: samples a table cell needs before its window is trusted.
    - ``window_level``: the window spans the changes whose probability is at least this fraction
      of the most probable one.
    - ``forget_count``: a table row whose count exceeds this is halved (old statistics fade, so
      the database follows a changed camera or road).
    - ``min_points`` / ``min_rows``: a usable fit needs this many inlier points on this many rows.
    - ``seeded_search``: without a previous frame to follow (an episode start, a lost road) or
      when the guided search fails, first search each mark inside the window of its learned
      prior P(column), checked row to row by P(column | row below), before the full Hough
      search (the database's point: fewer full searches). Only once the database has learned
      ``seed_min_frames`` confident frames, and the result must reach ``seed_min_confidence``
      with two marks seen on ``min_rows`` rows each; else the full search runs as before.
      Off by default: it cuts the perception tail (recorded learning frames, seed 1: p99 8.2 ->
      6.6 ms), but through the real loop (gentle, svideo, 10,000 lockstep actions, then 1,000
      greedy frames) the policy learned with it left the road 9 times where the same run
      without it left it 0 times (mean |d| 0.59 vs 0.09 m): a seeded start that settles on the
      wrong marks teaches and steers from wrong situations. Enable it only with that measured.
    """

    near_m: float = 3.0
    far_m: float = 20.0
    n_rows: int = 16
    rows_px: tuple[int, ...] | None = None
    band_rows: int = 1
    field: str = "even"
    window_threshold_ratio: float = 0.6
    threshold_sigma: float = 4.0
    min_contrast_rel: float = 0.06
    max_candidates_per_row: int = 12
    sigma_px: float = 0.7
    gate_m: float = 0.35
    model_error_m: float = 0.05
    motion_prior: bool = True
    offset_step_std_m: float = 0.03
    heading_step_std_rad: float = 0.02
    curvature_knot_m: float = 6.0
    curvature_knots: int = 5
    curvature_std_1pm: float = 0.05
    curvature_track_std_1pm: float = 0.002
    curvature_hold_std_1pm: float = 0.004
    curvature_slope_std_1pm: float = 0.036
    curvature_bend_std_1pm: float = 0.01
    search: str = "statistics"
    statistics_bins: int = 40
    temporal_range_px: int = 24
    min_count: float = 30.0
    window_level: float = 0.02
    forget_count: float = 5000.0
    min_points: int = 5
    min_rows: int = 3
    seeded_search: bool = False
    seed_min_frames: int = 200
    seed_min_confidence: float = 0.7

    def __post_init__(self) -> None:
        def fail(name: str, why: str) -> None:
            raise PerceptionConfigError(f"marks field '{name}': {why} (got {getattr(self, name)!r})")

        ints = (
            "n_rows", "curvature_knots", "max_candidates_per_row", "statistics_bins", "temporal_range_px", "min_points",
            "min_rows", "seed_min_frames",
        )
        for f in fields(self):
            value = getattr(self, f.name)
            if f.name == "rows_px":
                if value is not None:
                    try:
                        rows = tuple(int(r) for r in value)
                    except (TypeError, ValueError):
                        fail(f.name, "must be a list of integers")
                    if len(rows) < 2 or any(r < 0 for r in rows) or len(set(rows)) != len(rows):
                        fail(f.name, "needs at least two distinct non-negative rows")
                    object.__setattr__(self, f.name, rows)
                continue
            if f.name == "band_rows":
                if isinstance(value, bool) or not isinstance(value, int) or value < 1 or value % 2 == 0:
                    fail(f.name, "must be an odd integer >= 1")
                continue
            if f.name == "field":
                if value not in ("even", "odd", "both"):
                    fail(f.name, "must be 'even', 'odd' or 'both'")
                continue
            if f.name in ("motion_prior", "seeded_search"):
                if not isinstance(value, bool):
                    fail(f.name, "must be true or false")
                continue
            if f.name == "search":
                if value not in SEARCH_MODES:
                    fail(f.name, f"must be one of {', '.join(SEARCH_MODES)}")
                continue
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
                fail(f.name, "must be a finite number")
            if f.name in ints:
                if not float(value).is_integer():
                    fail(f.name, "must be an integer")
                object.__setattr__(self, f.name, int(value))
            else:
                object.__setattr__(self, f.name, float(value))
        if not (0.5 <= self.near_m < self.far_m <= 200.0):
            fail("near_m", "need 0.5 <= near_m < far_m <= 200")
        if not (2 <= self.n_rows <= 64):
            fail("n_rows", "must be in [2, 64]")
        if self.threshold_sigma <= 0:
            fail("threshold_sigma", "must be > 0")
        if not (0.0 <= self.min_contrast_rel < 1.0):
            fail("min_contrast_rel", "must be in [0, 1)")
        if self.max_candidates_per_row < 3:
            fail("max_candidates_per_row", "must be >= 3")
        if self.sigma_px <= 0 or self.gate_m <= 0:
            fail("sigma_px", "sigma_px and gate_m must be > 0")
        if not (4 <= self.statistics_bins <= 256):
            fail("statistics_bins", "must be in [4, 256]")
        if not (2 <= self.temporal_range_px <= 200):
            fail("temporal_range_px", "must be in [2, 200]")
        if self.min_count < 1 or self.forget_count <= 2 * self.min_count:
            fail("forget_count", "need min_count >= 1 and forget_count > 2 * min_count")
        if not (0.1 <= self.window_threshold_ratio <= 1.0):
            fail("window_threshold_ratio", "must be in [0.1, 1]")
        if not (0.0 < self.window_level < 1.0):
            fail("window_level", "must be in (0, 1)")
        if self.seed_min_frames < 1:
            fail("seed_min_frames", "must be >= 1")
        if not (0.0 < self.seed_min_confidence <= 1.0):
            fail("seed_min_confidence", "must be in (0, 1]")
        if self.min_points < 3 or self.min_rows < 2:
            fail("min_points", "need min_points >= 3 and min_rows >= 2")
        for name in ("offset_step_std_m", "heading_step_std_rad", "model_error_m", "curvature_std_1pm", "curvature_track_std_1pm", "curvature_hold_std_1pm", "curvature_slope_std_1pm", "curvature_bend_std_1pm"):
            if getattr(self, name) <= 0:
                fail(name, "must be > 0")
        CurvatureProfile(self.curvature_knot_m, self.curvature_knots)

    @property
    def profile(self) -> CurvatureProfile:
        return CurvatureProfile(self.curvature_knot_m, self.curvature_knots)

    @property
    def use_statistics(self) -> bool:
        return self.search == "statistics"

    @classmethod
    def from_mapping(cls, data: Mapping[str, Any]) -> MarkConfig:
        if not isinstance(data, Mapping):
            raise PerceptionConfigError(f"marks config must be a table, got {type(data).__name__}")
        known = {f.name for f in fields(cls)}
        unknown = sorted(str(k) for k in data if k not in known)
        if unknown:
            raise PerceptionConfigError(f"marks config: unknown field(s) {', '.join(unknown)}")
        return cls(**dict(data))


# -------------------------------------------------------------------------------------------
# Scan-row geometry


@dataclass(frozen=True)
class ScanGeometry:
    """Everything about the scan rows that depends only on the camera and the configuration."""

    rows_px: IntArray
    """Image row index of every scan row, nearest (bottom) first."""
    v_px: FloatArray
    """Continuous image coordinate of the scan rows' centres (row + 0.5)."""
    band_rows: int
    g0: FloatArray
    g1: FloatArray
    gc: FloatArray
    """Ground of each scan row: ground(u) = (g0 + u g1) / (1 + gc u) (vehicle frame) [m];
    gc = 0 (affine) for a camera without a homography."""
    metres_per_px: FloatArray
    mark_px: FloatArray
    """Expected width of a mark on each scan row [px]."""
    operator_px: IntArray
    """Half size of the box derivative per row [px]."""
    stripe_px: IntArray
    """Inner box of the stripe response per row [px] (the expected mark width)."""
    flank_px: IntArray
    gap_px: IntArray
    max_width_px: FloatArray
    """Widest plausible mark on each row [px] (slanted marks cross a row wider)."""
    width_px: int
    height_px: int
    index: dict[str, IntArray]
    """Flat indices into the rows' cumulative sums for the box operators (precomputed)."""
    fits: BoolArray
    """Where the stripe operator fits inside the row (R, W+1)."""
    dfits: BoolArray
    """Where the edge operator fits inside the row (R, W+1)."""
    row_basis: FloatArray | None
    """Curvature basis at each row's distance (R, K) when rows are lines of constant distance."""

    @property
    def n_rows(self) -> int:
        return len(self.rows_px)

    @classmethod
    def build(cls, camera: CameraModel, config: MarkConfig, lane: LaneGeometry) -> ScanGeometry:
        h, w = camera.height_px, camera.width_px
        band = config.band_rows
        half = band // 2
        if config.rows_px is not None:
            rows = np.array(sorted(config.rows_px, reverse=True), dtype=np.int64)
            if rows.max() + half >= h or rows.min() - half < 0:
                raise PerceptionConfigError(f"marks field 'rows_px': rows must lie inside the {h}-line image")
        else:
            v_near = float(camera.row_of_distance(config.near_m))
            v_far = float(camera.row_of_distance(config.far_m))
            if not (math.isfinite(v_near) and math.isfinite(v_far)):
                raise PerceptionConfigError("marks: the scan distances are not in view of the camera")
            lo = max(v_far, camera.horizon_v_px + 2.0)
            hi = min(v_near, h - 1 - half - 0.5)
            if hi - lo < config.n_rows:
                raise PerceptionConfigError(
                    f"marks: rows for {config.near_m}..{config.far_m} m span only {hi - lo:.1f} px; "
                    "change near_m/far_m or the camera"
                )
            rows = np.floor(np.linspace(hi, lo, config.n_rows) - 0.5).astype(np.int64)
            if config.field != "both":
                parity = 0 if config.field == "even" else 1
                rows = rows - ((rows - parity) % 2)
            rows = np.unique(np.clip(rows, half, h - 1 - half))[::-1]
        v = rows.astype(np.float64) + 0.5
        if np.any(v <= camera.horizon_v_px + 0.5):
            raise PerceptionConfigError("marks: a scan row lies above the horizon")
        g0, g1, gc = camera.row_ground(v)
        # ground size of a pixel step at the row's centre: |d ground / du|
        uc = w / 2.0
        den = 1.0 + gc * uc
        dpx = (g1 * den[:, None] - (g0 + uc * g1) * gc[:, None]) / (den * den)[:, None]
        mpp = np.hypot(dpx[:, 0], dpx[:, 1])
        mark_px = lane.mark_width_m / mpp
        op = np.clip(np.rint(0.5 * mark_px), 1, max(1, w // 40)).astype(np.int64)
        stripe = np.clip(np.rint(mark_px), 1, max(1, w // 16)).astype(np.int64)
        flank = np.clip(np.rint(0.5 * mark_px) + 1, 2, max(2, w // 32)).astype(np.int64)
        gap = (stripe >= 3).astype(np.int64)
        wmax = np.minimum(np.maximum(4.0 * mark_px, mark_px + 6.0), w / 4.0)
        R = len(rows)
        x = np.arange(w + 1)[None, :]
        base = (np.arange(R) * (w + 1))[:, None]

        def at(a: IntArray) -> IntArray:
            return np.asarray(base + np.clip(a, 0, w), dtype=np.int64)

        sw, fl, gp, k = stripe[:, None], flank[:, None], gap[:, None], op[:, None]
        index = {
            "in_a": at(x), "in_b": at(x + sw),
            "l_a": at(x - gp - fl), "l_b": at(x - gp),
            "r_a": at(x + sw + gp), "r_b": at(x + sw + gp + fl),
            "d_m": at(x - k), "d_p": at(x + k),
        }
        fits = (x - gp - fl >= 0) & (x + sw + gp + fl <= w)
        dfits = (x >= k) & (x <= w - k)
        row_basis = None
        if np.all(np.abs(g1[:, 0]) < 1e-12) and np.all(np.abs(gc) < 1e-15):
            row_basis = config.profile.basis(g0[:, 0])
        return cls(rows, v, band, g0, g1, gc, mpp, mark_px, op, stripe, flank, gap, wmax, w, h, index, fits, dfits, row_basis)


# -------------------------------------------------------------------------------------------
# Edge operators


@dataclass(frozen=True)
class Candidates:
    """Edge pairs (mark candidates) found on the scan rows, in a padded per-row layout (R, C)."""

    centre_px: FloatArray
    left_px: FloatArray
    right_px: FloatArray
    strength: FloatArray
    """Edge strength in units of the row's threshold (>= 1); 0 in padding."""
    present: BoolArray

    @property
    def count(self) -> int:
        return int(np.count_nonzero(self.present))


def scan_bands(image: NDArray[Any], geometry: ScanGeometry) -> NDArray[np.float32]:
    """Mean luma of each scan row's band of lines, shape (R, W). Accepts gray or BGR uint8."""
    if not isinstance(image, np.ndarray):
        raise PerceptionInputError(f"perception needs a numpy image, got {type(image).__name__}")
    if image.dtype != np.uint8:
        raise PerceptionInputError(f"perception needs a uint8 image, got {image.dtype}")
    if image.ndim == 3 and image.shape[2] == 1:
        image = image[:, :, 0]
    if image.shape[:2] != (geometry.height_px, geometry.width_px) or image.ndim not in (2, 3):
        raise PerceptionInputError(
            f"image of shape {image.shape} does not match the camera model "
            f"({geometry.height_px}x{geometry.width_px}); configure the camera for this size"
        )
    half = geometry.band_rows // 2
    if half:
        idx = (geometry.rows_px[:, None] + np.arange(-half, half + 1)[None, :]).ravel()
    else:
        idx = geometry.rows_px
    lines = image[idx]
    if lines.ndim == 3:
        if lines.shape[2] != 3:
            raise PerceptionInputError(f"colour images need 3 channels (BGR), got {lines.shape[2]}")
        lines = lines.astype(np.float32) @ np.array([0.114, 0.587, 0.299], dtype=np.float32)
    else:
        lines = lines.astype(np.float32)
    if half:
        return lines.reshape(geometry.n_rows, geometry.band_rows, -1).mean(axis=1)
    return lines


def find_candidates(
    bands: NDArray[np.float32], geometry: ScanGeometry, config: MarkConfig, low_ratio: float = 1.0
) -> Candidates:
    """Mark candidates on every scan row: bright stripes between a rising and a falling edge.

    Detection: two edge operators a mark's width apart — the stripe response
    ``S(x) = min(inner - left flank, inner - right flank)`` of an inner box [x, x+w) and flanks
    of f px on both sides (box means), w the expected mark width on the row. Taking the smaller
    of the two contrasts demands both edges (a step from asphalt to grass is no mark), and box
    means average the noise over the whole mark. The threshold is ``threshold_sigma`` robust
    sigmas of the row's own one-sided contrast (median absolute deviation) and at least
    ``min_contrast_rel`` of the row's median level, so gain and offset drift cancel.

    Localisation: around each stripe, the strongest rising and falling edge of a box derivative
    ``D(x) = mean(I[x:x+k]) - mean(I[x-k:x])`` (k about half the mark width; an ideal step at
    pixel boundary e peaks at e), to sub-pixel precision by a parabola; the centre is the mean
    of the two edges (a slanted mark is wider in the row than w; its edges still bound it).

    Candidates down to ``low_ratio`` times the threshold are returned (for the window search);
    `Candidates.strength` is relative to the full threshold.
    """
    R = bands.shape[0]
    stripe, thr, cs = stripe_responses(bands, geometry, config)
    ix = geometry.index
    # the peaks, their suppression, centres, edges and the padded layout: one compiled pass
    # (`kernels.stripe_candidates`; the numpy form it replaced is its test's reference)
    cap = config.max_candidates_per_row
    left, right, st = np.empty((R, cap)), np.empty((R, cap)), np.empty((R, cap))
    C = kernels.stripe_candidates(
        stripe, thr, float(low_ratio), cs, ix["d_m"], ix["d_p"], ix["in_a"], geometry.dfits,
        geometry.operator_px, geometry.stripe_px, geometry.max_width_px, left, right, st,
    )  # fmt: skip
    if C < 0:
        raise RuntimeError("mark search: the bands do not fit the scan geometry's tables")
    if C == 0:
        return _empty_candidates(R)
    left, right, st = left[:, :C].copy(), right[:, :C].copy(), st[:, :C].copy()
    return Candidates((left + right) / 2.0, left, right, st, st > 0)


def stripe_responses(
    bands: NDArray[np.float32], geometry: ScanGeometry, config: MarkConfig
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """`find_candidates`' first half: the stripe response (R, W + 1), the detection threshold
    per row (R,) and the rows' flat cumulative sums (R * (W + 1),) the edge operator reads."""
    R, W = bands.shape
    cs2 = np.zeros((R, W + 1), dtype=np.float64)
    np.cumsum(bands, axis=1, out=cs2[:, 1:])
    cs = cs2.ravel()
    ix = geometry.index
    w = geometry.stripe_px[:, None]
    f = geometry.flank_px[:, None]
    inner = (cs[ix["in_b"]] - cs[ix["in_a"]]) / w
    c_left = inner - (cs[ix["l_b"]] - cs[ix["l_a"]]) / f
    c_right = inner - (cs[ix["r_b"]] - cs[ix["r_a"]]) / f
    fits = geometry.fits
    stripe = np.where(fits, np.minimum(c_left, c_right), 0.0)
    # robust row statistics from every 4th column (a median of 80 values is plenty, and cheap)
    cl = np.sort(np.where(fits, c_left, 0.0)[:, ::4], axis=1)
    mid = cl.shape[1] // 2
    sigma = 1.4826 * np.sort(np.abs(cl - cl[:, mid : mid + 1]), axis=1)[:, mid]
    level = np.sort(bands[:, ::4], axis=1)[:, bands[:, ::4].shape[1] // 2]
    thr = np.maximum(np.maximum(config.threshold_sigma * sigma, config.min_contrast_rel * level), 3.0)
    return stripe, thr, cs


def _empty_candidates(R: int) -> Candidates:
    z = np.zeros((R, 1))
    return Candidates(z.copy(), z.copy(), z.copy(), z.copy(), np.zeros((R, 1), dtype=bool))


# -------------------------------------------------------------------------------------------
# The statistical database


class MarkStatistics:
    """Conditional probabilities of road-mark positions, learned online from confident frames.

    Tables (counts; probabilities are counts + 1 Laplace smoothing, normalised):

    - ``prior[m, r, b]``: mark m seen in column bin b of scan row r: P(x_r).
    - ``vertical[m, r, a, b]``: mark m in bin a on scan row r-1 (the row below, nearer) and in
      bin b on row r: P(x_r | x_{r-1}). Row 0 (the nearest) has no row below and stays empty.
    - ``temporal[m, r, j]``: the change ``x_r(t) - xhat_r(t-1) = j - T`` [scaled px] between the
      column found now and the column the previous frame's road model predicted for row r:
      P(x_r(t) | xhat_r(t-1)), assumed shift-invariant along the row (T = temporal range).

    A table row (fixed m, r) whose total count exceeds ``forget_count`` is halved, so old
    observations fade geometrically and the counts stay bounded.
    """

    def __init__(self, n_rows: int, width_px: int, config: MarkConfig) -> None:
        self.n_rows = int(n_rows)
        self.width_px = int(width_px)
        self.bins = config.statistics_bins
        self.scale = max(self.width_px / 320.0, 1e-9)
        self.range = config.temporal_range_px
        self.min_count = config.min_count
        self.window_level = config.window_level
        self.forget_count = config.forget_count
        B, T = self.bins, self.range
        self.prior = np.zeros((N_MARKS, self.n_rows, B))
        self.vertical = np.zeros((N_MARKS, self.n_rows, B, B))
        self.temporal = np.zeros((N_MARKS, self.n_rows, 2 * T + 1))
        self.n_frames = 0
        self.refresh_every = 8
        self._buffer: list[tuple[FloatArray, FloatArray]] = []
        self._windows: tuple[FloatArray, FloatArray, BoolArray, FloatArray] | None = None
        self._vertical: tuple[FloatArray, FloatArray] | None = None
        self._prior_windows: tuple[FloatArray, FloatArray, FloatArray, BoolArray, FloatArray] | None = None

    # -- lookups ----------------------------------------------------------------------------
    def column_bin(self, u: FloatArray) -> IntArray:
        b = (np.where(np.isfinite(u), u, 0.0) * (self.bins / self.width_px)).astype(np.int64)
        return np.minimum(np.maximum(b, 0), self.bins - 1)

    def temporal_windows(self) -> tuple[FloatArray, FloatArray, BoolArray, FloatArray]:
        """(lo, hi, ready, probability table): the most probable window of the temporal change.

        lo/hi [px] per (mark, row) bound the changes whose probability is at least
        ``window_level`` of the mode's, widened by one cell; ``ready`` says the cell has enough
        samples to be trusted. The probability table is (M, R, 2T+1), normalised per row.
        """
        if self._windows is None:
            h = self.temporal
            total = h.sum(axis=2)
            ready = total >= self.min_count
            peak = h.max(axis=2, keepdims=True)
            inwin = h >= np.maximum(self.window_level * peak, 1.0)
            n = h.shape[2]
            first = np.argmax(inwin, axis=2)
            last = n - 1 - np.argmax(inwin[..., ::-1], axis=2)
            lo = (first - 1 - self.range) * self.scale
            hi = (last + 1 - self.range) * self.scale
            prob = (h + 1.0) / (total[..., None] + n)
            self._windows = (lo.astype(np.float64), hi.astype(np.float64), ready, prob)
        return self._windows

    def prior_windows(self) -> tuple[FloatArray, FloatArray, FloatArray, BoolArray, FloatArray]:
        """(centre, lo, hi, ready, log ratio): the window of the prior P(column) per (mark, row).

        The columns [centre + lo, centre + hi] [px] span the bins whose count is at least
        ``window_level`` of the most probable one's, widened by one bin each side (centre is 0:
        the bounds are absolute columns); ``ready``: the row has ``min_count`` samples. The log
        ratio table ``log(P(bin) * B)`` (M * R * B,) flat: the prior against a uniform one.
        Renewed with the other derived tables.
        """
        if self._prior_windows is None:
            h = self.prior
            B = self.bins
            total = h.sum(axis=2)
            ready = total >= self.min_count
            peak = h.max(axis=2, keepdims=True)
            inwin = h >= np.maximum(self.window_level * peak, 1.0)
            first = np.argmax(inwin, axis=2)
            last = B - 1 - np.argmax(inwin[..., ::-1], axis=2)
            px_per_bin = self.width_px / B
            lo = (first - 1) * px_per_bin
            hi = (last + 2) * px_per_bin
            ratio = (h + 1.0) / (total[..., None] + B) * B
            self._prior_windows = (np.zeros(lo.shape), lo.astype(np.float64), hi.astype(np.float64), ready & inwin.any(axis=2), np.log(ratio).ravel())
        return self._prior_windows

    def _vertical_tables(self) -> tuple[FloatArray, FloatArray]:
        """Row totals of the vertical table (M, R, B) and of the prior (M, R).

        Only these sums are cached (renewed with the windows); the ratios themselves are formed
        for the few (mark, row, bin) cells a frame asks about (`kernels.resolve_picks`), not
        for the whole B x B table.
        """
        if self._vertical is None:
            self._vertical = (self.vertical.sum(axis=-1), self.prior.sum(axis=-1))
        return self._vertical

    def prior_probability(self, u: FloatArray) -> FloatArray:
        """P(x_r = bin(u) | mark) for columns u of shape (..., M, R); (..., M, R)."""
        pr = self.prior
        total = pr.sum(axis=2)
        b = self.column_bin(u)
        m_idx = np.arange(N_MARKS)[:, None]
        r_idx = np.arange(self.n_rows)[None, :]
        return (pr[m_idx, r_idx, b] + 1.0) / (total + self.bins)

    # -- learning ---------------------------------------------------------------------------
    def learn(self, columns: FloatArray, valid: BoolArray, predicted_prev: FloatArray | None) -> None:
        """Add one confident frame: ``columns`` (M, R) found, ``predicted_prev`` (M, R) or None.

        Frames are buffered and counted in batches of ``refresh_every`` (one vectorised update
        instead of one per frame); `flush` applies the buffer at once (done before persisting).
        """
        if columns.shape != self.prior.shape[:2] or valid.shape != columns.shape or (
            predicted_prev is not None and predicted_prev.shape != columns.shape
        ):
            raise PerceptionInputError(
                f"mark statistics learn (marks, rows) = {self.prior.shape[:2]}; got columns {columns.shape}, "
                f"valid {valid.shape}, predicted {None if predicted_prev is None else predicted_prev.shape}"
            )
        if not valid.any():
            return
        prev = np.full(columns.shape, np.nan) if predicted_prev is None else predicted_prev
        self._buffer.append((np.where(valid, columns, np.nan), prev))
        self.n_frames += 1
        if len(self._buffer) >= self.refresh_every or self._windows is None:
            self.flush()

    def flush(self) -> None:
        """Count the buffered frames and refresh the derived windows and tables."""
        if self._buffer:
            cols = np.stack([c for c, _ in self._buffer])  # (F, M, R)
            prev = np.stack([p for _, p in self._buffer])
            self._buffer = []
            if not kernels.count_statistics(
                cols, prev, self.prior, self.vertical, self.temporal, self.width_px, float(self.scale), int(self.range)
            ):
                raise PerceptionInputError(f"mark statistics: frames of shape {cols.shape[1:]} do not fit the tables")
        self.refresh()

    def refresh(self) -> None:
        """Apply forgetting and recompute the derived windows and tables from the counts.

        Done every ``refresh_every`` learned frames (the statistics move slowly; recomputing the
        windows every frame would cost more than the search they guide).
        """
        self._forget()
        self._windows = None
        self._vertical = None
        self._prior_windows = None

    def _forget(self) -> None:
        for table in (self.prior, self.temporal, self.vertical):
            kernels.halve_full_rows(table.reshape(-1, table.shape[-1]), float(self.forget_count))

    @property
    def n_samples(self) -> int:
        """Total (decayed) number of mark observations in the prior."""
        return int(self.prior.sum())

    def ready_fraction(self) -> float:
        """Fraction of (mark, row) cells whose temporal window is trusted."""
        return float(np.mean(self.temporal_windows()[2]))

    # -- persistence ------------------------------------------------------------------------
    def to_arrays(self) -> dict[str, np.ndarray]:
        """Named arrays for the knowledge base (float64 counts, plus a small header)."""
        self.flush()
        meta = np.array(
            [STATISTICS_SCHEMA, self.n_rows, self.width_px, self.bins, self.range, self.n_frames],
            dtype=np.int64,
        )
        return {
            "meta": meta,
            "prior": self.prior.copy(),
            "vertical": self.vertical.copy(),
            "temporal": self.temporal.copy(),
        }

    @classmethod
    def from_arrays(cls, arrays: Mapping[str, np.ndarray], config: MarkConfig) -> MarkStatistics:
        """Restore; `KnowledgeError` when the arrays are damaged or from another set-up."""
        try:
            meta = np.asarray(arrays["meta"], dtype=np.int64)
            prior = np.asarray(arrays["prior"], dtype=np.float64)
            vertical = np.asarray(arrays["vertical"], dtype=np.float64)
            temporal = np.asarray(arrays["temporal"], dtype=np.float64)
        except KeyError as exc:
            raise KnowledgeError(f"mark statistics: missing array {exc.args[0]!r}") from None
        except (TypeError, ValueError) as exc:
            raise KnowledgeError(f"mark statistics: unreadable array: {exc}") from None
        if meta.shape != (6,) or meta[0] != STATISTICS_SCHEMA:
            raise KnowledgeError(f"mark statistics: unsupported header {meta.tolist()!r}")
        _, n_rows, width, bins, rng, n_frames = (int(v) for v in meta)
        if bins != config.statistics_bins or rng != config.temporal_range_px:
            raise KnowledgeError(
                f"mark statistics were learned with {bins} bins / range {rng}, "
                f"the configuration has {config.statistics_bins} / {config.temporal_range_px}"
            )
        if n_rows < 2 or width < 16:
            raise KnowledgeError(f"mark statistics: impossible header {meta.tolist()!r}")
        stats = cls(n_rows, width, config)
        for name, arr, target in (("prior", prior, stats.prior), ("vertical", vertical, stats.vertical), ("temporal", temporal, stats.temporal)):
            if arr.shape != target.shape:
                raise KnowledgeError(f"mark statistics: {name} has shape {arr.shape}, expected {target.shape}")
            if not np.all(np.isfinite(arr)) or np.any(arr < 0):
                raise KnowledgeError(f"mark statistics: {name} holds negative or non-finite counts")
            target[...] = arr
        stats.n_frames = n_frames
        return stats


# -------------------------------------------------------------------------------------------
# The detector


@dataclass(frozen=True)
class _Points:
    """The candidates as the full search's labelling, scoring and fits read them (flat, NaN read
    as 0), formed once a search: ground x, y [m], the curvature basis at x (N, K), presence,
    the lateral sigma [m] and twice the gate [m] of every point's row."""

    x: FloatArray
    y: FloatArray
    basis: FloatArray
    present: BoolArray
    sigma_m: FloatArray
    gate2_m: FloatArray


@dataclass(frozen=True)
class MarkObservation:
    """What the mark search found in one frame.

    Arrays are (M, R): marks (left, centre, right) x scan rows (nearest first). Columns are
    continuous image coordinates; NaN where a mark was not found.
    """

    rows_px: IntArray
    columns_px: FloatArray
    left_edge_px: FloatArray
    right_edge_px: FloatArray
    strength: FloatArray
    valid: BoolArray
    predicted_px: FloatArray
    """The fitted road model's column for every mark and row (NaN out of view or without a fit)."""
    fit: LaneFit | None
    found: bool
    guided: bool
    """True when the statistical window search succeeded (no full search needed)."""
    full_search: bool
    confidence: float
    """Fraction of the in-view solid-line cells supported, times the share of inlier picks."""
    n_candidates: int


class MarkDetector:
    """Finds the road marks on the scan rows and fits the road model; stateful across frames.

    ``reset()`` forgets the previous frame (a new episode or a jump) but keeps the learned
    statistics. ``statistics`` may be shared/persisted.
    """

    def __init__(
        self,
        camera: CameraModel,
        config: MarkConfig | None = None,
        lane: LaneGeometry | None = None,
        statistics: MarkStatistics | None = None,
        grid: HoughGrid | None = None,
    ) -> None:
        self.camera = camera
        self.config = config or MarkConfig()
        self.lane = lane or LaneGeometry()
        self.geometry = ScanGeometry.build(camera, self.config, self.lane)
        self.grid = grid or HoughGrid()
        g = self.geometry
        if statistics is None:
            statistics = MarkStatistics(g.n_rows, g.width_px, self.config)
        elif statistics.n_rows != g.n_rows or statistics.width_px != g.width_px:
            raise PerceptionConfigError(
                f"mark statistics for {statistics.n_rows} rows at {statistics.width_px} px do not fit "
                f"{g.n_rows} scan rows at {g.width_px} px"
            )
        self.statistics = statistics
        self._offsets = self.lane.offsets_m
        self._solid = self.lane.solid
        # a detection's lateral uncertainty: its pixel error on the ground, plus the road model's
        # own error, which grows with distance (a curvature change the model cannot follow
        # displaces the road by ~ rate * x^3 / 6); far rows then steer the curvature, not d
        x_row = (g.g0[:, 0] + g.g1[:, 0] * (g.width_px / 2.0)) / (1.0 + g.gc * (g.width_px / 2.0))
        self._sigma_m = np.hypot(
            np.maximum(self.config.sigma_px * g.metres_per_px, 0.005), self.config.model_error_m * (x_row / 10.0) ** 2
        )
        self._gate_px = np.maximum(self.config.gate_m / g.metres_per_px, 3.0)
        # the association gate follows the pixel error only: the model's own error is not a
        # licence to accept a neighbouring mark on the far rows, where marks are few px apart
        self._gate_m = np.maximum(self.config.gate_m, 3.0 * self.config.sigma_px * g.metres_per_px)
        self.profile = self.config.profile
        cfg_ = self.config
        self._cold_prior = self.profile.prior(0.0, cfg_.curvature_std_1pm, cfg_.curvature_slope_std_1pm, cfg_.curvature_bend_std_1pm)
        self._track_lam = self.profile.prior(0.0, cfg_.curvature_track_std_1pm, cfg_.curvature_slope_std_1pm, cfg_.curvature_bend_std_1pm)[1]
        self._hold_lam = self.profile.prior(0.0, cfg_.curvature_hold_std_1pm, cfg_.curvature_slope_std_1pm, cfg_.curvature_bend_std_1pm)[1]
        self._knot_t = np.arange(self.profile.n_knots) * self.profile.knot_spacing_m
        self._prev_fit: LaneFit | None = None
        self._prev_pred: FloatArray | None = None
        self._travel_m: float | None = None
        self._thr: FloatArray | None = None
        self._thr_age = 0
        self._sub = np.arange(0, g.width_px + 1, 4)
        # how far from a stripe's centre its edges are looked for, per row [px]
        self._reach = np.ceil(g.max_width_px / 2.0 + 1.0).astype(np.int64)
        # constants of the guided search (`_track`), all per scan row or per (mark, row) window
        R, W, M = g.n_rows, g.width_px, N_MARKS
        self._cs2 = np.zeros((R, W + 1))
        # the rows' detection thresholds (`kernels.row_thresholds`) sample every 4th start column
        sub_index = {k: np.ascontiguousarray(g.index[k][:, self._sub], dtype=np.int64) for k in ("in_a", "in_b", "l_a", "l_b")}
        self._thr_args: tuple[IntArray, IntArray, IntArray, IntArray, FloatArray, FloatArray, BoolArray] = (
            sub_index["in_a"], sub_index["in_b"], sub_index["l_a"], sub_index["l_b"],
            np.ascontiguousarray(g.stripe_px, dtype=np.float64), np.ascontiguousarray(g.flank_px, dtype=np.float64),
            np.ascontiguousarray(g.fits[:, self._sub], dtype=bool),
        )  # fmt: skip
        self._no_table = np.ones(1)
        self._gate_lo = np.ascontiguousarray(np.broadcast_to(-self._gate_px[None, :], (M, R)))
        self._gate_hi = np.ascontiguousarray(np.broadcast_to(self._gate_px[None, :], (M, R)))
        self._windows_key: object = None
        self._windows_cache: tuple[FloatArray, FloatArray, FloatArray | None] = (self._gate_lo, self._gate_hi, None)
        self._solid_k = np.ascontiguousarray(self._solid, dtype=bool)
        self._offsets_k = np.ascontiguousarray(self._offsets, dtype=np.float64)
        self._g0x, self._g0y = g.g0[:, 0].copy(), g.g0[:, 1].copy()
        self._g1x, self._g1y = g.g1[:, 0].copy(), g.g1[:, 1].copy()
        self._gc = np.ascontiguousarray(g.gc, dtype=np.float64)
        # the guided search's fit points (mark, row, x, y, sigma, offset), room for every (m, r)
        n_cells = M * R
        self._pick_marks = np.empty(n_cells, dtype=np.int64)
        self._pick_rows = np.empty(n_cells, dtype=np.int64)
        self._pick_values = tuple(np.empty(n_cells) for _ in range(4))
        self._param_limits = 0.999 * np.array([self.lane.lane_width_m + 3.0, 0.8, 0.1])
        self._param_limits_list: list[float] = self._param_limits.tolist()
        self._rows = RowPredictor(self._offsets, g.g0, g.g1, g.row_basis) if g.row_basis is not None else None
        self.counters = {"frames": 0, "guided": 0, "full_search": 0, "lost": 0}
        self.last_trigger = "start"
        """Why the last frame's search ran the way it did: ``"guided"``, or the full search's
        trigger: ``"start"`` (no previous frame: first frame or `reset`), ``"lost"`` (the frame
        before found no road), ``"track:<reason>"`` (the guided search failed)."""
        self._lost = False
        self._track_fail = ""

    def reset(self) -> None:
        self._prev_fit = None
        self._prev_pred = None
        self._thr = None
        self._lost = False

    # -- helpers ----------------------------------------------------------------------------
    def _priors(self, tracking: bool) -> tuple[FloatArray, FloatArray]:
        """Prior (mean, precision) of the curvature profile for the fit.

        From scratch it is weak (any curvature a road may have, smoothly varying). While
        tracking, each knot's mean is the previous frame's value: the road's curvature ahead
        changes little in one frame, while the data alone separate a curvature from a heading
        and an offset poorly — the road under the vehicle is not in view (the nearest visible
        ground is metres ahead).
        """
        if tracking and self._prev_fit is not None:
            cfg = self.config
            prev = self._prev_fit
            knots = prev.params[2:]
            mu = np.zeros(self.profile.n_params)
            if self._travel_m is not None:
                s = self._travel_m
                knots = np.interp(self._knot_t + s, self._knot_t, knots)
                lam = self._track_lam.copy()
                # the vehicle moved s along its heading: offset and heading relative to the road
                # change by s sin(psi) and -kappa s, plus what the (unknown) steering did
                mu[0] = prev.lateral_offset_m + s * math.sin(prev.heading_error_rad)
                mu[1] = prev.heading_error_rad - prev.curvature_1pm * s
                if cfg.motion_prior:
                    lam[0, 0] += 1.0 / cfg.offset_step_std_m**2
                    lam[1, 1] += 1.0 / cfg.heading_step_std_rad**2
            else:
                lam = self._hold_lam
            mu[2:] = knots
            return mu, lam
        return self._cold_prior

    def _ground(self, cand: Candidates) -> tuple[FloatArray, FloatArray]:
        g = self.geometry
        den = 1.0 + g.gc[:, None] * cand.centre_px
        x = (g.g0[:, None, 0] + cand.centre_px * g.g1[:, None, 0]) / den
        y = (g.g0[:, None, 1] + cand.centre_px * g.g1[:, None, 1]) / den
        return x, y

    def _points(self, cand: Candidates, x: FloatArray, y: FloatArray) -> _Points:
        xs = np.nan_to_num(x.reshape(-1))
        return _Points(
            xs, np.nan_to_num(y.reshape(-1)), self.profile.basis(xs), _kernel_array(cand.present.reshape(-1), bool),
            np.broadcast_to(self._sigma_m[:, None], x.shape).reshape(-1),
            _kernel_array(2.0 * np.broadcast_to(self._gate_m[:, None], x.shape).reshape(-1)),
        )  # fmt: skip

    def _score(
        self, params: FloatArray, cand: Candidates, x: FloatArray, y: FloatArray, pts: _Points | None = None
    ) -> tuple[FloatArray, FloatArray, IntArray, BoolArray, FloatArray]:
        """Score hypotheses (H, 3) against the candidates: (score, support, label, inlier, pred).

        Every candidate takes the label of its nearest mark curve; it supports it when within
        the gate. A (mark, row) cell's support is its strongest supporter's strength (capped);
        a solid mark in view on a row without support costs a penalty.
        """
        g = self.geometry
        H = len(params)
        R, C = x.shape
        pts = self._points(cand, x, y) if pts is None else pts
        basis = pts.basis.reshape(R, C, -1)
        pred = predict_columns(params, self._offsets, g.g0, g.g1, self.profile, g.gc)  # (H, M, R)
        label = np.empty((H, R, C), dtype=np.int64)
        inlier = np.empty((H, R, C), dtype=bool)
        support = np.empty((H, N_MARKS, R))
        missing = np.empty(H, dtype=np.int64)
        k = _kernel_array
        if not kernels.score_cells(
            k(params), k(x), k(y), k(cand.present, bool), k(cand.strength), basis, self._offsets_k, self._gate_m,
            k(pred), self._solid_k, float(g.width_px), label, inlier, support, missing,
        ):  # fmt: skip
            raise RuntimeError("mark search: the hypotheses or candidates do not fit the scan geometry")
        score = support.sum(axis=(1, 2)) - 1.0 * missing
        return score, support, label, inlier, pred

    def _refine(
        self, params: FloatArray, cand: Candidates, x: FloatArray, y: FloatArray, rounds: int = 2, pts: _Points | None = None
    ) -> FloatArray:
        """Alternate labelling (nearest mark within the gate) and robust fitting, batched (H, 3)."""
        p = self._points(cand, x, y) if pts is None else pts
        for _ in range(rounds):
            params = _kernel_array(params)
            label = np.empty((len(params), len(p.x)), dtype=np.int64)
            act = np.empty(label.shape, dtype=bool)
            if not kernels.label_points(params, p.x, p.y, p.present, p.basis, self._offsets_k, p.gate2_m, label, act):
                raise RuntimeError("mark search: the hypotheses or candidates do not fit the scan geometry")
            params, _, _ = fit_lane(
                p.x[None], p.y[None], self._offsets[label], p.sigma_m[None], params, self._cold_prior,
                profile=self.profile, iterations=3, active=act, basis=p.basis[None],
            )
        return params

    # -- the search -------------------------------------------------------------------------
    def detect(self, bands: NDArray[np.float32], travel_m: float | None = None) -> MarkObservation:
        """Marks of one frame from its scan-row bands (`scan_bands`).

        ``travel_m``: distance driven since the previous frame, when known (speed x frame period
        from the vehicle's odometry); it lets the road's curvature seen before carry over.
        """
        cfg = self.config
        g = self.geometry
        if not isinstance(bands, np.ndarray) or bands.shape != (g.n_rows, g.width_px):
            # the compiled passes index the bands' tables unchecked: refuse any other layout here
            raise PerceptionInputError(
                f"mark search: bands of shape {getattr(bands, 'shape', None)} do not fit the scan geometry "
                f"({g.n_rows} rows x {g.width_px} px); use scan_bands with this detector's geometry"
            )
        self._travel_m = None if travel_m is None or not math.isfinite(travel_m) else float(min(max(travel_m, 0.0), 10.0))
        self.counters["frames"] += 1
        # why a full search would run: no previous frame (a start, or it was lost) or the guided search failed
        trigger = ("lost" if self._lost else "start") if self._prev_pred is None else "track:mode"
        if cfg.search != "full" and self._prev_pred is not None:
            self._track_fail = "?"
            obs = self._track(bands)
            if obs is not None:
                self.counters["guided"] += 1
                self.last_trigger = "guided"
                return obs
            trigger = f"track:{self._track_fail}"
        cand = find_candidates(bands, self.geometry, cfg)
        x, y = self._ground(cand)
        hyp = None
        if self._seed_ready():
            seed = self._seed_hypothesis(cand, x, y)
            if seed is not None:
                hyp = seed[0]
                saved = (self._prev_fit, self._prev_pred)
                self._prev_fit = LaneFit(float(hyp[0]), float(hyp[1]), float(hyp[2]), 0.0, 0, 0, tuple(float(k) for k in hyp[2:]))
                self._prev_pred = seed[1]
                self._track_fail = "?"
                obs = self._track(bands, seeded=True)
                if obs is not None:
                    self.counters["guided"] += 1
                    self.counters["seeded"] = self.counters.get("seeded", 0) + 1
                    self.last_trigger = f"seeded:{trigger}"
                    return obs
                self._prev_fit, self._prev_pred = saved
        self.last_trigger = trigger
        self.counters[f"full_after_{trigger}"] = self.counters.get(f"full_after_{trigger}", 0) + 1
        self.counters["full_search"] += 1
        result = self._full_search(cand, x, y)
        if result is None:
            self.counters["lost"] += 1
            self.reset()
            self._lost = True
            return self._observation(cand, None, None, None, None, False, False, True, 0.0)
        params, inl, pick, pred, confidence = result
        return self._finish(cand, x, y, params, inl, pick, pred, confidence, False, True)

    def _seed_hypothesis(self, cand: Candidates, x: FloatArray, y: FloatArray) -> tuple[FloatArray, FloatArray] | None:
        """The road the database finds most probable among the Hough peaks, refined once.

        The strongest Hough peaks and their label-shifted twins are scored on the evidence and
        on the learned prior P(column) of the columns they predict (which labelling of the lines
        the database has seen); the best is refined once. (params, predicted columns) or None.
        """
        if cand.count < self.config.min_points:
            return None
        pres = cand.present
        w = np.minimum(cand.strength[pres], 3.0)
        xv, yv = x[pres], y[pres]
        if len(w) > 48:
            top = np.argsort(-w)[:48]
            xv, yv, w = xv[top], yv[top], w[top]
        hyp = hough_hypotheses(xv, yv, w, self._offsets, self.grid, n_peaks=3, profile=self.profile)
        if len(hyp) == 0:
            return None
        shift = np.zeros((3, self.profile.n_params))
        shift[:, 0] = [0.0, -self.lane.spacing_m, self.lane.spacing_m]
        hyps = (hyp[:, None, :] + shift[None]).reshape(-1, self.profile.n_params)
        pts = self._points(cand, x, y)
        score, support, _, _, pred = self._score(hyps, cand, x, y, pts)
        ratio = self.statistics.prior_probability(pred) * self.statistics.bins
        score = score + 0.5 * np.sum(np.where(support > 0, np.log(np.maximum(ratio, 1e-3)), 0.0), axis=(1, 2))
        best = self._refine(hyps[int(np.argmax(score))][None], cand, x, y, rounds=1, pts=pts)[0]
        g = self.geometry
        pred1 = predict_columns(best, self._offsets, g.g0, g.g1, self.profile, g.gc)
        return best, pred1

    def _seed_ready(self) -> bool:
        """Whether the database has learned enough for a seeded search (`MarkConfig.seeded_search`)."""
        cfg = self.config
        return cfg.seeded_search and cfg.use_statistics and self.statistics.n_frames >= cfg.seed_min_frames

    def _seed_layout(self, inl: BoolArray) -> bool:
        """Two marks, each seen on ``min_rows`` rows: a single line could be any of the three."""
        rows_per_mark = np.count_nonzero(inl, axis=1)
        return int(np.count_nonzero(rows_per_mark >= self.config.min_rows)) >= 2

    def _track_windows(self) -> tuple[FloatArray, FloatArray, FloatArray | None]:
        """(lo, hi, probability or None) of the guided search's windows, (M, R) [px] and
        (M * R * (2T+1),) flat with 1.0 in cells not ready yet; renewed with the database."""
        if not self.config.use_statistics:
            return self._gate_lo, self._gate_hi, None
        win = self.statistics.temporal_windows()
        if self._windows_key is not win:
            slo, shi, ready, prob = win
            self._windows_cache = (
                np.where(ready, slo, self._gate_lo),
                np.where(ready, shi, self._gate_hi),
                np.where(ready[:, :, None], prob, 1.0).ravel(),
            )
            self._windows_key = win
        return self._windows_cache

    def _track(self, bands: NDArray[np.float32], seeded: bool = False) -> MarkObservation | None:
        """The guided search: each mark only inside its most probable window on each row.

        Windows come from the statistical database (the learned distribution of the change
        from the previous frame's prediction), or the fixed gate where a cell has not learned
        enough yet (and always in ``search="tracking"`` mode). Only the windows are filtered,
        a weaker mark is accepted there (``window_threshold_ratio``), picks improbable given the
        same mark on the row below are dropped (vertical table), and the road model is refitted
        from the previous frame's. None when that fails: the caller falls back to the full search.

        All (mark, row) windows are searched in one compiled pass (`kernels.window_search`):
        each window reads the stripe response from its row's cumulative sums, and the peak, its
        sub-pixel position, both edges and the database's probability come out per window.

        ``seeded``: no previous frame to start from (an episode start, a lost track, or the
        guided search just failed): each mark is searched inside the window of its learned
        prior P(column) instead (`MarkStatistics.prior_windows`), a pick scored by its stripe
        response times that prior, the vertical table P(column | row below) drops picks
        improbable above the pick below, and the road is fitted from scratch. Stricter than
        tracking (confidence >= ``seed_min_confidence``, a full mark layout): it replaces the
        full search only when it is sure.
        """
        g, cfg, stats = self.geometry, self.config, self.statistics
        W = g.width_px
        assert self._prev_pred is not None and self._prev_fit is not None
        prev = _kernel_array(self._prev_pred)
        use = np.empty(prev.shape, dtype=bool)  # (prev >= -4) & (prev <= W + 4), False where NaN
        n_use = kernels.track_use(prev, float(W), self._solid_k, use)
        if n_use < 0:
            raise RuntimeError("guided search: the previous prediction does not fit the scan geometry")
        if seeded:
            prior_prob = stats.prior_windows()[4]
            lo, hi, prob = self._gate_lo, self._gate_hi, None
            learned = True
        else:
            lo, hi, prob = self._track_windows()
            learned = prob is not None
        if n_use < cfg.min_rows:
            self._track_fail = "view"
            return None
        cs2 = self._cs2
        bands32 = np.ascontiguousarray(bands, dtype=np.float32)
        kernels.row_cumsum(bands32, cs2)
        # the rows' noise and brightness move slowly: their threshold is renewed every 4th frame
        if self._thr is None or self._thr_age >= 4:
            thr_new = np.empty(g.n_rows)
            if not kernels.row_thresholds(
                cs2.ravel(), *self._thr_args, bands32, float(cfg.threshold_sigma), float(cfg.min_contrast_rel), thr_new
            ):
                raise RuntimeError("guided search: the bands do not fit the scan geometry")
            self._thr = thr_new
            self._thr_age = 0
        self._thr_age += 1
        thr = self._thr
        if seeded:
            # the learned prior of the mark's column, relative to uniform: a pick's score is its
            # stripe response in threshold units (a log likelihood ratio scale) plus the log prior
            mode, table, cells = kernels.MODE_PRIOR, prior_prob, stats.bins
        elif learned:
            # the stripe response times P(change from the prediction) of the temporal table
            assert prob is not None
            mode, table, cells = kernels.MODE_TEMPORAL, prob, 2 * stats.range + 1
        else:
            mode, table, cells = kernels.MODE_GATE, self._no_table, 1
        shape = prev.shape
        valid, sv = np.empty(shape, dtype=bool), np.empty(shape)
        centre, x1, x2 = np.empty(shape), np.empty(shape), np.empty(shape)
        n, n_peaks = kernels.window_search(
            cs2, prev, use, np.ascontiguousarray(lo), np.ascontiguousarray(hi), g.stripe_px, g.flank_px, g.gap_px, g.operator_px, self._reach, thr,
            thr * cfg.window_threshold_ratio, mode, table, cells, stats.range, stats.scale, valid, centre, x1, x2, sv,
        )
        if n <= 2:
            self._track_fail = "window"
            return None
        if n_peaks < cfg.min_points:
            self._track_fail = "points"
            return None
        # one stripe cannot be two marks (the weaker claim loses), and a pick improbable above
        # the same mark's pick on the row below is dropped (the database's vertical table)
        strength = np.empty(shape)
        if not kernels.window_strength(valid, sv, thr, strength):  # where(valid, sv / thr, 0)
            raise RuntimeError("guided search: row thresholds do not fit the scan geometry")
        n_cond, n_prior = stats._vertical_tables()
        n_left = kernels.resolve_picks(
            valid, centre, strength, learned, stats.vertical, stats.prior, n_cond, n_prior, W, float(stats.min_count)
        )
        if n_left < cfg.min_points:
            self._track_fail = "vertical"
            return None
        # fit from the previous frame's road, on the picks (points and gated fit compiled)
        n_pts = kernels.pick_points(
            valid, centre, self._gc, self._g0x, self._g1x, self._g0y, self._g1y, self._sigma_m, self._offsets,
            self._pick_marks, self._pick_rows, *self._pick_values,
        )  # fmt: skip
        if n_pts < 0:
            raise RuntimeError("guided search: pick buffers do not fit the scan geometry")
        mi, ri_ = self._pick_marks[:n_pts], self._pick_rows[:n_pts]
        px, py, sig, offs_m = (a[:n_pts] for a in self._pick_values)
        basis = g.row_basis[ri_] if g.row_basis is not None else self.profile.basis(px)
        prior = self._cold_prior if seeded else self._priors(True)
        inl = np.empty(valid.shape, dtype=bool)
        params, _, _, n_inl, n_rows, rms = fit_gated(
            px, py, offs_m, sig, basis, self._prev_fit.params, prior, self._gate_m, mi, ri_, inl,
            min_points=cfg.min_points,
        )  # fmt: skip
        if n_inl < cfg.min_points:
            self._track_fail = "inliers"
            return None
        if self._rows is not None:
            pred = self._rows.predict(params)
        else:
            pred = predict_columns(params, self._offsets, g.g0, g.g1, self.profile, g.gc)
        cols, left, right, kept = np.empty(shape), np.empty(shape), np.empty(shape), np.empty(shape)
        # `_confidence` and the inliers' columns, edges and strengths, in one compiled pass
        confidence, n_valid = kernels.track_outputs(
            inl, _kernel_array(pred), valid, self._solid_k, float(W), n_inl, centre, x1, x2, strength, cols, left, right, kept
        )
        if n_valid < 0:
            raise RuntimeError("guided search: the road prediction does not fit the scan geometry")
        if not self._acceptable_counts(params, n_inl, n_rows, confidence):
            self._track_fail = "fit"
            return None
        if seeded and (confidence < cfg.seed_min_confidence or n_inl < 2 * cfg.min_points or not self._seed_layout(inl)):
            self._track_fail = "seed"
            return None
        pl = params.tolist()
        fit = LaneFit(pl[0], pl[1], pl[2], rms, n_inl, n_rows, tuple(pl[2:]))
        if learned and confidence >= 0.6 and n_inl >= 2 * cfg.min_points:
            stats.learn(cols, inl, None if seeded else self._prev_pred)
        self._prev_fit = fit
        self._prev_pred = pred
        return MarkObservation(
            g.rows_px, cols, left, right, kept, inl, pred, fit, True, True, False, confidence, n_valid,
        )

    def _full_search(
        self, cand: Candidates, x: FloatArray, y: FloatArray
    ) -> tuple[FloatArray, BoolArray, IntArray, FloatArray, float] | None:
        """Hough votes over every candidate, label-shifted twins, refinement, evidence scoring."""
        if cand.count < self.config.min_points:
            return None
        pres = cand.present
        w = np.minimum(cand.strength[pres], 3.0)
        xv, yv = x[pres], y[pres]
        if len(w) > 48:  # the strongest candidates are enough to vote (noise makes many weak ones)
            top = np.argsort(-w)[:48]
            xv, yv, w = xv[top], yv[top], w[top]
        hyp = hough_hypotheses(xv, yv, w, self._offsets, self.grid, n_peaks=3, profile=self.profile)
        spacing = self.lane.spacing_m
        shift = np.zeros((3, self.profile.n_params))
        shift[:, 0] = [0.0, -spacing, spacing]
        hyps = (hyp[:, None, :] + shift[None]).reshape(-1, self.profile.n_params)
        if self._prev_fit is not None:
            hyps = np.vstack([hyps, self._prev_fit.params[None]])
        if len(hyps) == 0:
            return None
        # refine every hypothesis once, keep the three best, refine those again
        pts = self._points(cand, x, y)  # formed once for the four passes below
        hyps = self._refine(hyps, cand, x, y, rounds=1, pts=pts)
        score = self._score(hyps, cand, x, y, pts)[0]
        hyps = self._refine(hyps[np.argsort(-score)[:3]], cand, x, y, rounds=1, pts=pts)
        score, support, label, inlier, pred = self._score(hyps, cand, x, y, pts)
        if self.config.use_statistics and self.statistics.n_samples > 0:
            # the prior of mark positions breaks ties between labellings of the same lines
            pp = self.statistics.prior_probability(pred)  # (H, M, R)
            ratio = pp * self.statistics.bins
            score = score + 0.5 * np.sum(np.where(support > 0, np.log(np.maximum(ratio, 1e-3)), 0.0), axis=(1, 2)) * min(
                1.0, self.statistics.n_frames / 50.0
            )
        best = int(np.argmax(score))
        params = hyps[best]
        lab = label[best]
        inl_c = inlier[best]
        # per (mark, row) keep the strongest inlier candidate
        strength = np.where(inl_c, cand.strength, 0.0)
        pick = np.zeros((N_MARKS, self.geometry.n_rows), dtype=np.int64)
        valid = np.zeros((N_MARKS, self.geometry.n_rows), dtype=bool)
        for m in range(N_MARKS):
            sm = np.where(lab == m, strength, 0.0)
            pick[m] = np.argmax(sm, axis=1)
            valid[m] = np.take_along_axis(sm, pick[m][:, None], axis=1)[:, 0] > 0
        if np.count_nonzero(valid) < self.config.min_points:
            return None
        r_idx = np.broadcast_to(np.arange(self.geometry.n_rows)[None, :], pick.shape)
        sig = np.broadcast_to(self._sigma_m[None, :], pick.shape)
        offs = np.broadcast_to(self._offsets[:, None], pick.shape)
        params, f, _ = fit_lane(
            np.nan_to_num(x[r_idx, pick]).ravel(), np.nan_to_num(y[r_idx, pick]).ravel(), offs.ravel(), sig.ravel(),
            params, self._cold_prior, profile=self.profile, iterations=3, active=valid.ravel(),
        )
        gate = np.broadcast_to(self._gate_m[None, :], pick.shape).ravel()
        inl = (valid.ravel() & (np.abs(f) <= gate)).reshape(pick.shape)
        pred = predict_columns(params, self._offsets, self.geometry.g0, self.geometry.g1, self.profile, self.geometry.gc)
        confidence = self._confidence(inl, pred, valid)
        if not self._acceptable(params, inl, confidence):
            return None
        return params, inl, pick, pred, confidence

    def _confidence(self, inl: BoolArray, pred: FloatArray, valid: BoolArray) -> float:
        """The share of in-view solid-mark cells with an inlier, times the inliers' share of the
        valid picks (`kernels.track_confidence`; the guided search gets it with its outputs)."""
        inl_k = np.ascontiguousarray(inl, dtype=bool)
        confidence, n_valid = kernels.track_confidence(
            inl_k, _kernel_array(pred), np.ascontiguousarray(valid, dtype=bool), self._solid_k,
            float(self.geometry.width_px), int(np.count_nonzero(inl_k)),
        )  # fmt: skip
        if n_valid < 0:
            raise RuntimeError("mark search: the road prediction does not fit the scan geometry")
        return float(confidence)

    def _acceptable(self, params: FloatArray, inl: BoolArray, confidence: float) -> bool:
        return self._acceptable_counts(params, int(np.count_nonzero(inl)), int(np.count_nonzero(inl.any(axis=0))), confidence)

    def _acceptable_counts(self, params: FloatArray, n_points: int, n_rows: int, confidence: float) -> bool:
        return (
            n_points >= self.config.min_points
            and n_rows >= self.config.min_rows
            and confidence >= 0.3
            and all(abs(v) < lim for v, lim in zip(params[:3].tolist(), self._param_limits_list, strict=True))
        )

    def _finish(
        self,
        cand: Candidates,
        x: FloatArray,
        y: FloatArray,
        params: FloatArray,
        inl: BoolArray,
        pick: IntArray,
        pred: FloatArray,
        confidence: float,
        guided: bool,
        full: bool,
    ) -> MarkObservation:
        # final fit on the inliers only (the rejected picks no longer pull, even softly)
        r_idx = np.broadcast_to(np.arange(self.geometry.n_rows)[None, :], pick.shape)
        px, py = x[r_idx, pick], y[r_idx, pick]
        sig = np.broadcast_to(self._sigma_m[None, :], pick.shape)
        offs = np.broadcast_to(self._offsets[:, None], pick.shape)
        params, f, z = fit_lane(
            np.nan_to_num(px).ravel(), np.nan_to_num(py).ravel(), offs.ravel(), sig.ravel(),
            params, self._priors(guided), profile=self.profile, iterations=2, active=inl.ravel(),
        )
        pred = predict_columns(params, self._offsets, self.geometry.g0, self.geometry.g1, self.profile, self.geometry.gc)
        fr = f.reshape(pick.shape)[inl]
        wr = 1.0 / sig[inl] ** 2
        rms = float(np.sqrt(np.sum(wr * fr * fr) / np.sum(wr))) if len(fr) else 0.0
        fit = LaneFit(
            float(params[0]), float(params[1]), float(params[2]), rms,
            int(np.count_nonzero(inl)), int(np.count_nonzero(inl.any(axis=0))), tuple(float(k) for k in params[2:]),
        )
        if self.config.use_statistics and confidence >= 0.6 and fit.n_points >= 2 * self.config.min_points:
            cols = np.take_along_axis(cand.centre_px, pick.T, axis=1).T
            self.statistics.learn(cols, inl, self._prev_pred)
        self._prev_fit = fit
        self._prev_pred = pred
        return self._observation(cand, pick, inl, fit, pred, True, guided, full, confidence)

    def _observation(
        self,
        cand: Candidates,
        pick: IntArray | None,
        inl: BoolArray | None,
        fit: LaneFit | None,
        pred: FloatArray | None,
        found: bool,
        guided: bool,
        full: bool,
        confidence: float,
    ) -> MarkObservation:
        shape = (N_MARKS, self.geometry.n_rows)
        if pick is None or inl is None:
            nan = np.full(shape, np.nan)
            return MarkObservation(
                self.geometry.rows_px, nan, nan.copy(), nan.copy(), np.zeros(shape), np.zeros(shape, dtype=bool),
                nan.copy() if pred is None else pred, fit, found, guided, full, confidence, cand.count,
            )

        def take(a: FloatArray) -> FloatArray:
            return np.where(inl, np.take_along_axis(a, pick.T, axis=1).T, np.nan)

        return MarkObservation(
            self.geometry.rows_px,
            take(cand.centre_px),
            take(cand.left_px),
            take(cand.right_px),
            np.where(inl, np.take_along_axis(cand.strength, pick.T, axis=1).T, 0.0),
            inl.copy(),
            np.full(shape, np.nan) if pred is None else pred,
            fit,
            found,
            guided,
            full,
            confidence,
            cand.count,
        )
