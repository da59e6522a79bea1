"""The compiled window search of the guided mark search, on synthetic scan rows."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from system_pc.perception import kernels

W = 320
R = 2
STRIPE = np.array([6, 4], dtype=np.int64)
FLANK = np.array([4, 3], dtype=np.int64)
GAP = np.array([1, 1], dtype=np.int64)
OP = np.array([3, 2], dtype=np.int64)
REACH = np.array([8, 6], dtype=np.int64)


def rows_with_marks(centres: list[list[float]], widths: tuple[float, ...] = (6.0, 4.0), level: float = 80.0) -> np.ndarray:
    """(R, W) float32 bands: a dark road with bright marks (area-sampled, sub-pixel edges)."""
    x = np.arange(W, dtype=np.float64)
    bands = np.full((R, W), level, dtype=np.float64)
    for r, row in enumerate(centres):
        for c in row:
            a, b = c - widths[r] / 2.0, c + widths[r] / 2.0
            cover = np.clip(np.minimum(x + 1.0, b) - np.maximum(x, a), 0.0, 1.0)
            bands[r] += 120.0 * cover
    return bands.astype(np.float32)


def search(bands, prev, lo=-10.0, hi=10.0, use=None, mode=kernels.MODE_GATE, table=None, cells=1, t_range=0, thr=5.0):
    cs = np.zeros((R, W + 1))
    kernels.row_cumsum(bands, cs)
    prev = np.asarray(prev, dtype=np.float64)
    shape = prev.shape
    use = np.isfinite(prev) if use is None else np.asarray(use)
    out = [np.empty(shape, dtype=bool)] + [np.empty(shape) for _ in range(4)]
    thr_r = np.full(R, thr)
    n, peaks = kernels.window_search(
        cs, prev, use, np.full(shape, lo), np.full(shape, hi), STRIPE, FLANK, GAP, OP, REACH, thr_r, 0.5 * thr_r,
        mode, np.ones(1) if table is None else table, cells, t_range, 1.0, *out,
    )
    valid, centre, x1, x2, peak = out
    return n, peaks, valid, centre, x1, x2, peak


def test_cumsum_matches_numpy_float64() -> None:
    rng = np.random.default_rng(3)
    bands = (rng.random((R, W)) * 255).astype(np.float32)
    cs = np.full((R, W + 1), np.nan)
    kernels.row_cumsum(bands, cs)
    assert np.array_equal(cs[:, 0], np.zeros(R))
    assert np.array_equal(cs[:, 1:], np.cumsum(bands.astype(np.float64), axis=1))


@settings(max_examples=60, deadline=None)
@given(st.floats(30.0, 290.0), st.floats(30.0, 290.0), st.floats(-6.0, 6.0))
def test_finds_a_mark_inside_its_window_at_sub_pixel_accuracy(c0: float, c1: float, miss: float) -> None:
    bands = rows_with_marks([[c0], [c1]])
    prev = [[c0 + miss, c1 - miss]]
    n, peaks, valid, centre, x1, x2, peak = search(bands, prev)
    assert n > 2 and peaks == 2
    assert valid.all()
    assert np.abs(centre[0] - [c0, c1]).max() < 0.25
    # the edges bound the mark, about its width apart
    assert np.abs((x2 - x1)[0] - [6.0, 4.0]).max() < 1.0
    assert (peak > 0).all()


def test_a_mark_outside_the_window_or_an_unused_window_is_not_found() -> None:
    bands = rows_with_marks([[100.0], [200.0]])
    n, peaks, valid, centre, *_ = search(bands, [[140.0, 200.0]], use=[[True, False]])
    assert n > 2 and peaks == 0
    assert not valid.any() and np.isnan(centre).all()
    # no window at all: nothing searched
    n, peaks, valid, *_ = search(bands, [[np.nan, np.nan]])
    assert n <= 2 and peaks == 0


def test_a_weak_stripe_below_the_threshold_is_no_peak() -> None:
    bands = rows_with_marks([[100.0], [200.0]], level=80.0)
    _, peaks, valid, *_ = search(bands, [[100.0, 200.0]], thr=1000.0)
    assert peaks == 0 and not valid.any()


def test_temporal_probabilities_choose_between_two_marks_in_one_window() -> None:
    # two equal marks 8 px either side of the prediction; the table decides which one is taken
    bands = rows_with_marks([[92.0, 108.0], [192.0, 208.0]])
    t = 10
    cells = 2 * t + 1
    table = np.full(1 * R * cells, 0.01)
    # row 0 prefers a move to the left (-8 px), row 1 to the right (+8 px)
    table[0 * cells + t - 8] = 0.5
    table[1 * cells + t + 8] = 0.5
    _, peaks, valid, centre, *_ = search(bands, [[100.0, 200.0]], lo=-12.0, hi=12.0, mode=kernels.MODE_TEMPORAL, table=table, cells=cells, t_range=t)
    assert peaks == 2 and valid.all()
    assert centre[0, 0] == pytest.approx(92.0, abs=0.25)
    assert centre[0, 1] == pytest.approx(208.0, abs=0.25)
    # reversed preferences, reversed picks
    table = np.full(1 * R * cells, 0.01)
    table[0 * cells + t + 8] = 0.5
    table[1 * cells + t - 8] = 0.5
    _, _, _, centre, *_ = search(bands, [[100.0, 200.0]], lo=-12.0, hi=12.0, mode=kernels.MODE_TEMPORAL, table=table, cells=cells, t_range=t)
    assert centre[0, 0] == pytest.approx(108.0, abs=0.25)
    assert centre[0, 1] == pytest.approx(192.0, abs=0.25)


def test_the_prior_mode_takes_the_column_the_prior_favours() -> None:
    bands = rows_with_marks([[92.0, 108.0], [192.0, 208.0]])
    bins = 32  # 10 px a bin at 320 px
    table = np.full(R * bins, -3.0)
    table[0 * bins + 10] = 2.0  # columns 100..110: the right one of row 0
    table[1 * bins + 19] = 2.0  # columns 190..200: the left one of row 1
    _, peaks, _, centre, *_ = search(bands, [[100.0, 200.0]], lo=-12.0, hi=12.0, mode=kernels.MODE_PRIOR, table=table, cells=bins)
    assert peaks == 2
    assert centre[0, 0] == pytest.approx(108.0, abs=0.25)
    assert centre[0, 1] == pytest.approx(192.0, abs=0.25)


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 2**32 - 1), st.integers(1, 60))
def test_hough_votes_match_the_offset_equation(seed: int, n: int) -> None:
    """Every vote lands in the cell of `lane_model.solve_offset` (numpy), with the point's weight."""
    from system_pc.perception.lane_model import HoughGrid, solve_offset

    rng = np.random.default_rng(seed)
    x, y, w = rng.uniform(2.0, 30.0, n), rng.uniform(-6.0, 6.0, n), rng.uniform(0.1, 3.0, n)
    offsets = np.array([1.6, -0.1, -1.8])
    grid = HoughGrid()
    psis, ks, D = grid.headings, grid.curvatures, grid.offset_cells
    acc = np.zeros((len(ks), len(psis), D))
    kernels.hough_votes(x, y, w, offsets, psis, ks, grid.offset_max_m, grid.offset_cell_m, acc)
    d = solve_offset(psis[None, :, None, None], ks[:, None, None, None], x, y, offsets[None, None, :, None])
    cell = np.rint((d + grid.offset_max_m) / grid.offset_cell_m)
    ok = np.isfinite(cell) & (cell >= 0) & (cell < D)
    flat = (np.arange(len(ks))[:, None, None, None] * len(psis) + np.arange(len(psis))[None, :, None, None]) * D
    idx = (flat + np.where(ok, cell, 0)).astype(np.int64)
    expected = np.bincount(idx[ok], weights=np.broadcast_to(w, idx.shape)[ok], minlength=acc.size).reshape(acc.shape)
    np.testing.assert_allclose(acc, expected, rtol=1e-12, atol=1e-12)
    assert acc.sum() > 0


