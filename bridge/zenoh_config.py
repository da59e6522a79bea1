"""The one zenoh configuration helper: every rlsteer process opens its session here.

Why one place: the network rule of the project (`bridge/addresses.py`, README) is that traffic
stays on loopback unless a user explicitly configures otherwise. Zenoh's defaults do the opposite
of what we want for that: a peer scouts with UDP multicast, gossips about other peers, and listens
on every interface (``tcp/[::]:0``). This module turns all of that off and only ever opens the
explicit ``tcp/HOST:PORT`` endpoints it is given:

* ``scouting/multicast/enabled = false`` and ``scouting/gossip/enabled = false``;
* ``listen/endpoints`` and ``connect/endpoints`` are always written, so a connecting process has an
  *empty* listen list instead of zenoh's listen-on-everything default;
* endpoint hosts must be loopback IP literals; wildcard addresses (``0.0.0.0``, ``::``) are always
  refused, and other addresses and host names are refused unless ``allow_remote=True`` is set
  explicitly (the two-host set-up of the paper, a compose network; tests never open such a
  session). Names are resolved when the session opens and refused if they resolve to a wildcard.

Topology: the simulator side listens on ``tcp/127.0.0.1:7447`` by default and the System-PC side
connects to it. Either side may be started first: a connecting peer keeps retrying in the
background (``connect/retry``), and a listener accepts a restarted connector, so a subscriber that
starts before its publisher, and a publisher that restarts, are both picked up.

Transport settings stay at zenoh's defaults (one transmit thread, batching with a 1 ms limit,
64 kB batches, QoS on) because the alternatives measured no better for camera frames (numbers
in `bridge.video`): turning batching off changed nothing (express frames skip the wait), and the
``lowlatency`` transport writes on the publishing thread and blocks when the socket is full,
which the DROP congestion contract of the video channel forbids. The latency tail at 25 fps is
CPU scheduling, not transport configuration.

Example::

    cfg = ZenohConfig.listener(7447)
    with open_session(cfg) as session:
        ...
"""

from __future__ import annotations

import argparse
import ipaddress
import json
import re
import socket
import tomllib
from collections.abc import Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any, ClassVar

import zenoh

from bridge.addresses import check_host, is_name, resolves_to_wildcard
from bridge.errors import LinkConfigError, ZenohSessionError
from common.config import Config, setting

DEFAULT_PORT = 7447
"""Zenoh's customary port; the simulator side listens here unless configured otherwise."""

DEFAULT_HOST = "127.0.0.1"

_MODES = ("peer", "client", "router")


def parse_endpoint(text: str, *, allow_remote: bool = False, what: str = "endpoint") -> str:
    """Validate one ``tcp/HOST:PORT`` endpoint and return it in canonical form.

    Accepts ``tcp/127.0.0.1:7447``, ``127.0.0.1:7447`` (tcp implied) and ``tcp/[::1]:7447``;
    with ``allow_remote`` also other addresses and host names (``tcp/simulator-pc:7447`` on a
    compose network or between two hosts: names are resolved, and refused if they resolve to a
    wildcard address, when the session opens). Raises `LinkConfigError` naming the endpoint for
    anything else: another protocol, a wildcard address, a missing or out-of-range port, a
    malformed name, or a non-loopback address or any name without ``allow_remote``.
    """
    if not isinstance(text, str) or not text.strip():
        raise LinkConfigError(f"{what}: expected 'tcp/HOST:PORT', got {text!r}")
    raw = text.strip()
    if "/" in raw:
        proto, _, rest = raw.partition("/")
        if proto != "tcp":
            raise LinkConfigError(
                f"{what} {raw!r}: only tcp endpoints are supported, not {proto!r}"
            )
    else:
        rest = raw
    if "#" in rest or "?" in rest:
        raise LinkConfigError(f"{what} {raw!r}: endpoint options are not supported")
    if rest.startswith("["):
        host, sep, port_text = rest[1:].partition("]:")
        if not sep:
            raise LinkConfigError(f"{what} {raw!r}: expected 'tcp/[IPV6]:PORT'")
    else:
        host, sep, port_text = rest.rpartition(":")
        if not sep or not host:
            raise LinkConfigError(f"{what} {raw!r}: expected 'tcp/HOST:PORT' with an explicit port")
    try:
        port = int(port_text)
    except ValueError:
        raise LinkConfigError(f"{what} {raw!r}: port {port_text!r} is not a number") from None
    if not 1 <= port <= 65535:
        raise LinkConfigError(f"{what} {raw!r}: port must be in 1..65535, got {port}")
    canonical = check_host(host, allow_remote=allow_remote, what=f"{what} {raw!r}")
    host_part = f"[{canonical}]" if ":" in canonical else canonical
    return f"tcp/{host_part}:{port}"


def _named_host(endpoint: str) -> tuple[str, int] | None:
    """(name, port) of a canonical endpoint whose host is a name, None for an IP literal."""
    rest = endpoint.partition("/")[2]
    if rest.startswith("["):
        return None
    host, _, port = rest.rpartition(":")
    return (host, int(port)) if is_name(host) else None


