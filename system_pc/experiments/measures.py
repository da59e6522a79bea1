"""Numbers measured on a learning run's Q tables and records, for the findings and the reports.

The greedy policy and the steering sign convention, where each situation really is (ground
truth), learning speed (`q_magnitude`, `half_time`), stability (`q_change_rms`,
`policy_flip_rate`, `tail_cv`), exploration (`rare_fraction`, `exploration_time`) and how soon
the policy settles (`policy_settle_time`). Pure functions of numpy arrays.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np


def steering_u(actions: np.ndarray | int, n_actions: int = 11) -> np.ndarray:
    """Normalised steering request of a command: ``u = 1 - 2 a / (n - 1)`` (+1 = full left)."""
    return 1.0 - 2.0 * np.asarray(actions, dtype=np.float64) / (n_actions - 1)


def greedy_actions(q: np.ndarray, counts: np.ndarray, min_count: int) -> np.ndarray:
    """Best action per situation among values updated >= ``min_count`` times; -1 if none."""
    q = np.asarray(q, dtype=np.float64)
    vis = np.asarray(counts) >= min_count
    masked = np.where(vis, q, -np.inf)
    best = np.argmax(masked, axis=1) if q.size else np.zeros(0, np.int64)
    return np.where(vis.any(axis=1), best, -1).astype(np.int64)


def situation_truth(
    states: np.ndarray, d_m: np.ndarray, psi_rad: np.ndarray, n_states: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per situation: visits, mean ground-truth lateral offset [m], mean heading error [rad].

    The learner never sees these; they tell the analysis where each situation really is.
    """
    s = np.asarray(states, dtype=np.int64)
    visits = np.bincount(s, minlength=n_states)[:n_states].astype(np.int64)
    with np.errstate(invalid="ignore", divide="ignore"):
        mean_d = np.bincount(s, weights=d_m, minlength=n_states)[:n_states] / visits
        mean_psi = np.bincount(s, weights=psi_rad, minlength=n_states)[:n_states] / visits
    return visits, mean_d, mean_psi


def q_magnitude(
    q_snapshots: Sequence[np.ndarray], n_states: int, initial_q: float = 0.0
) -> np.ndarray:
    """Mean |Q - initial| over a fixed (final) table shape; rows not yet created count as 0."""
    out = []
    for q in q_snapshots:
        n = min(q.shape[0], n_states)
        total = float(np.abs(q[:n] - initial_q).sum()) if n else 0.0
        out.append(total / max(n_states * (q.shape[1] if q.ndim == 2 else 1), 1))
    return np.array(out, dtype=np.float64)


def half_time(steps: np.ndarray, magnitude: np.ndarray, fraction: float = 0.5) -> int | None:
    """First step at which ``magnitude`` reaches ``fraction`` of its final value: learning speed."""
    m = np.asarray(magnitude, dtype=np.float64)
    if m.size == 0 or not math.isfinite(m[-1]) or m[-1] <= 0:
        return None
    idx = np.flatnonzero(m >= fraction * m[-1])
    return int(np.asarray(steps)[idx[0]]) if idx.size else None


def q_change_rms(q_snapshots: Sequence[np.ndarray], last_fraction: float = 0.3) -> float:
    """RMS change of the Q-values between consecutive snapshots over the last part of a run.

    Only rows present in both snapshots are compared. Low = stable learning.
    """
    n = len(q_snapshots)
    start = max(1, int(math.floor(n * (1.0 - last_fraction))))
    sq, cnt = 0.0, 0
    for i in range(start, n):
        a, b = q_snapshots[i - 1], q_snapshots[i]
        rows = min(a.shape[0], b.shape[0])
        if rows == 0:
            continue
        diff = b[:rows] - a[:rows]
        sq += float(np.sum(diff * diff))
        cnt += diff.size
    return math.sqrt(sq / cnt) if cnt else float("nan")


