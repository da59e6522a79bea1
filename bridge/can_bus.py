"""Which CAN bus to open, from configuration, and opening it.

The bus is chosen by configuration only, never by a code change (README, "A real framegrabber
and real CAN"). Precedence, resolved in one place (:meth:`CanBusConfig.resolve`):

    defaults  <  TOML file ``[can]`` table  <  environment  <  command line

Environment: ``CAN_INTERFACE``, ``CAN_CHANNEL``, ``CAN_BITRATE``, ``CAN_ALLOW_REMOTE``
(empty = unset). When a layer
sets the interface but no layer at or above it sets the channel, the channel is that
interface's default (``remote``: ``ws://127.0.0.1:54701/``, ``virtual``: ``rlsteer``,
``socketcan``: ``can0``), so ``CAN_INTERFACE=socketcan`` alone opens ``can0``.

Interfaces:

* ``remote`` (default): a python-can-remote client of the converter box hub. The default
  port 54701 is python-can-remote's own default (``can_remote.DEFAULT_PORT``); start the hub
  with ``converter-box --port 54701``. ``bitrate`` is passed on to the hub's bus. The hub's
  host must be a loopback address unless ``allow_remote`` is set (``--can-allow-remote``,
  ``CAN_ALLOW_REMOTE=1`` or ``allow_remote = true``: a compose network or two hosts), the
  same network rule as the zenoh endpoints and ``converter-box --host``.
* ``virtual``: python-can's in-process bus; every bus on the same channel name in the same
  process sees the others' frames. For unit tests and single-process runs.
* ``socketcan``: a Linux SocketCAN device (``can0``, ``vcan0``). The bitrate of a SocketCAN
  device is set by the OS, not by python-can::

      sudo ip link set can0 type can bitrate 500000 && sudo ip link set can0 up
      # or a virtual one:
      sudo modprobe vcan && sudo ip link add dev vcan0 type vcan && sudo ip link set vcan0 up

  so ``bitrate`` is not passed to it. A kernel without AF_CAN (like the CI machine) fails
  to open it with a clear :class:`~bridge.errors.CanBusError`.
* other python-can interfaces (``pcan``, ``kvaser``, ...) get interface, channel, bitrate.
  ``udp_multicast`` is refused: the project's network rule forbids multicast.
"""

from __future__ import annotations

import argparse
import contextlib
import errno
import os
import re
import socket
import threading
import tomllib
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any, ClassVar, Final
from urllib.parse import urlsplit

import can

from bridge.addresses import check_host
from bridge.errors import CanBusError, LinkConfigError
from common.config import Config
from common.config_fields import shown

DEFAULT_HUB_PORT: Final = 54701
"""python-can-remote's default port (``can_remote.DEFAULT_PORT``); the converter box's too."""
DEFAULT_INTERFACE: Final = "remote"
DEFAULT_BITRATE: Final = 500_000
DEFAULT_CHANNELS: Final[Mapping[str, str]] = {
    "remote": f"ws://127.0.0.1:{DEFAULT_HUB_PORT}/",
    "virtual": "rlsteer",
    "socketcan": "can0",
}
DEFAULT_CHANNEL: Final = DEFAULT_CHANNELS[DEFAULT_INTERFACE]
FORBIDDEN_INTERFACES: Final = frozenset({"udp_multicast"})
ENV_INTERFACE: Final = "CAN_INTERFACE"
ENV_CHANNEL: Final = "CAN_CHANNEL"
ENV_BITRATE: Final = "CAN_BITRATE"
ENV_ALLOW_REMOTE: Final = "CAN_ALLOW_REMOTE"
TOML_TABLE: Final = "can"
CONNECT_TIMEOUT_S: Final = 5.0
"""How long opening a ``remote`` bus may wait for the hub's TCP and HTTP answer."""

_IFNAME = re.compile(r"^[A-Za-z0-9_.:-]{1,15}$")  # Linux IFNAMSIZ - 1
_MIN_BITRATE, _MAX_BITRATE = 10_000, 1_000_000  # classic CAN


