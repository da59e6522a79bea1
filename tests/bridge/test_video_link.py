"""The zenoh video channel: real processes on loopback, start orders, restarts, and accounting."""

from __future__ import annotations

import json
import os
import queue
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import zenoh

from bridge import keys
from bridge.frame import decode_frame, encode_frame
from bridge.recording import KIND_VIDEO, Player
from bridge.seqcode import SEQ_MODULUS, SeqCode
from bridge.video import (
    TelemetryPublisher,
    TelemetrySubscriber,
    VideoPublisher,
    VideoSubscriber,
)
from bridge.video_tool import SIM_PERIOD_S, road_pattern
from bridge.zenoh_config import ZenohConfig, free_tcp_port, open_session


# ------------------------------------------------------------------------------ processes
# Readiness is a line the tool prints (``READY ...``), read from its stdout by a thread; every
# wait is bounded, and `ToolProcess.stop` terminates and reaps the process.
class ToolProcess:
    def __init__(self, *args: str) -> None:
        env = dict(os.environ)
        env.setdefault("RUST_LOG", "error")
        self.argv = [sys.executable, "-m", "bridge.video_tool", *args]
        self.proc = subprocess.Popen(
            self.argv,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
            env=env,
        )
        self.lines: queue.Queue[str | None] = queue.Queue()
        self.stdout: list[str] = []
        self.stderr = ""
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            self.stdout.append(line.rstrip("\n"))
            self.lines.put(line.rstrip("\n"))
        self.lines.put(None)

    def wait_for_line(self, prefix: str, timeout_s: float = 20.0) -> str:
        """The first stdout line starting with ``prefix``; AssertionError on timeout or exit."""
        deadline = time.monotonic() + timeout_s
        while True:
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                raise AssertionError(f"no {prefix!r} line within {timeout_s} s from {self.argv}")
            try:
                line = self.lines.get(timeout=remaining)
            except queue.Empty:
                continue
            if line is None:
                self.proc.wait(timeout=5)
                err = self.proc.stderr.read() if self.proc.stderr else ""
                raise AssertionError(
                    f"{self.argv} exited ({self.proc.returncode}) before {prefix!r}: {err}"
                )
            if line.startswith(prefix):
                return line

    def wait(self, timeout_s: float = 60.0) -> int:
        """Wait for the process to exit by itself; returns its exit code."""
        rc = self.proc.wait(timeout=timeout_s)
        self._reader.join(timeout=5)
        if self.proc.stderr is not None:
            self.stderr = self.proc.stderr.read()
        return rc

    def summary(self) -> dict[str, Any]:
        """The ``--json`` summary: the last stdout line."""
        assert self.stdout, f"no output from {self.argv}; stderr: {self.stderr}"
        return json.loads(self.stdout[-1])

    def stop(self) -> None:
        """Terminate (SIGTERM, then SIGKILL) and reap; safe to call twice."""
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(timeout=10)
        self._reader.join(timeout=5)
        for stream in (self.proc.stdout, self.proc.stderr):
            if stream is not None and not stream.closed:
                if stream is self.proc.stderr and not self.stderr:
                    self.stderr = stream.read()
                stream.close()


@pytest.fixture()
def procs() -> Iterator[list[ToolProcess]]:
    started: list[ToolProcess] = []
    try:
        yield started
    finally:
        for p in started:
            p.stop()


def _start(procs: list[ToolProcess], *args: str) -> ToolProcess:
    p = ToolProcess(*args)
    procs.append(p)
    return p


def _check_recording(path: Path, *, min_frames: int) -> list[int]:
    """Verify every recorded frame independently of the subscriber; returns the seqs."""
    code = SeqCode()
    seqs = []
    with Player(path) as player:
        for rec in player:
            assert rec.kind == KIND_VIDEO
            frame = decode_frame(rec.payload, rec.header, recv_time_ns=rec.recv_time_ns)
            h = frame.header
            assert (h.width, h.height, h.channels) == (320, 240, 3)
            assert h.sim_time_s == pytest.approx(h.seq * SIM_PERIOD_S, abs=1e-9)
            assert h.noise.preset == "svideo" and h.quality == 85
            assert code.decode(frame.image) == h.seq % SEQ_MODULUS
            assert frame.recv_time_ns >= h.send_time_ns
            seqs.append(h.seq)
        assert not player.truncated and player.damaged == 0
    assert len(seqs) >= min_frames
    return seqs


