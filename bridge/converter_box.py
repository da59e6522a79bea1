"""``converter-box``: the CAN hub between the two PCs (the paper's converter box).

It hosts a python-can-remote server in-process (``can_remote.RemoteServer``, the same server
``python -m can_remote --interface=virtual --channel=0 -H 127.0.0.1 -p PORT`` runs) on
127.0.0.1. Every client connection gets its own python-can ``virtual`` bus on one channel
(:data:`HUB_CHANNEL`), so every frame one client sends reaches all the others, reliably and in
order. Clients open ``can.Bus(interface="remote", channel="ws://127.0.0.1:PORT/")``
(``bridge.can_bus``); python-can's own tools work too (``python -m can.logger -i remote -c
ws://127.0.0.1:PORT/``).

Inside the box, two more virtual buses sit on the hub channel:

* the traffic logger, which writes every frame through python-can's writer for the file's
  suffix (``--log run.log`` candump, ``.asc``, ``.blf``, ``.csv``, ``.trc``; readable by
  ``python -m can.player`` and ``can.LogReader``, the candump ``.log`` by cantools' log
  reader too) and counts frames per message and frames that fail our codec's checks;
* with ``--socketcan can0``, a bridge that copies every frame between the hub and a real
  SocketCAN channel in both directions (frames a bus sends are not echoed back to it, so the
  bridge cannot loop). Where the kernel has no AF_CAN the box refuses to start with a clear
  error.

Readiness: once the server listens and the logger is attached, one line
``converter-box ready ws://127.0.0.1:PORT/`` on stdout (``--port 0`` picks a free port and this
line names it). SIGINT or SIGTERM: stop accepting, send a WebSocket close to every client,
flush and close the log, print a summary (``--json``: one JSON object as the last line) and
exit 0. Exit 2 for a start-up error (port in use, bad log suffix, missing SocketCAN), 1 when a
bridged channel is lost while running.
"""

from __future__ import annotations

import argparse
import contextlib
import errno
import json
import logging
import signal
import socket
import sys
import threading
import time
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from types import FrameType
from typing import Any, ClassVar, Final

import can
from can_remote import RemoteServer

from bridge.addresses import check_host
from bridge.can_bus import DEFAULT_HUB_PORT, CanBusConfig, hub_url, open_bus
from bridge.can_codec import CanCodec, Rejection, default_codec
from bridge.errors import BridgeError, CanBusError, LinkConfigError
from common.config import Config, setting
from common.realtime import policy_name, priority_arg, request_fifo

logger = logging.getLogger(__name__)

HUB_CHANNEL: Final = "vcan0"
"""Name of the hub's virtual channel; log files show it as the frames' channel."""
READY_PREFIX: Final = "converter-box ready"
READABLE_LOG_SUFFIXES: Final = (".log", ".asc", ".blf", ".csv", ".trc", ".db")
_POLL_S: Final = 0.1
_LOG_BATCH_S: Final = 0.02
"""The traffic logger takes the frames queued for it this often [s]."""
_CLOSE_WAIT_S: Final = 3.0


@dataclass(frozen=True)
class ConverterBoxConfig(Config):
    """``host``/``port``: where the hub listens (port 0 = any free port);
    ``log_path``: CAN log file (format by suffix) or None; ``socketcan``: a SocketCAN channel
    to bridge to, or None; ``allow_remote``: let ``host`` be a non-loopback address or a host
    name (a compose network, two hosts); a wildcard address is refused always
    (`bridge.addresses`)."""

    section: ClassVar[str] = "converter_box"
    error: ClassVar[type[Exception]] = LinkConfigError

    host: str = "127.0.0.1"
    port: int = setting(DEFAULT_HUB_PORT, ge=0, le=65535)
    log_path: Path | None = None
    socketcan: str | None = None
    allow_remote: bool = False

    def check(self) -> None:
        host = check_host(self.host, allow_remote=self.allow_remote, what="converter-box --host")
        object.__setattr__(self, "host", host)
        if self.log_path is not None:
            suffixes = [s.lower() for s in self.log_path.suffixes]
            if suffixes and suffixes[-1] == ".gz":
                suffixes = suffixes[:-1]
            if not suffixes or suffixes[-1] not in READABLE_LOG_SUFFIXES:
                raise LinkConfigError(
                    f"log: {self.log_path.name!r} has no CAN log suffix; use one of "
                    f"{', '.join(READABLE_LOG_SUFFIXES)}"
                )
        if self.socketcan is not None:
            CanBusConfig("socketcan", self.socketcan)  # validates the device name

    @property
    def url(self) -> str:
        return hub_url(self.port, self.host)


