"""The road model behind the marks: curvature basis, mark equation, fit, column prediction,
Hough."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from system_pc.errors import PerceptionConfigError
from system_pc.perception.camera_model import CameraModel
from system_pc.perception.fit import fit_gated, fit_lane, fit_single, predict_columns, predict_rows
from system_pc.perception.hypotheses import HoughGrid, hough_hypotheses
from system_pc.perception.lane_model import CurvatureProfile, LaneGeometry, mark_distance

PROFILE = CurvatureProfile()
LANE = LaneGeometry()


def test_basis_matches_the_integral_of_a_piecewise_linear_curvature() -> None:
    knots = np.array([0.01, 0.02, -0.01, 0.0, 0.03])
    t_knots = np.arange(5) * PROFILE.knot_spacing_m
    for x in (0.5, 3.0, 6.0, 13.0, 20.0, 31.0):
        t = np.linspace(0.0, x, 20001)
        kappa = np.interp(t, t_knots, knots)
        y = np.trapezoid((x - t) * kappa, t)  # lateral displacement, small angles
        assert PROFILE.basis(np.array(x)) @ knots == pytest.approx(2 * y / x**2, abs=1e-8)
    assert PROFILE.basis(np.array([7.0])).sum() == pytest.approx(1.0)


def test_straight_road_mark_distance_is_the_lateral_distance() -> None:
    p = np.array([0.5, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0])  # vehicle 0.5 m left of the centreline
    # the centre mark (offset 0) is the line y = -0.5; a point at y = 0 is 0.5 m from it
    assert mark_distance(p, np.array(10.0), np.array(0.0), np.array(0.0)) == pytest.approx(-0.5)
    assert mark_distance(p, np.array(10.0), np.array(-0.5), np.array(0.0)) == pytest.approx(0.0)


def test_arc_is_exact() -> None:
    """On an arc of radius R the marks are circles; points on them have zero distance."""
    R, d, psi = 40.0, 0.7, 0.05
    p = np.array([d, psi] + [1.0 / R] * PROFILE.n_knots)
    # centre of curvature in the vehicle frame
    c = (R - d) * np.array([math.sin(psi), math.cos(psi)])
    for o in (2.925, 0.0, -2.925):
        ang = np.linspace(-0.3, 0.2, 7)
        pts = c[None, :] + (R - o) * np.stack([np.sin(ang), -np.cos(ang)], axis=1)
        f = mark_distance(p, pts[:, 0], pts[:, 1], np.full(len(ang), o))
        np.testing.assert_allclose(f, 0.0, atol=1e-9)


@settings(max_examples=30, deadline=None)
@given(
    d=st.floats(-2.0, 2.0),
    psi=st.floats(-0.15, 0.15),
    k0=st.floats(-0.04, 0.04),
    k1=st.floats(-0.04, 0.04),
)
def test_fit_recovers_the_parameters_from_predicted_columns(
    d: float, psi: float, k0: float, k1: float
) -> None:
    cam = CameraModel()
    v = np.arange(110, 200, 6) + 0.5
    g0, g1 = cam.row_line(v)
    knots = np.linspace(k0, k1, PROFILE.n_knots)
    truth = np.concatenate([[d, psi], knots])
    u = predict_columns(truth, LANE.offsets_m, g0, g1)
    ok = np.isfinite(u) & (u > 0) & (u < 320)
    if np.count_nonzero(ok) < 8:
        return
    x = g0[None, :, 0] + u * g1[None, :, 0]
    y = g0[None, :, 1] + u * g1[None, :, 1]
    o = np.broadcast_to(LANE.offsets_m[:, None], u.shape)
    prior = PROFILE.prior(knots, 0.001, 0.036, 0.01)  # a good prior: the fit must stay at the truth
    p, f, _ = fit_lane(
        np.where(ok, x, 0).ravel(),
        np.where(ok, y, 0).ravel(),
        o.ravel(),
        np.full(u.size, 0.02),
        np.zeros(PROFILE.n_params),
        prior,
        iterations=8,
        active=ok.ravel(),
    )
    assert abs(p[0] - d) < 0.01 and abs(p[1] - psi) < 0.002
    np.testing.assert_allclose(f[ok.ravel()], 0.0, atol=1e-3)
    # the lean single-hypothesis version agrees
    basis = PROFILE.basis(x[ok])
    p2, _ = fit_single(
        x[ok],
        y[ok],
        o[ok],
        np.full(int(ok.sum()), 0.02),
        basis,
        np.zeros(PROFILE.n_params),
        prior,
        iterations=8,
    )
    np.testing.assert_allclose(p2, p, atol=1e-6)


def test_predict_rows_equals_predict_columns_without_yaw() -> None:
    cam = CameraModel()
    v = np.arange(100, 200, 7) + 0.5
    g0, g1 = cam.row_line(v)
    p = np.array([0.4, -0.03, 0.01, 0.012, 0.02, 0.015, 0.0])
    a = predict_columns(p, LANE.offsets_m, g0, g1)
    b = predict_rows(p, LANE.offsets_m, g0, g1, PROFILE.basis(g0[:, 0]))
    np.testing.assert_allclose(a, b, atol=1e-9, equal_nan=True)


def test_fit_ignores_gross_outliers() -> None:
    cam = CameraModel()
    v = np.arange(110, 200, 6) + 0.5
    g0, g1 = cam.row_line(v)
    truth = np.array([0.3, 0.02, 0.0, 0.0, 0.0, 0.0, 0.0])
    u = predict_columns(truth, LANE.offsets_m, g0, g1)
    u[0, 3] += 40.0  # a wrong pick
    u[2, 7] -= 25.0
    ok = np.isfinite(u) & (u > 0) & (u < 320)
    x = g0[None, :, 0] + u * g1[None, :, 0]
    y = g0[None, :, 1] + u * g1[None, :, 1]
    o = np.broadcast_to(LANE.offsets_m[:, None], u.shape)
    prior = PROFILE.prior(0.0, 0.05, 0.036, 0.01)
    p, _, _ = fit_lane(
        np.where(ok, x, 0).ravel(),
        np.where(ok, y, 0).ravel(),
        o.ravel(),
        np.full(u.size, 0.02),
        np.zeros(7),
        prior,
        iterations=8,
        active=ok.ravel(),
    )
    assert abs(p[0] - 0.3) < 0.02 and abs(p[1] - 0.02) < 0.005


def test_hough_finds_the_pose_among_its_label_twins() -> None:
    cam = CameraModel()
    v = np.arange(110, 200, 6) + 0.5
    g0, g1 = cam.row_line(v)
    truth = np.array([-0.6, 0.05] + [0.01] * PROFILE.n_knots)
    u = predict_columns(truth, LANE.offsets_m, g0, g1)
    ok = np.isfinite(u) & (u > 0) & (u < 320)
    x = (g0[None, :, 0] + u * g1[None, :, 0])[ok]
    y = (g0[None, :, 1] + u * g1[None, :, 1])[ok]
    hyp = hough_hypotheses(x, y, np.ones(len(x)), LANE.offsets_m, HoughGrid(), n_peaks=3)
    assert hyp.shape[1] == PROFILE.n_params
    # Points 4-15 m ahead leave a ridge of near-equivalent (d, psi, kappa) cells; the peak lies
    # on it (the refinement settles it): its marks run close to the true ones, while a label
    # twin (the same lines called by their neighbour's name) is a lane width away
    best = predict_columns(hyp[0], LANE.offsets_m, g0, g1)
    close = np.abs(best - u)[ok] < 8.0
    assert np.mean(close) > 0.8
    twin = hyp[0].copy()
    twin[0] += LANE.spacing_m
    assert np.nanmedian(np.abs(predict_columns(twin, LANE.offsets_m, g0, g1) - u)[ok]) > 20.0


def test_config_errors() -> None:
    with pytest.raises(PerceptionConfigError, match="lane_width_m"):
        LaneGeometry(lane_width_m=0.2)
    with pytest.raises(PerceptionConfigError, match="mark_width_m"):
        LaneGeometry(mark_width_m=2.0)
    with pytest.raises(PerceptionConfigError, match="unknown"):
        LaneGeometry.from_mapping({"lanes": 2})
    with pytest.raises(PerceptionConfigError):
        CurvatureProfile(n_knots=0)
    assert LaneGeometry().spacing_m == pytest.approx(2.925)


def test_fit_lane_takes_read_only_broadcast_inputs_and_inactive_garbage() -> None:
    """As the full search passes them: broadcast (read-only) sigmas, one set of points for several
    hypotheses, and inactive points whose coordinates are garbage (a residual, no weight)."""
    x = np.linspace(5.0, 20.0, 24)
    y = np.full(24, 0.3)
    sig = np.broadcast_to(np.float64(0.03), (24,))
    assert not sig.flags.writeable
    prior = PROFILE.prior(0.0, 0.05, 0.036, 0.01)
    act = np.ones((2, 24), dtype=bool)
    act[1, ::3] = False
    xs = np.broadcast_to(x, (2, 24)).copy()
    xs[1, ::3] = 1e6  # garbage where inactive
    p, f, z = fit_lane(
        xs, y, np.zeros((2, 24)), sig, np.zeros((2, PROFILE.n_params)), prior, active=act
    )
    assert p.shape == (2, PROFILE.n_params)
    np.testing.assert_allclose(p[:, 0], -0.3, atol=1e-6)  # both fits put the mark 0.3 m to the left
    np.testing.assert_allclose(p[0], p[1], atol=1e-6)
    assert np.all(np.isfinite(f[1, 1::3])) and np.allclose(z, f / 0.03)


@settings(max_examples=40, deadline=None)
@given(
    st.floats(-1.0, 1.0),
    st.floats(-0.1, 0.1),
    st.floats(-0.02, 0.02),
    st.floats(-0.02, 0.02),
    st.floats(-3.0, 3.0),
)
def test_predicted_columns_lie_on_their_mark_with_a_yawed_camera(
    d: float, psi: float, k0: float, k1: float, yaw_deg: float
) -> None:
    """On rows that are not lines of constant distance (a yawed camera's, with a homography
    term), the predicted column's ground point is on the mark: the mark equation is ~0 there."""
    rows = np.arange(110, 200, 9) + 0.5
    cam = CameraModel(yaw_deg=yaw_deg)
    g0, g1, gc = cam.row_ground(rows)
    params = np.concatenate([[d, psi], np.linspace(k0, k1, PROFILE.n_knots)])
    u = predict_columns(params, LANE.offsets_m, g0, g1, PROFILE, gc)
    ok = np.isfinite(u)
    assert ok.sum() >= 10
    den = 1.0 + gc[None, :] * u
    x = (g0[None, :, 0] + u * g1[None, :, 0]) / den
    y = (g0[None, :, 1] + u * g1[None, :, 1]) / den
    o = np.broadcast_to(LANE.offsets_m[:, None], u.shape)
    f = mark_distance(params, x[ok], y[ok], o[ok], PROFILE)
    np.testing.assert_allclose(f, 0.0, atol=2e-3)


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 2**16), n_outliers=st.integers(0, 6))
def test_gated_fit_is_fit_gate_refit(seed: int, n_outliers: int) -> None:
    """`fit_gated` = fit_single on all points, the row gate, fit_single on the inliers: the same
    parameters bit for bit, the inliers flagged per point and per (mark, row), their RMS."""
    rng = np.random.default_rng(seed)
    M, R = 3, 12
    mark, row = (a.ravel() for a in np.meshgrid(np.arange(M), np.arange(R), indexing="ij"))
    keep = rng.random(M * R) < 0.8
    mark, row = mark[keep].astype(np.int64), row[keep].astype(np.int64)
    dist = 4.0 + 2.5 * row.astype(float)
    x = dist
    truth = np.array([0.3, 0.02, 0.004, 0.006, 0.008, 0.005, 0.0])
    y = (
        LANE.offsets_m[mark]
        - truth[0]
        - truth[1] * x
        + 0.5 * 0.005 * x**2
        + rng.normal(0.0, 0.02, len(x))
    )
    bad = rng.choice(len(x), size=min(n_outliers, len(x)), replace=False)
    y[bad] += rng.choice([-1.0, 1.0], size=len(bad)) * rng.uniform(
        0.8, 1.6, size=len(bad)
    )  # a neighbouring mark
    offs, sig = LANE.offsets_m[mark], np.full(len(x), 0.03)
    basis = PROFILE.basis(x)
    prior = PROFILE.prior(0.0, 0.005, 0.036, 0.01)
    gate = np.full(R, 0.35)
    inl = np.empty((M, R), dtype=bool)
    p, f, flags, n_inl, n_rows, rms = fit_gated(
        x,
        y,
        offs,
        sig,
        basis,
        np.zeros(PROFILE.n_params),
        prior,
        gate,
        mark,
        row,
        inl,
        min_points=6,
    )
    p1, f1 = fit_single(x, y, offs, sig, basis, np.zeros(PROFILE.n_params), prior, iterations=2)
    want = np.abs(f1) <= gate[row]
    assert np.array_equal(flags, want) and n_inl == int(want.sum())
    assert len(bad) == 0 or not want[bad].all()  # the gate removed outliers
    if n_inl < 6:
        return
    if not want.all():
        p1, f1 = fit_single(
            x[want], y[want], offs[want], sig[want], basis[want], p1, prior, iterations=1
        )
    else:
        f1 = f1[want]
    assert np.array_equal(p, p1)
    np.testing.assert_array_equal(f[flags], f1)
    expected = np.zeros((M, R), dtype=bool)
    expected[mark[want], row[want]] = True
    assert np.array_equal(inl, expected) and n_rows == int(expected.any(axis=0).sum())
    w = 1.0 / sig[want] ** 2
    assert rms == pytest.approx(math.sqrt(float(np.sum(w * f1 * f1)) / float(np.sum(w))), rel=1e-12)


