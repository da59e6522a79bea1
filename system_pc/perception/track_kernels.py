"""The guided search's window pass and its bookkeeping, compiled (`track`).

The guided search visits every (mark, row) window of a frame, a few dozen pixels each: as numpy
array expressions that is ~150 small array calls a frame, as one compiled pass a few tens of µs.
The rows' cumulative sums (`row_cumsum`), the windows' peaks and edges (`window_search`), the
picks' fit points (`pick_points`) and the observation's arrays (`track_outputs`) each pay as
kernels (`docs/decisions.md`; the rows' detection thresholds are
`candidates_kernels.row_thresholds`, the picks' checks `statistics_kernels.resolve_picks`).
Each ``*_numpy`` function is the readable form of its kernel with the same arguments and
results, run instead under ``RLSTEER_NO_JIT=1`` and the tests' reference; the kernels do the
same arithmetic in the same order: equal bit for bit.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from common.jit import NO_JIT, helper, kernel
from system_pc.perception.kernel_args import tuple_type
from system_pc.perception.observation import confidence as confidence_numpy

MODE_GATE = 0
"""Window scores: the stripe response alone (fixed gate, cells not learned yet)."""
MODE_TEMPORAL = 1
"""Window scores: stripe response x P(change from the previous frame's prediction)."""
MODE_PRIOR = 2
"""Window scores: stripe response in threshold units + log prior of the column (seeded search)."""


RowOperators = tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]
"""``(stripe, flank, gap, op, reach)``: per scan row (R,) [px]: the stripe operator's inner box,
flanks and gap, the edge operator's half size, and how far from a stripe's centre its edges are
looked for."""

Windows = tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]
"""``(prev, use, lo, hi)``: the (mark, row) windows (M, R): the previous frame's predicted column,
whether the window is searched, and its bounds around that column [px]."""

WindowScores = tuple[int, np.ndarray, int, int, float]
"""``(mode, table, cells, t_range, t_scale)``: how a peak is scored: ``mode`` (`MODE_GATE`,
`MODE_TEMPORAL` with the flat (M*R*(2T+1)) probability ``table``, `MODE_PRIOR` with the flat
(M*R*B) log prior ratio), ``cells`` per (mark, row) of the table (2T+1 or B), the temporal range
T and its scale (px per cell)."""

Picks = tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]
"""``(valid, centre, x1, x2, peak, strength)``: out of `window_search`, per window (M, R): a peak
with both edges inside the row, the mark's centre and edges [px] (NaN without a peak), the stripe
response at the peak, and where valid that response in threshold units (else 0)."""

RowGround = tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]
"""``(gc, g0x, g1x, g0y, g1y, sigma_m)``: per scan row (R,): ground(u) = ((g0x + u g1x), (g0y + u
g1y)) / (1 + gc u) [m], and the lateral uncertainty of a detection there [m]."""

PickPoints = tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]
"""``(mark, row, x, y, sigma_m, offset)``: out of `pick_points` (room for every (mark, row)): each
pick's mark and row, its ground position, lateral uncertainty and mark offset [m]."""

Observed = tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]
"""``(columns, left, right, strength)``: out of `track_outputs` (M, R): the inliers' columns, edges
[px] and strengths (NaN / 0 elsewhere)."""

# -------------------------------------------------------------------------------------------
# The numpy forms


def row_cumsum_numpy(bands: np.ndarray, out: np.ndarray) -> None:
    """``out[r, 0] = 0``, ``out[r, x + 1] = sum(bands[r, :x + 1])``, summed in float64."""
    out[:, 0] = 0.0
    np.cumsum(bands, axis=1, out=out[:, 1:])


def _vertex(v: np.ndarray, j: np.ndarray) -> np.ndarray:
    """Sub-pixel offset of the maximum v[i, j[i]] (v (N, L)) from a parabola through its
    neighbours (a neighbour past the end repeats it, one at -inf counts as 0), in [-0.5, 0.5]."""
    i = np.arange(v.shape[0])
    b = v[i, j]
    a = v[i, np.maximum(j - 1, 0)]
    c = v[i, np.minimum(j + 1, v.shape[1] - 1)]
    fb = b > -np.inf
    a = np.where((a > -np.inf) & fb, a, 0.0)
    c = np.where((c > -np.inf) & fb, c, 0.0)
    b = np.where(fb, b, 0.0)
    den = a - 2.0 * b + c
    okd = np.abs(den) > 1e-9
    off = np.where(okd, 0.5 * (a - c) / np.where(okd, den, 1.0), 0.0)
    return np.minimum(np.maximum(off, -0.5), 0.5)


