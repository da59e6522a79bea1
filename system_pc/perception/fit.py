"""The road-model fit and the prediction of every mark's column on every scan row.

`fit_lane` fits the road parameters (d, psi, curvature knots; `lane_model`) to mark points,
robustly and for many hypotheses at once (the full search); `fit_gated` is the guided search's
fit, gate and refit of one hypothesis. `predict_columns` says where each mark crosses each scan
row for given parameters (`RowPredictor` the same, faster, for rows at one distance each). The
arithmetic is in `fit_kernels`, compiled, beside its numpy forms.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from system_pc.perception import fit_kernels
from system_pc.perception.fit_kernels import (
    FitPrior,
)
from system_pc.perception.kernel_args import kernel_array
from system_pc.perception.lane_model import (
    CURVATURE_LIMIT_1PM,
    DEFAULT_PROFILE,
    PARAM_LIMITS_DPSI,
    CurvatureProfile,
)

FloatArray = NDArray[np.float64]

_LIMITS: dict[int, FloatArray] = {}


def limits(n_params: int) -> FloatArray:
    """|d|, |psi| and |kappa_j| limits of a parameter vector of length ``n_params`` (cached)."""
    lim = _LIMITS.get(n_params)
    if lim is None:
        lim = _LIMITS[n_params] = np.concatenate(
            [PARAM_LIMITS_DPSI, np.full(n_params - 2, CURVATURE_LIMIT_1PM)]
        )
    return lim


def _prior(prior: tuple[FloatArray, FloatArray], n_params: int) -> FitPrior:
    mu, lam = prior
    return (kernel_array(mu), kernel_array(lam), limits(n_params))


def fit_lane(
    x: FloatArray,
    y: FloatArray,
    offset: FloatArray,
    sigma_m: FloatArray,
    init: FloatArray,
    prior: tuple[FloatArray, FloatArray],
    *,
    profile: CurvatureProfile = DEFAULT_PROFILE,
    iterations: int = 4,
    huber: float = 2.0,
    tukey: float = 4.5,
    active: NDArray[np.bool_] | None = None,
    basis: FloatArray | None = None,
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Robust Gauss-Newton (MAP) fit of the road parameters, batched over hypotheses.

    Points have shape (H, N) or (N,) (x, y, offset of the mark each point is assigned to,
    sigma = its lateral uncertainty [m]); ``init`` (H, P) or (P,); ``prior`` = (mean, precision)
    from `CurvatureProfile.prior`. ``active`` masks the points taking part. The first half of
    the iterations uses Huber weights (threshold ``huber`` sigmas), which converge from a rough
    start; the rest Tukey's biweight (zero weight beyond ``tukey`` sigmas), which ignores gross
    outliers completely — a far scan row has such leverage on the curvature that even a bounded
    pull bends the fit.

    Returns (params, distance f of every point, normalised residual f / sigma). All hypotheses
    are fitted in one compiled call (`fit_kernels.fit_batch`).
    """
    single = np.ndim(init) == 1
    p0 = np.atleast_2d(np.asarray(init, dtype=np.float64))
    X = np.atleast_2d(np.asarray(x, dtype=np.float64))
    Y = np.atleast_2d(np.asarray(y, dtype=np.float64))
    Off = np.atleast_2d(np.asarray(offset, dtype=np.float64))
    S = np.atleast_2d(np.asarray(sigma_m, dtype=np.float64))
    H, N = np.broadcast_shapes(p0.shape[:1] + (1,), X.shape, Y.shape, Off.shape, S.shape)
    K = profile.n_knots
    if basis is None:
        bs = profile.basis(X)
    else:
        bs = np.asarray(basis, dtype=np.float64).reshape(X.shape + (K,))
    if active is None:
        act = np.ones((1, N), dtype=bool)
    else:
        act = np.atleast_2d(np.asarray(active, dtype=bool))
    H = max(H, act.shape[0])
    p = np.empty((H, profile.n_params))
    f = np.empty((H, N))

    def rows(a: np.ndarray, *tail: int) -> np.ndarray:
        """``a`` (H or 1, N, ...) as the kernel takes it (a copy only where it broadcasts on N)."""
        if a.shape[1] != N:
            a = np.broadcast_to(a, (a.shape[0], N, *tail))
        return kernel_array(a, a.dtype)

    points = (rows(X), rows(Y), rows(Off), rows(S), rows(act), rows(bs, K))
    robust = (int(iterations), float(huber), float(tukey))
    fit_kernels.fit_batch(points, kernel_array(p0), _prior(prior, profile.n_params), robust, p, f)
    z = f / S
    if single:
        return p[0], f[0], z[0]
    return p, f, z


def fit_single(
    x: FloatArray,
    y: FloatArray,
    offset: FloatArray,
    sigma_m: FloatArray,
    basis: FloatArray,
    init: FloatArray,
    prior: tuple[FloatArray, FloatArray],
    *,
    iterations: int = 3,
    huber: float = 2.0,
    tukey: float = 4.5,
) -> tuple[FloatArray, FloatArray]:
    """`fit_lane` for one hypothesis over all given points (1-D arrays): (params, f).

    The plain fit (`fit_kernels.fit_single`); the guided search fits through `fit_gated`."""
    p = np.empty(len(init))
    f = np.empty(len(x))
    k = kernel_array
    points = (k(x), k(y), k(offset), k(sigma_m), np.ones(len(x), dtype=bool), k(basis))
    robust = (int(iterations), float(huber), float(tukey))
    fit_kernels.fit_single(points, k(init), _prior(prior, len(p)), robust, p, f)
    return p, f


