"""The road fit, the column prediction and the curvature basis, compiled against their numpy
forms (`fit_kernels`, `lane_model_kernels`): predictions and basis equal bit for bit, the fit
within rounding (numpy sums the normal equations in another order)."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from system_pc.perception.camera_model import CameraModel
from system_pc.perception.fit import limits
from system_pc.perception.fit_kernels import (
    GatedOut,
    fit_batch,
    fit_batch_numpy,
    gated_fit,
    gated_fit_numpy,
    predict_columns,
    predict_columns_numpy,
    predict_rows,
    predict_rows_numpy,
)
from system_pc.perception.lane_model import CurvatureProfile, LaneGeometry
from system_pc.perception.lane_model_kernels import curvature_basis, curvature_basis_numpy

PROFILE = CurvatureProfile()
OFFSETS = LaneGeometry().offsets_m


def road_points(rng: np.random.Generator, n: int, outliers: float = 0.0) -> tuple[np.ndarray, ...]:
    """Points on the three marks of a random road, with noise and some gross outliers."""
    truth = np.concatenate(
        [
            [rng.uniform(-1.0, 1.0), rng.uniform(-0.1, 0.1)],
            rng.uniform(-0.02, 0.02, PROFILE.n_knots),
        ]
    )
    mark = rng.integers(0, 3, n)
    x = rng.uniform(3.0, 22.0, n)
    k = np.sum(PROFILE.basis(x) * truth[2:], axis=-1)
    y = OFFSETS[mark] - truth[0] - truth[1] * x + k * x * x / 2.0 + rng.normal(0.0, 0.02, n)
    y[rng.random(n) < outliers] += rng.uniform(-2.0, 2.0)
    return x, y, OFFSETS[mark], np.full(n, 0.05), mark


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 2**32 - 1), st.integers(6, 40), st.integers(1, 5), st.integers(1, 6))
def test_the_batched_fit_equals_the_numpy_form_within_rounding(
    seed: int, n: int, H: int, iterations: int
) -> None:
    rng = np.random.default_rng(seed)
    x, y, o, s, _ = road_points(rng, n, outliers=0.1)
    active = rng.random((H, n)) < 0.9
    init = np.zeros((H, PROFILE.n_params))
    init[:, 0] = rng.uniform(-0.5, 0.5, H)
    points = (
        x[None].copy(),
        y[None].copy(),
        o[None].copy(),
        s[None].copy(),
        active,
        PROFILE.basis(x)[None].copy(),
    )
    mu, lam = PROFILE.prior(0.0, 0.05, 0.036, 0.01)
    prior = (mu, lam, limits(PROFILE.n_params))
    robust = (iterations, 2.0, 4.5)
    got, ref = np.empty((H, PROFILE.n_params)), np.empty((H, PROFILE.n_params))
    f_got, f_ref = np.empty((H, n)), np.empty((H, n))
    fit_batch(points, init, prior, robust, got, f_got)
    fit_batch_numpy(points, init, prior, robust, ref, f_ref)
    # robust weights amplify the normal equations' rounding a little over the iterations
    np.testing.assert_allclose(got, ref, rtol=1e-6, atol=1e-9)
    np.testing.assert_allclose(f_got, f_ref, rtol=1e-6, atol=1e-9)


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 2**32 - 1), st.integers(4, 40), st.floats(0.0, 0.5))
def test_the_gated_fit_equals_the_numpy_form(seed: int, n: int, outliers: float) -> None:
    rng = np.random.default_rng(seed)
    x, y, o, s, mark = road_points(rng, n, outliers)
    row = rng.integers(0, 12, n)
    points = (x, y, o, s, np.ones(n, dtype=bool), PROFILE.basis(x))
    mu, lam = PROFILE.prior(0.0, 0.05, 0.036, 0.01)
    prior = (mu, lam, limits(PROFILE.n_params))
    gate = (mark, row, np.full(12, 0.1), 5)

    def out() -> GatedOut:
        return (
            np.empty(PROFILE.n_params),
            np.empty(n),
            np.empty(n, dtype=bool),
            np.empty((3, 12), dtype=bool),
        )

    got, ref = out(), out()
    counts = gated_fit(points, np.zeros(PROFILE.n_params), prior, (0, 2.0, 4.5), gate, got)
    want = gated_fit_numpy(points, np.zeros(PROFILE.n_params), prior, (0, 2.0, 4.5), gate, ref)
    assert counts[:2] == want[:2]
    np.testing.assert_array_equal(got[2], ref[2])
    np.testing.assert_array_equal(got[3], ref[3])
    np.testing.assert_allclose(got[0], ref[0], rtol=1e-6, atol=1e-9)
    np.testing.assert_allclose(counts[2], want[2], rtol=1e-6)
    bad = (mark, np.full(n, 12), gate[2], gate[3])  # a row outside the gate and the inliers
    assert gated_fit(points, np.zeros(PROFILE.n_params), prior, (0, 2.0, 4.5), bad, out())[0] == -1
    assert (
        gated_fit_numpy(points, np.zeros(PROFILE.n_params), prior, (0, 2.0, 4.5), bad, out())[0]
        == -1
    )


@settings(max_examples=40, deadline=None)
@given(
    st.integers(0, 2**32 - 1),
    st.sampled_from([0.0, 4.0]),
    st.sampled_from([0.0, 0.4]),
    st.sampled_from([1, 5, 9]),
)
def test_predictions_equal_the_numpy_forms(
    seed: int, yaw_deg: float, homography: float, knots: int
) -> None:
    """Both predictions, with and without yaw (rows not at one distance) and homography."""
    rng = np.random.default_rng(seed)
    profile = CurvatureProfile(6.0, knots)
    cam = CameraModel(yaw_deg=yaw_deg)
    v = np.linspace(140.0, 230.0, 12)
    g0, g1, gc = cam.row_ground(v)
    gc = gc + homography * rng.uniform(0.0, 1e-3, gc.shape)
    params = np.zeros((6, profile.n_params))
    params[:, 0] = rng.uniform(-3.0, 3.0, 6)
    params[:, 1] = rng.uniform(-0.3, 0.3, 6)
    params[:, 2:] = rng.uniform(-0.05, 0.05, (6, knots))
    lines = (np.ascontiguousarray(g0), np.ascontiguousarray(g1), np.ascontiguousarray(gc))
    got, ref = np.empty((6, 3, 12)), np.empty((6, 3, 12))
    predict_columns(params, OFFSETS, lines, profile.knot_spacing_m, got)
    predict_columns_numpy(params, OFFSETS, lines, profile.knot_spacing_m, ref)
    np.testing.assert_array_equal(got, ref)
    assert np.isfinite(got).any()
    if yaw_deg == 0.0 and homography == 0.0:
        gx0, gy0, gx1, gy1 = g0[:, 0].copy(), g0[:, 1].copy(), g1[:, 0].copy(), g1[:, 1].copy()
        rows = (
            OFFSETS,
            gx0,
            gy0,
            gx1,
            gy1,
            gx1 * gx1 + gy1 * gy1,
            gx0 * gx1 + gy0 * gy1,
            gx0 * gx0 + gy0 * gy0,
            profile.basis(gx0),
        )
        a, b = np.empty((3, 12)), np.empty((3, 12))
        predict_rows(params[0], rows, a)
        predict_rows_numpy(params[0], rows, b)
        np.testing.assert_array_equal(a, b)


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 2**32 - 1), st.integers(2, 12), st.floats(1.0, 20.0))
def test_the_curvature_basis_equals_the_numpy_form(seed: int, K: int, spacing: float) -> None:
    rng = np.random.default_rng(seed)
    x = rng.uniform(-1.0, 80.0, 200)
    x[:3] = [np.nan, 0.0, 1e-4]
    got, ref = np.empty((200, K)), np.empty((200, K))
    curvature_basis(x, spacing, got)
    curvature_basis_numpy(x, spacing, ref)
    np.testing.assert_array_equal(got, ref)
    assert np.isnan(got[0]).all() and np.isfinite(got[1:]).all()
