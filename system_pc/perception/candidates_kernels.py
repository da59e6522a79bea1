"""The edge operators' compiled parts (`candidates`): the candidate pass's peaks, suppression,
centres and edges, and the rows' detection thresholds of the guided search.

`stripe_candidates` pays in the full search, `row_thresholds` in the guided search
(`docs/decisions.md`). ``stripe_candidates_numpy`` and ``row_thresholds_numpy`` are
the readable forms (and the kernels' references, run instead under ``RLSTEER_NO_JIT=1``); the
kernels do the same arithmetic in the same order, so the results are equal bit for bit.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from common.jit import NO_JIT, helper, kernel
from system_pc.perception.kernel_args import tuple_type

EdgeOperator = tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]
"""``(d_m, d_p, in_a, dfits)``: the box derivative ``D(x) = mean(I[x:x+k]) - mean(I[x-k:x])``: its
index tables into the rows' flat cumulative sums (R, W + 1) and where it fits inside the row."""

RowSizes = tuple[np.ndarray, np.ndarray, np.ndarray]
"""``(operator_px, stripe_px, max_width_px)``: per scan row (R,): the edge operator's half size and
the stripe's width [px] (int64), and the widest plausible mark [px] (float64)."""

ThresholdSamples = tuple[
    np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray
]
"""``(in_a, in_b, l_a, l_b, stripe_px, flank_px, fits)``: the stripe operator at S sampled start
columns per row: index tables (R, S) of its inner box and left flank into the rows' flat
cumulative sums, its sizes per row (R,) and where it fits (R, S)."""

CandidateSlots = tuple[np.ndarray, np.ndarray, np.ndarray]
"""``(left, right, strength)``: out: per row (R, C), strongest first, the candidates' edges [px] and
strengths (in units of the row's threshold); unused cells NaN, NaN, 0."""


def _fits(
    stripe: np.ndarray,
    thr: np.ndarray,
    cs: np.ndarray,
    edge: EdgeOperator,
    sizes: RowSizes,
    out: CandidateSlots,
) -> bool:
    """Whether the arrays fit together (the kernel indexes them unchecked)."""
    d_m, d_p, in_a, dfits = edge
    out_left, out_right, out_strength = out
    R, W1 = stripe.shape
    cap = out_left.shape[1]
    if W1 < 3 or cap < 1 or thr.shape[0] != R or any(a.shape[0] != R for a in sizes):
        return False
    if any(t.shape != (R, W1) for t in edge) or any(t.shape != (R, cap) for t in out):
        return False
    return not any(np.any(dfits & ((t < 0) | (t >= cs.shape[0]))) for t in edge[:3])


def _parabola(d: np.ndarray, base: np.ndarray, i: np.ndarray, W: int) -> np.ndarray:
    """Sub-pixel offset of the extremum of flat d at row base + i (a parabola through 3 samples)."""
    a, b, c = d[base + np.maximum(i - 1, 0)], d[base + i], d[base + np.minimum(i + 1, W)]
    den = a - 2.0 * b + c
    with np.errstate(divide="ignore", invalid="ignore"):
        off = np.where(np.abs(den) > 1e-9, 0.5 * (a - c) / den, 0.0)
    return np.clip(off, -0.5, 0.5)


