"""The verdicts (`system_pc.experiments.findings`) on hand-made tables and synthetic runs."""

from __future__ import annotations

import numpy as np
import pytest

from system_pc.experiments.evaluation import DriveResult
from system_pc.experiments.findings import (
    RunCurves,
    alpha_finding,
    angle_finding,
    epsilon_finding,
    lateral_finding,
    situations_finding,
    smoothness_rise_fall_finding,
    target_finding,
)
from system_pc.experiments.measures import rare_fraction


def _lateral_table(best: list[int]) -> tuple[np.ndarray, np.ndarray]:
    q = np.zeros((len(best), 11))
    for s, a in enumerate(best):
        q[s] = -0.1 * (np.arange(11) - a) ** 2
    return q, np.full(q.shape, 10)


def test_lateral_finding_reproduced_when_edges_steer_to_centre() -> None:
    # situations from the left edge (d = +2.5) to the right edge (d = -2.5)
    mean_d = np.array([2.5, 1.5, 0.0, -1.5, -2.5])
    visits = np.full(5, 100)
    # left of the centre -> steer right (index > 5); right -> steer left
    q, counts = _lateral_table([9, 7, 5, 3, 1])
    f = lateral_finding(q, counts, mean_d, visits, 3.0, min_visits=20, edge_fraction=0.4)
    assert f.reproduced
    assert f.numbers["edge_situations_left"] == 2 and f.numbers["edge_situations_right"] == 2


def test_lateral_finding_not_reproduced_when_one_edge_steers_outwards() -> None:
    mean_d = np.array([2.5, 1.5, 0.0, -1.5, -2.5])
    visits = np.full(5, 100)
    q, counts = _lateral_table([9, 7, 5, 3, 8])  # right edge steers further right
    f = lateral_finding(q, counts, mean_d, visits, 3.0)
    assert not f.reproduced
    assert f.numbers["edge_situations_steering_to_centre"] == 3
    # straight ahead from an edge does not lead to the centre either
    q, counts = _lateral_table([9, 7, 5, 3, 5])
    assert not lateral_finding(q, counts, mean_d, visits, 3.0).reproduced
    # ... unless that situation is no position class (the lost road): then it is not judged
    f = lateral_finding(
        q, counts, mean_d, visits, 3.0, eligible=np.array([True, True, True, True, False])
    )
    assert f.reproduced and f.numbers["edge_situations"] == 3


def test_lateral_finding_needs_both_edges_visited() -> None:
    mean_d = np.array([2.5, 1.5, 0.0, -1.5, -2.5])
    q, counts = _lateral_table([9, 7, 5, 3, 1])
    visits = np.array([100, 100, 100, 2, 2])  # right of the centre almost never met
    f = lateral_finding(q, counts, mean_d, visits, 3.0, min_visits=20)
    assert not f.reproduced and f.numbers["edge_situations_right"] == 0
    assert lateral_finding(q, counts, mean_d, visits, 3.0, min_visits=2).reproduced


def test_smoothness_rise_fall_by_hand() -> None:
    steps = np.arange(0, 1000, 100)
    rise_fall = np.array([0, 2, 5, 9, 8, 6, 4, 3, 3, 2.5])
    f = smoothness_rise_fall_finding(steps, rise_fall)
    assert f.reproduced
    assert f.numbers["peak"] == 9 and f.numbers["peak_at_action"] == 300
    assert f.numbers["relative_drop"] == pytest.approx(1 - 2.5 / 9)
    assert not smoothness_rise_fall_finding(steps, np.arange(10.0)).reproduced  # only rising
    flat_drop = np.array([0, 2, 5, 9, 9, 9, 9, 9, 9, 8.5])  # falls by < 20 %
    assert not smoothness_rise_fall_finding(steps, flat_drop).reproduced
    assert not smoothness_rise_fall_finding(steps[:2], rise_fall[:2]).reproduced


def test_angle_finding_by_hand() -> None:
    # heading error from pointing right (-) to pointing left (+): steer left ... steer right
    psi = np.array([-0.2, -0.1, 0.0, 0.1, 0.2])
    d = np.zeros(5)
    visits = np.full(5, 50)
    q, counts = _lateral_table([1, 3, 5, 7, 9])
    f = angle_finding(q, counts, psi, d, visits)
    assert f.reproduced
    assert f.numbers["distinct_greedy_actions"] == 5
    assert f.numbers["spearman_u_vs_heading_error"] == pytest.approx(-1.0)
    assert f.numbers["spearman_u_vs_restoring_direction"] == pytest.approx(1.0)
    # pointing straight but at different offsets: steering back depends on the offset
    offsets = np.array([2.0, 1.0, 0.0, -1.0, -2.0])  # left ... right of the centreline
    q, counts = _lateral_table([9, 7, 5, 3, 1])  # left of it -> steer right
    f = angle_finding(q, counts, np.zeros(5), offsets, visits)
    assert f.reproduced and f.numbers["spearman_u_vs_restoring_direction"] == pytest.approx(1.0)
    # the same action everywhere: the best action does not depend on the situation
    q, counts = _lateral_table([5, 5, 5, 5, 5])
    assert not angle_finding(q, counts, psi, d, visits).reproduced
    # different actions, but steering INTO the heading error
    q, counts = _lateral_table([9, 7, 5, 3, 1])
    assert not angle_finding(q, counts, psi, d, visits).reproduced