def window_search_numpy(
    cs: np.ndarray,
    windows: Windows,
    ops: RowOperators,
    thr: np.ndarray,
    low: np.ndarray,
    scores: WindowScores,
    out: Picks,
) -> tuple[int, int]:
    """The guided search's windows, all (mark, row) at once: the best stripe peak in each.

    ``cs`` (R, W+1): the rows' cumulative sums (`row_cumsum`); ``thr`` the rows' detection
    threshold, ``low`` the weakest accepted peak (R,). Every window is laid out over the same
    number of positions n (the widest window): box starts x_lo + a, a in [0, n), x_lo one below
    the window; positions outside the window or where the operator does not fit the row score
    -1e9. A peak is an interior position >= its left and > its right neighbour, at least
    ``low``. The best-scoring peak gets a sub-pixel position (parabola through its neighbours)
    and both edges from the box derivative's strongest response within ``reach`` on each side
    (sub-pixel too); where the edges are not clear the stripe's nominal width is used. Returns
    (n, number of windows with a peak before the edge check); n <= 2: nothing searched, and
    nothing written.
    """
    mode, table, cells, t_range, t_scale = scores
    out_valid, out_centre, out_x1, out_x2, out_peak, out_strength = out
    prev, use, lo, hi = windows
    stripe, flank, gap, op, reach = ops
    M, R = prev.shape
    W = cs.shape[1] - 1
    hw = stripe / 2.0
    pz = np.where(use, prev, 0.0)
    x_lo = np.floor(pz + lo - hw).astype(np.int64) - 1
    x_hi = np.ceil(pz + hi - hw).astype(np.int64) + 1
    n = int(np.where(use, x_hi - x_lo + 1, 0).max())
    if n <= 2:
        return n, 0
    # the box starts of every window, where the stripe operator fits the row (an interval a row)
    ar = np.arange(n)
    xs = x_lo[:, :, None] + ar  # (M, R, n)
    a_hi = np.where(use, np.minimum(x_hi, W - stripe - gap - flank) - x_lo, -1)
    inside = (ar >= (gap + flank - x_lo)[:, :, None]) & (ar <= a_hi[:, :, None])
    rr = np.arange(R)[None, :, None]
    sw, fl, gp = stripe[None, :, None], flank[None, :, None], gap[None, :, None]

    def box(a: np.ndarray, b: np.ndarray, size: np.ndarray) -> np.ndarray:
        return (cs[rr, np.clip(b, 0, W)] - cs[rr, np.clip(a, 0, W)]) / size.astype(np.float64)

    inner = box(xs, xs + sw, sw)
    c_left = inner - box(xs - gp - fl, xs - gp, fl)
    c_right = inner - box(xs + sw + gp, xs + sw + gp + fl, fl)
    S = np.where(inside, np.minimum(c_left, c_right), -1e9)
    cell = (np.arange(M * R) * cells).reshape(M, R, 1)
    if mode == MODE_TEMPORAL:
        change = xs + hw[None, :, None] - pz[:, :, None]
        if t_scale != 1.0:
            change = change / t_scale
        dj = np.minimum(np.maximum(np.rint(change).astype(np.int64) + t_range, 0), 2 * t_range)
        score_s = S * table[cell + dj]
    elif mode == MODE_PRIOR:
        b = ((xs + hw[None, :, None]) * (cells / W)).astype(np.int64)
        b = np.minimum(np.maximum(b, 0), cells - 1)
        score_s = np.maximum(S / thr[None, :, None] + table[cell + b], 0.0) + 1e-6
    else:
        score_s = S
    mid = S[:, :, 1:-1]
    peak = np.zeros(S.shape, dtype=bool)
    peak[:, :, 1:-1] = (mid >= S[:, :, :-2]) & (mid > S[:, :, 2:]) & (low[None, :, None] <= mid)
    score = np.where(peak, score_s, -1.0)
    j = np.argmax(score, axis=2)
    valid = np.take_along_axis(score, j[:, :, None], axis=2)[:, :, 0] > 0

    def at(jj: np.ndarray) -> np.ndarray:
        return np.take_along_axis(S, jj[:, :, None], axis=2)[:, :, 0]

    sm, sv, sp = at(np.maximum(j - 1, 0)), at(j), at(np.minimum(j + 1, n - 1))
    den = sm - 2.0 * sv + sp
    okd = np.abs(den) > 1e-9
    dp = np.where(okd, 0.5 * (sm - sp) / np.where(okd, den, 1.0), 0.0)
    centre0 = (x_lo + j) + np.minimum(np.maximum(dp, -0.5), 0.5) + hw
    # edges: the box derivative's strongest response on each side of the stripe, side 0 rising
    # (to the left), side 1 falling (to the right); -inf past the row's reach
    L = int(reach.max()) + 1
    k = op[None, :, None]
    c_int = np.rint(np.where(valid, centre0, 0.0)).astype(np.int64)[:, :, None]
    inreach = np.arange(L)[None, None, :] <= reach[None, :, None]
    edges = []
    for sign, step in ((1.0, -1), (-1.0, 1)):
        pos = np.minimum(np.maximum(c_int + step * np.arange(L)[None, None, :], k), W - k)
        der = np.where(
            inreach, (cs[rr, pos + k] - 2.0 * cs[rr, pos] + cs[rr, pos - k]) / k * sign, -np.inf
        )
        flat = der.reshape(-1, L)
        best = np.argmax(flat, axis=1)
        i = np.arange(len(best))
        strongest = flat[i, best].reshape(M, R)
        edges.append(
            ((pos.reshape(-1, L)[i, best] - sign * _vertex(flat, best)).reshape(M, R), strongest)
        )
    (e1, m1), (e2, m2) = edges
    good = (m1 >= 0.3 * sv) & (m2 >= 0.3 * sv) & (e2 > e1)
    x1 = np.where(good, e1, centre0 - hw)
    x2 = np.where(good, e2, centre0 + hw)
    out_peak[:] = sv
    out_valid[:] = valid & (x1 >= op + 1) & (x2 <= W - op - 1)
    out_strength[:] = np.where(out_valid, sv / thr, 0.0)
    out_x1[:] = np.where(valid, x1, np.nan)
    out_x2[:] = np.where(valid, x2, np.nan)
    out_centre[:] = np.where(valid, (x1 + x2) / 2.0, np.nan)
    return n, int(np.count_nonzero(valid))


