"""Compiled inner loops of perception's per-frame hot path (numba, ahead of the first frame).

The guided mark search (`system_pc.perception.marks.MarkDetector._track`) visits every (mark, row) window
of a frame, a few dozen pixels each. As numpy array expressions it took ~150 small array calls
a frame (~0.5 ms at 320x240); `window_search` does the same arithmetic, in the same order, in
one call of a few tens of µs (its results were bit-identical on recorded drives). The road fit,
the row predictor, the Hough votes and the curvature basis follow; their floating-point
results differ from the numpy forms by rounding only (tests compare them with independent numpy
forms where one exists). `resolve_picks` also mends the numpy form's clash gate (see there).
The guided search's remaining per-frame array expressions (its window mask, the picks'
strengths, the rows' detection thresholds, the confidence (the full search's too) and the
observation's arrays) are kernels too, exactly equal to the numpy forms they replaced (`tests/system_pc/
test_track_kernels.py`). So are the full search's passes: the second half of its candidate
pass (`stripe_candidates`: peaks, suppression, centres, edges, layout), its scoring
(`score_cells`), its refinement's labelling (`label_points`) and its Hough smoothing
(`smooth_offsets`), exactly equal to the numpy forms (`tests/system_pc/
test_candidate_kernels.py`; the effective curvature is summed in numpy's order, `_knot_sum`).

Compiled for their one signature when this module is imported (so never in the middle of a run,
and an array of another type or layout is a TypeError, not a silent second compilation) and
cached next to this file (``cache=True``: compiling takes about 17 s on the 2-core development
machine, a later import loads the machine code in ~1 s; where the folder is not writable numba
compiles in memory at each start). ``nogil=True``: while a frame is searched the process's
link threads (zenoh, CAN) keep running.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

MODE_GATE = 0
"""Window scores: the stripe response alone (fixed gate, cells not learned yet)."""
MODE_TEMPORAL = 1
"""Window scores: stripe response x P(change from the previous frame's prediction)."""
MODE_PRIOR = 2
"""Window scores: stripe response in threshold units + log prior of the column (seeded search)."""


@njit("void(float32[:, ::1], float64[:, ::1])", cache=True, nogil=True)
def row_cumsum(bands: np.ndarray, out: np.ndarray) -> None:  # pragma: no cover - compiled
    """out[r, 0] = 0, out[r, x + 1] = sum(bands[r, :x + 1]) in float64 (as np.cumsum into float64)."""
    R, W = bands.shape
    for r in range(R):
        acc = 0.0
        out[r, 0] = 0.0
        for x in range(W):
            acc += np.float64(bands[r, x])
            out[r, x + 1] = acc


@njit(cache=True, nogil=True, inline="always")
def _stripe(cs: np.ndarray, r: int, x: int, sw: int, fl: int, gp: int) -> float:  # pragma: no cover
    """Stripe response at box start x: min(inner - left flank, inner - right flank) (fits the row)."""
    inner = (cs[r, x + sw] - cs[r, x]) / np.float64(sw)
    c_left = inner - (cs[r, x - gp] - cs[r, x - gp - fl]) / np.float64(fl)
    c_right = inner - (cs[r, x + sw + gp + fl] - cs[r, x + sw + gp]) / np.float64(fl)
    return min(c_left, c_right)


@njit(cache=True, nogil=True, inline="always")
def _edge(cs: np.ndarray, r: int, c: int, k: int, W: int, sign: float) -> tuple[int, float]:  # pragma: no cover
    """The box derivative of row r at column c clamped to [k, W - k]: (column, response x sign)."""
    pos = min(max(c, k), W - k)
    return pos, (cs[r, pos + k] - 2.0 * cs[r, pos] + cs[r, pos - k]) / k * sign


_WINDOW_SEARCH = (
    "UniTuple(int64, 2)(float64[:, ::1], float64[:, ::1], boolean[:, ::1], float64[:, ::1], float64[:, ::1],"
    " int64[::1], int64[::1], int64[::1], int64[::1], int64[::1], float64[::1], float64[::1],"
    " int64, float64[::1], int64, int64, float64,"
    " boolean[:, ::1], float64[:, ::1], float64[:, ::1], float64[:, ::1], float64[:, ::1])"
)


@njit(_WINDOW_SEARCH, cache=True, nogil=True)
def window_search(  # pragma: no cover - compiled
    cs: np.ndarray,
    prev: np.ndarray,
    use: np.ndarray,
    lo: np.ndarray,
    hi: np.ndarray,
    stripe: np.ndarray,
    flank: np.ndarray,
    gap: np.ndarray,
    op: np.ndarray,
    reach: np.ndarray,
    thr: np.ndarray,
    low: np.ndarray,
    mode: int,
    table: np.ndarray,
    table_cells: int,
    t_range: int,
    t_scale: float,
    out_valid: np.ndarray,
    out_centre: np.ndarray,
    out_x1: np.ndarray,
    out_x2: np.ndarray,
    out_peak: np.ndarray,
) -> tuple[int, int]:
    """The guided search's windows, all (mark, row) at once: the best stripe peak in each.

    ``cs`` (R, W+1): the rows' cumulative sums (`row_cumsum`). Per (mark, row) window (M, R):
    ``prev`` the previous frame's predicted column, ``use`` whether it is searched, ``lo``/``hi``
    the window around ``prev`` [px]. Per row (R,): the stripe operator's ``stripe``/``flank``/
    ``gap`` sizes, the edge operator's half size ``op``, the edge search ``reach`` [px], the
    detection threshold ``thr`` and the weakest accepted peak ``low``. ``mode``/``table``: how a
    peak is scored (`MODE_GATE`, `MODE_TEMPORAL` with the flat (M*R*(2T+1)) probability table,
    `MODE_PRIOR` with the flat (M*R*B) log prior ratio; ``table_cells`` = 2T+1 or B).

    Every window is laid out over the same number of positions n (the widest window): box
    starts x_lo + a, a in [0, n), x_lo one below the window; positions outside the window or
    where the operator does not fit the row score -1e9. A peak is an interior position >= its
    left and > its right neighbour, at least ``low``. The best-scoring peak gets a sub-pixel
    position (parabola through its neighbours) and both edges from the box derivative's
    strongest response within ``reach`` on each side (sub-pixel too); where the edges are not
    clear the stripe's nominal width is used.

    Out (M, R): ``out_valid`` (a peak, both edges inside the row), ``out_centre``, ``out_x1``,
    ``out_x2`` [px], ``out_peak`` (the stripe response at the peak). Returns (n, number of
    windows with a peak before the edge check); n <= 2 means no window to search.
    """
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
                    b = min(max(np.int64((np.float64(xl + a) + hw) * (table_cells / W)), 0), table_cells - 1)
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
            out_centre[m, r] = (x1 + x2) / 2.0
    return n, n_peaks


_FIT_SINGLE = (
    "void(float64[::1], float64[::1], float64[::1], float64[::1], boolean[::1], float64[:, ::1], float64[::1],"
    " float64[::1], float64[:, ::1], float64[::1], int64, float64, float64, float64[::1], float64[::1])"
)


@njit(_FIT_SINGLE, cache=True, nogil=True)
def fit_single(  # pragma: no cover - compiled
    x: np.ndarray,
    y: np.ndarray,
    offset: np.ndarray,
    sigma_m: np.ndarray,
    active: np.ndarray,
    basis: np.ndarray,
    init: np.ndarray,
    mu: np.ndarray,
    lam: np.ndarray,
    lim: np.ndarray,
    iterations: int,
    huber: float,
    tukey: float,
    p_out: np.ndarray,
    f_out: np.ndarray,
) -> None:
    """The robust Gauss-Newton road fit of `system_pc.perception.lane_model.fit_lane`, one hypothesis.

    Points (n,): ground position ``x``/``y`` [m], the ``offset`` of the mark each belongs to,
    its lateral uncertainty ``sigma_m``, whether it takes part (``active``; the others only get
    their residual), the curvature basis at its distance ``basis`` (n, K).
    Parameters (P = K + 2): start ``init``, Gaussian prior (``mu``, precision ``lam`` (P, P)),
    box limits ``lim``. Huber weights for the first half of the ``iterations``, Tukey's
    biweight after; the normal equations (with the prior and a 1e-6 damping) are solved by
    Cholesky. Out: ``p_out`` the parameters, ``f_out`` (n,) the residuals at them [m].
    """
    n = x.shape[0]
    P = init.shape[0]
    K = P - 2
    p = init.copy()
    A = np.empty((P, P))
    b = np.empty(P)
    J = np.empty(P)
    L = np.empty((P, P))
    z_ = np.empty(P)
    for it in range(iterations + 1):
        d, psi = p[0], p[1]
        sp, cp = np.sin(psi), np.cos(psi)
        last = it == iterations
        if not last:
            for a in range(P):
                acc = 0.0
                for c in range(P):
                    A[a, c] = lam[a, c]
                    acc += lam[a, c] * (p[c] - mu[c])
                A[a, a] += 1e-6
                b[a] = acc
        for i in range(n):
            k = 0.0
            for j in range(K):
                k += basis[i, j] * p[2 + j]
            xi, yi, oi = x[i], y[i], offset[i]
            lat = xi * sp + yi * cp
            q = (xi * xi + yi * yi - oi * oi) / 2.0
            jk = q + d * lat + d * d / 2.0  # df / d kappa_eff
            fi = k * jk - lat - d + oi
            f_out[i] = fi
            if last or not active[i]:
                continue
            inv_s = 1.0 / sigma_m[i]
            zz = abs(fi) * inv_s
            if 2 * it < iterations:
                rw = min(1.0, huber / max(zz, 1e-12))
            else:
                t = max(1.0 - (zz / tukey) ** 2, 0.0)
                rw = t * t
            w = inv_s * inv_s * rw
            J[0] = k * (lat + d) - 1.0
            J[1] = (k * d - 1.0) * (xi * cp - yi * sp)
            for j in range(K):
                J[2 + j] = jk * basis[i, j]
            for a in range(P):
                wa = w * J[a]
                b[a] += wa * fi
                for c in range(a, P):
                    A[a, c] += wa * J[c]
        if last:
            break
        # Cholesky of the symmetric positive definite normal matrix (upper triangle filled)
        ok = True
        for a in range(P):
            for c in range(a + 1):
                s = A[c, a]
                for m in range(c):
                    s -= L[a, m] * L[c, m]
                if a == c:
                    if s <= 0.0:
                        ok = False
                        break
                    L[a, a] = np.sqrt(s)
                else:
                    L[a, c] = s / L[c, c]
            if not ok:
                break
        if not ok:
            p[:] = np.nan
            continue
        for a in range(P):
            s = b[a]
            for m in range(a):
                s -= L[a, m] * z_[m]
            z_[a] = s / L[a, a]
        for a in range(P - 1, -1, -1):
            s = z_[a]
            for m in range(a + 1, P):
                s -= L[m, a] * z_[m]
            z_[a] = s / L[a, a]
        for a in range(P):
            p[a] = min(max(p[a] - z_[a], -lim[a]), lim[a])
    p_out[:] = p


@njit(
    "void(float64[::1], float64[::1], float64[::1], float64[::1], float64[::1], float64[::1], float64[::1],"
    " float64[::1], float64[::1], float64[:, ::1], float64[:, ::1])",
    cache=True,
    nogil=True,
)
def predict_rows(  # pragma: no cover - compiled
    params: np.ndarray,
    offsets: np.ndarray,
    gx0: np.ndarray,
    gy0: np.ndarray,
    gx1: np.ndarray,
    gy1: np.ndarray,
    g11: np.ndarray,
    g01: np.ndarray,
    g00: np.ndarray,
    row_basis: np.ndarray,
    out: np.ndarray,
) -> None:
    """`system_pc.perception.lane_model.RowPredictor.predict`: the column of every mark on every scan row.

    Rows at one distance each (ground(u) = g0 + u g1, no homography) with the rows' constant
    terms ``g11`` = |g1|^2, ``g01`` = g0.g1, ``g00`` = |g0|^2 precomputed; ``out`` (M, R) gets the
    root of a u^2 + b u + c0 continuous with -c0/b at a = 0, NaN where the mark misses the row.
    """
    d, psi = params[0], params[1]
    n0, n1 = np.sin(psi), np.cos(psi)
    R = gx0.shape[0]
    K = row_basis.shape[1]
    for r in range(R):
        k = 0.0
        for j in range(K):
            k += row_basis[r, j] * params[2 + j]
        one = 1.0 - k * d
        na = gx0[r] * n0 + gy0[r] * n1
        nb = gx1[r] * n0 + gy1[r] * n1
        a = k * g11[r] / 2.0
        b = k * g01[r] - one * nb
        for m in range(offsets.shape[0]):
            o = offsets[m]
            cc = -d + k * d * d / 2.0 + o - k * o * o / 2.0
            c0 = k * g00[r] / 2.0 - one * na + cc
            disc = b * b - 4.0 * a * c0
            if disc < 0:
                out[m, r] = np.nan
                continue
            qq = -(b + (1.0 if b >= 0 else -1.0) * np.sqrt(disc)) / 2.0
            out[m, r] = c0 / qq if abs(qq) > 1e-12 else np.nan


@njit(
    "void(float64[:, ::1], float64[:, ::1], float64[:, ::1], float64[:, ::1], boolean[:, ::1], float64[:, :, ::1],"
    " float64[:, ::1], float64[::1], float64[:, ::1], float64[::1], int64, float64, float64,"
    " float64[:, ::1], float64[:, ::1])",
    cache=True,
    nogil=True,
)
def fit_batch(  # pragma: no cover - compiled
    x: np.ndarray,
    y: np.ndarray,
    offset: np.ndarray,
    sigma_m: np.ndarray,
    active: np.ndarray,
    basis: np.ndarray,
    init: np.ndarray,
    mu: np.ndarray,
    lam: np.ndarray,
    lim: np.ndarray,
    iterations: int,
    huber: float,
    tukey: float,
    p_out: np.ndarray,
    f_out: np.ndarray,
) -> None:
    """`fit_single` for the H hypotheses of ``p_out`` (H, P) at once.

    Every point array has the hypotheses first, (H, N[, K]), or one row (1, N[, K]) that all
    hypotheses share; so does ``init``.
    """
    for h in range(p_out.shape[0]):
        fit_single(
            x[min(h, x.shape[0] - 1)], y[min(h, y.shape[0] - 1)], offset[min(h, offset.shape[0] - 1)],
            sigma_m[min(h, sigma_m.shape[0] - 1)], active[min(h, active.shape[0] - 1)], basis[min(h, basis.shape[0] - 1)],
            init[min(h, init.shape[0] - 1)], mu, lam, lim, iterations, huber, tukey, p_out[h], f_out[h],
        )


@njit(
    "void(float64[::1], float64[::1], float64[::1], float64[::1], float64[::1], float64[::1], float64, float64,"
    " float64[:, :, ::1])",
    cache=True,
    nogil=True,
)
def hough_votes(  # pragma: no cover - compiled
    x: np.ndarray,
    y: np.ndarray,
    weight: np.ndarray,
    offsets: np.ndarray,
    psis: np.ndarray,
    kappas: np.ndarray,
    offset_max_m: float,
    offset_cell_m: float,
    acc: np.ndarray,
) -> None:
    """The votes of `system_pc.perception.lane_model.hough_hypotheses`, added into ``acc`` (K, P, D).

    Every point (x, y) [m] votes with its ``weight``, for every curvature ``kappas[k]``, heading
    ``psis[p]`` and mark offset, for the offset cell of the d that puts it on that mark: the
    root of ``kappa/2 d^2 + (kappa L - 1) d + (kappa r^2/2 - L + o - kappa o^2/2)`` continuous
    with the straight road's, L = x sin psi + y cos psi (as `lane_model.solve_offset`); no vote
    where there is none or it falls outside the D cells from -``offset_max_m``.
    """
    K, P, D = acc.shape
    N = x.shape[0]
    # the terms that do not depend on the mark, formed once per (kappa, psi) or kappa: the same
    # operations on the same values as inside the vote, so the votes are what they were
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


@njit(cache=True, nogil=True, inline="always")
def _basis_row(xi: float, dlt: float, out: np.ndarray) -> None:  # pragma: no cover - compiled
    """The K >= 2 knot weights at one distance xi [m] into ``out`` (K,) (see `curvature_basis`)."""
    K = out.shape[0]
    if np.isnan(xi):
        out[:] = np.nan
        return
    xx = max(xi, 1e-3)
    t_last = (K - 1) * dlt
    for j in range(1, K - 1):
        t = j * dlt
        out[j] = (
            math.pow(max(xx - (t - dlt), 0.0), 3.0) - 2.0 * math.pow(max(xx - t, 0.0), 3.0)
            + math.pow(max(xx - (t + dlt), 0.0), 3.0)
        ) / (6.0 * dlt)
    out[0] = (dlt * xx**2 / 2.0 - math.pow(xx, 3.0) / 6.0 + math.pow(max(xx - dlt, 0.0), 3.0) / 6.0) / dlt
    out[K - 1] = (math.pow(max(xx - (t_last - dlt), 0.0), 3.0) - math.pow(max(xx - t_last, 0.0), 3.0)) / (6.0 * dlt)
    for j in range(K):
        out[j] = 2.0 * out[j] / (xx * xx)


@njit("void(float64[::1], float64, float64[:, ::1])", cache=True, nogil=True)
def curvature_basis(x: np.ndarray, spacing_m: float, out: np.ndarray) -> None:  # pragma: no cover
    """`system_pc.perception.lane_model.CurvatureProfile.basis` for K >= 2 knots, points x (n,) [m] -> (n, K).

    The weight of knot j's curvature in the effective curvature at distance x: 2/x^2 times the
    double integral of its hat function (the first a half hat from 0, the last a ramp, then
    flat), with r3(a) = max(x - a, 0)^3.
    """
    for i in range(x.shape[0]):
        _basis_row(x[i], spacing_m, out[i])


@njit(
    "void(float64[:, ::1], float64[::1], float64[:, ::1], float64[:, ::1], float64[::1], float64, float64[:, :, ::1])",
    cache=True,
    nogil=True,
)
def predict_columns(  # pragma: no cover - compiled
    params: np.ndarray,
    offsets: np.ndarray,
    g0: np.ndarray,
    g1: np.ndarray,
    gc: np.ndarray,
    spacing_m: float,
    out: np.ndarray,
) -> None:
    """`system_pc.perception.lane_model.predict_columns` for hypotheses (H, P): the column of every mark on
    every scan row into ``out`` (H, M, R), NaN where the mark curve does not cross the row.

    Along row r, ground(u) = (g0 + u g1) / (1 + gc u); with the row's effective curvature k
    fixed, f (1 + gc u)^2 is a quadratic a u^2 + b u + c0 in u, solved for the root continuous
    with -c0/b. k is taken at the distance where the mark crosses the row: first at the row's
    u = 0 point, then once more at the crossing found (exact for rows of constant distance,
    where the second pass is skipped). K = 1 knot: pass ``spacing_m`` <= 0.
    """
    H, P = params.shape
    K = P - 2
    M, R = out.shape[1], out.shape[2]
    refine = False
    for r in range(R):
        if g1[r, 0] != 0.0 or gc[r] != 0.0:
            refine = True
    bs = np.empty(max(K, 1))
    for h in range(H):
        d, psi = params[h, 0], params[h, 1]
        n0, n1 = np.sin(psi), np.cos(psi)
        for m in range(M):
            o = offsets[m]
            for r in range(R):
                gx0, gy0, gx1, gy1, c = g0[r, 0], g0[r, 1], g1[r, 0], g1[r, 1], gc[r]
                u = np.nan
                for it in range(2 if refine else 1):
                    if it:
                        uu = u if np.isfinite(u) else 0.0
                        x_at = (gx0 + gx1 * uu) / (1.0 + c * uu)
                    else:
                        x_at = gx0
                    if K == 1:
                        k = params[h, 2]
                    else:
                        _basis_row(x_at, spacing_m, bs)
                        k = 0.0
                        for j in range(K):
                            k += bs[j] * params[h, 2 + j]
                    one = 1.0 - k * d
                    na = gx0 * n0 + gy0 * n1
                    nb = gx1 * n0 + gy1 * n1
                    cc = -d + k * d * d / 2.0 + o - k * o * o / 2.0
                    a = k * (gx1 * gx1 + gy1 * gy1) / 2.0 - one * c * nb + cc * c * c
                    b = k * (gx0 * gx1 + gy0 * gy1) - one * (nb + c * na) + 2.0 * c * cc
                    c0 = k * (gx0 * gx0 + gy0 * gy0) / 2.0 - one * na + cc
                    disc = b * b - 4.0 * a * c0
                    if not disc >= 0.0:
                        u = np.nan
                        continue
                    q = -(b + (1.0 if b >= 0 else -1.0) * np.sqrt(disc)) / 2.0
                    u = c0 / q if abs(q) > 1e-12 else np.nan
                out[h, m, r] = u


@njit(cache=True, nogil=True, inline="always")
def _column_bin(u: float, bins: int, width_px: int) -> int:  # pragma: no cover - compiled
    """`MarkStatistics.column_bin` of one column u [px] (0 where u is not finite)."""
    v = u if np.isfinite(u) else 0.0
    return min(max(int(v * (bins / width_px)), 0), bins - 1)


@njit(
    "int64(boolean[:, ::1], float64[:, ::1], float64[:, ::1], boolean, float64[:, :, :, ::1], float64[:, :, ::1],"
    " float64[:, :, ::1], float64[:, ::1], int64, float64)",
    cache=True,
    nogil=True,
)
def resolve_picks(  # pragma: no cover - compiled
    valid: np.ndarray,
    centre: np.ndarray,
    strength: np.ndarray,
    vertical_check: bool,
    vertical: np.ndarray,
    prior: np.ndarray,
    n_cond: np.ndarray,
    n_prior: np.ndarray,
    width_px: int,
    min_count: float,
) -> int:
    """The guided search's consistency checks on its picks (M, R); clears ``valid`` in place.

    One stripe cannot be two marks: where two marks picked columns less than 1 px apart on a
    row, the weaker claim loses (mark pairs (0, 1), (1, 2), (0, 2) in turn), every such clash
    (the numpy form before this resolved them only when nearly every window had a pick: its
    count of near pairs included each pick with itself). Then, with
    ``vertical_check``, a pick improbable given the same mark's pick on the row below is dropped:
    the statistical database's P(x_r | x_{r-1}) / P(x_r) < 0.05 where P(x_r | x_{r-1}) has at
    least ``min_count`` samples, both with +1 Laplace smoothing (``vertical`` (M, R, B, B)
    counts, ``prior`` (M, R, B), their row totals ``n_cond`` (M, R, B) and ``n_prior`` (M, R)).
    Pairs are judged on the picks as they were before this check. Returns the picks left.
    """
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


@njit(
    "boolean(float64[:, :, ::1], float64[:, :, ::1], float64[:, :, ::1], float64[:, :, :, ::1], float64[:, :, ::1],"
    " int64, float64, int64)",
    cache=True,
    nogil=True,
)
def count_statistics(
    cols: np.ndarray,
    prev: np.ndarray,
    prior: np.ndarray,
    vertical: np.ndarray,
    temporal: np.ndarray,
    width_px: int,
    scale: float,
    t_range: int,
) -> bool:  # pragma: no cover - compiled
    """Add F frames of found columns to the mark database's tables (`MarkStatistics.flush`).

    False (and nothing counted) when the shapes do not fit together: the tables are indexed
    unchecked below.

    ``cols`` (F, M, R): the columns found (NaN: none); ``prev`` (F, M, R): the previous frame's
    predicted columns (NaN: none). Per found column u of mark m on row r: ``prior[m, r, bin(u)]``,
    ``vertical[m, r + 1, bin(u), bin(u')]`` when row r + 1 has u' too, and
    ``temporal[m, r, rint((u - prev) / scale) + T]`` when that change is within +-T. Counts are
    whole numbers added one at a time, so the order does not matter: the tables are exactly what
    ``np.add.at`` gave.
    """
    F, M, R = cols.shape
    B = prior.shape[2]
    J = temporal.shape[2]
    if (
        prev.shape != cols.shape
        or prior.shape[0] != M or prior.shape[1] != R
        or vertical.shape[0] != M or vertical.shape[1] != R or vertical.shape[2] != B or vertical.shape[3] != B
        or temporal.shape[0] != M or temporal.shape[1] != R or width_px <= 0
    ):  # fmt: skip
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


@njit("void(float64[:, ::1], float64)", cache=True, nogil=True)
def halve_full_rows(table: np.ndarray, limit: float) -> None:  # pragma: no cover - compiled
    """Halve every row of ``table`` whose total exceeds ``limit`` (the database's forgetting)."""
    K, L = table.shape
    for k in range(K):
        total = 0.0
        for i in range(L):
            total += table[k, i]
        if total > limit:
            for i in range(L):
                table[k, i] *= 0.5


@njit(
    "int64(boolean[:, ::1], float64[:, ::1], float64[::1], float64[::1], float64[::1], float64[::1], float64[::1],"
    " float64[::1], float64[::1], int64[::1], int64[::1], float64[::1], float64[::1], float64[::1], float64[::1])",
    cache=True,
    nogil=True,
)
def pick_points(
    valid: np.ndarray,
    centre: np.ndarray,
    gc: np.ndarray,
    g0x: np.ndarray,
    g1x: np.ndarray,
    g0y: np.ndarray,
    g1y: np.ndarray,
    sigma_m: np.ndarray,
    offsets: np.ndarray,
    mi: np.ndarray,
    ri: np.ndarray,
    x: np.ndarray,
    y: np.ndarray,
    sig: np.ndarray,
    offs: np.ndarray,
) -> int:  # pragma: no cover - compiled
    """The guided search's picks as fit points, in ``np.nonzero(valid)`` order; returns n.

    A pick of mark m at column u on scan row r lies on the ground at ((g0x + u g1x) / (1 + gc u),
    (g0y + u g1y) / (1 + gc u)) (the row's homography, `CameraModel`); it carries the row's
    lateral uncertainty and the mark's offset. Outputs (mi, ri, x, y, sig, offs) need room for
    every (m, r); the same arithmetic as the numpy form, so the same bits. -1 when an array is
    too short for ``valid``'s shape (everything is indexed unchecked).
    """
    M, R = valid.shape
    if (
        centre.shape[0] != M or centre.shape[1] != R or offsets.shape[0] < M
        or gc.shape[0] < R or g0x.shape[0] < R or g1x.shape[0] < R or g0y.shape[0] < R or g1y.shape[0] < R
        or sigma_m.shape[0] < R
        or min(mi.shape[0], ri.shape[0], x.shape[0], y.shape[0], sig.shape[0], offs.shape[0]) < M * R
    ):  # fmt: skip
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


@njit(
    "Tuple((int64, int64, float64))(float64[::1], float64[::1], float64[::1], float64[::1], float64[:, ::1],"
    " float64[::1], float64[::1], float64[:, ::1], float64[::1], float64[::1], int64[::1], int64[::1], int64,"
    " float64, float64, float64[::1], float64[::1], boolean[::1], boolean[:, ::1])",
    cache=True,
    nogil=True,
)
def gated_fit(
    x: np.ndarray,
    y: np.ndarray,
    offset: np.ndarray,
    sigma_m: np.ndarray,
    basis: np.ndarray,
    init: np.ndarray,
    mu: np.ndarray,
    lam: np.ndarray,
    lim: np.ndarray,
    gate_m: np.ndarray,
    mi: np.ndarray,
    ri: np.ndarray,
    min_points: int,
    huber: float,
    tukey: float,
    p_out: np.ndarray,
    f_out: np.ndarray,
    inl_pts: np.ndarray,
    inl: np.ndarray,
) -> tuple[int, int, float]:  # pragma: no cover - compiled
    """The guided search's road fit: fit all points (2 iterations from ``init``), gate them by
    their row's ``gate_m``, refit on the inliers (1 iteration) when any fell out.

    Returns (inliers, rows with an inlier, weighted residual RMS [m] of the inliers); with fewer
    than ``min_points`` inliers it stops after the gate (rows 0, RMS NaN); (-1, 0, NaN) when the
    arrays do not fit together or a mark / row index is outside ``inl`` or ``gate_m`` (they are
    indexed unchecked). Out: the parameters,
    the residuals of every point at them, the inlier flags per point and as (M, R) ``inl``. The
    refit runs `fit_single` on the same arrays with the outliers inactive: the same sums in the
    same order as a fit on the inliers alone.
    """
    n = x.shape[0]
    P = init.shape[0]
    M, R = inl.shape
    bad = (
        min(y.shape[0], offset.shape[0], sigma_m.shape[0], basis.shape[0], mi.shape[0], ri.shape[0],
            f_out.shape[0], inl_pts.shape[0]) != n
        or max(y.shape[0], offset.shape[0], sigma_m.shape[0], basis.shape[0], mi.shape[0], ri.shape[0],
               f_out.shape[0], inl_pts.shape[0]) != n
        or basis.shape[1] != P - 2 or mu.shape[0] != P or lam.shape[0] != P or lam.shape[1] != P
        or lim.shape[0] != P or p_out.shape[0] != P
    )  # fmt: skip
    for i in range(n):
        if mi[i] < 0 or mi[i] >= M or ri[i] < 0 or ri[i] >= R or ri[i] >= gate_m.shape[0]:
            bad = True
    if bad:
        return -1, 0, np.nan
    active = np.ones(n, dtype=np.bool_)
    fit_single(x, y, offset, sigma_m, active, basis, init, mu, lam, lim, 2, huber, tukey, p_out, f_out)
    n_inl = 0
    for i in range(n):
        ok = abs(f_out[i]) <= gate_m[ri[i]]
        inl_pts[i] = ok
        if ok:
            n_inl += 1
    inl[:, :] = False
    if n_inl < min_points:
        return n_inl, 0, np.nan
    if n_inl < n:
        start = p_out.copy()
        fit_single(x, y, offset, sigma_m, inl_pts, basis, start, mu, lam, lim, 1, huber, tukey, p_out, f_out)
    sw = 0.0
    swff = 0.0
    for i in range(n):
        if inl_pts[i]:
            inl[mi[i], ri[i]] = True
            w = 1.0 / sigma_m[i] ** 2
            sw += w
            swff += w * f_out[i] * f_out[i]
    n_rows = 0
    for r in range(R):
        for m in range(M):
            if inl[m, r]:
                n_rows += 1
                break
    return n_inl, n_rows, math.sqrt(swff / sw)


@njit("int64(float64[:, ::1], float64, boolean[::1], boolean[:, ::1])", cache=True, nogil=True)
def track_use(prev: np.ndarray, width_px: float, solid: np.ndarray, use: np.ndarray) -> int:  # pragma: no cover
    """The guided search's cells: ``use = (prev >= -4) & (prev <= W + 4)`` (False where NaN).

    Returns how many of them lie on a solid mark (``solid`` (M,)), or -1 (nothing written) when
    the shapes do not fit together.
    """
    M, R = prev.shape
    if solid.shape[0] != M or use.shape[0] != M or use.shape[1] != R:
        return -1
    hi = width_px + 4.0
    n = 0
    for m in range(M):
        for r in range(R):
            p = prev[m, r]
            u = p >= -4.0 and p <= hi
            use[m, r] = u
            if u and solid[m]:
                n += 1
    return n


@njit("boolean(boolean[:, ::1], float64[:, ::1], float64[::1], float64[:, ::1])", cache=True, nogil=True)
def window_strength(valid: np.ndarray, sv: np.ndarray, thr: np.ndarray, out: np.ndarray) -> bool:  # pragma: no cover
    """``out = where(valid, sv / thr[None, :], 0)``: a pick's stripe response in threshold units.

    False (nothing written) when the shapes do not fit together.
    """
    M, R = valid.shape
    if sv.shape[0] != M or sv.shape[1] != R or out.shape[0] != M or out.shape[1] != R or thr.shape[0] != R:
        return False
    for m in range(M):
        for r in range(R):
            out[m, r] = sv[m, r] / thr[r] if valid[m, r] else 0.0
    return True


@njit(
    "Tuple((float64, int64))(boolean[:, ::1], float64[:, ::1], boolean[:, ::1], boolean[::1], float64, int64)",
    cache=True,
    nogil=True,
)
def track_confidence(
    inl: np.ndarray, pred: np.ndarray, valid: np.ndarray, solid: np.ndarray, width_px: float, n_inl: int
) -> tuple[float, int]:  # pragma: no cover - compiled
    """A mark search's confidence and its number of valid picks (`MarkDetector._confidence`).

    The confidence is the share of the in-view solid-mark cells (``pred`` finite, within 2 px of
    the image's sides; ``solid`` (M,) per mark) that have an inlier, times
    ``n_inl / max(valid picks, 1)``. (-1.0, -1) when the shapes do not fit together.
    """
    M, R = inl.shape
    if pred.shape[0] != M or pred.shape[1] != R or valid.shape[0] != M or valid.shape[1] != R or solid.shape[0] != M:
        return -1.0, -1
    lo = 2.0
    hi = width_px - 2.0
    n_view = 0
    n_seen = 0
    n_valid = 0
    for m in range(M):
        for r in range(R):
            p = pred[m, r]
            if solid[m] and np.isfinite(p) and p >= lo and p <= hi:
                n_view += 1
                if inl[m, r]:
                    n_seen += 1
            if valid[m, r]:
                n_valid += 1
    seen = float(n_seen) / n_view if n_view else 0.0
    share = float(n_inl) / max(n_valid, 1)
    return seen * share, n_valid


@njit(
    "Tuple((float64, int64))(boolean[:, ::1], float64[:, ::1], boolean[:, ::1], boolean[::1], float64, int64,"
    " float64[:, ::1], float64[:, ::1], float64[:, ::1], float64[:, ::1],"
    " float64[:, ::1], float64[:, ::1], float64[:, ::1], float64[:, ::1])",
    cache=True,
    nogil=True,
)
def track_outputs(
    inl: np.ndarray,
    pred: np.ndarray,
    valid: np.ndarray,
    solid: np.ndarray,
    width_px: float,
    n_inl: int,
    centre: np.ndarray,
    x1: np.ndarray,
    x2: np.ndarray,
    strength: np.ndarray,
    cols: np.ndarray,
    left: np.ndarray,
    right: np.ndarray,
    kept: np.ndarray,
) -> tuple[float, int]:  # pragma: no cover - compiled
    """The guided search's result from its inliers: (confidence, number of valid picks).

    The confidence as `track_confidence`; ``cols``/``left``/``right`` = ``centre``/``x1``/``x2``
    where ``inl`` else NaN, ``kept`` = ``strength`` where ``inl`` else 0. (-1.0, -1) (nothing
    written) when the shapes do not fit together.
    """
    M, R = inl.shape
    for a in (centre, x1, x2, strength, cols, left, right, kept):
        if a.shape[0] != M or a.shape[1] != R:
            return -1.0, -1
    confidence, n_valid = track_confidence(inl, pred, valid, solid, width_px, n_inl)
    if n_valid < 0:
        return -1.0, -1
    for m in range(M):
        for r in range(R):
            if inl[m, r]:
                cols[m, r] = centre[m, r]
                left[m, r] = x1[m, r]
                right[m, r] = x2[m, r]
                kept[m, r] = strength[m, r]
            else:
                cols[m, r] = np.nan
                left[m, r] = np.nan
                right[m, r] = np.nan
                kept[m, r] = 0.0
    return confidence, n_valid


@njit(cache=True, nogil=True)
def _select(a: np.ndarray, k: int) -> float:  # pragma: no cover - compiled
    """The k-th smallest value of ``a`` (the order statistic ``np.partition(a, k)[k]``), by
    quickselect in place: ``a`` is reordered. ``a`` holds no NaN."""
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


@njit(
    "boolean(float64[::1], int64[:, ::1], int64[:, ::1], int64[:, ::1], int64[:, ::1], float64[::1], float64[::1],"
    " boolean[:, ::1], float32[:, ::1], float64, float32, float64[::1])",
    cache=True,
    nogil=True,
)
def row_thresholds(
    cs: np.ndarray,
    in_a: np.ndarray,
    in_b: np.ndarray,
    l_a: np.ndarray,
    l_b: np.ndarray,
    stripe_px: np.ndarray,
    flank_px: np.ndarray,
    fits: np.ndarray,
    bands: np.ndarray,
    threshold_sigma: float,
    min_contrast_rel: float,
    out: np.ndarray,
) -> bool:  # pragma: no cover - compiled
    """The guided search's detection threshold per row (`MarkDetector._row_stats`).

    Per row r, at S sampled start columns: the stripe operator's left contrast ``(cs[in_b] -
    cs[in_a]) / stripe - (cs[l_b] - cs[l_a]) / flank`` (0 where the operator does not fit);
    its median and 1.4826 x the median absolute deviation (order statistic S // 2, as
    ``np.partition``), the median of every 4th band value (in float32, as numpy forms it), and
    ``out[r] = max(threshold_sigma * sigma, min_contrast_rel * level, 3)``. ``cs`` is the rows'
    flat cumulative sums, the index tables (R, S) point into it. False (nothing written) when
    the shapes or indices do not fit together.
    """
    R, S = in_a.shape
    W = bands.shape[1]
    n_cs = cs.shape[0]
    if (
        S == 0 or W == 0 or bands.shape[0] != R or out.shape[0] != R
        or stripe_px.shape[0] != R or flank_px.shape[0] != R
        or fits.shape[0] != R or fits.shape[1] != S
    ):  # fmt: skip
        return False
    for t in (in_b, l_a, l_b):
        if t.shape[0] != R or t.shape[1] != S:
            return False
    for r in range(R):
        for j in range(S):
            if fits[r, j] and not (
                0 <= in_a[r, j] < n_cs and 0 <= in_b[r, j] < n_cs and 0 <= l_a[r, j] < n_cs and 0 <= l_b[r, j] < n_cs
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


@njit(cache=True, nogil=True, inline="always")
def _d_at(cs: np.ndarray, d_m: np.ndarray, d_p: np.ndarray, in_a: np.ndarray, dfits: np.ndarray, r: int, c: int, k: float) -> float:  # pragma: no cover
    """The box derivative of row r at column c, as ``find_candidates`` forms it (0 where it does not fit)."""
    if not dfits[r, c]:
        return 0.0
    return (cs[d_p[r, c]] - 2.0 * cs[in_a[r, c]] + cs[d_m[r, c]]) / k


@njit(cache=True, nogil=True, inline="always")
def _vertex(a: float, b: float, c: float) -> float:  # pragma: no cover - compiled
    """Sub-pixel offset of the extremum of a parabola through (-1, a), (0, b), (1, c), in [-0.5, 0.5]."""
    den = a - 2.0 * b + c
    off = 0.5 * (a - c) / den if abs(den) > 1e-9 else 0.0
    return min(max(off, -0.5), 0.5)


@njit(
    "int64(float64[:, ::1], float64[::1], float64, float64[::1], int64[:, ::1], int64[:, ::1], int64[:, ::1],"
    " boolean[:, ::1], int64[::1], int64[::1], float64[::1], float64[:, ::1], float64[:, ::1], float64[:, ::1])",
    cache=True,
    nogil=True,
)
def stripe_candidates(
    stripe: np.ndarray,
    thr: np.ndarray,
    low_ratio: float,
    cs: np.ndarray,
    d_m: np.ndarray,
    d_p: np.ndarray,
    in_a: np.ndarray,
    dfits: np.ndarray,
    operator_px: np.ndarray,
    stripe_px: np.ndarray,
    max_width_px: np.ndarray,
    left: np.ndarray,
    right: np.ndarray,
    strength: np.ndarray,
) -> int:  # pragma: no cover - compiled
    """The full search's mark candidates from the rows' stripe responses (`marks.find_candidates`).

    Per row r of ``stripe`` (R, W + 1): the local maxima above ``thr[r] * low_ratio`` at columns
    1 .. W - 1, strongest first (ties: leftmost first); a maximum closer than 0.75 x
    ``max_width_px[r]`` to any stronger one of the row is dropped (whether that one was kept or
    not); the stripe centre from a parabola through the peak; the strongest rising and falling
    edge of the box derivative (``cs`` the flat cumulative sums, ``d_m``/``d_p``/``in_a`` its
    index tables, ``dfits`` where it fits) within ceil(max width / 2 + 1) px of the centre,
    each to sub-pixel by a parabola, taken when both are at least 0.3 x the peak and in order
    (else the expected width about the centre); a mark cut by the border or wider than the
    widest plausible one is no candidate. Row r's candidates go strongest first into columns
    0, 1, ... of ``left``, ``right`` and ``strength`` (peak / ``thr[r]``), as many as those
    have columns; unused cells are NaN, NaN, 0. The same arithmetic in the same order as the
    numpy form (``tests/system_pc/perception/test_candidate_kernels.py``), so the results are equal bit for
    bit. Returns the columns used (0: no candidate at all), -1 when the arrays do not fit.
    """
    R = stripe.shape[0]
    W = stripe.shape[1] - 1
    cap = left.shape[1]
    n_cs = cs.shape[0]
    if W < 2 or cap < 1 or thr.shape[0] != R or operator_px.shape[0] != R or stripe_px.shape[0] != R or max_width_px.shape[0] != R:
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
            if dfits[r, c] and not (0 <= d_m[r, c] < n_cs and 0 <= d_p[r, c] < n_cs and 0 <= in_a[r, c] < n_cs):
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
            best1 = _d_at(cs, d_m, d_p, in_a, dfits, r, e1i, k)
            e2i = e1i
            best2 = -best1
            for o in range(1, reach + 1):
                li = min(max(c_int - o, 1), W - 1)
                dl = _d_at(cs, d_m, d_p, in_a, dfits, r, li, k)
                if dl > best1:
                    best1 = dl
                    e1i = li
                ri = min(max(c_int + o, 1), W - 1)
                dr = -_d_at(cs, d_m, d_p, in_a, dfits, r, ri, k)
                if dr > best2:
                    best2 = dr
                    e2i = ri
            e1 = np.float64(e1i) + _vertex(
                _d_at(cs, d_m, d_p, in_a, dfits, r, max(e1i - 1, 0), k), best1, _d_at(cs, d_m, d_p, in_a, dfits, r, min(e1i + 1, W), k)
            )
            e2 = np.float64(e2i) + _vertex(
                _d_at(cs, d_m, d_p, in_a, dfits, r, max(e2i - 1, 0), k), -best2, _d_at(cs, d_m, d_p, in_a, dfits, r, min(e2i + 1, W), k)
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


@njit(cache=True, nogil=True, inline="always")
def _knot_sum(basis: np.ndarray, params: np.ndarray) -> float:  # pragma: no cover - compiled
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


@njit(cache=True, nogil=True, inline="always")
def _mark_gap(
    params: np.ndarray, sin_psi: float, cos_psi: float, basis: np.ndarray, x: float, y: float, o: float
) -> float:  # pragma: no cover - compiled
    """|f| of ground point (x, y) from the mark at offset o: `lane_model.mark_distance` for one
    hypothesis (its effective curvature summed over the knots as numpy sums them)."""
    k = _knot_sum(basis, params)
    d = params[0]
    lat = x * sin_psi + y * cos_psi
    return abs(k * (x * x + y * y) / 2.0 - (1.0 - k * d) * lat - d + k * d * d / 2.0 + o - k * o * o / 2.0)


@njit(cache=True, nogil=True, inline="always")
def _nearest_mark(
    params: np.ndarray, sin_psi: float, cos_psi: float, basis: np.ndarray, x: float, y: float, offsets: np.ndarray
) -> tuple[int, float]:  # pragma: no cover - compiled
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


@njit(
    "boolean(float64[:, ::1], float64[:, ::1], float64[:, ::1], boolean[:, ::1], float64[:, ::1], float64[:, :, ::1],"
    " float64[::1], float64[::1], float64[:, :, ::1], boolean[::1], float64,"
    " int64[:, :, ::1], boolean[:, :, ::1], float64[:, :, ::1], int64[::1])",
    cache=True,
    nogil=True,
)
def score_cells(
    params: np.ndarray,
    x: np.ndarray,
    y: np.ndarray,
    present: np.ndarray,
    strength: np.ndarray,
    basis: np.ndarray,
    offsets: np.ndarray,
    gate: np.ndarray,
    pred: np.ndarray,
    solid: np.ndarray,
    width_px: float,
    label: np.ndarray,
    inlier: np.ndarray,
    support: np.ndarray,
    missing: np.ndarray,
) -> bool:  # pragma: no cover - compiled
    """The evidence of H road hypotheses ``params`` (H, P) in the candidates (`MarkDetector._score`).

    Every candidate cell (r, c) (ground point ``x``, ``y``; ``basis`` the curvature basis at
    its distance, NaN points read as 0 there) takes the label of its nearest mark; it is an
    inlier when ``present`` and within ``gate[r]`` of it. ``support[h, m, r]`` is the strongest
    inlier's strength (capped at 3) of mark m on row r, ``missing[h]`` the number of (mark,
    row) cells of a solid mark in view (``pred`` (H, M, R) within 2 px of the borders) without
    support. The same arithmetic in the same order as the numpy form; False (nothing written
    completely) when the shapes do not fit.
    """
    H, P = params.shape
    R, C = x.shape
    M = offsets.shape[0]
    K = P - 2
    if (
        M == 0 or K < 1 or y.shape[0] != R or y.shape[1] != C or present.shape[0] != R or present.shape[1] != C
        or strength.shape[0] != R or strength.shape[1] != C or basis.shape[0] != R or basis.shape[1] != C
        or basis.shape[2] != K or gate.shape[0] != R or solid.shape[0] != M
        or pred.shape[0] != H or pred.shape[1] != M or pred.shape[2] != R
        or label.shape[0] != H or label.shape[1] != R or label.shape[2] != C
        or inlier.shape[0] != H or inlier.shape[1] != R or inlier.shape[2] != C
        or support.shape[0] != H or support.shape[1] != M or support.shape[2] != R or missing.shape[0] != H
    ):  # fmt: skip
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


@njit(
    "boolean(float64[:, ::1], float64[::1], float64[::1], boolean[::1], float64[:, ::1], float64[::1], float64[::1],"
    " int64[:, ::1], boolean[:, ::1])",
    cache=True,
    nogil=True,
)
def label_points(
    params: np.ndarray,
    x: np.ndarray,
    y: np.ndarray,
    present: np.ndarray,
    basis: np.ndarray,
    offsets: np.ndarray,
    gate: np.ndarray,
    label: np.ndarray,
    active: np.ndarray,
) -> bool:  # pragma: no cover - compiled
    """The labelling step of `MarkDetector._refine`: for every hypothesis h and point n, its
    nearest mark, and whether it takes part in the next fit (``present`` and within ``gate[n]``).
    The same arithmetic as the numpy form; False when the shapes do not fit."""
    H, P = params.shape
    N = x.shape[0]
    if (
        offsets.shape[0] == 0 or P < 3 or y.shape[0] != N or present.shape[0] != N or basis.shape[0] != N
        or basis.shape[1] != P - 2 or gate.shape[0] != N or label.shape[0] != H or label.shape[1] != N
        or active.shape[0] != H or active.shape[1] != N
    ):  # fmt: skip
        return False
    for h in range(H):
        sp = np.sin(params[h, 1])
        cp = np.cos(params[h, 1])
        for n in range(N):
            m, dmin = _nearest_mark(params[h], sp, cp, basis[n], x[n], y[n], offsets)
            label[h, n] = m
            active[h, n] = present[n] and dmin <= gate[n]
    return True


@njit("boolean(float64[:, :, ::1], float64[:, :, ::1])", cache=True, nogil=True)
def smooth_offsets(acc: np.ndarray, out: np.ndarray) -> bool:  # pragma: no cover - compiled
    """The Hough accumulator (K, P, D) smoothed by [1/2 1 1/2] along the offset cells:
    ``out[d] = (acc[d] + 0.5 acc[d - 1]) + 0.5 acc[d + 1]`` (a missing neighbour adds nothing),
    the sums in the order `lane_model.hough_hypotheses`' two slice additions made them. False
    when the shapes differ."""
    K, P, D = acc.shape
    if out.shape[0] != K or out.shape[1] != P or out.shape[2] != D:
        return False
    for k in range(K):
        for p in range(P):
            for d in range(D):
                v = acc[k, p, d]
                if d >= 1:
                    v = v + 0.5 * acc[k, p, d - 1]
                if d + 1 < D:
                    v = v + 0.5 * acc[k, p, d + 1]
                out[k, p, d] = v
    return True
