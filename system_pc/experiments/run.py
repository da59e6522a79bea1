"""The paper's experiments (§6), in-process and faster than real time: each one from its learning
runs to its report.

Each experiment closes the loop of the two PCs inside one process — the simulator renders the
camera picture (`simulator_pc.env.RoadEnv`), the analog link degrades it (`bridge.noise
.AnalogLink`), it goes through a JPEG round trip like the zenoh video, and the System-PC's
`Learner` turns it into a steering command — with no links, so it runs as fast as the CPU
allows. The learner sees only pictures: the simulator's ground truth (lateral offset, heading
error) is recorded beside every action for the figures and the findings, never given to it.

Experiments (defaults: full budgets; ``--quick`` runs CI-sized ones):

- ``lateral`` — task (a), Figs. 4-6: situations are lateral position classes R1 (left edge) ..
  R11 (right edge), reward = lateral deviation (`tasks.TASKS`, `tasks.TASK_REWARD`). The paper calls
  it converged when from every edge situation the best action leads to the centre. Also:
  Smoothness rises while major learning happens and falls as the system converges (Fig. 5).
- ``angle`` — task (b): learn the driving angle; the best action depends on the situation, so
  the maximum Q sits at a different action per state.
- ``alpha`` — α = 0.1 vs 0.5 on task (b), ~7,000 actions each (Figs. 7-8): 0.1 learns slower
  but more stable.
- ``epsilon`` — ε = 0.1 vs 1.0 (Fig. 9): with little exploration some actions are almost never
  tried.
- ``situations`` — granularity of the situations vs learning time: more situations, a more
  complex state space, longer tests needed.
- ``chain`` — Fig. 2 / eq. 8: `system_pc.learning.chain.main` (the command line forwards it).

``lateral`` and ``angle`` also check the learning targets of issue 6: after <= 20,000 (lateral)
and <= 50,000 (angle) actions the greedy policy (ε = 0) drives ``--eval-steps`` (2,000) steps
on its training track and on an unseen built-in track without leaving the road, with mean
|lateral offset| <= 0.3 m; the pure-pursuit baseline's figures stand beside them.

`run_experiment` runs one, judges its findings (`system_pc.experiments.findings`) and writes
its report into ``Settings.out`` (default ``runs/experiments/NAME``): PNG figures, ``NAME.json``
and ``NAME.md``.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from system_pc.errors import ConfigError
from system_pc.experiments.evaluation import (
    TARGET_MAX_ACTIONS,
    TARGET_MEAN_ABS_OFFSET_M,
    DriveResult,
    evaluate,
)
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
from system_pc.experiments.measures import (
    exploration_time,
    greedy_actions,
    policy_settle_time,
    q_magnitude,
)
from system_pc.experiments.report import Report, write_report
from system_pc.experiments.settings import Settings
from system_pc.experiments.tasks import learner_mapping
from system_pc.experiments.training import Run, learning_run
from system_pc.learning.smoothness import spline_q

#: Granularities (number of situation classes per measured quantity) of ``situations``.
GRANULARITIES = (5, 11, 21)
GRANULARITIES_QUICK = (3, 5, 7)


# --------------------------------------------------------------------------------------------
# Figures of one run


def _run_figures(settings: Settings, run: Run, prefix: str, title: str) -> list[str]:
    from system_pc.experiments import figures as figs

    out = settings.out
    r = run.record
    files = []
    q, counts = r.ordered(r.q), r.ordered(r.counts)
    splined = spline_q(q, counts, settings.smoothness_lam, settings.min_count)
    labels = [r.labels[i] for i in r.row_order] if len(r.labels) == r.q.shape[0] else None
    files.append(
        figs.plot_q_space(
            out / f"{prefix}qspace.png",
            q,
            splined,
            counts,
            settings.min_count,
            title=f"{title}: Q state space after {r.n} actions",
            labels=labels,
        )
    )
    ok = np.isfinite(r.tderr)
    steps = np.arange(1, r.n + 1)
    files.append(
        figs.plot_series(
            out / f"{prefix}tderr.png",
            {"TDerr": (steps[ok], r.tderr[ok])},
            title=f"{title}: TDerr(t) (eq. 3)",
            ylabel="TDerr",
            smooth_window=max(1, min(500, r.n // 20)),
        )
    )
    files.append(
        figs.plot_series(
            out / f"{prefix}smoothness.png",
            {"Smoothness": (r.smoothness_steps, r.smoothness_values)},
            title=f"{title}: Smoothness(t) (§6.2)",
            ylabel="Smoothness",
        )
    )
    files.append(
        figs.plot_counts(
            out / f"{prefix}counts.png",
            {title: counts},
            title="updates per Q-value",
            min_count=settings.min_count,
            labels={title: labels} if labels else None,
        )
    )
    return [str(f) for f in files]


def _drive_figure(
    settings: Settings,
    learned: Sequence[DriveResult],
    baseline: Sequence[DriveResult],
    half_width_m: float,
) -> str:
    from system_pc.experiments import figures as figs

    drives = {f"{d.driver} on {d.track}": np.array(d.offsets_m) for d in [*learned, *baseline]}
    return str(
        figs.plot_drives(
            settings.out / "evaluation.png",
            drives,
            title="evaluation drives: lateral offset (ground truth)",
            half_width_m=half_width_m,
            limit_m=TARGET_MEAN_ABS_OFFSET_M,
        )
    )


def _smoothness_figure(settings: Settings, name: str, runs: Sequence[Run], title: str) -> str:
    """Smoothness(t) of several runs in one figure."""
    from system_pc.experiments import figures as figs

    series = {r.label: (r.record.smoothness_steps, r.record.smoothness_values) for r in runs}
    return str(figs.plot_series(settings.out / name, series, title=title, ylabel="Smoothness"))


def _counts_figure(settings: Settings, name: str, runs: Sequence[Run], title: str) -> str:
    """The update counts of several runs, one panel each."""
    from system_pc.experiments import figures as figs

    counts = {r.label: r.record.ordered(r.record.counts) for r in runs}
    return str(
        figs.plot_counts(settings.out / name, counts, title=title, min_count=settings.min_count)
    )


def _add_runs(settings: Settings, report: Report, runs: Sequence[Run]) -> None:
    """Each run's summary and its own figures (file names prefixed with its label)."""
    for run in runs:
        report.runs[run.label] = run.summary()
        report.files += _run_figures(settings, run, run.label.replace("=", "") + "_", run.label)


