"""A client process of the converter box for the integration tests (not a test module).

    python can_link_peer.py simulator URL N   # answers every STEERING_CMD with a VEHICLE_STATE
    python can_link_peer.py system URL N      # sends N commands, collects N states

Each prints ``ready`` once its bus is open and, at the end, one JSON line with the frame
sequence numbers it accepted, in arrival order. Every wait is bounded by ``--deadline-s``.
"""

from __future__ import annotations

import argparse
import json
import sys
import time

from bridge.can_bus import CanBusConfig, opened_bus
from bridge.can_codec import NodeState, VehicleState, extend_seq
from bridge.steering_link import (
    SteeringReceiver,
    SteeringSender,
    VehicleStateReceiver,
    VehicleStateSender,
)
from simulator_pc.eps import Eps

WINDOW = 64  # commands in flight before the system side waits for answers


def run_simulator(config: CanBusConfig, count: int, deadline: float) -> dict[str, object]:
    eps = Eps(max_steer_rad=0.5, rate_limit_radps=10.0, watchdog_s=60.0)
    seqs: list[int] = []
    with opened_bus(config) as bus, SteeringReceiver(bus, eps) as rx, VehicleStateSender(bus) as tx:
        print("ready", flush=True)
        while len(seqs) < count and time.monotonic() < deadline:
            if rx.poll(0.2, max_frames=1) and eps.last_command is not None:
                cmd = eps.last_command
                seqs.append(cmd.frame_seq)
                tx.send(
                    VehicleState(
                        speed_mps=10.0,
                        steer_angle_rad=eps.target_steer_rad(),
                        frame_seq=cmd.frame_seq,
                        episode_reset=cmd.frame_seq == 0,
                    )
                )
        tx.send_status(NodeState.STOPPING, eps_stats=eps.stats)
    return {"role": "simulator", "frame_seqs": seqs, "eps": eps.stats.as_dict()}


def run_system(config: CanBusConfig, count: int, deadline: float) -> dict[str, object]:
    seqs: list[int] = []
    sent = 0
    with opened_bus(config) as bus, SteeringSender(bus) as tx, VehicleStateReceiver(bus) as rx:
        print("ready", flush=True)
        tx.send_status(NodeState.RUNNING)
        while len(seqs) < count and time.monotonic() < deadline:
            while sent < count and sent - len(seqs) < WINDOW:
                tx.send(sent % 11, sent)
                sent += 1
            for state in rx.poll(0.2):
                reference = seqs[-1] if seqs else 0
                seqs.append(extend_seq(state.frame_seq, reference))
        stats = rx.stats
    return {
        "role": "system",
        "sent": sent,
        "frame_seqs": seqs,
        "rejected": stats.rejected_total,
        "lost": stats.lost,
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser()
    parser.add_argument("role", choices=["simulator", "system"])
    parser.add_argument("url")
    parser.add_argument("count", type=int)
    parser.add_argument("--deadline-s", type=float, default=60.0)
    args = parser.parse_args(argv)
    config = CanBusConfig("remote", args.url)
    deadline = time.monotonic() + args.deadline_s
    run = run_simulator if args.role == "simulator" else run_system
    result = run(config, args.count, deadline)
    print(json.dumps(result), flush=True)
    return 0 if len(result["frame_seqs"]) == args.count else 1  # type: ignore[arg-type]


if __name__ == "__main__":
    sys.exit(main())
