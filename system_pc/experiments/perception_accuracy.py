"""Perception measured against the simulator's ground truth: the evaluation behind the targets.

Frames are rendered on the built-in tracks with every vehicle preset while the pure-pursuit
baseline drives, with a random steering perturbation (an Ornstein-Uhlenbeck process) mixed in
so that the frames cover off-centre poses and heading errors. Each run starts at a seeded random
pose and lasts ``run_frames`` consecutive frames (perception tracks across frames, as in the real
loop; a run start is a jump that forces the full search). Every frame goes through the analog
link (`bridge.noise.AnalogLink`, one link per evaluation, stateful like a real capture path) and
the JPEG codec of the video link (`bridge.frame`), then through `Perception`.

Measured per frame: mark-position error [px] of every found mark against the rendered ground
truth (the mark's centre column on the scan row), lateral-offset error [m] and heading error
[rad] against the telemetry, and whether the frame was usable (the road found). The detection
rate counts found marks among the marks the ground truth puts in view on the scan rows; a found
mark more than ``MISMATCH_PX`` from its true column counts as a mismatch. A frame *fails* when
the road is not found or its lateral offset is off by more than ``GROSS_ERROR_M``.

This module imports the simulator: it is test and benchmark tooling, never used by the
System-PC at run time (which knows its camera only through `CameraModel`).

CLI (`python -m system_pc.experiments.perception_accuracy --help`) prints the figures;
``--json`` adds a machine-readable last line.
"""

from __future__ import annotations

import argparse
import functools
import json
import math
import sys
import time
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from typing import ClassVar

import numpy as np
from numpy.typing import NDArray

from bridge.frame import decode_jpeg, encode_jpeg
from bridge.noise.config import NoiseConfig
from bridge.noise.link import AnalogLink
from common.config import Config, setting
from simulator_pc.baseline import PurePursuit
from simulator_pc.camera import MarkTruth
from simulator_pc.camera_config import CameraConfig
from simulator_pc.road import BUILTIN_TRACKS, Road, builtin_track
from simulator_pc.simulation import Simulation, Telemetry
from simulator_pc.vehicle import PRESETS
from system_pc.errors import ConfigError
from system_pc.perception.calibration import CalibrationFrame, calibrate_homography
from system_pc.perception.camera_model import CameraModel
from system_pc.perception.marks import SEARCH_MODES, MarkConfig
from system_pc.perception.pipeline import Perception, PerceptionConfig

MISMATCH_PX = 3.0
GROSS_ERROR_M = 0.5
"""A usable frame whose lateral offset is off by more than this is a failure too (a wrong mark
taken for another: the road model shifted by a lane)."""
PRESET_NAMES = ("clean", "svideo", "camera-on-monitor", "harsh")
TARGET_P95_M = {"clean": 0.10, "svideo": 0.15, "harsh": 0.30}
TARGET_USABLE = 0.98


@dataclass(frozen=True)
class DrivenFrame:
    image: NDArray[np.uint8]
    truth: MarkTruth
    telemetry: Telemetry
    travel_m: float
    new_run: bool
    track: str
    vehicle: str


def drive(
    tracks: Sequence[str],
    vehicles: Sequence[str],
    runs_per_pair: int,
    run_frames: int,
    seed: int,
    camera: CameraConfig | None = None,
    perturbation: float = 0.3,
) -> Iterator[DrivenFrame]:
    """Frames of the baseline driving with a random steering perturbation (see module doc).

    ``perturbation``: stationary standard deviation of the added steering, as a fraction of
    the vehicle's steering range (a correlation time of about 0.8 s).
    """
    rng = np.random.default_rng(seed)
    pilot = PurePursuit()
    for track in tracks:
        road = builtin_track(track)
        for vname in vehicles:
            vp = PRESETS[vname]
            sim = Simulation(road, vp, camera or CameraConfig())
            travel = vp.speed_mps * sim.config.dt_s
            for _ in range(runs_per_pair):
                sim.reset(rng, random_start=True)
                pert = 0.0
                a = 0.95
                sd = perturbation * vp.max_steer_rad * math.sqrt(1.0 - a * a)
                for k in range(run_frames):
                    yield DrivenFrame(
                        sim.render(),
                        sim.ground_truth(),
                        sim.telemetry(),
                        travel,
                        k == 0,
                        track,
                        vname,
                    )
                    pert = a * pert + float(rng.normal(0.0, sd))
                    steer = pilot.steer_rad(road, vp, sim.vehicle.state, sim.s_m) + pert
                    sim.step(steer)
                    if sim.done:
                        break


