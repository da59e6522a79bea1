"""The guided search: each mark looked for only inside its most probable window on each row.

Windows come from the statistical database (`statistics.MarkStatistics`: the learned
distribution of the change from the previous frame's prediction), or the fixed association gate
where a cell has not learned enough yet (and always in ``search="tracking"`` mode). Only the
windows are filtered, a weaker mark is accepted there (``window_threshold_ratio``: the database
vouches for the place), picks improbable given the same mark on the row below are dropped (the
vertical table), and the road model is refitted from the previous frame's. When that fails the
mark detector (`marks.MarkDetector`) falls back to the full search.

Seeded (no previous frame to start from, `MarkConfig.seeded_search`): each mark is searched
inside the window of its learned prior P(column) instead, a pick scored by its stripe response
plus the log prior, and the road fitted from scratch.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, NamedTuple

import numpy as np
from numpy.typing import NDArray

from system_pc.perception import candidates_kernels, fit_kernels, statistics_kernels, track_kernels
from system_pc.perception.fit import RowPredictor, limits, predict_columns
from system_pc.perception.kernel_args import kernel_array
from system_pc.perception.lane_model import CurvatureProfile
from system_pc.perception.scan import ScanGeometry
from system_pc.perception.statistics import MarkStatistics
from system_pc.perception.track_kernels import Observed, PickPoints, Picks

if TYPE_CHECKING:
    from system_pc.perception.marks import MarkConfig

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]

THRESHOLD_RENEWAL_FRAMES = 4
"""The rows' detection thresholds are renewed every this many frames (noise and brightness move
slowly)."""


class Tracked(NamedTuple):
    """What the guided search found: the road ``params`` fitted on the inlier picks ``inliers``
    (M, R) (their count, rows, weighted RMS [m]), its predicted columns, the confidence and the
    valid picks, and the inliers' columns, edges and strengths (NaN / 0 elsewhere)."""

    params: FloatArray
    n_inliers: int
    n_rows: int
    rms_m: float
    predicted_px: FloatArray
    confidence: float
    n_valid: int
    inliers: BoolArray
    observed: Observed
    learned: bool
    """Whether the windows came from the database (then the frame may teach it)."""


