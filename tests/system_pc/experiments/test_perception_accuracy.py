"""Perception against the simulator's ground truth, for every analog-link preset (issue targets).

Frames: the baseline driving every built-in track with every vehicle preset, with a random
steering perturbation (off-centre poses, heading errors), each run starting cold at a random pose,
through the analog link and the JPEG codec (`system_pc.experiments.perception_accuracy`). To keep
the suite fast this test renders 2 runs x 25 frames per track x vehicle = 450 frames per preset;
the >= 1,000 frame evaluation per preset is `bench/perception_accuracy.py` (its figures are in the
report).

The camera-on-monitor and harsh links see the screen in perspective; as on a real set-up their
camera is calibrated first (a homography, `system_pc.perception.calibration`) on a separate drive
through the same link. Perception is told the distance driven per frame (the System-PC has the
speed from the vehicle's CAN state).
"""

from __future__ import annotations

import pytest

from system_pc.experiments.perception_accuracy import EvalSettings, evaluate

TARGETS = {
    # preset: (p95 lateral-offset error [m], minimum usable fraction)
    "clean": (0.10, 0.98),
    "svideo": (0.15, 0.98),
    "camera-on-monitor": (0.30, 0.98),  # no target in the issue; held to the harsh one
    "harsh": (0.30, 0.98),
}


@pytest.fixture(scope="module")
def results() -> dict[str, dict[str, float]]:
    out = {}
    for preset in TARGETS:
        out[preset] = evaluate(
            EvalSettings(
                preset=preset,
                runs_per_pair=2,
                run_frames=25,
                seed=11,
                calibrate=preset in ("camera-on-monitor", "harsh"),
            )
        )
    return out


@pytest.mark.parametrize("preset", list(TARGETS))
def test_lateral_offset_and_usable_frames(
    results: dict[str, dict[str, float]], preset: str
) -> None:
    r = results[preset]
    p95_max, usable_min = TARGETS[preset]
    assert r["frames"] >= 400
    assert r["usable_fraction"] >= usable_min, r
    assert r["lateral_p95_m"] <= p95_max, r


@pytest.mark.parametrize(
    ("preset", "heading_p95_max", "mark_p95_max", "detection_min"),
    [
        ("clean", 0.03, 1.0, 0.90),
        ("svideo", 0.04, 1.5, 0.90),
        ("camera-on-monitor", 0.10, 3.0, 0.75),
        ("harsh", 0.12, 5.0, 0.55),
    ],
)
def test_heading_mark_positions_and_detection_rate(
    results: dict[str, dict[str, float]],
    preset: str,
    heading_p95_max: float,
    mark_p95_max: float,
    detection_min: float,
) -> None:
    r = results[preset]
    assert r["heading_p95_rad"] <= heading_p95_max, r
    assert r["mark_p95_px"] <= mark_p95_max, r
    assert r["detection_rate"] >= detection_min, r


def test_noise_degrades_in_order(results: dict[str, dict[str, float]]) -> None:
    """Harsher links cost accuracy (a sanity check that the noise reached perception)."""
    assert (
        results["clean"]["mark_p95_px"]
        < results["svideo"]["mark_p95_px"]
        < results["harsh"]["mark_p95_px"]
    )
    assert results["clean"]["detection_rate"] > results["harsh"]["detection_rate"]


def test_calibration_reduced_the_residual(results: dict[str, dict[str, float]]) -> None:
    for preset in ("camera-on-monitor", "harsh"):
        r = results[preset]
        assert r["calibration_rms_after_px"] < r["calibration_rms_before_px"], r
