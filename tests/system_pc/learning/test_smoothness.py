"""Smoothness (§6.2): the batched smoother against scipy, its invariants, hand checks."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp
from scipy.interpolate import make_smoothing_spline

from system_pc.errors import ConfigError
from system_pc.learning.smoothness import (
    DEFAULT_LAM,
    SmoothnessConfig,
    SmoothnessTracker,
    penalty_matrix,
    smoothness,
    smoothness_per_state,
    spline_q,
)

X = np.arange(11.0)
ACTIONS = 11

q_rows = hnp.arrays(
    np.float64,
    st.tuples(st.integers(1, 6), st.just(ACTIONS)),
    elements=st.floats(-100.0, 100.0, allow_nan=False),
)
lams = st.sampled_from([0.01, 0.1, 1.0, 10.0])


def _counts(shape: tuple[int, ...], value: int = 5) -> np.ndarray:
    return np.full(shape, value, dtype=np.int64)


# ---------------------------------------------------------------- against scipy


def test_matches_scipy_make_smoothing_spline_on_random_rows() -> None:
    rng = np.random.default_rng(0)
    n = 60
    q = rng.normal(scale=3.0, size=(n, ACTIONS)) + rng.normal(size=(n, 1)) * 10
    counts = rng.integers(0, 40, size=(n, ACTIONS))
    min_count = 5
    for lam in (0.01, 0.1, 1.0, 10.0):
        ours = spline_q(q, counts, lam, min_count)
        checked = 0
        for i in range(n):
            vis = counts[i] >= min_count
            if vis.sum() < 5:
                assert np.all(np.isnan(ours[i]))
                continue
            w = np.maximum(counts[i, vis], 1).astype(float)
            w /= w.mean()
            ref = make_smoothing_spline(X[vis], q[i, vis], w=w, lam=lam)(X[vis])
            assert np.allclose(ours[i, vis], ref, rtol=1e-9, atol=1e-9), (lam, i)
            assert np.all(np.isnan(ours[i, ~vis]))
            checked += 1
        assert checked > n // 2


def test_all_visible_uniform_weights_match_scipy_batched() -> None:
    rng = np.random.default_rng(1)
    q = rng.normal(size=(20, ACTIONS))
    ours = spline_q(q, _counts(q.shape), 0.3, 1)
    ref = make_smoothing_spline(X, q.T, lam=0.3)(X).T
    assert np.allclose(ours, ref, rtol=1e-10, atol=1e-10)


def test_penalty_is_integral_of_second_derivative_squared() -> None:
    k = penalty_matrix(ACTIONS)
    assert np.allclose(k, k.T)
    # lines have no curvature
    for f in (np.ones(ACTIONS), X):
        assert abs(f @ k @ f) < 1e-9
    # a 'hat' at an interior knot: the natural interpolating spline's energy, via scipy
    f = np.zeros(ACTIONS)
    f[5] = 1.0
    spl = make_smoothing_spline(X, f, lam=1e-12)
    grid = np.linspace(0, 10, 20001)
    energy = np.trapezoid(spl.derivative(2)(grid) ** 2, grid)
    assert f @ k @ f == pytest.approx(energy, rel=1e-3)
    with pytest.raises(ValueError):
        penalty_matrix(2)


# ---------------------------------------------------------------- properties (hypothesis)


@settings(max_examples=60, deadline=None)
@given(q=q_rows, lam=lams, counts_seed=st.integers(0, 2**31))
def test_smoothness_is_non_negative(q: np.ndarray, lam: float, counts_seed: int) -> None:
    counts = np.random.default_rng(counts_seed).integers(0, 20, size=q.shape)
    assert smoothness(q, counts, lam, 3) >= 0.0


@settings(max_examples=60, deadline=None)
@given(
    slope=hnp.arrays(np.float64, st.integers(1, 6), elements=st.floats(-50, 50)),
    lam=lams,
    counts_seed=st.integers(0, 2**31),
)
def test_a_line_in_the_action_is_reproduced_exactly(
    slope: np.ndarray, lam: float, counts_seed: int
) -> None:
    g = np.random.default_rng(counts_seed)
    intercept = g.uniform(-100, 100, size=(slope.size, 1))
    q = intercept + slope[:, None] * X[None, :]
    counts = g.integers(1, 50, size=q.shape)
    scale = float(np.sum(q * q)) + 1.0
    assert smoothness(q, counts, lam, 1) <= 1e-9 * scale
    fit = spline_q(q, counts, lam, 1)
    assert np.allclose(fit, q, rtol=1e-9, atol=1e-9 * np.sqrt(scale))


@settings(max_examples=60, deadline=None)
@given(
    q=q_rows,
    consts=hnp.arrays(np.float64, 6, elements=st.floats(-1e3, 1e3)),
    lam=lams,
    counts_seed=st.integers(0, 2**31),
)
def test_adding_a_constant_per_state_changes_nothing(
    q: np.ndarray, consts: np.ndarray, lam: float, counts_seed: int
) -> None:
    counts = np.random.default_rng(counts_seed).integers(0, 20, size=q.shape)
    shifted = q + consts[: q.shape[0], None]
    assert smoothness(shifted, counts, lam, 2) == pytest.approx(
        smoothness(q, counts, lam, 2), rel=1e-7, abs=1e-8
    )


@settings(max_examples=60, deadline=None)
@given(q=q_rows, lam=lams, noise_seed=st.integers(0, 2**31))
def test_smoothness_grows_with_added_noise(q: np.ndarray, lam: float, noise_seed: int) -> None:
    g = np.random.default_rng(noise_seed)
    counts = g.integers(1, 20, size=q.shape)
    noise = g.normal(size=q.shape)
    base = smoothness(q, counts, lam, 1)
    s_noise = smoothness(noise, counts, lam, 1)
    assert s_noise > 0.0  # random noise is never a line
    # Smoothness is a quadratic form, so +/- noise on average adds exactly t^2 S(noise):
    previous = base
    for t in (0.5, 1.0, 2.0, 4.0):
        mean_pm = 0.5 * (
            smoothness(q + t * noise, counts, lam, 1) + smoothness(q - t * noise, counts, lam, 1)
        )
        assert mean_pm == pytest.approx(base + t * t * s_noise, rel=1e-6, abs=1e-8)
        assert mean_pm > previous
        previous = mean_pm


def test_noise_on_a_smooth_row_raises_smoothness_strictly_with_its_size() -> None:
    g = np.random.default_rng(3)
    line = np.tile(2.0 + 0.5 * X, (50, 1))
    counts = _counts(line.shape)
    noise = g.normal(size=line.shape)
    values = [smoothness(line + s * noise, counts, DEFAULT_LAM, 1) for s in (0.0, 0.1, 0.3, 1.0)]
    assert values[0] < 1e-20
    assert values[0] < values[1] < values[2] < values[3]
    assert values[3] == pytest.approx(100 * values[1], rel=1e-9)  # exactly quadratic in size


# ---------------------------------------------------------------- hand checks


def test_quadratic_is_not_reproduced_but_far_below_noise() -> None:
    """A cubic smoothing spline only reproduces lines: a parabola (Q peaked at the centre
    action, the converged shape of task (a)) leaves a small residual near the end actions."""
    parabola = -((X - 5.0) ** 2)[None, :]  # spans 25 units of Q
    s_quad = smoothness(parabola, _counts(parabola.shape), DEFAULT_LAM, 1)
    assert 0.05 < s_quad < 0.2  # 0.113 with lam = 0.1, see the module docstring
    resid = parabola[0] - spline_q(parabola, _counts(parabola.shape), DEFAULT_LAM, 1)[0]
    assert np.argmax(np.abs(resid)) in (0, 10)  # bent at the natural ends
    noise = np.random.default_rng(0).normal(size=(2000, ACTIONS))
    s_noise = smoothness_per_state(noise, _counts(noise.shape), DEFAULT_LAM, 1).mean()
    assert s_noise == pytest.approx(2.2, rel=0.1)
    assert s_quad < 0.1 * s_noise


def test_lam_zero_interpolates_and_huge_lam_gives_the_weighted_line_fit() -> None:
    g = np.random.default_rng(5)
    q = g.normal(size=(4, ACTIONS))
    counts = g.integers(1, 30, size=q.shape)
    assert smoothness(q, counts, 0.0, 1) == 0.0
    s = smoothness_per_state(q, counts, 1e9, 1)
    for i in range(4):
        w = counts[i] / counts[i].mean()
        coef = np.polyfit(X, q[i], 1, w=np.sqrt(w))  # polyfit weights multiply residuals
        line_resid = np.sum((q[i] - np.polyval(coef, X)) ** 2)
        assert s[i] == pytest.approx(line_resid, rel=1e-5)


def test_counts_weight_the_fit() -> None:
    q = np.zeros((2, ACTIONS))
    q[:, 5] = 10.0  # one outlier action
    counts = _counts(q.shape, 10)
    counts[0, 5] = 1  # rarely updated outlier: the spline ignores it more
    counts[1, 5] = 100  # well confirmed: the spline follows it
    fit = spline_q(q, counts, 1.0, 1)
    assert abs(q[0, 5] - fit[0, 5]) > abs(q[1, 5] - fit[1, 5])


def test_hidden_values_are_excluded_from_fit_and_sum() -> None:
    g = np.random.default_rng(8)
    q = g.normal(size=(3, ACTIONS))
    counts = g.integers(3, 20, size=q.shape)
    counts[:, [0, 9]] = 1  # hidden with min_count = 2
    s = smoothness(q, counts, 0.5, 2)
    fit = spline_q(q, counts, 0.5, 2)
    assert np.all(np.isnan(fit[:, [0, 9]]))
    q2 = q.copy()
    q2[:, [0, 9]] = 1e6  # whatever hidden values hold changes nothing
    assert smoothness(q2, counts, 0.5, 2) == pytest.approx(s, rel=1e-12)
    visible = ~np.isnan(fit)
    assert s == pytest.approx(float(np.sum((q[visible] - fit[visible]) ** 2)))


def test_rows_with_too_few_visible_values_are_skipped() -> None:
    q = np.random.default_rng(2).normal(size=(3, ACTIONS))
    counts = np.zeros(q.shape, np.int64)
    counts[0] = 5  # fittable
    counts[1, :4] = 5  # only 4 visible: not fittable (scipy needs 5)
    per = smoothness_per_state(q, counts, 0.1, 1)
    assert per[0] > 0 and np.isnan(per[1]) and np.isnan(per[2])
    assert smoothness(q, counts, 0.1, 1) == pytest.approx(per[0])
    assert smoothness(np.zeros((0, ACTIONS)), np.zeros((0, ACTIONS), int), 0.1, 1) == 0.0
    assert np.isnan(spline_q(q, counts, 0.1, 1, min_points=12)).all()


def test_bad_input_raises() -> None:
    q = np.zeros((2, ACTIONS))
    with pytest.raises(ValueError, match="counts"):
        smoothness(q, np.zeros((2, 3)), 0.1, 1)
    with pytest.raises(ValueError, match="lam"):
        smoothness(q, _counts(q.shape), -1.0, 1)
    with pytest.raises(ValueError, match="shape"):
        smoothness(np.zeros(ACTIONS), np.zeros(ACTIONS), 0.1, 1)
    bad = q.copy()
    bad[0, 3] = np.nan
    with pytest.raises(ValueError, match="non-finite"):
        smoothness(bad, _counts(q.shape), 0.1, 1)


# ---------------------------------------------------------------- tracker


def test_tracker_records_every_n_actions() -> None:
    tracker = SmoothnessTracker(SmoothnessConfig(every_actions=100, min_count=1))
    g = np.random.default_rng(0)
    q = g.normal(size=(10, ACTIONS))
    counts = _counts(q.shape)
    recorded = [t for t in range(0, 1001) if tracker.observe(t, q, counts) is not None]
    assert recorded == list(range(0, 1001, 100))
    assert tracker.steps.tolist() == recorded
    assert tracker.last == pytest.approx(smoothness(q, counts, DEFAULT_LAM, 1))
    # steps that jump over a multiple still record once per block
    t2 = SmoothnessTracker(SmoothnessConfig(every_actions=100))
    got = [t for t in (0, 95, 105, 150, 230, 231) if t2.observe(t, q, counts) is not None]
    assert got == [0, 105, 230]
    t2.record(231, q, counts)
    h = t2.history()
    assert h.shape == (4, 2) and h[-1, 0] == 231
    back = SmoothnessTracker.from_history(h, t2.config)
    assert back.steps.tolist() == [0, 105, 230, 231] and not back.due(240) and back.due(300)


def test_smoothness_config_validation() -> None:
    assert SmoothnessConfig.from_mapping({"lam": 1, "every_actions": 50}).lam == 1.0
    for fields, name in (
        ({"lam": -1.0}, "lam"),
        ({"lam": "x"}, "lam"),
        ({"min_count": -1}, "min_count"),
        ({"min_points": 1}, "min_points"),
        ({"every_actions": 0}, "every_actions"),
        ({"every": 10}, "unknown"),
    ):
        with pytest.raises(ConfigError, match=name):
            SmoothnessConfig.from_mapping(fields)
