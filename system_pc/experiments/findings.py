"""The paper's findings as verdicts: pure functions of numbers, testable on hand-made tables.

Each function states one claim of the paper (or a learning target of issue 6), the criterion it
is judged by, and returns a `Finding` with the numbers measured for it: `lateral_finding` (task
(a), Figs. 4-5), `smoothness_rise_fall_finding` (Fig. 5), `angle_finding` (task (b)),
`alpha_finding` (Figs. 7-8), `epsilon_finding` (Fig. 9), `situations_finding` (§6.3) and
`target_finding` (issue 6).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from system_pc.experiments.evaluation import TARGET_MEAN_ABS_OFFSET_M, DriveResult
from system_pc.experiments.measures import (
    greedy_actions,
    half_time,
    policy_flip_rate,
    q_change_rms,
    q_magnitude,
    rare_fraction,
    steering_u,
    tail_cv,
)


@dataclass(frozen=True)
class Finding:
    """One claim of the paper, the numbers measured for it, and whether they reproduce it."""

    key: str
    claim: str
    criterion: str
    reproduced: bool
    numbers: dict[str, Any]
    kind: str = "paper"
    """``"paper"``: a finding of the paper; ``"target"``: a learning target of issue 6."""

    def to_json(self) -> dict[str, Any]:
        return {
            "key": self.key,
            "kind": self.kind,
            "claim": self.claim,
            "criterion": self.criterion,
            "reproduced": bool(self.reproduced),
            "numbers": jsonable(self.numbers),
        }


def jsonable(obj: Any) -> Any:
    """A JSON-ready copy: numpy values as Python ones, floats to 6 decimals, NaN and inf as None."""
    if isinstance(obj, Mapping):
        return {str(k): jsonable(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return jsonable(obj.tolist())
    if isinstance(obj, np.integer | np.bool_):
        return obj.item()
    if isinstance(obj, float | np.floating):
        f = float(obj)
        return round(f, 6) if math.isfinite(f) else None
    return obj


def lateral_finding(
    q: np.ndarray,
    counts: np.ndarray,
    mean_d_m: np.ndarray,
    visits: np.ndarray,
    half_width_m: float,
    *,
    min_count: int = 3,
    min_visits: int = 20,
    edge_fraction: float = 0.4,
    labels: Sequence[str] | None = None,
    eligible: np.ndarray | None = None,
) -> Finding:
    """Task (a): from every edge situation the best action leads to the centre (Figs. 4-5).

    Edge situations: position classes (``eligible``, default all; the lost-road situation is
    none) visited >= ``min_visits`` times, mean |d| >= ``edge_fraction`` of the half width.
    "Leads to the centre": the greedy command steers towards the centreline, i.e. right
    (u < 0) when the vehicle is left of it (d > 0) and left when it is right. Reproduced when
    there is at least one edge situation on each side and all of them steer to the centre.
    """
    n_actions = np.asarray(q).shape[1] if np.ndim(q) == 2 else 11
    best = greedy_actions(q, counts, min_count)
    mean_d = np.asarray(mean_d_m, dtype=np.float64)
    v = np.asarray(visits)
    ok = np.ones(v.shape, bool) if eligible is None else np.asarray(eligible, bool)
    edge = (
        ok
        & (v >= min_visits)
        & np.isfinite(mean_d)
        & (np.abs(mean_d) >= edge_fraction * half_width_m)
    )
    rows: list[dict[str, Any]] = []
    ok_all = True
    n_ok = 0
    for s in (int(i) for i in np.flatnonzero(edge)):
        a = int(best[s])
        u = float(steering_u(a, n_actions)) if a >= 0 else float("nan")
        to_centre = a >= 0 and u * float(mean_d[s]) < 0
        ok_all &= bool(to_centre)
        n_ok += int(to_centre)
        name = labels[s] if labels is not None and s < len(labels) else str(s)
        rows.append(
            {
                "situation": name,
                "mean_d_m": float(mean_d[s]),
                "visits": int(v[s]),
                "greedy_action": a,
                "steers_to_centre": bool(to_centre),
            }
        )
    left = int(np.sum(edge & (mean_d > 0)))
    right = int(np.sum(edge & (mean_d < 0)))
    return Finding(
        key="edges_steer_to_centre",
        claim="converged: from every edge situation the best action leads to the centre",
        criterion=f"edge situations (>= {min_visits} visits, |mean d| >= {edge_fraction:g} x "
        f"half width) on both sides, and every greedy action steers towards the centreline",
        reproduced=bool(left >= 1 and right >= 1 and ok_all),
        numbers={
            "edge_situations_left": left,
            "edge_situations_right": right,
            "edge_situations_steering_to_centre": n_ok,
            "edge_situations": len(rows),
            "per_situation": rows,
        },
    )


def smoothness_rise_fall_finding(
    steps: np.ndarray, values: np.ndarray, *, min_drop: float = 0.2, tail_fraction: float = 0.2
) -> Finding:
    """Fig. 5: Smoothness rises while major learning happens and falls as the system converges.

    Reproduced when the peak lies before the final ``tail_fraction`` of the run and the final
    value is at least ``min_drop`` (relative) below the peak.
    """
    x = np.asarray(steps, dtype=np.float64)
    y = np.asarray(values, dtype=np.float64)
    ok = np.isfinite(y)
    x, y = x[ok], y[ok]
    if y.size < 3 or not np.any(y > 0):
        return Finding(
            "smoothness_rise_fall",
            "Smoothness rises, then falls as Q converges",
            "not enough Smoothness samples",
            False,
            {"samples": int(y.size)},
        )
    i = int(np.argmax(y))
    peak, final = float(y[i]), float(y[-1])
    drop = (peak - final) / peak if peak > 0 else 0.0
    cut = x[0] + (1.0 - tail_fraction) * (x[-1] - x[0])
    rose = peak > float(y[0])
    reproduced = bool(rose and x[i] <= cut and drop >= min_drop)
    return Finding(
        key="smoothness_rise_fall",
        claim="Smoothness rises while major learning happens and falls as the system converges",
        criterion=f"peak before the last {tail_fraction:.0%} of the run and final value >= "
        f"{min_drop:.0%} below the peak",
        reproduced=reproduced,
        numbers={
            "peak": peak,
            "peak_at_action": int(x[i]),
            "final": final,
            "first": float(y[0]),
            "relative_drop": drop,
            "run_actions": int(x[-1]),
        },
    )


def _spearman(a: np.ndarray, b: np.ndarray) -> float:
    from scipy.stats import spearmanr

    if a.size < 3 or np.all(a == a[0]) or np.all(b == b[0]):
        return float("nan")
    return float(spearmanr(a, b).statistic)


#: Distance ahead [m] at which `angle_finding` judges where a situation's vehicle is heading.
RESTORING_LOOKAHEAD_M = 10.0


def angle_finding(
    q: np.ndarray,
    counts: np.ndarray,
    mean_psi_rad: np.ndarray,
    mean_d_m: np.ndarray,
    visits: np.ndarray,
    *,
    min_count: int = 3,
    min_visits: int = 20,
    min_distinct: int = 3,
    min_rho: float = 0.3,
    lookahead_m: float = RESTORING_LOOKAHEAD_M,
    eligible: np.ndarray | None = None,
) -> Finding:
    """Task (b): the best action depends on the situation (max Q at a different action per state).

    Over situations (``eligible``, default all; the lost road is none) visited >= ``min_visits``
    times: the greedy actions take at least ``min_distinct`` different values, and they are no
    arbitrary pattern but steer back: the
    Spearman correlation of the greedy steering request u with the restoring direction
    ``-(psi + d / lookahead_m)`` (where the vehicle would be ``lookahead_m`` ahead, negated) is
    >= ``min_rho``. The correlations with heading and offset alone are reported beside it.
    """
    n_actions = np.asarray(q).shape[1] if np.ndim(q) == 2 else 11
    best = greedy_actions(q, counts, min_count)
    v = np.asarray(visits)
    psi_all = np.asarray(mean_psi_rad, dtype=np.float64)
    d_all = np.asarray(mean_d_m, dtype=np.float64)
    ok = np.ones(v.shape, bool) if eligible is None else np.asarray(eligible, bool)
    use = ok & (v >= min_visits) & (best >= 0) & np.isfinite(psi_all) & np.isfinite(d_all)
    a = best[use]
    u = steering_u(a, n_actions)
    psi, d = psi_all[use], d_all[use]
    restoring = -(psi + d / lookahead_m)
    distinct = int(np.unique(a).size)
    rho = _spearman(u, restoring)
    reproduced = bool(distinct >= min_distinct and math.isfinite(rho) and rho >= min_rho)
    return Finding(
        key="best_action_depends_on_situation",
        claim="the best action depends on the situation: the maximum Q sits at a different "
        "action per state",
        criterion=f">= {min_distinct} distinct greedy actions over situations with >= "
        f"{min_visits} visits, and Spearman(u_greedy, -(heading error + offset / "
        f"{lookahead_m:g} m)) >= {min_rho}",
        reproduced=reproduced,
        numbers={
            "situations_used": int(use.sum()),
            "distinct_greedy_actions": distinct,
            "greedy_action_histogram": np.bincount(a, minlength=n_actions).tolist()
            if a.size
            else [0] * n_actions,
            "spearman_u_vs_restoring_direction": rho,
            "spearman_u_vs_heading_error": _spearman(u, psi),
            "spearman_u_vs_lateral_offset": _spearman(u, d),
        },
    )


@dataclass(frozen=True)
class RunCurves:
    """The learning curves of one run that `alpha_finding` compares."""

    label: str
    snapshot_steps: np.ndarray
    q_snapshots: list[np.ndarray]
    count_snapshots: list[np.ndarray]
    smoothness_values: np.ndarray


def alpha_metrics(run: RunCurves, min_count: int, last_fraction: float = 0.3) -> dict[str, Any]:
    """Learning speed (half time of mean |Q|) and stability over the last ``last_fraction``."""
    n_states = run.q_snapshots[-1].shape[0] if run.q_snapshots else 0
    mag = q_magnitude(run.q_snapshots, n_states)
    return {
        "half_time_actions": half_time(run.snapshot_steps, mag),
        "final_mean_abs_q": float(mag[-1]) if mag.size else float("nan"),
        "q_change_rms_last": q_change_rms(run.q_snapshots, last_fraction),
        "policy_flip_rate_last": policy_flip_rate(
            run.q_snapshots, run.count_snapshots, min_count, last_fraction
        ),
        "smoothness_cv_last": tail_cv(run.smoothness_values, last_fraction),
    }


def alpha_finding(
    small: RunCurves, large: RunCurves, *, min_count: int = 3, last_fraction: float = 0.3
) -> Finding:
    """Figs. 7-8: a small α learns slower but more stable than a large one.

    Slower: the mean |Q| reaches half its final value later (half time). More stable: smaller
    RMS change of the Q-values between consecutive snapshots over the last ``last_fraction``.
    Policy flip rate and the Smoothness coefficient of variation are reported beside them.
    """
    ms = alpha_metrics(small, min_count, last_fraction)
    ml = alpha_metrics(large, min_count, last_fraction)
    hs, hl = ms["half_time_actions"], ml["half_time_actions"]
    slower = hs is not None and hl is not None and hs > hl
    stable = (
        math.isfinite(ms["q_change_rms_last"])
        and math.isfinite(ml["q_change_rms_last"])
        and ms["q_change_rms_last"] < ml["q_change_rms_last"]
    )
    return Finding(
        key="small_alpha_slower_but_stabler",
        claim=f"{small.label} learns slower but more stable than {large.label}",
        criterion="slower: later half time of mean |Q|; more stable: smaller RMS change of Q "
        f"between snapshots over the last {last_fraction:.0%} of the run",
        reproduced=bool(slower and stable),
        numbers={
            small.label: ms,
            large.label: ml,
            "slower": bool(slower),
            "more_stable": bool(stable),
        },
    )


def epsilon_finding(
    counts_low: np.ndarray,
    counts_high: np.ndarray,
    *,
    eps_low: float = 0.1,
    eps_high: float = 1.0,
    min_count: int = 3,
    min_row_updates: int = 50,
    min_gap: float = 0.1,
) -> Finding:
    """Fig. 9: with little exploration some actions are (almost) never tried; with ε = 1 all are.

    Over well-visited situations (>= ``min_row_updates`` updates), the fraction of Q-values
    updated fewer than ``min_count`` times must be at least ``min_gap`` higher with
    ``eps_low`` than with ``eps_high``. The share of updates on the 5 middle actions is reported.
    """
    never_l, rare_l, rows_l = rare_fraction(counts_low, min_count, min_row_updates)
    never_h, rare_h, rows_h = rare_fraction(counts_high, min_count, min_row_updates)

    def middle_share(c: np.ndarray) -> float:
        c = np.asarray(c, dtype=np.float64)
        if c.size == 0 or c.sum() == 0:
            return float("nan")
        mid = c.shape[1] // 2
        return float(c[:, max(mid - 2, 0) : mid + 3].sum() / c.sum())

    reproduced = bool(
        math.isfinite(rare_l) and math.isfinite(rare_h) and rare_l - rare_h >= min_gap
    )
    lo, hi = f"epsilon={eps_low:g}", f"epsilon={eps_high:g}"
    return Finding(
        key="low_epsilon_leaves_actions_untried",
        claim=f"{lo} leaves actions almost never tried (local convergence); {hi} explores all",
        criterion=f"over situations with >= {min_row_updates} updates: fraction of Q-values "
        f"updated < {min_count} times is >= {min_gap:g} higher with {lo} than with {hi}",
        reproduced=reproduced,
        numbers={
            lo: {
                "never_updated_fraction": never_l,
                "rarely_updated_fraction": rare_l,
                "situations_used": rows_l,
                "middle_actions_update_share": middle_share(counts_low),
                "situations": int(np.shape(counts_low)[0]),
            },
            hi: {
                "never_updated_fraction": never_h,
                "rarely_updated_fraction": rare_h,
                "situations_used": rows_h,
                "middle_actions_update_share": middle_share(counts_high),
                "situations": int(np.shape(counts_high)[0]),
            },
        },
    )


def situations_finding(
    n_situations: Sequence[int], times: Sequence[int | None], budget: int, *, measure: str
) -> Finding:
    """More situations -> a more complex state space -> longer learning (§6.3, Fig. 9).

    Reproduced when the learning time strictly increases with the number of situations; a run
    that never got there within ``budget`` counts as longer than the budget, but two such runs
    cannot be ordered, so that is not reproduced.
    """
    order = np.argsort(np.asarray(n_situations))
    ns = [int(n_situations[i]) for i in order]
    ts = [times[i] for i in order]
    increasing = True
    for a, b in zip(ts, ts[1:], strict=False):
        # the smaller state space never converged, or the larger one was not slower
        if a is None or (b is not None and b <= a):
            increasing = False
    if len(ts) < 2 or all(t is None for t in ts):
        increasing = False
    return Finding(
        key="more_situations_longer_learning",
        claim="more situations make the state space more complex and learning take longer",
        criterion=f"{measure} strictly increases with the number of situations "
        f"(not reached within {budget} actions = longer than the budget)",
        reproduced=bool(increasing),
        numbers={"n_situations": ns, "learning_time_actions": ts, "budget_actions": int(budget)},
    )


def target_finding(
    task: str,
    actions: int,
    drives: Sequence[DriveResult],
    baseline: Sequence[DriveResult],
    *,
    max_actions: int,
    max_mean_abs_offset_m: float = TARGET_MEAN_ABS_OFFSET_M,
) -> Finding:
    """Issue 6's learning target: after <= ``max_actions`` actions the greedy policy drives the
    full evaluation on every track without leaving the road, mean |d| <=
    ``max_mean_abs_offset_m`` (0.3 m by default)."""
    ok = (
        actions <= max_actions
        and bool(drives)
        and all(d.passes(max_mean_abs_offset_m) for d in drives)
    )
    return Finding(
        key="learning_target",
        claim=f"after <= {max_actions} actions the greedy policy drives on its training track "
        f"and an unseen track without leaving the road, mean |lateral offset| <= "
        f"{max_mean_abs_offset_m} m",
        criterion=f"{task}: learned with {actions} actions (<= {max_actions}); every drive "
        "completes all steps on the road with the mean |d| bound",
        reproduced=bool(ok),
        kind="target",
        numbers={
            "actions": int(actions),
            "learned": [d.to_json() for d in drives],
            "baseline": [d.to_json() for d in baseline],
        },
    )
