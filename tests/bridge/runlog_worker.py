"""One side of a run, logging through bridge.runlog like the real process will (for the tests).

    python tests/bridge/runlog_worker.py ROLE PART.rrd RECORDING_ID FRAMES [close|kill]

ROLE ``system`` logs the noisy camera, marks, ACSD, neighbours, learning scalars, the Q table,
CAN lines and the blueprint; ROLE ``simulator`` the rendered camera, the road, the vehicle pose,
ground-truth scalars and CAN rejects. Frames are numbered 0..FRAMES-1 with sim_time = 0.04 s
per frame. ``close`` closes (twice) and prints the stats as JSON; ``kill`` flushes, prints
``FLUSHED`` and blocks on stdin until the test kills it (a part file without footer).
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import cv2
import numpy as np

from bridge.runlog.config import RunLogConfig
from bridge.runlog.entities import Entities as E
from bridge.runlog.log import RunLog

IMAGE_EVERY = 10
CHART_EVERY = 20
Q_EVERY = 50
SYSTEM_TEXT_EVERY = 50
SIMULATOR_TEXT_EVERY = 40


def main() -> int:
    role, part, rid, frames = sys.argv[1], Path(sys.argv[2]), sys.argv[3], int(sys.argv[4])
    mode = sys.argv[5] if len(sys.argv) > 5 else "close"
    gradient = np.tile(np.arange(64, dtype=np.uint8) * 4, (48, 1))
    ok, enc = cv2.imencode(".jpg", gradient)
    assert ok
    jpeg = enc.tobytes()
    rng = np.random.default_rng(1 if role == "system" else 2)
    config = RunLogConfig(
        save_path=part,
        recording_id=rid,
        image_every_n=IMAGE_EVERY,
        chart_every_n=CHART_EVERY,
        q_table_every_n=Q_EVERY,
    )
    log = RunLog(config)
    if role == "system":
        log.send_blueprint()
    else:
        s = np.linspace(0, 2 * np.pi, 100)
        log.road_map(E.ROAD, np.column_stack([50 * np.cos(s), 30 * np.sin(s)]), half_width_m=3.5)
    q = rng.random((30, 11))
    for i in range(frames):
        log.set_frame(i, i * 0.04)
        if role == "system":
            log.jpeg(E.CAMERA_NOISY, jpeg)
            log.marks(E.MARKS, rng.random((6, 2)) * (64, 48))
            log.vector(E.ACSD, rng.random(12))
            log.neighbours(E.NEIGHBOURS, [4, 9, 17], rng.random(3))
            log.scalar(E.REWARD, float(i))
            log.scalar(E.TD_ERROR, 0.5)
            log.scalar(E.ACTION, float(i % 11))
            log.scalars({"frame_to_command_ms": 1.5, "perception_ms": 0.7}, E.LATENCY)
            log.q_table(E.Q_TABLE, q, np.ones_like(q))
            if i % SYSTEM_TEXT_EVERY == 0:
                log.text(E.CAN_LOG, f"STEERING_CMD sent for frame {i}")
        else:
            log.jpeg(E.CAMERA_RAW, jpeg)
            log.vehicle_pose(
                E.VEHICLE, 50 * np.cos(i / 100), 30 * np.sin(i / 100), i / 100 + np.pi / 2
            )
            log.scalar(E.LATERAL_ERROR, 0.1 * np.sin(i / 10))
            log.scalar(E.STEER, 0.02)
            if i % SIMULATOR_TEXT_EVERY == 0:
                log.text(E.CAN_LOG, f"STEERING_CMD rejected at frame {i}: bad checksum", "WARN")
    if mode == "kill":
        log.flush()
        print("FLUSHED", flush=True)
        sys.stdin.read()  # blocks until the test kills this process
        return 3
    log.close()
    log.close()
    print(json.dumps(log.stats), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
