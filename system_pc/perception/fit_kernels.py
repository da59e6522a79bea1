"""The road fit and the row/column prediction, compiled (`fit`), each beside its numpy form.

The robust Gauss-Newton fit (`fit_single`; all hypotheses at once: `fit_batch`; the guided
search's fit, gate and refit: `gated_fit`) and the prediction of every mark's column on every scan
row (`predict_columns`; rows at one distance each: `predict_rows`) pay as kernels: the guided
search fits and predicts every frame, the full search a dozen hypotheses
(`docs/decisions.md`). Each ``*_numpy`` function is the readable form of its kernel,
with the same arguments and results (it runs instead under ``RLSTEER_NO_JIT=1``, and the tests
compare the kernel with it): the predictions are equal bit for bit, the fit's normal equations
are summed in another order (numpy's matrix products), so its parameters differ in the last bits.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from common.jit import NO_JIT, kernel
from system_pc.perception.kernel_args import tuple_type
from system_pc.perception.lane_model import stable_root
from system_pc.perception.lane_model_kernels import basis_row, curvature_basis_numpy

FitPoints = tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]
"""``(x, y, offset, sigma_m, active, basis)``: the points of a road fit, (N,) each, or (H or 1, N)
for a batch of hypotheses."""

FitPrior = tuple[np.ndarray, np.ndarray, np.ndarray]
"""``(mu, lam, lim)``: what a fit knows before the points: Gaussian prior and box limits of the
parameters (P,)."""

Robust = tuple[int, float, float]
"""``(iterations, huber, tukey)``: iterations of a robust fit: Huber weights (threshold ``huber``
sigmas) for the first half, Tukey's biweight (zero beyond ``tukey`` sigmas) after."""

PickGate = tuple[np.ndarray, np.ndarray, np.ndarray, int]
"""``(mark, row, gate_m, min_points)``: the guided search's association gate: per point (n,) its
``mark`` and scan ``row``, the gate per row ``gate_m`` (R,) [m], and the inliers a usable fit
needs."""

GatedOut = tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]
"""``(params, residual, inlier_points, inliers)``: out of `gated_fit`: parameters (P,), residual of
every point (n,) [m], its inlier flag (n,) and the inlier picks as (M, R)."""

RowLines = tuple[
    np.ndarray,
    np.ndarray,
    np.ndarray,
    np.ndarray,
    np.ndarray,
    np.ndarray,
    np.ndarray,
    np.ndarray,
    np.ndarray,
]
"""``(offsets, gx0, gy0, gx1, gy1, g11, g01, g00, row_basis)``: scan rows at one distance each
(ground(u) = g0 + u g1, no homography) for `predict_rows`: the marks' ``offsets`` (M,), the rows'
lines (R,), their constant terms ``g11`` = |g1|^2, ``g01`` = g0.g1, ``g00`` = |g0|^2 and the
curvature basis at each row ``row_basis`` (R, K)."""

ScanLines = tuple[np.ndarray, np.ndarray, np.ndarray]
"""``(g0, g1, gc)``: the scan rows' ground: ground(u) = (g0 + u g1) / (1 + gc u); g0, g1 (R, 2), gc
(R,)."""

# -------------------------------------------------------------------------------------------
# The numpy forms