def pick_points_numpy(
    valid: np.ndarray, centre: np.ndarray, ground: RowGround, offsets: np.ndarray, out: PickPoints
) -> int:
    """The guided search's picks (M, R) as fit points, in ``np.nonzero(valid)`` order; returns
    how many (-1 when an array is too short for ``valid``'s shape).

    A pick at column u on scan row r lies on the ground at the row's homography
    (`RowGround`); it carries the row's lateral uncertainty and its mark's offset.
    """
    gc, g0x, g1x, g0y, g1y, sigma_m = ground
    out_mark, out_row, out_x, out_y, out_sigma_m, out_offset = out
    M, R = valid.shape
    if (
        centre.shape != (M, R)
        or offsets.shape[0] < M
        or min(a.shape[0] for a in ground) < R
        or min(a.shape[0] for a in out) < M * R
    ):
        return -1
    m, r = np.nonzero(valid)
    n = len(m)
    u = centre[m, r]
    den = 1.0 + gc[r] * u
    out_mark[:n] = m
    out_row[:n] = r
    out_x[:n] = (g0x[r] + u * g1x[r]) / den
    out_y[:n] = (g0y[r] + u * g1y[r]) / den
    out_sigma_m[:n] = sigma_m[r]
    out_offset[:n] = offsets[m]
    return n


