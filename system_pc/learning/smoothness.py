"""The Smoothness convergence measure of §6.2: per-situation splines of Q over the actions.

TDerr(t) does not show convergence, so the paper fits, for every situation, one spline of Q
over the 11 actions and sums the squared differences between the Q-values and their splined
values: Smoothness rises while major learning happens (the action space of the chosen system
has to be globally smooth) and falls as the system converges, never reaching 0 in a noisy
environment. Rarely updated actions distort the splines (Fig. 6), so the update counts weight
the fit, and values updated fewer than ``min_count`` times are hidden: left out of the fit and
out of the sum.

The smoother is the cubic smoothing spline of ``scipy.interpolate.make_smoothing_spline`` with
a FIXED smoothing parameter ``lam`` (not GCV, which would re-tune the spline to every table and
make Smoothness(t) values incomparable over time). It minimises, per situation,

    sum_a w_a (Q_a - f(a))^2 + lam * integral f''(x)^2 dx        (x = action index, spacing 1)

Its minimiser is the natural cubic spline whose values ``f`` at the knots solve the Reinsch
system ``(W + lam K) f = W Q`` with ``K = D R^-1 D^T`` (``D`` the second divided differences,
``R`` the tridiagonal Gram matrix of the hat functions). Knots are all 11 actions; a hidden
value simply gets weight 0 — the minimiser over splines with knots at the visible actions is
also a spline on the full knot set, so that is EXACTLY scipy's fit on the visible subset
(tested against scipy on random rows). Because ``K`` is the same for every situation, the whole
table is one batched 11x11 linear solve instead of one ``make_smoothing_spline`` call per row
(the figures: ``python bench/smoothness.py``).

Weights: ``w_a = max(count_a, 1)`` normalised to mean 1 over the visible values of the row, so a
fixed ``lam`` keeps its meaning while counts grow from tens to thousands.

What the smoother reproduces exactly (so Smoothness = 0): straight lines in the action
(the null space of the ``f''`` penalty), and therefore any constant added per state changes
nothing. It does NOT reproduce quadratics: a natural spline has ``f'' = 0`` at both ends, so a
parabola is bent near the end actions (by how much, next to what noise gives:
docs/decisions.md). Rows with fewer than ``min_points`` visible values (scipy needs 5)
are not fittable: their spline is NaN and they add nothing.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache
from typing import ClassVar

import numpy as np

from common.config import Config, setting
from system_pc.errors import ConfigError

#: Default smoothing parameter (x = action index with spacing 1, Q in reward units).
DEFAULT_LAM = 0.1
#: make_smoothing_spline needs at least 5 points; rows with fewer visible values are skipped.
DEFAULT_MIN_POINTS = 5


@lru_cache(maxsize=16)
def _penalty(n_actions: int) -> np.ndarray:
    """Reinsch penalty ``K = D R^-1 D^T`` for knots 0..n-1 (spacing 1): ``f^T K f = ∫ f''^2``."""
    n = n_actions
    d = np.zeros((n, n - 2))
    r = np.zeros((n - 2, n - 2))
    for j in range(n - 2):
        d[j, j], d[j + 1, j], d[j + 2, j] = 1.0, -2.0, 1.0
        r[j, j] = 2.0 / 3.0
        if j + 1 < n - 2:
            r[j, j + 1] = r[j + 1, j] = 1.0 / 6.0
    k = d @ np.linalg.solve(r, d.T)
    k = 0.5 * (k + k.T)
    k.setflags(write=False)
    return k


def penalty_matrix(n_actions: int) -> np.ndarray:
    """A copy of the roughness penalty matrix ``K`` (n_actions x n_actions, n_actions >= 3)."""
    if n_actions < 3:
        raise ValueError(f"a spline over actions needs >= 3 actions, got {n_actions}")
    return _penalty(int(n_actions)).copy()


def _check(q: np.ndarray, counts: np.ndarray, lam: float, min_count: int, min_points: int) -> None:
    if q.ndim != 2:
        raise ValueError(f"q must have shape (n_states, n_actions), got {q.shape}")
    if counts.shape != q.shape:
        raise ValueError(f"counts shape {counts.shape} differs from q shape {q.shape}")
    if not math.isfinite(lam) or lam < 0.0:
        raise ValueError(f"lam must be finite and >= 0, got {lam!r}")
    if min_count < 0:
        raise ValueError(f"min_count must be >= 0, got {min_count}")
    if min_points < 2:
        raise ValueError(f"min_points must be >= 2 (a line needs two points), got {min_points}")


def visible_mask(counts: np.ndarray, min_count: int) -> np.ndarray:
    """True where a value was updated at least ``min_count`` times (shown and fitted)."""
    return np.asarray(counts) >= min_count


def spline_q(
    q: np.ndarray,
    counts: np.ndarray,
    lam: float,
    min_count: int,
    *,
    min_points: int = DEFAULT_MIN_POINTS,
) -> np.ndarray:
    """Count-weighted smoothing-spline values of every row of ``q`` at the actions.

    Returns float64 of q's shape; NaN where a value is hidden (count < ``min_count``) and on
    whole rows with fewer than ``min_points`` visible values.
    """
    q = np.asarray(q, dtype=np.float64)
    counts = np.asarray(counts)
    _check(q, counts, float(lam), int(min_count), int(min_points))
    n_states, n_actions = q.shape
    out = np.full(q.shape, np.nan)
    if n_states == 0 or n_actions < max(3, min_points):
        return out
    vis = visible_mask(counts, min_count)
    rows = np.flatnonzero(vis.sum(axis=1) >= min_points)
    if rows.size == 0:
        return out
    y = q[rows]
    v = vis[rows]
    if not np.all(np.isfinite(y[v])):
        raise ValueError("q has non-finite visible values")
    if lam == 0.0:
        fit = np.where(v, y, np.nan)  # no penalty: the spline interpolates
    else:
        w = np.where(v, np.maximum(counts[rows], 1).astype(np.float64), 0.0)
        w /= w.sum(axis=1, keepdims=True) / v.sum(axis=1, keepdims=True)
        a = lam * _penalty(n_actions)[None, :, :] + np.einsum("ij,jk->ijk", w, np.eye(n_actions))
        yz = np.where(v, y, 0.0)
        fit = np.linalg.solve(a, (w * yz)[:, :, None])[:, :, 0]
        fit[~v] = np.nan
    out[rows] = fit
    return out


def smoothness_per_state(
    q: np.ndarray,
    counts: np.ndarray,
    lam: float,
    min_count: int,
    *,
    min_points: int = DEFAULT_MIN_POINTS,
) -> np.ndarray:
    """``sum_a (Q - spline)^2`` over the visible values of each row; NaN for unfittable rows."""
    q = np.asarray(q, dtype=np.float64)
    fit = spline_q(q, counts, lam, min_count, min_points=min_points)
    fittable = ~np.all(np.isnan(fit), axis=1) if fit.size else np.zeros(q.shape[0], bool)
    resid = np.where(np.isnan(fit), 0.0, q - np.nan_to_num(fit))
    per = np.sum(resid * resid, axis=1)
    per[~fittable] = np.nan
    return per


def smoothness(
    q: np.ndarray,
    counts: np.ndarray,
    lam: float,
    min_count: int,
    *,
    min_points: int = DEFAULT_MIN_POINTS,
) -> float:
    """Smoothness (§6.2) = Σ (Q − spline)² over all visible values of fittable situations."""
    per = smoothness_per_state(q, counts, lam, min_count, min_points=min_points)
    return float(np.nansum(per)) if per.size else 0.0


@dataclass(frozen=True)
class SmoothnessConfig(Config):
    """How Smoothness(t) is measured.

    - ``lam``: fixed smoothing parameter (x = action index, spacing 1).
    - ``min_count``: values updated fewer times are hidden (Fig. 6 remedy).
    - ``min_points``: rows with fewer visible values are not fitted.
    - ``every_actions``: record Smoothness(t) every this many actions.
    """

    section: ClassVar[str] = "smoothness"
    error: ClassVar[type[Exception]] = ConfigError

    lam: float = setting(DEFAULT_LAM, ge=0.0)
    min_count: int = setting(1, ge=0)
    min_points: int = setting(DEFAULT_MIN_POINTS, ge=2)
    every_actions: int = setting(100, ge=1)


class SmoothnessTracker:
    """Records Smoothness(t) every ``every_actions`` actions during learning."""

    def __init__(self, config: SmoothnessConfig | None = None) -> None:
        self.config = config or SmoothnessConfig()
        self._steps: list[int] = []
        self._values: list[float] = []

    def evaluate(self, q: np.ndarray, counts: np.ndarray) -> float:
        c = self.config
        return smoothness(q, counts, c.lam, c.min_count, min_points=c.min_points)

    def due(self, step: int) -> bool:
        """True when ``step`` (actions taken) entered a new block of ``every_actions``."""
        last = self._steps[-1] if self._steps else -1
        every = self.config.every_actions
        return step // every > last // every

    def observe(self, step: int, q: np.ndarray, counts: np.ndarray) -> float | None:
        """Call after every action: records and returns Smoothness when due, else None."""
        if not self.due(step):
            return None
        return self.record(step, q, counts)

    def record(self, step: int, q: np.ndarray, counts: np.ndarray) -> float:
        """Record Smoothness at ``step`` now (on demand, e.g. at the end of a run)."""
        value = self.evaluate(q, counts)
        self._steps.append(int(step))
        self._values.append(value)
        return value

    @property
    def steps(self) -> np.ndarray:
        return np.array(self._steps, dtype=np.int64)

    @property
    def values(self) -> np.ndarray:
        return np.array(self._values, dtype=np.float64)

    @property
    def last(self) -> float | None:
        return self._values[-1] if self._values else None

    def history(self) -> np.ndarray:
        """Smoothness(t) as float64 (n, 2): columns (action index, Smoothness)."""
        return np.column_stack([self.steps.astype(np.float64), self.values]).reshape(-1, 2)

    @classmethod
    def from_history(
        cls, history: np.ndarray, config: SmoothnessConfig | None = None
    ) -> SmoothnessTracker:
        """Resume a tracker from `history()` output (e.g. from a knowledge base)."""
        h = np.asarray(history, dtype=np.float64).reshape(-1, 2)
        tracker = cls(config)
        tracker._steps = [int(s) for s in h[:, 0]]
        tracker._values = [float(v) for v in h[:, 1]]
        return tracker
