"""Per-frame cost of the System-PC's perception path: decode JPEG -> marks -> ACSD -> kNN.

    python bench/perception.py [--frames N] [--json]

Frames: a continuous drive (pure pursuit with a steering perturbation on the "mixed" track,
compact car) through the svideo analog link, JPEG-encoded by the video link's codec
(`bridge.frame.encode_frame`), rendered once before timing. Perception learns its statistics
on a warm-up drive first (as it would in the first seconds of a run), then every frame is
timed stage by stage:

- decode: the JPEG straight to grayscale (`Perception.process_jpeg`; all perception reads);
  the video codec's full colour ``decode_frame`` is timed separately for reference;
- marks: scan rows + the guided mark search + the road-model fit (+ the full search when the
  guided search fails);
- acsd: the ACSD from the marks;
- knn: the matched situation among 10,000 / 100,000 stored ones (exact KD-tree, k = 5), in a
  situation space fine enough to hold that many: lateral 51 x heading 41 x curvature 21 bins,
  continuous (not quantised), filled with random situations, plus the tail policy of growth.

p50 and p99 per stage and for the whole path, at 320x240 and 640x480. Timings are wall clock on
whatever this machine is doing (2 shared cores here): p99 includes scheduler noise. Also: the
cost of the full search alone (every frame from scratch) and of the guided search without the
statistical database (fixed windows), for comparison.

``--kernels``: what each compiled kernel of the mark search saves in its stage instead. The two
stages are the guided search (the marks time of the guided frames of a drive with the database)
and the full search (the marks time of every frame with ``search="full"``); a kernel belongs to
the stage that calls it most. Each stage is timed with every kernel compiled and with one kernel
at a time replaced by its numpy form (``*_numpy`` beside it), interleaved, the best of
``--repeats`` runs per frame; a kernel is kept where it saves at least 5 % of its stage
(`docs/decisions.md`).
"""

from __future__ import annotations

import argparse
import gc
import json
import math
import os
import time
from typing import Any

import numpy as np

from bridge.frame import decode_frame, encode_frame
from bridge.noise.config import NoiseConfig
from bridge.noise.link import AnalogLink
from simulator_pc.baseline import PurePursuit
from simulator_pc.camera_config import CameraConfig
from simulator_pc.road import builtin_track
from simulator_pc.simulation import Simulation
from simulator_pc.vehicle import PRESETS
from system_pc.learning.situations import SituationConfig, SituationDatabase
from system_pc.perception.acsd import AcsdConfig
from system_pc.perception.camera_model import CameraModel
from system_pc.perception.marks import MarkConfig
from system_pc.perception.pipeline import Perception, PerceptionConfig, match_state

ACSD = AcsdConfig(lateral_bins=51, heading_bins=41, curvature_bins=21, quantise=False)


def render_drive(
    width: int, height: int, n: int, seed: int
) -> tuple[list[bytes], list[bytes], float]:
    road = builtin_track("mixed")
    vp = PRESETS["compact"]
    sim = Simulation(road, vp, CameraConfig(width_px=width, height_px=height))
    sim.reset(np.random.default_rng(seed), random_start=True)
    link = AnalogLink(NoiseConfig.preset("svideo"), np.random.default_rng(seed))
    pilot = PurePursuit()
    rng = np.random.default_rng(seed + 1)
    jpegs, headers = [], []
    pert = 0.0
    for k in range(n):
        img, rec = link.apply(sim.render())
        jpeg, header = encode_frame(img, seq=k, sim_time_s=sim.sim_time_s, noise=rec)
        jpegs.append(jpeg)
        headers.append(header)
        pert = 0.95 * pert + float(rng.normal(0.0, 0.3 * vp.max_steer_rad * math.sqrt(1 - 0.95**2)))
        sim.step(pilot.steer_rad(road, vp, sim.vehicle.state, sim.s_m) + pert)
        if sim.done:
            sim.reset(np.random.default_rng(seed + k), random_start=True)
    return jpegs, headers, vp.speed_mps * sim.config.dt_s


def filled_database(n: int, seed: int) -> SituationDatabase:
    rng = np.random.default_rng(seed)
    db = SituationDatabase(SituationConfig(dim=ACSD.dim, capacity=max(n * 2, 1000), new_radius=0.5))
    hi = np.array([ACSD.lateral_bins, ACSD.heading_bins, ACSD.curvature_bins, 0.0])
    for v in rng.uniform(0.0, 1.0, size=(n, ACSD.dim)) * hi:
        db.add(v)
    db.rebuild()
    return db