def hub_url(port: int, host: str = "127.0.0.1") -> str:
    """The ``remote`` channel URL of a converter box hub."""
    return f"ws://{host}:{port}/"


def free_port(host: str = "127.0.0.1") -> int:
    """A TCP port on ``host`` that was free a moment ago (bind-probe). For tests and benches.

    Another process may take it before the caller binds; prefer ``converter-box --port 0``
    (the readiness line names the port) where a race matters.
    """
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
        sock.bind((host, 0))
        port: int = sock.getsockname()[1]
        return port


@dataclass(frozen=True)
class CanBusConfig(Config):
    """Which CAN bus to open.

    ``interface``: a python-can interface name (``remote``, ``virtual``, ``socketcan``, ...);
    ``channel``: its channel (hub URL, virtual channel name, device name);
    ``bitrate``: nominal bit rate [bit/s], 10 kbit/s .. 1 Mbit/s (classic CAN);
    ``allow_remote``: a ``remote`` hub URL may name a non-loopback host or a host name.
    """

    section: ClassVar[str] = "can"
    error: ClassVar[type[Exception]] = LinkConfigError

    interface: str = DEFAULT_INTERFACE
    channel: str = DEFAULT_CHANNEL
    bitrate: int = DEFAULT_BITRATE
    allow_remote: bool = False

    def check(self) -> None:
        _check_interface(self.interface)
        _check_channel(self.interface, self.channel, self.allow_remote)
        _check_bitrate(self.bitrate)

    # ------------------------------------------------------------------ derived

    @property
    def description(self) -> str:
        """One-line name for messages and logs, e.g. ``remote ws://127.0.0.1:54701/``."""
        return f"{self.interface} {self.channel}"

    def bus_kwargs(self) -> dict[str, Any]:
        """Keyword arguments for ``can.Bus(**kwargs)``; see the module docstring per interface."""
        kwargs: dict[str, Any] = {"interface": self.interface, "channel": self.channel}
        if self.interface == "virtual":
            kwargs["receive_own_messages"] = False
        elif self.interface != "socketcan":
            kwargs["bitrate"] = self.bitrate
        return kwargs

    # ------------------------------------------------------------------ loading

    @classmethod
    def from_mapping(
        cls, mapping: Any, *, section: str | None = None, source: str = "config"
    ) -> CanBusConfig:
        """Build from a mapping with keys ``interface``, ``channel``, ``bitrate`` (all optional).

        Unknown keys are an error naming the key and ``source``; a missing channel is the
        interface's default channel.
        """
        return cls.resolve(layers=[(source, mapping)], env={})

    @classmethod
    def from_toml(cls, path: Path | str) -> CanBusConfig:
        """Load the ``[can]`` table of a TOML file (a file without one gives the defaults)."""
        return cls.resolve(toml_path=path, env={})

    @classmethod
    def resolve(
        cls,
        *,
        toml_path: Path | str | None = None,
        env: Mapping[str, str] | None = None,
        interface: str | None = None,
        channel: str | None = None,
        bitrate: int | None = None,
        allow_remote: bool | None = None,
        layers: list[tuple[str, Mapping[str, Any]]] | None = None,
    ) -> CanBusConfig:
        """The one place of precedence: defaults < TOML < environment < CLI values.

        ``env`` defaults to ``os.environ``; pass ``{}`` to ignore the environment.
        ``interface``/``channel``/``bitrate``/``allow_remote`` are the command-line values
        (None = not given).
        ``layers`` (used by :meth:`from_mapping`) replaces the TOML layer.
        A bad value is a `LinkConfigError` naming the layer it came from (the file,
        ``environment``, ``command line``), the field and the problem.
        """
        stack: list[tuple[str, Mapping[str, Any]]] = []
        if layers is not None:
            stack.extend(layers)
        if toml_path is not None:
            stack.append((str(toml_path), _read_toml_table(toml_path)))
        stack.append(("environment", _env_layer(os.environ if env is None else env)))
        cli = {
            "interface": interface,
            "channel": channel,
            "bitrate": bitrate,
            "allow_remote": allow_remote,
        }
        stack.append(("command line", {k: v for k, v in cli.items() if v is not None}))

        known = {f.name for f in fields(cls)}
        merged: dict[str, Any] = {}
        origin: dict[str, str] = {}  # field -> the layer that set it, for error messages
        for source, layer in stack:
            if not isinstance(layer, Mapping):
                raise LinkConfigError(f"{source}: expected a table, got {shown(layer)}")
            unknown = sorted(str(k) for k in set(layer) - known)
            if unknown:
                names = ", ".join(f"'{k}'" for k in unknown)
                raise LinkConfigError(
                    f"{source}: can: unknown field{'s' if len(unknown) > 1 else ''} {names}"
                    f" (known: {', '.join(sorted(known))})"
                )
            if "interface" in layer and "channel" not in layer:
                merged.pop("channel", None)  # a new interface brings its own default channel
            merged.update(layer)
            origin.update(dict.fromkeys(layer, source))
        with _blamed_on(origin.get("bitrate")):
            if "bitrate" in merged:
                merged["bitrate"] = _parse_bitrate(merged["bitrate"])
                _check_bitrate(merged["bitrate"])
        with _blamed_on(origin.get("allow_remote")):
            if "allow_remote" in merged:
                merged["allow_remote"] = _parse_flag(merged["allow_remote"], "can.allow_remote")
        chosen = merged.get("interface", DEFAULT_INTERFACE)
        with _blamed_on(origin.get("interface")):
            _check_interface(chosen)
        with _blamed_on(origin.get("channel", origin.get("interface"))):
            if "channel" not in merged:
                default_channel = DEFAULT_CHANNELS.get(chosen)
                if default_channel is None:
                    raise LinkConfigError(f"can.channel: interface {chosen!r} needs a channel")
                merged["channel"] = default_channel
            _check_channel(chosen, merged["channel"], merged.get("allow_remote", False))
        return cls(**merged)


