"""The candidate pass's compiled second half against its numpy form (`candidates_kernels`).

`candidates.find_candidates` hands the rows' stripe responses (`stripe_responses`) to one
compiled pass for the peaks, their suppression, the centres, the edges and the padded layout.
Every output must equal `stripe_candidates_numpy`'s bit for bit, on synthetic rows with marks of
every width and slant, noise, ties and marks at the borders, and on frames the simulator renders
through the analog link; crafted rows put comparisons exactly on their bounds.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st

from bridge.noise.link import AnalogLink
from simulator_pc.camera_config import CameraConfig
from simulator_pc.road import resolve_track
from simulator_pc.simulation import SimConfig, Simulation
from simulator_pc.vehicle import vehicle_preset
from system_pc.perception.camera_model import CameraModel
from system_pc.perception.candidates import find_candidates, stripe_responses
from system_pc.perception.candidates_kernels import (
    CandidateSlots,
    EdgeOperator,
    stripe_candidates,
    stripe_candidates_numpy,
)
from system_pc.perception.marks import MarkDetector
from system_pc.perception.scan import ScanGeometry, scan_bands


@pytest.fixture(scope="module")
def detector() -> MarkDetector:
    return MarkDetector(CameraModel())


def both(
    stripe: np.ndarray,
    thr: np.ndarray,
    cs: np.ndarray,
    g: ScanGeometry,
    cap: int = 12,
    low_ratio: float = 1.0,
) -> tuple[int, CandidateSlots]:
    """The compiled pass and the numpy form on the same input: equal results, returned once."""
    ix = g.index
    edge = (ix["d_m"], ix["d_p"], ix["in_a"], g.dfits)
    sizes = (g.operator_px, g.stripe_px, g.max_width_px)
    R = stripe.shape[0]
    got = (np.full((R, cap), 7.0), np.full((R, cap), 7.0), np.full((R, cap), 7.0))
    ref = (np.full((R, cap), -7.0), np.full((R, cap), -7.0), np.full((R, cap), -7.0))
    C = stripe_candidates(stripe, thr, low_ratio, cs, edge, sizes, got)
    assert stripe_candidates_numpy(stripe, thr, low_ratio, cs, edge, sizes, ref) == C
    for name, a, b in zip(("left", "right", "strength"), got, ref, strict=True):
        np.testing.assert_array_equal(a, b, err_msg=name)
    return C, got


@settings(max_examples=150, deadline=None)
@given(
    st.integers(0, 2**32 - 1),
    st.integers(0, 12),
    st.floats(0.0, 25.0),
    st.booleans(),
    st.sampled_from([1.0, 0.6, 1.4]),
)
@example(1, 0, 0.0, False, 1.0)  # a flat road: no candidate at all
@example(2, 12, 0.0, True, 1.0)  # many equal peaks
@example(3, 12, 20.0, False, 0.6)  # noise: more peaks than a row keeps
def test_candidates_equal_the_numpy_form(
    detector: MarkDetector,
    synthetic_bands: Callable[..., np.ndarray],
    seed: int,
    n_marks: int,
    noise: float,
    quantised: bool,
    low_ratio: float,
) -> None:
    g, cfg = detector.geometry, detector.config
    stripe, thr, cs = stripe_responses(synthetic_bands(g, seed, n_marks, noise, quantised), g, cfg)
    both(stripe, thr, cs, g, cfg.max_candidates_per_row, low_ratio)


@pytest.mark.parametrize(
    ("noise", "color"), [("svideo", "gray"), ("harsh", "bgr"), ("camera-on-monitor", "gray")]
)
def test_candidates_of_rendered_frames_equal_the_numpy_form(noise: str, color: str) -> None:
    cam = CameraConfig(width_px=320, height_px=240, color=color)
    sim = Simulation(resolve_track("gentle"), vehicle_preset("compact"), cam, SimConfig(dt_s=0.04))
    sim.reset(np.random.default_rng(5))
    link = AnalogLink.from_seed(noise, 6)
    det = MarkDetector(CameraModel())
    g, cfg = det.geometry, det.config
    rng = np.random.default_rng(7)
    counts = []
    for _ in range(40):
        img, _record = link.apply(sim.render())
        gray = img if img.ndim == 2 else (img @ np.array([0.114, 0.587, 0.299])).astype(np.uint8)
        bands = scan_bands(gray, g)
        C, _ = both(*stripe_responses(bands, g, cfg), g, cfg.max_candidates_per_row)
        cand = find_candidates(bands, g, cfg)
        assert cand.left_px.shape[1] == max(C, 1)
        counts.append(cand.count)
        sim.step(float(rng.uniform(-0.1, 0.1)))
    assert min(counts) > 0  # the frames had marks to find


def test_the_candidate_pass_refuses_arrays_that_do_not_fit(detector: MarkDetector) -> None:
    g = detector.geometry
    R, W = g.n_rows, g.width_px
    ix = g.index
    edge = (ix["d_m"], ix["d_p"], ix["in_a"], g.dfits)
    sizes = (g.operator_px, g.stripe_px, g.max_width_px)
    stripe, thr, cs = np.zeros((R, W + 1)), np.full(R, 3.0), np.zeros(R * (W + 1))
    slots = (np.empty((R, 4)), np.empty((R, 4)), np.empty((R, 4)))
    for candidates in (stripe_candidates, stripe_candidates_numpy):

        def run(
            stripe: np.ndarray = stripe,
            thr: np.ndarray = thr,
            cs: np.ndarray = cs,
            edge: EdgeOperator = edge,
            out: CandidateSlots = slots,
        ) -> int:
            return int(candidates(stripe, thr, 1.0, cs, edge, sizes, out))  # noqa: B023

        assert run() == 0  # fits; a flat row has no candidate
        assert run(thr=thr[:-1]) == -1
        assert run(stripe=stripe[:, :-1].copy()) == -1
        assert run(cs=cs[:-40]) == -1  # indices past the sums
        assert run(edge=(ix["d_m"][:-1].copy(), *edge[1:])) == -1
        assert run(out=(slots[0], slots[1], np.empty((R, 3)))) == -1


def test_the_candidate_pass_on_its_boundaries(detector: MarkDetector) -> None:
    """Crafted rows where a comparison meets its bound exactly: a second peak exactly the
    suppression distance from a stronger one is kept; edges exactly 0.3 x the peak are taken."""
    g = dataclasses.replace(
        detector.geometry, max_width_px=np.full(detector.geometry.n_rows, 8.0)
    )  # gap 6 px
    R, W = g.n_rows, g.width_px
    stripe = np.zeros((R, W + 1))
    near = 12  # a row with a 3 px stripe: a candidate without edges is 3 px wide, plausible
    stripe[near, 49:52] = [1.0, 5.0, 1.0]
    stripe[near, 55:58] = [1.0, 4.0, 1.0]  # 6 px from the stronger peak: kept ('<', not '<=')
    stripe[near, 61:64] = [1.0, 3.0, 1.0]  # 12 px from the first, 6 from the second: kept too
    stripe[near, 58:61] = [1.0, 2.0, 1.0]  # 3 px from the second: dropped
    row = 8
    stripe[row, 199:202] = [1.0, 5.0, 1.0]
    bands = np.zeros((R, W))
    bands[row, 200:207] = (
        1.5  # from the box start on, a step of 0.3 x 5.0 up and down: edges exactly on the bound
    )
    cs2 = np.zeros((R, W + 1))
    np.cumsum(bands, axis=1, out=cs2[:, 1:])
    C, out = both(stripe, np.full(R, 0.5), cs2.ravel(), g)
    assert C == 3
    assert np.count_nonzero(out[2][near] > 0) == 3 and np.count_nonzero(out[2][row] > 0) == 1
    # the edges were taken (the mark is 7 px wide, not the expected stripe width about its centre)
    assert out[1][row, 0] - out[0][row, 0] == pytest.approx(7.0, abs=0.5)


def test_a_mark_exactly_the_widest_plausible_is_a_candidate(detector: MarkDetector) -> None:
    g = dataclasses.replace(detector.geometry, max_width_px=np.full(detector.geometry.n_rows, 8.0))
    R, W = g.n_rows, g.width_px
    row = 8  # stripe 6 px, edge operator 3 px: the peak at 200 centres the search on 203
    stripe = np.zeros((R, W + 1))
    stripe[row, 199:202] = [1.0, 5.0, 1.0]
    bands = np.zeros((R, W))
    bands[row, 199:208] = 1.5  # edges at 199 and 208, exactly: 9 px = the widest + 1
    cs2 = np.zeros((R, W + 1))
    np.cumsum(bands, axis=1, out=cs2[:, 1:])
    C, out = both(stripe, np.full(R, 0.5), cs2.ravel(), g)
    assert C == 1 and (out[0][row, 0], out[1][row, 0]) == (199.0, 208.0)