def pct(a: list[float], q: float) -> float:
    return float(np.percentile(np.asarray(a) * 1e6, q))


def run(
    width: int, height: int, n_frames: int, n_situations: int, search: str, seed: int
) -> dict[str, Any]:
    jpegs, headers, travel = render_drive(width, height, n_frames + 200, seed)
    cam = CameraModel().scaled(width, height)
    perception = Perception(
        PerceptionConfig(camera=cam, marks=MarkConfig(search=search), acsd=ACSD)
    )
    for jpeg in jpegs[:200]:  # warm-up: the statistical database learns
        perception.process_jpeg(jpeg, travel)
    db = filled_database(n_situations, seed)
    stages: dict[str, list[float]] = {"decode": [], "marks": [], "acsd": [], "knn": [], "total": []}
    full_frames = 0
    created = 0
    gc.collect()
    gc.disable()
    try:
        for jpeg in jpegs[200:]:
            t0 = time.perf_counter()
            res = perception.process_jpeg(jpeg, travel)
            t1 = time.perf_counter()
            m = match_state(res.acsd, db, ACSD, k=5)
            t2 = time.perf_counter()
            tm = res.timings_s
            stages["decode"].append(tm["decode"])
            stages["marks"].append(tm["scan"] + tm["marks"])
            stages["acsd"].append(tm["acsd"])
            stages["knn"].append(t2 - t1)
            stages["total"].append(t2 - t0)
            full_frames += int(res.marks.full_search)
            created += int(m.created)
    finally:
        gc.enable()
    colour = []
    for jpeg, header in zip(jpegs[200:400], headers[200:400], strict=True):
        t0 = time.perf_counter()
        decode_frame(jpeg, header)
        colour.append(time.perf_counter() - t0)
    out: dict[str, Any] = {
        "size": f"{width}x{height}",
        "situations": n_situations,
        "search": search,
        "frames": n_frames,
    }
    for k, v in stages.items():
        out[f"{k}_p50_us"] = round(pct(v, 50), 1)
        out[f"{k}_p99_us"] = round(pct(v, 99), 1)
    out["colour_decode_frame_p50_us"] = round(pct(colour, 50), 1)
    out["full_search_frames"] = full_frames
    out["situations_created"] = created
    return out


def knn_only(n_situations: int, queries: int, seed: int, eps: float = 0.0) -> dict[str, Any]:
    db = filled_database(n_situations, seed)
    if eps:
        db = SituationDatabase.from_arrays(
            db.to_arrays(), SituationConfig(dim=ACSD.dim, capacity=db.config.capacity, eps=eps)
        )
    rng = np.random.default_rng(seed + 5)
    hi = np.array([ACSD.lateral_bins, ACSD.heading_bins, ACSD.curvature_bins, 0.0])
    qs = rng.uniform(0.0, 1.0, size=(queries, ACSD.dim)) * hi
    ts = []
    for k in (1, 5):
        for q in qs:
            t0 = time.perf_counter()
            db.query(q, k)
            ts.append((k, time.perf_counter() - t0))
    out: dict[str, Any] = {"situations": n_situations, "eps": eps}
    for k in (1, 5):
        v = [t for kk, t in ts if kk == k]
        out[f"k{k}_p50_us"] = round(pct(v, 50), 1)
        out[f"k{k}_p99_us"] = round(pct(v, 99), 1)
    # with a tail: situations added since the last rebuild are scanned linearly
    db2 = filled_database(n_situations, seed)
    for v in rng.uniform(0.0, 1.0, size=(db2.config.rebuild_min - 1, ACSD.dim)) * hi:
        db2.add(v)
    tail = len(db2) - db2.n_indexed
    v = []
    for q in qs:
        t0 = time.perf_counter()
        db2.query(q, 5)
        v.append(time.perf_counter() - t0)
    out["tail"] = tail
    out["k5_with_tail_p50_us"] = round(pct(v, 50), 1)
    out["k5_with_tail_p99_us"] = round(pct(v, 99), 1)
    return out