# --------------------------------------------------------------------------------------------
# The experiments


def experiment_task(settings: Settings, task: str) -> Report:
    """``lateral`` / ``angle``: learn the task, check the paper's finding and the targets."""
    report = Report(task, settings)
    run = learning_run(settings, task, learner_mapping(settings, task))
    visits, mean_d, mean_psi = run.truth()
    r = run.record
    found = np.array([label != "lost" for label in r.labels], bool)
    eligible = found if found.shape == visits.shape else None
    if task == "lateral":
        report.findings.append(
            lateral_finding(
                r.q,
                r.counts,
                mean_d,
                visits,
                run.half_width_m,
                min_count=settings.min_count,
                min_visits=_min_visits(settings),
                labels=r.labels,
                eligible=eligible,
            )
        )
    else:
        # judged on the situations met in >= 0.5 % of the actions: the ones whose values had
        # time to converge (rarely met ones still carry their first, noisy estimates)
        report.findings.append(
            angle_finding(
                r.q,
                r.counts,
                mean_psi,
                mean_d,
                visits,
                min_count=settings.min_count,
                min_visits=max(3, settings.actions // 200),
                eligible=eligible,
            )
        )
    report.findings.append(smoothness_rise_fall_finding(r.smoothness_steps, r.smoothness_values))
    learned, baseline = evaluate(settings, run)
    report.findings.append(
        target_finding(task, r.n, learned, baseline, max_actions=TARGET_MAX_ACTIONS[task])
    )
    report.runs[task] = run.summary()
    report.runs[task]["situation_table"] = _situation_table(
        run, visits, mean_d, mean_psi, settings.min_count
    )
    report.files += _run_figures(settings, run, "", task)
    report.files.append(_drive_figure(settings, learned, baseline, run.half_width_m))
    return report


def _min_visits(settings: Settings) -> int:
    """Visits an edge situation needs before `lateral_finding` judges it (3 .. 20)."""
    return max(3, min(20, settings.actions // 200))


def _situation_table(
    run: Run, visits: np.ndarray, mean_d: np.ndarray, mean_psi: np.ndarray, min_count: int
) -> list[dict[str, Any]]:
    r = run.record
    best = greedy_actions(r.q, r.counts, min_count)
    rows = []
    for s in r.row_order:
        rows.append(
            {
                "situation": r.labels[s] if s < len(r.labels) else str(s),
                "visits": int(visits[s]),
                "mean_d_m": float(mean_d[s]) if visits[s] else None,
                "mean_heading_error_rad": float(mean_psi[s]) if visits[s] else None,
                "greedy_action": int(best[s]),
                "updates": int(r.counts[s].sum()),
            }
        )
    return rows


def experiment_alpha(settings: Settings) -> Report:
    """``alpha``: α = 0.1 vs 0.5 on task (b) (Figs. 7-8)."""
    from system_pc.experiments import figures as figs

    report = Report("alpha", settings)
    runs = []
    for alpha in (0.1, 0.5):
        label = f"alpha={alpha:g}"
        # same seed for both: the same starts, noise and exploration draws, only alpha differs
        runs.append(
            learning_run(
                settings, label, learner_mapping(settings, "angle", agent={"alpha": alpha})
            )
        )
    curves = [
        RunCurves(
            r.label,
            r.record.snapshot_steps,
            r.record.q_snapshots,
            r.record.count_snapshots,
            r.record.smoothness_values,
        )
        for r in runs
    ]
    report.findings.append(alpha_finding(curves[0], curves[1], min_count=settings.min_count))
    _add_runs(settings, report, runs)
    report.files.append(
        _smoothness_figure(
            settings, "smoothness_alpha.png", runs, "Smoothness(t), α = 0.1 vs 0.5 (Figs. 7-8)"
        )
    )
    mags = {
        r.label: (r.record.snapshot_steps, q_magnitude(r.record.q_snapshots, r.record.q.shape[0]))
        for r in runs
    }
    report.files.append(
        str(
            figs.plot_series(
                settings.out / "q_magnitude_alpha.png",
                mags,
                title="learning progress: mean |Q|",
                ylabel="mean |Q|",
            )
        )
    )
    return report


def experiment_epsilon(settings: Settings) -> Report:
    """``epsilon``: ε = 0.1 vs 1.0 on task (b) (Fig. 9)."""
    report = Report("epsilon", settings)
    runs = []
    for eps in (0.1, 1.0):
        label = f"epsilon={eps:g}"
        runs.append(
            learning_run(
                settings,
                label,
                learner_mapping(settings, "angle", agent={"epsilon": eps, "epsilon_final": None}),
            )
        )
    min_row = max(2 * runs[0].record.n_actions, min(50, settings.actions // 50))
    report.findings.append(
        epsilon_finding(
            runs[0].record.counts,
            runs[1].record.counts,
            min_count=settings.min_count,
            min_row_updates=min_row,
        )
    )
    _add_runs(settings, report, runs)
    report.files.append(
        _counts_figure(
            settings, "counts_epsilon.png", runs, "updates per Q-value: ε = 0.1 vs 1.0 (Fig. 9)"
        )
    )
    return report


def experiment_situations(settings: Settings) -> Report:
    """``situations``: task (a) at several granularities, learning time vs situations (§6.3)."""
    from system_pc.experiments import figures as figs

    report = Report("situations", settings)
    grans = GRANULARITIES_QUICK if settings.quick else GRANULARITIES
    runs, n_sit, times, settle = [], [], [], []
    for g in grans:
        run = learning_run(
            settings, f"granularity={g}", learner_mapping(settings, "lateral", granularity=g)
        )
        r = run.record
        runs.append(run)
        n_sit.append(int(r.q.shape[0]))
        times.append(
            exploration_time(
                r.snapshot_steps, r.count_snapshots, min_count=settings.min_count, coverage=0.9
            )
        )
        settle.append(
            policy_settle_time(
                r.snapshot_steps, r.q_snapshots, r.count_snapshots, settings.min_count
            )
        )
    measure = (
        f"exploration time (actions until 90 % of the Q-values, weighted by how often "
        f"their situation was met, were updated >= {settings.min_count} times)"
    )
    report.findings.append(situations_finding(n_sit, times, settings.actions, measure=measure))
    for run, t, st in zip(runs, times, settle, strict=True):
        report.runs[run.label] = run.summary() | {
            "exploration_time_actions": t,
            "policy_settle_time_actions": st,
        }
    report.files.append(
        str(
            figs.plot_xy(
                settings.out / "learning_time.png",
                n_sit,
                {
                    "exploration time": [t if t is not None else float("nan") for t in times],
                    "policy settle time": [t if t is not None else float("nan") for t in settle],
                },
                title="learning time vs number of situations",
                xlabel="situations",
                ylabel="actions",
            )
        )
    )
    report.files.append(
        _smoothness_figure(
            settings, "smoothness_situations.png", runs, "Smoothness(t) per granularity"
        )
    )
    report.files.append(
        _counts_figure(
            settings, "counts_situations.png", runs, "updates per Q-value per granularity"
        )
    )
    return report


def run_experiment(settings: Settings) -> Report:
    """Run the experiment ``settings.name``, write its report, and return it."""
    if settings.name in ("lateral", "angle"):
        report = experiment_task(settings, settings.name)
    elif settings.name == "alpha":
        report = experiment_alpha(settings)
    elif settings.name == "epsilon":
        report = experiment_epsilon(settings)
    elif settings.name == "situations":
        report = experiment_situations(settings)
    else:  # pragma: no cover - argparse restricts the names
        raise ConfigError(f"unknown experiment {settings.name!r}")
    if settings.quick:
        report.notes.append(
            "--quick: CI-sized budgets that exercise the code; the verdicts "
            "are not expected to hold at this size."
        )
    write_report(report)
    return report