@contextlib.contextmanager
def _blamed_on(source: str | None) -> Iterator[None]:
    """Prefix a `LinkConfigError` raised inside with the layer the value came from."""
    try:
        yield
    except LinkConfigError as exc:
        if source is None:
            raise
        raise LinkConfigError(f"{source}: {exc}") from exc


def _check_interface(interface: object) -> None:
    if not isinstance(interface, str) or not interface:
        raise LinkConfigError(f"can.interface: must be a non-empty string, got {interface!r}")
    if interface in FORBIDDEN_INTERFACES:
        raise LinkConfigError(
            f"can.interface: {interface!r} is not allowed (multicast is forbidden); "
            "use 'remote' with the converter box"
        )
    if interface not in can.VALID_INTERFACES:
        valid = ", ".join(sorted(can.VALID_INTERFACES - FORBIDDEN_INTERFACES))
        raise LinkConfigError(f"can.interface: unknown interface {interface!r}; one of {valid}")


def _check_channel(interface: str, channel: object, allow_remote: bool) -> None:
    if not isinstance(channel, str) or not channel:
        raise LinkConfigError(f"can.channel: must be a non-empty string, got {channel!r}")
    if interface == "remote":
        _check_hub_url(channel, allow_remote)
    elif interface == "socketcan" and not _IFNAME.match(channel):
        raise LinkConfigError(
            f"can.channel: {channel!r} is not a network interface name (like can0, vcan0)"
        )


def _check_bitrate(bitrate: object) -> None:
    if isinstance(bitrate, bool) or not isinstance(bitrate, int):
        raise LinkConfigError(f"can.bitrate: must be an integer [bit/s], got {bitrate!r}")
    if not _MIN_BITRATE <= bitrate <= _MAX_BITRATE:
        raise LinkConfigError(
            f"can.bitrate: {bitrate} bit/s outside {_MIN_BITRATE}..{_MAX_BITRATE}"
        )


