"""Check a video link by hand: publish a moving test picture, or subscribe and measure.

    python -m bridge.video_tool publish --zenoh-listen tcp/127.0.0.1:7447 --fps 25 --preset svideo
    python -m bridge.video_tool subscribe --zenoh-connect tcp/127.0.0.1:7447 --frames 100 --json
    python -m bridge.video_tool subscribe --source v4l2:///dev/video0 --frames 50

Both print a readiness line (``READY publish ...`` / ``READY subscribe ...``) as soon as their
zenoh entity is declared, so scripts and tests wait on it instead of sleeping. ``publish`` stamps
``sim_time_s = seq / 25`` into every header (``--check`` on the subscriber verifies it, together
with the stamped pixel code and the picture size). With ``--json`` the last stdout line is a
machine-readable summary.
"""

from __future__ import annotations

import argparse
import json
import math
import signal
import sys
import time
from types import FrameType
from typing import Any

import cv2
import numpy as np

from bridge import keys, seqcode
from bridge.errors import BridgeError
from bridge.frame import FrameFlags, FrameHeader, encode_header, encode_jpeg
from bridge.noise.config import PRESETS, NoiseConfig
from bridge.noise.link import AnalogLink
from bridge.recording import Recorder
from bridge.sources.open import open_frame_source
from bridge.video import VideoPublisher, parse_priority
from bridge.zenoh_config import ZenohConfig, open_session

SIM_PERIOD_S = 1.0 / 25.0
"""The test publisher's simulated frame period: header sim_time_s = seq * SIM_PERIOD_S."""


def road_pattern(width: int, height: int, t: float) -> np.ndarray:
    """A road-like BGR picture: sky, grass, a curving grey road with edge lines and moving
    dashes."""
    img = np.empty((height, width, 3), np.uint8)
    horizon = int(height * 0.4)
    img[:horizon] = (200, 165, 125)
    img[horizon:] = (55, 105, 60)
    cx = width / 2 + 0.12 * width * math.sin(t * 0.7)
    bend = 0.25 * width * math.sin(t * 0.3)
    ys = np.arange(horizon, height)
    depth = (ys - horizon) / max(1, height - 1 - horizon)  # 0 at the horizon, 1 at the bottom
    centre = cx + bend * (1 - depth) ** 2
    half = 0.02 * width + 0.55 * width * depth
    left = np.stack([centre - half, ys], axis=1).astype(np.int32)
    right = np.stack([centre + half, ys], axis=1).astype(np.int32)
    road = np.concatenate([left, right[::-1]])
    cv2.fillPoly(img, [road], (95, 95, 95))
    thick = max(1, width // 160)
    cv2.polylines(img, [left], False, (235, 235, 235), thick, cv2.LINE_AA)
    cv2.polylines(img, [right], False, (235, 235, 235), thick, cv2.LINE_AA)
    phase = (t * 2.0) % 1.0
    for k in range(8):
        d0 = ((k + phase) / 8.0) ** 2
        d1 = min(1.0, ((k + phase + 0.45) / 8.0) ** 2)
        i0 = int(d0 * (len(ys) - 1))
        i1 = int(d1 * (len(ys) - 1))
        if i1 > i0:
            pts = np.stack([centre[i0:i1], ys[i0:i1]], axis=1).astype(np.int32)
            cv2.polylines(img, [pts], False, (225, 225, 225), thick, cv2.LINE_AA)
    return img


class _Stop:
    """SIGTERM/SIGINT ask the loop to finish (and print its summary); handlers restored after."""

    def __init__(self) -> None:
        self.requested = False
        self._previous: dict[int, Any] = {}

    def __call__(self, signum: int, frame: FrameType | None) -> None:
        self.requested = True

    def __enter__(self) -> _Stop:
        for sig in (signal.SIGTERM, signal.SIGINT):
            self._previous[sig] = signal.signal(sig, self)
        return self

    def __exit__(self, *exc: object) -> None:
        for sig, handler in self._previous.items():
            signal.signal(sig, handler)


def _size(text: str) -> tuple[int, int]:
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"size must be WIDTHxHEIGHT, got {text!r}") from None
    if not (16 <= w <= 4096 and 16 <= h <= 4096):
        raise argparse.ArgumentTypeError(f"size {text} outside 16..4096")
    return w, h


