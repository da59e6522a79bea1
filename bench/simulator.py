"""Rendered simulator steps per second (physics + Frenet tracking + camera render).

    python bench/simulator.py [--steps N] [--rounds R] [--cores 1] [--json]

Prints one line per configuration: image size, colour mode, steps/s, and ms per step split into
physics (vehicle, Frenet tracking, timers and the pure-pursuit driver) and render. Pinned to one
CPU with OpenCV's own threads off unless ``--cores 0``: the target is >= 2,000 steps/s at 320x240
on one core. Each configuration runs ``--rounds`` times and the fastest round is reported (the
machine is shared: a slower round measures the other processes, not the simulator); the median
round's steps/s is printed beside it, and ``cpu steps/s`` counts only the CPU time this process
got (wall-clock figures drop when other processes share the core). Asserts nothing.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time
from typing import Any

import cv2

from common.jit import NO_JIT
from simulator_pc.baseline import PurePursuit
from simulator_pc.camera_config import CameraConfig
from simulator_pc.road import builtin_track
from simulator_pc.simulation import Simulation
from simulator_pc.vehicle import vehicle_preset


def run(width: int, height: int, color: str, steps: int) -> dict[str, Any]:
    """One round: ``steps`` steps of pure pursuit on the twisty course, each rendered."""
    road = builtin_track("twisty")
    params = vehicle_preset("compact")
    sim = Simulation(road, params, CameraConfig(width_px=width, height_px=height, color=color))
    pp = PurePursuit()
    phys = rend = 0.0
    c0 = time.thread_time()
    for _ in range(steps):
        t0 = time.perf_counter()
        sim.step(pp.steer_rad(road, params, sim.vehicle.state, sim.s_m))
        t1 = time.perf_counter()
        sim.render()
        t2 = time.perf_counter()
        phys += t1 - t0
        rend += t2 - t1
    cpu = time.thread_time() - c0
    total = phys + rend
    return {
        "size": f"{width}x{height}",
        "color": color,
        "steps": steps,
        "steps_per_s": round(steps / total, 1),
        "cpu_steps_per_s": round(steps / max(cpu, 1e-9), 1),
        "physics_ms": round(phys / steps * 1e3, 4),
        "render_ms": round(rend / steps * 1e3, 4),
    }


def best_of(width: int, height: int, color: str, steps: int, rounds: int) -> dict[str, Any]:
    results = [run(width, height, color, steps) for _ in range(rounds)]
    best = max(results, key=lambda r: r["steps_per_s"])
    return {
        **best,
        "rounds": rounds,
        "median_steps_per_s": statistics.median(r["steps_per_s"] for r in results),
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    ap.add_argument("--steps", type=int, default=3000, help="steps per round (default 3000)")
    ap.add_argument(
        "--rounds", type=int, default=3, help="rounds per configuration; the fastest is reported"
    )
    ap.add_argument("--cores", type=int, default=1, help="pin to this many CPUs (0 = no pinning)")
    ap.add_argument("--json", action="store_true", help="print a JSON summary as the last line")
    args = ap.parse_args(argv)
    if args.steps < 1 or args.rounds < 1 or args.cores < 0:
        print("error: --steps and --rounds must be >= 1, --cores >= 0", file=sys.stderr)
        return 2
    if args.cores > 0 and hasattr(os, "sched_setaffinity"):
        cpus = sorted(os.sched_getaffinity(0))[: args.cores]
        os.sched_setaffinity(0, set(cpus))
    cv2.setNumThreads(max(args.cores, 0))
    rows = [
        best_of(w, h, c, args.steps, args.rounds)
        for (w, h) in ((320, 240), (640, 480))
        for c in ("bgr", "gray")
    ]
    print(
        f"{args.steps} steps x best of {args.rounds} rounds, {args.cores or 'all'} core(s), "
        f"camera geometry: {'numpy reference (RLSTEER_NO_JIT)' if NO_JIT else 'compiled'}"
    )
    print(
        f"{'size':>8} {'color':>5} {'steps/s':>9} {'median':>9} {'cpu steps/s':>12} "
        f"{'physics ms':>11} {'render ms':>10}"
    )
    for r in rows:
        print(
            f"{r['size']:>8} {r['color']:>5} {r['steps_per_s']:>9} {r['median_steps_per_s']:>9} "
            f"{r['cpu_steps_per_s']:>12} {r['physics_ms']:>11} {r['render_ms']:>10}"
        )
    if args.json:
        print(json.dumps(rows))
    return 0


if __name__ == "__main__":
    sys.exit(main())
