"""The situation database: ACSDs met so far, with the actions issued, and a fast kNN search (§4).

"ACSDs are being stored along with the corresponding action a ... a fast k-nearest neighbour
algorithm locates the most similar ACSDs. Such way, the RL-Agent not only receives information
regarding the current situation but also information which other similar (or identical)
situations experienced before." The matched situation is the agent's state s.

Storage: situation ``i`` is a prototype vector (the situation vector of the ACSD that created it,
`acsd.Acsd.situation_vector`), its visit count, the histogram of the actions issued in it and the
last action. Ids are dense (0, 1, 2, ...) and never change, so they index the agent's Q-table.

Search: an exact KD-tree (`scipy.spatial.cKDTree`) over the first ``n_indexed`` situations plus a
linear scan over the situations added since (the "tail"); the tree is rebuilt in batches when
the tail reaches ``max(rebuild_min, rebuild_fraction * n_indexed)`` (capped by ``rebuild_max``),
so growth costs amortised O(log n) per insertion while a query never misses a new situation.
The tail scan is `system_pc.learning.situation_kernels.nearest_scan` (compiled, as it pays: the
figures of both the rebuild and the scan are in docs/decisions.md). ``eps > 0`` asks
the tree for an approximate answer (each distance within a factor 1 + eps of the true k-th
nearest — scipy's guarantee), which is faster in high dimensions.

Online growth (`match`): when the nearest stored situation is farther than ``new_radius``, the
ACSD becomes a new situation. Policy at capacity (``capacity`` situations stored):
``"reuse-nearest"`` (default) adds nothing more and maps the ACSD to its nearest situation —
ids stay stable, so a learned Q-table is never invalidated, and every refusal is counted in
``n_capacity_refusals``; ``"raise"`` raises `SituationCapacityError` instead (for runs that must
never merge distinct situations).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import ClassVar

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.spatial import cKDTree

from common.config import Config, setting
from system_pc.errors import ConfigError, KnowledgeError, LearningError, SituationCapacityError
from system_pc.learning.situation_kernels import nearest_scan

CAPACITY_POLICIES = ("reuse-nearest", "raise")
SCHEMA = 1


@dataclass(frozen=True)
class SituationConfig(Config):
    """Settings of the situation database. Distances are in situation-vector units (bins)."""

    section: ClassVar[str] = "situations"
    error: ClassVar[type[Exception]] = ConfigError

    dim: int = setting(ge=1)
    capacity: int = setting(100_000, ge=1, le=50_000_000)
    new_radius: float = setting(0.5, ge=0.0)
    """A query farther than this from every stored situation creates a new one."""
    n_actions: int = setting(11, ge=1)
    at_capacity: str = setting("reuse-nearest", choices=CAPACITY_POLICIES)
    eps: float = setting(0.0, ge=0.0)
    """Approximation factor of the KD-tree query (0 = exact)."""
    rebuild_min: int = setting(256, ge=1)
    rebuild_fraction: float = setting(0.125, gt=0.0, le=1.0)
    rebuild_max: int = setting(2048, ge=1)

    def check(self) -> None:
        if self.rebuild_max < self.rebuild_min:
            raise self.invalid("rebuild_max", "must be >= rebuild_min")


@dataclass(frozen=True)
class Match:
    """Result of `SituationDatabase.match`: the state and its neighbourhood."""

    state: int
    """Id of the matched (or newly created) situation: the agent's state s."""
    created: bool
    neighbours: list[tuple[int, float]]
    """The k nearest stored situations as (id, distance), nearest first (includes ``state``)."""
    distance: float
    """Distance of the query from ``state``'s prototype."""