def test_gated_fit_refuses_indices_outside_its_arrays() -> None:
    """The kernel indexes the gate and the (M, R) flags by each point's row and mark unchecked:
    a row beyond them, or arrays of different lengths, are a ValueError, not a wild write."""
    n = 30
    x = np.linspace(4.0, 30.0, n)
    y = np.zeros(n)
    offs, sig = np.zeros(n), np.full(n, 0.03)
    basis = PROFILE.basis(x)
    prior = PROFILE.prior(0.0, 0.005, 0.036, 0.01)
    mark, row = np.zeros(n, dtype=np.int64), np.arange(n, dtype=np.int64) % 12
    with pytest.raises(ValueError, match="outside"):
        fit_gated(
            x,
            y,
            offs,
            sig,
            basis,
            np.zeros(PROFILE.n_params),
            prior,
            np.full(4, 0.35),
            mark,
            row,
            np.empty((3, 4), dtype=bool),
            min_points=6,
        )
    with pytest.raises(ValueError):
        fit_gated(
            x,
            y[:-1],
            offs,
            sig,
            basis,
            np.zeros(PROFILE.n_params),
            prior,
            np.full(12, 0.35),
            mark,
            row,
            np.empty((3, 12), dtype=bool),
            min_points=6,
        )
    *_, n_inl, n_rows, _ = fit_gated(
        x,
        y,
        offs,
        sig,
        basis,
        np.zeros(PROFILE.n_params),
        prior,
        np.full(12, 0.35),
        mark,
        row,
        np.empty((3, 12), dtype=bool),
        min_points=6,
    )
    assert n_inl == n and n_rows == 12