def _accounting(stats: dict[str, int]) -> None:
    assert stats["received"] == (
        stats["decoded"] + stats["corrupt"] + stats["dropped"] + stats["pending"]
    )


@pytest.mark.integration
def test_two_processes_exchange_100_frames_with_headers_intact(
    procs: list[ToolProcess], tmp_path: Path
) -> None:
    port = free_tcp_port()
    record = tmp_path / "link.rlsrec"
    sub = _start(
        procs, "subscribe", "--zenoh-listen", f"tcp/127.0.0.1:{port}", "--frames", "100",
        "--check", "--expect-size", "320x240", "--expect-preset", "svideo",
        "--record", str(record), "--timeout", "60", "--json",
    )  # fmt: skip
    sub.wait_for_line("READY subscribe")
    pub = _start(
        procs, "publish", "--zenoh-connect", f"tcp/127.0.0.1:{port}", "--fps", "100",
        "--stamp-seq", "--wait-subscriber", "30",
    )  # fmt: skip
    pub.wait_for_line("READY publish")
    pub.wait_for_line("MATCHED")
    assert sub.wait(timeout_s=90) == 0, sub.stderr
    summary = sub.summary()
    assert summary["frames"] >= 100
    assert summary["check_failures"] == 0, summary["check_failure_examples"]
    assert summary["unreadable_codes"] == 0
    stats = summary["stats"]
    assert stats["corrupt"] == 0 and stats["restarts"] == 0
    _accounting(stats)
    # every sequence number from the first to the last is accounted for
    assert stats["last_seq"] - summary["first_seq"] + 1 >= summary["frames"]
    seqs = _check_recording(record, min_frames=100)
    assert seqs == sorted(seqs) and len(set(seqs)) == len(seqs)


@pytest.mark.integration
def test_subscriber_started_first_connects_when_the_publisher_appears(
    procs: list[ToolProcess],
) -> None:
    port = free_tcp_port()
    sub = _start(
        procs, "subscribe", "--zenoh-connect", f"tcp/127.0.0.1:{port}", "--frames", "20",
        "--check", "--timeout", "60", "--json",
    )  # fmt: skip
    sub.wait_for_line("READY subscribe")  # nothing listens on the port yet
    pub = _start(
        procs, "publish", "--zenoh-listen", f"tcp/127.0.0.1:{port}", "--fps", "50",
        "--stamp-seq", "--wait-subscriber", "30",
    )  # fmt: skip
    pub.wait_for_line("MATCHED")
    assert sub.wait(timeout_s=90) == 0, sub.stderr
    summary = sub.summary()
    assert summary["frames"] >= 20 and summary["check_failures"] == 0
    _accounting(summary["stats"])


@pytest.mark.integration
@pytest.mark.parametrize("subscriber_listens", [True, False], ids=["sub-listens", "sub-connects"])
def test_publisher_restart_is_picked_up(
    procs: list[ToolProcess], tmp_path: Path, subscriber_listens: bool
) -> None:
    port = free_tcp_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    sub_side, pub_side = (
        ("--zenoh-listen", "--zenoh-connect")
        if subscriber_listens
        else ("--zenoh-connect", "--zenoh-listen")
    )
    record = tmp_path / "restart.rlsrec"
    sub = _start(
        procs, "subscribe", sub_side, endpoint, "--frames", "45", "--min-restarts", "1",
        "--check", "--record", str(record), "--timeout", "90", "--json",
    )  # fmt: skip
    sub.wait_for_line("READY subscribe")
    first = _start(
        procs, "publish", pub_side, endpoint, "--fps", "100", "--count", "30",
        "--stamp-seq", "--wait-subscriber", "30", "--json",
    )  # fmt: skip
    first.wait_for_line("MATCHED")
    assert first.wait(timeout_s=60) == 0
    assert first.summary()["published"] == 30
    second = _start(
        procs, "publish", pub_side, endpoint, "--fps", "100",
        "--stamp-seq", "--wait-subscriber", "30",
    )  # fmt: skip
    second.wait_for_line("MATCHED")
    assert sub.wait(timeout_s=120) == 0, sub.stderr
    summary = sub.summary()
    stats = summary["stats"]
    assert stats["restarts"] >= 1 and summary["check_failures"] == 0
    _accounting(stats)
    seqs = _check_recording(record, min_frames=45)
    drops_back = [i for i in range(1, len(seqs)) if seqs[i] <= seqs[i - 1]]
    assert len(drops_back) == 1  # one restart: the sequence went back once
    assert max(seqs[: drops_back[0]]) <= 29  # frames of the first run ...
    assert len(seqs) - drops_back[0] >= 1  # ... and of the second