def _pct(values: list[float], q: float) -> float | None:
    return float(np.percentile(values, q)) if values else None


def _summary_line(summary: dict[str, Any], as_json: bool) -> None:
    if as_json:
        print(json.dumps(summary, sort_keys=True), flush=True)
    else:
        for k, v in summary.items():
            print(f"{k}: {v}")
        sys.stdout.flush()


# --------------------------------------------------------------------------------- publish
def _publish(args: argparse.Namespace) -> int:
    with _Stop() as stop:
        return _publish_loop(args, stop)


def _publish_loop(args: argparse.Namespace, stop: _Stop) -> int:
    width, height = args.size
    zcfg = ZenohConfig.from_args(args, default=ZenohConfig.listener())
    noise_cfg = NoiseConfig.preset(args.preset)
    link = AnalogLink(noise_cfg, np.random.default_rng(args.seed))
    flags = FrameFlags.SEQ_STAMPED if args.stamp_seq else FrameFlags.NONE
    code = seqcode.SeqCode()

    def make(seq: int) -> tuple[bytes, Any, float, float]:
        img = road_pattern(width, height, seq * SIM_PERIOD_S)
        if args.stamp_seq:
            code.stamp(img, seq)
        t0 = time.perf_counter()
        noisy, record = link.apply(img)
        t1 = time.perf_counter()
        jpeg = encode_jpeg(noisy, args.quality)
        t2 = time.perf_counter()
        return jpeg, record, t1 - t0, t2 - t1

    noise_s: list[float] = []
    encode_s: list[float] = []
    bank: list[tuple[bytes, Any]] = []
    if args.pregenerate:
        for i in range(args.pregenerate):
            jpeg, record, tn, te = make(args.start_seq + i)
            bank.append((jpeg, record))
            noise_s.append(tn)
            encode_s.append(te)
    published = 0
    with open_session(zcfg) as session:
        pub = VideoPublisher(
            session, args.vehicle, priority=parse_priority(args.priority), express=args.express
        )
        with pub:
            print(f"READY publish key={pub.key} zenoh={zcfg.describe()}", flush=True)
            if args.wait_subscriber > 0:
                if not pub.wait_for_subscriber(args.wait_subscriber):
                    print(f"error: no subscriber within {args.wait_subscriber} s", file=sys.stderr)
                    return 1
                print("MATCHED", flush=True)
            period = 1.0 / args.fps if args.fps > 0 else 0.0
            t_start = time.monotonic()
            next_t = t_start
            seq = args.start_seq
            while not stop.requested and (args.count == 0 or published < args.count):
                if bank:
                    jpeg, record = bank[(seq - args.start_seq) % len(bank)]
                else:
                    jpeg, record, tn, te = make(seq)
                    noise_s.append(tn)
                    encode_s.append(te)
                if period:
                    now = time.monotonic()
                    if next_t > now:
                        time.sleep(next_t - now)
                    next_t = max(next_t + period, time.monotonic() - period)
                header = FrameHeader(
                    seq=seq,
                    sim_time_s=seq * SIM_PERIOD_S,
                    send_time_ns=time.time_ns(),
                    width=width,
                    height=height,
                    channels=3,
                    noise=record,
                    flags=flags,
                    quality=args.quality,
                )
                pub.publish(jpeg, encode_header(header, jpeg))
                published += 1
                seq += 1
            duration = time.monotonic() - t_start
    both = [a + b for a, b in zip(noise_s, encode_s, strict=True)]
    summary = {
        "role": "publish",
        "published": published,
        "duration_s": round(duration, 4),
        "rate_fps": round(published / duration, 1) if duration > 0 else None,
        "size": f"{width}x{height}",
        "preset": args.preset,
        "noise_us_p50": _us(_pct(noise_s, 50)),
        "noise_us_p99": _us(_pct(noise_s, 99)),
        "encode_us_p50": _us(_pct(encode_s, 50)),
        "encode_us_p99": _us(_pct(encode_s, 99)),
        "noise_encode_us_p50": _us(_pct(both, 50)),
        "noise_encode_us_p99": _us(_pct(both, 99)),
        "interrupted": stop.requested,
    }
    _summary_line(summary, args.json)
    return 0