class GuidedSearch:
    """The guided window search for fixed scan rows, marks and configuration, with its buffers
    and the rows' detection thresholds (renewed every `THRESHOLD_RENEWAL_FRAMES` frames)."""

    def __init__(
        self,
        geometry: ScanGeometry,
        config: MarkConfig,
        profile: CurvatureProfile,
        offsets_m: FloatArray,
        solid: BoolArray,
        sigma_m: FloatArray,
        gate_m: FloatArray,
        gate_px: FloatArray,
    ) -> None:
        g = geometry
        self.geometry, self.config, self.profile = g, config, profile
        R, W, M = g.n_rows, g.width_px, len(offsets_m)
        self.offsets_m = np.ascontiguousarray(offsets_m, dtype=np.float64)
        self.solid = np.ascontiguousarray(solid, dtype=bool)
        self.gate_m = gate_m
        self._cs2 = np.zeros((R, W + 1))
        # the stripe operators per row, and how far from a stripe's centre its edges are looked for
        reach = np.ceil(g.max_width_px / 2.0 + 1.0).astype(np.int64)
        self._ops = (g.stripe_px, g.flank_px, g.gap_px, g.operator_px, reach)
        # the rows' detection thresholds sample every 4th start column
        sub = np.arange(0, W + 1, 4)
        ix = {
            k: np.ascontiguousarray(g.index[k][:, sub], dtype=np.int64)
            for k in ("in_a", "in_b", "l_a", "l_b")
        }
        self._samples = (
            ix["in_a"],
            ix["in_b"],
            ix["l_a"],
            ix["l_b"],
            np.ascontiguousarray(g.stripe_px, dtype=np.float64),
            np.ascontiguousarray(g.flank_px, dtype=np.float64),
            np.ascontiguousarray(g.fits[:, sub], dtype=bool),
        )
        self._thr: FloatArray | None = None
        self._low = np.zeros(0)
        self._thr_age = 0
        self._no_table = np.ones(1)
        self.gate_lo = np.ascontiguousarray(np.broadcast_to(-gate_px[None, :], (M, R)))
        self.gate_hi = np.ascontiguousarray(np.broadcast_to(gate_px[None, :], (M, R)))
        self._windows_key: object = None
        self._windows_cache: tuple[FloatArray, FloatArray, FloatArray | None] = (
            self.gate_lo,
            self.gate_hi,
            None,
        )
        self._ground = (
            np.ascontiguousarray(g.gc, dtype=np.float64),
            g.g0[:, 0].copy(),
            g.g1[:, 0].copy(),
            g.g0[:, 1].copy(),
            g.g1[:, 1].copy(),
            np.ascontiguousarray(sigma_m, dtype=np.float64),
        )
        # the windows' picks and their fit points (mark, row, x, y, sigma, offset), room for
        # every (m, r): work buffers, rewritten every frame
        f = np.empty
        self._picks: Picks = (
            np.empty((M, R), dtype=bool),
            f((M, R)),
            f((M, R)),
            f((M, R)),
            f((M, R)),
            f((M, R)),
        )
        n = M * R
        self._all = np.ones(n, dtype=bool)
        self._residual = np.empty(n)
        self._inlier_points = np.empty(n, dtype=bool)
        self._robust = (0, 2.0, 4.5)
        self._limits = limits(profile.n_params)
        self._solid_col = self.solid[:, None]
        self._points: PickPoints = (
            np.empty(n, np.int64),
            np.empty(n, np.int64),
            f(n),
            f(n),
            f(n),
            f(n),
        )
        self._rows = (
            RowPredictor(self.offsets_m, g.g0, g.g1, g.row_basis)
            if g.row_basis is not None
            else None
        )

    def reset(self) -> None:
        """Forget the rows' thresholds (the picture jumped)."""
        self._thr = None

    def windows(
        self, statistics: MarkStatistics
    ) -> tuple[FloatArray, FloatArray, FloatArray | None]:
        """(lo, hi, probability or None) of the windows, (M, R) [px] and (M * R * (2T+1),) flat
        with 1.0 in cells not ready yet; renewed with the database."""
        if not self.config.use_statistics:
            return self.gate_lo, self.gate_hi, None
        win = statistics.temporal_windows()
        if self._windows_key is not win:
            slo, shi, ready, prob = win
            self._windows_cache = (
                np.where(ready, slo, self.gate_lo),
                np.where(ready, shi, self.gate_hi),
                np.where(ready[:, :, None], prob, 1.0).ravel(),
            )
            self._windows_key = win
        return self._windows_cache

    def thresholds(self, bands: NDArray[np.float32]) -> tuple[FloatArray, FloatArray]:
        """The rows' detection thresholds (R,) and the weakest peak a window accepts (R,)
        (``window_threshold_ratio`` of it), renewed every `THRESHOLD_RENEWAL_FRAMES` frames from
        the cumulative sums of these ``bands`` (`candidates_kernels.row_thresholds`)."""
        if self._thr is None or self._thr_age >= THRESHOLD_RENEWAL_FRAMES:
            thr = np.empty(self.geometry.n_rows)
            cfg = self.config
            if not candidates_kernels.row_thresholds(
                self._cs2.ravel(),
                self._samples,
                bands,
                float(cfg.threshold_sigma),
                float(cfg.min_contrast_rel),
                thr,
            ):
                raise RuntimeError("guided search: the bands do not fit the scan geometry")
            self._thr = thr
            self._low = thr * cfg.window_threshold_ratio
            self._thr_age = 0
        self._thr_age += 1
        return self._thr, self._low

    def search(
        self,
        bands: NDArray[np.float32],
        prev_pred: FloatArray,
        init: FloatArray,
        prior: tuple[FloatArray, FloatArray],
        statistics: MarkStatistics,
        seeded: bool = False,
    ) -> Tracked | str:
        """One frame's guided search from the previous frame's predicted columns ``prev_pred``
        (M, R) and road ``init``, with the fit's ``prior``: `Tracked`, or why it failed
        (``"view"``, ``"window"``, ``"points"``, ``"vertical"``, ``"inliers"``)."""
        g, cfg = self.geometry, self.config
        W = g.width_px
        prev = kernel_array(prev_pred)
        use = (prev >= -4.0) & (prev <= W + 4.0)  # False where NaN
        n_use = int(np.count_nonzero(use & self._solid_col))
        if seeded:
            lo, hi, prob = self.gate_lo, self.gate_hi, None
            learned = True
        else:
            lo, hi, prob = self.windows(statistics)
            learned = prob is not None
        if n_use < cfg.min_rows:
            return "view"
        bands32 = np.ascontiguousarray(bands, dtype=np.float32)
        track_kernels.row_cumsum(bands32, self._cs2)
        thr, low = self.thresholds(bands32)
        if seeded:
            # the learned prior of the mark's column, relative to uniform: a pick's score is its
            # stripe response in threshold units (a log likelihood ratio scale) plus the log prior
            prior_ratio = statistics.prior_windows()[4]
            scores = (
                track_kernels.MODE_PRIOR,
                prior_ratio,
                statistics.bins,
                statistics.range,
                statistics.scale,
            )
        elif learned:
            # the stripe response times P(change from the prediction) of the temporal table
            assert prob is not None
            cells = 2 * statistics.range + 1
            scores = (track_kernels.MODE_TEMPORAL, prob, cells, statistics.range, statistics.scale)
        else:
            scores = (
                track_kernels.MODE_GATE,
                self._no_table,
                1,
                statistics.range,
                statistics.scale,
            )
        shape = prev.shape
        picks = self._picks
        windows = (prev, use, lo, hi)  # lo, hi: contiguous, as the windows are cached
        n, n_peaks = track_kernels.window_search(
            self._cs2, windows, self._ops, thr, low, scores, picks
        )
        if n <= 2:
            return "window"
        if n_peaks < cfg.min_points:
            return "points"
        # one stripe cannot be two marks (the weaker claim loses), and a pick improbable above
        # the same mark's pick on the row below is dropped (the database's vertical table)
        valid, centre, _, _, _, strength = picks
        n_left = statistics_kernels.resolve_picks(
            valid, centre, strength, learned, statistics.vertical_table()
        )
        if n_left < cfg.min_points:
            return "vertical"
        # fit from the previous frame's road, on the picks
        pts = self._points
        n_pts = track_kernels.pick_points(valid, centre, self._ground, self.offsets_m, pts)
        if n_pts < 0:
            raise RuntimeError("guided search: pick buffers do not fit the scan geometry")
        mi, ri = pts[0][:n_pts], pts[1][:n_pts]
        px, py, sig, offs_m = pts[2][:n_pts], pts[3][:n_pts], pts[4][:n_pts], pts[5][:n_pts]
        basis = g.row_basis[ri] if g.row_basis is not None else self.profile.basis(px)
        inl = np.empty(shape, dtype=bool)
        params = np.empty(self.profile.n_params)
        points = (px, py, offs_m, sig, self._all[:n_pts], basis)
        mu, lam = prior
        n_inl, n_rows, rms = fit_kernels.gated_fit(
            points,
            kernel_array(init),
            (kernel_array(mu), kernel_array(lam), self._limits),
            self._robust,
            (mi, ri, self.gate_m, cfg.min_points),
            (params, self._residual[:n_pts], self._inlier_points[:n_pts], inl),
        )
        if n_inl < 0:
            raise RuntimeError("guided search: the fit points do not fit the scan geometry")
        if n_inl < cfg.min_points:
            return "inliers"
        if self._rows is not None:
            pred = self._rows.predict(params)
        else:
            pred = predict_columns(params, self.offsets_m, g.g0, g.g1, self.profile, g.gc)
        observed = (np.empty(shape), np.empty(shape), np.empty(shape), np.empty(shape))
        # the confidence and the inliers' columns, edges and strengths, in one compiled pass
        confidence, n_valid = track_kernels.track_outputs(
            inl, kernel_array(pred), picks, self.solid, float(W), observed
        )
        if n_valid < 0:
            raise RuntimeError("guided search: the road prediction does not fit the scan geometry")
        return Tracked(
            params,
            n_inl,
            n_rows,
            rms,
            pred,
            float(confidence),
            int(n_valid),
            inl,
            observed,
            learned,
        )


__all__ = ["THRESHOLD_RENEWAL_FRAMES", "GuidedSearch", "Tracked"]
