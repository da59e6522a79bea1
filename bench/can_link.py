"""Benchmark: STEERING_CMD latency System-PC -> Simulator-PC through the converter box, and
the codec's cost per message.

    python bench/can_link.py [--seconds-25hz 20] [--seconds-1khz 5] [--json]

Starts the real ``converter-box`` (``--port 0``) and a receiver process (a ``SteeringReceiver``
feeding an ``Eps``, the simulator's end). This process is the System-PC: it sends commands at
25 Hz (PAL frame rate) and at 1 kHz with ``SteeringSender`` and stamps each send; the receiver
stamps each command the EPS accepted. Both stamps come from CLOCK_MONOTONIC
(``time.monotonic_ns``), which is one clock for all processes of a Linux machine, so the
difference is the one-way latency: encode + WebSocket to the hub + the hub's virtual bus +
WebSocket to the receiver + check + EPS. Prints p50/p90/p99/max per rate (never asserts them;
the issue's target is p99 <= 2 ms at 25 Hz), then the per-message cost of encode, check and
Eps.on_frame in this process.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import queue
import subprocess
import sys
import threading
import time
import timeit
from pathlib import Path
from typing import Any

import numpy as np

from bridge.can_bus import CanBusConfig
from bridge.can_codec import Node, NodeState, Status, SteeringCommand, default_codec
from bridge.converter_box import READY_PREFIX
from bridge.steering_link import SteeringReceiver, SteeringSender
from simulator_pc.eps import Eps

REPO = Path(__file__).resolve().parents[1]
TIMEOUT_S = 30.0


# --------------------------------------------------------------------------- receiver process


def run_receiver(url: str) -> int:
    eps = Eps(max_steer_rad=0.5, rate_limit_radps=10.0, watchdog_s=3600.0)
    arrivals: dict[int, int] = {}
    with SteeringReceiver.open(CanBusConfig("remote", url), eps) as rx:
        print("ready", flush=True)
        while True:
            accepted = rx.poll(1.0, max_frames=1)
            now_ns = time.monotonic_ns()
            if accepted and eps.last_frame_seq is not None:
                arrivals[eps.last_frame_seq] = now_ns
            status = rx.peer_status
            if status is not None and status.state is NodeState.STOPPING:
                break
    print(json.dumps({"arrivals": arrivals, "eps": eps.stats.as_dict()}), flush=True)
    return 0


# --------------------------------------------------------------------------- helpers


class Child:
    def __init__(self, args: list[str]) -> None:
        env = {**os.environ, "PYTHONUNBUFFERED": "1", "PYTHONPATH": str(REPO)}
        self.popen = subprocess.Popen(args, stdout=subprocess.PIPE, text=True, env=env, cwd=REPO)
        self.lines: queue.Queue[str | None] = queue.Queue()
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self) -> None:
        assert self.popen.stdout is not None
        for line in self.popen.stdout:
            self.lines.put(line.rstrip("\n"))
        self.lines.put(None)

    def wait_line(self, prefix: str, timeout_s: float = TIMEOUT_S) -> str:
        deadline = time.monotonic() + timeout_s
        while (remaining := deadline - time.monotonic()) > 0:
            try:
                line = self.lines.get(timeout=remaining)
            except queue.Empty:
                break
            if line is None:
                break
            if line.startswith(prefix):
                return line
        raise RuntimeError(f"child {self.popen.args!r} gave no line starting {prefix!r}")

    def stop(self) -> None:
        if self.popen.poll() is None:
            self.popen.terminate()
            try:
                self.popen.wait(timeout=10)
            except subprocess.TimeoutExpired:
                self.popen.kill()
                self.popen.wait()


def percentiles_ms(latencies_ns: list[int]) -> dict[str, float]:
    arr = np.asarray(latencies_ns, dtype=np.float64) / 1e6
    return {
        "p50_ms": float(np.percentile(arr, 50)),
        "p90_ms": float(np.percentile(arr, 90)),
        "p99_ms": float(np.percentile(arr, 99)),
        "max_ms": float(arr.max()),
    }


def send_paced(
    tx: SteeringSender, rate_hz: float, seconds: float, first_seq: int
) -> dict[int, int]:
    """Send at ``rate_hz`` for ``seconds``; return send stamps by frame_seq."""
    period_ns = int(1e9 / rate_hz)
    count = int(rate_hz * seconds)
    stamps: dict[int, int] = {}
    next_ns = time.monotonic_ns()
    for i in range(count):
        wait_ns = next_ns - time.monotonic_ns()
        if wait_ns > 0:
            time.sleep(wait_ns / 1e9)
        seq = first_seq + i
        stamps[seq] = time.monotonic_ns()
        tx.send(seq % 11, seq)
        next_ns += period_ns
    return stamps


def codec_costs(n: int = 20000) -> dict[str, float]:
    codec = default_codec()
    cmd = SteeringCommand.from_index(3, 12345, 7)
    frame = codec.encode(cmd)
    frames = [codec.encode(SteeringCommand.from_index(i % 11, i, i % 16)) for i in range(n)]
    eps = Eps(0.5, 10.0, watchdog_s=3600.0)
    it = iter(frames)
    status = codec.encode(Status(Node.SIMULATOR))
    return {
        "encode_steering_us": timeit.timeit(lambda: codec.encode(cmd), number=n) / n * 1e6,
        "check_steering_us": timeit.timeit(lambda: codec.check(frame), number=n) / n * 1e6,
        "check_status_us": timeit.timeit(lambda: codec.check(status), number=n) / n * 1e6,
        "eps_on_frame_us": timeit.timeit(lambda: eps.on_frame(next(it)), number=n) / n * 1e6,
    }


# --------------------------------------------------------------------------- main


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--seconds-25hz", type=float, default=20.0, help="duration at 25 Hz [s]")
    parser.add_argument("--seconds-1khz", type=float, default=5.0, help="duration at 1 kHz [s]")
    parser.add_argument("--json", action="store_true", help="JSON summary as the last line")
    parser.add_argument(
        "--role", choices=["sender", "receiver"], default="sender", help=argparse.SUPPRESS
    )
    parser.add_argument("--url", help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.role == "receiver":
        return run_receiver(args.url)

    load_before = os.getloadavg()[0]
    box = Child([sys.executable, "-m", "bridge.converter_box", "--port", "0"])
    receiver: Child | None = None
    try:
        url = box.wait_line(READY_PREFIX).split()[-1]
        receiver = Child(
            [sys.executable, str(Path(__file__).resolve()), "--role", "receiver", "--url", url]
        )
        receiver.wait_line("ready")
        phases = [("25 Hz", 25.0, args.seconds_25hz), ("1 kHz", 1000.0, args.seconds_1khz)]
        stamps: dict[str, dict[int, int]] = {}
        with SteeringSender.open(CanBusConfig("remote", url)) as tx:
            seq = len(send_paced(tx, 25.0, 0.4, 0))  # warm-up, not counted
            for name, rate, seconds in phases:
                stamps[name] = send_paced(tx, rate, seconds, seq)
                seq += len(stamps[name])
            tx.send_status(NodeState.STOPPING)
            result = json.loads(receiver.wait_line("{"))
        arrivals = {int(k): v for k, v in result["arrivals"].items()}
    finally:
        if receiver is not None:
            receiver.stop()
        box.stop()

    summary: dict[str, Any] = {
        "python": platform.python_version(),
        "cpus": os.cpu_count(),
        "rates": {},
        "eps_rejected": result["eps"]["rejected_total"],
        "load_average_1min": [load_before, os.getloadavg()[0]],
    }
    print(f"STEERING_CMD latency System-PC -> converter box -> Simulator-PC (EPS accepted), {url}")
    print(
        f"python {platform.python_version()}, {os.cpu_count()} CPUs, 1-min load average "
        f"{load_before:.2f} before / {os.getloadavg()[0]:.2f} after (other work shares the CPUs)"
    )
    print(
        f"{'rate':>6} {'sent':>6} {'recv':>6} {'lost':>5} "
        f"{'p50 ms':>8} {'p90 ms':>8} {'p99 ms':>8} {'max ms':>8}"
    )
    for name, _rate, _seconds in phases:
        sent = stamps[name]
        lat = [arrivals[s] - t for s, t in sent.items() if s in arrivals]
        stats = percentiles_ms(lat)
        lost = len(sent) - len(lat)
        summary["rates"][name] = {"sent": len(sent), "received": len(lat), "lost": lost, **stats}
        print(
            f"{name:>6} {len(sent):>6} {len(lat):>6} {lost:>5} {stats['p50_ms']:>8.3f} "
            f"{stats['p90_ms']:>8.3f} {stats['p99_ms']:>8.3f} {stats['max_ms']:>8.3f}"
        )
    p99 = summary["rates"]["25 Hz"]["p99_ms"]
    print(f"target p99 <= 2 ms at 25 Hz: {'met' if p99 <= 2.0 else 'NOT met'} ({p99:.3f} ms)")
    costs = codec_costs()
    summary["codec_us"] = costs
    print("codec cost per message (this process, 20,000 calls each):")
    for key, value in costs.items():
        print(f"  {key:<22} {value:8.2f} us")
    if args.json:
        print(json.dumps(summary, sort_keys=True))
    return 0


if __name__ == "__main__":
    sys.exit(main())
