"""The real converter-box process: two client processes, python-can's own logger, log files,
clean shutdown. Every wait is on a line or a message with a bounded timeout."""

from __future__ import annotations

import json
import os
import queue
import signal
import socket
import subprocess
import sys
import threading
import time
import uuid
from collections.abc import Callable, Iterator
from pathlib import Path

import can
import cantools
import pytest

from bridge.can_bus import CanBusConfig, free_port, hub_url
from bridge.can_codec import (
    DBC_PATH,
    STEERING_CMD_ID,
    VEHICLE_STATE_ID,
    SteeringCommand,
    default_codec,
)
from bridge.converter_box import HUB_CHANNEL, READY_PREFIX, Bridge, _TrafficLogger, main
from bridge.errors import CanBusError
from bridge.steering_link import SteeringReceiver, SteeringSender
from simulator_pc.eps import Eps

pytestmark = pytest.mark.integration

REPO = Path(__file__).resolve().parents[2]
PEER = Path(__file__).with_name("can_link_peer.py")
FRAMES = 1200
TIMEOUT_S = 60.0


class Proc:
    """A child process whose stdout lines are read by a thread into a queue."""

    def __init__(self, args: list[str]) -> None:
        env = {**os.environ, "PYTHONUNBUFFERED": "1", "PYTHONPATH": str(REPO)}
        self.args = args
        self.popen = subprocess.Popen(
            args, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env, cwd=REPO
        )
        self.lines: queue.Queue[str | None] = queue.Queue()
        self.seen: list[str] = []
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        assert self.popen.stdout is not None
        for line in self.popen.stdout:
            self.lines.put(line.rstrip("\n"))
        self.lines.put(None)

    def wait_line(self, predicate: Callable[[str], bool], timeout_s: float = TIMEOUT_S) -> str:
        deadline = time.monotonic() + timeout_s
        while True:
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                raise AssertionError(
                    f"no matching line from {self.args[:4]} in {timeout_s} s: {self.seen[-5:]}"
                )
            try:
                line = self.lines.get(timeout=remaining)
            except queue.Empty:
                continue
            if line is None:
                err = self.popen.stderr.read() if self.popen.stderr else ""
                raise AssertionError(
                    f"{self.args[:4]} ended ({self.popen.poll()}): {self.seen[-5:]} {err}"
                )
            self.seen.append(line)
            if predicate(line):
                return line

    def finish(self, timeout_s: float = TIMEOUT_S) -> tuple[int, list[str], str]:
        """Wait for the exit; return code, all remaining stdout lines, stderr."""
        code = self.popen.wait(timeout=timeout_s)
        self._reader.join(timeout_s)
        while True:
            line = self.lines.get_nowait() if not self.lines.empty() else None
            if line is None:
                break
            self.seen.append(line)
        err = self.popen.stderr.read() if self.popen.stderr else ""
        return code, self.seen, err

    def stop(self) -> None:
        if self.popen.poll() is None:
            self.popen.terminate()
            try:
                self.popen.wait(timeout=10)
            except subprocess.TimeoutExpired:
                self.popen.kill()
                self.popen.wait()
        for stream in (self.popen.stdout, self.popen.stderr):
            if stream is not None:
                stream.close()


@pytest.fixture
def procs() -> Iterator[list[Proc]]:
    started: list[Proc] = []
    try:
        yield started
    finally:
        for proc in reversed(started):
            proc.stop()


def start_box(procs: list[Proc], *extra: str) -> tuple[Proc, str]:
    box = Proc([sys.executable, "-m", "bridge.converter_box", "--json", *extra])
    procs.append(box)
    line = box.wait_line(lambda s: s.startswith(READY_PREFIX))
    return box, line.split()[-1]


def stop_box(box: Proc) -> dict[str, object]:
    box.popen.send_signal(signal.SIGTERM)
    code, lines, err = box.finish()
    assert code == 0, err
    summary: dict[str, object] = json.loads(lines[-1])
    return summary


def peer(procs: list[Proc], role: str, url: str) -> Proc:
    proc = Proc([sys.executable, str(PEER), role, url, str(FRAMES), "--deadline-s", str(TIMEOUT_S)])
    procs.append(proc)
    proc.wait_line(lambda s: s == "ready")
    return proc


# --------------------------------------------------------------------------- two client processes