def fit_single_numpy(
    points: FitPoints,
    init: np.ndarray,
    prior: FitPrior,
    robust: Robust,
    p_out: np.ndarray,
    f_out: np.ndarray,
) -> None:
    """The robust Gauss-Newton road fit of one hypothesis (`fit.fit_lane`).

    Residual of a point: the mark equation ``f = k_eff jk - lat - d + o`` (`lane_model`), with
    ``lat = x sin psi + y cos psi`` and ``jk = (x^2 + y^2 - o^2)/2 + d lat + d^2/2``. Each
    iteration solves the weighted normal equations with the prior (and a 1e-6 damping) and clips
    the step to the limits; a matrix that is not positive definite gives NaN parameters. Out:
    ``p_out`` the parameters, ``f_out`` the residuals at them [m].
    """
    iterations, huber, tukey = robust
    x, y, offset, sigma_m, active, basis = points
    mu, lam, lim = prior
    P = init.shape[0]
    p = init.copy()
    inv_s = 1.0 / sigma_m
    w0 = inv_s * inv_s
    q = (x * x + y * y - offset * offset) / 2.0
    lam_d = lam + np.eye(P) * 1e-6
    J = np.empty((x.shape[0], P))
    for it in range(iterations + 1):
        d, psi = p[0], p[1]
        sp, cp = math.sin(psi), math.cos(psi)
        k = np.zeros(x.shape[0])
        for j in range(P - 2):  # the knots' sum in the kernel's order
            k = k + basis[:, j] * p[2 + j]
        lat = x * sp + y * cp
        jk = q + d * lat + d * d / 2.0  # df / d kappa_eff
        f = k * jk - lat - d + offset
        f_out[:] = f
        if it == iterations:
            break
        J[:, 0] = k * (lat + d) - 1.0
        J[:, 1] = (k * d - 1.0) * (x * cp - y * sp)
        J[:, 2:] = jk[:, None] * basis
        z = np.abs(f) * inv_s
        if 2 * it < iterations:
            rw = np.minimum(1.0, huber / np.maximum(z, 1e-12))
        else:
            rw = np.square(np.maximum(1.0 - np.square(z / tukey), 0.0))
        # the active points only: a fit with some points inactive is the fit on the others
        Ja = J[active]
        Jw = Ja * (w0 * rw)[active][:, None]
        A = lam_d + Jw.T @ Ja
        b = lam @ (p - mu) + Jw.T @ f[active]
        try:
            L = np.linalg.cholesky(A)
        except np.linalg.LinAlgError:
            p[:] = np.nan
            continue
        step = np.linalg.solve(L.T, np.linalg.solve(L, b))
        p = np.minimum(np.maximum(p - step, -lim), lim)
    p_out[:] = p


def fit_batch_numpy(
    points: FitPoints,
    init: np.ndarray,
    prior: FitPrior,
    robust: Robust,
    p_out: np.ndarray,
    f_out: np.ndarray,
) -> None:
    """`fit_single_numpy` for the H hypotheses of ``p_out`` (H, P): every point array and
    ``init`` have the hypotheses first, or one row that all hypotheses share."""
    x, y, offset, sigma_m, active, basis = points
    for h in range(p_out.shape[0]):

        def at(a: np.ndarray) -> np.ndarray:
            return a[min(h, a.shape[0] - 1)]  # noqa: B023

        row = (at(x), at(y), at(offset), at(sigma_m), at(active), at(basis))
        fit_single_numpy(row, at(init), prior, robust, p_out[h], f_out[h])