def _curves(label: str, alpha: float, noise: float, seed: int) -> RunCurves:
    """A run whose Q approaches 10 at rate alpha with update noise proportional to alpha."""
    rng = np.random.default_rng(seed)
    q = np.zeros((4, 11))
    snaps, counts = [], []
    for _ in range(60):
        q += alpha * (10.0 - q) + alpha * noise * rng.standard_normal(q.shape)
        snaps.append(q.copy())
        counts.append(np.full(q.shape, 10))
    steps = np.arange(1, 61) * 100
    return RunCurves(label, steps, snaps, counts, np.ones(60))


def test_alpha_finding_on_synthetic_runs() -> None:
    small = _curves("alpha=0.1", 0.1, 2.0, 1)
    large = _curves("alpha=0.5", 0.5, 2.0, 2)
    f = alpha_finding(small, large)
    assert f.reproduced
    s, lg = f.numbers["alpha=0.1"], f.numbers["alpha=0.5"]
    assert s["half_time_actions"] > lg["half_time_actions"]
    assert s["q_change_rms_last"] < lg["q_change_rms_last"]
    # reversed roles: the "small" run is the fast, noisy one -> not reproduced
    assert not alpha_finding(large, small).reproduced


def test_rare_fraction_and_epsilon_finding_by_hand() -> None:
    low = np.zeros((4, 11), int)
    low[:, 4:7] = 40  # only middle actions tried: 8 of 11 values never updated
    high = np.full((4, 11), 12)
    never, rare, rows = rare_fraction(low, 3, 50)
    assert (never, rare, rows) == (pytest.approx(8 / 11), pytest.approx(8 / 11), 4)
    assert rare_fraction(high, 3, 50) == (0.0, 0.0, 4)
    assert rare_fraction(np.zeros((2, 11), int), 3, 50)[2] == 0
    f = epsilon_finding(low, high)
    assert f.reproduced
    assert f.numbers["epsilon=0.1"]["middle_actions_update_share"] == pytest.approx(1.0)
    assert not epsilon_finding(high, high).reproduced
    assert not epsilon_finding(high, low).reproduced


def test_situations_finding_by_hand() -> None:
    measure = "exploration time"
    assert situations_finding([5, 11, 21], [100, 400, 900], 1000, measure=measure).reproduced
    assert situations_finding([21, 5, 11], [900, 100, 400], 1000, measure=measure).reproduced
    assert not situations_finding([5, 11, 21], [100, 400, 300], 1000, measure=measure).reproduced
    # the largest never got there: longer than the budget, still increasing
    assert situations_finding([5, 11, 21], [100, 400, None], 1000, measure=measure).reproduced
    # two runs that never got there cannot be ordered
    assert not situations_finding([5, 11, 21], [100, None, None], 1000, measure=measure).reproduced


def _drive(driver: str, steps: int, mean: float, left: bool = False) -> DriveResult:
    return DriveResult(driver, "gentle", 100, steps, left, mean, 2 * mean, mean)


def test_target_finding_by_hand() -> None:
    ok = [_drive("learned", 100, 0.2), _drive("learned", 100, 0.29)]
    base = [_drive("baseline", 100, 0.05)]
    assert target_finding("lateral", 20_000, ok, base, max_actions=20_000).reproduced
    assert target_finding("lateral", 20_000, ok, base, max_actions=20_000).kind == "target"
    assert not target_finding("lateral", 20_001, ok, base, max_actions=20_000).reproduced
    too_far = [ok[0], _drive("learned", 100, 0.31)]
    assert not target_finding("lateral", 100, too_far, base, max_actions=20_000).reproduced
    left = [ok[0], _drive("learned", 40, 0.1, left=True)]
    assert not target_finding("lateral", 100, left, base, max_actions=20_000).reproduced


def test_target_finding_applies_the_bound_it_states() -> None:
    drives = [_drive("learned", 100, 0.2), _drive("learned", 100, 0.25)]
    base = [_drive("baseline", 100, 0.05)]
    assert target_finding("lateral", 100, drives, base, max_actions=20_000).reproduced
    strict = target_finding(
        "lateral", 100, drives, base, max_actions=20_000, max_mean_abs_offset_m=0.15
    )
    assert not strict.reproduced
    assert "0.15 m" in strict.claim
