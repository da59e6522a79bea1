"""Perception's outputs on a fixed recorded drive, saved for a bit-for-bit comparison.

    python bench/perception_identity.py --out A.npz [--frames-cache drive.npz] [--n-frames 3000]
    python bench/perception_identity.py --compare A.npz B.npz

The drive: the "mixed" track, compact car, pure pursuit with a seeded steering perturbation,
320x240 through the svideo analog link and the video link's JPEG codec (as `bench/perception.py`
renders it), a new random start pose whenever the simulation ends (perception is reset there).
``--frames-cache`` keeps the JPEG frames, so that two versions of perception (or the compiled
kernels and their numpy references, ``RLSTEER_NO_JIT=1``) see exactly the same pictures.

`Perception` runs over every frame once per search mode (``statistics``, ``tracking``,
``full``, and ``seeded``: statistics with the seeded search on) and every output is saved per
frame: the road fit (offset, heading, curvature knots, RMS, inliers, rows), confidence, found /
guided / full-search flags, the search's trigger, the marks (columns, edges, strengths,
validity, predicted columns, candidates), the ACSD vector and the situation (vector and key),
and at the end the learned statistics' tables. ``--compare`` prints, per output, how many
frames differ (NaN equals NaN) and the largest difference, and exits 1 if any differ.

It runs against the layout before the perception package (``system_pc.perception`` was one
module then, beside ``system_pc.marks``) as well: the imports fall back.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

try:
    from system_pc.perception.marks import MarkConfig
    from system_pc.perception.pipeline import Perception, PerceptionConfig
except ImportError:  # the flat layout before the perception package
    from system_pc.marks import MarkConfig  # type: ignore[no-redef]

    from system_pc.perception import Perception, PerceptionConfig  # type: ignore[attr-defined,no-redef]

MODES: dict[str, dict[str, Any]] = {
    "statistics": {"search": "statistics"},
    "tracking": {"search": "tracking"},
    "full": {"search": "full"},
    "seeded": {"search": "statistics", "seeded_search": True, "seed_min_frames": 50},
}
"""The search modes run, as `MarkConfig` fields."""


def render(n: int, seed: int) -> tuple[list[bytes], np.ndarray, float]:
    """JPEG frames of the drive, episode-start flags (N,), distance per frame [m].

    Episodes of 60-400 frames from random start poses (or until the car leaves the road), and
    about one frame in 100 a dropped picture (flat grey with noise): the guided search fails
    there and the full search finds nothing, so every trigger of the full search occurs.
    """
    from bridge.frame import encode_frame
    from bridge.noise.config import NoiseConfig
    from bridge.noise.link import AnalogLink
    from simulator_pc.baseline import PurePursuit
    from simulator_pc.camera_config import CameraConfig
    from simulator_pc.road import builtin_track
    from simulator_pc.simulation import Simulation
    from simulator_pc.vehicle import PRESETS

    road = builtin_track("mixed")
    vp = PRESETS["compact"]
    sim = Simulation(road, vp, CameraConfig(width_px=320, height_px=240))
    sim.reset(np.random.default_rng(seed), random_start=True)
    link = AnalogLink(NoiseConfig.preset("svideo"), np.random.default_rng(seed))
    pilot = PurePursuit()
    rng = np.random.default_rng(seed + 1)
    jpegs: list[bytes] = []
    starts = np.zeros(n, dtype=bool)
    starts[0] = True
    pert = 0.0
    left = int(rng.integers(60, 400))
    for k in range(n):
        img, rec = link.apply(sim.render())
        if rng.random() < 0.01:
            img = np.clip(128.0 + 20.0 * rng.standard_normal(img.shape), 0, 255).astype(np.uint8)
        jpeg, _ = encode_frame(img, seq=k, sim_time_s=sim.sim_time_s, noise=rec)
        jpegs.append(bytes(jpeg))
        pert = 0.95 * pert + float(rng.normal(0.0, 0.5 * vp.max_steer_rad * math.sqrt(1 - 0.95**2)))
        sim.step(pilot.steer_rad(road, vp, sim.vehicle.state, sim.s_m) + pert)
        left -= 1
        if (sim.done or left <= 0) and k + 1 < n:
            sim.reset(np.random.default_rng(seed + k), random_start=True)
            starts[k + 1] = True
            left = int(rng.integers(60, 400))
    return jpegs, starts, vp.speed_mps * sim.config.dt_s


def load_or_render(cache: Path | None, n: int, seed: int) -> tuple[list[bytes], np.ndarray, float]:
    if cache is not None and cache.exists():
        data = np.load(cache)
        blob, ends = data["jpeg"].tobytes(), data["ends"]
        begins = np.concatenate([[0], ends[:-1]])
        jpegs = [blob[int(a) : int(b)] for a, b in zip(begins, ends, strict=True)]
        print(f"frames from {cache}: {len(jpegs)}")
        return jpegs, data["starts"], float(data["travel"])
    t0 = time.perf_counter()
    jpegs, starts, travel = render(n, seed)
    print(f"rendered {len(jpegs)} frames in {time.perf_counter() - t0:.1f} s")
    if cache is not None:
        ends = np.cumsum([len(j) for j in jpegs])
        blob = np.frombuffer(b"".join(jpegs), dtype=np.uint8)
        np.savez_compressed(cache, jpeg=blob, ends=ends, starts=starts, travel=travel)
    return jpegs, starts, travel


def run_mode(
    mode: str, jpegs: list[bytes], starts: np.ndarray, travel: float
) -> dict[str, np.ndarray]:
    """Every output of every frame in one search mode, as arrays with the frames first."""
    config = PerceptionConfig(marks=MarkConfig(**MODES[mode]))
    perception = Perception(config)
    cfg_acsd = config.acsd
    rows: dict[str, list[Any]] = {}

    def put(name: str, value: Any) -> None:
        rows.setdefault(name, []).append(value)

    n_knots = config.marks.curvature_knots
    for jpeg, start in zip(jpegs, starts, strict=True):
        if start:
            perception.reset()
        res = perception.process_jpeg(jpeg, travel)
        obs = res.marks
        fit = obs.fit
        if fit is None:
            put("fit", np.full(n_knots + 4, np.nan))
            put("fit_counts", np.array([-1, -1]))
        else:
            knots = fit.curvature_knots_1pm or (fit.curvature_1pm,)
            put(
                "fit",
                np.array(
                    [
                        fit.lateral_offset_m,
                        fit.heading_error_rad,
                        *knots,
                        fit.rms_m,
                        fit.curvature_1pm,
                    ]
                ),
            )
            put("fit_counts", np.array([fit.n_points, fit.n_rows]))
        put("confidence", obs.confidence)
        put("flags", np.array([obs.found, obs.guided, obs.full_search]))
        put("trigger", str(perception.detector.last_trigger))
        put("columns", obs.columns_px)
        put("edges", np.stack([obs.left_edge_px, obs.right_edge_px]))
        put("strength", obs.strength)
        put("valid", obs.valid)
        put("predicted", obs.predicted_px)
        put("n_candidates", obs.n_candidates)
        put("acsd", res.acsd.vector())
        put("situation", res.acsd.situation_vector(cfg_acsd))
        put("situation_key", res.acsd.situation_key(cfg_acsd))
    out = {f"{mode}/{k}": np.asarray(v) for k, v in rows.items()}
    for name, table in perception.statistics.to_arrays().items():
        out[f"{mode}/statistics_{name}"] = table[None]  # one "frame": the end of the drive
    counters = perception.counters
    out[f"{mode}/counters"] = np.array(
        [[counters.get(k, 0) for k in ("frames", "guided", "full_search", "lost")]]
    )
    return out


def same(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Per frame (first axis): whether a and b are equal everywhere (NaN equal to NaN)."""
    eq = a == b
    if a.dtype.kind == "f":
        eq |= np.isnan(a) & np.isnan(b)
    return eq.reshape(len(a), -1).all(axis=1)