def _tables(M: int, R: int, B: int) -> tuple[np.ndarray, ...]:
    vertical, prior = np.zeros((M, R, B, B)), np.zeros((M, R, B))
    return vertical, prior, vertical.sum(axis=-1), prior.sum(axis=-1)


def test_one_stripe_cannot_be_two_marks_even_with_few_picks() -> None:
    """The weaker of two marks within 1 px on a row loses, however many windows have a pick
    (an earlier gate skipped this unless nearly every window had one)."""
    M, R = 3, 6
    valid = np.zeros((M, R), dtype=bool)
    centre = np.full((M, R), np.nan)
    strength = np.zeros((M, R))
    valid[0, 2] = valid[1, 2] = True
    centre[0, 2], centre[1, 2] = 100.0, 100.4
    strength[0, 2], strength[1, 2] = 2.0, 5.0
    valid[1, 4] = valid[2, 4] = True  # 3 px apart: two marks, both kept
    centre[1, 4], centre[2, 4] = 150.0, 153.0
    left = kernels.resolve_picks(valid, centre, strength, False, *_tables(M, R, 8), 320, 30.0)
    assert left == 3
    assert not valid[0, 2] and valid[1, 2] and valid[1, 4] and valid[2, 4]


def test_a_pick_improbable_above_the_row_below_is_dropped_once_the_table_is_trusted() -> None:
    M, R, B, W = 3, 4, 8, 320  # 40 px a bin
    vertical, prior, _, _ = _tables(M, R, B)
    # mark 1, row 2: below in bin 2, the pick above seen in bin 2 every time before, never in bin 6
    vertical[1, 2, 2, 2] = 100.0
    prior[1, 2, 2] = 100.0
    prior[1, 2, 6] = 100.0  # column 6 is common on its own, but not above a pick in bin 2
    n_cond, n_prior = vertical.sum(axis=-1), prior.sum(axis=-1)

    def picks(above: float) -> np.ndarray:
        valid = np.zeros((M, R), dtype=bool)
        centre = np.full((M, R), np.nan)
        valid[1, 1] = valid[1, 2] = True
        centre[1, 1], centre[1, 2] = 90.0, above
        kernels.resolve_picks(valid, centre, np.ones((M, R)), True, vertical, prior, n_cond, n_prior, W, 30.0)
        return valid

    assert picks(95.0)[1, 2]  # the usual column above: kept
    assert not picks(250.0)[1, 2]  # bin 6 above bin 2: dropped
    assert picks(250.0)[1, 1]  # the pick below stays
    # the same table with too few samples is not trusted: nothing is dropped
    valid = np.zeros((M, R), dtype=bool)
    centre = np.full((M, R), np.nan)
    valid[1, 1] = valid[1, 2] = True
    centre[1, 1], centre[1, 2] = 90.0, 250.0
    assert kernels.resolve_picks(valid, centre, np.ones((M, R)), True, vertical, prior, n_cond, n_prior, W, 1000.0) == 2