# --------------------------------------------------------------------------- the server


class _Clients(list[Any]):
    """python-can-remote's list of client protocols, also indexed by their socket so that
    the hub can clean up after a connection however it ended."""

    def __init__(self) -> None:
        super().__init__()
        self._lock = threading.Lock()
        self._by_socket: dict[Any, Any] = {}

    def append(self, protocol: Any) -> None:
        with self._lock:
            super().append(protocol)
            self._by_socket[getattr(protocol._ws, "socket", None)] = protocol

    def remove(self, protocol: Any) -> None:
        with self._lock, contextlib.suppress(ValueError):
            super().remove(protocol)

    def take(self, sock: Any) -> Any:
        """Forget and return the protocol served on ``sock`` (None if there is none)."""
        with self._lock:
            protocol = self._by_socket.pop(sock, None)
            if protocol is not None:
                with contextlib.suppress(ValueError):
                    super().remove(protocol)
            return protocol

    def buses_open(self) -> int:
        with self._lock:
            return sum(
                1
                for p in self._by_socket.values()
                if not getattr(getattr(p, "bus", None), "_is_shutdown", True)
            )


class _HubServer(RemoteServer):
    """RemoteServer that tracks its connections so that shutdown can close every one.

    python-can-remote's server joins its handler threads without a timeout on close and
    never closes its clients; here handlers are daemon threads we join with a bound.
    """

    block_on_close = False
    daemon_threads = True

    def __init__(self, host: str, port: int, **config: Any) -> None:
        self._conn_lock = threading.Lock()
        self._conns: dict[socket.socket, threading.Thread] = {}
        self.connections_total = 0
        self.client_errors = 0
        self.clients_peak = 0
        self.clients_released = 0
        super().__init__(host, port, **config)
        self.clients: _Clients = _Clients()

    def process_request(self, request: socket.socket, client_address: Any) -> None:
        thread = threading.Thread(
            target=self._serve_connection, args=(request, client_address), daemon=True
        )
        with self._conn_lock:
            self._conns[request] = thread
            self.connections_total += 1
            self.clients_peak = max(self.clients_peak, len(self._conns))
        thread.start()

    def _serve_connection(self, request: socket.socket, client_address: Any) -> None:
        try:
            self.finish_request(request, client_address)
        except Exception as exc:  # a client that speaks no protocol of ours
            self.client_errors += 1
            logger.warning("hub: connection from %s failed: %s", client_address, exc)
        finally:
            with self._conn_lock:
                self._conns.pop(request, None)
            self._release_protocols(request, client_address)
            self.shutdown_request(request)

    def _release_protocols(self, request: socket.socket, client_address: Any) -> None:
        """Shut down the hub-side bus of a connection that ended, however it ended.

        python-can-remote shuts a client's virtual bus down from the client's sender thread
        when the connection closes cleanly. A client that dies (SIGKILL, cable pulled) often
        kills that thread with a broken pipe first: its virtual bus then stays on the hub
        channel, queueing every frame, unbounded, for as long as the hub runs (and the client
        may stay in ``clients``). Here the connection's protocol is always stopped, its sender
        thread joined (bounded), its bus shut down (idempotent) and the protocol forgotten.
        """
        protocol = self.clients.take(request)
        if protocol is None:
            return
        protocol.running = False
        sender = getattr(protocol, "_send_thread", None)
        if isinstance(sender, threading.Thread) and sender.is_alive():
            sender.join(1.0)
        bus = getattr(protocol, "bus", None)
        leaked = bus is not None and not getattr(bus, "_is_shutdown", True)
        if bus is not None:
            with contextlib.suppress(Exception):
                bus.shutdown()
        if leaked:
            self.clients_released += 1
            print(
                f"converter-box released a client that ended without closing: {client_address}",
                flush=True,
            )

    def client_buses_open(self) -> int:
        """Hub-side buses of connected clients that are still open."""
        return self.clients.buses_open()

    def close_connections(self, timeout_s: float) -> None:
        """Send a WebSocket close to each client, cut every socket, join handlers (bounded)."""
        for protocol in list(self.clients):
            with contextlib.suppress(Exception):
                protocol._ws.close(1001, "converter box shutting down")
        with self._conn_lock:
            conns = list(self._conns.items())
        for sock, _thread in conns:
            with contextlib.suppress(OSError):
                sock.shutdown(socket.SHUT_RDWR)
        deadline = time.monotonic() + timeout_s
        for _sock, thread in conns:
            thread.join(max(0.0, deadline - time.monotonic()))