@functools.lru_cache(maxsize=8)
def _road(track: str) -> Road:
    return builtin_track(track)


def truth_params(
    telemetry: Telemetry, track: str, knot_spacing_m: float, n_knots: int
) -> NDArray[np.float64]:
    """The road pose in the lane model's parameters, from the simulator's truth (calibration)."""
    road = _road(track)
    t = np.arange(n_knots, dtype=np.float64) * knot_spacing_m
    return np.concatenate(
        [
            [telemetry.lateral_offset_m, telemetry.heading_error_rad],
            road.curvature_at(np.asarray(telemetry.s_m + t, dtype=np.float64)),
        ]
    )


@dataclass
class Metrics:
    """Accumulated errors of one evaluation."""

    frames: int = 0
    usable: int = 0
    lateral_err_m: list[float] | None = None
    heading_err_rad: list[float] | None = None
    mark_err_px: list[float] | None = None
    marks_in_view: int = 0
    marks_found: int = 0
    marks_mismatched: int = 0
    time_s: list[float] | None = None
    guided: int = 0
    full_search: int = 0

    def __post_init__(self) -> None:
        self.lateral_err_m = []
        self.heading_err_rad = []
        self.mark_err_px = []
        self.time_s = []

    def summary(self) -> dict[str, float]:
        assert self.lateral_err_m is not None and self.heading_err_rad is not None
        assert self.mark_err_px is not None and self.time_s is not None
        lat = np.abs(np.asarray(self.lateral_err_m))
        head = np.abs(np.asarray(self.heading_err_rad))
        mk = np.asarray(self.mark_err_px)
        ts = np.asarray(self.time_s) * 1e6

        def pct(a: NDArray[np.float64], q: float) -> float:
            return float(np.percentile(a, q)) if len(a) else float("nan")

        return {
            "frames": self.frames,
            "usable_fraction": self.usable / max(self.frames, 1),
            "lateral_p50_m": pct(lat, 50),
            "lateral_p95_m": pct(lat, 95),
            "lateral_max_m": float(lat.max()) if len(lat) else float("nan"),
            "heading_p50_rad": pct(head, 50),
            "heading_p95_rad": pct(head, 95),
            "mark_p50_px": pct(mk, 50),
            "mark_p95_px": pct(mk, 95),
            "detection_rate": self.marks_found / max(self.marks_in_view, 1),
            "mismatch_rate": self.marks_mismatched / max(self.marks_found, 1),
            "marks_time_p50_us": pct(ts, 50),
            "marks_time_p99_us": pct(ts, 99),
            "gross_error_fraction": float(np.count_nonzero(lat > GROSS_ERROR_M))
            / max(self.frames, 1),
            "failure_fraction": (
                self.frames - self.usable + float(np.count_nonzero(lat > GROSS_ERROR_M))
            )
            / max(self.frames, 1),
            "guided_fraction": self.guided / max(self.frames, 1),
            "full_search_fraction": self.full_search / max(self.frames, 1),
        }


@dataclass(frozen=True)
class EvalSettings(Config):
    """One accuracy evaluation: which link, tracks and vehicles, how many drives of how many
    frames, and how perception is set up for them."""

    section: ClassVar[str] = "perception_accuracy"
    error: ClassVar[type[Exception]] = ConfigError

    preset: str = setting("clean", choices=PRESET_NAMES)
    tracks: tuple[str, ...] = BUILTIN_TRACKS
    vehicles: tuple[str, ...] = tuple(PRESETS)
    runs_per_pair: int = setting(4, ge=1)
    run_frames: int = setting(30, ge=1)
    seed: int = setting(1, ge=0)
    search: str = setting("statistics", choices=SEARCH_MODES)
    use_travel: bool = True
    """Give perception the distance driven per frame (the System-PC has the speed from CAN)."""
    calibrate: bool = False
    """Calibrate the camera homography first on a separate drive through the same link."""
    calibration_frames: int = setting(160, ge=1)
    jpeg_quality: int = setting(85, ge=1, le=100)


