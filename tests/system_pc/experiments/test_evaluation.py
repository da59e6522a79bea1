"""The evaluation drives (`system_pc.experiments.evaluation`): learned greedy and baseline."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from system_pc.experiments.evaluation import drive_baseline, drive_greedy
from system_pc.experiments.training import ClosedLoop


def test_drives_stop_when_leaving_the_road_and_baseline_keeps_to_it(
    constant_driver: Callable[[int], Any],
) -> None:
    loop = ClosedLoop("gentle", "compact", "clean", 0)
    sharp: Any = constant_driver(10)
    r = drive_greedy(sharp, loop, 400)
    assert r.left_road and r.steps_driven < 400 and not r.passed
    assert r.offsets_m[-1] < -loop.half_width_m  # off to the right
    b = drive_baseline(loop, 400)
    assert not b.left_road and b.steps_driven == 400
    assert b.mean_abs_offset_m < 0.3 and b.passed