# --------------------------------------------------------------------------- logger, bridge


class _TrafficLogger:
    """A virtual bus on the hub channel that writes and counts every frame."""

    def __init__(self, writer: can.Listener | None, codec: CanCodec) -> None:
        self._writer = writer
        self._codec = codec
        self._bus = can.Bus(interface="virtual", channel=HUB_CHANNEL, receive_own_messages=False)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="can-traffic-logger", daemon=True)
        self.frames = 0
        self.by_message: Counter[str] = Counter()
        self.bad: Counter[str] = Counter()
        self.write_error: str | None = None
        self._stopped = False

    def start(self) -> None:
        self._thread.start()

    def _handle(self, msg: can.Message) -> None:
        self.frames += 1
        self.by_message[self._codec.name_of(msg.arbitration_id)] += 1
        result = self._codec.check(msg)
        if isinstance(result, Rejection):
            self.bad[result.reason.value] += 1
        if self._writer is not None and self.write_error is None:
            try:
                self._writer.on_message_received(msg)
            except Exception as exc:  # disk full, ...: keep the hub running, report it
                self.write_error = f"{type(exc).__name__}: {exc}"
                logger.error("log file write failed, logging stopped: %s", self.write_error)

    def _run(self) -> None:
        # In batches, not per frame: a logger woken by every frame would take the GIL from
        # the relay threads at the very moment they forward that frame, on the latency path.
        # Frames wait in the bus's queue in order, stamped when they were sent.
        while not self._stop.wait(_LOG_BATCH_S):
            while (msg := self._bus.recv(0.0)) is not None:
                self._handle(msg)

    def stop(self) -> None:
        """Stop after taking every frame still queued; flush and close the log file. Once."""
        if self._stopped:
            return
        self._stopped = True
        self._stop.set()
        self._thread.join()
        while (msg := self._bus.recv(0.0)) is not None:
            self._handle(msg)
        self._bus.shutdown()
        if self._writer is not None:
            try:
                self._writer.stop()
            except Exception as exc:
                self.write_error = self.write_error or f"{type(exc).__name__}: {exc}"


class Bridge:
    """Copies frames both ways between the hub channel and an external bus.

    Two threads, one per direction; a failure of the external bus ends the bridge and is
    reported through ``on_failure``. Frames are forwarded unchanged (bad ones included: the
    box forwards, the receivers judge).
    """

    def __init__(
        self,
        external: can.BusABC,
        hub_channel: str = HUB_CHANNEL,
        on_failure: Callable[[str], None] | None = None,
    ) -> None:
        self.external = external
        self._hub = can.Bus(interface="virtual", channel=hub_channel, receive_own_messages=False)
        self._on_failure = on_failure
        self._stop = threading.Event()
        self.to_external = 0
        self.from_external = 0
        self.error: str | None = None
        self._threads = [
            threading.Thread(target=self._pump, args=(self._hub, external, "out"), daemon=True),
            threading.Thread(target=self._pump, args=(external, self._hub, "in"), daemon=True),
        ]

    def start(self) -> None:
        for thread in self._threads:
            thread.start()

    def _pump(self, source: can.BusABC, sink: can.BusABC, direction: str) -> None:
        while not self._stop.is_set():
            try:
                msg = source.recv(_POLL_S)
                if msg is None:
                    continue
                sink.send(msg)
            except Exception as exc:  # the external device went down
                if self._stop.is_set():
                    return
                self.error = f"bridge {direction}: {type(exc).__name__}: {exc}"
                logger.error("%s", self.error)
                self._stop.set()
                if self._on_failure is not None:
                    self._on_failure(self.error)
                return
            if direction == "out":
                self.to_external += 1
            else:
                self.from_external += 1

    def stop(self) -> None:
        """Stop both directions and close both buses. Safe to call twice."""
        self._stop.set()
        for thread in self._threads:
            thread.join(1.0)
        with contextlib.suppress(Exception):
            self._hub.shutdown()
        with contextlib.suppress(Exception):
            self.external.shutdown()


# --------------------------------------------------------------------------- the box