def track_outputs_numpy(
    inl: np.ndarray,
    pred: np.ndarray,
    picks: Picks,
    solid: np.ndarray,
    width_px: float,
    out: Observed,
) -> tuple[float, int]:
    """The guided search's result from its inliers (M, R): (confidence, valid picks).

    The confidence as `observation.confidence`; the inliers' centres, edges and strengths into
    ``out`` (NaN / 0 elsewhere). (-1.0, -1) (nothing written) when the shapes do not fit.
    """
    valid, centre, x1, x2, _, strength = picks
    out_columns, out_left, out_right, out_strength = out
    shape = inl.shape
    if any(a.shape != shape for a in (pred, valid, centre, x1, x2, strength, *out)):
        return -1.0, -1
    if solid.shape[0] != shape[0]:
        return -1.0, -1
    conf = confidence_numpy(inl, pred, valid, solid, width_px)
    out_columns[:] = np.where(inl, centre, np.nan)
    out_left[:] = np.where(inl, x1, np.nan)
    out_right[:] = np.where(inl, x2, np.nan)
    out_strength[:] = np.where(inl, strength, 0.0)
    return conf, int(np.count_nonzero(valid))


# -------------------------------------------------------------------------------------------
# The kernels


def _signatures() -> dict[str, Any]:
    from numba import types as t

    f1, f2 = t.float64[::1], t.float64[:, ::1]
    i1, b1, b2 = t.int64[::1], t.boolean[::1], t.boolean[:, ::1]
    ops = tuple_type(i1, i1, i1, i1, i1)
    windows = tuple_type(f2, b2, f2, f2)
    scores = tuple_type(t.int64, f1, t.int64, t.int64, t.float64)
    picks = tuple_type(b2, f2, f2, f2, f2, f2)
    ground = tuple_type(f1, f1, f1, f1, f1, f1)
    points = tuple_type(i1, i1, f1, f1, f1, f1)
    observed = tuple_type(f2, f2, f2, f2)
    return {
        "row_cumsum": t.void(t.float32[:, ::1], f2),
        "window_search": t.UniTuple(t.int64, 2)(f2, windows, ops, f1, f1, scores, picks),
        "pick_points": t.int64(b2, f2, ground, f1, points),
        "track_outputs": t.Tuple((t.float64, t.int64))(b2, f2, picks, b1, t.float64, observed),
    }


SIGNATURES: dict[str, Any] = {} if NO_JIT else _signatures()


@kernel(SIGNATURES.get("row_cumsum"), reference=row_cumsum_numpy)
def row_cumsum(bands: np.ndarray, out: np.ndarray) -> None:
    """`row_cumsum_numpy`, compiled."""
    R, W = bands.shape
    for r in range(R):
        acc = 0.0
        out[r, 0] = 0.0
        for x in range(W):
            acc += np.float64(bands[r, x])
            out[r, x + 1] = acc


@helper()
def _stripe(cs: np.ndarray, r: int, x: int, sw: int, fl: int, gp: int) -> float:
    """Stripe response at box start x: min(inner - left flank, inner - right flank) (fits the
    row)."""
    inner = (cs[r, x + sw] - cs[r, x]) / np.float64(sw)
    c_left = inner - (cs[r, x - gp] - cs[r, x - gp - fl]) / np.float64(fl)
    c_right = inner - (cs[r, x + sw + gp + fl] - cs[r, x + sw + gp]) / np.float64(fl)
    return min(c_left, c_right)


@helper()
def _edge(cs: np.ndarray, r: int, c: int, k: int, W: int, sign: float) -> tuple[int, float]:
    """The box derivative of row r at column c clamped to [k, W - k]: (column, response x sign)."""
    pos = min(max(c, k), W - k)
    return pos, (cs[r, pos + k] - 2.0 * cs[r, pos] + cs[r, pos - k]) / k * sign