def gated_fit_numpy(
    points: FitPoints,
    init: np.ndarray,
    prior: FitPrior,
    robust: Robust,
    gate: PickGate,
    out: GatedOut,
) -> tuple[int, int, float]:
    """The guided search's road fit: the active points fitted (2 iterations from ``init``), gated
    by their row's ``gate_m``, the inliers refitted (1 iteration) when any fell out.

    Returns (inliers, rows with an inlier, weighted residual RMS [m] of the inliers); with fewer
    than ``min_points`` inliers it stops after the gate (rows 0, RMS NaN); (-1, 0, NaN) when the
    arrays do not fit together or a mark / row index is outside ``inliers`` or ``gate_m``.
    """
    x, y, offset, sigma_m, active, basis = points
    mu, lam, lim = prior
    _, huber, tukey = robust
    mi, ri, gate_m, min_points = gate
    params, residual, inlier_points, inliers = out
    n = x.shape[0]
    P = init.shape[0]
    M, R = inliers.shape
    lengths = {a.shape[0] for a in (*points, mi, ri, residual, inlier_points)}
    if (
        lengths != {n}
        or basis.shape[1] != P - 2
        or mu.shape[0] != P
        or lam.shape != (P, P)
        or lim.shape[0] != P
        or params.shape[0] != P
        or np.any((mi < 0) | (mi >= M) | (ri < 0) | (ri >= R) | (ri >= gate_m.shape[0]))
    ):
        return -1, 0, math.nan
    fit_single_numpy(points, init, prior, (2, huber, tukey), params, residual)
    inlier_points[:] = active & (np.abs(residual) <= gate_m[ri])
    n_inl = int(np.count_nonzero(inlier_points))
    inliers[:] = False
    if n_inl < min_points:
        return n_inl, 0, math.nan
    if n_inl < n:
        refit = (x, y, offset, sigma_m, inlier_points, basis)
        fit_single_numpy(refit, params.copy(), prior, (1, huber, tukey), params, residual)
    inliers[mi[inlier_points], ri[inlier_points]] = True
    w = 1.0 / sigma_m[inlier_points] ** 2
    f = residual[inlier_points]
    n_rows = int(np.count_nonzero(inliers.any(axis=0)))
    return n_inl, n_rows, math.sqrt(float(np.sum(w * f * f) / np.sum(w)))


def predict_rows_numpy(params: np.ndarray, rows: RowLines, out: np.ndarray) -> None:
    """The column of every mark on every scan row into ``out`` (M, R), NaN where the mark misses
    the row: the root of ``a u^2 + b u + c0`` continuous with ``-c0/b`` at a = 0, with
    ``a = k |g1|^2 / 2``, ``b = k g0.g1 - (1 - k d) n.g1``, ``c0 = k |g0|^2 / 2 - (1 - k d)
    n.g0 + cc`` (`predict_columns_numpy` without homography, k the row's effective curvature)."""
    offsets, gx0, gy0, gx1, gy1, g11, g01, g00, row_basis = rows
    d, psi = params[0], params[1]
    n0, n1 = math.sin(psi), math.cos(psi)
    k = np.sum(row_basis * params[2:], axis=1)
    o = offsets[:, None]
    one = 1.0 - k * d
    na = gx0 * n0 + gy0 * n1
    nb = gx1 * n0 + gy1 * n1
    a = k * g11 / 2.0
    b = k * g01 - one * nb
    cc = -d + k * d * d / 2.0 + o - k * o * o / 2.0
    c0 = k * g00 / 2.0 - one * na + cc
    out[:] = stable_root(np.broadcast_to(a, c0.shape), np.broadcast_to(b, c0.shape), c0)


def predict_columns_numpy(
    params: np.ndarray, offsets: np.ndarray, lines: ScanLines, spacing_m: float, out: np.ndarray
) -> None:
    """The column of every mark on every scan row for hypotheses (H, P) into ``out`` (H, M, R),
    NaN where the mark curve does not cross the row.

    Along row r, ground(u) = (g0 + u g1) / (1 + gc u); with the row's effective curvature k
    fixed, f (1 + gc u)^2 is a quadratic a u^2 + b u + c0 in u, solved for the root continuous
    with -c0/b. k is taken at the distance where the mark crosses the row: first at the row's
    u = 0 point, then once more at the crossing found (exact for rows of constant distance,
    where the second pass is skipped).
    """
    H, P = params.shape
    K = P - 2
    g0, g1, c = lines
    gx0, gy0, gx1, gy1 = g0[:, 0], g0[:, 1], g1[:, 0], g1[:, 1]
    d = params[:, 0, None, None]
    n0 = np.sin(params[:, 1])[:, None, None]
    n1 = np.cos(params[:, 1])[:, None, None]
    o = offsets[:, None]
    shape = (H, len(offsets), len(gx0))
    refine = bool(np.any(gx1 != 0.0) or np.any(c != 0.0))
    u = np.full(shape, np.nan)
    x_at: np.ndarray = np.broadcast_to(gx0, shape)
    for it in range(2 if refine else 1):
        if it:
            uu = np.where(np.isfinite(u), u, 0.0)
            x_at = (gx0 + gx1 * uu) / (1.0 + c * uu)
        if K == 1:
            k = np.broadcast_to(params[:, 2, None, None], shape)
        else:
            bs = np.empty((x_at.size, K))
            curvature_basis_numpy(np.ascontiguousarray(x_at).reshape(-1), spacing_m, bs)
            bs = bs.reshape(shape + (K,))
            k = np.zeros(shape)
            for j in range(K):  # the knots' sum in the kernel's order
                k = k + bs[..., j] * params[:, None, None, 2 + j]
        one = 1.0 - k * d
        na = gx0 * n0 + gy0 * n1
        nb = gx1 * n0 + gy1 * n1
        cc = -d + k * d * d / 2.0 + o - k * o * o / 2.0
        a = k * (gx1 * gx1 + gy1 * gy1) / 2.0 - one * c * nb + cc * c * c
        b = k * (gx0 * gx1 + gy0 * gy1) - one * (nb + c * na) + 2.0 * c * cc
        c0 = k * (gx0 * gx0 + gy0 * gy0) / 2.0 - one * na + cc
        u = stable_root(a, b, c0)
    out[:] = u