def fit_gated(
    x: FloatArray,
    y: FloatArray,
    offset: FloatArray,
    sigma_m: FloatArray,
    basis: FloatArray,
    init: FloatArray,
    prior: tuple[FloatArray, FloatArray],
    gate_m: FloatArray,
    mark: NDArray[np.int64],
    row: NDArray[np.int64],
    inliers: NDArray[np.bool_],
    *,
    min_points: int,
    huber: float = 2.0,
    tukey: float = 4.5,
) -> tuple[FloatArray, FloatArray, NDArray[np.bool_], int, int, float]:
    """The guided search's gated fit (`fit_kernels.gated_fit`): `fit_single` over all points (2
    iterations), the gate ``gate_m[row]``, a 1-iteration refit on the inliers when any fell out.

    ``inliers`` (M, R) is filled with the inlier picks. Returns (params, residuals of every
    point, inlier flag per point, inliers, rows with an inlier, weighted residual RMS of the
    inliers [m]); with fewer than ``min_points`` inliers the fit stops after the gate.
    `ValueError` when the arrays do not fit together (the kernel checks, then indexes unchecked).
    """
    n = len(x)
    out = (np.empty(len(init)), np.empty(n), np.empty(n, dtype=bool), inliers)
    k = kernel_array
    points = (k(x), k(y), k(offset), k(sigma_m), np.ones(n, dtype=bool), k(basis))
    gate = (k(mark, np.int64), k(row, np.int64), k(gate_m), int(min_points))
    robust = (0, float(huber), float(tukey))
    n_inl, n_rows, rms = fit_kernels.gated_fit(
        points, k(init), _prior(prior, len(init)), robust, gate, out
    )
    if n_inl < 0:
        raise ValueError(
            "fit_gated: point arrays of different lengths, a basis / prior that does not fit init, "
            f"or a mark / row index outside inliers {inliers.shape} or gate_m ({len(gate_m)})"
        )
    params, residual, inlier_points, _ = out
    return params, residual, inlier_points, int(n_inl), int(n_rows), float(rms)


def predict_columns(
    params: FloatArray,
    offsets: FloatArray,
    g0: FloatArray,
    g1: FloatArray,
    profile: CurvatureProfile = DEFAULT_PROFILE,
    gc: FloatArray | None = None,
) -> FloatArray:
    """Image column of every mark on every scan row: shape (..., M, R) for params (..., P).

    ``g0``, ``g1`` (R, 2) are the scan rows' ground lines (`CameraModel.row_line`); offsets (M,).
    With the row's effective curvature fixed, f is quadratic in u along the row; the curvature
    is taken at the distance where the mark crosses the row (one refinement from the row's
    centre: exact for a camera without yaw, whose rows are lines of constant distance).
    NaN where the mark curve does not cross the row's ground line (`fit_kernels.predict_columns`).
    """
    p = np.asarray(params, dtype=np.float64)
    flat = kernel_array(p.reshape(-1, p.shape[-1]))
    offs = kernel_array(offsets)
    out = np.empty((flat.shape[0], len(offs), len(g0)))
    c = np.zeros(len(g0)) if gc is None else kernel_array(gc)
    lines = (kernel_array(g0), kernel_array(g1), c)
    fit_kernels.predict_columns(flat, offs, lines, float(profile.knot_spacing_m), out)
    return out.reshape(p.shape[:-1] + out.shape[1:])


class RowPredictor:
    """`predict_columns` of one hypothesis for fixed scan rows at one distance each (a camera
    without yaw or homography) and fixed marks, with the rows' constant terms computed once (the
    guided search predicts every frame; `fit_kernels.predict_rows`)."""

    def __init__(
        self, offsets: FloatArray, g0: FloatArray, g1: FloatArray, row_basis: FloatArray
    ) -> None:
        gx0, gy0 = g0[:, 0].copy(), g0[:, 1].copy()
        gx1, gy1 = g1[:, 0].copy(), g1[:, 1].copy()
        self.rows = (
            np.ascontiguousarray(offsets, dtype=np.float64),
            gx0,
            gy0,
            gx1,
            gy1,
            gx1 * gx1 + gy1 * gy1,
            gx0 * gx1 + gy0 * gy1,
            gx0 * gx0 + gy0 * gy0,
            np.ascontiguousarray(row_basis, dtype=np.float64),
        )
        self.shape = (len(offsets), len(gx0))

    def predict(self, params: FloatArray) -> FloatArray:
        """Column of every mark on every row, (M, R); NaN where the mark does not cross the row."""
        out = np.empty(self.shape)
        fit_kernels.predict_rows(kernel_array(params), self.rows, out)
        return out


def predict_rows(
    params: FloatArray, offsets: FloatArray, g0: FloatArray, g1: FloatArray, row_basis: FloatArray
) -> FloatArray:
    """`predict_columns` for one hypothesis when every row lies at one distance: the effective
    curvature is one number per row, ``row_basis @ knots``. Shape (M, R)."""
    return RowPredictor(offsets, g0, g1, row_basis).predict(params)


__all__ = [
    "RowPredictor",
    "fit_gated",
    "fit_lane",
    "fit_single",
    "limits",
    "predict_columns",
    "predict_rows",
]
