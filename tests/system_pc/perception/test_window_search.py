"""The guided search's window pass (`track_kernels.window_search`) on synthetic scan rows, and
the compiled pass against its numpy form, on synthetic and on rendered frames."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from bridge.noise.link import AnalogLink
from simulator_pc.camera_config import CameraConfig
from simulator_pc.road import resolve_track
from simulator_pc.simulation import SimConfig, Simulation
from simulator_pc.vehicle import vehicle_preset
from system_pc.perception import track_kernels
from system_pc.perception.camera_model import CameraModel
from system_pc.perception.marks import MarkConfig, MarkDetector
from system_pc.perception.scan import scan_bands
from system_pc.perception.track_kernels import (
    MODE_GATE,
    MODE_PRIOR,
    MODE_TEMPORAL,
    Picks,
    window_search,
    window_search_numpy,
)

W = 320
R = 2
PICKS = ("valid", "centre", "x1", "x2", "peak", "strength")
OPS = (
    np.array([6, 4], dtype=np.int64),
    np.array([4, 3], dtype=np.int64),
    np.array([1, 1], dtype=np.int64),
    np.array([3, 2], dtype=np.int64),
    np.array([8, 6], dtype=np.int64),
)


def rows_with_marks(
    centres: list[list[float]], widths: tuple[float, ...] = (6.0, 4.0), level: float = 80.0
) -> np.ndarray:
    """(R, W) float32 bands: a dark road with bright marks (area-sampled, sub-pixel edges)."""
    x = np.arange(W, dtype=np.float64)
    bands = np.full((R, W), level, dtype=np.float64)
    for r, row in enumerate(centres):
        for c in row:
            a, b = c - widths[r] / 2.0, c + widths[r] / 2.0
            cover = np.clip(np.minimum(x + 1.0, b) - np.maximum(x, a), 0.0, 1.0)
            bands[r] += 120.0 * cover
    return bands.astype(np.float32)


def picks_buffer(shape: tuple[int, ...], fill: float = np.nan) -> Picks:
    """Out arrays for `window_search` (M, R), prefilled."""
    c, x1, x2, peak, strength = (np.full(shape, fill) for _ in range(5))
    return (np.zeros(shape, dtype=bool), c, x1, x2, peak, strength)


def search(
    bands: np.ndarray,
    prev: list[list[float]],
    lo: float = -10.0,
    hi: float = 10.0,
    use: list[list[bool]] | None = None,
    mode: int = MODE_GATE,
    table: np.ndarray | None = None,
    cells: int = 1,
    t_range: int = 0,
    thr: float = 5.0,
) -> tuple[int, int, Picks]:
    cs = np.zeros((R, W + 1))
    track_kernels.row_cumsum(bands, cs)
    p = np.asarray(prev, dtype=np.float64)
    shape = p.shape
    windows = (
        p,
        np.isfinite(p) if use is None else np.asarray(use),
        np.full(shape, lo),
        np.full(shape, hi),
    )
    scores = (mode, np.ones(1) if table is None else table, cells, t_range, 1.0)
    out = picks_buffer(shape)
    thr_r = np.full(R, thr)
    n, peaks = window_search(cs, windows, OPS, thr_r, 0.5 * thr_r, scores, out)
    ref = picks_buffer(shape, 7.0)
    assert window_search_numpy(cs, windows, OPS, thr_r, 0.5 * thr_r, scores, ref) == (n, peaks)
    if n > 2:
        for name, got, want in zip(PICKS, out, ref, strict=True):
            np.testing.assert_array_equal(got, want, err_msg=name)
    return n, peaks, out


def test_cumsum_matches_numpy_float64() -> None:
    rng = np.random.default_rng(3)
    bands = (rng.random((R, W)) * 255).astype(np.float32)
    cs = np.full((R, W + 1), np.nan)
    track_kernels.row_cumsum(bands, cs)
    ref = np.full((R, W + 1), np.nan)
    track_kernels.row_cumsum_numpy(bands, ref)
    assert np.array_equal(cs, ref)
    assert np.array_equal(cs[:, 0], np.zeros(R))
    assert np.array_equal(cs[:, 1:], np.cumsum(bands.astype(np.float64), axis=1))


@settings(max_examples=60, deadline=None)
@given(st.floats(30.0, 290.0), st.floats(30.0, 290.0), st.floats(-6.0, 6.0))
def test_finds_a_mark_inside_its_window_at_sub_pixel_accuracy(
    c0: float, c1: float, miss: float
) -> None:
    bands = rows_with_marks([[c0], [c1]])
    n, peaks, out = search(bands, [[c0 + miss, c1 - miss]])
    assert n > 2 and peaks == 2
    assert out[0].all()
    assert np.abs(out[1][0] - [c0, c1]).max() < 0.25
    # the edges bound the mark, about its width apart
    assert np.abs((out[3] - out[2])[0] - [6.0, 4.0]).max() < 1.0
    assert (out[4] > 0).all()


def test_a_mark_outside_the_window_or_an_unused_window_is_not_found() -> None:
    bands = rows_with_marks([[100.0], [200.0]])
    n, peaks, out = search(bands, [[140.0, 200.0]], use=[[True, False]])
    assert n > 2 and peaks == 0
    assert not out[0].any() and np.isnan(out[1]).all()
    # no window at all: nothing searched
    n, peaks, _ = search(bands, [[np.nan, np.nan]])
    assert n <= 2 and peaks == 0


def test_a_weak_stripe_below_the_threshold_is_no_peak() -> None:
    bands = rows_with_marks([[100.0], [200.0]], level=80.0)
    _, peaks, out = search(bands, [[100.0, 200.0]], thr=1000.0)
    assert peaks == 0 and not out[0].any()


def test_temporal_probabilities_choose_between_two_marks_in_one_window() -> None:
    # two equal marks 8 px either side of the prediction; the table decides which one is taken
    bands = rows_with_marks([[92.0, 108.0], [192.0, 208.0]])
    t = 10
    cells = 2 * t + 1
    table = np.full(1 * R * cells, 0.01)
    # row 0 prefers a move to the left (-8 px), row 1 to the right (+8 px)
    table[0 * cells + t - 8] = 0.5
    table[1 * cells + t + 8] = 0.5
    kw = {"lo": -12.0, "hi": 12.0, "mode": MODE_TEMPORAL, "cells": cells, "t_range": t}
    _, peaks, out = search(bands, [[100.0, 200.0]], table=table, **kw)  # type: ignore[arg-type]
    assert peaks == 2 and out[0].all()
    assert out[1][0, 0] == pytest.approx(92.0, abs=0.25)
    assert out[1][0, 1] == pytest.approx(208.0, abs=0.25)
    # reversed preferences, reversed picks
    table = np.full(1 * R * cells, 0.01)
    table[0 * cells + t + 8] = 0.5
    table[1 * cells + t - 8] = 0.5
    _, _, out = search(bands, [[100.0, 200.0]], table=table, **kw)  # type: ignore[arg-type]
    assert out[1][0, 0] == pytest.approx(108.0, abs=0.25)
    assert out[1][0, 1] == pytest.approx(192.0, abs=0.25)


def test_the_prior_mode_takes_the_column_the_prior_favours() -> None:
    bands = rows_with_marks([[92.0, 108.0], [192.0, 208.0]])
    bins = 32  # 10 px a bin at 320 px
    table = np.full(R * bins, -3.0)
    table[0 * bins + 10] = 2.0  # columns 100..110: the right one of row 0
    table[1 * bins + 19] = 2.0  # columns 190..200: the left one of row 1
    _, peaks, out = search(
        bands, [[100.0, 200.0]], lo=-12.0, hi=12.0, mode=MODE_PRIOR, table=table, cells=bins
    )
    assert peaks == 2
    assert out[1][0, 0] == pytest.approx(108.0, abs=0.25)
    assert out[1][0, 1] == pytest.approx(192.0, abs=0.25)


@pytest.mark.parametrize("search_mode", ["statistics", "tracking"])
def test_the_windows_of_rendered_frames_equal_the_numpy_form(search_mode: str) -> None:
    """Every window pass of a drive through the harsh link, compiled and numpy: the same bits
    (temporal windows once the database has learned, the gate before and in tracking mode)."""
    cam = CameraConfig(width_px=320, height_px=240, color="gray")
    sim = Simulation(resolve_track("gentle"), vehicle_preset("compact"), cam, SimConfig(dt_s=0.04))
    sim.reset(np.random.default_rng(5))
    link = AnalogLink.from_seed("harsh", 6)
    det = MarkDetector(CameraModel(), MarkConfig(search=search_mode))
    calls: list[int] = []

    def checked(cs, windows, ops, thr, low, scores, out):  # type: ignore[no-untyped-def]
        n, peaks = window_search(cs, windows, ops, thr, low, scores, out)
        ref = picks_buffer(out[0].shape, 7.0)
        assert window_search_numpy(cs, windows, ops, thr, low, scores, ref) == (n, peaks)
        if n > 2:
            for name, got, want in zip(PICKS, out, ref, strict=True):
                np.testing.assert_array_equal(got, want, err_msg=name)
        calls.append(scores[0])
        return n, peaks

    rng = np.random.default_rng(7)
    original = track_kernels.window_search
    track_kernels.window_search = checked
    try:
        for _ in range(120):
            img, _record = link.apply(sim.render())
            det.detect(scan_bands(img, det.geometry), 0.5)
            sim.step(float(rng.uniform(-0.1, 0.1)))
    finally:
        track_kernels.window_search = original
    assert len(calls) > 100
    if search_mode == "statistics":
        assert MODE_TEMPORAL in calls
