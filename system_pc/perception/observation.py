"""What the mark search found in one frame, and how much to trust it.

`MarkObservation` is the mark search's result (the marks on every scan row, the fitted road, the
way it was found), read by the ACSD (`acsd.Acsd.from_observation`) and the learner. `confidence`
is the share of the solid marks' in-view cells that were seen, times the share of the picks the
fit kept: both searches accept a road only with enough of it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from system_pc.perception.candidates import Candidates
from system_pc.perception.lane_model import MARK_NAMES, LaneFit

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]
BoolArray = NDArray[np.bool_]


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


def confidence(
    inl: BoolArray, pred: FloatArray, valid: BoolArray, solid: BoolArray, width_px: float
) -> float:
    """A mark search's confidence from its inliers ``inl``, the fitted road's columns ``pred``
    and its valid picks ``valid`` (M, R): the share of the solid marks' (``solid`` (M,)) cells in
    view (``pred`` finite and within 2 px of the image's sides) that have an inlier, times the
    inliers' share of the valid picks."""
    view = np.isfinite(pred) & (pred >= 2.0) & (pred <= width_px - 2.0) & solid[:, None]
    n_view = int(np.count_nonzero(view))
    seen = float(np.count_nonzero(inl & view)) / n_view if n_view else 0.0
    return seen * (float(np.count_nonzero(inl)) / max(int(np.count_nonzero(valid)), 1))


def from_candidates(
    rows_px: IntArray,
    cand: Candidates,
    pick: IntArray | None,
    inl: BoolArray | None,
    fit: LaneFit | None,
    pred: FloatArray | None,
    *,
    found: bool,
    guided: bool,
    full: bool,
    confidence: float,
) -> MarkObservation:
    """The observation of a full search: the candidates ``pick`` (M, R) (column index per mark
    and row) where ``inl``, or nothing found when ``pick`` is None."""
    shape = (len(MARK_NAMES), len(rows_px))
    if pick is None or inl is None:
        nan = np.full(shape, np.nan)
        return MarkObservation(
            rows_px,
            nan,
            nan.copy(),
            nan.copy(),
            np.zeros(shape),
            np.zeros(shape, dtype=bool),
            nan.copy() if pred is None else pred,
            fit,
            found,
            guided,
            full,
            confidence,
            cand.count,
        )

    def take(a: FloatArray, fill: float) -> FloatArray:
        return np.where(inl, np.take_along_axis(a, pick.T, axis=1).T, fill)

    return MarkObservation(
        rows_px,
        take(cand.centre_px, np.nan),
        take(cand.left_px, np.nan),
        take(cand.right_px, np.nan),
        take(cand.strength, 0.0),
        inl.copy(),
        np.full(shape, np.nan) if pred is None else pred,
        fit,
        found,
        guided,
        full,
        confidence,
        cand.count,
    )


__all__ = ["MarkObservation", "confidence", "from_candidates"]
