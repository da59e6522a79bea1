"""The full search's compiled passes against the numpy forms they replaced.

`kernels.stripe_candidates` (candidates), `score_cells` (`MarkDetector._score`) and
`label_points` (`MarkDetector._refine`'s labelling).

`marks.find_candidates` hands the rows' stripe responses to one compiled pass for the peaks,
their suppression, the centres, the edges and the padded layout. The numpy form it replaced,
kept below, is the reference (after the unchanged first half, `marks.stripe_responses`): every
output must be equal to it bit for bit, on synthetic rows with marks of every width and slant, noise, ties and marks at the borders, and
on frames the simulator renders through the analog link.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st
from numba import njit
from numpy.typing import NDArray

from bridge.noise import AnalogLink
from simulator_pc.camera import CameraConfig
from simulator_pc.road import resolve_track
from simulator_pc.simulation import SimConfig, Simulation
from simulator_pc.vehicle import vehicle_preset
from system_pc.perception import kernels
from system_pc.perception.camera_model import CameraModel
from system_pc.perception.lane_model import fit_lane, mark_distance, predict_columns
from system_pc.perception.marks import (
    Candidates,
    MarkConfig,
    MarkDetector,
    ScanGeometry,
    find_candidates,
    scan_bands,
    stripe_responses,
)

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]
BoolArray = NDArray[np.bool_]


def _find_candidates_numpy(
    bands: NDArray[np.float32], geometry: ScanGeometry, config: MarkConfig, low_ratio: float = 1.0
) -> Candidates:
    """`find_candidates` as it was: its first half (unchanged) and then the numpy second half."""
    stripe, thr, cs = stripe_responses(bands, geometry, config)
    return _second_half_numpy(stripe, thr, cs, geometry, config, low_ratio)


def _second_half_numpy(
    stripe: FloatArray, thr: FloatArray, cs: FloatArray, geometry: ScanGeometry, config: MarkConfig, low_ratio: float = 1.0
) -> Candidates:
    """From the stripe responses, thresholds and sums on: what `kernels.stripe_candidates` does."""
    R, W = stripe.shape[0], stripe.shape[1] - 1
    ix = geometry.index
    low = (thr * low_ratio)[:, None]
    sc = stripe[:, 1:-1]
    peak = (sc > low) & (sc >= stripe[:, :-2]) & (sc > stripe[:, 2:])
    rows, px = np.nonzero(peak)
    if len(rows) == 0:
        return _empty(R)
    px = px + 1
    sv = stripe[rows, px]
    # non-maximum suppression: a slanted mark is wider than the box and may peak twice
    if len(rows) > 1:
        wmax = geometry.max_width_px[rows]
        order = np.lexsort((-sv, rows))
        rows, px, sv, wmax = rows[order], px[order], sv[order], wmax[order]
        same = (rows[:, None] == rows[None, :]) & (np.abs(px[:, None] - px[None, :]) < wmax[:, None] * 0.75)
        keep = ~np.tril(same, k=-1).any(axis=1)  # earlier in the order = stronger within the row
        rows, px, sv = rows[keep], px[keep], sv[keep]
    s_m, s_p = stripe[rows, px - 1], stripe[rows, px + 1]
    den = s_m - 2.0 * sv + s_p
    with np.errstate(divide="ignore", invalid="ignore"):
        dp = np.where(np.abs(den) > 1e-9, 0.5 * (s_m - s_p) / den, 0.0)
    centre0 = px + np.clip(dp, -0.5, 0.5) + geometry.stripe_px[rows] / 2.0
    # edges from the box derivative, searched on both sides of the stripe
    k = geometry.operator_px[:, None]
    d = np.where(geometry.dfits, (cs[ix["d_p"]] - 2.0 * cs[ix["in_a"]] + cs[ix["d_m"]]) / k, 0.0)
    reach = np.ceil(geometry.max_width_px[rows] / 2.0 + 1.0).astype(np.int64)
    L = int(reach.max())
    offs = np.arange(L + 1)[None, :]
    c_int = np.rint(centre0).astype(np.int64)[:, None]
    inreach = offs <= reach[:, None]
    li = np.clip(c_int - offs, 1, W - 1)
    ri = np.clip(c_int + offs, 1, W - 1)
    dflat = d.ravel()
    rbase = (rows * (W + 1))[:, None]
    dl_ = np.where(inreach, dflat[rbase + li], -np.inf)
    dr_ = np.where(inreach, -dflat[rbase + ri], -np.inf)
    n = np.arange(len(rows))
    e1i = li[n, np.argmax(dl_, axis=1)]
    e2i = ri[n, np.argmax(dr_, axis=1)]
    e1 = e1i + _parabola(dflat, rows * (W + 1), e1i, W)
    e2 = e2i + _parabola(dflat, rows * (W + 1), e2i, W)
    m1 = dflat[rows * (W + 1) + e1i]
    m2 = -dflat[rows * (W + 1) + e2i]
    half = geometry.stripe_px[rows] / 2.0
    good = (m1 >= 0.3 * sv) & (m2 >= 0.3 * sv) & (e2 > e1)
    x1 = np.where(good, e1, centre0 - half)
    x2 = np.where(good, e2, centre0 + half)
    # a mark cut by the image border has no measurable outer edge: not a candidate
    kr = geometry.operator_px[rows]
    ok = (x1 >= kr + 1) & (x2 <= W - kr - 1) & (x2 - x1 <= geometry.max_width_px[rows] + 1.0)
    if not np.any(ok):
        return _empty(R)
    rows, x1, x2, sv = rows[ok], x1[ok], x2[ok], sv[ok]
    return _pack(rows, x1, x2, sv / thr[rows], R, config.max_candidates_per_row)


def _parabola(d: FloatArray, base: IntArray, i: IntArray, W: int) -> FloatArray:
    """Sub-pixel offset of the extremum of flat d at row base + i from a parabola through 3 samples."""
    a, b, c = d[base + np.maximum(i - 1, 0)], d[base + i], d[base + np.minimum(i + 1, W)]
    den = a - 2.0 * b + c
    with np.errstate(divide="ignore", invalid="ignore"):
        off = np.where(np.abs(den) > 1e-9, 0.5 * (a - c) / den, 0.0)
    return np.clip(off, -0.5, 0.5)


def _empty(R: int) -> Candidates:
    z = np.zeros((R, 1))
    return Candidates(z.copy(), z.copy(), z.copy(), z.copy(), np.zeros((R, 1), dtype=bool))


def _pack(rows: IntArray, x1: FloatArray, x2: FloatArray, strength: FloatArray, R: int, cap: int) -> Candidates:
    """Padded (R, C) layout, the ``cap`` strongest per row kept, left to right within a row."""
    order = np.lexsort((-strength, rows))
    rows, x1, x2, strength = rows[order], x1[order], x2[order], strength[order]
    starts = np.searchsorted(rows, np.arange(R))
    rank = np.arange(len(rows)) - starts[rows]
    keep = rank < cap
    rows, x1, x2, strength, rank = rows[keep], x1[keep], x2[keep], strength[keep], rank[keep]
    C = int(rank.max()) + 1 if len(rank) else 1
    shape = (R, C)
    left = np.full(shape, np.nan)
    right = np.full(shape, np.nan)
    st = np.zeros(shape)
    left[rows, rank] = x1
    right[rows, rank] = x2
    st[rows, rank] = strength
    present = st > 0
    return Candidates((left + right) / 2.0, left, right, st, present)



@pytest.fixture(scope="module")
def detector() -> MarkDetector:
    return MarkDetector(CameraModel())


def assert_same(got: Candidates, ref: Candidates) -> None:
    for name in ("centre_px", "left_px", "right_px", "strength", "present"):
        a, b = getattr(got, name), getattr(ref, name)
        assert a.shape == b.shape and a.dtype == b.dtype, name
        np.testing.assert_array_equal(a, b, err_msg=name)


def synthetic_bands(g: ScanGeometry, seed: int, n_marks: int, noise: float, quantised: bool) -> np.ndarray:
    """Rows of asphalt with marks of random width, contrast and slant, some cut by a border."""
    rng = np.random.default_rng(seed)
    R, W = g.n_rows, g.width_px
    x = np.arange(W)[None, :] + 0.5
    bands = np.full((R, W), rng.uniform(40.0, 160.0)) + rng.uniform(-10.0, 10.0, (R, 1))
    for _ in range(n_marks):
        centre = rng.uniform(-10.0, W + 10.0) + rng.uniform(-3.0, 3.0) * np.arange(R)[:, None]
        width = g.mark_px[:, None] * rng.uniform(0.3, 5.0)
        bands = bands + rng.uniform(5.0, 90.0) * (np.abs(x - centre) < width / 2.0)
    bands = bands + noise * rng.standard_normal((R, W))
    if quantised:  # plateaus: equal responses side by side, equal peaks in a row
        bands = np.round(bands / 16.0) * 16.0
    return np.clip(bands, 0.0, 255.0).astype(np.float32)


@settings(max_examples=150, deadline=None)
@given(
    st.integers(0, 2**32 - 1), st.integers(0, 12), st.floats(0.0, 25.0), st.booleans(), st.sampled_from([1.0, 0.6, 1.4])
)
@example(1, 0, 0.0, False, 1.0)  # a flat road: no candidate at all
@example(2, 12, 0.0, True, 1.0)  # many equal peaks
@example(3, 12, 20.0, False, 0.6)  # noise: more peaks than a row keeps
def test_candidates_equal_the_numpy_form(
    detector: MarkDetector, seed: int, n_marks: int, noise: float, quantised: bool, low_ratio: float
) -> None:
    g, cfg = detector.geometry, detector.config
    bands = synthetic_bands(g, seed, n_marks, noise, quantised)
    assert_same(find_candidates(bands, g, cfg, low_ratio), _find_candidates_numpy(bands, g, cfg, low_ratio))


@pytest.mark.parametrize(("noise", "color"), [("svideo", "gray"), ("harsh", "bgr"), ("camera-on-monitor", "gray")])
def test_candidates_of_rendered_frames_equal_the_numpy_form(noise: str, color: str) -> None:
    cam = CameraConfig(width_px=320, height_px=240, color=color)
    sim = Simulation(resolve_track("gentle"), vehicle_preset("compact"), cam, SimConfig(dt_s=0.04))
    sim.reset(np.random.default_rng(5))
    link = AnalogLink.from_seed(noise, 6)
    det = MarkDetector(CameraModel())
    g, cfg = det.geometry, det.config
    rng = np.random.default_rng(7)
    counts = []
    for _ in range(40):
        img, _record = link.apply(sim.render())
        gray = img if img.ndim == 2 else (img @ np.array([0.114, 0.587, 0.299])).astype(np.uint8)
        bands = scan_bands(gray, g)
        got = find_candidates(bands, g, cfg)
        assert_same(got, _find_candidates_numpy(bands, g, cfg))
        counts.append(got.count)
        sim.step(float(rng.uniform(-0.1, 0.1)))
    assert min(counts) > 0  # the frames had marks to find


def test_the_candidate_pass_refuses_arrays_that_do_not_fit(detector: MarkDetector) -> None:
    g = detector.geometry
    R, W = g.n_rows, g.width_px
    ix = g.index
    stripe, thr, cs = np.zeros((R, W + 1)), np.full(R, 3.0), np.zeros(R * (W + 1))
    bufs = [np.empty((R, 4)) for _ in range(3)]

    def run(stripe: np.ndarray = stripe, thr: np.ndarray = thr, cs: np.ndarray = cs, d_m: np.ndarray = ix["d_m"], out: list[np.ndarray] = bufs) -> int:
        return int(kernels.stripe_candidates(
            stripe, thr, 1.0, cs, d_m, ix["d_p"], ix["in_a"], g.dfits, g.operator_px, g.stripe_px, g.max_width_px, *out
        ))  # fmt: skip

    assert run() == 0  # fits; a flat row has no candidate
    assert run(thr=thr[:-1]) == -1
    assert run(stripe=stripe[:, :-1].copy()) == -1
    assert run(cs=cs[:-40]) == -1  # indices past the sums
    assert run(d_m=ix["d_m"][:-1].copy()) == -1
    assert run(out=[bufs[0], bufs[1], np.empty((R, 3))]) == -1


def test_the_candidate_pass_on_its_boundaries(detector: MarkDetector) -> None:
    """Crafted rows where a comparison meets its bound exactly: a second peak exactly the
    suppression distance from a stronger one is kept; edges exactly 0.3 x the peak are taken."""
    g = dataclasses.replace(detector.geometry, max_width_px=np.full(detector.geometry.n_rows, 8.0))  # gap 6 px
    cfg = detector.config
    R, W = g.n_rows, g.width_px
    stripe = np.zeros((R, W + 1))
    near = 12  # a row with a 3 px stripe: a candidate without edges is 3 px wide, plausible
    stripe[near, 49:52] = [1.0, 5.0, 1.0]
    stripe[near, 55:58] = [1.0, 4.0, 1.0]  # 6 px from the stronger peak: kept ('<', not '<=')
    stripe[near, 61:64] = [1.0, 3.0, 1.0]  # 12 px from the first, 6 from the second: kept too
    stripe[near, 58:61] = [1.0, 2.0, 1.0]  # 3 px from the second: dropped
    row = 8
    stripe[row, 199:202] = [1.0, 5.0, 1.0]
    bands = np.zeros((R, W))
    bands[row, 200:207] = 1.5  # from the box start on, a step of 1.5 = 0.3 x 5.0 up and down: edges at exactly the bound
    cs2 = np.zeros((R, W + 1))
    np.cumsum(bands, axis=1, out=cs2[:, 1:])
    thr = np.full(R, 0.5)
    ref = _second_half_numpy(stripe, thr, cs2.ravel(), g, cfg)
    cap = cfg.max_candidates_per_row
    out = [np.empty((R, cap)) for _ in range(3)]
    ix = g.index
    C = kernels.stripe_candidates(
        stripe, thr, 1.0, cs2.ravel(), ix["d_m"], ix["d_p"], ix["in_a"], g.dfits, g.operator_px, g.stripe_px, g.max_width_px, *out
    )  # fmt: skip
    assert C == ref.left_px.shape[1] == 3
    np.testing.assert_array_equal(out[0][:, :C], ref.left_px)
    np.testing.assert_array_equal(out[1][:, :C], ref.right_px)
    np.testing.assert_array_equal(out[2][:, :C], ref.strength)
    assert np.count_nonzero(ref.present[near]) == 3 and np.count_nonzero(ref.present[row]) == 1
    # the edges were taken (the mark is 7 px wide, not the expected stripe width about its centre)
    assert ref.right_px[row, 0] - ref.left_px[row, 0] == pytest.approx(7.0, abs=0.5)


# --------------------------------------------------------------------------- scoring, refinement

def _score_numpy(
    self: MarkDetector, params: FloatArray, cand: Candidates, x: FloatArray, y: FloatArray
) -> tuple[FloatArray, FloatArray, IntArray, BoolArray, FloatArray]:
    """`MarkDetector._score` as it was in numpy."""
    g = self.geometry
    H = len(params)
    basis = self.profile.basis(np.nan_to_num(x))
    dist = np.abs(
        mark_distance(
            params[:, None, None, None, :], x[None, None], y[None, None], self._offsets[None, :, None, None],
            self.profile, basis[None, None],
        )
    )  # (H, M, R, C)
    label = np.argmin(dist, axis=1)  # (H, R, C)
    dmin = np.take_along_axis(dist, label[:, None], axis=1)[:, 0]
    gate = np.broadcast_to(self._gate_m[:, None], x.shape)
    inlier = cand.present[None] & (dmin <= gate[None])
    s = np.where(inlier, np.minimum(cand.strength[None], 3.0), 0.0)
    support = np.zeros((H, len(self._offsets), g.n_rows))
    hh, rr, cc = np.nonzero(inlier)
    np.maximum.at(support, (hh, label[hh, rr, cc], rr), s[hh, rr, cc])
    pred = predict_columns(params, self._offsets, g.g0, g.g1, self.profile, g.gc)  # (H, M, R)
    view = np.isfinite(pred) & (pred >= 2.0) & (pred <= self.geometry.width_px - 2.0)  # `_in_view` as it was
    missing = view & (support == 0) & self._solid[None, :, None]
    score = support.sum(axis=(1, 2)) - 1.0 * missing.sum(axis=(1, 2))
    return score, support, label, inlier, pred

def _refine_numpy(
    self: MarkDetector, params: FloatArray, cand: Candidates, x: FloatArray, y: FloatArray, rounds: int = 2
) -> FloatArray:
    """`MarkDetector._refine` as it was in numpy (the fits were compiled already)."""
    sig = np.broadcast_to(self._sigma_m[:, None], x.shape).reshape(-1)
    xf, yf = x.reshape(-1), y.reshape(-1)
    xs, ys = np.nan_to_num(xf), np.nan_to_num(yf)
    present = cand.present.reshape(-1)
    gate2 = 2.0 * np.broadcast_to(self._gate_m[:, None], x.shape).reshape(-1)
    basis = self.profile.basis(xs)
    for _ in range(rounds):
        dist = np.abs(
            mark_distance(params[:, None, None, :], xs[None, None], ys[None, None], self._offsets[None, :, None], self.profile, basis[None, None])
        )
        label = np.argmin(dist, axis=1)  # (H, N)
        dmin = np.take_along_axis(dist, label[:, None], axis=1)[:, 0]
        act = present[None] & (dmin <= gate2[None])
        params, _, _ = fit_lane(
            xs[None], ys[None], self._offsets[label], sig[None], params, self._cold_prior,
            profile=self.profile, iterations=3, active=act, basis=basis[None],
        )
    return params


def hypotheses(rng: np.random.Generator, n: int, n_params: int) -> FloatArray:
    h = np.zeros((n, n_params))
    h[:, 0] = rng.uniform(-4.0, 4.0, n)
    h[:, 1] = rng.uniform(-0.3, 0.3, n)
    h[:, 2:] = rng.uniform(-0.04, 0.04, (n, 1)) + rng.uniform(-0.005, 0.005, (n, n_params - 2))
    return h


@settings(max_examples=60, deadline=None)
@given(st.integers(0, 2**32 - 1), st.integers(1, 10), st.integers(0, 12), st.floats(0.0, 20.0), st.integers(1, 3))
@example(1, 4, 0, 0.0, 1)  # no candidate at all: every cell NaN, every label the first mark
def test_scores_and_refinements_equal_the_numpy_forms(
    detector: MarkDetector, seed: int, n_hyp: int, n_marks: int, noise: float, rounds: int
) -> None:
    rng = np.random.default_rng(seed)
    g, cfg = detector.geometry, detector.config
    cand = find_candidates(synthetic_bands(g, seed, n_marks, noise, False), g, cfg)
    x, y = detector._ground(cand)
    params = hypotheses(rng, n_hyp, detector.profile.n_params)
    for got, ref in zip(detector._score(params, cand, x, y), _score_numpy(detector, params, cand, x, y), strict=True):
        assert got.shape == ref.shape and got.dtype == ref.dtype
        np.testing.assert_array_equal(got, ref)
    np.testing.assert_array_equal(detector._refine(params, cand, x, y, rounds), _refine_numpy(detector, params, cand, x, y, rounds))


def test_the_scoring_passes_refuse_arrays_that_do_not_fit(detector: MarkDetector) -> None:
    H, R, C, M, K = 2, 4, 3, 3, 5
    params, x = np.zeros((H, K + 2)), np.zeros((R, C))
    present, basis, offsets = np.ones((R, C), dtype=bool), np.zeros((R, C, K)), np.array([-1.75, 0.0, 1.75])
    label, inlier, support, missing = np.empty((H, R, C), np.int64), np.empty((H, R, C), bool), np.empty((H, M, R)), np.empty(H, np.int64)

    def score(pred: np.ndarray | None = None, basis: np.ndarray = basis, solid: np.ndarray | None = None) -> bool:
        pred = np.zeros((H, M, R)) if pred is None else pred
        solid = np.ones(M, bool) if solid is None else solid
        return bool(kernels.score_cells(params, x, x, present, x, basis, offsets, np.ones(R), pred, solid, 320.0, label, inlier, support, missing))

    assert score()
    assert not score(pred=np.zeros((H, M, R - 1)))
    assert not score(basis=np.zeros((R, C, K - 1)))
    assert not score(solid=np.ones(M - 1, bool))
    n = R * C
    flat, lab, act = np.zeros(n), np.empty((H, n), np.int64), np.empty((H, n), bool)
    assert kernels.label_points(params, flat, flat, np.ones(n, bool), np.zeros((n, K)), offsets, np.ones(n), lab, act)
    assert not kernels.label_points(params, flat, flat[:-1], np.ones(n, bool), np.zeros((n, K)), offsets, np.ones(n), lab, act)
    assert not kernels.label_points(params, flat, flat, np.ones(n, bool), np.zeros((n, K)), offsets[:0], np.ones(n), lab, act)


@settings(max_examples=30, deadline=None)
@given(st.integers(0, 2**32 - 1), st.integers(1, 4), st.integers(1, 5), st.integers(1, 30))
def test_hough_smoothing_equals_the_slice_additions(seed: int, K: int, P: int, D: int) -> None:
    rng = np.random.default_rng(seed)
    acc = rng.exponential(1.0, (K, P, D)) * (rng.random((K, P, D)) < 0.5)
    sm = acc.copy()  # as `hough_hypotheses` smoothed in numpy
    sm[:, :, 1:] += 0.5 * acc[:, :, :-1]
    sm[:, :, :-1] += 0.5 * acc[:, :, 1:]
    out = np.full_like(acc, np.nan)
    assert kernels.smooth_offsets(acc, out)
    np.testing.assert_array_equal(out, sm)
    assert not kernels.smooth_offsets(acc, np.empty((K, P, D + 1)))


@njit
def _knot_sums(basis: np.ndarray, params: np.ndarray, out: np.ndarray) -> None:  # pragma: no cover - compiled
    for n in range(basis.shape[0]):
        out[n] = kernels._knot_sum(basis[n], params)


@pytest.mark.parametrize("K", range(1, 13))
def test_the_knot_sum_adds_in_numpys_order(K: int) -> None:
    """The effective curvature as `mark_distance` forms it (`np.sum` of the products): equal
    bit for bit for every allowed number of knots (numpy sums 8 and more pairwise)."""
    rng = np.random.default_rng(K)
    basis = rng.standard_normal((4000, K)) * np.exp(rng.uniform(-15.0, 15.0, (4000, K)))
    params = rng.standard_normal(K + 2) * np.exp(rng.uniform(-10.0, 10.0, K + 2))
    out = np.empty(4000)
    _knot_sums(basis, params, out)
    np.testing.assert_array_equal(out, np.sum(basis[None, None] * params[None, None, None, 2:], axis=-1)[0, 0])


@pytest.mark.parametrize("K", [5, 8, 12])
def test_scores_equal_the_numpy_form_on_the_gates_themselves(K: int) -> None:
    """Each row's gate set to a candidate's exact numpy distance from its nearest mark: the
    compiled pass must call it an inlier too (a last-bit difference or '<' would not)."""
    det = MarkDetector(CameraModel(), MarkConfig(curvature_knots=K))
    g, cfg = det.geometry, det.config
    rng = np.random.default_rng(K)
    cand = find_candidates(synthetic_bands(g, 11, 10, 4.0, False), g, cfg)
    x, y = det._ground(cand)
    params = hypotheses(rng, 4, det.profile.n_params)
    basis = det.profile.basis(np.nan_to_num(x))
    dist = np.abs(mark_distance(params[:, None, None, None, :], x[None, None], y[None, None], det._offsets[None, :, None, None], det.profile, basis[None, None]))
    dmin = dist.min(axis=1)[0]  # (R, C), hypothesis 0
    gate = det._gate_m.copy()
    for r in range(g.n_rows):
        cols = np.flatnonzero(cand.present[r])
        if len(cols):
            gate[r] = dmin[r, cols[0]]
    det._gate_m = gate
    got, ref = det._score(params, cand, x, y), _score_numpy(det, params, cand, x, y)
    for a, b in zip(got, ref, strict=True):
        np.testing.assert_array_equal(a, b)
    assert np.count_nonzero(ref[3][0]) >= np.count_nonzero(cand.present.any(axis=1))  # every such cell is in
    np.testing.assert_array_equal(det._refine(params, cand, x, y, 1), _refine_numpy(det, params, cand, x, y, 1))


def test_the_scoring_passes_on_their_bounds() -> None:
    """A straight road (psi = 0, kappa = 0): a point's |f| from the mark at o is |o - y - d|,
    so exact values can be put on the gate, midway between two marks and on the view margin."""
    P = 7
    offsets = np.array([-1.75, 0.0, 1.75])
    params = np.zeros((1, P))
    x = np.array([[10.0, 10.0, 10.0]])
    y = np.array([[0.25, 0.875, 0.5]])  # |f| 0.25 = the gate; midway between marks 1 and 2; 0.5 > gate
    present = np.ones((1, 3), dtype=bool)
    strength = np.array([[1.0, 2.0, 5.0]])
    basis = np.zeros((1, 3, P - 2))
    pred = np.array([[[2.0], [160.0], [318.0]]])  # marks 0 and 2 exactly on the in-view margins of 320 px
    label, inlier = np.empty((1, 1, 3), np.int64), np.empty((1, 1, 3), bool)
    support, missing = np.empty((1, 3, 1)), np.empty(1, np.int64)
    solid = np.array([True, False, True])
    gate = np.array([0.25])
    assert kernels.score_cells(params, x, y, present, strength, basis, offsets, gate, pred, solid, 320.0, label, inlier, support, missing)
    assert label[0, 0].tolist() == [1, 1, 1]  # the tie goes to the first of the two
    assert inlier[0, 0].tolist() == [True, False, False]  # exactly on the gate is in
    assert support[0, :, 0].tolist() == [0.0, 1.0, 0.0]
    assert missing[0] == 2  # both solid marks are in view (on the margins) and unsupported
    lab, act = np.empty((1, 3), np.int64), np.empty((1, 3), bool)
    assert kernels.label_points(params, x[0], y[0], present[0], basis[0], offsets, np.full(3, 0.25), lab, act)
    assert lab[0].tolist() == [1, 1, 1] and act[0].tolist() == [True, False, False]


def test_a_mark_exactly_the_widest_plausible_is_a_candidate(detector: MarkDetector) -> None:
    g = dataclasses.replace(detector.geometry, max_width_px=np.full(detector.geometry.n_rows, 8.0))
    R, W = g.n_rows, g.width_px
    row = 8  # stripe 6 px, edge operator 3 px: the peak at 200 centres the search on 203
    stripe = np.zeros((R, W + 1))
    stripe[row, 199:202] = [1.0, 5.0, 1.0]
    bands = np.zeros((R, W))
    bands[row, 199:208] = 1.5  # edges at 199 and 208, exactly: 9 px = the widest + 1
    cs2 = np.zeros((R, W + 1))
    np.cumsum(bands, axis=1, out=cs2[:, 1:])
    ref = _second_half_numpy(stripe, np.full(R, 0.5), cs2.ravel(), g, detector.config)
    assert np.count_nonzero(ref.present[row]) == 1
    assert (ref.left_px[row, 0], ref.right_px[row, 0]) == (199.0, 208.0)
    out = [np.empty((R, detector.config.max_candidates_per_row)) for _ in range(3)]
    ix = g.index
    C = kernels.stripe_candidates(
        stripe, np.full(R, 0.5), 1.0, cs2.ravel(), ix["d_m"], ix["d_p"], ix["in_a"], g.dfits, g.operator_px, g.stripe_px, g.max_width_px, *out
    )  # fmt: skip
    assert C == 1 and (out[0][row, 0], out[1][row, 0]) == (199.0, 208.0)