def check_names_resolve(config: ZenohConfig) -> None:
    """Resolve every host name in ``config``: a listen name must resolve, and no name may resolve
    to a wildcard address (a connect name that does not resolve yet is retried by zenoh)."""
    for kind, endpoints in (("listen", config.listen), ("connect", config.connect)):
        for endpoint in endpoints:
            named = _named_host(endpoint)
            if named is None:
                continue
            verdict = resolves_to_wildcard(*named)
            if verdict is None and kind == "listen":
                raise LinkConfigError(f"zenoh.listen {endpoint!r}: cannot resolve {named[0]!r}")
            if verdict:
                raise LinkConfigError(
                    f"zenoh.{kind} {endpoint!r}: {named[0]!r} resolves to a wildcard address"
                )


def _endpoint_tuple(value: Any, *, name: str, allow_remote: bool) -> tuple[str, ...]:
    if isinstance(value, str):
        value = [value]
    if not isinstance(value, Sequence):
        raise LinkConfigError(f"zenoh.{name}: expected a list of endpoints, got {value!r}")
    return tuple(parse_endpoint(v, allow_remote=allow_remote, what=f"zenoh.{name}") for v in value)


@dataclass(frozen=True)
class ZenohConfig(Config):
    """Where a session listens and what it connects to; everything else is fixed by the helper.

    Attributes:
        listen: endpoints this session accepts connections on (``tcp/HOST:PORT``).
        connect: endpoints this session connects to, retried in the background until they answer.
        mode: zenoh node mode: ``peer`` (default), ``client`` or ``router``.
        allow_remote: allow non-loopback IP addresses (two-host set-ups only; never in tests).
        retry_period_init_ms: first retry delay of a connect endpoint that did not answer [ms].
        retry_period_max_ms: longest retry delay [ms]; bounds how long a restarted peer waits.
        shared_memory: let zenoh move large payloads through shared memory between processes of
            one host. Off by default: it brings no gain for camera-sized JPEGs and does not cross
            containers (docs/decisions.md, "zenoh shared memory").
    """

    section: ClassVar[str] = "zenoh"
    error: ClassVar[type[Exception]] = LinkConfigError

    listen: tuple[str, ...] = ()
    connect: tuple[str, ...] = ()
    mode: str = setting("peer", choices=_MODES)
    allow_remote: bool = False
    retry_period_init_ms: int = setting(100, gt=0)
    retry_period_max_ms: int = setting(1000, gt=0)
    shared_memory: bool = False

    def __post_init__(self) -> None:
        for name in ("listen", "connect"):  # one endpoint may be given as a plain string
            if isinstance(getattr(self, name), str):
                object.__setattr__(self, name, (getattr(self, name),))
        super().__post_init__()

    def check(self) -> None:
        for name in ("listen", "connect"):
            value = getattr(self, name)
            object.__setattr__(
                self, name, _endpoint_tuple(value, name=name, allow_remote=self.allow_remote)
            )
        if not self.listen and not self.connect:
            raise LinkConfigError("zenoh: at least one listen or connect endpoint is required")
        if self.mode == "client" and self.listen:
            raise self.invalid("listen", "a client session cannot listen")
        if self.retry_period_max_ms < self.retry_period_init_ms:
            raise self.invalid("retry_period_max_ms", "must be >= retry_period_init_ms")

    # ----------------------------------------------------------------------------- constructors
    @classmethod
    def listener(cls, port: int = DEFAULT_PORT, host: str = DEFAULT_HOST, **kw: Any) -> ZenohConfig:
        """A session that listens on ``tcp/HOST:PORT`` and connects nowhere."""
        return cls(listen=(f"tcp/{host}:{port}",), **kw)

    @classmethod
    def connector(
        cls, port: int = DEFAULT_PORT, host: str = DEFAULT_HOST, **kw: Any
    ) -> ZenohConfig:
        """A session that connects to ``tcp/HOST:PORT`` with an empty listen list."""
        return cls(connect=(f"tcp/{host}:{port}",), **kw)

    @classmethod
    def from_toml(cls, path: str | Path, table: str = "zenoh") -> ZenohConfig:
        """Load the ``[table]`` of a TOML file."""
        try:
            with open(path, "rb") as fh:
                data = tomllib.load(fh)
        except OSError as exc:
            raise LinkConfigError(f"cannot read zenoh config {path}: {exc}") from exc
        except tomllib.TOMLDecodeError as exc:
            raise LinkConfigError(f"{path}: invalid TOML: {exc}") from exc
        if table not in data:
            raise LinkConfigError(f"{path}: no [{table}] table")
        return cls.from_mapping(data[table])

    @staticmethod
    def add_arguments(parser: argparse.ArgumentParser) -> None:
        """Add ``--zenoh-listen/--zenoh-connect/--zenoh-mode/--zenoh-allow-remote`` to a CLI."""
        group = parser.add_argument_group("zenoh")
        group.add_argument(
            "--zenoh-listen",
            action="append",
            default=None,
            metavar="tcp/HOST:PORT",
            help="endpoint to listen on (repeatable)",
        )
        group.add_argument(
            "--zenoh-connect",
            action="append",
            default=None,
            metavar="tcp/HOST:PORT",
            help="endpoint to connect to (repeatable)",
        )
        group.add_argument("--zenoh-mode", choices=_MODES, default=None)
        group.add_argument(
            "--zenoh-allow-remote",
            action="store_true",
            help="allow non-loopback addresses (two-host set-ups)",
        )
        group.add_argument(
            "--zenoh-shared-memory",
            action="store_true",
            help="let zenoh pass large payloads through shared memory on one host",
        )

    @classmethod
    def from_args(cls, ns: argparse.Namespace, default: ZenohConfig | None = None) -> ZenohConfig:
        """Apply CLI flags over ``default`` (precedence: defaults < file < CLI)."""
        base = default if default is not None else cls.connector()
        changes: dict[str, Any] = {}
        if ns.zenoh_listen is not None or ns.zenoh_connect is not None:
            changes["listen"] = tuple(ns.zenoh_listen or ())
            changes["connect"] = tuple(ns.zenoh_connect or ())
        if ns.zenoh_mode is not None:
            changes["mode"] = ns.zenoh_mode
        if ns.zenoh_allow_remote:
            changes["allow_remote"] = True
        if getattr(ns, "zenoh_shared_memory", False):
            changes["shared_memory"] = True
        return replace(base, **changes) if changes else base

    # ----------------------------------------------------------------------------- zenoh side
    def to_zenoh(self) -> zenoh.Config:
        """The `zenoh.Config` with scouting off and only our endpoints."""
        cfg = zenoh.Config()
        cfg.insert_json5("mode", json.dumps(self.mode))
        cfg.insert_json5("scouting/multicast/enabled", "false")
        cfg.insert_json5("scouting/gossip/enabled", "false")
        cfg.insert_json5("listen/endpoints", json.dumps(list(self.listen)))
        cfg.insert_json5("connect/endpoints", json.dumps(list(self.connect)))
        cfg.insert_json5(
            "connect/retry",
            json.dumps(
                {
                    "period_init_ms": self.retry_period_init_ms,
                    "period_max_ms": self.retry_period_max_ms,
                    "period_increase_factor": 2,
                }
            ),
        )
        if self.mode == "client":
            # A client retries its router forever instead of failing at start-up.
            cfg.insert_json5("connect/exit_on_failure", "false")
            cfg.insert_json5("connect/timeout_ms", "-1")
        cfg.insert_json5(
            "transport/shared_memory/enabled", "true" if self.shared_memory else "false"
        )
        return cfg

    def describe(self) -> str:
        """A one-line human description, e.g. for readiness lines."""
        parts = [self.mode]
        if self.listen:
            parts.append("listen=" + ",".join(self.listen))
        if self.connect:
            parts.append("connect=" + ",".join(self.connect))
        return " ".join(parts)