class ConverterBox:
    """The hub, its logger and the optional SocketCAN bridge, as one start/stop unit."""

    def __init__(self, config: ConverterBoxConfig, codec: CanCodec | None = None) -> None:
        self.config = config
        self._codec = codec if codec is not None else default_codec()
        self._server: _HubServer | None = None
        self._server_thread: threading.Thread | None = None
        self._logger: _TrafficLogger | None = None
        self._bridge: Bridge | None = None
        self._stop_requested = threading.Event()
        self.stop_reason = "not started"
        self.port = config.port
        self._started_at = 0.0
        self._server_closed = False
        self.clients_at_stop = 0

    @property
    def url(self) -> str:
        return hub_url(self.port, self.config.host)

    def start(self) -> None:
        """Open the log, the bridge and the server; raise BridgeError saying what failed."""
        writer: can.Listener | None = None
        if self.config.log_path is not None:
            try:
                writer = can.Logger(self.config.log_path)
            except (OSError, ValueError, ImportError) as exc:
                raise LinkConfigError(
                    f"cannot open log file {self.config.log_path}: {exc}"
                ) from exc
        try:
            self._logger = _TrafficLogger(writer, self._codec)
            self._logger.start()
            if self.config.socketcan is not None:
                external = open_bus(CanBusConfig("socketcan", self.config.socketcan))
                self._bridge = Bridge(external, on_failure=self._bridge_failed)
                self._bridge.start()
            try:
                self._server = _HubServer(
                    self.config.host, self.config.port, channel=HUB_CHANNEL, interface="virtual"
                )
            except OSError as exc:
                if exc.errno == errno.EADDRINUSE:
                    raise CanBusError(
                        f"port {self.config.port} on {self.config.host} is in use "
                        "(another converter box?); choose --port"
                    ) from exc
                raise CanBusError(
                    f"cannot listen on {self.config.host}:{self.config.port}: {exc}"
                ) from exc
        except BaseException:
            self._shutdown_parts()
            raise
        self.port = int(self._server.server_port)
        self._server_thread = threading.Thread(
            target=self._server.serve_forever, kwargs={"poll_interval": 0.2}, daemon=True
        )
        self._server_thread.start()
        self._started_at = time.monotonic()
        self.stop_reason = "running"

    def _bridge_failed(self, error: str) -> None:
        self.stop_reason = "bridge lost"
        self._stop_requested.set()

    def request_stop(self, reason: str = "signal") -> None:
        if not self._stop_requested.is_set():
            self.stop_reason = reason
        self._stop_requested.set()

    def wait(self, duration_s: float | None = None) -> None:
        """Block until a stop is requested (signal, bridge failure) or ``duration_s`` passed."""
        deadline = None if duration_s is None else time.monotonic() + duration_s
        while not self._stop_requested.is_set():
            timeout = 0.2 if deadline is None else min(0.2, deadline - time.monotonic())
            if timeout <= 0:
                self.request_stop("duration")
                break
            self._stop_requested.wait(timeout)

    def stop(self) -> dict[str, Any]:
        """Stop everything (idempotent) and return the summary."""
        uptime = time.monotonic() - self._started_at if self._started_at else 0.0
        self._shutdown_parts()
        from can.interfaces import virtual

        with virtual.channels_lock:
            buses_left = len(virtual.channels.get(HUB_CHANNEL, ()))
        log = self._logger
        server = self._server
        bridge = self._bridge
        return {
            "url": self.url,
            "host": self.config.host,
            "port": self.port,
            "uptime_s": round(uptime, 3),
            "stop_reason": self.stop_reason,
            "frames": log.frames if log else 0,
            "frames_by_message": dict(sorted(log.by_message.items())) if log else {},
            "frames_failing_checks": dict(sorted(log.bad.items())) if log else {},
            "log": str(self.config.log_path) if self.config.log_path else None,
            "log_error": log.write_error if log else None,
            "connections": server.connections_total if server else 0,
            "clients_peak": server.clients_peak if server else 0,
            "client_errors": server.client_errors if server else 0,
            "clients_released": server.clients_released if server else 0,
            "clients_at_stop": self.clients_at_stop,
            "hub_buses_after_stop": buses_left,
            "socketcan": self.config.socketcan,
            "bridged_to_socketcan": bridge.to_external if bridge else 0,
            "bridged_from_socketcan": bridge.from_external if bridge else 0,
            "bridge_error": bridge.error if bridge else None,
        }

    def _shutdown_parts(self) -> None:
        """Stop server, bridge and logger in that order; each part stops only once."""
        if self._server is not None and self._server_thread is not None:
            self._server.shutdown()  # stops serve_forever: no new connections
            self._server_thread.join()
            self._server_thread = None
        if self._server is not None and not self._server_closed:
            self._server_closed = True
            self.clients_at_stop = self._server.client_buses_open()
            self._server.close_connections(_CLOSE_WAIT_S)
            self._server.server_close()
        if self._bridge is not None:
            self._bridge.stop()
        if self._logger is not None:
            self._logger.stop()