def _link(preset: str, seed: int) -> AnalogLink:
    return AnalogLink(NoiseConfig.preset(preset), np.random.default_rng(seed))


def calibrate_on_link(
    link: AnalogLink, base: CameraModel, marks: MarkConfig, n_frames: int, seed: int, quality: int
) -> tuple[CameraModel, float, float]:
    """Calibrate ``base`` on a short drive (gentle track) through ``link``: (camera, rms before,
    after)."""
    perception = Perception(PerceptionConfig(camera=base, marks=marks))
    prof = perception.detector.profile
    frames: list[CalibrationFrame] = []
    runs = max(1, n_frames // 40)
    for fr in drive(("gentle",), ("compact",), runs, 40, seed + 1000):
        if fr.new_run:
            perception.reset()
            link.reset()
        noisy, _ = link.apply(fr.image)
        gray = decode_jpeg(encode_jpeg(noisy, quality), 1)
        res = perception.process(gray, fr.travel_m)
        if res.acsd.road_found:
            params = truth_params(fr.telemetry, fr.track, prof.knot_spacing_m, prof.n_knots)
            frames.append(
                CalibrationFrame(perception.detector.geometry.v_px, res.marks.columns_px, params)
            )
    cal = calibrate_homography(frames, base, perception.config.lane, prof)
    return cal.camera, cal.rms_before_px, cal.rms_px


def evaluate(settings: EvalSettings, camera: CameraModel | None = None) -> dict[str, float]:
    """Run one evaluation; a flat summary (see `Metrics.summary`) plus the settings' key values."""
    link = _link(settings.preset, settings.seed)
    marks = MarkConfig(search=settings.search)
    cam = camera or CameraModel()
    cal_before = cal_after = float("nan")
    if settings.calibrate:
        cam, cal_before, cal_after = calibrate_on_link(
            link, cam, marks, settings.calibration_frames, settings.seed, settings.jpeg_quality
        )
    perception = Perception(PerceptionConfig(camera=cam, marks=marks))
    rows = perception.detector.geometry.rows_px
    m = Metrics()
    assert (
        m.lateral_err_m is not None
        and m.heading_err_rad is not None
        and m.mark_err_px is not None
        and m.time_s is not None
    )
    for fr in drive(
        settings.tracks,
        settings.vehicles,
        settings.runs_per_pair,
        settings.run_frames,
        settings.seed,
    ):
        if fr.new_run:
            perception.reset()
            link.reset()
        noisy, _ = link.apply(fr.image)
        gray = decode_jpeg(encode_jpeg(noisy, settings.jpeg_quality), 1)
        res = perception.process(gray, fr.travel_m if settings.use_travel else None)
        m.frames += 1
        m.time_s.append(res.timings_s["marks"])
        if res.marks.guided:
            m.guided += 1
        else:
            m.full_search += 1
        centres = fr.truth.centre_columns()
        true_cols = centres[:, rows]
        in_view = np.isfinite(true_cols)
        m.marks_in_view += int(np.count_nonzero(in_view))
        found = res.marks.valid & in_view
        m.marks_found += int(np.count_nonzero(found))
        cols = res.marks.columns_px
        if cam.homography is not None:
            # a camera filming a monitor sees the picture in perspective: compare in the ideal
            # (rendered) image, through the calibrated homography
            mi, ri = np.nonzero(found)
            ui, vi = cam.ideal_of_observed(cols[mi, ri], rows[ri] + 0.5)
            grid = np.arange(centres.shape[1]) + 0.5
            tc = np.array([np.interp(v, grid, centres[k]) for k, v in zip(mi, vi, strict=True)])
            err = np.abs(ui - tc)
            err = err[np.isfinite(err)]
        else:
            err = np.abs(cols[found] - true_cols[found])
        m.mark_err_px.extend(err.tolist())
        m.marks_mismatched += int(np.count_nonzero(err > MISMATCH_PX))
        if res.acsd.road_found:
            m.usable += 1
            m.lateral_err_m.append(res.acsd.lateral_offset_m - fr.telemetry.lateral_offset_m)
            m.heading_err_rad.append(res.acsd.heading_error_rad - fr.telemetry.heading_error_rad)
    out = m.summary()
    out.update(
        {
            "preset": settings.preset,  # type: ignore[dict-item]
            "search": settings.search,  # type: ignore[dict-item]
            "use_travel": settings.use_travel,
            "calibrated": settings.calibrate,
            "calibration_rms_before_px": cal_before,
            "calibration_rms_after_px": cal_after,
        }
    )
    return out


def _fmt(row: dict[str, float]) -> str:
    return (
        f"{row['preset']:<18} {row['search']:<10} cal={'y' if row['calibrated'] else 'n'} "
        f"travel={'y' if row['use_travel'] else 'n'} frames={int(row['frames']):>5} "
        f"usable={100 * row['usable_fraction']:6.2f}% lat p50={row['lateral_p50_m']:.3f} "
        f"p95={row['lateral_p95_m']:.3f} m  head p95={row['heading_p95_rad']:.4f} rad  "
        f"mark p50={row['mark_p50_px']:.2f} p95={row['mark_p95_px']:.2f} px  "
        f"det={100 * row['detection_rate']:.1f}% mism={100 * row['mismatch_rate']:.2f}% "
        f"fail={100 * row['failure_fraction']:.2f}%  "
        f"marks t p50={row['marks_time_p50_us']:.0f} p99={row['marks_time_p99_us']:.0f} us  "
        f"guided={100 * row['guided_fraction']:.1f}%"
    )


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m system_pc.experiments.perception_accuracy",
        description="Perception against the simulator's ground truth, per analog-link preset.",
    )
    parser.add_argument(
        "--presets", default=",".join(PRESET_NAMES), help="comma-separated noise presets"
    )
    parser.add_argument("--runs", type=int, default=4, help="runs per track x vehicle (default 4)")
    parser.add_argument(
        "--run-frames", type=int, default=30, help="consecutive frames per run (default 30)"
    )
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--search", default="statistics", help="statistics | tracking | full")
    parser.add_argument(
        "--no-travel", action="store_true", help="do not tell perception the distance per frame"
    )
    parser.add_argument(
        "--calibrate",
        default="camera-on-monitor,harsh",
        help="presets to calibrate first ('' = none)",
    )
    parser.add_argument("--json", action="store_true", help="print a JSON summary as the last line")
    parser.add_argument("--debug", action="store_true", help="tracebacks on errors")
    args = parser.parse_args(argv)
    try:
        presets = [p for p in args.presets.split(",") if p]
        cal = {p for p in args.calibrate.split(",") if p}
        rows = []
        for p in presets:
            s = EvalSettings(
                preset=p,
                runs_per_pair=args.runs,
                run_frames=args.run_frames,
                seed=args.seed,
                search=args.search,
                use_travel=not args.no_travel,
                calibrate=p in cal,
            )
            t0 = time.perf_counter()
            row = evaluate(s)
            row["wall_s"] = time.perf_counter() - t0
            rows.append(row)
            print(_fmt(row), flush=True)
    except Exception as exc:
        if args.debug:
            raise
        print(f"error: {exc}", file=sys.stderr)
        return 1
    if args.json:
        print(json.dumps({"results": rows}))
    return 0


__all__ = [
    "DrivenFrame",
    "EvalSettings",
    "Metrics",
    "calibrate_on_link",
    "drive",
    "evaluate",
    "main",
    "truth_params",
]

if __name__ == "__main__":
    raise SystemExit(main())