@kernel(SIGNATURES.get("window_search"), reference=window_search_numpy)
def window_search(
    cs: np.ndarray,
    windows: Windows,
    ops: RowOperators,
    thr: np.ndarray,
    low: np.ndarray,
    scores: WindowScores,
    out: Picks,
) -> tuple[int, int]:
    """`window_search_numpy`, compiled: window by window, the stripe response read from the
    row's cumulative sums only where the window is."""
    out_valid, out_centre, out_x1, out_x2, out_peak, out_strength = out
    prev, use, lo, hi = windows
    stripe, flank, gap, op, reach = ops
    mode, table, table_cells, t_range, t_scale = scores
    M, R = prev.shape
    W = cs.shape[1] - 1
    x_lo = np.zeros((M, R), dtype=np.int64)
    a_lo = np.zeros((M, R), dtype=np.int64)
    a_hi = np.full((M, R), -1, dtype=np.int64)
    n = 0
    for m in range(M):
        for r in range(R):
            hw = stripe[r] / 2.0
            pz = prev[m, r] if use[m, r] else 0.0
            xl = np.int64(np.floor(pz + lo[m, r] - hw)) - 1
            xh = np.int64(np.ceil(pz + hi[m, r] - hw)) + 1
            x_lo[m, r] = xl
            a_lo[m, r] = gap[r] + flank[r] - xl
            if use[m, r]:
                a_hi[m, r] = min(xh, W - stripe[r] - gap[r] - flank[r]) - xl
                n = max(n, int(xh - xl + 1))
    if n <= 2:
        return n, 0
    n_peaks = 0
    reach_max = 0
    for r in range(R):
        reach_max = max(reach_max, reach[r])
    S = np.empty(n)
    for m in range(M):
        for r in range(R):
            sw, fl, gp = stripe[r], flank[r], gap[r]
            hw = sw / 2.0
            xl = x_lo[m, r]
            al, ah = a_lo[m, r], a_hi[m, r]
            for a in range(n):
                S[a] = _stripe(cs, r, xl + a, sw, fl, gp) if al <= a <= ah else -1e9
            pz = prev[m, r] if use[m, r] else 0.0
            cell = (m * R + r) * table_cells
            best, j = -1.0, 0
            for a in range(1, n - 1):
                s = S[a]
                if not (s >= S[a - 1] and s > S[a + 1] and low[r] <= s):
                    continue
                if mode == MODE_TEMPORAL:
                    change = np.float64(xl + a) + hw - pz
                    if t_scale != 1.0:
                        change = change / t_scale
                    dj = min(max(np.int64(np.rint(change)) + t_range, 0), 2 * t_range)
                    score = s * table[cell + dj]
                elif mode == MODE_PRIOR:
                    b = min(
                        max(np.int64((np.float64(xl + a) + hw) * (table_cells / W)), 0),
                        table_cells - 1,
                    )
                    score = max(s / thr[r] + table[cell + b], 0.0) + 1e-6
                else:
                    score = s
                if score > best:
                    best, j = score, a
            valid = best > 0
            sm, sv, sp = S[max(j - 1, 0)], S[j], S[min(j + 1, n - 1)]
            out_peak[m, r] = sv
            if not valid:
                out_valid[m, r] = False
                out_strength[m, r] = 0.0
                out_centre[m, r] = out_x1[m, r] = out_x2[m, r] = np.nan
                continue
            n_peaks += 1
            den = sm - 2.0 * sv + sp
            dp = 0.5 * (sm - sp) / den if abs(den) > 1e-9 else 0.0
            centre0 = np.float64(xl + j) + min(max(dp, -0.5), 0.5) + hw
            # edges: the box derivative's strongest response on each side of the stripe,
            # side 0 rising (to the left), side 1 falling (to the right)
            k = op[r]
            c_int = int(np.rint(centre0))
            e1 = e2 = m1 = m2 = 0.0
            for side in range(2):
                sign = 1.0 if side == 0 else -1.0
                step = -1 if side == 0 else 1
                best_d, best_l = -np.inf, 0
                for ll in range(reach[r] + 1):
                    d = _edge(cs, r, c_int + step * ll, k, W, sign)[1]
                    if d > best_d:
                        best_d, best_l = d, ll
                # sub-pixel vertex through the neighbours of the maximum; a neighbour past the
                # end of the reach counts as 0, one past the widest reach repeats the maximum
                b_ = best_d
                a_ = _edge(cs, r, c_int + step * max(best_l - 1, 0), k, W, sign)[1]
                nb = min(best_l + 1, reach_max)
                c_ = _edge(cs, r, c_int + step * nb, k, W, sign)[1] if nb <= reach[r] else 0.0
                den2 = a_ - 2.0 * b_ + c_
                off = 0.5 * (a_ - c_) / den2 if abs(den2) > 1e-9 else 0.0
                off = min(max(off, -0.5), 0.5)
                pos_best = _edge(cs, r, c_int + step * best_l, k, W, sign)[0]
                e = np.float64(pos_best) - sign * off
                if side == 0:
                    e1, m1 = e, best_d
                else:
                    e2, m2 = e, best_d
            good = m1 >= 0.3 * sv and m2 >= 0.3 * sv and e2 > e1
            x1 = e1 if good else centre0 - hw
            x2 = e2 if good else centre0 + hw
            out_x1[m, r] = x1
            out_x2[m, r] = x2
            out_valid[m, r] = x1 >= k + 1 and x2 <= W - k - 1
            out_strength[m, r] = sv / thr[r] if out_valid[m, r] else 0.0
            out_centre[m, r] = (x1 + x2) / 2.0
    return n, n_peaks