class SituationDatabase:
    """ACSD prototypes with visit counts and action histograms; exact kNN (KD-tree + tail scan)."""

    def __init__(self, config: SituationConfig) -> None:
        self.config = config
        self._cap = 0
        self._vectors = np.zeros((0, config.dim), dtype=np.float64)
        self._visits = np.zeros(0, dtype=np.int64)
        self._actions = np.zeros((0, config.n_actions), dtype=np.int64)
        self._last_action = np.zeros(0, dtype=np.int64)
        self._n = 0
        self._tree: cKDTree | None = None
        self._n_indexed = 0
        self.n_queries = 0
        self.n_created = 0
        self.n_capacity_refusals = 0
        self.n_rebuilds = 0

    # -- size ---------------------------------------------------------------------------------
    def __len__(self) -> int:
        return self._n

    @property
    def full(self) -> bool:
        return self._n >= self.config.capacity

    @property
    def n_indexed(self) -> int:
        """Situations inside the KD-tree; the rest (the tail) is scanned linearly."""
        return self._n_indexed

    @property
    def vectors(self) -> NDArray[np.float64]:
        """The stored prototypes (a read-only view, shape (n, dim))."""
        v = self._vectors[: self._n]
        v.flags.writeable = False
        return v

    @property
    def visits(self) -> NDArray[np.int64]:
        return self._visits[: self._n].copy()

    @property
    def action_counts(self) -> NDArray[np.int64]:
        """How often each action was issued in each situation, shape (n, n_actions)."""
        return self._actions[: self._n].copy()

    @property
    def last_action(self) -> NDArray[np.int64]:
        """The action last issued in each situation (-1 = none yet)."""
        return self._last_action[: self._n].copy()

    # -- input checks ---------------------------------------------------------------------------
    def _point(self, vector: ArrayLike) -> NDArray[np.float64]:
        try:  # contiguous: the scan kernel's layout
            q = np.ascontiguousarray(np.asarray(vector, dtype=np.float64).reshape(-1))
        except (TypeError, ValueError) as exc:
            raise LearningError(f"situation vector is not numeric: {exc}") from None
        if q.shape != (self.config.dim,):
            raise LearningError(
                f"situation vector must have {self.config.dim} values, got {q.size}"
            )
        if not np.isfinite(q).all():
            raise LearningError("situation vector holds NaN or infinite values")
        return q

    # -- growth ---------------------------------------------------------------------------------
    def add(self, vector: ArrayLike) -> int:
        """Store a new situation unconditionally (up to capacity); returns its id."""
        q = self._point(vector)
        if self.full:
            raise SituationCapacityError(
                f"situation database is full ({self.config.capacity} situations)"
            )
        if self._n == self._cap:
            new_cap = min(max(64, 2 * self._cap), self.config.capacity)
            self._vectors = _grow(self._vectors, new_cap)
            self._visits = _grow(self._visits, new_cap)
            self._actions = _grow(self._actions, new_cap)
            last = np.full(new_cap, -1, dtype=np.int64)
            last[: self._n] = self._last_action[: self._n]
            self._last_action = last
            self._cap = new_cap
        i = self._n
        self._vectors[i] = q
        self._visits[i] = 0
        self._actions[i] = 0
        self._last_action[i] = -1
        self._n += 1
        self.n_created += 1
        self._maybe_rebuild()
        return i

    def _maybe_rebuild(self, force: bool = False) -> None:
        tail = self._n - self._n_indexed
        cfg = self.config
        limit = min(
            max(cfg.rebuild_min, int(cfg.rebuild_fraction * self._n_indexed)), cfg.rebuild_max
        )
        if tail > 0 and (force or tail >= limit):
            self._tree = cKDTree(
                self._vectors[: self._n].copy(), balanced_tree=False, compact_nodes=False
            )
            self._n_indexed = self._n
            self.n_rebuilds += 1

    def rebuild(self) -> None:
        """Index every stored situation now (e.g. after loading, before timing queries)."""
        self._maybe_rebuild(force=True)

    # -- search ---------------------------------------------------------------------------------
    def query(self, vector: ArrayLike, k: int = 1) -> tuple[NDArray[np.float64], NDArray[np.int64]]:
        """The k nearest stored situations: (distances ascending, ids); fewer if fewer stored."""
        q = self._point(vector)
        if k < 1:
            raise LearningError(f"k must be >= 1, got {k}")
        return self._query(q, k)

    def _query(
        self, q: NDArray[np.float64], k: int
    ) -> tuple[NDArray[np.float64], NDArray[np.int64]]:
        """`query` for a validated point and k >= 1."""
        self.n_queries += 1
        n = self._n
        if n == 0:
            return np.zeros(0), np.zeros(0, dtype=np.int64)
        k_eff = min(k, n)
        n_indexed = self._n_indexed if self._tree is not None else 0
        d_tree = i_tree = d_tail = i_tail = None
        if n_indexed > 0:
            assert self._tree is not None
            kt = min(k_eff, n_indexed)
            d, i = self._tree.query(q, k=kt, eps=self.config.eps)
            d_tree = np.atleast_1d(np.asarray(d, dtype=np.float64))
            i_tree = np.atleast_1d(np.asarray(i, dtype=np.int64))
        if n > n_indexed:
            # the tail, in one compiled scan: its k nearest, sorted by (distance, id)
            d_tail, i_tail = np.empty(k_eff), np.empty(k_eff, dtype=np.int64)
            kk = nearest_scan(self._vectors[n_indexed:n], q, d_tail, i_tail)
            if kk < 0:
                raise LearningError(
                    f"situation database: a query of {q.shape} does not fit its vectors"
                )
            if n_indexed:
                i_tail += n_indexed  # row numbers of the scanned slice -> situation ids
            d_tail, i_tail = d_tail[:kk], i_tail[:kk]
        if d_tree is None or i_tree is None:
            assert d_tail is not None and i_tail is not None
            return d_tail, i_tail
        if d_tail is None or i_tail is None:
            d_all, i_all = d_tree, i_tree
        else:
            d_all = np.concatenate((d_tree, d_tail))
            i_all = np.concatenate((i_tree, i_tail))
        order = np.lexsort((i_all, d_all))[:k_eff]
        return d_all[order], i_all[order]

    def match(self, vector: ArrayLike, k: int = 1, *, grow: bool = True) -> Match:
        """The situation of an ACSD vector: its nearest, or a new one if none is within
        ``new_radius``.

        With ``grow`` False (evaluation of a learned base) nothing is ever added.
        """
        q = self._point(vector)
        if k < 1:
            raise LearningError(f"k must be >= 1, got {k}")
        d, i = self._query(q, k)
        need_new = len(d) == 0 or d[0] > self.config.new_radius
        if need_new and grow:
            if self.full:
                if self.config.at_capacity == "raise":
                    raise SituationCapacityError(
                        f"situation database is full ({self.config.capacity} situations) "
                        "and the ACSD is new"
                    )
                self.n_capacity_refusals += 1
            else:
                new = self.add(q)
                neigh = [(new, 0.0), *zip(i.tolist(), d.tolist(), strict=True)][: max(k, 1)]
                return Match(new, True, neigh, 0.0)
        if len(d) == 0:
            raise LearningError("the situation database is empty and may not grow")
        ids, dists = i.tolist(), d.tolist()
        return Match(ids[0], False, list(zip(ids, dists, strict=True)), dists[0])

    def record_action(self, state: int, action: int) -> None:
        """Store the action issued in situation ``state`` (the paper stores ACSDs with actions)."""
        if not (0 <= state < self._n):
            raise LearningError(f"no situation {state} (database holds {self._n})")
        if not (0 <= action < self.config.n_actions):
            raise LearningError(f"action must be in 0..{self.config.n_actions - 1}, got {action}")
        self._visits[state] += 1
        self._actions[state, action] += 1
        self._last_action[state] = action

    # -- persistence ------------------------------------------------------------------------------
    def to_arrays(self) -> dict[str, np.ndarray]:
        """Named arrays for the knowledge base."""
        cfg = self.config
        meta = np.array([SCHEMA, cfg.dim, cfg.n_actions, self._n], dtype=np.int64)
        return {
            "meta": meta,
            "vectors": self._vectors[: self._n].astype(np.float64, copy=True),
            "visits": self._visits[: self._n].copy(),
            "action_counts": self._actions[: self._n].copy(),
            "last_action": self._last_action[: self._n].copy(),
        }

    @classmethod
    def from_arrays(
        cls, arrays: Mapping[str, np.ndarray], config: SituationConfig
    ) -> SituationDatabase:
        """Restore; `KnowledgeError` when the arrays are damaged or do not fit ``config``."""
        try:
            meta = np.asarray(arrays["meta"], dtype=np.int64)
            vectors = np.asarray(arrays["vectors"], dtype=np.float64)
            visits = np.asarray(arrays["visits"], dtype=np.int64)
            actions = np.asarray(arrays["action_counts"], dtype=np.int64)
            last = np.asarray(arrays["last_action"], dtype=np.int64)
        except KeyError as exc:
            raise KnowledgeError(f"situations: missing array {exc.args[0]!r}") from None
        except (TypeError, ValueError) as exc:
            raise KnowledgeError(f"situations: unreadable array: {exc}") from None
        if meta.shape != (4,) or meta[0] != SCHEMA:
            raise KnowledgeError(f"situations: unsupported header {meta.tolist()!r}")
        _, dim, n_actions, n = (int(v) for v in meta)
        if dim != config.dim or n_actions != config.n_actions:
            raise KnowledgeError(
                f"situations were stored with dim {dim} and {n_actions} actions; "
                f"the configuration has dim {config.dim} and {config.n_actions}"
            )
        if n > config.capacity:
            raise KnowledgeError(
                f"situations: {n} stored, more than the capacity {config.capacity}"
            )
        shapes = {
            "vectors": (n, dim),
            "visits": (n,),
            "action_counts": (n, n_actions),
            "last_action": (n,),
        }
        for name, arr in (
            ("vectors", vectors),
            ("visits", visits),
            ("action_counts", actions),
            ("last_action", last),
        ):
            if arr.shape != shapes[name]:
                raise KnowledgeError(
                    f"situations: {name} has shape {arr.shape}, expected {shapes[name]}"
                )
        if not np.all(np.isfinite(vectors)):
            raise KnowledgeError("situations: non-finite prototype vectors")
        if np.any(visits < 0) or np.any(actions < 0) or np.any((last < -1) | (last >= n_actions)):
            raise KnowledgeError("situations: negative counts or impossible actions")
        db = cls(config)
        cap = max(n, 1)
        db._vectors = np.zeros((cap, dim))
        db._vectors[:n] = vectors
        db._visits = np.zeros(cap, dtype=np.int64)
        db._visits[:n] = visits
        db._actions = np.zeros((cap, n_actions), dtype=np.int64)
        db._actions[:n] = actions
        db._last_action = np.full(cap, -1, dtype=np.int64)
        db._last_action[:n] = last
        db._cap = cap
        db._n = n
        db.rebuild()
        return db


def _grow(a: np.ndarray, n: int) -> np.ndarray:
    out = np.zeros((n,) + a.shape[1:], dtype=a.dtype)
    out[: len(a)] = a
    return out