def _us(seconds: float | None) -> float | None:
    return None if seconds is None else round(seconds * 1e6, 1)


# --------------------------------------------------------------------------------- subscribe
def _subscribe(args: argparse.Namespace) -> int:
    with _Stop() as stop:
        return _subscribe_loop(args, stop)


def _subscribe_loop(args: argparse.Namespace, stop: _Stop) -> int:
    zcfg = ZenohConfig.from_args(args, default=ZenohConfig.connector())
    source = open_frame_source(args.source, vehicle_id=args.vehicle, zenoh=zcfg)
    recorder = Recorder(args.record) if args.record else None
    code = seqcode.SeqCode()
    latency_us: list[float] = []
    arrival_us: list[float] = []
    decode_us: list[float] = []
    check_failures: list[str] = []
    unreadable_codes = 0
    decoded = 0
    first_seq = last_seq = None
    t_first = t_last = None
    timed_out = False
    try:
        print(f"READY subscribe source={args.source} vehicle={args.vehicle}", flush=True)
        deadline = time.monotonic() + args.timeout
        while not stop.requested:
            stats = source.stats
            if decoded >= args.frames and stats.restarts >= args.min_restarts:
                break
            if args.until_seq is not None and (stats.last_seq or -1) >= args.until_seq:
                break
            if source.at_end:
                break
            if (
                args.idle_timeout > 0
                and t_last is not None
                and time.monotonic() - t_last > args.idle_timeout
            ):
                break
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                timed_out = True
                break
            t_read = time.perf_counter()
            frame = source.read(min(remaining, 0.25))
            if frame is None:
                continue
            t_done_ns = time.time_ns()
            decode_us.append((time.perf_counter() - t_read) * 1e6)
            decoded += 1
            h = frame.header
            if not h.synthetic:
                latency_us.append((t_done_ns - h.send_time_ns) / 1e3)
                arrival_us.append((frame.recv_time_ns - h.send_time_ns) / 1e3)
            first_seq = h.seq if first_seq is None else first_seq
            last_seq = h.seq
            t_first = t_first if t_first is not None else time.monotonic()
            t_last = time.monotonic()
            if recorder is not None:
                recorder.write_frame(frame)
            if args.check:
                problem = _check(frame, args, code)
                if problem == "unreadable":
                    unreadable_codes += 1
                elif problem:
                    check_failures.append(f"seq {h.seq}: {problem}")
        stats = source.stats
    finally:
        source.close()
        if recorder is not None:
            recorder.close()
    active = (t_last - t_first) if t_first is not None and t_last is not None else 0.0
    summary = {
        "role": "subscribe",
        "frames": decoded,
        "stats": stats.as_dict(),
        "first_seq": first_seq,
        "last_seq": last_seq,
        "fps": round((decoded - 1) / active, 1) if active > 0 else None,
        "received_fps": round(stats.received / active, 1) if active > 0 else None,
        "latency_us_p50": _round(_pct(latency_us, 50)),
        "latency_us_p99": _round(_pct(latency_us, 99)),
        "latency_us_max": _round(max(latency_us) if latency_us else None),
        "arrival_us_p50": _round(_pct(arrival_us, 50)),
        "arrival_us_p99": _round(_pct(arrival_us, 99)),
        "read_us_p50": _round(_pct(decode_us, 50)),
        "check_failures": len(check_failures),
        "check_failure_examples": check_failures[:5],
        "unreadable_codes": unreadable_codes,
        "timed_out": timed_out,
        "record": args.record,
    }
    _summary_line(summary, args.json)
    return 1 if timed_out else 0


def _round(v: float | None) -> float | None:
    return None if v is None else round(v, 1)