# -------------------------------------------------------------------------------------------
# The kernels


def _signatures() -> dict[str, Any]:
    """The kernels' eager signatures (numba's types, imported only to compile)."""
    from numba import types as t

    f1, f2, f3 = t.float64[::1], t.float64[:, ::1], t.float64[:, :, ::1]
    b1, b2 = t.boolean[::1], t.boolean[:, ::1]
    i1 = t.int64[::1]
    points1 = tuple_type(f1, f1, f1, f1, b1, f2)
    points2 = tuple_type(f2, f2, f2, f2, b2, f3)
    prior = tuple_type(f1, f2, f1)
    robust = tuple_type(t.int64, t.float64, t.float64)
    gate = tuple_type(i1, i1, f1, t.int64)
    gated = tuple_type(f1, f1, b1, b2)
    rows = tuple_type(*([f1] * 8), f2)
    lines = tuple_type(f2, f2, f1)
    return {
        "fit_single": t.void(points1, f1, prior, robust, f1, f1),
        "fit_batch": t.void(points2, f2, prior, robust, f2, f2),
        "gated_fit": t.Tuple((t.int64, t.int64, t.float64))(
            points1, f1, prior, robust, gate, gated
        ),
        "predict_rows": t.void(f1, rows, f2),
        "predict_columns": t.void(f2, f1, lines, t.float64, f3),
    }


SIGNATURES: dict[str, Any] = {} if NO_JIT else _signatures()


@kernel(SIGNATURES.get("fit_single"), reference=fit_single_numpy)
def fit_single(
    points: FitPoints,
    init: np.ndarray,
    prior: FitPrior,
    robust: Robust,
    p_out: np.ndarray,
    f_out: np.ndarray,
) -> None:
    """`fit_single_numpy`, compiled: the normal equations summed point by point, solved by
    Cholesky."""
    x, y, offset, sigma_m, active, basis = points
    mu, lam, lim = prior
    iterations, huber, tukey = robust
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
                tt = max(1.0 - (zz / tukey) ** 2, 0.0)
                rw = tt * tt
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


@kernel(SIGNATURES.get("fit_batch"), reference=fit_batch_numpy)
def fit_batch(
    points: FitPoints,
    init: np.ndarray,
    prior: FitPrior,
    robust: Robust,
    p_out: np.ndarray,
    f_out: np.ndarray,
) -> None:
    """`fit_batch_numpy`, compiled."""
    x, y, offset, sigma_m, active, basis = points
    for h in range(p_out.shape[0]):
        row = (
            x[min(h, x.shape[0] - 1)],
            y[min(h, y.shape[0] - 1)],
            offset[min(h, offset.shape[0] - 1)],
            sigma_m[min(h, sigma_m.shape[0] - 1)],
            active[min(h, active.shape[0] - 1)],
            basis[min(h, basis.shape[0] - 1)],
        )
        fit_single(row, init[min(h, init.shape[0] - 1)], prior, robust, p_out[h], f_out[h])