def policy_flip_rate(
    q_snapshots: Sequence[np.ndarray],
    count_snapshots: Sequence[np.ndarray],
    min_count: int,
    last_fraction: float = 0.3,
) -> float:
    """Mean fraction of situations whose greedy action changes between consecutive snapshots."""
    n = len(q_snapshots)
    start = max(1, int(math.floor(n * (1.0 - last_fraction))))
    rates = []
    for i in range(start, n):
        a = greedy_actions(q_snapshots[i - 1], count_snapshots[i - 1], min_count)
        b = greedy_actions(q_snapshots[i], count_snapshots[i], min_count)
        rows = min(a.size, b.size)
        both = (a[:rows] >= 0) & (b[:rows] >= 0)
        if both.any():
            rates.append(float(np.mean(a[:rows][both] != b[:rows][both])))
    return float(np.mean(rates)) if rates else float("nan")


def tail_cv(values: np.ndarray, last_fraction: float = 0.3) -> float:
    """Coefficient of variation (std / mean) of the last part of a series (e.g. Smoothness)."""
    y = np.asarray(values, dtype=np.float64)
    y = y[np.isfinite(y)]
    tail = y[int(math.floor(y.size * (1.0 - last_fraction))) :]
    if tail.size < 2 or tail.mean() == 0:
        return float("nan")
    return float(tail.std() / abs(tail.mean()))


def rare_fraction(
    counts: np.ndarray, min_count: int, min_row_updates: int = 0
) -> tuple[float, float, int]:
    """(never-updated fraction, rarely-updated fraction (< ``min_count``), rows used).

    Over situations whose row has >= ``min_row_updates`` updates in total (well-visited ones).
    """
    c = np.asarray(counts)
    if c.ndim != 2 or c.size == 0:
        return float("nan"), float("nan"), 0
    rows = c.sum(axis=1) >= max(min_row_updates, 1)
    if not rows.any():
        return float("nan"), float("nan"), 0
    used = c[rows]
    return float(np.mean(used == 0)), float(np.mean(used < min_count)), int(rows.sum())


def exploration_time(
    steps: np.ndarray,
    count_snapshots: Sequence[np.ndarray],
    *,
    min_count: int,
    coverage: float = 0.9,
    weighted: bool = True,
) -> int | None:
    """First step at which ``coverage`` of the Q-values were updated >= ``min_count`` times.

    ``weighted``: each situation's share of explored values counts with its share of all
    updates at the end of the run — how much of the driving the agent has explored, so that a
    situation met a handful of times (the lost road, a far edge) cannot hold the measure back
    alone. Unweighted: the plain fraction of the final table's values. None if never reached.
    """
    if not count_snapshots:
        return None
    final = np.asarray(count_snapshots[-1])
    if final.size == 0 or final.sum() == 0:
        return None
    n_rows, n_actions = final.shape
    w = final.sum(axis=1).astype(np.float64) if weighted else np.ones(n_rows)
    w /= w.sum()
    for step, c in zip(steps, count_snapshots, strict=True):
        c = np.asarray(c)
        explored = np.zeros(n_rows)
        rows = min(c.shape[0], n_rows)
        explored[:rows] = np.mean(c[:rows] >= min_count, axis=1)
        if float(w @ explored) >= coverage - 1e-12:
            return int(step)
    return None


def policy_settle_time(
    steps: np.ndarray,
    q_snapshots: Sequence[np.ndarray],
    count_snapshots: Sequence[np.ndarray],
    min_count: int,
    agreement: float = 0.9,
) -> int | None:
    """First step after which the greedy policy agrees with the final one on >= ``agreement``
    of the final policy's situations, for good."""
    if not q_snapshots:
        return None
    final = greedy_actions(q_snapshots[-1], count_snapshots[-1], min_count)
    rows = np.flatnonzero(final >= 0)
    if rows.size == 0:
        return None
    ok = []
    for q, c in zip(q_snapshots, count_snapshots, strict=True):
        g = greedy_actions(q, c, min_count)
        have = rows[rows < g.size]
        agree = int(np.sum(g[have] == final[have]))
        ok.append(agree >= agreement * rows.size)
    # last index where it did not agree
    bad = [i for i, v in enumerate(ok) if not v]
    if not bad:
        return int(steps[0])
    if bad[-1] + 1 >= len(ok):
        return None
    return int(steps[bad[-1] + 1])