# ------------------------------------------------------------------------------ in-process
@pytest.fixture()
def sessions() -> Iterator[tuple[zenoh.Session, zenoh.Session]]:
    port = free_tcp_port()
    a = open_session(ZenohConfig.listener(port))
    b = open_session(ZenohConfig.connector(port))
    try:
        yield a, b
    finally:
        b.close()
        a.close()


def _frame(seq: int) -> tuple[bytes, bytes]:
    return encode_frame(road_pattern(96, 72, seq * 0.1), seq=seq, sim_time_s=seq * 0.04)


def _wait_received(sub: VideoSubscriber, n: int, timeout_s: float = 10.0) -> None:
    """Wait (bounded) until ``n`` samples have arrived, so the accounting below is exact."""
    deadline = time.monotonic() + timeout_s
    while sub.stats.received < n:
        assert time.monotonic() < deadline, f"only {sub.stats.received} of {n} arrived"
        time.sleep(0.002)


def test_latest_only_with_drops_gaps_and_garbage_counted(
    sessions: tuple[zenoh.Session, zenoh.Session],
) -> None:
    a, b = sessions
    sub = VideoSubscriber(b, "car7")
    pub = VideoPublisher(a, "car7")
    raw = a.declare_publisher(keys.camera("car7"))
    assert pub.wait_for_subscriber(10.0)
    # sent before anyone reads: only the newest survives, the rest are counted drops
    for seq in (0, 1, 2):
        pub.publish(*_frame(seq))
    _wait_received(sub, 3)
    assert _read_seq(sub) == 2
    # seqs 3, 4, 5 never sent: a gap of 3
    pub.publish(*_frame(6))
    _wait_received(sub, 4)
    assert _read_seq(sub) == 6
    # a good header with a bad payload: counted corrupt when taken, never handed out
    jpeg, header = _frame(7)
    raw.put(b"\xff\xd8 not a jpeg \xff\xd9", attachment=header)
    _wait_received(sub, 5)
    assert sub.read(0.2) is None
    # a bad header and no header at all: counted on arrival
    raw.put(jpeg, attachment=b"junk")
    raw.put(jpeg)
    _wait_received(sub, 7)
    pub.publish(*_frame(8))
    _wait_received(sub, 8)
    assert _read_seq(sub) == 8
    stats = sub.stats
    assert (stats.received, stats.decoded, stats.corrupt, stats.dropped, stats.pending) == (
        8, 3, 3, 2, 0
    )  # fmt: skip
    assert stats.gaps == 3 and stats.restarts == 0 and stats.last_seq == 8
    # a restarted publisher: the sequence starts again
    pub.publish(*_frame(0))
    assert _read_seq(sub) == 0
    assert sub.stats.restarts == 1 and sub.stats.gaps == 3
    assert sub.read(0.05) is None  # nothing new: a bounded wait, then None
    raw.undeclare()
    pub.close()
    pub.close()
    sub.close()
    sub.close()
    assert sub.read(0.01) is None


def _read_seq(sub: VideoSubscriber) -> int | None:
    frame = sub.read(5.0)
    return None if frame is None else frame.header.seq


def test_other_vehicles_are_not_seen(sessions: tuple[zenoh.Session, zenoh.Session]) -> None:
    a, b = sessions
    with (
        VideoSubscriber(b, "ego") as sub,
        VideoPublisher(a, "other") as other,
        VideoPublisher(a, "ego") as ego,
    ):
        assert ego.wait_for_subscriber(10.0)
        assert not other.matching
        other.publish(*_frame(1))
        ego.publish(*_frame(2))
        frame = sub.read(5.0)
        assert frame is not None and frame.header.seq == 2
        assert sub.stats.received == 1


