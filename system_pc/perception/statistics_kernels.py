"""The statistical database's counting and its checks of the guided search's picks, compiled.

`MarkStatistics` (`statistics`) counts confident frames into its tables in batches
(`count_statistics`); the guided search checks its picks against the vertical table
(`resolve_picks`, which also settles two marks claiming one stripe). Counting and checking pay
as kernels (`docs/decisions.md`). Each ``*_numpy`` function is the readable form of
its kernel with the same arguments and results, run instead under ``RLSTEER_NO_JIT=1`` and the
tests' reference: counts are whole numbers added one at a time, so the tables are equal exactly.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from common.jit import NO_JIT, helper, kernel
from system_pc.perception.kernel_args import tuple_type

StatisticsTables = tuple[np.ndarray, np.ndarray, np.ndarray]
"""``(prior, vertical, temporal)``: the database's counts: ``prior`` (M, R, B), ``vertical`` (M, R,
B, B) and ``temporal`` (M, R, 2T+1) (`statistics.MarkStatistics`)."""

VerticalTable = tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, int, float]
"""``(vertical, prior, n_cond, n_prior, width_px, min_count)``: the database's vertical check
(`statistics.MarkStatistics`): counts ``vertical`` (M, R, B, B) and ``prior`` (M, R, B), their
row totals ``n_cond`` (M, R, B) and ``n_prior`` (M, R), the image width [px] and the samples a
cell needs to be trusted."""

# -------------------------------------------------------------------------------------------
# The numpy forms


def _column_bin_numpy(u: np.ndarray, bins: int, width_px: int) -> np.ndarray:
    """`MarkStatistics.column_bin`: the column bin of columns u [px] (0 where not finite)."""
    b = (np.where(np.isfinite(u), u, 0.0) * (bins / width_px)).astype(np.int64)
    return np.minimum(np.maximum(b, 0), bins - 1)


def resolve_picks_numpy(
    valid: np.ndarray,
    centre: np.ndarray,
    strength: np.ndarray,
    vertical_check: bool,
    table: VerticalTable,
) -> int:
    """The guided search's consistency checks on its picks (M, R); clears ``valid`` in place.

    One stripe cannot be two marks: where two marks picked columns less than 1 px apart on a
    row, the weaker claim loses (mark pairs (0, 1), (1, 2), (0, 2) in turn). Then, with
    ``vertical_check``, a pick improbable given the same mark's pick on the row below is dropped:
    P(x_r | x_{r-1}) / P(x_r) < 0.05 where P(x_r | x_{r-1}) has at least ``min_count`` samples,
    both with +1 Laplace smoothing. Pairs are judged on the picks as they were before this
    check. Returns the picks left.
    """
    table_vertical, table_prior, table_n_cond, table_n_prior, table_width_px, table_min_count = (
        table
    )
    M, R = valid.shape
    for ma, mb in ((0, 1), (1, 2), (0, 2)):
        if mb < M:
            clash = valid[ma] & valid[mb] & (np.abs(centre[ma] - centre[mb]) < 1.0)
            a_loses = strength[ma] < strength[mb]
            valid[ma] &= ~(clash & a_loses)
            valid[mb] &= ~(clash & ~a_loses)
    if vertical_check:
        B = table_prior.shape[2]
        below = _column_bin_numpy(centre[:, :-1], B, table_width_px)
        here = _column_bin_numpy(centre[:, 1:], B, table_width_px)
        m, r = np.arange(M)[:, None], np.arange(1, R)[None, :]
        n_cond = table_n_cond[m, r, below]
        p_cond = (table_vertical[m, r, below, here] + 1.0) / (n_cond + B)
        p_prior = (table_prior[m, r, here] + 1.0) / (table_n_prior[:, 1:] + B)
        drop = (
            valid[:, :-1] & valid[:, 1:] & (n_cond >= table_min_count) & (p_cond / p_prior < 0.05)
        )
        valid[:, 1:] &= ~drop
    return int(np.count_nonzero(valid))


def count_statistics_numpy(
    cols: np.ndarray,
    prev: np.ndarray,
    tables: StatisticsTables,
    width_px: int,
    scale: float,
    t_range: int,
) -> bool:
    """Add F frames of found columns to the database's tables; False (and nothing counted) when
    the shapes do not fit together.

    ``cols`` (F, M, R): the columns found (NaN: none); ``prev`` (F, M, R): the previous frame's
    predicted columns (NaN: none). Per found column u of mark m on row r: ``prior[m, r, bin(u)]``,
    ``vertical[m, r + 1, bin(u), bin(u')]`` when row r + 1 has u' too, and
    ``temporal[m, r, rint((u - prev) / scale) + T]`` when that change is within +-T.
    """
    prior, vertical, temporal = tables
    F, M, R = cols.shape
    B = prior.shape[2]
    if (
        prev.shape != cols.shape
        or prior.shape[:2] != (M, R)
        or vertical.shape != (M, R, B, B)
        or temporal.shape[:2] != (M, R)
        or width_px <= 0
    ):
        return False
    found = np.isfinite(cols)
    f, m, r = np.nonzero(found)
    u = cols[f, m, r]
    np.add.at(prior, (m, r, _column_bin_numpy(u, B, width_px)), 1.0)
    vf, vm, vr = np.nonzero(found[:, :, :-1] & found[:, :, 1:])
    below = _column_bin_numpy(cols[vf, vm, vr], B, width_px)
    above = _column_bin_numpy(cols[vf, vm, vr + 1], B, width_px)
    np.add.at(vertical, (vm, vr + 1, below, above), 1.0)
    pp = prev[f, m, r]
    ok = np.isfinite(pp)
    j = np.rint((u[ok] - pp[ok]) / scale).astype(np.int64) + t_range
    inr = (j >= 0) & (j < temporal.shape[2])
    np.add.at(temporal, (m[ok][inr], r[ok][inr], j[inr]), 1.0)
    return True


# -------------------------------------------------------------------------------------------
# The kernels


def _signatures() -> dict[str, Any]:
    from numba import types as t

    f2, f3, f4 = t.float64[:, ::1], t.float64[:, :, ::1], t.float64[:, :, :, ::1]
    table = tuple_type(f4, f3, f3, f2, t.int64, t.float64)
    tables = tuple_type(f3, f4, f3)
    return {
        "resolve_picks": t.int64(t.boolean[:, ::1], f2, f2, t.boolean, table),
        "count_statistics": t.boolean(f3, f3, tables, t.int64, t.float64, t.int64),
    }


SIGNATURES: dict[str, Any] = {} if NO_JIT else _signatures()


@helper()
def _column_bin(u: float, bins: int, width_px: int) -> int:
    """`MarkStatistics.column_bin` of one column u [px] (0 where u is not finite)."""
    v = u if np.isfinite(u) else 0.0
    return min(max(int(v * (bins / width_px)), 0), bins - 1)


@kernel(SIGNATURES.get("resolve_picks"), reference=resolve_picks_numpy)
def resolve_picks(
    valid: np.ndarray,
    centre: np.ndarray,
    strength: np.ndarray,
    vertical_check: bool,
    table: VerticalTable,
) -> int:
    """`resolve_picks_numpy`, compiled."""
    vertical, prior, n_cond, n_prior, width_px, min_count = table
    M, R = valid.shape
    for ma, mb in ((0, 1), (1, 2), (0, 2)):
        if mb >= M:
            continue
        for r in range(R):
            if valid[ma, r] and valid[mb, r] and abs(centre[ma, r] - centre[mb, r]) < 1.0:
                if strength[ma, r] < strength[mb, r]:
                    valid[ma, r] = False
                else:
                    valid[mb, r] = False
    if vertical_check:
        B = prior.shape[2]
        drop = np.zeros((M, R), dtype=np.bool_)
        for m in range(M):
            for r in range(1, R):
                if not (valid[m, r - 1] and valid[m, r]):
                    continue
                a = _column_bin(centre[m, r - 1], B, width_px)
                b = _column_bin(centre[m, r], B, width_px)
                nc = n_cond[m, r, a]
                if nc < min_count:
                    continue
                p_cond = (vertical[m, r, a, b] + 1.0) / (nc + B)
                p_prior = (prior[m, r, b] + 1.0) / (n_prior[m, r] + B)
                if p_cond / p_prior < 0.05:
                    drop[m, r] = True
        for m in range(M):
            for r in range(R):
                if drop[m, r]:
                    valid[m, r] = False
    left = 0
    for m in range(M):
        for r in range(R):
            if valid[m, r]:
                left += 1
    return left


@kernel(SIGNATURES.get("count_statistics"), reference=count_statistics_numpy)
def count_statistics(
    cols: np.ndarray,
    prev: np.ndarray,
    tables: StatisticsTables,
    width_px: int,
    scale: float,
    t_range: int,
) -> bool:
    """`count_statistics_numpy`, compiled (the tables indexed unchecked after the shape check)."""
    prior, vertical, temporal = tables
    F, M, R = cols.shape
    B = prior.shape[2]
    J = temporal.shape[2]
    if (
        prev.shape != cols.shape
        or prior.shape[0] != M
        or prior.shape[1] != R
        or vertical.shape[0] != M
        or vertical.shape[1] != R
        or vertical.shape[2] != B
        or vertical.shape[3] != B
        or temporal.shape[0] != M
        or temporal.shape[1] != R
        or width_px <= 0
    ):
        return False
    for f in range(F):
        for m in range(M):
            for r in range(R):
                u = cols[f, m, r]
                if not np.isfinite(u):
                    continue
                b = _column_bin(u, B, width_px)
                prior[m, r, b] += 1.0
                if r + 1 < R:
                    un = cols[f, m, r + 1]
                    if np.isfinite(un):
                        vertical[m, r + 1, b, _column_bin(un, B, width_px)] += 1.0
                pp = prev[f, m, r]
                if np.isfinite(pp):
                    j = np.int64(np.rint((u - pp) / scale)) + t_range
                    if 0 <= j < J:
                        temporal[m, r, j] += 1.0
    return True


__all__ = [
    "StatisticsTables",
    "VerticalTable",
    "count_statistics",
    "count_statistics_numpy",
    "resolve_picks",
    "resolve_picks_numpy",
]
