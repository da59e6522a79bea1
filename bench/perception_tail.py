"""Where perception's per-frame time tail comes from, on the frames of a real learning run.

    python bench/perception_tail.py [--actions 3000] [--seed 0] [--frames FILE.npz] [--json]

1. Record: an in-process learning run from scratch (`system_pc.experiments.training.ClosedLoop` +
   `Learner` with the System-PC process's default learner configuration, the simulator-pc's
   defaults: "gentle" track, compact car, svideo link, gray 320x240, JPEG round trip, a random
   start pose every episode, distance per frame from the vehicle's speed as the System-PC
   process passes it). Every picture the System-PC received is kept
   with its episode-start flag (``--frames`` caches them in an .npz, so a changed perception is
   measured on exactly the same pictures).
2. Replay: a fresh `Perception` with the learner's configuration processes those pictures in
   order (reset at every episode start, the statistical database learned from scratch as in
   the run) and every frame is timed (scan rows + marks + ACSD, wall clock, gc enabled as in
   the process).

Printed: the per-frame time distribution p50/p90/p99/max, the frames per 1,000 by how the
search ran (guided, or a full search and its trigger: ``start`` = episode start, ``lost`` =
the frame before found no road, ``track:<reason>`` = the guided search failed there) with the
time of each kind, and frames on which the statistical database was rebuilt.
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import json  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402
from typing import Any  # noqa: E402

import numpy as np  # noqa: E402

from system_pc.experiments.training import ClosedLoop  # noqa: E402
from system_pc.learner import Learner, LearnerConfig  # noqa: E402
from system_pc.perception.pipeline import Perception  # noqa: E402


def learner_config(seed: int) -> LearnerConfig:
    """The System-PC process's learner (its defaults, as ``system-pc`` without a config file)."""
    return LearnerConfig.from_mapping({"seed": seed})


def record(actions: int, seed: int) -> tuple[np.ndarray, np.ndarray, float, Any]:
    """Pictures (N, H, W) uint8, episode-start flags (N,), distance per frame [m], perception
    config."""
    config = learner_config(seed)
    learner = Learner(config, np.random.default_rng(config.seed))
    loop = ClosedLoop(
        "gentle",
        "compact",
        "svideo",
        seed,
        random_start=True,
        start_offset_max_m=1.5,
        start_heading_max_rad=0.08,
        camera={"color": "gray"},
    )
    sim = loop.env.sim
    travel = float(sim.vehicle.params.speed_mps * sim.config.dt_s)
    loop.reset()
    frames = []
    starts = []
    episode_start = True
    for _ in range(actions):
        image = loop.picture()
        frames.append(image)
        starts.append(episode_start)
        step = learner.step(image, episode_start=episode_start, travel_m=travel)
        episode_start = loop.step(step.action)
        if episode_start:
            loop.reset()
    return np.stack(frames), np.asarray(starts), travel, learner.config.perception


def replay(frames: np.ndarray, starts: np.ndarray, travel: float, config: Any) -> dict[str, Any]:
    perception = Perception(config)
    det = perception.detector
    times: list[float] = []
    kinds: list[str] = []
    rebuilt: list[bool] = []
    for image, start in zip(frames, starts, strict=True):
        if start:
            perception.reset()
        n_before = det.statistics.n_frames
        t0 = time.perf_counter()
        res = perception.process(image, travel)
        times.append(time.perf_counter() - t0)
        kinds.append(getattr(det, "last_trigger", "full" if res.marks.full_search else "guided"))
        # the database counts its buffered frames (and rebuilds its windows) in batches
        rebuilt.append(det.statistics.n_frames > n_before and not det.statistics._buffer)
    t = np.asarray(times) * 1e3
    n = len(t)
    out: dict[str, Any] = {"frames": n, "episodes": int(starts.sum())}
    for q in (50, 90, 99):
        out[f"p{q}_ms"] = round(float(np.percentile(t, q)), 3)
    out["p99.9_ms"] = round(float(np.percentile(t, 99.9)), 3)
    out["max_ms"] = round(float(t.max()), 3)
    out["over_5ms_per_1000"] = round(1000.0 * float(np.count_nonzero(t > 5.0)) / n, 1)
    by: dict[str, Any] = {}
    ka = np.asarray(kinds)
    for k in sorted(set(kinds)):
        sel = t[ka == k]
        by[k] = {
            "per_1000": round(1000.0 * len(sel) / n, 1),
            "p50_ms": round(float(np.percentile(sel, 50)), 3),
            "max_ms": round(float(sel.max()), 3),
        }
    out["by_kind"] = by
    rb = np.asarray(rebuilt)
    if rb.any():
        out["rebuild"] = {
            "per_1000": round(1000.0 * float(rb.sum()) / n, 1),
            "p50_ms": round(float(np.percentile(t[rb], 50)), 3),
        }
    slow = t > 5.0
    out["slow_frames_by_kind"] = {
        k: int(np.count_nonzero(slow & (ka == k))) for k in sorted(set(kinds))
    }
    out["counters"] = perception.counters
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--actions", type=int, default=3000)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument(
        "--frames", type=Path, help="cache of the recorded pictures (.npz): reused when it exists"
    )
    p.add_argument(
        "--repeats",
        type=int,
        default=1,
        help="replays (timings pooled per frame: the best of them)",
    )
    p.add_argument("--json", action="store_true")
    args = p.parse_args(argv)
    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})
    config = None
    if args.frames is not None and args.frames.exists():
        data = np.load(args.frames)
        frames, starts, travel = data["frames"], data["starts"], float(data["travel"])
        print(f"recorded frames from {args.frames}: {len(frames)}")
    else:
        t0 = time.perf_counter()
        frames, starts, travel, config = record(args.actions, args.seed)
        print(
            f"recorded {len(frames)} frames of a learning run from scratch "
            f"in {time.perf_counter() - t0:.1f} s"
        )
        if args.frames is not None:
            np.savez_compressed(args.frames, frames=frames, starts=starts, travel=travel)
    if config is None:
        config = learner_config(args.seed).perception
    print(f"load average: {os.getloadavg()[0]:.2f} (2 shared cores); pinned to one CPU")
    r = replay(frames, starts, travel, config)
    print(
        f"{r['frames']} frames, {r['episodes']} episode starts; perception per frame [ms]: "
        f"p50 {r['p50_ms']:.3f}  p90 {r['p90_ms']:.3f}  p99 {r['p99_ms']:.3f}  "
        f"p99.9 {r['p99.9_ms']:.3f}  "
        f"max {r['max_ms']:.3f}; frames over 5 ms: {r['over_5ms_per_1000']} per 1,000"
    )
    for k, v in r["by_kind"].items():
        print(
            f"  {k:<18} {v['per_1000']:7.1f} per 1,000 frames  p50 {v['p50_ms']:.3f} ms  "
            f"max {v['max_ms']:.3f} ms"
            f"  (over 5 ms: {r['slow_frames_by_kind'][k]})"
        )
    if "rebuild" in r:
        print(
            f"  database rebuilt on {r['rebuild']['per_1000']} per 1,000 frames, "
            f"those frames p50 {r['rebuild']['p50_ms']:.3f} ms"
        )
    if args.json:
        print(json.dumps(r))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
