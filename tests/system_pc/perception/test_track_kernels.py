"""The guided search's compiled bookkeeping against the numpy forms it replaced.

`kernels.track_use`, `window_strength`, `track_outputs` and `row_thresholds` took over array
expressions of `MarkDetector._track`; each must give exactly what its numpy form gives, and
refuse arrays that do not fit (they index unchecked).
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st

from system_pc.errors import PerceptionInputError
from system_pc.perception import kernels
from system_pc.perception.camera_model import CameraModel
from system_pc.perception.marks import MarkDetector

M, R = 3, 16
SOLID = np.array([True, False, True])


def cells(rng: np.random.Generator, lo: float = -30.0, hi: float = 350.0, nan: float = 0.2) -> np.ndarray:
    a = rng.uniform(lo, hi, (M, R))
    a[rng.random((M, R)) < nan] = np.nan
    return a


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 2**32 - 1))
def test_track_use_is_the_window_mask_and_its_solid_count(seed: int) -> None:
    rng = np.random.default_rng(seed)
    prev = cells(rng)
    prev[0, :3] = [-4.0, 324.0, 324.0001]  # the bounds themselves are in, just past is out
    use = np.empty((M, R), dtype=bool)
    n = kernels.track_use(prev, 320.0, SOLID, use)
    ref = (prev >= -4.0) & (prev <= 320 + 4.0)
    assert np.array_equal(use, ref)
    assert n == np.count_nonzero(ref & SOLID[:, None])


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 2**32 - 1))
def test_window_strength_is_the_response_in_threshold_units(seed: int) -> None:
    rng = np.random.default_rng(seed)
    valid = rng.random((M, R)) < 0.6
    sv = rng.uniform(0.0, 90.0, (M, R))
    thr = rng.uniform(3.0, 20.0, R)
    out = np.full((M, R), np.nan)
    assert kernels.window_strength(valid, sv, thr, out)
    assert np.array_equal(out, np.where(valid, sv / thr[None, :], 0.0))


@settings(max_examples=60, deadline=None)
@given(st.integers(0, 2**32 - 1), st.floats(0.0, 1.0), st.floats(0.0, 1.0))
def test_track_outputs_are_the_confidence_and_the_inliers_columns(seed: int, p_valid: float, p_inl: float) -> None:
    rng = np.random.default_rng(seed)
    valid = rng.random((M, R)) < p_valid
    inl = valid & (rng.random((M, R)) < p_inl)
    pred = cells(rng, -10.0, 330.0)
    pred[0, :2] = [2.0, 318.0]  # a solid mark exactly on the in-view margins, one of them seen
    valid[0, 0] = inl[0, 0] = True
    centre, x1, x2, strength = (rng.uniform(0.0, 320.0, (M, R)) for _ in range(4))
    n_inl = int(np.count_nonzero(inl))
    outs = [np.full((M, R), 7.0) for _ in range(4)]
    confidence, n_valid = kernels.track_outputs(inl, pred, valid, SOLID, 320.0, n_inl, centre, x1, x2, strength, *outs)
    # `MarkDetector._confidence`, as numpy
    view = np.isfinite(pred) & (pred >= 2.0) & (pred <= 320 - 2.0) & SOLID[:, None]
    n_view = int(np.count_nonzero(view))
    seen = float(np.count_nonzero(inl & view)) / n_view if n_view else 0.0
    share = float(n_inl) / max(int(np.count_nonzero(valid)), 1)
    assert confidence == seen * share
    assert n_valid == np.count_nonzero(valid)
    cols, left, right, kept = outs
    for got, src, fill in ((cols, centre, np.nan), (left, x1, np.nan), (right, x2, np.nan), (kept, strength, 0.0)):
        np.testing.assert_array_equal(got, np.where(inl, src, fill))


def _row_stats_numpy(det: MarkDetector, cs: np.ndarray, bands: np.ndarray) -> np.ndarray:
    """The detection threshold per row as `MarkDetector` formed it in numpy before."""
    g, cfg = det.geometry, det.config
    sub = np.arange(0, g.width_px + 1, 4)
    ix = {name: g.index[name][:, sub] for name in ("in_a", "in_b", "l_a", "l_b")}
    inner = (cs[ix["in_b"]] - cs[ix["in_a"]]) / g.stripe_px[:, None].astype(np.float64)
    cleft = inner - (cs[ix["l_b"]] - cs[ix["l_a"]]) / g.flank_px[:, None].astype(np.float64)
    cl = np.where(g.fits[:, sub], cleft, 0.0)
    mid = cl.shape[1] // 2
    med = np.partition(cl, mid, axis=1)[:, mid : mid + 1]
    sigma = 1.4826 * np.partition(np.abs(cl - med), mid, axis=1)[:, mid]
    lv = bands[:, ::4]
    level = np.partition(lv, lv.shape[1] // 2, axis=1)[:, lv.shape[1] // 2]
    return np.maximum(np.maximum(cfg.threshold_sigma * sigma, cfg.min_contrast_rel * level), 3.0)


@pytest.fixture(scope="module")
def detector() -> MarkDetector:
    return MarkDetector(CameraModel())


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 2**32 - 1), st.floats(5.0, 250.0), st.floats(0.0, 60.0), st.booleans())
# faint noise on a bright row: the brightness term sets the threshold (its order statistic matters)
@example(1, 150.0, 0.5, False)
@example(2, 200.0, 1.5, False)
@example(3, 120.0, 0.1, False)
def test_row_thresholds_equal_the_numpy_partition_form(detector: MarkDetector, seed: int, level: float, noise: float, quantised: bool) -> None:
    rng = np.random.default_rng(seed)
    g = detector.geometry
    bands = level + noise * rng.standard_normal((g.n_rows, g.width_px))
    if quantised:  # many equal values: ties in every order statistic
        bands = np.round(bands / 8.0) * 8.0
    bands = np.clip(bands, 0.0, 255.0).astype(np.float32)
    cs = np.zeros((g.n_rows, g.width_px + 1))
    kernels.row_cumsum(bands, cs)
    out = np.full(g.n_rows, np.nan)
    cfg = detector.config
    t = detector._thr_args
    assert kernels.row_thresholds(cs.ravel(), t[0], t[1], t[2], t[3], t[4], t[5], t[6], bands, cfg.threshold_sigma, cfg.min_contrast_rel, out)
    np.testing.assert_array_equal(out, _row_stats_numpy(detector, cs.ravel(), bands))


@settings(max_examples=80, deadline=None)
@given(st.lists(st.integers(-5, 5), min_size=1, max_size=60), st.data())
def test_select_is_the_order_statistic(values: list[int], data: st.DataObject) -> None:
    a = np.array(values, dtype=np.float64)
    k = data.draw(st.integers(0, len(values) - 1))
    assert kernels._select(a.copy(), k) == np.partition(a, k)[k]


def test_the_kernels_refuse_arrays_that_do_not_fit(detector: MarkDetector) -> None:
    ok = np.zeros((M, R))
    assert kernels.track_use(ok, 320.0, SOLID[:2], np.empty((M, R), dtype=bool)) == -1
    assert kernels.track_use(ok, 320.0, SOLID, np.empty((M, R - 1), dtype=bool)) == -1
    assert not kernels.window_strength(np.ones((M, R), dtype=bool), ok, np.ones(R - 1), np.empty((M, R)))
    short = np.zeros((M, R - 1))
    conf, n = kernels.track_outputs(
        np.ones((M, R), dtype=bool), ok, np.ones((M, R), dtype=bool), SOLID, 320.0, 1, ok, ok, ok, ok, ok, ok, ok, short
    )
    assert (conf, n) == (-1.0, -1)
    full = np.ones((M, R), dtype=bool)
    assert kernels.track_confidence(full, short, full, SOLID, 320.0, 1) == (-1.0, -1)  # a short prediction
    assert kernels.track_outputs(full, short, full, SOLID, 320.0, 1, ok, ok, ok, ok, ok, ok, ok, ok) == (-1.0, -1)
    assert kernels.track_confidence(full, ok, full, SOLID[:2], 320.0, 1) == (-1.0, -1)
    g = detector.geometry
    bands = np.zeros((g.n_rows, g.width_px), dtype=np.float32)
    cs = np.zeros((g.n_rows, g.width_px + 1))
    in_a, in_b, l_a, l_b, stripe, flank, fits = detector._thr_args
    out = np.empty(g.n_rows)

    def thresholds(sums: np.ndarray, first: np.ndarray, b: np.ndarray) -> bool:
        return bool(kernels.row_thresholds(sums, first, in_b, l_a, l_b, stripe, flank, fits, b, 3.0, 0.1, out))

    assert thresholds(cs.ravel(), in_a, bands)
    assert not thresholds(cs.ravel()[:-50], in_a, bands)  # indices past the sums
    assert not thresholds(cs.ravel(), in_a, bands[:-1])
    assert not thresholds(cs.ravel(), in_a[:, :-1].copy(), bands)


def test_bands_of_another_layout_are_refused_before_any_kernel(detector: MarkDetector) -> None:
    g = detector.geometry
    for bad in (np.zeros((g.n_rows - 1, g.width_px), np.float32), np.zeros((g.n_rows, g.width_px + 8), np.float32), [[0.0]]):
        with pytest.raises(PerceptionInputError, match="do not fit the scan geometry"):
            detector.detect(bad)  # type: ignore[arg-type]