def compare(path_a: Path, path_b: Path) -> int:
    a, b = np.load(path_a), np.load(path_b)
    bad = 0
    print(f"{'output':<32} {'frames':>7} {'differ':>7} {'max |diff|':>12}")
    for name in sorted(set(a.files) | set(b.files)):
        if name not in a.files or name not in b.files:
            print(f"{name:<32} only in {path_a if name in a.files else path_b}")
            bad += 1
            continue
        x, y = a[name], b[name]
        if x.shape != y.shape:
            print(f"{name:<32} shapes differ: {x.shape} vs {y.shape}")
            bad += 1
            continue
        n_diff = int(np.count_nonzero(~same(x, y)))
        diff = ""
        if n_diff and x.dtype.kind in "fiub":
            fin = (
                np.isfinite(x) & np.isfinite(y)
                if x.dtype.kind == "f"
                else np.ones(x.shape, dtype=bool)
            )
            d = np.abs(x.astype(np.float64) - y.astype(np.float64))[fin]
            diff = f"{d.max():.3g}" if d.size else "nan"
        print(f"{name:<32} {len(x):>7} {n_diff:>7} {diff:>12}")
        bad += n_diff
    print("identical" if bad == 0 else "DIFFERENT")
    return 0 if bad == 0 else 1


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", type=Path, help="where to save the outputs (.npz)")
    p.add_argument(
        "--frames-cache", type=Path, help="the recorded JPEG frames (.npz): reused when it exists"
    )
    p.add_argument("--n-frames", type=int, default=3000)
    p.add_argument("--seed", type=int, default=3)
    p.add_argument(
        "--modes", default=",".join(MODES), help="comma-separated subset of " + ", ".join(MODES)
    )
    p.add_argument("--compare", type=Path, nargs=2, metavar=("A", "B"))
    args = p.parse_args(argv)
    if args.compare:
        return compare(*args.compare)
    if args.out is None:
        p.error("--out or --compare is needed")
    print(f"perception from {sys.modules[Perception.__module__].__file__}")
    jpegs, starts, travel = load_or_render(args.frames_cache, args.n_frames, args.seed)
    out: dict[str, np.ndarray] = {}
    for mode in args.modes.split(","):
        t0 = time.perf_counter()
        res = run_mode(mode, jpegs, starts, travel)
        out.update(res)
        print(f"{mode:<10} {len(jpegs)} frames in {time.perf_counter() - t0:.1f} s", flush=True)
    np.savez_compressed(args.out, **out)  # type: ignore[arg-type]
    print(f"saved {len(out)} outputs to {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
