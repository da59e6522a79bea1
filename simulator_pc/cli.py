"""``simulator-pc``: the Simulator-PC's command line.

``simulator-pc render`` drives a course with the baseline controller and writes what the camera
saw to a video file. ``simulator-pc run`` (the process on the links) is in `simulator_pc.process`.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from bridge.errors import BridgeError
from simulator_pc.baseline import PurePursuit
from simulator_pc.camera_config import CameraConfig
from simulator_pc.errors import SimulatorError
from simulator_pc.road import BUILTIN_TRACKS, resolve_track
from simulator_pc.simulation import Simulation
from simulator_pc.vehicle import PRESETS, vehicle_preset


def render_course(
    track: str,
    vehicle: str,
    out: Path,
    *,
    steps: int | None,
    width: int,
    height: int,
    progress: bool = True,
) -> dict[str, Any]:
    """Drive ``track`` with the pure-pursuit baseline and write the camera's frames to ``out``."""
    from rich.progress import Progress

    road = resolve_track(track)
    params = vehicle_preset(vehicle)
    cam = CameraConfig(width_px=width, height_px=height)
    sim = Simulation(road, params, cam)
    controller = PurePursuit()
    fps = 1.0 / sim.config.dt_s
    if steps is None:
        steps = int(np.ceil(road.length_m / params.speed_mps * fps)) + 1
    fourcc = "mp4v" if out.suffix.lower() == ".mp4" else "MJPG"
    out.parent.mkdir(parents=True, exist_ok=True)
    writer = cv2.VideoWriter(str(out), cv2.VideoWriter.fourcc(*fourcc), fps, (width, height))
    if not writer.isOpened():
        raise SimulatorError(
            f"{out}: cannot open a video writer for this file type (use .mp4 or .avi)"
        )
    offsets = []
    t0 = time.perf_counter()
    try:
        with Progress(disable=not progress, transient=True) as bar:
            task = bar.add_task(f"render {road.name}", total=steps)
            for _ in range(steps):
                writer.write(sim.render())
                cmd = controller.command(road, params, sim.vehicle.state, sim.s_m)
                sim.step(params.command_to_steer_rad(cmd))
                offsets.append(abs(sim.d_m))
                bar.advance(task)
                if sim.done:
                    break
    finally:
        writer.release()
    return {
        "out": str(out),
        "track": road.name,
        "vehicle": params.name,
        "frames": len(offsets),
        "laps": sim.lap,
        "mean_abs_lateral_offset_m": float(np.mean(offsets)) if offsets else 0.0,
        "max_abs_lateral_offset_m": float(np.max(offsets)) if offsets else 0.0,
        "left_road": bool(sim.offroad),
        "wall_s": time.perf_counter() - t0,
    }


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="simulator-pc", description=__doc__.splitlines()[0])
    p.add_argument("--debug", action="store_true", help="show tracebacks")
    sub = p.add_subparsers(dest="command", required=True)
    r = sub.add_parser("render", help="drive a course with the baseline and write the camera video")
    r.add_argument(
        "--track", default="gentle", help=f"built-in ({', '.join(BUILTIN_TRACKS)}) or a track file"
    )
    r.add_argument("--vehicle", default="compact", choices=sorted(PRESETS))
    r.add_argument("--out", type=Path, required=True, help="output video (.mp4 or .avi)")
    r.add_argument("--steps", type=int, default=None, help="frames to render (default: one lap)")
    r.add_argument("--width", type=int, default=320)
    r.add_argument("--height", type=int, default=240)
    r.add_argument("--no-progress", action="store_true")
    r.add_argument("--json", action="store_true", help="print a JSON summary as the last line")
    from simulator_pc import process

    process.add_subparser(sub)
    return p


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        if args.command == "render":
            summary = render_course(
                args.track,
                args.vehicle,
                args.out,
                steps=args.steps,
                width=args.width,
                height=args.height,
                progress=not args.no_progress and sys.stderr.isatty(),
            )
            print(
                f"rendered {summary['frames']} frames of {summary['track']} "
                f"with the {summary['vehicle']} (baseline): "
                f"mean |d| {summary['mean_abs_lateral_offset_m']:.3f} m -> {summary['out']}"
            )
            if args.json:
                print(json.dumps(summary))
            return 0
        return int(args.run(args))
    except (SimulatorError, BridgeError, ValueError, OSError) as exc:
        if args.debug:
            raise
        print(f"simulator-pc: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