def _check_hub_url(url: str, allow_remote: bool) -> None:
    try:
        parts = urlsplit(url)
    except ValueError as exc:  # e.g. "Invalid IPv6 URL" for an unclosed [
        raise LinkConfigError(f"can.channel: {url!r} is not a valid URL: {exc}") from exc
    try:
        port = parts.port
    except ValueError as exc:
        raise LinkConfigError(f"can.channel: bad port in hub URL {url!r}: {exc}") from exc
    if parts.scheme not in ("ws", "wss") or not parts.hostname or port is None:
        raise LinkConfigError(
            f"can.channel: {url!r} is not a hub URL like ws://127.0.0.1:{DEFAULT_HUB_PORT}/"
        )
    check_host(parts.hostname, allow_remote=allow_remote, what="can.channel (hub URL)")


def _parse_flag(value: Any, what: str) -> bool:
    """A yes/no setting: a TOML boolean, or from the environment 1/0, true/false, yes/no."""
    if isinstance(value, bool):
        return value
    if isinstance(value, str):
        word = value.strip().lower()
        if word in ("1", "true", "yes", "on"):
            return True
        if word in ("0", "false", "no", "off"):
            return False
    raise LinkConfigError(f"{what}: must be true or false (1/0), got {value!r}")


def _parse_bitrate(value: Any) -> int:
    if isinstance(value, bool):
        raise LinkConfigError(f"can.bitrate: must be an integer [bit/s], got {value!r}")
    if isinstance(value, int):
        return value
    if isinstance(value, str):
        try:
            return int(value.strip().replace("_", ""))
        except ValueError:
            pass
    raise LinkConfigError(f"can.bitrate: must be an integer [bit/s], got {value!r}")


def _env_layer(env: Mapping[str, str]) -> dict[str, Any]:
    layer: dict[str, Any] = {}
    for key, name in (
        ("interface", ENV_INTERFACE),
        ("channel", ENV_CHANNEL),
        ("bitrate", ENV_BITRATE),
        ("allow_remote", ENV_ALLOW_REMOTE),
    ):
        value = env.get(name, "").strip()
        if value:
            layer[key] = value
    return layer


def _read_toml_table(path: Path | str) -> Mapping[str, Any]:
    try:
        with open(path, "rb") as fh:
            document = tomllib.load(fh)
    except OSError as exc:
        raise LinkConfigError(f"{path}: cannot read CAN config: {exc.strerror or exc}") from exc
    except UnicodeDecodeError as exc:
        raise LinkConfigError(
            f"{path}: cannot read CAN config: not UTF-8 text ({exc.reason} at byte {exc.start})"
        ) from exc
    except tomllib.TOMLDecodeError as exc:
        raise LinkConfigError(f"{path}: not valid TOML: {exc}") from exc
    table = document.get(TOML_TABLE, {})
    if not isinstance(table, dict):
        raise LinkConfigError(f"{path}: [{TOML_TABLE}] must be a table, got {shown(table)}")
    return table


# --------------------------------------------------------------------------- CLI


def add_can_arguments(parser: argparse.ArgumentParser) -> None:
    """Add ``--can-config``, ``--can-interface``, ``--can-channel``, ``--can-bitrate``."""
    group = parser.add_argument_group("CAN bus (precedence: defaults < --can-config < env < flags)")
    group.add_argument("--can-config", metavar="TOML", help="TOML file with a [can] table")
    group.add_argument(
        "--can-interface",
        metavar="NAME",
        help="python-can interface: remote (default), virtual, socketcan, ... "
        f"(env {ENV_INTERFACE})",
    )
    group.add_argument(
        "--can-channel",
        metavar="CHANNEL",
        help=f"hub URL, virtual channel or device, default {DEFAULT_CHANNEL} (env {ENV_CHANNEL})",
    )
    group.add_argument(
        "--can-bitrate",
        metavar="BIT/S",
        type=int,
        help=f"bit rate [bit/s], default {DEFAULT_BITRATE} (env {ENV_BITRATE})",
    )
    group.add_argument(
        "--can-allow-remote",
        action="store_true",
        default=None,
        help="allow a hub URL with a non-loopback host or a host name "
        f"(two hosts, compose; env {ENV_ALLOW_REMOTE}=1)",
    )