def _check(frame: Any, args: argparse.Namespace, code: seqcode.SeqCode) -> str:
    """What is wrong with a frame from ``publish`` (empty string: nothing)."""
    h = frame.header
    if abs(h.sim_time_s - h.seq * SIM_PERIOD_S) > 1e-9:
        return f"sim_time_s {h.sim_time_s} != seq * {SIM_PERIOD_S}"
    if frame.image.shape != h.shape:
        return f"image {frame.image.shape} != header {h.shape}"
    if args.expect_size is not None and (h.width, h.height) != args.expect_size:
        return f"size {h.width}x{h.height} != expected {args.expect_size}"
    if args.expect_preset is not None and h.noise.preset != args.expect_preset:
        return f"noise preset {h.noise.preset} != {args.expect_preset}"
    if h.flags & FrameFlags.SEQ_STAMPED:
        value = code.decode(frame.image)
        if value is None:
            return "unreadable"
        if value != h.seq % seqcode.SEQ_MODULUS:
            return f"pixel code {value} != seq {h.seq} mod 2**16"
    return ""


# --------------------------------------------------------------------------------- CLI
def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="python -m bridge.video_tool", description=__doc__.split("\n")[0]
    )
    parser.add_argument("--debug", action="store_true", help="show tracebacks")
    sub = parser.add_subparsers(dest="command", required=True)

    pub = sub.add_parser("publish", help="publish a moving, noisy test picture")
    ZenohConfig.add_arguments(pub)
    pub.add_argument("--vehicle", default=keys.DEFAULT_VEHICLE_ID)
    pub.add_argument("--size", type=_size, default=(320, 240), metavar="WxH")
    pub.add_argument("--fps", type=float, default=25.0, help="frame rate; 0 = as fast as possible")
    pub.add_argument("--count", type=int, default=0, help="frames to send; 0 = until stopped")
    pub.add_argument("--start-seq", type=int, default=0)
    pub.add_argument("--preset", choices=sorted(PRESETS), default="svideo")
    pub.add_argument("--seed", type=int, default=0)
    pub.add_argument("--quality", type=int, default=85)
    pub.add_argument("--stamp-seq", action="store_true", help="stamp seq into the pixels")
    pub.add_argument(
        "--wait-subscriber", type=float, default=0.0, metavar="S",
        help="wait up to S seconds for a subscriber before sending (prints MATCHED)",
    )  # fmt: skip
    pub.add_argument(
        "--pregenerate", type=int, default=0, metavar="N",
        help="prepare N noisy JPEGs first and cycle them (measures the link, not the encoder)",
    )  # fmt: skip
    pub.add_argument("--priority", default="data_high")
    pub.add_argument("--no-express", dest="express", action="store_false")
    pub.add_argument("--json", action="store_true")

    s = sub.add_parser("subscribe", help="receive frames and report latency, drops and gaps")
    ZenohConfig.add_arguments(s)
    s.add_argument("--source", default="zenoh", help="frame source URL (default: zenoh)")
    s.add_argument("--vehicle", default=keys.DEFAULT_VEHICLE_ID)
    s.add_argument("--frames", type=int, default=100, help="stop after this many frames")
    s.add_argument("--min-restarts", type=int, default=0, help="... and this many restarts")
    s.add_argument("--timeout", type=float, default=30.0, help="give up after S seconds")
    s.add_argument(
        "--until-seq", type=int, default=None, metavar="SEQ",
        help="stop once a frame numbered SEQ or later has arrived",
    )  # fmt: skip
    s.add_argument(
        "--idle-timeout", type=float, default=0.0, metavar="S",
        help="stop when no frame came for S seconds after the first (0: never)",
    )  # fmt: skip
    s.add_argument("--record", default=None, metavar="PATH", help="record the frames")
    s.add_argument("--check", action="store_true", help="verify headers and pixel codes")
    s.add_argument("--expect-size", type=_size, default=None, metavar="WxH")
    s.add_argument("--expect-preset", default=None)
    s.add_argument("--json", action="store_true")
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        if args.command == "publish":
            if args.count < 0 or args.fps < 0 or args.pregenerate < 0:
                parser.error("--count, --fps and --pregenerate must be >= 0")
            return _publish(args)
        return _subscribe(args)
    except BridgeError as exc:
        if args.debug:
            raise
        print(f"error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