KERNEL_MODULES = (
    "lane_model_kernels",
    "candidates_kernels",
    "hypotheses_kernels",
    "fit_kernels",
    "track_kernels",
    "statistics_kernels",
)
"""The perception modules holding compiled kernels, each kernel ``name`` beside ``name_numpy``."""


def _kernels() -> dict[str, Any]:
    """Every kernel of the mark search: {name: its module}."""
    import importlib

    found: dict[str, Any] = {}
    for mod_name in KERNEL_MODULES:
        mod = importlib.import_module(f"system_pc.perception.{mod_name}")
        for name in dir(mod):
            if (
                hasattr(mod, f"{name}_numpy")
                and not name.startswith("_")
                and not name.endswith("_numpy")
            ):
                found[name] = mod
    return found


def _stage_times(
    images: list[np.ndarray], travel: float, search: str
) -> tuple[np.ndarray, np.ndarray]:
    """Per frame: the marks time (scan + search) [s] and whether the guided search found it."""
    perception = Perception(PerceptionConfig(marks=MarkConfig(search=search)))
    times = np.empty(len(images))
    guided = np.empty(len(images), dtype=bool)
    gc.collect()
    gc.disable()
    try:
        for i, image in enumerate(images):
            res = perception.process(image, travel)
            times[i] = res.timings_s["scan"] + res.timings_s["marks"]
            guided[i] = res.marks.guided
    finally:
        gc.enable()
    return times, guided


