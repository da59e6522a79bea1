"""The curvature basis of the lane model (`lane_model.CurvatureProfile.basis`), compiled.

The weight of knot j's curvature in the effective curvature at distance x is 2/x^2 times the
double integral of its hat function (the first a half hat from 0, the last a ramp, then flat),
with r3(a) = max(x - a, 0)^3. The full search evaluates it for every candidate a few times a
frame; the kernel pays there (`docs/decisions.md`). `curvature_basis_numpy` is the
readable form and the kernel's reference; `basis_row` is the scalar form the column prediction
inlines.
"""

from __future__ import annotations

import math

import numpy as np

from common.jit import helper, kernel


def curvature_basis_numpy(x: np.ndarray, spacing_m: float, out: np.ndarray) -> None:
    """The K >= 2 knot weights at the distances ``x`` (n,) [m] into ``out`` (n, K); a NaN
    distance gives a row of NaN, distances below 1 mm count as 1 mm."""
    K = out.shape[1]
    dlt = spacing_m
    xx = np.maximum(x, 1e-3)[:, None]
    t = np.arange(K, dtype=np.float64) * dlt

    def r3(a: np.ndarray | float) -> np.ndarray:
        return np.power(np.maximum(xx - a, 0.0), 3.0)

    b = (r3(t - dlt) - 2.0 * r3(t) + r3(t + dlt)) / (6.0 * dlt)
    x0 = xx[:, 0]
    b[:, 0] = (
        dlt * (x0 * x0) / 2.0
        - np.power(x0, 3.0) / 6.0
        + np.power(np.maximum(x0 - dlt, 0.0), 3.0) / 6.0
    ) / dlt
    t_last = (K - 1) * dlt
    b[:, K - 1] = (
        np.power(np.maximum(x0 - (t_last - dlt), 0.0), 3.0)
        - np.power(np.maximum(x0 - t_last, 0.0), 3.0)
    ) / (6.0 * dlt)
    out[:] = 2.0 * b / (xx * xx)


@helper()
def basis_row(xi: float, dlt: float, out: np.ndarray) -> None:
    """The K >= 2 knot weights at one distance xi [m] into ``out`` (K,), as
    `curvature_basis_numpy`."""
    K = out.shape[0]
    if np.isnan(xi):
        out[:] = np.nan
        return
    xx = max(xi, 1e-3)
    t_last = (K - 1) * dlt
    for j in range(1, K - 1):
        t = j * dlt
        out[j] = (
            math.pow(max(xx - (t - dlt), 0.0), 3.0)
            - 2.0 * math.pow(max(xx - t, 0.0), 3.0)
            + math.pow(max(xx - (t + dlt), 0.0), 3.0)
        ) / (6.0 * dlt)
    out[0] = (
        dlt * xx**2 / 2.0 - math.pow(xx, 3.0) / 6.0 + math.pow(max(xx - dlt, 0.0), 3.0) / 6.0
    ) / dlt
    out[K - 1] = (
        math.pow(max(xx - (t_last - dlt), 0.0), 3.0) - math.pow(max(xx - t_last, 0.0), 3.0)
    ) / (6.0 * dlt)
    for j in range(K):
        out[j] = 2.0 * out[j] / (xx * xx)


@kernel("void(float64[::1], float64, float64[:, ::1])", reference=curvature_basis_numpy)
def curvature_basis(x: np.ndarray, spacing_m: float, out: np.ndarray) -> None:
    """`curvature_basis_numpy`, compiled: the knot weights at the distances ``x`` (n,) into
    ``out`` (n, K)."""
    for i in range(x.shape[0]):
        basis_row(x[i], spacing_m, out[i])


__all__ = ["curvature_basis_numpy", "basis_row", "curvature_basis"]
