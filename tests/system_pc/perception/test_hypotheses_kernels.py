"""The full search's compiled Hough votes, scoring and labelling against their numpy forms
(`hypotheses_kernels`): equal bit for bit, also where a comparison meets its bound exactly."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st

from system_pc.perception import hypotheses_kernels
from system_pc.perception.camera_model import CameraModel
from system_pc.perception.candidates import Candidates, find_candidates
from system_pc.perception.hypotheses import HoughGrid
from system_pc.perception.hypotheses_kernels import (
    CandidateCells,
    Evidence,
    LabelPoints,
    MarkLayout,
    hough_votes,
    hough_votes_numpy,
    label_points,
    label_points_numpy,
    score_cells,
    score_cells_numpy,
)
from system_pc.perception.lane_model import mark_distance, solve_offset
from system_pc.perception.marks import MarkConfig, MarkDetector

SOLID = np.array([True, False, True])


@pytest.fixture(scope="module")
def detector() -> MarkDetector:
    return MarkDetector(CameraModel())


def hypotheses(rng: np.random.Generator, n: int, n_params: int) -> np.ndarray:
    h = np.zeros((n, n_params))
    h[:, 0] = rng.uniform(-4.0, 4.0, n)
    h[:, 1] = rng.uniform(-0.3, 0.3, n)
    h[:, 2:] = rng.uniform(-0.04, 0.04, (n, 1)) + rng.uniform(-0.005, 0.005, (n, n_params - 2))
    return h


def evidence(H: int, M: int, R: int, C: int) -> Evidence:
    return (
        np.full((H, R, C), -1, np.int64),
        np.zeros((H, R, C), bool),
        np.full((H, M, R), 7.0),
        np.full(H, -1, np.int64),
    )


def scored(
    params: np.ndarray, cells: CandidateCells, marks: MarkLayout, gate: np.ndarray, pred: np.ndarray
) -> Evidence:
    """`score_cells` and its numpy form on the same input: equal results, returned once."""
    H, (R, C), M = len(params), cells[0].shape, len(marks[0])
    got, ref = evidence(H, M, R, C), evidence(H, M, R, C)
    assert score_cells(params, cells, marks, gate, pred, 320.0, got)
    assert score_cells_numpy(params, cells, marks, gate, pred, 320.0, ref)
    for name, a, b in zip(("label", "inlier", "support", "missing"), got, ref, strict=True):
        np.testing.assert_array_equal(a, b, err_msg=name)
    return got


def labelled(
    params: np.ndarray, points: LabelPoints, offsets: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    H, N = len(params), len(points[0])
    got = (np.full((H, N), -1, np.int64), np.zeros((H, N), bool))
    ref = (np.full((H, N), -1, np.int64), np.ones((H, N), bool))
    assert label_points(params, points, offsets, *got)
    assert label_points_numpy(params, points, offsets, *ref)
    for a, b in zip(got, ref, strict=True):
        np.testing.assert_array_equal(a, b)
    return got


def cells_of(det: MarkDetector, cand: Candidates) -> tuple[CandidateCells, LabelPoints]:
    x, y = cand.ground(det.geometry)
    pts = det.hypotheses.points(cand, x, y)
    R, C = x.shape
    cells = (x, y, cand.present, cand.strength, pts.basis.reshape(R, C, -1))
    return cells, (pts.x, pts.y, pts.present, pts.basis, pts.gate2_m)


@settings(max_examples=60, deadline=None)
@given(st.integers(0, 2**32 - 1), st.integers(1, 10), st.integers(0, 12), st.floats(0.0, 20.0))
@example(1, 4, 0, 0.0)  # no candidate at all: every cell NaN, every label the first mark
def test_scores_and_labels_equal_the_numpy_forms(
    detector: MarkDetector,
    synthetic_bands: Callable[..., np.ndarray],
    seed: int,
    n_hyp: int,
    n_marks: int,
    noise: float,
) -> None:
    rng = np.random.default_rng(seed)
    g, cfg = detector.geometry, detector.config
    cand = find_candidates(synthetic_bands(g, seed, n_marks, noise, False), g, cfg)
    cells, points = cells_of(detector, cand)
    params = hypotheses(rng, n_hyp, detector.profile.n_params)
    hyp = detector.hypotheses
    marks = (hyp.offsets_m, hyp.solid)
    scored(params, cells, marks, hyp.gate_m, hyp.predict(params))
    labelled(params, points, hyp.offsets_m)


@pytest.mark.parametrize("K", [5, 8, 12])
def test_scores_equal_the_numpy_form_on_the_gates_themselves(
    synthetic_bands: Callable[..., np.ndarray], K: int
) -> None:
    """Each row's gate set to a candidate's exact numpy distance from its nearest mark: the
    compiled pass must call it an inlier too (a last-bit difference or '<' would not)."""
    det = MarkDetector(CameraModel(), MarkConfig(curvature_knots=K))
    g, cfg = det.geometry, det.config
    rng = np.random.default_rng(K)
    cand = find_candidates(synthetic_bands(g, 11, 10, 4.0, False), g, cfg)
    cells, points = cells_of(det, cand)
    params = hypotheses(rng, 4, det.profile.n_params)
    basis = det.profile.basis(np.nan_to_num(cells[0]))
    offsets = det.hypotheses.offsets_m
    dist = np.abs(
        mark_distance(
            params[:, None, None, None, :],
            cells[0][None, None],
            cells[1][None, None],
            offsets[None, :, None, None],
            det.profile,
            basis[None, None],
        )
    )
    dmin = dist.min(axis=1)[0]  # (R, C), hypothesis 0
    gate = det.hypotheses.gate_m.copy()
    for r in range(g.n_rows):
        cols = np.flatnonzero(cand.present[r])
        if len(cols):
            gate[r] = dmin[r, cols[0]]
    out = scored(params, cells, (offsets, SOLID), gate, det.hypotheses.predict(params))
    assert np.count_nonzero(out[1][0]) >= np.count_nonzero(
        cand.present.any(axis=1)
    )  # every such cell is in
    labelled(
        params,
        (*points[:4], 2.0 * np.broadcast_to(gate[:, None], cells[0].shape).reshape(-1)),
        offsets,
    )


def test_the_scoring_passes_on_their_bounds() -> None:
    """A straight road (psi = 0, kappa = 0): a point's |f| from the mark at o is |o - y - d|,
    so exact values can be put on the gate, midway between two marks and on the view margin."""
    P = 7
    offsets = np.array([-1.75, 0.0, 1.75])
    params = np.zeros((1, P))
    x = np.array([[10.0, 10.0, 10.0]])
    y = np.array(
        [[0.25, 0.875, 0.5]]
    )  # |f| 0.25 = the gate; midway between marks 1 and 2; 0.5 > gate
    cells = (
        x,
        y,
        np.ones((1, 3), dtype=bool),
        np.array([[1.0, 2.0, 5.0]]),
        np.zeros((1, 3, P - 2)),
    )
    pred = np.array(
        [[[2.0], [160.0], [318.0]]]
    )  # marks 0 and 2 exactly on the in-view margins of 320 px
    out = scored(params, cells, (offsets, SOLID), np.array([0.25]), pred)
    assert out[0][0, 0].tolist() == [1, 1, 1]  # the tie goes to the first of the two
    assert out[1][0, 0].tolist() == [True, False, False]  # exactly on the gate is in
    assert out[2][0, :, 0].tolist() == [0.0, 1.0, 0.0]
    assert out[3][0] == 2  # both solid marks are in view (on the margins) and unsupported
    points = (x[0], y[0], np.ones(3, dtype=bool), np.zeros((3, P - 2)), np.full(3, 0.25))
    lab, act = labelled(params, points, offsets)
    assert lab[0].tolist() == [1, 1, 1] and act[0].tolist() == [True, False, False]


def test_the_scoring_passes_refuse_arrays_that_do_not_fit() -> None:
    H, R, C, M, K = 2, 4, 3, 3, 5
    params, x = np.zeros((H, K + 2)), np.zeros((R, C))
    cells = (x, x, np.ones((R, C), dtype=bool), x, np.zeros((R, C, K)))
    marks = (np.array([-1.75, 0.0, 1.75]), np.ones(M, bool))
    for score in (score_cells, score_cells_numpy):
        out = evidence(H, M, R, C)
        assert score(params, cells, marks, np.ones(R), np.zeros((H, M, R)), 320.0, out)
        assert not score(params, cells, marks, np.ones(R), np.zeros((H, M, R - 1)), 320.0, out)
        assert not score(
            params,
            (*cells[:4], np.zeros((R, C, K - 1))),
            marks,
            np.ones(R),
            np.zeros((H, M, R)),
            320.0,
            out,
        )
        assert not score(
            params,
            cells,
            (marks[0], np.ones(M - 1, bool)),
            np.ones(R),
            np.zeros((H, M, R)),
            320.0,
            out,
        )
    n = R * C
    flat = np.zeros(n)
    points = (flat, flat, np.ones(n, bool), np.zeros((n, K)), np.ones(n))
    lab, act = np.empty((H, n), np.int64), np.empty((H, n), bool)
    for label in (label_points, label_points_numpy):
        assert label(params, points, marks[0], lab, act)
        assert not label(params, (flat, flat[:-1], *points[2:]), marks[0], lab, act)
        assert not label(params, points, marks[0][:0], lab, act)


@pytest.mark.parametrize("K", range(1, 13))
def test_the_knot_sum_adds_in_numpys_order(K: int) -> None:
    """The effective curvature as `mark_distance` forms it (`np.sum` of the products): equal
    bit for bit for every allowed number of knots (numpy sums 8 and more pairwise)."""
    rng = np.random.default_rng(K)
    basis = rng.standard_normal((300, K)) * np.exp(rng.uniform(-15.0, 15.0, (300, K)))
    params = rng.standard_normal(K + 2) * np.exp(rng.uniform(-10.0, 10.0, K + 2))
    got = np.array([hypotheses_kernels._knot_sum(b, params) for b in basis])
    np.testing.assert_array_equal(
        got, np.sum(basis[None, None] * params[None, None, None, 2:], axis=-1)[0, 0]
    )


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 2**32 - 1), st.integers(1, 60))
def test_hough_votes_match_the_offset_equation(seed: int, n: int) -> None:
    """Every vote lands in the cell of `lane_model.solve_offset`, with the point's weight; the
    compiled pass adds them as the numpy form's ``bincount`` does."""
    rng = np.random.default_rng(seed)
    x, y, w = rng.uniform(2.0, 30.0, n), rng.uniform(-6.0, 6.0, n), rng.uniform(0.1, 3.0, n)
    offsets = np.array([1.6, -0.1, -1.8])
    grid = HoughGrid()
    psis, ks, D = grid.headings, grid.curvatures, grid.offset_cells
    cells = (psis, ks, grid.offset_max_m, grid.offset_cell_m)
    acc, ref = np.zeros((len(ks), len(psis), D)), np.zeros((len(ks), len(psis), D))
    hough_votes((x, y, w), offsets, cells, acc)
    hough_votes_numpy((x, y, w), offsets, cells, ref)
    np.testing.assert_array_equal(acc, ref)
    d = solve_offset(
        psis[None, :, None, None], ks[:, None, None, None], x, y, offsets[None, None, :, None]
    )
    cell = np.rint((d + grid.offset_max_m) / grid.offset_cell_m)
    ok = np.isfinite(cell) & (cell >= 0) & (cell < D)
    assert acc.sum() == pytest.approx(float(np.broadcast_to(w, ok.shape)[ok].sum()), rel=1e-12)
    assert acc.sum() > 0
