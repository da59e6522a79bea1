"""The guided search's compiled bookkeeping against its numpy forms (`track_kernels`).

`pick_points`, `track_outputs` and the rows' thresholds (`candidates_kernels.row_thresholds`)
must give exactly what their numpy forms give, and refuse arrays that do not fit (the kernels
index unchecked).
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st

from system_pc.errors import PerceptionInputError
from system_pc.perception import candidates_kernels, observation, track_kernels
from system_pc.perception.camera_model import CameraModel
from system_pc.perception.candidates_kernels import row_thresholds, row_thresholds_numpy
from system_pc.perception.marks import MarkDetector
from system_pc.perception.track_kernels import (
    Observed,
    PickPoints,
    pick_points,
    pick_points_numpy,
    track_outputs,
    track_outputs_numpy,
)

M, R = 3, 16
SOLID = np.array([True, False, True])


def cells(
    rng: np.random.Generator, lo: float = -30.0, hi: float = 350.0, nan: float = 0.2
) -> np.ndarray:
    a = rng.uniform(lo, hi, (M, R))
    a[rng.random((M, R)) < nan] = np.nan
    return a


@pytest.fixture(scope="module")
def detector() -> MarkDetector:
    return MarkDetector(CameraModel())


def _observed(fill: float = 7.0) -> Observed:
    c, left, right, s = (np.full((M, R), fill) for _ in range(4))
    return (c, left, right, s)


@settings(max_examples=60, deadline=None)
@given(st.integers(0, 2**32 - 1), st.floats(0.0, 1.0), st.floats(0.0, 1.0))
def test_track_outputs_are_the_confidence_and_the_inliers_columns(
    seed: int, p_valid: float, p_inl: float
) -> None:
    rng = np.random.default_rng(seed)
    valid = rng.random((M, R)) < p_valid
    inl = valid & (rng.random((M, R)) < p_inl)
    pred = cells(rng, -10.0, 330.0)
    pred[0, :2] = [2.0, 318.0]  # a solid mark exactly on the in-view margins, one of them seen
    valid[0, 0] = inl[0, 0] = True
    strength = rng.uniform(0.0, 5.0, (M, R))
    centre, x1, x2, peak = (rng.uniform(0.0, 320.0, (M, R)) for _ in range(4))
    picks = (valid, centre, x1, x2, peak, strength)
    got, ref = _observed(), _observed(-3.0)
    confidence, n_valid = track_outputs(inl, pred, picks, SOLID, 320.0, got)
    assert (confidence, n_valid) == track_outputs_numpy(inl, pred, picks, SOLID, 320.0, ref)
    assert confidence == observation.confidence(inl, pred, valid, SOLID, 320.0)
    assert n_valid == np.count_nonzero(valid)
    for name, a, b in zip(("columns", "left", "right", "strength"), got, ref, strict=True):
        np.testing.assert_array_equal(a, b, err_msg=name)
    np.testing.assert_array_equal(got[0], np.where(inl, picks[1], np.nan))
    np.testing.assert_array_equal(got[3], np.where(inl, strength, 0.0))


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 2**32 - 1), st.floats(0.0, 1.0))
def test_pick_points_equal_the_numpy_form(
    detector: MarkDetector, seed: int, p_valid: float
) -> None:
    rng = np.random.default_rng(seed)
    valid = rng.random((M, R)) < p_valid
    centre = rng.uniform(0.0, 320.0, (M, R))
    ground = detector.guided._ground
    offsets = detector.lane.offsets_m

    def points() -> PickPoints:
        x, y, s, o = (np.full(M * R, 7.0) for _ in range(4))
        return (np.full(M * R, -1), np.full(M * R, -1), x, y, s, o)

    got, ref = points(), points()
    n = pick_points(valid, centre, ground, offsets, got)
    assert n == pick_points_numpy(valid, centre, ground, offsets, ref) == np.count_nonzero(valid)
    for name, a, b in zip(("mark", "row", "x", "y", "sigma_m", "offset"), got, ref, strict=True):
        np.testing.assert_array_equal(a, b, err_msg=name)
    m, r = np.nonzero(valid)
    np.testing.assert_array_equal(got[0][:n], m)
    np.testing.assert_array_equal(got[5][:n], offsets[m])


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 2**32 - 1), st.floats(5.0, 250.0), st.floats(0.0, 60.0), st.booleans())
# faint noise on a bright row: the brightness term sets the threshold (its order statistic matters)
@example(1, 150.0, 0.5, False)
@example(2, 200.0, 1.5, False)
@example(3, 120.0, 0.1, False)
def test_row_thresholds_equal_the_numpy_partition_form(
    detector: MarkDetector, seed: int, level: float, noise: float, quantised: bool
) -> None:
    rng = np.random.default_rng(seed)
    g = detector.geometry
    bands = level + noise * rng.standard_normal((g.n_rows, g.width_px))
    if quantised:  # many equal values: ties in every order statistic
        bands = np.round(bands / 8.0) * 8.0
    bands = np.clip(bands, 0.0, 255.0).astype(np.float32)
    cs = np.zeros((g.n_rows, g.width_px + 1))
    track_kernels.row_cumsum(bands, cs)
    cfg = detector.config
    samples = detector.guided._samples
    out, ref = np.full(g.n_rows, np.nan), np.full(g.n_rows, np.nan)
    assert row_thresholds(
        cs.ravel(), samples, bands, cfg.threshold_sigma, cfg.min_contrast_rel, out
    )
    assert row_thresholds_numpy(
        cs.ravel(), samples, bands, cfg.threshold_sigma, cfg.min_contrast_rel, ref
    )
    np.testing.assert_array_equal(out, ref)


@settings(max_examples=80, deadline=None)
@given(st.lists(st.integers(-5, 5), min_size=1, max_size=60), st.data())
def test_select_is_the_order_statistic(values: list[int], data: st.DataObject) -> None:
    a = np.array(values, dtype=np.float64)
    k = data.draw(st.integers(0, len(values) - 1))
    assert candidates_kernels._select(a.copy(), k) == np.partition(a, k)[k]


def test_the_kernels_refuse_arrays_that_do_not_fit(detector: MarkDetector) -> None:
    ok = np.zeros((M, R))
    full = np.ones((M, R), dtype=bool)
    picks = (full, ok, ok, ok, ok, ok)
    short = np.zeros((M, R - 1))
    for outputs in (track_outputs, track_outputs_numpy):
        assert outputs(full, short, picks, SOLID, 320.0, _observed()) == (
            -1.0,
            -1,
        )  # a short prediction
        assert outputs(full, ok, picks, SOLID[:2], 320.0, _observed()) == (-1.0, -1)
        bad = (ok, ok, ok, short)
        assert outputs(full, ok, picks, SOLID, 320.0, bad) == (-1.0, -1)
    g = detector.geometry
    bands = np.zeros((g.n_rows, g.width_px), dtype=np.float32)
    cs = np.zeros((g.n_rows, g.width_px + 1))
    samples = detector.guided._samples
    out = np.empty(g.n_rows)
    for thresholds in (row_thresholds, row_thresholds_numpy):
        assert thresholds(cs.ravel(), samples, bands, 3.0, 0.1, out)
        assert not thresholds(
            cs.ravel()[:-50], samples, bands, 3.0, 0.1, out
        )  # indices past the sums
        assert not thresholds(cs.ravel(), samples, bands[:-1], 3.0, 0.1, out)
        assert not thresholds(
            cs.ravel(), (samples[0][:, :-1].copy(), *samples[1:]), bands, 3.0, 0.1, out
        )
    mark, row, x, y, s, o = (a[: M * R - 1] for a in detector.guided._points)
    few = (mark, row, x, y, s, o)
    for points in (pick_points, pick_points_numpy):
        assert points(full, ok, detector.guided._ground, detector.lane.offsets_m, few) == -1


def test_bands_of_another_layout_are_refused_before_any_kernel(detector: MarkDetector) -> None:
    g = detector.geometry
    for bad in (
        np.zeros((g.n_rows - 1, g.width_px), np.float32),
        np.zeros((g.n_rows, g.width_px + 8), np.float32),
        [[0.0]],
    ):
        with pytest.raises(PerceptionInputError, match="do not fit the scan geometry"):
            detector.detect(bad)  # type: ignore[arg-type]