# --------------------------------------------------------------------------- CLI


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="converter-box",
        description=(
            "CAN hub between System-PC and Simulator-PC: a python-can-remote server on "
            "loopback, a traffic logger and an optional SocketCAN bridge."
        ),
    )
    parser.add_argument(
        "--host",
        default="127.0.0.1",
        help="address to listen on (default 127.0.0.1; never a wildcard)",
    )
    parser.add_argument(
        "--allow-remote",
        action="store_true",
        help="allow a non-loopback --host or a host name (compose network, two hosts)",
    )
    parser.add_argument(
        "--port",
        type=int,
        default=DEFAULT_HUB_PORT,
        help=f"TCP port (default {DEFAULT_HUB_PORT}, python-can-remote's; 0 = any free port)",
    )
    parser.add_argument(
        "--log",
        type=Path,
        metavar="FILE",
        help="log all traffic to FILE; format by suffix: .log (candump), .asc, .blf, .csv, .trc",
    )
    parser.add_argument(
        "--socketcan",
        metavar="CHANNEL",
        help="also bridge the hub to this SocketCAN channel (e.g. can0, vcan0)",
    )
    parser.add_argument(
        "--duration-s", type=float, metavar="S", help="stop by itself after S seconds"
    )
    parser.add_argument(
        "--rt-priority",
        type=priority_arg,
        default=0,
        metavar="PRIO",
        help="run the hub under SCHED_FIFO at this priority (needs root or CAP_SYS_NICE); "
        "0 = default policy",
    )
    parser.add_argument("--json", action="store_true", help="print a JSON summary as the last line")
    parser.add_argument("-v", "--verbose", action="store_true", help="log connections (INFO)")
    parser.add_argument("--debug", action="store_true", help="debug logging and tracebacks")
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    level = logging.DEBUG if args.debug else logging.INFO if args.verbose else logging.WARNING
    logging.basicConfig(level=level, format="%(asctime)s %(name)s %(levelname)s %(message)s")
    for name in ("can_remote", "can"):
        logging.getLogger(name).setLevel(level if args.debug else max(level, logging.WARNING))
    rt_problem = request_fifo(args.rt_priority)  # before the hub's threads start: they inherit it
    if rt_problem is not None:
        print(f"converter-box: warning: {rt_problem}", file=sys.stderr, flush=True)
    try:
        config = ConverterBoxConfig(
            host=args.host,
            port=args.port,
            log_path=args.log,
            socketcan=args.socketcan,
            allow_remote=args.allow_remote,
        )
        if args.duration_s is not None and not args.duration_s > 0:
            raise LinkConfigError(f"--duration-s must be > 0, got {args.duration_s}")
        box = ConverterBox(config)
        box.start()
    except (BridgeError, OSError) as exc:
        if args.debug:
            logger.exception("start-up failed")
        print(f"converter-box: error: {exc}", file=sys.stderr)
        return 2

    previous: dict[int, Any] = {}

    def on_signal(signum: int, frame: FrameType | None) -> None:
        box.request_stop(signal.Signals(signum).name)

    for sig in (signal.SIGINT, signal.SIGTERM):
        previous[sig] = signal.signal(sig, on_signal)
    try:
        print(f"{READY_PREFIX} {box.url}", flush=True)
        box.wait(args.duration_s)
    finally:
        summary = box.stop()
        summary["scheduling"] = policy_name()
        for old_sig, handler in previous.items():
            signal.signal(old_sig, handler)

    parts = ", ".join(f"{k} {v}" for k, v in summary["frames_by_message"].items()) or "none"
    print(
        f"converter-box stopped ({summary['stop_reason']}): {summary['frames']} frames ({parts})"
        + (f", logged to {summary['log']}" if summary["log"] else ""),
        flush=True,
    )
    if summary["log_error"]:
        print(f"converter-box: log file error: {summary['log_error']}", file=sys.stderr)
    if args.json:
        print(json.dumps(summary, sort_keys=True), flush=True)
    return 1 if summary["stop_reason"] == "bridge lost" else 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