def config_from_args(
    args: argparse.Namespace, env: Mapping[str, str] | None = None
) -> CanBusConfig:
    """The bus configuration of a CLI that called :func:`add_can_arguments`."""
    return CanBusConfig.resolve(
        toml_path=getattr(args, "can_config", None),
        env=env,
        interface=getattr(args, "can_interface", None),
        channel=getattr(args, "can_channel", None),
        bitrate=getattr(args, "can_bitrate", None),
        allow_remote=getattr(args, "can_allow_remote", None),
    )


# --------------------------------------------------------------------------- opening

_OPEN_LOCK = threading.Lock()


def open_bus(config: CanBusConfig) -> can.BusABC:
    """Open the configured bus; every failure becomes a :class:`CanBusError` saying why.

    A ``remote`` open is bounded by :data:`CONNECT_TIMEOUT_S` (a port that accepts but never
    answers would otherwise hang forever); the connected socket is switched back to blocking
    and gets TCP_NODELAY.
    """
    kwargs = config.bus_kwargs()
    try:
        if config.interface == "remote":
            with _OPEN_LOCK:
                previous = socket.getdefaulttimeout()
                socket.setdefaulttimeout(CONNECT_TIMEOUT_S)
                try:
                    bus = can.Bus(**kwargs)
                finally:
                    socket.setdefaulttimeout(previous)
            sock = getattr(bus, "socket", None)
            if isinstance(sock, socket.socket):
                sock.settimeout(None)
                # Steering frames are tiny and latency-bound: never let Nagle hold one back
                # waiting for the ACK of the previous (the hub's side already sets this).
                with contextlib.suppress(OSError):
                    sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            return bus
        return can.Bus(**kwargs)
    except (
        Exception
    ) as exc:  # python-can and its plugins raise anything from OSError to AssertionError
        raise CanBusError(
            f"cannot open CAN bus {config.description}: {_explain(config, exc)}"
        ) from exc


def shutdown_bus(bus: can.BusABC) -> None:
    """Shut ``bus`` down, also when its hub is already gone; safe to call twice."""
    try:
        bus.shutdown()
    except Exception:
        # A remote bus whose hub is already gone fails to say goodbye. Close its socket and
        # mark it shut down, so that its finaliser does not try again.
        sock = getattr(bus, "socket", None)
        if isinstance(sock, socket.socket):
            sock.close()
        with contextlib.suppress(Exception):
            can.BusABC.shutdown(bus)


@contextlib.contextmanager
def opened_bus(config: CanBusConfig) -> Iterator[can.BusABC]:
    """`open_bus` as a context: one bus (one hub connection, one socket) that a process's
    sending and receiving ends share, shut down on exit.

    One connection per node, as a node has one CAN controller: the hub relays every frame to
    every other connection, so a send-only connection would be sent every frame on the bus,
    never read, until its socket buffers filled and the hub queued for it without bound; and
    a node does not receive its own frames back.
    """
    bus = open_bus(config)
    try:
        yield bus
    finally:
        shutdown_bus(bus)


def _explain(config: CanBusConfig, exc: Exception) -> str:
    if isinstance(exc, OSError) and exc.errno == errno.EAFNOSUPPORT:
        return (
            "this kernel has no SocketCAN (AF_CAN) support (it needs Linux with the can or "
            "vcan module); without it use interface 'remote' and the converter box"
        )
    if isinstance(exc, OSError) and exc.errno == errno.ENODEV:
        return f"no network device {config.channel!r} (ip link add / ip link set up?)"
    if isinstance(exc, ConnectionRefusedError):
        return "no CAN hub is listening there; start `converter-box` first"
    if isinstance(exc, TimeoutError | socket.timeout):
        return f"the hub did not answer within {CONNECT_TIMEOUT_S:g} s"
    if isinstance(exc, AssertionError):
        return "the server there is not a python-can-remote hub"
    text = str(exc) or type(exc).__name__
    return f"{type(exc).__name__}: {text}"