@kernel(SIGNATURES.get("gated_fit"), reference=gated_fit_numpy)
def gated_fit(
    points: FitPoints,
    init: np.ndarray,
    prior: FitPrior,
    robust: Robust,
    gate: PickGate,
    out: GatedOut,
) -> tuple[int, int, float]:
    """`gated_fit_numpy`, compiled (the arrays are checked, then indexed unchecked). The refit
    runs `fit_single` on the same arrays with the outliers inactive: the same sums in the same
    order as a fit on the inliers alone."""
    mu, lam, lim = prior
    iterations, huber, tukey = robust
    x, y, offset, sigma_m, active, basis = points
    mi, ri, gate_m, min_points = gate
    p_out, f_out, inl_pts, inl = out
    n = x.shape[0]
    P = init.shape[0]
    M, R = inl.shape
    bad = (
        min(
            y.shape[0],
            offset.shape[0],
            sigma_m.shape[0],
            active.shape[0],
            basis.shape[0],
            mi.shape[0],
            ri.shape[0],
            f_out.shape[0],
            inl_pts.shape[0],
        )
        != n
        or max(
            y.shape[0],
            offset.shape[0],
            sigma_m.shape[0],
            active.shape[0],
            basis.shape[0],
            mi.shape[0],
            ri.shape[0],
            f_out.shape[0],
            inl_pts.shape[0],
        )
        != n
        or basis.shape[1] != P - 2
        or mu.shape[0] != P
        or lam.shape[0] != P
        or lam.shape[1] != P
        or lim.shape[0] != P
        or p_out.shape[0] != P
    )
    for i in range(n):
        if mi[i] < 0 or mi[i] >= M or ri[i] < 0 or ri[i] >= R or ri[i] >= gate_m.shape[0]:
            bad = True
    if bad:
        return -1, 0, np.nan
    fit_single(points, init, prior, (2, huber, tukey), p_out, f_out)
    n_inl = 0
    for i in range(n):
        ok = active[i] and abs(f_out[i]) <= gate_m[ri[i]]
        inl_pts[i] = ok
        if ok:
            n_inl += 1
    inl[:, :] = False
    if n_inl < min_points:
        return n_inl, 0, np.nan
    if n_inl < n:
        start = p_out.copy()
        refit = (x, y, offset, sigma_m, inl_pts, basis)
        fit_single(refit, start, prior, (1, huber, tukey), p_out, f_out)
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


@kernel(SIGNATURES.get("predict_rows"), reference=predict_rows_numpy)
def predict_rows(params: np.ndarray, rows: RowLines, out: np.ndarray) -> None:
    """`predict_rows_numpy`, compiled."""
    offsets, gx0, gy0, gx1, gy1, g11, g01, g00, row_basis = rows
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


@kernel(SIGNATURES.get("predict_columns"), reference=predict_columns_numpy)
def predict_columns(
    params: np.ndarray, offsets: np.ndarray, lines: ScanLines, spacing_m: float, out: np.ndarray
) -> None:
    """`predict_columns_numpy`, compiled (the curvature basis inlined per crossing)."""
    g0, g1, gc = lines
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
                        basis_row(x_at, spacing_m, bs)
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


__all__ = [
    "FitPoints",
    "FitPrior",
    "GatedOut",
    "PickGate",
    "Robust",
    "RowLines",
    "ScanLines",
    "fit_batch",
    "fit_batch_numpy",
    "fit_single",
    "fit_single_numpy",
    "gated_fit",
    "gated_fit_numpy",
    "predict_columns",
    "predict_columns_numpy",
    "predict_rows",
    "predict_rows_numpy",
]
