"""Evaluation drives of a learned greedy policy and of the pure-pursuit baseline; issue 6's targets.

A drive starts at the track start with a non-learning learner (ε = 0, no new situations) and
stops when the vehicle leaves the road; `evaluate` drives the learned policy and the baseline on
the training track and on an unseen one.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from system_pc.experiments.settings import Settings
from system_pc.experiments.tasks import make_learner
from system_pc.experiments.training import ClosedLoop, Run

if TYPE_CHECKING:
    from system_pc.learner import Learner

#: Learning targets of issue 6: at most this many actions of learning per task ...
TARGET_MAX_ACTIONS = {"lateral": 20_000, "angle": 50_000}
#: ... then every evaluation drive stays on the road with a mean |lateral offset| <= this [m].
TARGET_MEAN_ABS_OFFSET_M = 0.3


@dataclass(frozen=True)
class DriveResult:
    """One evaluation drive from the track start: who drove, where, and how well."""

    driver: str
    track: str
    steps_requested: int
    steps_driven: int
    left_road: bool
    mean_abs_offset_m: float
    max_abs_offset_m: float
    rms_offset_m: float
    offsets_m: list[float] = field(repr=False, default_factory=list)

    @property
    def passed(self) -> bool:
        """All steps driven on the road with mean |d| <= `TARGET_MEAN_ABS_OFFSET_M`."""
        return self.passes(TARGET_MEAN_ABS_OFFSET_M)

    def passes(self, max_mean_abs_offset_m: float) -> bool:
        """All steps driven on the road with mean |d| <= ``max_mean_abs_offset_m`` [m]."""
        return (
            not self.left_road
            and self.steps_driven >= self.steps_requested
            and self.mean_abs_offset_m <= max_mean_abs_offset_m
        )

    def to_json(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        d.pop("offsets_m")
        d["passed"] = self.passed
        return d


def _drive_result(
    driver: str, track: str, steps: int, offsets: list[float], left: bool
) -> DriveResult:
    a = np.abs(np.asarray(offsets, dtype=np.float64))
    return DriveResult(
        driver=driver,
        track=track,
        steps_requested=int(steps),
        steps_driven=len(offsets),
        left_road=bool(left),
        mean_abs_offset_m=float(a.mean()) if a.size else float("nan"),
        max_abs_offset_m=float(a.max()) if a.size else float("nan"),
        rms_offset_m=float(np.sqrt(np.mean(a * a))) if a.size else float("nan"),
        offsets_m=[float(x) for x in offsets],
    )


def drive_greedy(
    learner: Learner, loop: ClosedLoop, steps: int, *, driver: str = "learned (greedy)"
) -> DriveResult:
    """Drive ``steps`` steps from the track start with a non-learning (ε = 0) learner.

    The drive stops when the vehicle leaves the road; offsets are the ground truth after each
    step.
    """
    loop.reset()
    offsets: list[float] = []
    episode_start = True
    left = False
    for _ in range(int(steps)):
        step = learner.step(loop.picture(), episode_start=episode_start)
        episode_start = False
        done = loop.step(step.action)
        offsets.append(float(loop.info["lateral_offset_m"]))
        if done:
            left = loop.offroad
            break
    return _drive_result(driver, _track_name(loop), steps, offsets, left)


def drive_baseline(loop: ClosedLoop, steps: int, *, discrete: bool = True) -> DriveResult:
    """The model-based reference: pure pursuit on the ground truth, with the same 11 commands."""
    from simulator_pc.baseline import PurePursuit

    pp = PurePursuit()
    sim = loop.env.sim
    loop.reset()
    offsets: list[float] = []
    left = False
    for _ in range(int(steps)):
        params = sim.vehicle.params
        if discrete:
            done = loop.step(pp.command(sim.road, params, sim.vehicle.state, sim.s_m))
        else:
            sim.step(pp.steer_rad(sim.road, params, sim.vehicle.state, sim.s_m))
            loop.info = sim.telemetry().as_dict()
            done = sim.done
        offsets.append(float(loop.info["lateral_offset_m"]))
        if done:
            left = loop.offroad
            break
    name = "pure pursuit (11 commands)" if discrete else "pure pursuit (continuous)"
    return _drive_result(name, _track_name(loop), steps, offsets, left)


def _track_name(loop: ClosedLoop) -> str:
    return str(getattr(loop.env.sim.road, "name", "") or "track")


def evaluate(settings: Settings, run: Run) -> tuple[list[DriveResult], list[DriveResult]]:
    """Greedy drives of the learned policy and baseline drives, on the training and unseen track."""
    snap = run.learner.snapshot({"experiment": settings.name, "run": run.label})
    learned, baseline = [], []
    for i, track in enumerate((settings.track, settings.eval_track)):
        loop = ClosedLoop(
            track,
            settings.vehicle,
            settings.noise,
            settings.seed + 7_000 + i,
            jpeg_quality=settings.jpeg_quality,
            random_start=False,
        )
        greedy = make_learner(
            run.mapping, np.random.default_rng([settings.seed, 9, i]), snapshot=snap, learn=False
        )
        learned.append(drive_greedy(greedy, loop, settings.eval_steps))
        baseline.append(drive_baseline(loop, settings.eval_steps))
    return learned, baseline