def test_two_clients_exchange_frames_without_loss_and_the_log_decodes(
    procs: list[Proc], tmp_path: Path
) -> None:
    log = tmp_path / "traffic.log"
    box, url = start_box(procs, "--port", "0", "--log", str(log))
    assert url.startswith("ws://127.0.0.1:")
    simulator = peer(procs, "simulator", url)
    system = peer(procs, "system", url)

    results = {}
    for proc in (system, simulator):
        code, lines, err = proc.finish()
        assert code == 0, err
        results[json.loads(lines[-1])["role"]] = json.loads(lines[-1])
    expected = list(range(FRAMES))
    assert results["simulator"]["frame_seqs"] == expected  # every command, in order
    assert results["system"]["frame_seqs"] == expected  # every answer, in order
    eps = results["simulator"]["eps"]
    assert eps["accepted"] == FRAMES and eps["rejected_total"] == 0 and eps["lost"] == 0
    assert results["system"]["rejected"] == 0 and results["system"]["lost"] == 0

    summary = stop_box(box)
    by_message = summary["frames_by_message"]
    assert isinstance(by_message, dict)
    assert by_message["STEERING_CMD"] == FRAMES and by_message["VEHICLE_STATE"] == FRAMES
    assert summary["frames_failing_checks"] == {}
    assert summary["stop_reason"] == "SIGTERM"

    # The candump log decodes with cantools: every frame, in order.
    db = cantools.database.load_file(str(DBC_PATH))
    assert isinstance(db, cantools.database.can.Database)
    steer_seqs, state_seqs, total = [], [], 0
    with open(log, encoding="ascii") as fh:
        for entry in cantools.logreader.Parser(fh):
            total += 1
            signals = db.decode_message(entry.frame_id, entry.data, decode_choices=False)
            assert isinstance(signals, dict)
            if entry.frame_id == STEERING_CMD_ID:
                steer_seqs.append(signals["STEER_FRAME_SEQ"])
            elif entry.frame_id == VEHICLE_STATE_ID:
                state_seqs.append(signals["VS_FRAME_SEQ"])
    assert total == summary["frames"]
    assert steer_seqs == expected and state_seqs == expected
    # python-can reads it back too, and our codec accepts every frame in it.
    replayed = list(can.LogReader(log))
    assert len(replayed) == total
    decoded = [default_codec().decode(m) for m in replayed]  # raises on any rejected frame
    assert [d.frame_seq for d in decoded if isinstance(d, SteeringCommand)] == expected


def test_can_player_replays_the_log_file(procs: list[Proc], tmp_path: Path) -> None:
    log = tmp_path / "short.log"
    box, url = start_box(procs, "--port", "0", "--log", str(log))
    with (
        SteeringSender.open(CanBusConfig("remote", url)) as tx,
        SteeringReceiver.open(CanBusConfig("remote", url), Eps(0.5, 10.0, watchdog_s=60.0)) as rx,
    ):
        for seq in range(30):
            tx.send(seq % 11, seq)
        accepted = 0
        deadline = time.monotonic() + TIMEOUT_S
        while accepted < 30 and time.monotonic() < deadline:
            accepted += rx.poll(0.2)
        assert accepted == 30
    assert stop_box(box)["frames"] == 30
    player = Proc(
        [
            sys.executable,
            "-m",
            "can.player",
            "-i",
            "virtual",
            "-c",
            f"replay-{uuid.uuid4().hex}",
            "--ignore-timestamps",
            "-v",
            str(log),
        ]
    )
    procs.append(player)
    code, lines, err = player.finish()
    assert code == 0, err
    replayed = [
        line for line in lines if "ID:" in line and line.split("ID:")[1].split()[0] == "100"
    ]
    assert len(replayed) == 30


@pytest.mark.parametrize("suffix", [".asc", ".blf"])
def test_other_log_formats_read_back_with_python_can(
    procs: list[Proc], tmp_path: Path, suffix: str
) -> None:
    log = tmp_path / f"traffic{suffix}"
    box, url = start_box(procs, "--port", "0", "--log", str(log))
    with (
        SteeringSender.open(CanBusConfig("remote", url)) as tx,
        can.Bus(interface="remote", channel=url) as watcher,
    ):
        for seq in range(10):
            tx.send(5, seq)
        got = 0
        deadline = time.monotonic() + TIMEOUT_S
        while got < 10 and time.monotonic() < deadline:
            got += watcher.recv(0.2) is not None
        assert got == 10
    assert stop_box(box)["frames"] == 10
    frames = [m for m in can.LogReader(log) if not m.is_error_frame]
    decoded = [default_codec().decode(m) for m in frames]
    assert [d.frame_seq for d in decoded if isinstance(d, SteeringCommand)] == list(range(10))


# ------------------------------------------------------------------------ a client we did not write


