"""The statistical database of road-mark positions, learned online from confident frames.

The paper's System-PC finds the road marks helped by "a self-created statistical database
storing the conditional probabilities of road mark positions", which makes the extraction
"faster and more reliable". `MarkStatistics` is that database: per mark and scan row, P(column)
(prior), P(column | the mark on the scan row below) (vertical) and P(column | the column the
previous frame's road model predicts) (temporal). The guided search (`track`) looks only inside
the temporal table's most probable windows and checks its picks against the vertical table; the
full search breaks ties between labellings with the prior. The tables persist with the knowledge
base (`MarkStatistics.to_arrays` / `from_arrays`).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

from system_pc.errors import KnowledgeError, PerceptionInputError
from system_pc.perception import statistics_kernels
from system_pc.perception.lane_model import MARK_NAMES
from system_pc.perception.statistics_kernels import VerticalTable

if TYPE_CHECKING:
    from system_pc.perception.marks import MarkConfig

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]
BoolArray = NDArray[np.bool_]

N_MARKS = len(MARK_NAMES)
STATISTICS_SCHEMA = 1
"""Version of `MarkStatistics.to_arrays`' layout."""


class MarkStatistics:
    """Conditional probabilities of road-mark positions, learned online from confident frames.

    Tables (counts; probabilities are counts + 1 Laplace smoothing, normalised):

    - ``prior[m, r, b]``: mark m seen in column bin b of scan row r: P(x_r).
    - ``vertical[m, r, a, b]``: mark m in bin a on scan row r-1 (the row below, nearer) and in
      bin b on row r: P(x_r | x_{r-1}). Row 0 (the nearest) has no row below and stays empty.
    - ``temporal[m, r, j]``: the change ``x_r(t) - xhat_r(t-1) = j - T`` [scaled px] between the
      column found now and the column the previous frame's road model predicted for row r:
      P(x_r(t) | xhat_r(t-1)), assumed shift-invariant along the row (T = temporal range).

    A table row (fixed m, r) whose total count exceeds ``forget_count`` is halved, so old
    observations fade geometrically and the counts stay bounded.
    """

    def __init__(self, n_rows: int, width_px: int, config: MarkConfig) -> None:
        self.n_rows = int(n_rows)
        self.width_px = int(width_px)
        self.bins = config.statistics_bins
        self.scale = max(self.width_px / 320.0, 1e-9)
        self.range = config.temporal_range_px
        self.min_count = config.min_count
        self.window_level = config.window_level
        self.forget_count = config.forget_count
        B, T = self.bins, self.range
        self.prior = np.zeros((N_MARKS, self.n_rows, B))
        self.vertical = np.zeros((N_MARKS, self.n_rows, B, B))
        self.temporal = np.zeros((N_MARKS, self.n_rows, 2 * T + 1))
        self.n_frames = 0
        self.refresh_every = 8
        self._buffer: list[tuple[FloatArray, FloatArray]] = []
        self._windows: tuple[FloatArray, FloatArray, BoolArray, FloatArray] | None = None
        self._vertical: VerticalTable | None = None
        self._prior_windows: (
            tuple[FloatArray, FloatArray, FloatArray, BoolArray, FloatArray] | None
        ) = None

    # -- lookups ----------------------------------------------------------------------------
    def column_bin(self, u: FloatArray) -> IntArray:
        b = (np.where(np.isfinite(u), u, 0.0) * (self.bins / self.width_px)).astype(np.int64)
        return np.minimum(np.maximum(b, 0), self.bins - 1)

    def temporal_windows(self) -> tuple[FloatArray, FloatArray, BoolArray, FloatArray]:
        """(lo, hi, ready, probability table): the most probable window of the temporal change.

        lo/hi [px] per (mark, row) bound the changes whose probability is at least
        ``window_level`` of the mode's, widened by one cell; ``ready`` says the cell has enough
        samples to be trusted. The probability table is (M, R, 2T+1), normalised per row.
        """
        if self._windows is None:
            h = self.temporal
            total = h.sum(axis=2)
            ready = total >= self.min_count
            peak = h.max(axis=2, keepdims=True)
            inwin = h >= np.maximum(self.window_level * peak, 1.0)
            n = h.shape[2]
            first = np.argmax(inwin, axis=2)
            last = n - 1 - np.argmax(inwin[..., ::-1], axis=2)
            lo = (first - 1 - self.range) * self.scale
            hi = (last + 1 - self.range) * self.scale
            prob = (h + 1.0) / (total[..., None] + n)
            self._windows = (lo.astype(np.float64), hi.astype(np.float64), ready, prob)
        return self._windows

    def prior_windows(self) -> tuple[FloatArray, FloatArray, FloatArray, BoolArray, FloatArray]:
        """(centre, lo, hi, ready, log ratio): the window of the prior P(column) per (mark, row).

        The columns [centre + lo, centre + hi] [px] span the bins whose count is at least
        ``window_level`` of the most probable one's, widened by one bin each side (centre is 0:
        the bounds are absolute columns); ``ready``: the row has ``min_count`` samples. The log
        ratio table ``log(P(bin) * B)`` (M * R * B,) flat: the prior against a uniform one.
        Renewed with the other derived tables.
        """
        if self._prior_windows is None:
            h = self.prior
            B = self.bins
            total = h.sum(axis=2)
            ready = total >= self.min_count
            peak = h.max(axis=2, keepdims=True)
            inwin = h >= np.maximum(self.window_level * peak, 1.0)
            first = np.argmax(inwin, axis=2)
            last = B - 1 - np.argmax(inwin[..., ::-1], axis=2)
            px_per_bin = self.width_px / B
            lo = (first - 1) * px_per_bin
            hi = (last + 2) * px_per_bin
            ratio = (h + 1.0) / (total[..., None] + B) * B
            self._prior_windows = (
                np.zeros(lo.shape),
                lo.astype(np.float64),
                hi.astype(np.float64),
                ready & inwin.any(axis=2),
                np.log(ratio).ravel(),
            )
        return self._prior_windows

    def vertical_table(self) -> VerticalTable:
        """The vertical and prior counts with their row totals (M, R, B) and (M, R), as the
        guided search's check of its picks reads them (`statistics_kernels.resolve_picks`).

        Only the sums are cached (renewed with the windows); the ratios themselves are formed
        for the few (mark, row, bin) cells a frame asks about, not for the whole B x B table.
        """
        if self._vertical is None:
            self._vertical = self._vertical_table(
                self.vertical.sum(axis=-1), self.prior.sum(axis=-1)
            )
        return self._vertical

    def _vertical_table(
        self, vertical_totals: FloatArray, prior_totals: FloatArray
    ) -> VerticalTable:
        return (
            self.vertical,
            self.prior,
            vertical_totals,
            prior_totals,
            self.width_px,
            float(self.min_count),
        )

    def prior_probability(self, u: FloatArray) -> FloatArray:
        """P(x_r = bin(u) | mark) for columns u of shape (..., M, R); (..., M, R)."""
        pr = self.prior
        total = pr.sum(axis=2)
        b = self.column_bin(u)
        m_idx = np.arange(N_MARKS)[:, None]
        r_idx = np.arange(self.n_rows)[None, :]
        return (pr[m_idx, r_idx, b] + 1.0) / (total + self.bins)

    # -- learning ---------------------------------------------------------------------------
    def learn(
        self, columns: FloatArray, valid: BoolArray, predicted_prev: FloatArray | None
    ) -> None:
        """Add one confident frame: ``columns`` (M, R) found, ``predicted_prev`` (M, R) or None.

        Frames are buffered and counted in batches of ``refresh_every`` (one vectorised update
        instead of one per frame); `flush` applies the buffer at once (done before persisting).
        """
        if (
            columns.shape != self.prior.shape[:2]
            or valid.shape != columns.shape
            or (predicted_prev is not None and predicted_prev.shape != columns.shape)
        ):
            raise PerceptionInputError(
                f"mark statistics learn (marks, rows) = {self.prior.shape[:2]}; "
                f"got columns {columns.shape}, valid {valid.shape}, "
                f"predicted {None if predicted_prev is None else predicted_prev.shape}"
            )
        if not valid.any():
            return
        prev = np.full(columns.shape, np.nan) if predicted_prev is None else predicted_prev
        self._buffer.append((np.where(valid, columns, np.nan), prev))
        self.n_frames += 1
        if len(self._buffer) >= self.refresh_every or self._windows is None:
            self.flush()

    def flush(self) -> None:
        """Count the buffered frames and refresh the derived windows and tables."""
        if self._buffer:
            cols = np.stack([c for c, _ in self._buffer])  # (F, M, R)
            prev = np.stack([p for _, p in self._buffer])
            self._buffer = []
            tables = (self.prior, self.vertical, self.temporal)
            if not statistics_kernels.count_statistics(
                cols, prev, tables, self.width_px, float(self.scale), int(self.range)
            ):
                raise PerceptionInputError(
                    f"mark statistics: frames of shape {cols.shape[1:]} do not fit the tables"
                )
        self.refresh()

    def refresh(self) -> None:
        """Apply forgetting and recompute the derived windows and tables from the counts.

        Done every ``refresh_every`` learned frames (the statistics move slowly; recomputing the
        windows every frame would cost more than the search they guide).
        """
        prior_totals = self._forget(self.prior)
        self._forget(self.temporal)
        vertical_totals = self._forget(self.vertical)
        self._windows = None
        self._prior_windows = None
        self._vertical = self._vertical_table(vertical_totals, prior_totals)

    def _forget(self, table: FloatArray) -> FloatArray:
        """Halve the rows of ``table`` (..., B) whose total exceeds ``forget_count``, in place;
        returns the rows' totals (...) after it (a halved total is exactly half the sum)."""
        totals = table.sum(axis=-1)
        full = totals > self.forget_count
        if full.any():
            table[full] *= 0.5
            totals[full] *= 0.5
        return totals

    @property
    def n_samples(self) -> int:
        """Total (decayed) number of mark observations in the prior."""
        return int(self.prior.sum())

    def ready_fraction(self) -> float:
        """Fraction of (mark, row) cells whose temporal window is trusted."""
        return float(np.mean(self.temporal_windows()[2]))

    # -- persistence ------------------------------------------------------------------------
    def to_arrays(self) -> dict[str, np.ndarray]:
        """Named arrays for the knowledge base (float64 counts, plus a small header)."""
        self.flush()
        meta = np.array(
            [STATISTICS_SCHEMA, self.n_rows, self.width_px, self.bins, self.range, self.n_frames],
            dtype=np.int64,
        )
        return {
            "meta": meta,
            "prior": self.prior.copy(),
            "vertical": self.vertical.copy(),
            "temporal": self.temporal.copy(),
        }

    @classmethod
    def from_arrays(cls, arrays: Mapping[str, np.ndarray], config: MarkConfig) -> MarkStatistics:
        """Restore; `KnowledgeError` when the arrays are damaged or from another set-up."""
        try:
            meta = np.asarray(arrays["meta"], dtype=np.int64)
            prior = np.asarray(arrays["prior"], dtype=np.float64)
            vertical = np.asarray(arrays["vertical"], dtype=np.float64)
            temporal = np.asarray(arrays["temporal"], dtype=np.float64)
        except KeyError as exc:
            raise KnowledgeError(f"mark statistics: missing array {exc.args[0]!r}") from None
        except (TypeError, ValueError) as exc:
            raise KnowledgeError(f"mark statistics: unreadable array: {exc}") from None
        if meta.shape != (6,) or meta[0] != STATISTICS_SCHEMA:
            raise KnowledgeError(f"mark statistics: unsupported header {meta.tolist()!r}")
        _, n_rows, width, bins, rng, n_frames = (int(v) for v in meta)
        if bins != config.statistics_bins or rng != config.temporal_range_px:
            raise KnowledgeError(
                f"mark statistics were learned with {bins} bins / range {rng}, "
                f"the configuration has {config.statistics_bins} / {config.temporal_range_px}"
            )
        if n_rows < 2 or width < 16:
            raise KnowledgeError(f"mark statistics: impossible header {meta.tolist()!r}")
        stats = cls(n_rows, width, config)
        for name, arr, target in (
            ("prior", prior, stats.prior),
            ("vertical", vertical, stats.vertical),
            ("temporal", temporal, stats.temporal),
        ):
            if arr.shape != target.shape:
                raise KnowledgeError(
                    f"mark statistics: {name} has shape {arr.shape}, expected {target.shape}"
                )
            if not np.all(np.isfinite(arr)) or np.any(arr < 0):
                raise KnowledgeError(f"mark statistics: {name} holds negative or non-finite counts")
            target[...] = arr
        stats.n_frames = n_frames
        return stats


__all__ = ["N_MARKS", "STATISTICS_SCHEMA", "MarkStatistics"]