@kernel(SIGNATURES.get("pick_points"), reference=pick_points_numpy)
def pick_points(
    valid: np.ndarray, centre: np.ndarray, ground: RowGround, offsets: np.ndarray, out: PickPoints
) -> int:
    """`pick_points_numpy`, compiled (the same arithmetic, so the same bits)."""
    gc, g0x, g1x, g0y, g1y, sigma_m = ground
    mi, ri, x, y, sig, offs = out
    M, R = valid.shape
    if (
        centre.shape[0] != M
        or centre.shape[1] != R
        or offsets.shape[0] < M
        or min(
            gc.shape[0], g0x.shape[0], g1x.shape[0], g0y.shape[0], g1y.shape[0], sigma_m.shape[0]
        )
        < R
        or min(mi.shape[0], ri.shape[0], x.shape[0], y.shape[0], sig.shape[0], offs.shape[0])
        < M * R
    ):
        return -1
    n = 0
    for m in range(M):
        for r in range(R):
            if valid[m, r]:
                u = centre[m, r]
                den = 1.0 + gc[r] * u
                mi[n] = m
                ri[n] = r
                x[n] = (g0x[r] + u * g1x[r]) / den
                y[n] = (g0y[r] + u * g1y[r]) / den
                sig[n] = sigma_m[r]
                offs[n] = offsets[m]
                n += 1
    return n


@kernel(SIGNATURES.get("track_outputs"), reference=track_outputs_numpy)
def track_outputs(
    inl: np.ndarray,
    pred: np.ndarray,
    picks: Picks,
    solid: np.ndarray,
    width_px: float,
    out: Observed,
) -> tuple[float, int]:
    """`track_outputs_numpy`, compiled: the confidence counted and the arrays filled in one pass."""
    valid, centre, x1, x2, _, strength = picks
    out_columns, out_left, out_right, out_strength = out
    M, R = inl.shape
    for a in (
        pred,
        centre,
        x1,
        x2,
        strength,
        out_columns,
        out_left,
        out_right,
        out_strength,
    ):
        if a.shape[0] != M or a.shape[1] != R:
            return -1.0, -1
    if valid.shape[0] != M or valid.shape[1] != R or solid.shape[0] != M:
        return -1.0, -1
    lo = 2.0
    hi = width_px - 2.0
    n_view = 0
    n_seen = 0
    n_valid = 0
    n_inl = 0
    for m in range(M):
        for r in range(R):
            p = pred[m, r]
            if solid[m] and np.isfinite(p) and p >= lo and p <= hi:
                n_view += 1
                if inl[m, r]:
                    n_seen += 1
            if valid[m, r]:
                n_valid += 1
            if inl[m, r]:
                n_inl += 1
                out_columns[m, r] = centre[m, r]
                out_left[m, r] = x1[m, r]
                out_right[m, r] = x2[m, r]
                out_strength[m, r] = strength[m, r]
            else:
                out_columns[m, r] = np.nan
                out_left[m, r] = np.nan
                out_right[m, r] = np.nan
                out_strength[m, r] = 0.0
    seen = float(n_seen) / n_view if n_view else 0.0
    share = float(n_inl) / max(n_valid, 1)
    return seen * share, n_valid


__all__ = [
    "MODE_GATE",
    "MODE_PRIOR",
    "MODE_TEMPORAL",
    "Observed",
    "PickPoints",
    "Picks",
    "RowGround",
    "RowOperators",
    "WindowScores",
    "Windows",
    "pick_points",
    "pick_points_numpy",
    "row_cumsum",
    "row_cumsum_numpy",
    "track_outputs",
    "track_outputs_numpy",
    "window_search",
    "window_search_numpy",
]
