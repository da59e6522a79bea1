"""The database's counting and forgetting and the guided search's checks of its picks
(`statistics_kernels`), compiled against their numpy forms and on crafted cases."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from system_pc.errors import PerceptionInputError
from system_pc.perception.marks import MarkConfig
from system_pc.perception.statistics import MarkStatistics
from system_pc.perception.statistics_kernels import (
    VerticalTable,
    count_statistics,
    count_statistics_numpy,
    resolve_picks,
    resolve_picks_numpy,
)


def _table(
    vertical: np.ndarray, prior: np.ndarray, width: int = 320, min_count: float = 30.0
) -> VerticalTable:
    return (vertical, prior, vertical.sum(axis=-1), prior.sum(axis=-1), width, min_count)


def _empty(M: int, R: int, B: int) -> VerticalTable:
    return _table(np.zeros((M, R, B, B)), np.zeros((M, R, B)))


def test_one_stripe_cannot_be_two_marks_even_with_few_picks() -> None:
    """The weaker of two marks within 1 px on a row loses, however many windows have a pick."""
    M, R = 3, 6
    valid = np.zeros((M, R), dtype=bool)
    centre = np.full((M, R), np.nan)
    strength = np.zeros((M, R))
    valid[0, 2] = valid[1, 2] = True
    centre[0, 2], centre[1, 2] = 100.0, 100.4
    strength[0, 2], strength[1, 2] = 2.0, 5.0
    valid[1, 4] = valid[2, 4] = True  # 3 px apart: two marks, both kept
    centre[1, 4], centre[2, 4] = 150.0, 153.0
    ref = valid.copy()
    assert resolve_picks(valid, centre, strength, False, _empty(M, R, 8)) == 3
    assert not valid[0, 2] and valid[1, 2] and valid[1, 4] and valid[2, 4]
    assert resolve_picks_numpy(ref, centre, strength, False, _empty(M, R, 8)) == 3
    np.testing.assert_array_equal(ref, valid)


def test_a_pick_improbable_above_the_row_below_is_dropped_once_the_table_is_trusted() -> None:
    M, R, B, W = 3, 4, 8, 320  # 40 px a bin
    vertical, prior = np.zeros((M, R, B, B)), np.zeros((M, R, B))
    # mark 1, row 2: below in bin 2, the pick above seen in bin 2 every time before, never in bin 6
    vertical[1, 2, 2, 2] = 100.0
    prior[1, 2, 2] = 100.0
    prior[1, 2, 6] = 100.0  # column 6 is common on its own, but not above a pick in bin 2

    def picks(above: float, min_count: float = 30.0) -> np.ndarray:
        out = []
        for check in (resolve_picks, resolve_picks_numpy):
            valid = np.zeros((M, R), dtype=bool)
            centre = np.full((M, R), np.nan)
            valid[1, 1] = valid[1, 2] = True
            centre[1, 1], centre[1, 2] = 90.0, above
            check(valid, centre, np.ones((M, R)), True, _table(vertical, prior, W, min_count))
            out.append(valid)
        np.testing.assert_array_equal(out[0], out[1])
        return out[0]

    assert picks(95.0)[1, 2]  # the usual column above: kept
    assert not picks(250.0)[1, 2]  # bin 6 above bin 2: dropped
    assert picks(250.0)[1, 1]  # the pick below stays
    # the same table with too few samples is not trusted: nothing is dropped
    assert np.count_nonzero(picks(250.0, min_count=1000.0)) == 2


@settings(max_examples=60, deadline=None)
@given(st.integers(0, 2**32 - 1), st.floats(0.0, 1.0), st.booleans())
def test_resolve_picks_equals_its_numpy_form(seed: int, p_valid: float, check: bool) -> None:
    rng = np.random.default_rng(seed)
    M, R, B = 3, 10, 8
    valid = rng.random((M, R)) < p_valid
    centre = rng.uniform(-5.0, 325.0, (M, R))
    centre[1] = np.where(
        rng.random(R) < 0.5, centre[0] + rng.uniform(-1.5, 1.5, R), centre[1]
    )  # clashes
    centre[rng.random((M, R)) < 0.1] = np.nan
    strength = rng.integers(0, 4, (M, R)).astype(np.float64)  # ties too
    table = _table(
        rng.integers(0, 20, (M, R, B, B)).astype(np.float64),
        rng.integers(0, 60, (M, R, B)).astype(np.float64),
    )
    a, b = valid.copy(), valid.copy()
    assert resolve_picks(a, centre, strength, check, table) == resolve_picks_numpy(
        b, centre, strength, check, table
    )
    np.testing.assert_array_equal(a, b)


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**16), frames=st.integers(1, 9), scale=st.sampled_from([1.0, 2.0, 0.7]))
def test_count_statistics_equals_its_numpy_form(seed: int, frames: int, scale: float) -> None:
    rng = np.random.default_rng(seed)
    M, rows, B, T, width = 3, 7, 12, 5, 320
    cols = rng.uniform(-5.0, width + 5.0, (frames, M, rows))
    cols[rng.random(cols.shape) < 0.3] = np.nan
    prev = cols + rng.normal(0.0, 4.0 * scale, cols.shape)  # changes inside and outside +-T
    prev[rng.random(cols.shape) < 0.2] = np.nan
    # counts already there are added to, not replaced
    shapes = ((M, rows, B), (M, rows, B, B), (M, rows, 2 * T + 1))
    prior, vertical, temporal = (rng.integers(0, 3, shape).astype(np.float64) for shape in shapes)
    tables = (prior, vertical, temporal)
    expected = (prior.copy(), vertical.copy(), temporal.copy())
    before = tables[0].sum()
    assert count_statistics(cols, prev, tables, width, scale, T)
    assert count_statistics_numpy(cols, prev, expected, width, scale, T)
    for got, want in zip(tables, expected, strict=True):
        assert np.array_equal(got, want)
    assert tables[0].sum() == before + np.count_nonzero(np.isfinite(cols))  # every found column


def test_the_database_halves_the_rows_that_grew_too_full() -> None:
    """Forgetting: a (mark, row) table row whose total exceeds ``forget_count`` is halved at the
    next refresh, the others stay."""
    stats = MarkStatistics(4, 320, MarkConfig(min_count=1.0, forget_count=10.0))
    stats.prior[0, 1, :3] = [3.0, 4.0, 4.0]  # 11 > 10
    stats.prior[1, 1, :2] = [5.0, 5.0]  # 10: not more than the limit
    stats.vertical[2, 3, 5, :2] = [7.0, 6.0]
    stats.refresh()
    assert stats.prior[0, 1, :3].tolist() == [1.5, 2.0, 2.0]
    assert stats.prior[1, 1, :2].tolist() == [5.0, 5.0]
    assert stats.vertical[2, 3, 5, :2].tolist() == [3.5, 3.0]
    assert stats.prior.sum() == 15.5 and stats.vertical.sum() == 6.5


def test_counting_refuses_tables_of_another_shape() -> None:
    """The kernel indexes unchecked: shapes that do not fit are refused before any count."""
    cols = np.full((2, 3, 8), 100.0)
    tables = (np.zeros((3, 4, 10)), np.zeros((3, 4, 10, 10)), np.zeros((3, 4, 11)))  # 4 rows, not 8
    for count in (count_statistics, count_statistics_numpy):
        assert not count(cols, cols.copy(), tables, 320, 1.0, 5)
    assert all(not t.any() for t in tables)
    assert count_statistics(cols[:, :, :4].copy(), cols[:, :, :4].copy(), tables, 320, 1.0, 5)
    assert tables[0].sum() == 2 * 3 * 4


def test_mark_statistics_learn_names_a_wrong_shape() -> None:
    stats = MarkStatistics(4, 320, MarkConfig())
    with pytest.raises(PerceptionInputError, match="columns"):
        stats.learn(np.full((3, 64), 100.0), np.ones((3, 64), dtype=bool), None)
    assert stats.n_frames == 0 and not stats.prior.any()