def test_python_can_logger_reads_our_frames(procs: list[Proc]) -> None:
    box, url = start_box(procs, "--port", "0")
    logger = Proc([sys.executable, "-m", "can.logger", "-i", "remote", "-c", url])
    procs.append(logger)
    logger.wait_line(lambda s: s.startswith("Connected to RemoteBus"))
    count = 50
    with SteeringSender.open(CanBusConfig("remote", url)) as tx:
        for seq in range(count):
            tx.send(seq % 11, 1000 + seq)
    decoded = []
    for _ in range(count):
        line = logger.wait_line(lambda s: "ID:" in s)
        # can.Printer line: "Timestamp: ...  ID: 100  S Rx ...  DL:  8  hh hh hh hh hh hh hh hh ..."
        fields = line.split("DL:")[1].split()
        data = bytes.fromhex("".join(fields[1:9]))
        arbitration_id = int(line.split("ID:")[1].split()[0], 16)
        msg = can.Message(arbitration_id=arbitration_id, data=data, is_extended_id=False)
        decoded.append(default_codec().decode(msg))
    assert [d.frame_seq for d in decoded if isinstance(d, SteeringCommand)] == list(
        range(1000, 1000 + count)
    )
    logger.popen.send_signal(signal.SIGINT)
    code, _, err = logger.finish()
    assert code == 0, err
    stop_box(box)


# --------------------------------------------------------------------------- shutdown, errors


def test_sigterm_with_a_connected_client_exits_cleanly(procs: list[Proc]) -> None:
    box, url = start_box(procs, "--port", "0")
    rx = SteeringReceiver.open(CanBusConfig("remote", url), Eps(0.5, 10.0))
    try:
        assert rx.poll(0.05) == 0
        summary = stop_box(box)
        assert summary["connections"] == 1 and summary["stop_reason"] == "SIGTERM"
        with pytest.raises(CanBusError, match="CAN bus lost"):
            deadline = time.monotonic() + TIMEOUT_S
            while time.monotonic() < deadline:
                rx.poll(0.2)
    finally:
        rx.close()


def test_sigint_also_stops_cleanly_and_the_port_flag_is_honoured(procs: list[Proc]) -> None:
    port = free_port()
    box, url = start_box(procs, "--port", str(port))
    assert url == hub_url(port)
    box.popen.send_signal(signal.SIGINT)
    code, lines, err = box.finish()
    assert code == 0, err
    assert json.loads(lines[-1])["stop_reason"] == "SIGINT"


def test_garbage_connections_do_not_take_the_hub_down(procs: list[Proc]) -> None:
    box, url = start_box(procs, "--port", "0")
    port = int(url.rsplit(":", 1)[1].strip("/"))
    with socket.create_connection(("127.0.0.1", port), timeout=5) as junk:
        junk.sendall(b"\x00\xff garbage that is not HTTP\r\n\r\n")
        junk.recv(1024)  # the server answers (400) or closes; either way it is still up
    with (
        SteeringSender.open(CanBusConfig("remote", url)) as tx,
        can.Bus(interface="remote", channel=url) as watcher,
    ):
        tx.send(5, 1)
        assert watcher.recv(TIMEOUT_S) is not None
    assert stop_box(box)["frames"] == 1


def test_socketcan_bridge_fails_clearly_without_the_device(
    capsys: pytest.CaptureFixture[str],
) -> None:
    assert main(["--port", "0", "--socketcan", "rlsteernodev0"]) == 2
    err = capsys.readouterr().err
    assert "converter-box: error:" in err and "socketcan rlsteernodev0" in err
    assert "Traceback" not in err


def test_port_in_use_is_a_clear_error(capsys: pytest.CaptureFixture[str]) -> None:
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen(1)
        port = taken.getsockname()[1]
        assert main(["--port", str(port)]) == 2
    assert "in use" in capsys.readouterr().err


@pytest.mark.parametrize(
    "argv", [["--log", "traffic.txt"], ["--log", "traffic"], ["--port", "70000"]]
)
def test_bad_options_are_clear_errors(capsys: pytest.CaptureFixture[str], argv: list[str]) -> None:
    assert main(argv) == 2
    assert capsys.readouterr().err.startswith("converter-box: error:")


def test_duration_flag_stops_by_itself(procs: list[Proc]) -> None:
    box = Proc(
        [
            sys.executable,
            "-m",
            "bridge.converter_box",
            "--port",
            "0",
            "--duration-s",
            "0.3",
            "--json",
        ]
    )
    procs.append(box)
    code, lines, err = box.finish()
    assert code == 0, err
    assert lines[0].startswith(READY_PREFIX)
    assert json.loads(lines[-1])["stop_reason"] == "duration"


# --------------------------------------------------------------------------- the bridge, in-process


