"""Rendered simulator steps per second (physics + Frenet tracking + camera render).

    python bench/simulator.py [--steps N]

Prints one line per configuration: image size, colour mode, steps/s, and ms per step split into
physics and render. Runs on one core (the process is single-threaded).
"""

from __future__ import annotations

import argparse
import json
import time

from simulator_pc.baseline import PurePursuit
from simulator_pc.camera import CameraConfig
from simulator_pc.road import builtin_track
from simulator_pc.simulation import Simulation
from simulator_pc.vehicle import vehicle_preset


def run(width: int, height: int, color: str, steps: int) -> dict[str, float | int | str]:
    road = builtin_track("twisty")
    params = vehicle_preset("compact")
    sim = Simulation(road, params, CameraConfig(width_px=width, height_px=height, color=color))
    pp = PurePursuit()
    phys = rend = 0.0
    for _ in range(steps):
        t0 = time.perf_counter()
        sim.step(pp.steer_rad(road, params, sim.vehicle.state, sim.s_m))
        t1 = time.perf_counter()
        sim.render()
        t2 = time.perf_counter()
        phys += t1 - t0
        rend += t2 - t1
    total = phys + rend
    return {
        "size": f"{width}x{height}", "color": color, "steps": steps,
        "steps_per_s": round(steps / total, 1),
        "physics_ms": round(phys / steps * 1e3, 4), "render_ms": round(rend / steps * 1e3, 4),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=3000)
    args = ap.parse_args()
    rows = [run(w, h, c, args.steps) for (w, h) in ((320, 240), (640, 480)) for c in ("bgr", "gray")]
    print(f"{'size':>8} {'color':>5} {'steps/s':>9} {'physics ms':>11} {'render ms':>10}")
    for r in rows:
        print(f"{r['size']:>8} {r['color']:>5} {r['steps_per_s']:>9} {r['physics_ms']:>11} {r['render_ms']:>10}")
    print(json.dumps(rows))


if __name__ == "__main__":
    main()
