"""Road-mark extraction with edge operators, guided by a learned statistical database (paper §4).

The paper's System-PC finds the road marks "with edge operators" helped by "a self-created
statistical database storing the conditional probabilities of road mark positions", which makes
the extraction "faster and more reliable". `MarkDetector` runs that search on the scan rows of
every frame; its stages are modules of their own, in the order the data flows:

1. `scan` — the scan rows (`ScanGeometry`) and their luma (`scan_bands`);
2. `candidates` — the edge operators: bright stripes between a rising and a falling edge;
3. `hypotheses` — the road from scratch: Hough votes, label-shifted twins, scoring, refinement;
4. `fit` — the robust road-model fit and every mark's predicted column on every row;
5. `track` — the guided search inside the database's most probable windows;
6. `statistics` — the database (`MarkStatistics`), learned online from confident frames;
7. `observation` — the result (`MarkObservation`) and its confidence.

A frame is tracked (`track`) from the previous frame's road when there is one; only when that
fails, or right after a jump, comes the full search (`candidates` → `hypotheses` → `fit`), with
the learned prior breaking ties between labellings; both finish with a fit on the inliers, and a
confident frame teaches the database.

``search="tracking"`` runs the guided search with fixed windows and no database, ``"full"`` the
full search on every frame: the baselines against which the database is measured
(`bench/perception_accuracy.py`). The statistics persist with the knowledge base through
`MarkStatistics.to_arrays()` / `from_arrays()`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import ClassVar

import numpy as np
from numpy.typing import NDArray

from common.config import Config, setting
from system_pc.errors import PerceptionConfigError, PerceptionInputError
from system_pc.perception import observation
from system_pc.perception.camera_model import CameraModel
from system_pc.perception.candidates import Candidates, find_candidates
from system_pc.perception.fit import fit_lane
from system_pc.perception.hypotheses import HoughGrid, Hypotheses
from system_pc.perception.lane_model import CurvatureProfile, LaneFit, LaneGeometry
from system_pc.perception.observation import MarkObservation
from system_pc.perception.scan import ScanGeometry
from system_pc.perception.statistics import N_MARKS, MarkStatistics
from system_pc.perception.track import GuidedSearch, Tracked

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]
BoolArray = NDArray[np.bool_]

SEARCH_MODES = ("statistics", "tracking", "full")


@dataclass(frozen=True)
class MarkConfig(Config):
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
      Off by default: it shortens the perception tail, but a seeded start that settles on the
      wrong marks teaches and steers from wrong situations (docs/decisions.md, "seeded
      search"). Enable it only with that measured.
    """

    section: ClassVar[str] = "marks"
    error: ClassVar[type[Exception]] = PerceptionConfigError

    near_m: float = setting(3.0, ge=0.5, le=200.0)
    far_m: float = setting(20.0, ge=0.5, le=200.0)
    n_rows: int = setting(16, ge=2, le=64)
    rows_px: tuple[int, ...] | None = setting(
        None,
        test=lambda rows: len(rows) >= 2 and min(rows) >= 0 and len(set(rows)) == len(rows),
        test_says="needs at least two distinct non-negative rows",
    )
    band_rows: int = setting(1, ge=1, test=lambda n: n % 2 == 1, test_says="must be odd")
    field: str = setting("even", choices=("even", "odd", "both"))
    window_threshold_ratio: float = setting(0.6, ge=0.1, le=1.0)
    threshold_sigma: float = setting(4.0, gt=0.0)
    min_contrast_rel: float = setting(0.06, ge=0.0, lt=1.0)
    max_candidates_per_row: int = setting(12, ge=3)
    sigma_px: float = setting(0.7, gt=0.0)
    gate_m: float = setting(0.35, gt=0.0)
    model_error_m: float = setting(0.05, gt=0.0)
    motion_prior: bool = True
    offset_step_std_m: float = setting(0.03, gt=0.0)
    heading_step_std_rad: float = setting(0.02, gt=0.0)
    curvature_knot_m: float = setting(6.0, ge=1.0, le=50.0)
    curvature_knots: int = setting(5, ge=1, le=12)
    curvature_std_1pm: float = setting(0.05, gt=0.0)
    curvature_track_std_1pm: float = setting(0.002, gt=0.0)
    curvature_hold_std_1pm: float = setting(0.004, gt=0.0)
    curvature_slope_std_1pm: float = setting(0.036, gt=0.0)
    curvature_bend_std_1pm: float = setting(0.01, gt=0.0)
    search: str = setting("statistics", choices=SEARCH_MODES)
    statistics_bins: int = setting(40, ge=4, le=256)
    temporal_range_px: int = setting(24, ge=2, le=200)
    min_count: float = setting(30.0, ge=1.0)
    window_level: float = setting(0.02, gt=0.0, lt=1.0)
    forget_count: float = setting(5000.0, gt=0.0)
    min_points: int = setting(5, ge=3)
    min_rows: int = setting(3, ge=2)
    seeded_search: bool = False
    seed_min_frames: int = setting(200, ge=1)
    seed_min_confidence: float = setting(0.7, gt=0.0, le=1.0)

    def check(self) -> None:
        if self.near_m >= self.far_m:
            raise self.invalid("near_m", f"must be < far_m ({self.far_m:g})")
        if self.forget_count <= 2 * self.min_count:
            raise self.invalid("forget_count", f"must be > 2 * min_count ({self.min_count:g})")

    @property
    def profile(self) -> CurvatureProfile:
        return CurvatureProfile(self.curvature_knot_m, self.curvature_knots)

    @property
    def use_statistics(self) -> bool:
        return self.search == "statistics"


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
        self.config = cfg = config or MarkConfig()
        self.lane = lane or LaneGeometry()
        self.geometry = g = ScanGeometry.build(camera, cfg, self.lane)
        self.grid = grid or HoughGrid()
        if statistics is None:
            statistics = MarkStatistics(g.n_rows, g.width_px, cfg)
        elif statistics.n_rows != g.n_rows or statistics.width_px != g.width_px:
            raise PerceptionConfigError(
                f"mark statistics for {statistics.n_rows} rows at {statistics.width_px} px "
                "do not fit "
                f"{g.n_rows} scan rows at {g.width_px} px"
            )
        self.statistics = statistics
        self.profile = cfg.profile
        offsets, solid = self.lane.offsets_m, self.lane.solid
        # a detection's lateral uncertainty: its pixel error on the ground, plus the road model's
        # own error, which grows with distance (a curvature change the model cannot follow
        # displaces the road by ~ rate * x^3 / 6); far rows then steer the curvature, not d
        x_row = (g.g0[:, 0] + g.g1[:, 0] * (g.width_px / 2.0)) / (1.0 + g.gc * (g.width_px / 2.0))
        sigma_m = np.hypot(
            np.maximum(cfg.sigma_px * g.metres_per_px, 0.005),
            cfg.model_error_m * (x_row / 10.0) ** 2,
        )
        gate_px = np.maximum(cfg.gate_m / g.metres_per_px, 3.0)
        # the association gate follows the pixel error only: the model's own error is not a
        # licence to accept a neighbouring mark on the far rows, where marks are few px apart
        gate_m = np.maximum(cfg.gate_m, 3.0 * cfg.sigma_px * g.metres_per_px)
        slope, bend = cfg.curvature_slope_std_1pm, cfg.curvature_bend_std_1pm
        self._cold_prior = self.profile.prior(0.0, cfg.curvature_std_1pm, slope, bend)
        self._track_lam = self.profile.prior(0.0, cfg.curvature_track_std_1pm, slope, bend)[1]
        self._hold_lam = self.profile.prior(0.0, cfg.curvature_hold_std_1pm, slope, bend)[1]
        self._knot_t = np.arange(self.profile.n_knots) * self.profile.knot_spacing_m
        self.hypotheses = Hypotheses(
            g, self.profile, offsets, solid, gate_m, sigma_m, self._cold_prior
        )
        self.guided = GuidedSearch(g, cfg, self.profile, offsets, solid, sigma_m, gate_m, gate_px)
        self._param_limits = (0.999 * np.array([self.lane.lane_width_m + 3.0, 0.8, 0.1])).tolist()
        self._prev_fit: LaneFit | None = None
        self._prev_pred: FloatArray | None = None
        self._travel_m: float | None = None
        self.counters = {"frames": 0, "guided": 0, "full_search": 0, "lost": 0}
        self.last_trigger = "start"
        """Why the last frame's search ran the way it did: ``"guided"``, or the full search's
        trigger: ``"start"`` (no previous frame: first frame or `reset`), ``"lost"`` (the frame
        before found no road), ``"track:<reason>"`` (the guided search failed)."""
        self._lost = False

    def reset(self) -> None:
        self._prev_fit = None
        self._prev_pred = None
        self.guided.reset()
        self._lost = False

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

    # -- the search -------------------------------------------------------------------------
    def detect(self, bands: NDArray[np.float32], travel_m: float | None = None) -> MarkObservation:
        """Marks of one frame from its scan-row bands (`scan.scan_bands`).

        ``travel_m``: distance driven since the previous frame, when known (speed x frame period
        from the vehicle's odometry); it lets the road's curvature seen before carry over.
        """
        cfg = self.config
        g = self.geometry
        if not isinstance(bands, np.ndarray) or bands.shape != (g.n_rows, g.width_px):
            # the compiled passes index the bands' tables unchecked: refuse any other layout here
            raise PerceptionInputError(
                f"mark search: bands of shape {getattr(bands, 'shape', None)} "
                "do not fit the scan geometry "
                f"({g.n_rows} rows x {g.width_px} px); use scan_bands with this detector's geometry"
            )
        if travel_m is None or not math.isfinite(travel_m):
            self._travel_m = None
        else:
            self._travel_m = float(min(max(travel_m, 0.0), 10.0))
        self.counters["frames"] += 1
        # why a full search would run: no previous frame (a start, or it was lost) or the guided
        # search failed
        trigger = ("lost" if self._lost else "start") if self._prev_pred is None else "track:mode"
        if cfg.search != "full" and self._prev_pred is not None:
            obs, why = self._track(bands)
            if obs is not None:
                self.counters["guided"] += 1
                self.last_trigger = "guided"
                return obs
            trigger = f"track:{why}"
        cand = find_candidates(bands, g, cfg)
        x, y = cand.ground(g)
        if self._seed_ready():
            seed = self._seed_hypothesis(cand, x, y)
            if seed is not None:
                hyp = seed[0]
                saved = (self._prev_fit, self._prev_pred)
                self._prev_fit = LaneFit(
                    float(hyp[0]),
                    float(hyp[1]),
                    float(hyp[2]),
                    0.0,
                    0,
                    0,
                    tuple(float(k) for k in hyp[2:]),
                )
                self._prev_pred = seed[1]
                obs, _ = self._track(bands, seeded=True)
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
            return observation.from_candidates(
                g.rows_px,
                cand,
                None,
                None,
                None,
                None,
                found=False,
                guided=False,
                full=True,
                confidence=0.0,
            )
        params, inl, pick, pred, confidence = result
        return self._finish(cand, x, y, params, inl, pick, confidence)

    def _track(
        self, bands: NDArray[np.float32], seeded: bool = False
    ) -> tuple[MarkObservation | None, str]:
        """The guided search (`track.GuidedSearch`) from the previous frame's road, accepted
        (the fit plausible and confident enough) or not: (observation, "") or (None, why).

        ``seeded``: the previous frame is the database's most probable Hough peak instead
        (`_seed_hypothesis`): the road is fitted from scratch, and it must be surer than a
        tracked one (confidence >= ``seed_min_confidence``, a full mark layout): it replaces the
        full search only when it is sure.
        """
        cfg = self.config
        assert self._prev_pred is not None and self._prev_fit is not None
        prior = self._cold_prior if seeded else self._priors(True)
        found = self.guided.search(
            bands, self._prev_pred, self._prev_fit.params, prior, self.statistics, seeded
        )
        if isinstance(found, str):
            return None, found
        t: Tracked = found
        if not self._acceptable(t.params, t.n_inliers, t.n_rows, t.confidence):
            return None, "fit"
        if seeded and (
            t.confidence < cfg.seed_min_confidence
            or t.n_inliers < 2 * cfg.min_points
            or not self._seed_layout(t.inliers)
        ):
            return None, "seed"
        pl = t.params.tolist()
        fit = LaneFit(pl[0], pl[1], pl[2], t.rms_m, t.n_inliers, t.n_rows, tuple(pl[2:]))
        cols, left, right, kept = t.observed
        if t.learned and t.confidence >= 0.6 and t.n_inliers >= 2 * cfg.min_points:
            self.statistics.learn(cols, t.inliers, None if seeded else self._prev_pred)
        self._prev_fit = fit
        self._prev_pred = t.predicted_px
        obs = MarkObservation(
            self.geometry.rows_px,
            cols,
            left,
            right,
            kept,
            t.inliers,
            t.predicted_px,
            fit,
            True,
            True,
            False,
            t.confidence,
            t.n_valid,
        )
        return obs, ""

    def _seed_hypothesis(
        self, cand: Candidates, x: FloatArray, y: FloatArray
    ) -> tuple[FloatArray, FloatArray] | None:
        """The road the database finds most probable among the Hough peaks, refined once.

        The strongest Hough peaks and their label-shifted twins are scored on the evidence and
        on the learned prior P(column) of the columns they predict (which labelling of the lines
        the database has seen); the best is refined once. (params, predicted columns) or None.
        """
        if cand.count < self.config.min_points:
            return None
        hyps = self.hypotheses.vote(cand, x, y, self.grid, self.lane.spacing_m)
        if len(hyps) == 0:
            return None
        pts = self.hypotheses.points(cand, x, y)
        score, support, _, _, pred = self.hypotheses.score(hyps, cand, x, y, pts)
        ratio = self.statistics.prior_probability(pred) * self.statistics.bins
        score = score + 0.5 * np.sum(
            np.where(support > 0, np.log(np.maximum(ratio, 1e-3)), 0.0), axis=(1, 2)
        )
        best = self.hypotheses.refine(
            hyps[int(np.argmax(score))][None], cand, x, y, rounds=1, pts=pts
        )[0]
        return best, self.hypotheses.predict(best)

    def _seed_ready(self) -> bool:
        """Whether the database has learned enough for a seeded search
        (`MarkConfig.seeded_search`)."""
        cfg = self.config
        return (
            cfg.seeded_search
            and cfg.use_statistics
            and self.statistics.n_frames >= cfg.seed_min_frames
        )

    def _seed_layout(self, inl: BoolArray) -> bool:
        """Two marks, each seen on ``min_rows`` rows: a single line could be any of the three."""
        rows_per_mark = np.count_nonzero(inl, axis=1)
        return int(np.count_nonzero(rows_per_mark >= self.config.min_rows)) >= 2

    def _full_search(
        self, cand: Candidates, x: FloatArray, y: FloatArray
    ) -> tuple[FloatArray, BoolArray, IntArray, FloatArray, float] | None:
        """Hough votes over every candidate, label-shifted twins, refinement, evidence scoring,
        then the best hypothesis fitted on its strongest inlier per (mark, row)."""
        if cand.count < self.config.min_points:
            return None
        hyp = self.hypotheses
        hyps = hyp.vote(cand, x, y, self.grid, self.lane.spacing_m)
        if self._prev_fit is not None:
            hyps = np.vstack([hyps, self._prev_fit.params[None]])
        if len(hyps) == 0:
            return None
        # refine every hypothesis once, keep the three best, refine those again
        pts = hyp.points(cand, x, y)  # formed once for the four passes below
        hyps = hyp.refine(hyps, cand, x, y, rounds=1, pts=pts)
        score = hyp.score(hyps, cand, x, y, pts)[0]
        hyps = hyp.refine(hyps[np.argsort(-score)[:3]], cand, x, y, rounds=1, pts=pts)
        score, support, label, inlier, pred = hyp.score(hyps, cand, x, y, pts)
        stats = self.statistics
        if self.config.use_statistics and stats.n_samples > 0:
            # the prior of mark positions breaks ties between labellings of the same lines
            ratio = stats.prior_probability(pred) * stats.bins  # (H, M, R)
            tie = np.sum(np.where(support > 0, np.log(np.maximum(ratio, 1e-3)), 0.0), axis=(1, 2))
            score = score + 0.5 * tie * min(1.0, stats.n_frames / 50.0)
        best = int(np.argmax(score))
        params = hyps[best]
        lab = label[best]
        # per (mark, row) keep the strongest inlier candidate
        strength = np.where(inlier[best], cand.strength, 0.0)
        R = self.geometry.n_rows
        pick = np.zeros((N_MARKS, R), dtype=np.int64)
        valid = np.zeros((N_MARKS, R), dtype=bool)
        for m in range(N_MARKS):
            sm = np.where(lab == m, strength, 0.0)
            pick[m] = np.argmax(sm, axis=1)
            valid[m] = np.take_along_axis(sm, pick[m][:, None], axis=1)[:, 0] > 0
        if np.count_nonzero(valid) < self.config.min_points:
            return None
        px, py, offs, sig = self._pick_arrays(x, y, pick)
        params, f, _ = fit_lane(
            px,
            py,
            offs,
            sig,
            params,
            self._cold_prior,
            profile=self.profile,
            iterations=3,
            active=valid.ravel(),
        )
        gate = np.broadcast_to(hyp.gate_m[None, :], pick.shape).ravel()
        inl = (valid.ravel() & (np.abs(f) <= gate)).reshape(pick.shape)
        pred = hyp.predict(params)
        confidence = observation.confidence(
            inl, pred, valid, hyp.solid, float(self.geometry.width_px)
        )
        if not self._acceptable(
            params, int(np.count_nonzero(inl)), int(np.count_nonzero(inl.any(axis=0))), confidence
        ):
            return None
        return params, inl, pick, pred, confidence

    def _pick_arrays(self, x: FloatArray, y: FloatArray, pick: IntArray) -> tuple[FloatArray, ...]:
        """The picked candidates (M, R) as flat fit points: x, y [m] (NaN read as 0), the mark
        offset and the lateral sigma [m] of each."""
        r_idx = np.broadcast_to(np.arange(self.geometry.n_rows)[None, :], pick.shape)
        sig = np.broadcast_to(self.hypotheses.sigma_m[None, :], pick.shape)
        offs = np.broadcast_to(self.hypotheses.offsets_m[:, None], pick.shape)
        px, py = np.nan_to_num(x[r_idx, pick]).ravel(), np.nan_to_num(y[r_idx, pick]).ravel()
        return px, py, offs.ravel(), sig.ravel()

    def _acceptable(
        self, params: FloatArray, n_points: int, n_rows: int, confidence: float
    ) -> bool:
        """A plausible road: enough inliers on enough rows, confident enough, within the limits."""
        return (
            n_points >= self.config.min_points
            and n_rows >= self.config.min_rows
            and confidence >= 0.3
            and all(
                abs(v) < lim for v, lim in zip(params[:3].tolist(), self._param_limits, strict=True)
            )
        )

    def _finish(
        self,
        cand: Candidates,
        x: FloatArray,
        y: FloatArray,
        params: FloatArray,
        inl: BoolArray,
        pick: IntArray,
        confidence: float,
    ) -> MarkObservation:
        """The full search's final fit on the inliers only (the rejected picks no longer pull,
        even softly); a confident frame teaches the database."""
        px, py, offs, sig = self._pick_arrays(x, y, pick)
        params, f, _ = fit_lane(
            px,
            py,
            offs,
            sig,
            params,
            self._priors(False),
            profile=self.profile,
            iterations=2,
            active=inl.ravel(),
        )
        pred = self.hypotheses.predict(params)
        fr = f.reshape(pick.shape)[inl]
        wr = 1.0 / sig.reshape(pick.shape)[inl] ** 2
        rms = float(np.sqrt(np.sum(wr * fr * fr) / np.sum(wr))) if len(fr) else 0.0
        n_points, n_rows = int(np.count_nonzero(inl)), int(np.count_nonzero(inl.any(axis=0)))
        fit = LaneFit(
            float(params[0]),
            float(params[1]),
            float(params[2]),
            rms,
            n_points,
            n_rows,
            tuple(float(k) for k in params[2:]),
        )
        if (
            self.config.use_statistics
            and confidence >= 0.6
            and fit.n_points >= 2 * self.config.min_points
        ):
            cols = np.take_along_axis(cand.centre_px, pick.T, axis=1).T
            self.statistics.learn(cols, inl, self._prev_pred)
        self._prev_fit = fit
        self._prev_pred = pred
        return observation.from_candidates(
            self.geometry.rows_px,
            cand,
            pick,
            inl,
            fit,
            pred,
            found=True,
            guided=False,
            full=True,
            confidence=confidence,
        )


__all__ = ["SEARCH_MODES", "MarkConfig", "MarkDetector"]
