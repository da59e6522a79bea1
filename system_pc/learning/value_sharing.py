"""How values are read from and the TD step written to the Q table: plain, or shared over kNN.

This is the step after the update rule (`system_pc.learning.update_rules`): the rule says what
the TD error is, this says which entries it moves. `TabularValues` is the paper's plain table:
the value of a situation is its own row and eq. 4 moves one entry. `KnnSharing` (``k_share >
1``) shares values among the k nearest stored situations: the value of a situation is the
weighted mean of their rows,

    Q~(s, .) = sum_n w_n Q(n, .),        w_n ∝ exp(-d_n^2 / h^2),  sum_n w_n = 1,

and the TD step is spread over the same rows in proportion to their weights
(``Q(n, a) += alpha * w_n * TDerr``): the gradient of that linear average, i.e. kNN-TD. The
matched situation always takes part. A state met without neighbours is read and stepped as in
the plain table, and ``k_share == 1`` is exactly the plain table.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np


def share_weights(distances: np.ndarray, bandwidth: float) -> np.ndarray:
    """Normalised kNN weights ``w_n = exp(-d_n^2/h^2) / sum`` (shift-stable: never all zero)."""
    # on Python floats: k_share is a handful of neighbours, where numpy's call overhead dominates
    d2 = [d * d for d in np.asarray(distances, dtype=np.float64).tolist()]
    lo, h2 = min(d2), bandwidth * bandwidth
    w = [math.exp(-(x - lo) / h2) for x in d2]
    total = sum(w)
    return np.array([x / total for x in w])


def shared_values(q: np.ndarray, ids: np.ndarray, weights: np.ndarray) -> np.ndarray:
    """``Q~(s, .) = sum_n w_n Q(n, .)`` over the neighbour rows ``ids``."""
    return np.asarray(weights @ q[ids], dtype=np.float64)


class Neighbourhood(NamedTuple):
    """The situations sharing one state's values: row ids and their weights (summing to 1)."""

    ids: np.ndarray
    weights: np.ndarray

    @property
    def top(self) -> int:
        """The highest row id taking part (the table must hold it)."""
        return int(self.ids.max())


def _distance_then_id(item: tuple[int, float]) -> tuple[float, int]:
    return item[1], item[0]


class TabularValues:
    """The plain table (``k_share == 1``): a state's values are its row; eq. 4 moves one entry.

    The methods take a `Neighbourhood` so both kinds share one interface; here it is always
    None."""

    shares = False
    """False: neighbours are ignored (and not even checked)."""

    def neighbourhood(self, state: int, distances: dict[int, float]) -> Neighbourhood | None:
        """The state's neighbourhood from (state id -> nearest distance): none here."""
        return None

    def values(self, q: np.ndarray, state: int, nb: Neighbourhood | None) -> np.ndarray:
        """``Q(s, .)``, a view of the table row."""
        return q[state]

    def estimate(self, q: np.ndarray, state: int, action: int, nb: Neighbourhood | None) -> float:
        """``Q(s, a)``, the value the TD error of eq. 3 corrects."""
        return float(q[state, action])

    def step(
        self,
        q: np.ndarray,
        state: int,
        action: int,
        nb: Neighbourhood | None,
        alpha: float,
        tderr: float,
    ) -> None:
        """Eq. 4: ``Q(s, a) += alpha * TDerr``."""
        q[state, action] += alpha * tderr


class KnnSharing(TabularValues):
    """kNN value sharing over the ``k`` nearest situations with bandwidth ``h`` (ACSD units)."""

    shares = True

    def __init__(self, k: int, bandwidth: float) -> None:
        self.k = int(k)
        self.bandwidth = float(bandwidth)

    def neighbourhood(self, state: int, distances: dict[int, float]) -> Neighbourhood:
        """The ``k`` nearest of ``distances`` (ties: the lower id), ``state`` always among them
        (at distance 0 unless given; it replaces the farthest one), with their weights."""
        items = list(distances.items())
        d_state = distances.get(state)
        if d_state is None:
            d_state = 0.0
            items.append((state, d_state))
        nearest = sorted(items, key=_distance_then_id)[: self.k]
        if all(sid != state for sid, _ in nearest):
            nearest = [*nearest[:-1], (state, d_state)]
        ids = np.array([sid for sid, _ in nearest], dtype=np.intp)
        weights = share_weights(np.array([d for _, d in nearest]), self.bandwidth)
        return Neighbourhood(ids, weights)

    def values(self, q: np.ndarray, state: int, nb: Neighbourhood | None) -> np.ndarray:
        """``Q~(s, .)`` (a new array), or the plain row without a neighbourhood."""
        if nb is None:
            return q[state]
        return shared_values(q, nb.ids, nb.weights)

    def estimate(self, q: np.ndarray, state: int, action: int, nb: Neighbourhood | None) -> float:
        """``Q~(s, a) = sum_n w_n Q(n, a)``."""
        if nb is None:
            return float(q[state, action])
        return float(nb.weights @ q[nb.ids, action])

    def step(
        self,
        q: np.ndarray,
        state: int,
        action: int,
        nb: Neighbourhood | None,
        alpha: float,
        tderr: float,
    ) -> None:
        """Eq. 4 spread by the weights: ``Q(n, a) += alpha * w_n * TDerr``."""
        if nb is None:
            q[state, action] += alpha * tderr
        else:
            q[nb.ids, action] += alpha * nb.weights * tderr


def value_sharing(k_share: int, bandwidth: float) -> TabularValues:
    """The plain table for ``k_share == 1``, else kNN sharing over ``k_share`` situations."""
    return TabularValues() if k_share == 1 else KnnSharing(k_share, bandwidth)
