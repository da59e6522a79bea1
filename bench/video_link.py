"""Benchmark of the video link: noise + encode cost, and two real processes over zenoh on loopback.

    python bench/video_link.py            # full run (about a minute)
    python bench/video_link.py --quick    # fewer frames
    python bench/video_link.py --json     # machine-readable summary as the last line
    python bench/video_link.py --noise-only             # part 1 only
    RLSTEER_NO_JIT=1 python bench/video_link.py --noise-only  # with the line pass in numpy

Prints:

1. the cost per frame of the noise model and of JPEG encoding, in this process, for every preset
   at 320x240 and 640x480 in colour and at 320x240 in gray (what the in-process learning loop
   uses): wall-clock p50/p99 and the thread's CPU time p50, which other load on the machine
   does not inflate by descheduling;
2. two processes (``python -m bridge.video_tool publish`` and ``subscribe``) exchanging frames at
   25 fps and at the highest rate, at both sizes: one-way latency send -> decoded p50/p99 (wall
   clock of one host), frames/s sent/received/decoded, drops and gaps as counted by the receiver.
   At 25 fps the publisher renders, adds noise and encodes every frame live; at the highest rate
   it cycles 50 pre-encoded noisy frames with fresh headers so the link, not the encoder, is
   measured. 500 frames at 25 fps, so that the p99 is not one of three outliers. With
   ``--fifo PRIO`` (default 10, when permitted) 320x240 at 25 fps is measured once more with both
   processes under ``chrt -f`` (SCHED_FIFO). Every row prints the load average around it: on the
   shared 2-CPU machine the p99 at 25 fps is CPU scheduling latency (see `bridge.video`), so a
   row means little without the load it was measured under;
3. the zenoh QoS sweep behind the defaults of `bridge.video` (priority, express, shared memory) at
   320x240, 25 fps and highest rate.

Targets (issue 3), at 320x240 with the ``svideo`` preset: noise + encode <= 1 ms a frame; latency
p99 <= 3 ms at 25 fps; >= 1,000 frames/s at the highest rate, drops counted.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bridge.frame import encode_jpeg  # noqa: E402
from bridge.noise.config import PRESET_ORDER  # noqa: E402
from bridge.noise.link import AnalogLink  # noqa: E402
from bridge.seqcode import SeqCode  # noqa: E402
from bridge.video_tool import road_pattern  # noqa: E402
from bridge.zenoh_config import free_tcp_port  # noqa: E402
from common.jit import NO_JIT  # noqa: E402

SIZES = ((320, 240), (640, 480))


def _pct(values: list[float], q: float) -> float:
    return float(np.percentile(values, q))


# --------------------------------------------------------------------------------- noise cost
def noise_cost(frames_per_case: int) -> list[dict[str, Any]]:
    rows = []
    cases = [(w, h, "bgr") for w, h in SIZES] + [(320, 240, "gray")]
    for w, h, kind in cases:
        pictures = [road_pattern(w, h, i * 0.04) for i in range(25)]
        if kind == "gray":  # what the in-process learning loop feeds the noise model
            pictures = [np.ascontiguousarray(cv2.cvtColor(p, cv2.COLOR_BGR2GRAY)) for p in pictures]
        n = frames_per_case if w == 320 else max(50, frames_per_case // 2)
        for preset in PRESET_ORDER:
            link = AnalogLink.from_seed(preset, 1)
            for p in pictures[:3]:  # warm the per-size caches
                encode_jpeg(link.apply(p)[0])
            noise_s, enc_s, both_s, cpu_s = [], [], [], []
            for i in range(n):
                c0 = time.thread_time()
                t0 = time.perf_counter()
                noisy, _ = link.apply(pictures[i % len(pictures)])
                t1 = time.perf_counter()
                cpu_s.append(time.thread_time() - c0)
                encode_jpeg(noisy, 85)
                t2 = time.perf_counter()
                noise_s.append(t1 - t0)
                enc_s.append(t2 - t1)
                both_s.append(t2 - t0)
            code = SeqCode()
            decode_s = []
            for i in range(min(n, 100)):
                noisy, _ = link.apply(code.stamp(pictures[i % len(pictures)].copy(), i))
                t0 = time.perf_counter()
                code.decode(noisy)
                decode_s.append(time.perf_counter() - t0)
            rows.append(
                {
                    "size": f"{w}x{h}",
                    "image": kind,
                    "preset": preset,
                    "seqcode_decode_us_p50": _pct(decode_s, 50) * 1e6,
                    "frames": n,
                    "noise_us_p50": _pct(noise_s, 50) * 1e6,
                    "noise_us_p99": _pct(noise_s, 99) * 1e6,
                    "noise_cpu_us_p50": _pct(cpu_s, 50) * 1e6,
                    "encode_us_p50": _pct(enc_s, 50) * 1e6,
                    "encode_us_p99": _pct(enc_s, 99) * 1e6,
                    "noise_encode_us_p50": _pct(both_s, 50) * 1e6,
                    "noise_encode_us_p99": _pct(both_s, 99) * 1e6,
                }
            )
    return rows


# --------------------------------------------------------------------------------- processes
def fifo_available(priority: int) -> bool:
    """True when this user may run processes under SCHED_FIFO (``chrt -f``): root or
    CAP_SYS_NICE, and a kernel that allows real-time scheduling here."""
    if shutil.which("chrt") is None:
        return False
    try:
        done = subprocess.run(
            ["chrt", "-f", str(priority), "true"], capture_output=True, timeout=10
        )
    except (OSError, subprocess.TimeoutExpired):
        return False
    return done.returncode == 0


class _Proc:
    def __init__(self, *args: str, fifo_priority: int = 0) -> None:
        env = dict(os.environ, RUST_LOG="error")
        prefix = ["chrt", "-f", str(fifo_priority)] if fifo_priority > 0 else []
        self.argv = [*prefix, sys.executable, "-m", "bridge.video_tool", *args]
        self.proc = subprocess.Popen(
            self.argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env
        )
        self.lines: list[str] = []

    def wait_line(self, prefix: str, timeout_s: float) -> None:
        """Read stdout until a line starts with ``prefix`` (bounded by ``timeout_s``)."""
        import selectors

        assert self.proc.stdout is not None
        sel = selectors.DefaultSelector()
        sel.register(self.proc.stdout, selectors.EVENT_READ)
        deadline = time.monotonic() + timeout_s
        try:
            while time.monotonic() < deadline:
                if not sel.select(timeout=max(0.0, deadline - time.monotonic())):
                    continue
                line = self.proc.stdout.readline()
                if not line:
                    raise RuntimeError(f"{self.argv} exited: {self.proc.stderr.read()}")  # type: ignore[union-attr]
                self.lines.append(line.rstrip("\n"))
                if line.startswith(prefix):
                    return
        finally:
            sel.close()
        raise RuntimeError(f"no {prefix!r} from {self.argv} within {timeout_s} s")

    def finish(self, timeout_s: float) -> dict[str, Any]:
        out, err = self.proc.communicate(timeout=timeout_s)
        self.lines.extend(out.splitlines())
        if not self.lines:
            raise RuntimeError(f"{self.argv}: no output; stderr: {err}")
        return json.loads(self.lines[-1])

    def kill(self) -> None:
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()


def run_pair(
    *,
    size: tuple[int, int],
    fps: float,
    count: int,
    pregenerate: int = 0,
    priority: str = "data_high",
    express: bool = True,
    shared_memory: bool = False,
    preset: str = "svideo",
    fifo_priority: int = 0,
) -> dict[str, Any]:
    """One subscriber and one publisher process; returns their merged summaries.

    ``fifo_priority`` > 0 runs both under ``chrt -f`` (SCHED_FIFO, every thread): the link's
    threads then get a CPU the moment they wake, whatever else the machine runs.
    """
    load_before = os.getloadavg()[0]
    port = free_tcp_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    shm = ["--zenoh-shared-memory"] if shared_memory else []
    sub = _Proc(
        "subscribe", "--zenoh-listen", endpoint, *shm, "--frames", str(10**9),
        "--until-seq", str(count - 1), "--idle-timeout", "3", "--timeout", "300", "--json",
        fifo_priority=fifo_priority,
    )  # fmt: skip
    pub: _Proc | None = None
    try:
        sub.wait_line("READY", 30)
        args = [
            "publish", "--zenoh-connect", endpoint, *shm, "--size", f"{size[0]}x{size[1]}",
            "--fps", str(fps), "--count", str(count), "--preset", preset,
            "--priority", priority, "--wait-subscriber", "30", "--json",
        ]  # fmt: skip
        if not express:
            args.append("--no-express")
        if pregenerate:
            args += ["--pregenerate", str(pregenerate)]
        pub = _Proc(*args, fifo_priority=fifo_priority)
        p = pub.finish(300)
        s = sub.finish(60)
    finally:
        sub.kill()
        if pub is not None:
            pub.kill()
    st = s["stats"]
    return {
        "size": f"{size[0]}x{size[1]}",
        "fps_target": "max" if fps == 0 else fps,
        "priority": priority,
        "express": express,
        "shm": shared_memory,
        "sched": f"fifo{fifo_priority}" if fifo_priority > 0 else "other",
        "load": round(max(load_before, os.getloadavg()[0]), 2),
        "sent": p["published"],
        "sent_fps": p["rate_fps"],
        "received": st["received"],
        "received_fps": s["received_fps"],
        "decoded": st["decoded"],
        "decoded_fps": s["fps"],
        "dropped": st["dropped"],
        "gaps": st["gaps"],
        "corrupt": st["corrupt"],
        "latency_us_p50": s["latency_us_p50"],
        "latency_us_p99": s["latency_us_p99"],
        "latency_us_max": s["latency_us_max"],
        "arrival_us_p50": s["arrival_us_p50"],
        "arrival_us_p99": s["arrival_us_p99"],
        "pub_noise_encode_us_p50": p["noise_encode_us_p50"],
    }


# --------------------------------------------------------------------------------- output
def _f(v: Any, width: int, digits: int = 0) -> str:
    if v is None:
        return "-".rjust(width)
    if isinstance(v, float):
        return f"{v:{width}.{digits}f}"
    return str(v).rjust(width)


def print_noise(rows: list[dict[str, Any]]) -> None:
    print("\n== noise model + JPEG encode (q85), per frame, this process ==")
    print("   (noise cpu: CPU time of this thread, unaffected by being descheduled; seqcode:")
    print("    reading the stamped frame number back from a noisy picture, p50)")
    print(
        f"{'size':>8} {'img':>4} {'preset':>18} {'n':>5} {'noise p50':>10} {'p99':>8} "
        f"{'cpu p50':>8} "
        f"{'enc p50':>8} {'p99':>8} {'both p50':>9} {'p99':>8} {'seqcode':>8}  [us]"
    )
    for r in rows:
        print(
            f"{r['size']:>8} {r['image']:>4} {r['preset']:>18} {r['frames']:>5} "
            f"{_f(r['noise_us_p50'], 10)} {_f(r['noise_us_p99'], 8)} "
            f"{_f(r['noise_cpu_us_p50'], 8)} {_f(r['encode_us_p50'], 8)} "
            f"{_f(r['encode_us_p99'], 8)} {_f(r['noise_encode_us_p50'], 9)} "
            f"{_f(r['noise_encode_us_p99'], 8)} "
            f"{_f(r['seqcode_decode_us_p50'], 8)}"
        )


def print_link(title: str, rows: list[dict[str, Any]]) -> None:
    print(f"\n== {title} ==")
    print(
        f"{'size':>8} {'rate':>5} {'prio':>16} {'expr':>5} {'shm':>4} {'sched':>6} {'load':>5} "
        f"{'sent':>6} {'sent/s':>7} "
        f"{'recv/s':>7} {'dec/s':>7} {'drops':>6} {'gaps':>5} {'corr':>4} "
        f"{'lat p50':>8} {'p99':>7} {'arr p50':>8} {'p99':>7}  [us]"
    )
    for r in rows:
        print(
            f"{r['size']:>8} {str(r['fps_target']):>5} {r['priority']:>16} {str(r['express']):>5} "
            f"{str(r['shm']):>4} {r['sched']:>6} {r['load']:>5.2f} "
            f"{r['sent']:>6} {_f(r['sent_fps'], 7)} {_f(r['received_fps'], 7)} "
            f"{_f(r['decoded_fps'], 7)} {r['dropped']:>6} {r['gaps']:>5} {r['corrupt']:>4} "
            f"{_f(r['latency_us_p50'], 8)} {_f(r['latency_us_p99'], 7)} "
            f"{_f(r['arrival_us_p50'], 8)} {_f(r['arrival_us_p99'], 7)}"
        )


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--quick", action="store_true", help="fewer frames per case")
    parser.add_argument("--no-sweep", action="store_true", help="skip the QoS sweep")
    parser.add_argument(
        "--noise-only", action="store_true", help="only the noise + encode cost (part 1)"
    )
    parser.add_argument("--json", action="store_true", help="summary JSON as the last line")
    parser.add_argument(
        "--fifo", type=int, default=10, metavar="PRIO",
        help="also measure 320x240 at 25 fps with both processes under chrt -f PRIO "
        "(SCHED_FIFO; skipped when not permitted); 0 = do not",
    )  # fmt: skip
    args = parser.parse_args(argv)
    # 500 frames at 25 fps (20 s): the p99 is the 5th-largest latency, not the 3rd of 250,
    # which moved by milliseconds between otherwise identical runs.
    n25 = 150 if args.quick else 500
    nmax = 2000 if args.quick else 6000
    print(
        f"video link benchmark: {os.cpu_count()} CPUs, load {os.getloadavg()[0]:.2f}, "
        f"line pass: {'numpy reference (RLSTEER_NO_JIT)' if NO_JIT else 'compiled'}"
    )
    noise_rows = noise_cost(150 if args.quick else 400)
    print_noise(noise_rows)
    if args.noise_only:
        if args.json:
            print(json.dumps({"noise": noise_rows}))
        return 0
    link_rows = []
    for size in SIZES:
        link_rows.append(run_pair(size=size, fps=25, count=n25))
        link_rows.append(run_pair(size=size, fps=0, count=nmax, pregenerate=50))
    fifo_row = None
    if args.fifo > 0 and fifo_available(args.fifo):
        fifo_row = run_pair(size=(320, 240), fps=25, count=n25, fifo_priority=args.fifo)
        link_rows.append(fifo_row)
    print_link("two processes over zenoh (svideo, data_high, express)", link_rows)
    sweep_rows = []
    if not args.no_sweep:
        for priority, express, shm in (
            ("data", False, False),
            ("data", True, False),
            ("data_high", True, False),
            ("interactive_high", True, False),
            ("real_time", True, False),
            ("data_high", True, True),
        ):
            for fps, count, pre in ((25, n25 // 2, 0), (0, nmax // 2, 50)):
                sweep_rows.append(
                    run_pair(
                        size=(320, 240),
                        fps=fps,
                        count=count,
                        pregenerate=pre,
                        priority=priority,
                        express=express,
                        shared_memory=shm,
                    )  # fmt: skip
                )
        print_link("QoS sweep at 320x240", sweep_rows)
    sv = next(
        r
        for r in noise_rows
        if r["size"] == "320x240" and r["image"] == "bgr" and r["preset"] == "svideo"
    )
    r25 = link_rows[0]
    rmax = link_rows[1]
    print("\n== targets at 320x240, svideo ==")
    print(f"noise + encode p50 {sv['noise_encode_us_p50']:.0f} us (target <= 1000 us)")
    gray = next(
        r
        for r in noise_rows
        if r["size"] == "320x240" and r["image"] == "gray" and r["preset"] == "svideo"
    )
    print(
        f"noise alone, gray (learning loop): p50 {gray['noise_us_p50']:.0f} us wall, "
        f"{gray['noise_cpu_us_p50']:.0f} us CPU (learning-loop wish <= 120 us)"
    )
    print(
        f"latency p99 at 25 fps {r25['latency_us_p99']:.0f} us, default scheduling, load "
        f"{r25['load']:.2f} (target <= 3000 us)"
    )
    if fifo_row is not None:
        print(
            f"latency p99 at 25 fps {fifo_row['latency_us_p99']:.0f} us, SCHED_FIFO, load "
            f"{fifo_row['load']:.2f} (target <= 3000 us)"
        )
    print(
        f"highest rate: {rmax['received_fps']:.0f} frames/s received, {rmax['decoded_fps']:.0f} "
        f"decoded/s, {rmax['dropped']} dropped + {rmax['gaps']} gaps counted (target >= 1000/s)"
    )
    if args.json:
        print(json.dumps({"noise": noise_rows, "link": link_rows, "sweep": sweep_rows}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