def test_bridge_copies_both_ways_and_reports_a_lost_device() -> None:
    hub_channel = f"hub-{uuid.uuid4().hex}"
    device_channel = f"dev-{uuid.uuid4().hex}"
    external = can.Bus(interface="virtual", channel=device_channel)
    device_side = can.Bus(interface="virtual", channel=device_channel)
    hub_side = can.Bus(interface="virtual", channel=hub_channel)
    failures: list[str] = []
    lost = threading.Event()

    def on_failure(error: str) -> None:
        failures.append(error)
        lost.set()

    bridge = Bridge(external, hub_channel=hub_channel, on_failure=on_failure)
    bridge.start()
    try:
        hub_side.send(default_codec().encode(SteeringCommand.from_index(1, 5)))
        out = device_side.recv(TIMEOUT_S)
        assert out is not None and default_codec().decode(out) == SteeringCommand.from_index(1, 5)
        device_side.send(default_codec().encode(SteeringCommand.from_index(9, 6)))
        back = hub_side.recv(TIMEOUT_S)
        assert back is not None and default_codec().decode(back) == SteeringCommand.from_index(9, 6)
        assert hub_side.recv(0.2) is None  # nothing echoed back: no loop
        assert (bridge.to_external, bridge.from_external) == (1, 1)
        external.shutdown()  # the device disappears
        assert lost.wait(TIMEOUT_S)
        assert failures and "bridge" in failures[0]
    finally:
        bridge.stop()
        device_side.shutdown()
        hub_side.shutdown()


VICTIM = """
import sys, can
bus = can.Bus(interface="remote", channel=sys.argv[1])
print("victim ready", flush=True)
sys.stdin.read()  # never reads the bus: the frames the hub forwards pile up unread
"""


N_TRAFFIC = 2000


def test_a_client_killed_mid_traffic_leaves_no_bus_behind_in_the_hub(procs: list[Proc]) -> None:
    box, url = start_box(procs, "--port", "0")
    victim = Proc([sys.executable, "-c", VICTIM, url])
    procs.append(victim)
    victim.wait_line(lambda s: s == "victim ready")
    with (
        SteeringSender.open(CanBusConfig("remote", url)) as tx,
        can.Bus(interface="remote", channel=url) as watcher,
    ):
        for seq in range(N_TRAFFIC):  # traffic towards the victim while it dies
            tx.send(5, seq)
            if seq == 100:
                victim.popen.kill()
                victim.popen.wait()
        tx.send(4, N_TRAFFIC)  # the hub still forwards after the death
        got = [watcher.recv(TIMEOUT_S) for _ in range(N_TRAFFIC + 1)]
        assert all(m is not None for m in got)
    box.popen.send_signal(signal.SIGTERM)
    code, lines, err = box.finish()
    assert code == 0, err
    summary = json.loads(lines[-1])
    assert summary["frames"] == N_TRAFFIC + 1 and summary["connections"] == 3
    # every client's hub-side bus was shut down; python-can warns about any that was not
    assert summary["hub_buses_after_stop"] == 0, summary
    assert "not properly shut down" not in err, err


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--host", "0.0.0.0"], "wildcard addresses are never allowed"),
        (["--host", "0.0.0.0", "--allow-remote"], "wildcard addresses are never allowed"),
        (["--host", "::", "--allow-remote"], "wildcard addresses are never allowed"),
        (["--host", "10.1.2.3"], "not a loopback address"),
        (["--host", "converter-box"], "host names need allow_remote"),
        (["--host", "bad_name", "--allow-remote"], "neither an IP address nor a host name"),
    ],
)
def test_the_hub_never_listens_on_a_wildcard_and_remote_hosts_need_the_opt_in(
    capsys: pytest.CaptureFixture[str], argv: list[str], message: str
) -> None:
    assert main([*argv, "--port", "0", "--duration-s", "0.1"]) == 2
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err


def test_the_traffic_logger_takes_every_queued_frame_when_it_stops() -> None:
    """It reads its queue in batches: whatever is still queued at stop is counted and written."""
    logged: list[can.Message] = []

    class Keep(can.Listener):
        def on_message_received(self, msg: can.Message) -> None:
            logged.append(msg)

    box_logger = _TrafficLogger(Keep(), default_codec())
    box_logger.start()
    sender = can.Bus(interface="virtual", channel=HUB_CHANNEL, receive_own_messages=False)
    try:
        for i in range(300):
            sender.send(
                can.Message(arbitration_id=0x100, data=bytes([i % 256] * 8), is_extended_id=False)
            )
    finally:
        sender.shutdown()
    box_logger.stop()
    box_logger.stop()  # once
    assert box_logger.frames == 300 and [m.data[0] for m in logged] == [i % 256 for i in range(300)]