def test_telemetry_in_order_with_corrupt_records_counted(
    sessions: tuple[zenoh.Session, zenoh.Session],
) -> None:
    a, b = sessions
    with TelemetrySubscriber(b) as sub, TelemetryPublisher(a) as pub:
        raw = a.declare_publisher(keys.telemetry())
        ready = threading.Event()
        for _ in range(100):  # the route exists once a record gets through; bounded
            pub.publish({"probe": True})
            if sub.read(0.1) is not None:
                ready.set()
                break
        assert ready.is_set()
        while sub.read(0.05) is not None:
            pass
        for i in range(20):
            pub.publish({"seq": i, "lateral_offset_m": 0.01 * i, "pose": [1.0, 2.0, 0.5]})
        raw.put(b"{not json")
        raw.put(b"[1, 2]")
        pub.publish({"seq": 20})
        got = [sub.read(5.0) for _ in range(21)]
        assert [g["seq"] for g in got if g is not None] == list(range(21))
        assert sub.corrupt == 2
        assert sub.latest == {"seq": 20}
        with pytest.raises(ValueError, match="finite"):
            pub.publish({"x": float("nan")})
        with pytest.raises(TypeError):
            pub.publish([1, 2])  # type: ignore[arg-type]
        raw.undeclare()


def test_publish_image_helper(sessions: tuple[zenoh.Session, zenoh.Session]) -> None:
    a, b = sessions
    with VideoSubscriber(b) as sub, VideoPublisher(a) as pub:
        assert pub.wait_for_subscriber(10.0)
        img = road_pattern(160, 120, 0.0)
        header = pub.publish_image(img, seq=5, sim_time_s=0.2)
        frame = sub.read(5.0)
        assert frame is not None and frame.header.seq == 5 and len(header) == 76
        assert np.abs(frame.image.astype(int) - img).mean() < 4
        assert pub.published == 1


# ------------------------------------------------------------------------------ the CLI
def test_tool_reports_a_missing_device_in_one_line(capsys: pytest.CaptureFixture[str]) -> None:
    from bridge.video_tool import main

    assert main(["subscribe", "--source", "v4l2:///dev/video99", "--frames", "1"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == ["error: /dev/video99: no such capture device"]


def test_tool_bad_endpoint_is_a_clear_error(capsys: pytest.CaptureFixture[str]) -> None:
    from bridge.video_tool import main

    assert main(["publish", "--zenoh-listen", "tcp/0.0.0.0:7447", "--count", "1"]) == 2
    assert "wildcard" in capsys.readouterr().err


def test_tool_reads_a_file_source_and_prints_json(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    import cv2

    from bridge.video_tool import main

    for i in range(3):
        cv2.imwrite(str(tmp_path / f"{i}.png"), SeqCode().stamp(road_pattern(320, 240, i), 40 + i))
    assert main(["subscribe", "--source", f"file://{tmp_path}", "--frames", "3", "--json"]) == 0
    summary = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert summary["frames"] == 3 and (summary["first_seq"], summary["last_seq"]) == (40, 42)
    assert summary["latency_us_p50"] is None  # analog frames carry no send time


def test_tool_help() -> None:
    from bridge.video_tool import main

    with pytest.raises(SystemExit) as exc:
        main(["--help"])
    assert exc.value.code == 0


def test_delete_samples_do_not_break_the_subscriber(
    sessions: tuple[zenoh.Session, zenoh.Session],
) -> None:
    a, b = sessions
    with VideoSubscriber(b) as sub, VideoPublisher(a) as pub:
        assert pub.wait_for_subscriber(10.0)
        a.delete(keys.camera())
        _wait_received(sub, 1)
        pub.publish(*_frame(1))
        assert _read_seq(sub) == 1
        assert sub.stats.corrupt == 1 and sub.stats.received == 2


def test_publishing_after_the_session_closed_is_a_clear_error() -> None:
    from bridge.errors import ZenohSessionError

    session = open_session(ZenohConfig.listener(free_tcp_port()))
    pub, tel = VideoPublisher(session), TelemetryPublisher(session)
    session.close()
    with pytest.raises(ZenohSessionError):
        pub.publish(*_frame(0))
    with pytest.raises(ZenohSessionError):
        tel.publish({"seq": 0})
    pub.close()
    tel.close()
    with pytest.raises(ZenohSessionError, match="closed"):
        pub.publish(*_frame(1))
