"""Rerun run-log size and overhead: MB per 10,000 actions and microseconds per action.

    python bench/runlog.py [--actions N] [--image-every N] [--q-every N]

Logs a synthetic run the way the two processes do, both parts from this one process: per action
the system side logs the noisy 320x240 JPEG (about 10 KB), marks, ACSD, neighbours, 8 scalars
and a 200x11 Q table (rate-limited); the simulator side logs the rendered JPEG, the vehicle pose
and 3 scalars; a CAN line every 500 actions. Then merges the parts with ``rerun rrd merge`` and
prints the merged size per 10,000 actions, the logging time per action of each side, and the
cost of a disabled run log. The JPEGs are encoded before timing starts (encoding is the
simulator's and the noise model's cost, not the logger's).
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np

from bridge.runlog.config import RunLogConfig, new_recording_id
from bridge.runlog.entities import Entities as E
from bridge.runlog.log import RunLog
from bridge.runlog.merge import merge_parts, part_path
from bridge.runlog.readback import read_back


def synthetic_jpegs(count: int, rng: np.random.Generator) -> list[bytes]:
    """Road-like 320x240 frames with sensor noise, JPEG quality 70 (about 10 KB each)."""
    out = []
    for k in range(count):
        img = np.full((240, 320), 90, np.uint8)
        img[:110] = 150  # sky
        shift = int(20 * np.sin(k / 3))
        for x0 in (60, 160, 260):
            pts = np.array([[x0 + shift - 40, 239], [160 + (x0 - 160) // 6, 110]], np.int32)
            cv2.line(img, tuple(pts[0]), tuple(pts[1]), 235, 4)
        noisy = np.clip(img + rng.normal(0, 8, img.shape), 0, 255).astype(np.uint8)
        ok, enc = cv2.imencode(".jpg", noisy, [cv2.IMWRITE_JPEG_QUALITY, 70])
        assert ok
        out.append(enc.tobytes())
    return out


class Inputs:
    """Per-frame inputs drawn before timing starts (pools of distinct arrays)."""

    def __init__(self, rng: np.random.Generator, pool: int = 101) -> None:
        self.jpegs = synthetic_jpegs(
            pool, rng
        )  # distinct frames: no repeats inside a compressed chunk
        self.marks = [rng.random((12, 2)) * (320, 240) for _ in range(pool)]
        self.acsd = [rng.random(16) for _ in range(pool)]
        self.dist = [rng.random(5) for _ in range(pool)]
        self.ids = np.arange(5)
        self.q = rng.random((200, 11))
        self.pool = pool


def log_system(log: RunLog, i: int, x: Inputs) -> None:
    k = i % x.pool
    log.set_frame(i, i * 0.04)
    log.jpeg(E.CAMERA_NOISY, x.jpegs[k])
    log.marks(E.MARKS, x.marks[k])
    log.vector(E.ACSD, x.acsd[k])
    log.neighbours(E.NEIGHBOURS, x.ids, x.dist[k])
    log.scalar(E.SITUATION, float(i % 200))
    log.scalar(E.ACTION, float(i % 11))
    log.scalar(E.REWARD, 1.0)
    log.scalar(E.TD_ERROR, 0.01)
    log.scalar(E.SMOOTHNESS, 0.5)
    log.scalars({"perception_ms": 0.8, "agent_ms": 0.1, "frame_to_command_ms": 1.2}, E.LATENCY)
    log.q_table(E.Q_TABLE, x.q, None)


def log_simulator(log: RunLog, i: int, jpeg: bytes) -> None:
    log.set_frame(i, i * 0.04)
    log.jpeg(E.CAMERA_RAW, jpeg)
    log.vehicle_pose(E.VEHICLE, 0.5 * i, np.sin(i / 50), 0.01 * i)
    log.scalar(E.LATERAL_ERROR, 0.1)
    log.scalar(E.STEER, 0.01)
    log.scalar(f"{E.LATENCY}/command_applied_ms", 0.3)
    if i % 500 == 0:
        log.text(E.CAN_LOG, f"STEERING_CMD rejected: stale counter at frame {i}", "WARN")


def run(actions: int, image_every: int, q_every: int) -> dict[str, float | int]:
    rng = np.random.default_rng(0)
    x = Inputs(rng)
    road = np.column_stack([np.linspace(0, 500, 400), 20 * np.sin(np.linspace(0, 6, 400))])
    rid = new_recording_id()
    with tempfile.TemporaryDirectory(prefix="rlsteer-bench-runlog-") as tmp:
        run_path = Path(tmp) / "run.rrd"
        parts = [part_path(run_path, "system"), part_path(run_path, "simulator")]
        base = RunLogConfig(recording_id=rid, image_every_n=image_every, q_table_every_n=q_every)
        t_sys = t_sim = 0.0
        with (
            RunLog(replace(base, save_path=parts[0])) as sys_log,
            RunLog(replace(base, save_path=parts[1])) as sim_log,
        ):
            sys_log.send_blueprint()
            sim_log.road_map(E.ROAD, road, half_width_m=3.5)
            for i in range(actions):
                t0 = time.perf_counter()
                log_system(sys_log, i, x)
                t1 = time.perf_counter()
                log_simulator(sim_log, i, x.jpegs[(i + 50) % x.pool])
                t2 = time.perf_counter()
                t_sys += t1 - t0
                t_sim += t2 - t1
            t0 = time.perf_counter()
        t_close = time.perf_counter() - t0
        merged = merge_parts(parts, run_path)
        summary = read_back(merged)
        size = summary.size_bytes
        part_sizes = [p.stat().st_size for p in parts]

    off = RunLog(RunLogConfig(enabled=False))
    t0 = time.perf_counter()
    for i in range(actions):
        log_system(off, i, x)
        log_simulator(off, i, x.jpegs[0])
    t_off = time.perf_counter() - t0
    return {
        "actions": actions,
        "image_every_n": image_every,
        "q_table_every_n": q_every,
        "jpeg_bytes_mean": int(np.mean([len(j) for j in x.jpegs])),
        "images_logged_per_side": summary.rows_of(E.CAMERA_NOISY),
        "merged_mb": round(size / 1e6, 3),
        "parts_mb": round(sum(part_sizes) / 1e6, 3),
        "mb_per_10k_actions": round(size / 1e6 * 10_000 / actions, 2),
        "us_per_action_system": round(t_sys / actions * 1e6, 1),
        "us_per_action_simulator": round(t_sim / actions * 1e6, 1),
        "close_s": round(t_close, 3),
        "us_per_action_disabled": round(t_off / actions * 1e6, 2),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--actions", type=int, default=10_000)
    ap.add_argument("--image-every", type=int, default=10)
    ap.add_argument("--q-every", type=int, default=500)
    args = ap.parse_args()
    rows = [run(args.actions, args.image_every, args.q_every)]
    if args.image_every != 1:
        rows.append(run(min(args.actions, 2_000), 1, args.q_every))  # every frame, for contrast
    print(
        f"{'actions':>8} {'img/n':>5} {'jpeg B':>7} {'MB':>7} {'MB/10k':>7} "
        f"{'us/act sys':>10} {'us/act sim':>10} {'us/act off':>10}"
    )
    for r in rows:
        print(
            f"{r['actions']:>8} {r['image_every_n']:>5} {r['jpeg_bytes_mean']:>7} "
            f"{r['merged_mb']:>7} "
            f"{r['mb_per_10k_actions']:>7} {r['us_per_action_system']:>10} "
            f"{r['us_per_action_simulator']:>10} {r['us_per_action_disabled']:>10}"
        )
    print(json.dumps(rows))


if __name__ == "__main__":
    main()
