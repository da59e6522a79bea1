"""Value sharing: the kNN weights and neighbourhoods by hand, and the plain table's identity."""

from __future__ import annotations

import math

import numpy as np
import pytest

from system_pc.learning.value_sharing import (
    KnnSharing,
    Neighbourhood,
    TabularValues,
    share_weights,
    shared_values,
    value_sharing,
)


def test_share_weights_by_hand() -> None:
    w = share_weights(np.array([0.0, 1.0]), 1.0)
    e = math.exp(-1.0)
    assert w == pytest.approx([1 / (1 + e), e / (1 + e)])
    w = share_weights(np.array([0.0, 0.0, 0.0]), 0.3)
    assert w == pytest.approx([1 / 3] * 3)
    # far away neighbours: no underflow to 0/0
    w = share_weights(np.array([1e3, 1e3 + 1.0]), 0.1)
    assert np.isfinite(w).all() and w.sum() == pytest.approx(1.0) and w[0] > 0.99
    q = np.array([[1.0, 2.0], [3.0, 6.0]])
    assert shared_values(q, np.array([0, 1]), np.array([0.75, 0.25])) == pytest.approx([1.5, 3.0])


def test_neighbourhood_keeps_the_k_nearest_with_the_state_among_them() -> None:
    knn = KnnSharing(3, 1.0)
    nb = knn.neighbourhood(4, {1: 0.5, 2: 0.2, 3: 0.2, 5: 0.9})
    assert nb.ids.tolist() == [4, 2, 3]  # the state at 0, then by distance, ties: the lower id
    assert nb.weights == pytest.approx(share_weights(np.array([0.0, 0.2, 0.2]), 1.0))
    # a state given farther than the k nearest replaces the farthest of them
    nb = knn.neighbourhood(5, {1: 0.1, 2: 0.2, 3: 0.3, 5: 0.9})
    assert nb.ids.tolist() == [1, 2, 5] and nb.top == 5
    assert nb.weights == pytest.approx(share_weights(np.array([0.1, 0.2, 0.9]), 1.0))


def test_shared_estimate_and_step_by_hand() -> None:
    knn = KnnSharing(2, 1.0)
    q = np.array([[1.0, 0.0], [3.0, 0.0], [7.0, 0.0]])
    nb = Neighbourhood(np.array([0, 1]), np.array([0.75, 0.25]))
    assert knn.values(q, 0, nb) == pytest.approx([1.5, 0.0])
    assert knn.estimate(q, 0, 0, nb) == pytest.approx(1.5)
    knn.step(q, 0, 0, nb, 0.5, 2.0)  # Q(n, a) += alpha * w_n * TDerr
    assert q[:, 0] == pytest.approx([1.0 + 0.75, 3.0 + 0.25, 7.0])
    # without a neighbourhood: the plain entry
    knn.step(q, 2, 0, None, 0.5, 2.0)
    assert q[2, 0] == 8.0 and knn.estimate(q, 2, 0, None) == 8.0


def test_the_plain_table_ignores_neighbours() -> None:
    plain = value_sharing(1, 1.0)
    assert type(plain) is TabularValues and not plain.shares
    assert isinstance(value_sharing(2, 0.5), KnnSharing)
    q = np.array([[1.0, 2.0], [3.0, 4.0]])
    assert plain.neighbourhood(0, {1: 0.0}) is None
    row = plain.values(q, 1, None)
    assert row.base is q or row.base is q.base  # a view: no copy per action
    plain.step(q, 1, 0, None, 0.1, 10.0)
    assert q[1, 0] == 4.0 and plain.estimate(q, 1, 0, None) == 4.0