ZenohEndpoints = ZenohConfig
"""Alias: the dataclass is mostly a list of endpoints."""


def open_session(config: ZenohConfig | None = None) -> zenoh.Session:
    """Open a zenoh session from ``config`` (default: connect to ``tcp/127.0.0.1:7447``).

    The returned `zenoh.Session` is a context manager; closing it twice is safe. A listen endpoint
    already in use, or any other failure of zenoh to start, raises `ZenohSessionError`.
    """
    cfg = config if config is not None else ZenohConfig.connector()
    check_names_resolve(cfg)
    try:
        return zenoh.open(cfg.to_zenoh())
    except zenoh.ZError as exc:
        first_line = (
            _without_source_paths(str(exc).splitlines()[0]) if str(exc) else type(exc).__name__
        )
        raise ZenohSessionError(
            f"cannot open zenoh session ({cfg.describe()}): {first_line}"
        ) from exc


def _without_source_paths(message: str) -> str:
    """zenoh's errors end each clause with `` at /path/of/the/rust/file.rs:LINE``: drop those."""
    return re.sub(r"\s+at \S+\.rs:\d+\.?", "", message).replace("[", "").replace("]", "").strip()


def free_tcp_port(host: str = DEFAULT_HOST) -> int:
    """A currently free TCP port on loopback (tests and benchmarks only: it may race)."""
    addr = ipaddress.ip_address(host)
    if not addr.is_loopback:
        raise LinkConfigError(f"free_tcp_port binds loopback only, not {host}")
    family = socket.AF_INET6 if addr.version == 6 else socket.AF_INET
    with socket.socket(family, socket.SOCK_STREAM) as sock:
        sock.bind((host, 0))
        return int(sock.getsockname()[1])


__all__ = [
    "DEFAULT_HOST",
    "DEFAULT_PORT",
    "ZenohConfig",
    "ZenohEndpoints",
    "free_tcp_port",
    "open_session",
    "parse_endpoint",
]