def kernel_gains(n_frames: int, repeats: int, seed: int) -> list[dict[str, Any]]:
    """For every kernel: its stage's mean time per frame with it and with its numpy form."""
    import cv2

    jpegs, _, travel = render_drive(320, 240, n_frames + 200, seed)
    images: list[np.ndarray] = [
        np.asarray(cv2.imdecode(np.frombuffer(j, np.uint8), cv2.IMREAD_GRAYSCALE)) for j in jpegs
    ]
    kernels = _kernels()
    compiled = {name: getattr(mod, name) for name, mod in kernels.items()}
    # which stage calls each kernel most (calls per frame, counted on a short run)
    calls: dict[str, dict[str, int]] = {"guided": {}, "full": {}}
    for stage, search in (("guided", "statistics"), ("full", "full")):
        for name, mod in kernels.items():

            def counted(*args: Any, _name: str = name, _stage: str = stage) -> Any:
                calls[_stage][_name] = calls[_stage].get(_name, 0) + 1
                return compiled[_name](*args)

            setattr(mod, name, counted)
        _stage_times(images[:300], travel, search)
        for name, mod in kernels.items():
            setattr(mod, name, compiled[name])
    rows = []
    for stage, search in (("guided", "statistics"), ("full", "full")):
        mine = [
            n
            for n in kernels
            if calls[stage].get(n, 0) > calls["full" if stage == "guided" else "guided"].get(n, 0)
        ]
        frames = images if stage == "guided" else images[: max(n_frames // 2, 100)]
        variants: list[str | None] = [None, *mine]
        best: dict[str | None, np.ndarray] = {}
        kind = np.ones(len(frames), dtype=bool)
        for rep in range(repeats):
            for v in variants if rep % 2 == 0 else variants[::-1]:
                if v is not None:
                    setattr(kernels[v], v, getattr(kernels[v], f"{v}_numpy"))
                try:
                    t, guided = _stage_times(frames, travel, search)
                finally:
                    if v is not None:
                        setattr(kernels[v], v, compiled[v])
                best[v] = t if v not in best else np.minimum(best[v], t)
                if v is None and stage == "guided":
                    kind = guided
        base = float(best[None][kind].mean())
        for v in mine:
            with_numpy = float(best[v][kind].mean())
            rows.append(
                {
                    "kernel": v,
                    "stage": stage,
                    "calls_per_frame": round(calls[stage][v] / 300, 2),
                    "stage_us": round(base * 1e6, 1),
                    "stage_numpy_us": round(with_numpy * 1e6, 1),
                    "saves_pct": round(100.0 * (with_numpy - base) / with_numpy, 1),
                }
            )
    never = sorted(n for n in kernels if not calls["guided"].get(n) and not calls["full"].get(n))
    for v in never:
        rows.append({"kernel": v, "stage": "inside other kernels", "calls_per_frame": 0.0})
    return rows


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--frames", type=int, default=1500, help="timed frames per configuration (default 1500)"
    )
    parser.add_argument("--seed", type=int, default=3)
    parser.add_argument("--json", action="store_true", help="print a JSON summary as the last line")
    parser.add_argument(
        "--kernels", action="store_true", help="what each compiled kernel saves in its stage"
    )
    parser.add_argument(
        "--repeats", type=int, default=5, help="runs per variant with --kernels (default 5)"
    )
    args = parser.parse_args(argv)
    if args.kernels:
        print(
            f"load average at start: {os.getloadavg()[0]:.2f} "
            "(this machine: 2 cores shared with other work)"
        )
        print(
            f"marks time per frame [us], 320x240, best of {args.repeats} runs per frame, "
            "mean over frames"
        )
        print(
            f"{'kernel':<20} {'stage':<8} {'calls/frame':>11} {'compiled':>9} "
            f"{'numpy':>9} {'saves':>7}"
        )
        gains = kernel_gains(args.frames, args.repeats, args.seed)
        for g in gains:
            if "stage_us" not in g:
                print(f"{g['kernel']:<20} {g['stage']}")
                continue
            print(
                f"{g['kernel']:<20} {g['stage']:<8} {g['calls_per_frame']:>11.2f} "
                f"{g['stage_us']:>9.1f} "
                f"{g['stage_numpy_us']:>9.1f} {g['saves_pct']:>6.1f}%"
            )
        print(f"load average at end: {os.getloadavg()[0]:.2f}")
        if args.json:
            print(json.dumps(gains))
        return 0
    rows = []
    print(
        f"load average at start: {os.getloadavg()[0]:.2f} "
        "(this machine: 2 cores shared with other work)"
    )
    print(
        "full path per frame [us]: decode JPEG (gray) -> marks -> ACSD -> kNN (k=5, exact KD-tree)"
    )
    hdr = f"{'size':<8} {'situations':>10} {'search':<10} " + " ".join(
        f"{s + ' p50/p99':>18}" for s in ("decode", "marks", "acsd", "knn", "total")
    )
    print(hdr)
    for width, height in ((320, 240), (640, 480)):
        for n_sit in (10_000, 100_000):
            r = run(width, height, args.frames, n_sit, "statistics", args.seed)
            rows.append(r)
            cells = " ".join(
                f"{r[s + '_p50_us']:>8.0f}/{r[s + '_p99_us']:<9.0f}"
                for s in ("decode", "marks", "acsd", "knn", "total")
            )
            print(
                f"{r['size']:<8} {n_sit:>10} {r['search']:<10} {cells}  "
                f"(full searches: {r['full_search_frames']}, "
                f"new situations: {r['situations_created']}, "
                f"colour decode_frame p50 {r['colour_decode_frame_p50_us']:.0f} us)",
                flush=True,
            )
    print("\nthe same at 320x240 / 10,000 situations without the statistical database:")
    for search in ("tracking", "full"):
        r = run(320, 240, max(args.frames // 3, 300), 10_000, search, args.seed)
        rows.append(r)
        cells = " ".join(
            f"{r[s + '_p50_us']:>8.0f}/{r[s + '_p99_us']:<9.0f}"
            for s in ("decode", "marks", "acsd", "knn", "total")
        )
        print(
            f"{r['size']:<8} {10_000:>10} {r['search']:<10} {cells}  "
            f"(full searches: {r['full_search_frames']})",
            flush=True,
        )
    print("\nkNN query alone [us] (random queries in the 4-d situation space):")
    knn = []
    for n_sit in (10_000, 100_000):
        for eps in (0.0, 0.5):
            r = knn_only(n_sit, 2000, args.seed, eps)
            knn.append(r)
            print(
                f"  {n_sit:>7} situations eps={eps:<3} "
                f"k=1 p50 {r['k1_p50_us']:.1f} p99 {r['k1_p99_us']:.1f} | "
                f"k=5 p50 {r['k5_p50_us']:.1f} p99 {r['k5_p99_us']:.1f} | "
                f"k=5 with a {r['tail']}-situation tail "
                f"p50 {r['k5_with_tail_p50_us']:.1f} p99 {r['k5_with_tail_p99_us']:.1f}",
                flush=True,
            )
    print(f"load average at end: {os.getloadavg()[0]:.2f}")
    if args.json:
        print(json.dumps({"path": rows, "knn": knn}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
