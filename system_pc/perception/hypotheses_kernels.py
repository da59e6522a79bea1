"""The full search's Hough votes and its hypotheses' evidence, compiled (`hypotheses`).

Every candidate votes for every heading, curvature and label (`hough_votes`); every hypothesis
labels every candidate with its nearest mark (`label_points`, the refinement) and collects the
evidence for and against it (`score_cells`). Each pays in the full search
(`docs/decisions.md`). The ``*_numpy`` functions are the readable forms, with the same
arguments and results, run instead under ``RLSTEER_NO_JIT=1`` and the tests' reference: the
kernels do the same arithmetic in the same order (the effective curvature summed as ``np.sum``
sums, `_knot_sum`), so the results are equal bit for bit.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from common.jit import NO_JIT, helper, kernel
from system_pc.perception.kernel_args import tuple_type
from system_pc.perception.lane_model import stable_root

VotePoints = tuple[np.ndarray, np.ndarray, np.ndarray]
"""``(x, y, weight)``: the voting points (n,): ground position ahead and left [m], and vote
weight."""

HoughCells = tuple[np.ndarray, np.ndarray, float, float]
"""``(psis, kappas, offset_max_m, offset_cell_m)``: the accumulator's cells: headings [rad],
curvatures [1/m], and the offset cells, D of them ``offset_cell_m`` apart from -``offset_max_m``."""

CandidateCells = tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]
"""``(x, y, present, strength, basis)``: the candidates as the scoring reads them, (R, C): ground
position [m] (NaN in padding), presence, strength (threshold units), and the curvature basis at
their distance (R, C, K) (NaN distances read as 0 there)."""

MarkLayout = tuple[np.ndarray, np.ndarray]
"""``(offsets, solid)``: the marks: offset from the centreline [m] and whether solid (must be seen
in view), (M,)."""

Evidence = tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]
"""``(label, inlier, support, missing)``: out of `score_cells` for H hypotheses: each cell's nearest
mark ``label`` and ``inlier`` flag (H, R, C), the ``support`` of each (mark, row) (H, M, R) and
the ``missing`` solid cells in view (H,)."""

LabelPoints = tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]
"""``(x, y, present, basis, gate)``: flat points (N,) for `label_points`: ground position [m] (NaN
read as 0), presence, the curvature basis at their distance (N, K) and the labelling gate of each
[m]."""

# -------------------------------------------------------------------------------------------
# The numpy forms


def hough_votes_numpy(
    points: VotePoints, offsets: np.ndarray, cells: HoughCells, acc: np.ndarray
) -> None:
    """The votes of `hypotheses.hough_hypotheses`, added into ``acc`` (K, P, D).

    Every point (x, y) [m] votes with its weight, for every curvature ``kappas[k]``, heading
    ``psis[p]`` and mark offset o, for the offset cell of the d that puts it on that mark: the
    root of ``kappa/2 d^2 + (kappa L - 1) d + (kappa r^2/2 - L + o - kappa o^2/2)`` continuous
    with the straight road's, L = x sin psi + y cos psi (`lane_model.solve_offset`); no vote
    where there is none or it falls outside the D cells.
    """
    cells_psis, cells_kappas, cells_offset_max_m, cells_offset_cell_m = cells
    x, y, weight = points
    K, P, D = acc.shape
    kk = cells_kappas[:, None, None, None]
    pp = cells_psis[None, :, None, None]
    oo = offsets[None, None, :, None]
    lat = x * np.sin(pp) + y * np.cos(pp)
    c = kk * (x * x + y * y) / 2.0 - lat + oo - kk * oo * oo / 2.0
    d = stable_root(np.broadcast_to(kk / 2.0, c.shape), np.broadcast_to(kk * lat - 1.0, c.shape), c)
    with np.errstate(invalid="ignore"):
        cell = np.rint((d + cells_offset_max_m) / cells_offset_cell_m)
        ok = np.isfinite(cell) & (cell >= 0) & (cell < D)
    flat = (np.arange(K)[:, None, None, None] * P + np.arange(P)[None, :, None, None]) * D
    idx = (flat + np.where(ok, cell, 0)).astype(np.int64)
    votes = np.bincount(
        idx[ok], weights=np.broadcast_to(weight, idx.shape)[ok], minlength=K * P * D
    )
    acc += votes.reshape(K, P, D)


def _distances(
    params: np.ndarray, x: np.ndarray, y: np.ndarray, offsets: np.ndarray, basis: np.ndarray
) -> np.ndarray:
    """|f| of points (x, y (...), basis (..., K)) from every mark of every hypothesis: (H, M, ...)
    (`lane_model.mark_distance`)."""
    pad = (None,) * x.ndim
    d = params[(slice(None), None, *pad, 0)]
    psi = params[(slice(None), None, *pad, 1)]
    k = np.sum(basis[None, None] * params[(slice(None), None, *pad, slice(2, None))], axis=-1)
    o = offsets[(None, slice(None), *pad)]
    lat = x * np.sin(psi) + y * np.cos(psi)
    return np.abs(
        k * (x * x + y * y) / 2.0 - (1.0 - k * d) * lat - d + k * d * d / 2.0 + o - k * o * o / 2.0
    )


def score_cells_numpy(
    params: np.ndarray,
    cells: CandidateCells,
    marks: MarkLayout,
    gate: np.ndarray,
    pred: np.ndarray,
    width_px: float,
    out: Evidence,
) -> bool:
    """The evidence of H road hypotheses ``params`` (H, P) in the candidates.

    Every candidate cell (r, c) takes the label of its nearest mark (the first of equals; of a
    NaN point the first mark); it is an inlier when present and within ``gate[r]`` of it.
    ``support[h, m, r]`` is the strongest inlier's strength (capped at 3) of mark m on row r,
    ``missing[h]`` the number of (mark, row) cells of a solid mark in view (``pred`` (H, M, R)
    finite and within 2 px of the borders) without support. False when the shapes do not fit.
    """
    cells_x, cells_y, cells_present, cells_strength, cells_basis = cells
    marks_offsets, marks_solid = marks
    out_label, out_inlier, out_support, out_missing = out
    H, P = params.shape
    R, C = cells_x.shape
    M = marks_offsets.shape[0]
    if (
        M == 0
        or P < 3
        or any(a.shape != (R, C) for a in cells[:4])
        or cells_basis.shape != (R, C, P - 2)
        or gate.shape[0] != R
        or marks_solid.shape[0] != M
        or pred.shape != (H, M, R)
        or out_label.shape != (H, R, C)
        or out_inlier.shape != (H, R, C)
        or out_support.shape != (H, M, R)
        or out_missing.shape[0] != H
    ):
        return False
    with np.errstate(invalid="ignore"):
        dist = _distances(params, cells_x, cells_y, marks_offsets, cells_basis)  # (H, M, R, C)
        label = np.argmin(dist, axis=1)
        near = np.take_along_axis(dist, label[:, None], axis=1)[:, 0]
        inlier = cells_present[None] & (near <= gate[None, :, None])
    out_label[:] = label
    out_inlier[:] = inlier
    out_support[:] = 0.0
    hh, rr, cc = np.nonzero(inlier)
    np.maximum.at(out_support, (hh, label[hh, rr, cc], rr), np.minimum(cells_strength[rr, cc], 3.0))
    with np.errstate(invalid="ignore"):
        view = np.isfinite(pred) & (pred >= 2.0) & (pred <= width_px - 2.0)
    out_missing[:] = np.count_nonzero(
        view & (out_support == 0) & marks_solid[None, :, None], axis=(1, 2)
    )
    return True


def label_points_numpy(
    params: np.ndarray,
    points: LabelPoints,
    offsets: np.ndarray,
    label: np.ndarray,
    active: np.ndarray,
) -> bool:
    """The labelling step of the refinement: for every hypothesis h and point n, its nearest
    mark ``label`` (H, N), and whether it takes part in the next fit, ``active`` (H, N):
    present and within its gate. False when the shapes do not fit."""
    points_x, points_y, points_present, points_basis, points_gate = points
    H, P = params.shape
    N = points_x.shape[0]
    if (
        offsets.shape[0] == 0
        or P < 3
        or any(a.shape[0] != N for a in points)
        or points_basis.shape[1] != P - 2
        or label.shape != (H, N)
        or active.shape != (H, N)
    ):
        return False
    with np.errstate(invalid="ignore"):
        dist = _distances(params, points_x, points_y, offsets, points_basis)  # (H, M, N)
        label[:] = np.argmin(dist, axis=1)
        near = np.take_along_axis(dist, label[:, None], axis=1)[:, 0]
        active[:] = points_present[None] & (near <= points_gate[None])
    return True


# -------------------------------------------------------------------------------------------
# The kernels


@helper()
def _knot_sum(basis: np.ndarray, params: np.ndarray) -> float:
    """sum_j basis[j] params[2 + j], added in the order ``np.sum`` adds a contiguous axis of
    up to 128 values: from 0, one by one below 8 values; from 8 on in 8 interleaved partial
    sums, combined pairwise, then the rest one by one (numpy's pairwise summation)."""
    K = basis.shape[0]
    if K < 8:
        acc = 0.0
        for j in range(K):
            acc += basis[j] * params[2 + j]
        return acc
    r0 = basis[0] * params[2]
    r1 = basis[1] * params[3]
    r2 = basis[2] * params[4]
    r3 = basis[3] * params[5]
    r4 = basis[4] * params[6]
    r5 = basis[5] * params[7]
    r6 = basis[6] * params[8]
    r7 = basis[7] * params[9]
    i = 8
    while i < K - K % 8:
        r0 += basis[i] * params[2 + i]
        r1 += basis[i + 1] * params[3 + i]
        r2 += basis[i + 2] * params[4 + i]
        r3 += basis[i + 3] * params[5 + i]
        r4 += basis[i + 4] * params[6 + i]
        r5 += basis[i + 5] * params[7 + i]
        r6 += basis[i + 6] * params[8 + i]
        r7 += basis[i + 7] * params[9 + i]
        i += 8
    acc = ((r0 + r1) + (r2 + r3)) + ((r4 + r5) + (r6 + r7))
    while i < K:
        acc += basis[i] * params[2 + i]
        i += 1
    return 0.0 + acc


@helper()
def _mark_gap(
    params: np.ndarray,
    sin_psi: float,
    cos_psi: float,
    basis: np.ndarray,
    x: float,
    y: float,
    o: float,
) -> float:
    """|f| of ground point (x, y) from the mark at offset o (`lane_model.mark_distance`)."""
    k = _knot_sum(basis, params)
    d = params[0]
    lat = x * sin_psi + y * cos_psi
    return abs(
        k * (x * x + y * y) / 2.0 - (1.0 - k * d) * lat - d + k * d * d / 2.0 + o - k * o * o / 2.0
    )


@helper()
def _nearest_mark(
    params: np.ndarray,
    sin_psi: float,
    cos_psi: float,
    basis: np.ndarray,
    x: float,
    y: float,
    offsets: np.ndarray,
) -> tuple[int, float]:
    """The mark nearest to (x, y) and |f| from it, as ``np.argmin`` picks: the first smallest,
    or the first NaN where there is one."""
    best = _mark_gap(params, sin_psi, cos_psi, basis, x, y, offsets[0])
    label = 0
    if best != best:
        return 0, best
    for m in range(1, offsets.shape[0]):
        v = _mark_gap(params, sin_psi, cos_psi, basis, x, y, offsets[m])
        if v != v:
            return m, v
        if v < best:
            best = v
            label = m
    return label, best


def _signatures() -> dict[str, Any]:
    from numba import types as t

    f1, f2, f3 = t.float64[::1], t.float64[:, ::1], t.float64[:, :, ::1]
    b1, b2, b3 = t.boolean[::1], t.boolean[:, ::1], t.boolean[:, :, ::1]
    votes = tuple_type(f1, f1, f1)
    grid = tuple_type(f1, f1, t.float64, t.float64)
    cells = tuple_type(f2, f2, b2, f2, f3)
    marks = tuple_type(f1, b1)
    evidence = tuple_type(t.int64[:, :, ::1], b3, f3, t.int64[::1])
    labelled = tuple_type(f1, f1, b1, f2, f1)
    return {
        "hough_votes": t.void(votes, f1, grid, f3),
        "score_cells": t.boolean(f2, cells, marks, f1, f3, t.float64, evidence),
        "label_points": t.boolean(f2, labelled, f1, t.int64[:, ::1], b2),
    }


SIGNATURES: dict[str, Any] = {} if NO_JIT else _signatures()


@kernel(SIGNATURES.get("hough_votes"), reference=hough_votes_numpy)
def hough_votes(
    points: VotePoints, offsets: np.ndarray, cells: HoughCells, acc: np.ndarray
) -> None:
    """`hough_votes_numpy`, compiled: the terms that do not depend on the mark formed once per
    (kappa, psi) or kappa, the votes added in the same order as numpy's ``bincount``."""
    x, y, weight = points
    psis, kappas, offset_max_m, offset_cell_m = cells
    K, P, D = acc.shape
    N = x.shape[0]
    r2 = np.empty(N)
    for n in range(N):
        r2[n] = x[n] * x[n] + y[n] * y[n]
    half_kr2 = np.empty(N)
    lat_n = np.empty(N)
    b_n = np.empty(N)
    for ki in range(K):
        kappa = kappas[ki]
        a = kappa / 2.0
        for n in range(N):
            half_kr2[n] = kappa * r2[n] / 2.0
        for pi in range(P):
            sp, cp = np.sin(psis[pi]), np.cos(psis[pi])
            for n in range(N):
                lat_n[n] = x[n] * sp + y[n] * cp
                b_n[n] = kappa * lat_n[n] - 1.0
            for m in range(offsets.shape[0]):
                o = offsets[m]
                half_ko2 = kappa * o * o / 2.0
                for n in range(N):
                    b = b_n[n]
                    c = half_kr2[n] - lat_n[n] + o - half_ko2
                    disc = b * b - 4.0 * a * c
                    if not disc >= 0.0:
                        continue
                    q = -(b + (1.0 if b >= 0 else -1.0) * np.sqrt(disc)) / 2.0
                    if not abs(q) > 1e-12:
                        continue
                    cell = np.rint((c / q + offset_max_m) / offset_cell_m)
                    if cell >= 0 and cell < D:
                        acc[ki, pi, np.int64(cell)] += weight[n]


@kernel(SIGNATURES.get("score_cells"), reference=score_cells_numpy)
def score_cells(
    params: np.ndarray,
    cells: CandidateCells,
    marks: MarkLayout,
    gate: np.ndarray,
    pred: np.ndarray,
    width_px: float,
    out: Evidence,
) -> bool:
    """`score_cells_numpy`, compiled (the shapes checked, then indexed unchecked)."""
    x, y, present, strength, basis = cells
    offsets, solid = marks
    label, inlier, support, missing = out
    H, P = params.shape
    R, C = x.shape
    M = offsets.shape[0]
    K = P - 2
    if (
        M == 0
        or K < 1
        or y.shape[0] != R
        or y.shape[1] != C
        or present.shape[0] != R
        or present.shape[1] != C
        or strength.shape[0] != R
        or strength.shape[1] != C
        or basis.shape[0] != R
        or basis.shape[1] != C
        or basis.shape[2] != K
        or gate.shape[0] != R
        or solid.shape[0] != M
        or pred.shape[0] != H
        or pred.shape[1] != M
        or pred.shape[2] != R
        or label.shape[0] != H
        or label.shape[1] != R
        or label.shape[2] != C
        or inlier.shape[0] != H
        or inlier.shape[1] != R
        or inlier.shape[2] != C
        or support.shape[0] != H
        or support.shape[1] != M
        or support.shape[2] != R
        or missing.shape[0] != H
    ):
        return False
    support[:] = 0.0
    for h in range(H):
        sp = np.sin(params[h, 1])
        cp = np.cos(params[h, 1])
        for r in range(R):
            for c in range(C):
                m, dmin = _nearest_mark(params[h], sp, cp, basis[r, c], x[r, c], y[r, c], offsets)
                label[h, r, c] = m
                ok = present[r, c] and dmin <= gate[r]
                inlier[h, r, c] = ok
                if ok:
                    s = min(strength[r, c], 3.0)
                    if s > support[h, m, r]:
                        support[h, m, r] = s
        n = 0
        for m in range(M):
            if not solid[m]:
                continue
            for r in range(R):
                u = pred[h, m, r]
                if np.isfinite(u) and u >= 2.0 and u <= width_px - 2.0 and support[h, m, r] == 0:
                    n += 1
        missing[h] = n
    return True


@kernel(SIGNATURES.get("label_points"), reference=label_points_numpy)
def label_points(
    params: np.ndarray,
    points: LabelPoints,
    offsets: np.ndarray,
    label: np.ndarray,
    active: np.ndarray,
) -> bool:
    """`label_points_numpy`, compiled."""
    x, y, present, basis, gate = points
    H, P = params.shape
    N = x.shape[0]
    if (
        offsets.shape[0] == 0
        or P < 3
        or y.shape[0] != N
        or present.shape[0] != N
        or basis.shape[0] != N
        or basis.shape[1] != P - 2
        or gate.shape[0] != N
        or label.shape[0] != H
        or label.shape[1] != N
        or active.shape[0] != H
        or active.shape[1] != N
    ):
        return False
    for h in range(H):
        sp = np.sin(params[h, 1])
        cp = np.cos(params[h, 1])
        for n in range(N):
            m, dmin = _nearest_mark(params[h], sp, cp, basis[n], x[n], y[n], offsets)
            label[h, n] = m
            active[h, n] = present[n] and dmin <= gate[n]
    return True


__all__ = [
    "CandidateCells",
    "Evidence",
    "HoughCells",
    "LabelPoints",
    "MarkLayout",
    "VotePoints",
    "hough_votes",
    "hough_votes_numpy",
    "label_points",
    "label_points_numpy",
    "score_cells",
    "score_cells_numpy",
]