# --------------------------------------------------------------------------- database counts
def _count_reference(cols, prev, prior, vertical, temporal, width_px, scale, t_range):  # type: ignore[no-untyped-def]
    """The tables' counting as numpy's unbuffered np.add.at over all found columns."""
    B = prior.shape[2]

    def bins(u: np.ndarray) -> np.ndarray:
        b = (np.where(np.isfinite(u), u, 0.0) * (B / width_px)).astype(np.int64)
        return np.clip(b, 0, B - 1)

    valid = np.isfinite(cols)
    f, m, r = np.nonzero(valid)
    u = cols[f, m, r]
    np.add.at(prior, (m, r, bins(u)), 1.0)
    vf, vm, vr = np.nonzero(valid[:, :, :-1] & valid[:, :, 1:])
    np.add.at(vertical, (vm, vr + 1, bins(cols[vf, vm, vr]), bins(cols[vf, vm, vr + 1])), 1.0)
    pp = prev[f, m, r]
    ok = np.isfinite(pp)
    j = np.rint((u[ok] - pp[ok]) / scale).astype(np.int64) + t_range
    inr = (j >= 0) & (j <= 2 * t_range)
    np.add.at(temporal, (m[ok][inr], r[ok][inr], j[inr]), 1.0)


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**16), frames=st.integers(1, 9), scale=st.sampled_from([1.0, 2.0, 0.7]))
def test_count_statistics_is_np_add_at(seed: int, frames: int, scale: float) -> None:
    rng = np.random.default_rng(seed)
    M, rows, B, T, width = 3, 7, 12, 5, 320
    cols = rng.uniform(-5.0, width + 5.0, (frames, M, rows))
    cols[rng.random(cols.shape) < 0.3] = np.nan
    prev = cols + rng.normal(0.0, 4.0 * scale, cols.shape)  # changes inside and outside +-T
    prev[rng.random(cols.shape) < 0.2] = np.nan
    # counts already there are added to, not replaced
    tables = [rng.integers(0, 3, shape).astype(np.float64) for shape in ((M, rows, B), (M, rows, B, B), (M, rows, 2 * T + 1))]
    expected = [t.copy() for t in tables]
    kernels.count_statistics(cols, prev, *tables, width, scale, T)
    _count_reference(cols, prev, *expected, width, scale, T)
    for got, want in zip(tables, expected, strict=True):
        assert np.array_equal(got, want)


def test_halve_full_rows() -> None:
    table = np.array([[3.0, 4.0], [1.0, 1.0], [10.0, 0.0]])
    kernels.halve_full_rows(table, 5.0)
    assert np.array_equal(table, [[1.5, 2.0], [1.0, 1.0], [5.0, 0.0]])


def test_counting_refuses_tables_of_another_shape() -> None:
    """The kernel indexes unchecked: shapes that do not fit are refused before any count."""
    cols = np.full((2, 3, 8), 100.0)
    tables = [np.zeros((3, 4, 10)), np.zeros((3, 4, 10, 10)), np.zeros((3, 4, 11))]  # 4 rows, not 8
    assert not kernels.count_statistics(cols, cols.copy(), *tables, 320, 1.0, 5)
    assert all(not t.any() for t in tables)
    assert kernels.count_statistics(cols[:, :, :4].copy(), cols[:, :, :4].copy(), *tables, 320, 1.0, 5)
    assert tables[0].sum() == 2 * 3 * 4


def test_mark_statistics_learn_names_a_wrong_shape() -> None:
    from system_pc.errors import PerceptionInputError
    from system_pc.perception.marks import MarkConfig, MarkStatistics

    stats = MarkStatistics(4, 320, MarkConfig())
    with pytest.raises(PerceptionInputError, match="columns"):
        stats.learn(np.full((3, 64), 100.0), np.ones((3, 64), dtype=bool), None)
    assert stats.n_frames == 0 and not stats.prior.any()
