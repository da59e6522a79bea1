"""Perception against the simulator's ground truth on >= 1,000 frames per analog-link preset,
with and without the statistical database of mark positions.

    python bench/perception_accuracy.py [--runs 4] [--run-frames 30] [--json]

Default: 4 runs x 30 consecutive frames on each of the 3 built-in tracks x 3 vehicles = 1,080
frames per preset and search mode (`system_pc.experiments.perception_accuracy` describes the
drive and the metrics). Search modes:

- ``statistics``: the guided search with the learned statistical database (windows from the
  learned frame-to-frame distribution, vertical check, prior in the labelling), full search as
  the fall-back — the System-PC's default;
- ``tracking``: the same guided search but with fixed windows and no database;
- ``full``: no guidance at all, the full search on every frame.

Printed per row: usable frames, lateral-offset error p50/p95, heading p95, mark-position error,
detection and mismatch rates, failures (road not found, or off by more than 0.5 m), and the
mark-extraction time p50/p99 (wall clock on this shared machine: p99 includes scheduler noise).
"""

from __future__ import annotations

import argparse
import json
import os
import time

from system_pc.experiments.perception_accuracy import PRESET_NAMES, EvalSettings, _fmt, evaluate


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=4)
    parser.add_argument("--run-frames", type=int, default=30)
    parser.add_argument("--seed", type=int, default=7)
    parser.add_argument("--presets", default=",".join(PRESET_NAMES))
    parser.add_argument("--modes", default="statistics,tracking,full")
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args(argv)
    rows = []
    print(f"load average at start: {os.getloadavg()[0]:.2f} (2 shared cores)")
    for preset in args.presets.split(","):
        for mode in args.modes.split(","):
            for calibrate in (
                (False, True)
                if preset in ("camera-on-monitor", "harsh") and mode == "statistics"
                else (preset in ("camera-on-monitor", "harsh"),)
            ):
                t0 = time.perf_counter()
                r = evaluate(
                    EvalSettings(
                        preset=preset,
                        runs_per_pair=args.runs,
                        run_frames=args.run_frames,
                        seed=args.seed,
                        search=mode,
                        calibrate=calibrate,
                    )
                )
                r["wall_s"] = round(time.perf_counter() - t0, 1)
                rows.append(r)
                print(_fmt(r), flush=True)
        # no odometry: perception is not told the distance per frame
        r = evaluate(
            EvalSettings(
                preset=preset,
                runs_per_pair=args.runs,
                run_frames=args.run_frames,
                seed=args.seed,
                use_travel=False,
                calibrate=preset in ("camera-on-monitor", "harsh"),
            )
        )
        rows.append(r)
        print(_fmt(r), flush=True)
    print(f"load average at end: {os.getloadavg()[0]:.2f}")
    if args.json:
        print(json.dumps({"results": rows}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
