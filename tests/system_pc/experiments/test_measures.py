"""The measures on Q tables and records (`system_pc.experiments.measures`), computed by hand."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from system_pc.experiments.measures import (
    exploration_time,
    greedy_actions,
    half_time,
    policy_flip_rate,
    policy_settle_time,
    q_change_rms,
    q_magnitude,
    situation_truth,
    steering_u,
)


def test_steering_u_follows_the_shared_sign_convention() -> None:
    assert steering_u(0) == pytest.approx(1.0)  # index 0 = sharp LEFT = u +1
    assert steering_u(5) == pytest.approx(0.0)
    assert steering_u(10) == pytest.approx(-1.0)
    assert steering_u(np.array([2, 8])) == pytest.approx([0.6, -0.6])


def test_greedy_actions_ignore_hidden_values() -> None:
    q = np.array([[0.0, 5.0, 1.0], [3.0, 2.0, 1.0], [9.0, 9.0, 9.0]])
    counts = np.array([[4, 1, 4], [4, 4, 4], [0, 0, 2]])
    # row 0: the 5.0 was updated once only -> hidden; row 2: nothing visible
    assert greedy_actions(q, counts, 3).tolist() == [2, 0, -1]
    assert greedy_actions(q, counts, 1).tolist() == [1, 0, 2]  # row 2: only action 2 seen


def test_situation_truth_means_by_hand() -> None:
    states = np.array([0, 0, 2, 2, 2])
    d = np.array([1.0, 3.0, -1.0, -2.0, -3.0])
    psi = np.array([0.1, 0.3, 0.0, 0.0, 0.3])
    visits, mean_d, mean_psi = situation_truth(states, d, psi, 4)
    assert visits.tolist() == [2, 0, 3, 0]
    assert mean_d[0] == pytest.approx(2.0) and mean_d[2] == pytest.approx(-2.0)
    assert mean_psi[0] == pytest.approx(0.2) and mean_psi[2] == pytest.approx(0.1)
    assert np.isnan(mean_d[1]) and np.isnan(mean_d[3])


def test_q_magnitude_half_time_and_change_rms_by_hand() -> None:
    snaps = [
        np.zeros((1, 2)),
        np.array([[1.0, 1.0]]),
        np.array([[2.0, 2.0], [0.0, 0.0]]),
        np.array([[2.0, 4.0], [2.0, 0.0]]),
    ]
    mag = q_magnitude(snaps, n_states=2)
    assert mag.tolist() == pytest.approx([0.0, 0.5, 1.0, 2.0])
    assert half_time(np.array([0, 10, 20, 30]), mag) == 20
    assert half_time(np.array([0, 10, 20, 30]), mag, fraction=0.25) == 10
    assert half_time(np.array([0]), np.array([0.0])) is None
    # last 50 %: snapshots 2 -> 3 (rows 0..1) and 1 -> 2 (row 0 only)
    rms = q_change_rms(snaps, last_fraction=0.5)
    assert rms == pytest.approx(np.sqrt((1 + 1 + 0 + 4 + 0 + 4) / 6))


def test_policy_flip_rate_by_hand() -> None:
    q1 = np.array([[1.0, 0.0], [0.0, 1.0]])
    q2 = np.array([[0.0, 1.0], [0.0, 1.0]])  # situation 0 flips
    c = np.ones((2, 2), int)
    assert policy_flip_rate([q1, q2], [c, c], 1, last_fraction=1.0) == pytest.approx(0.5)
    assert policy_flip_rate([q1, q1], [c, c], 1, last_fraction=1.0) == pytest.approx(0.0)


def test_exploration_time_by_hand() -> None:
    steps = np.array([10, 20, 30])
    snaps = [np.array([[0, 0], [0, 0]]), np.array([[3, 3], [3, 0]]), np.array([[5, 5], [5, 5]])]
    kw: dict[str, Any] = {"min_count": 3, "weighted": False}
    assert exploration_time(steps, snaps, coverage=0.75, **kw) == 20
    assert exploration_time(steps, snaps, coverage=1.0, **kw) == 30
    assert exploration_time(steps, snaps, min_count=6, coverage=1.0, weighted=False) is None
    # weighted by the final updates per situation: a rarely met situation weighs little
    snaps = [np.array([[0, 0], [0, 0]]), np.array([[40, 40], [0, 0]]), np.array([[90, 90], [1, 9]])]
    assert exploration_time(steps, snaps, min_count=3, coverage=0.9) == 20  # 180 of 190
    assert exploration_time(steps, snaps, min_count=3, coverage=0.9, weighted=False) is None
    assert exploration_time(steps, snaps, min_count=3, coverage=0.99) is None  # 185/190


def test_policy_settle_time_by_hand() -> None:
    good = np.array([[0.0, 1.0]])
    bad = np.array([[1.0, 0.0]])
    c = np.ones((1, 2), int)
    steps = np.array([1, 2, 3, 4])
    assert policy_settle_time(steps, [bad, good, bad, good], [c] * 4, 1) == 4
    assert policy_settle_time(steps, [bad, good, good, good], [c] * 4, 1) == 2
    assert policy_settle_time(steps, [good] * 4, [c] * 4, 1) == 1