def stripe_candidates_numpy(
    stripe: np.ndarray,
    thr: np.ndarray,
    low_ratio: float,
    cs: np.ndarray,
    edge: EdgeOperator,
    sizes: RowSizes,
    out: CandidateSlots,
) -> int:
    """The mark candidates of every row from its stripe response ``stripe`` (R, W + 1).

    Per row r: the local maxima above ``thr[r] * low_ratio`` at columns 1 .. W - 1, strongest
    first (ties: leftmost first); a maximum closer than 0.75 x the widest plausible mark to any
    stronger one of the row is dropped (whether that one was kept or not); the stripe centre
    from a parabola through the peak; the strongest rising and falling edge of the box
    derivative (``cs`` the flat cumulative sums) within ceil(max width / 2 + 1) px of the centre,
    each to sub-pixel by a parabola, taken when both are at least 0.3 x the peak and in order
    (else the expected width about the centre); a mark cut by the border or wider than the
    widest plausible one is no candidate. Row r's candidates go strongest first into ``out``, as
    many as it has columns. Returns the columns used (0: no candidate at all), -1 when the
    arrays do not fit.
    """
    edge_d_m, edge_d_p, edge_in_a, edge_dfits = edge
    operator_px, stripe_px, max_width_px = sizes
    if not _fits(stripe, thr, cs, edge, sizes, out):
        return -1
    R, W = stripe.shape[0], stripe.shape[1] - 1
    left, right, strength = out
    cap = left.shape[1]
    left[:] = np.nan
    right[:] = np.nan
    strength[:] = 0.0
    sc = stripe[:, 1:-1]
    peak = (sc > (thr * low_ratio)[:, None]) & (sc >= stripe[:, :-2]) & (sc > stripe[:, 2:])
    rows, px = np.nonzero(peak)
    if len(rows) == 0:
        return 0
    px = px + 1
    sv = stripe[rows, px]
    # non-maximum suppression: a slanted mark is wider than the box and may peak twice
    if len(rows) > 1:
        wmax = max_width_px[rows]
        order = np.lexsort((-sv, rows))
        rows, px, sv, wmax = rows[order], px[order], sv[order], wmax[order]
        same = (rows[:, None] == rows[None, :]) & (
            np.abs(px[:, None] - px[None, :]) < wmax[:, None] * 0.75
        )
        keep = ~np.tril(same, k=-1).any(axis=1)  # earlier in the order = stronger within the row
        rows, px, sv = rows[keep], px[keep], sv[keep]
    s_m, s_p = stripe[rows, px - 1], stripe[rows, px + 1]
    den = s_m - 2.0 * sv + s_p
    with np.errstate(divide="ignore", invalid="ignore"):
        dp = np.where(np.abs(den) > 1e-9, 0.5 * (s_m - s_p) / den, 0.0)
    centre0 = px + np.clip(dp, -0.5, 0.5) + stripe_px[rows] / 2.0
    # edges from the box derivative, searched on both sides of the stripe
    fits = edge_dfits
    d_p, in_a, d_m = (np.where(fits, t, 0) for t in (edge_d_p, edge_in_a, edge_d_m))
    d = np.where(fits, (cs[d_p] - 2.0 * cs[in_a] + cs[d_m]) / operator_px[:, None], 0.0)
    reach = np.ceil(max_width_px[rows] / 2.0 + 1.0).astype(np.int64)
    offs = np.arange(int(reach.max()) + 1)[None, :]
    c_int = np.rint(centre0).astype(np.int64)[:, None]
    inreach = offs <= reach[:, None]
    li = np.clip(c_int - offs, 1, W - 1)
    ri = np.clip(c_int + offs, 1, W - 1)
    dflat = d.ravel()
    base = rows * (W + 1)
    n = np.arange(len(rows))
    e1i = li[n, np.argmax(np.where(inreach, dflat[base[:, None] + li], -np.inf), axis=1)]
    e2i = ri[n, np.argmax(np.where(inreach, -dflat[base[:, None] + ri], -np.inf), axis=1)]
    e1 = e1i + _parabola(dflat, base, e1i, W)
    e2 = e2i + _parabola(dflat, base, e2i, W)
    m1, m2 = dflat[base + e1i], -dflat[base + e2i]
    half = stripe_px[rows] / 2.0
    good = (m1 >= 0.3 * sv) & (m2 >= 0.3 * sv) & (e2 > e1)
    x1 = np.where(good, e1, centre0 - half)
    x2 = np.where(good, e2, centre0 + half)
    # a mark cut by the image border has no measurable outer edge: not a candidate
    kr = operator_px[rows]
    ok = (x1 >= kr + 1) & (x2 <= W - kr - 1) & (x2 - x1 <= max_width_px[rows] + 1.0)
    if not np.any(ok):
        return 0
    rows, x1, x2, st = rows[ok], x1[ok], x2[ok], sv[ok] / thr[rows[ok]]
    # per row strongest first (stable: ties keep the left one first), the first ``cap`` kept
    order = np.lexsort((-st, rows))
    rows, x1, x2, st = rows[order], x1[order], x2[order], st[order]
    rank = np.arange(len(rows)) - np.searchsorted(rows, np.arange(R))[rows]
    keep = rank < cap
    rows, rank = rows[keep], rank[keep]
    left[rows, rank] = x1[keep]
    right[rows, rank] = x2[keep]
    strength[rows, rank] = st[keep]
    return int(rank.max()) + 1


