"""Benchmark: in-process learning speed (actions/s) and the cost of one Smoothness evaluation.

One action of the in-process experiments (`system_pc.experiments.training.ClosedLoop` + `Learner`) =
simulator step + render, analog-link noise, JPEG round trip, perception + situation + reward +
agent update. The paper's ~170,000 actions took 1.9 h at 25 frames/s; the target here is
>= 2,000 actions/s at 320x240 on one core (under 90 s for 170,000). Prints figures, asserts
nothing. Pinned to one CPU and one thread per library unless ``--cores 0``.

    python bench/learning.py [--actions 2000] [--task lateral] [--noise svideo] [--json]
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import json  # noqa: E402
import platform  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from collections.abc import Callable  # noqa: E402
from typing import Any  # noqa: E402

import cv2  # noqa: E402
import numpy as np  # noqa: E402

from system_pc.experiments.settings import Settings  # noqa: E402
from system_pc.experiments.tasks import learner_mapping, make_learner  # noqa: E402
from system_pc.experiments.training import ClosedLoop  # noqa: E402
from system_pc.learning.smoothness import DEFAULT_LAM, smoothness  # noqa: E402


def _best_of(fn: Callable[[], object], repeats: int) -> float:
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def bench_loop(
    task: str, noise: str, color: str, actions: int, warmup: int, jpeg: bool, seed: int
) -> dict[str, Any]:
    """Run ``actions`` learning actions and time every stage of each (after ``warmup``)."""
    from bridge.frame import decode_jpeg, encode_jpeg

    settings = Settings(name=task, actions=actions, seed=seed, noise=noise)
    learner = make_learner(learner_mapping(settings, task), np.random.default_rng(seed))
    loop = ClosedLoop("gentle", "compact", noise, seed, random_start=True, camera={"color": color})
    stages = {"sim_step_render": 0.0, "noise": 0.0, "jpeg_round_trip": 0.0, "learner": 0.0}
    learner_parts: dict[str, float] = {}
    loop.reset()
    episode_start = True
    timed = 0
    t_total = 0.0
    for i in range(warmup + actions):
        t0 = time.perf_counter()
        noisy, _ = loop.link.apply(loop.obs)  # type: ignore[arg-type]
        t1 = time.perf_counter()
        if jpeg:
            image = decode_jpeg(encode_jpeg(noisy, loop.jpeg_quality), 1 if noisy.ndim == 2 else 3)
        else:
            image = noisy
        t2 = time.perf_counter()
        step = learner.step(image, episode_start=episode_start)
        t3 = time.perf_counter()
        done = loop.step(step.action)
        episode_start = False
        if done:
            loop.reset()
            episode_start = True
        t4 = time.perf_counter()
        if i >= warmup:
            timed += 1
            stages["noise"] += t1 - t0
            stages["jpeg_round_trip"] += t2 - t1
            stages["learner"] += t3 - t2
            stages["sim_step_render"] += t4 - t3
            t_total += t4 - t0
            for k, v in step.timings_ms.items():
                learner_parts[k] = learner_parts.get(k, 0.0) + float(v)
    return {
        "task": task,
        "noise": noise,
        "color": color,
        "jpeg": jpeg,
        "actions": timed,
        "actions_per_s": timed / t_total if t_total > 0 else float("nan"),
        "ms_per_action": 1e3 * t_total / max(timed, 1),
        "stage_ms": {k: 1e3 * v / max(timed, 1) for k, v in stages.items()},
        "learner_timings_ms": {k: v / max(timed, 1) for k, v in learner_parts.items()},
        "situations": int(learner.agent.table.n_states),
        "seconds_for_170k_actions": 170_000 * t_total / max(timed, 1),
    }


def bench_smoothness(n_situations: int, rng: np.random.Generator) -> float:
    """Best time [ms] of one Smoothness evaluation over ``n_situations`` x 11 actions."""
    x = np.arange(11.0)
    q = -0.05 * (x - rng.uniform(0, 10, (n_situations, 1))) ** 2 + rng.normal(
        scale=0.3, size=(n_situations, 11)
    )
    counts = rng.integers(0, 60, size=(n_situations, 11))
    smoothness(q, counts, DEFAULT_LAM, 3)
    return 1e3 * _best_of(lambda: smoothness(q, counts, DEFAULT_LAM, 3), 20)


def bench_knn_stage(task: str, noise: str, frames: int, seed: int) -> list[dict[str, Any]]:
    """The kNN match stage (`SituationDatabase.match`, k = 5) with the compiled tail scan and
    with its numpy reference (`system_pc.learning.situation_kernels`), on the situation vectors
    a learning run of ``frames`` frames queries (from an empty database, as the learner does)
    and on 10,000 random 4-d situations with a 255-situation tail (best-of-5 p50 and mean
    [us]); and the time of one KD-tree rebuild over 100,000 situations [ms]."""
    import gc

    from system_pc.learning import situations
    from system_pc.learning.situation_kernels import nearest_scan, nearest_scan_reference
    from system_pc.learning.situations import SituationConfig, SituationDatabase

    settings = Settings(name=task, actions=frames, seed=seed, noise=noise)
    learner = make_learner(learner_mapping(settings, task), np.random.default_rng(seed))
    loop = ClosedLoop("gentle", "compact", noise, seed, random_start=True)
    loop.reset()
    vectors, start = [], True
    for _ in range(frames):
        step = learner.step(loop.picture(), episode_start=start)
        vectors.append(np.asarray(step.acsd, dtype=np.float64))
        start = loop.step(step.action)
        if start:
            loop.reset()
    run_config = learner.situations.config
    rng = np.random.default_rng(seed)
    hi = np.array([51.0, 41.0, 21.0, 0.0])
    random_config = SituationConfig(dim=4, capacity=20_000)
    stored, queries = rng.uniform(0, 1, (10_255, 4)) * hi, rng.uniform(0, 1, (3000, 4)) * hi

    def replay_run() -> tuple[np.ndarray, SituationDatabase]:
        db = SituationDatabase(run_config)
        ts = np.empty(len(vectors))
        for n, v in enumerate(vectors):
            t0 = time.perf_counter()
            db.match(v, 5)
            ts[n] = time.perf_counter() - t0
        return ts, db

    def replay_random() -> tuple[np.ndarray, SituationDatabase]:
        db = SituationDatabase(random_config)
        for v in stored[:10_000]:
            db.add(v)
        db.rebuild()
        for v in stored[10_000:]:
            db.add(v)
        ts = np.empty(len(queries))
        for n, v in enumerate(queries):
            t0 = time.perf_counter()
            db.match(v, 5, grow=False)
            ts[n] = time.perf_counter() - t0
        return ts, db

    out = []
    workloads = (
        (f"{task} run, {frames} frames", replay_run),
        ("10,000 random 4-d + 255 tail", replay_random),
    )
    for name, replay in workloads:
        times: dict[str, list[np.ndarray]] = {"kernel": [], "reference": []}
        dbs = {}
        gc.disable()
        try:
            scans = (("kernel", nearest_scan), ("reference", nearest_scan_reference))
            for _ in range(5):  # interleaved, so both see the same machine load
                for label, scan in scans:
                    situations.nearest_scan = scan
                    ts, dbs[label] = replay()
                    times[label].append(ts)
        finally:
            situations.nearest_scan = nearest_scan
            gc.enable()
        p50 = {k: 1e6 * min(float(np.median(t)) for t in v) for k, v in times.items()}
        mean = {k: 1e6 * min(float(t.mean()) for t in v) for k, v in times.items()}
        same = all(
            np.array_equal(getattr(dbs["kernel"], a), getattr(dbs["reference"], a))
            for a in ("vectors", "visits", "action_counts")
        )
        out.append(
            {
                "workload": name,
                "situations": len(dbs["kernel"]),
                "p50_us": p50,
                "mean_us": mean,
                "kernel_saves_p50_percent": 100.0 * (1.0 - p50["kernel"] / p50["reference"]),
                "same_databases": same,
            }
        )
    big = SituationDatabase(
        SituationConfig(dim=4, capacity=200_000, rebuild_min=10**6, rebuild_max=10**6)
    )
    for v in rng.uniform(0, 1, (100_000, 4)) * hi:
        big.add(v)
    rebuilds = []
    for _ in range(5):
        big.add(rng.uniform(0, 1, 4) * hi)
        t0 = time.perf_counter()
        big.rebuild()
        rebuilds.append(time.perf_counter() - t0)
    out.append(
        {"workload": "KD-tree rebuild, 100,000 4-d situations", "rebuild_ms": 1e3 * min(rebuilds)}
    )
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--actions", type=int, default=2000, help="timed actions per configuration")
    p.add_argument("--warmup", type=int, default=200)
    p.add_argument("--task", default="lateral", choices=("lateral", "angle"))
    p.add_argument("--noise", default="svideo")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--cores", type=int, default=1, help="pin to this many CPUs (0 = no pinning)")
    p.add_argument("--json", action="store_true", help="print a JSON summary as the last line")
    args = p.parse_args(argv)
    if args.cores > 0 and hasattr(os, "sched_setaffinity"):
        cpus = sorted(os.sched_getaffinity(0))[: args.cores]
        os.sched_setaffinity(0, set(cpus))
    cv2.setNumThreads(max(args.cores, 0))
    results: dict[str, Any] = {
        "python": platform.python_version(),
        "machine": platform.machine(),
        "cpus_used": args.cores or os.cpu_count(),
        "loop": [],
    }
    print(
        f"in-process learning loop, 320x240, task {args.task}, noise {args.noise}, "
        f"{args.actions} timed actions each, {args.cores or 'all'} core(s)"
    )
    configs = [("bgr", True), ("gray", True), ("gray", False)]
    for color, jpeg in configs:
        r = bench_loop(args.task, args.noise, color, args.actions, args.warmup, jpeg, args.seed)
        results["loop"].append(r)
        stages = ", ".join(f"{k} {v:.3f}" for k, v in r["stage_ms"].items())
        parts = ", ".join(f"{k} {v:.3f}" for k, v in r["learner_timings_ms"].items())
        print(
            f"  {color:4s} {'jpeg' if jpeg else 'raw '}: {r['actions_per_s']:7.0f} actions/s "
            f"({r['ms_per_action']:.3f} ms/action; {stages}) "
            f"[learner: {parts}] -> 170,000 actions in {r['seconds_for_170k_actions']:.0f} s"
        )
    rng = np.random.default_rng(args.seed)
    for n in (1_000, 10_000):
        ms = bench_smoothness(n, rng)
        results[f"smoothness_{n}_situations_ms"] = ms
        print(f"  one Smoothness evaluation over {n:,} situations x 11 actions: {ms:.3f} ms")
    print("  kNN match stage (k = 5), compiled tail scan vs its numpy reference:")
    results["knn_stage"] = bench_knn_stage(args.task, args.noise, 3000, args.seed)
    for r in results["knn_stage"]:
        if "rebuild_ms" in r:
            print(f"    {r['workload']}: {r['rebuild_ms']:.1f} ms (best of 5)")
            continue
        print(
            f"    {r['workload']:30s} ({r['situations']:,} situations): p50 "
            f"{r['p50_us']['kernel']:.1f} vs {r['p50_us']['reference']:.1f} us, mean "
            f"{r['mean_us']['kernel']:.1f} vs {r['mean_us']['reference']:.1f} us -> the kernel "
            f"saves {r['kernel_saves_p50_percent']:.0f} % of the stage; same databases: "
            f"{r['same_databases']}"
        )
    best = max(r["actions_per_s"] for r in results["loop"])
    results["target_actions_per_s"] = 2000
    results["target_met_by_best_configuration"] = bool(best >= 2000)
    print(
        f"  target >= 2,000 actions/s: best configuration {best:.0f} actions/s -> "
        f"{'met' if best >= 2000 else 'NOT met'}"
    )
    if args.json:
        print(json.dumps(results))
    return 0


if __name__ == "__main__":
    sys.exit(main())