def row_thresholds_numpy(
    cs: np.ndarray,
    samples: ThresholdSamples,
    bands: np.ndarray,
    threshold_sigma: float,
    min_contrast_rel: float,
    out: np.ndarray,
) -> bool:
    """The guided search's detection threshold per row (as `candidates.stripe_responses`).

    Per row r, at S sampled start columns: the stripe operator's left contrast (0 where it does
    not fit); 1.4826 x its median absolute deviation (order statistics S // 2), the median of
    every 4th band value, and ``out[r] = max(threshold_sigma * sigma, min_contrast_rel * level,
    3)``. False (nothing written) when the shapes or indices do not fit together.
    """
    in_a, in_b, l_a, l_b, stripe_px, flank_px, fits = samples
    R, S = in_a.shape
    W = bands.shape[1]
    if (
        S == 0
        or W == 0
        or bands.shape[0] != R
        or out.shape[0] != R
        or stripe_px.shape[0] != R
        or flank_px.shape[0] != R
        or any(t.shape != (R, S) for t in (in_b, l_a, l_b, fits))
    ):
        return False
    if any(np.any(fits & ((t < 0) | (t >= cs.shape[0]))) for t in (in_a, in_b, l_a, l_b)):
        return False
    in_a, in_b, l_a, l_b = (np.where(fits, t, 0) for t in (in_a, in_b, l_a, l_b))
    inner = (cs[in_b] - cs[in_a]) / stripe_px[:, None]
    cl = np.where(fits, inner - (cs[l_b] - cs[l_a]) / flank_px[:, None], 0.0)
    mid = S // 2
    med = np.partition(cl, mid, axis=1)[:, mid : mid + 1]
    sigma = 1.4826 * np.partition(np.abs(cl - med), mid, axis=1)[:, mid]
    lv = bands[:, ::4]
    level = np.partition(lv, lv.shape[1] // 2, axis=1)[:, lv.shape[1] // 2]
    out[:] = np.maximum(np.maximum(threshold_sigma * sigma, min_contrast_rel * level), 3.0)
    return True


@helper()
def _d_at(cs: np.ndarray, edge: EdgeOperator, r: int, c: int, k: float) -> float:
    """The box derivative of row r at column c (0 where it does not fit)."""
    d_m, d_p, in_a, dfits = edge
    if not dfits[r, c]:
        return 0.0
    return (cs[d_p[r, c]] - 2.0 * cs[in_a[r, c]] + cs[d_m[r, c]]) / k


@helper()
def _vertex(a: float, b: float, c: float) -> float:
    """Sub-pixel offset of the extremum of a parabola through (-1, a), (0, b), (1, c), in
    [-0.5, 0.5]."""
    den = a - 2.0 * b + c
    off = 0.5 * (a - c) / den if abs(den) > 1e-9 else 0.0
    return min(max(off, -0.5), 0.5)


def _signatures() -> dict[str, Any]:
    from numba import types as t

    i2, b2, f1, f2 = t.int64[:, ::1], t.boolean[:, ::1], t.float64[::1], t.float64[:, ::1]
    edge = tuple_type(i2, i2, i2, b2)
    sizes = tuple_type(t.int64[::1], t.int64[::1], f1)
    out = tuple_type(f2, f2, f2)
    samples = tuple_type(i2, i2, i2, i2, f1, f1, b2)
    return {
        "stripe_candidates": t.int64(f2, f1, t.float64, f1, edge, sizes, out),
        "row_thresholds": t.boolean(f1, samples, t.float32[:, ::1], t.float64, t.float32, f1),
    }


SIGNATURES: dict[str, Any] = {} if NO_JIT else _signatures()


@kernel(SIGNATURES.get("stripe_candidates"), reference=stripe_candidates_numpy)
def stripe_candidates(
    stripe: np.ndarray,
    thr: np.ndarray,
    low_ratio: float,
    cs: np.ndarray,
    edge: EdgeOperator,
    sizes: RowSizes,
    out: CandidateSlots,
) -> int:
    """`stripe_candidates_numpy`, compiled."""
    d_m, d_p, in_a, dfits = edge
    R = stripe.shape[0]
    W = stripe.shape[1] - 1
    left, right, strength = out
    operator_px, stripe_px, max_width_px = sizes
    cap = left.shape[1]
    n_cs = cs.shape[0]
    if (
        W < 2
        or cap < 1
        or thr.shape[0] != R
        or operator_px.shape[0] != R
        or stripe_px.shape[0] != R
    ):
        return -1
    if max_width_px.shape[0] != R:
        return -1
    for t in (d_m, d_p, in_a):
        if t.shape[0] != R or t.shape[1] != W + 1:
            return -1
    if dfits.shape[0] != R or dfits.shape[1] != W + 1:
        return -1
    for t2 in (left, right, strength):
        if t2.shape[0] != R or t2.shape[1] != cap:
            return -1
    for r in range(R):
        for c in range(W + 1):
            if dfits[r, c] and not (
                0 <= d_m[r, c] < n_cs and 0 <= d_p[r, c] < n_cs and 0 <= in_a[r, c] < n_cs
            ):
                return -1
    left[:] = np.nan
    right[:] = np.nan
    strength[:] = 0.0
    px = np.empty(W, np.int64)
    sv = np.empty(W)
    kept = np.empty(W, np.bool_)
    used = 0
    for r in range(R):
        low = thr[r] * low_ratio
        n = 0
        for x in range(1, W):
            s = stripe[r, x]
            if s > low and s >= stripe[r, x - 1] and s > stripe[r, x + 1]:
                # insertion by strength, stable: a later (further right) equal one goes after
                j = n
                while j > 0 and sv[j - 1] < s:
                    px[j] = px[j - 1]
                    sv[j] = sv[j - 1]
                    j -= 1
                px[j] = x
                sv[j] = s
                n += 1
        wgap = max_width_px[r] * 0.75
        for i in range(n):
            kept[i] = True
            for j in range(i):
                if np.float64(abs(px[i] - px[j])) < wgap:
                    kept[i] = False
                    break
        k = np.float64(operator_px[r])
        kr = operator_px[r]
        half = stripe_px[r] / 2.0
        reach = np.int64(math.ceil(max_width_px[r] / 2.0 + 1.0))
        rank = 0
        for i in range(n):
            if not kept[i]:
                continue
            p = px[i]
            v = sv[i]
            centre0 = np.float64(p) + _vertex(stripe[r, p - 1], v, stripe[r, p + 1]) + half
            c_int = np.int64(np.rint(centre0))
            e1i = min(max(c_int, 1), W - 1)
            best1 = _d_at(cs, edge, r, e1i, k)
            e2i = e1i
            best2 = -best1
            for o in range(1, reach + 1):
                li = min(max(c_int - o, 1), W - 1)
                dl = _d_at(cs, edge, r, li, k)
                if dl > best1:
                    best1 = dl
                    e1i = li
                ri = min(max(c_int + o, 1), W - 1)
                dr = -_d_at(cs, edge, r, ri, k)
                if dr > best2:
                    best2 = dr
                    e2i = ri
            e1 = np.float64(e1i) + _vertex(
                _d_at(cs, edge, r, max(e1i - 1, 0), k),
                best1,
                _d_at(cs, edge, r, min(e1i + 1, W), k),
            )
            e2 = np.float64(e2i) + _vertex(
                _d_at(cs, edge, r, max(e2i - 1, 0), k),
                -best2,
                _d_at(cs, edge, r, min(e2i + 1, W), k),
            )
            if best1 >= 0.3 * v and best2 >= 0.3 * v and e2 > e1:
                x1, x2 = e1, e2
            else:
                x1, x2 = centre0 - half, centre0 + half
            if x1 >= kr + 1 and x2 <= W - kr - 1 and x2 - x1 <= max_width_px[r] + 1.0:
                if rank < cap:
                    left[r, rank] = x1
                    right[r, rank] = x2
                    strength[r, rank] = v / thr[r]
                rank += 1
        used = max(used, min(rank, cap))
    return used


@helper()
def _select(a: np.ndarray, k: int) -> float:
    """The k-th smallest value of ``a`` (``np.partition(a, k)[k]``), by quickselect in place:
    ``a`` is reordered. ``a`` holds no NaN."""
    lo = 0
    hi = a.shape[0] - 1
    while lo < hi:
        pivot = a[(lo + hi) // 2]
        i = lo
        j = hi
        while i <= j:
            while a[i] < pivot:
                i += 1
            while a[j] > pivot:
                j -= 1
            if i <= j:
                t = a[i]
                a[i] = a[j]
                a[j] = t
                i += 1
                j -= 1
        if k <= j:
            hi = j
        elif k >= i:
            lo = i
        else:
            break
    return a[k]


@kernel(SIGNATURES.get("row_thresholds"), reference=row_thresholds_numpy)
def row_thresholds(
    cs: np.ndarray,
    samples: ThresholdSamples,
    bands: np.ndarray,
    threshold_sigma: float,
    min_contrast_rel: float,
    out: np.ndarray,
) -> bool:
    """`row_thresholds_numpy`, compiled: the medians by quickselect (the same order statistics),
    the band level in float32 as numpy forms it."""
    in_a, in_b, l_a, l_b, stripe_px, flank_px, fits = samples
    R, S = in_a.shape
    W = bands.shape[1]
    n_cs = cs.shape[0]
    if (
        S == 0
        or W == 0
        or bands.shape[0] != R
        or out.shape[0] != R
        or stripe_px.shape[0] != R
        or flank_px.shape[0] != R
        or fits.shape[0] != R
        or fits.shape[1] != S
    ):
        return False
    for t in (in_b, l_a, l_b):
        if t.shape[0] != R or t.shape[1] != S:
            return False
    for r in range(R):
        for j in range(S):
            if fits[r, j] and not (
                0 <= in_a[r, j] < n_cs
                and 0 <= in_b[r, j] < n_cs
                and 0 <= l_a[r, j] < n_cs
                and 0 <= l_b[r, j] < n_cs
            ):
                return False
    mid = S // 2
    n_lv = (W + 3) // 4
    cl = np.empty(S)
    dev = np.empty(S)
    lv = np.empty(n_lv, dtype=np.float32)
    for r in range(R):
        for j in range(S):
            if fits[r, j]:
                inner = (cs[in_b[r, j]] - cs[in_a[r, j]]) / stripe_px[r]
                cl[j] = inner - (cs[l_b[r, j]] - cs[l_a[r, j]]) / flank_px[r]
            else:
                cl[j] = 0.0
        dev[:] = cl
        med = _select(dev, mid)
        for j in range(S):
            dev[j] = abs(cl[j] - med)
        sigma = 1.4826 * _select(dev, mid)
        for j in range(n_lv):
            lv[j] = bands[r, 4 * j]
        level = _select(lv, n_lv // 2)
        contrast = np.float64(min_contrast_rel * level)  # float32 x float32, as numpy's weak scalar
        v = threshold_sigma * sigma
        if contrast > v:
            v = contrast
        out[r] = v if v > 3.0 else 3.0
    return True


__all__ = [
    "CandidateSlots",
    "EdgeOperator",
    "RowSizes",
    "ThresholdSamples",
    "row_thresholds",
    "row_thresholds_numpy",
    "stripe_candidates",
    "stripe_candidates_numpy",
]
