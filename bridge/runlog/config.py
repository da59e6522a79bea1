"""Where and how densely one process logs its part of a run: `RunLogConfig` and its CLI options.

A run's two processes share one ``recording_id`` (the launcher makes one with
:func:`new_recording_id` and passes ``--rerun-recording-id``); each writes its own part file
(`bridge.runlog.merge.part_path`) and/or streams into a live viewer (``--rerun-connect URL``:
``rerun+http://127.0.0.1:9876/proxy``, or just the port).
"""

from __future__ import annotations

import argparse
import uuid
from dataclasses import dataclass
from pathlib import Path
from typing import ClassVar, Final
from urllib.parse import urlsplit

from bridge.errors import LinkConfigError
from bridge.runlog.entities import APPLICATION_ID, ROLES, Role
from common.config import Config, setting

_URL_SCHEMES: Final = ("rerun", "rerun+http", "rerun+https")


def new_recording_id() -> str:
    """A fresh recording id (UUIDv4) for one run, shared by both processes."""
    return str(uuid.uuid4())


def normalize_connect_url(value: str) -> str:
    """A rerun gRPC proxy URL from ``value``: a URL, or a bare port (meaning 127.0.0.1)."""
    text = value.strip()
    if text.isdigit():
        port = int(text)
        if not 0 < port < 65536:
            raise LinkConfigError(f"connect_url: port {port} out of range 1..65535")
        return f"rerun+http://127.0.0.1:{port}/proxy"
    parts = urlsplit(text)
    if parts.scheme not in _URL_SCHEMES:
        raise LinkConfigError(
            f"connect_url: scheme must be one of {', '.join(s + '://' for s in _URL_SCHEMES)}, "
            f"got {value!r}"
        )
    try:
        port_ok = parts.port is None or 0 < parts.port < 65536
    except ValueError:
        port_ok = False
    if not parts.hostname or not port_ok:
        raise LinkConfigError(f"connect_url: needs a host and a valid port, got {value!r}")
    if parts.path != "/proxy":
        raise LinkConfigError(f"connect_url: path must be /proxy, got {value!r}")
    return text


_NAME_RULE = "must be a non-empty string of <= 128 chars without whitespace"


def _is_name(value: str) -> bool:
    return bool(value.strip()) and len(value) <= 128 and not any(c.isspace() for c in value)


@dataclass(frozen=True)
class RunLogConfig(Config):
    """Where and how densely one process logs its part of a run.

    ``save_path``: this process's part file (``.rrd``), see `bridge.runlog.merge.part_path`;
    its folder must exist. ``connect_url``: a live viewer's gRPC proxy. With neither, or
    ``enabled=False``, the `bridge.runlog.log.RunLog` is a no-op. ``*_every_n`` are in frames
    (what is sampled how: `bridge.runlog.log`);
    ``batch_rows`` / ``batch_period_s`` bound how long scalars wait in the column buffer;
    ``flush_timeout_s`` bounds closing (an unreachable viewer). ``role`` (``system`` or
    ``simulator``, optional) says which side writes this part; it names the part in errors.
    """

    section: ClassVar[str] = "rerun"
    error: ClassVar[type[Exception]] = LinkConfigError

    save_path: Path | None = setting(
        None, test=lambda p: isinstance(p, str | Path), test_says="must be a path"
    )
    connect_url: str | None = None
    recording_id: str = setting(factory=new_recording_id, test=_is_name, test_says=_NAME_RULE)
    application_id: str = setting(APPLICATION_ID, test=_is_name, test_says=_NAME_RULE)
    image_every_n: int = setting(10, ge=1)
    chart_every_n: int = setting(20, ge=1)
    q_table_every_n: int = setting(500, ge=1)
    batch_rows: int = setting(256, ge=1)
    batch_period_s: float = setting(0.25, gt=0.0)
    flush_timeout_s: float = setting(10.0, gt=0.0)
    enabled: bool = True
    role: Role | None = setting(None, choices=ROLES)

    def __post_init__(self) -> None:
        for name in ("save_path", "connect_url"):  # an empty string in a table: not given
            if getattr(self, name) == "":
                object.__setattr__(self, name, None)
        super().__post_init__()

    def check(self) -> None:
        if self.save_path is not None:
            path = Path(self.save_path)
            if path.suffix != ".rrd":
                raise self.invalid("save_path", "must end in .rrd")
            object.__setattr__(self, "save_path", path)
        if self.connect_url is not None:
            object.__setattr__(self, "connect_url", normalize_connect_url(self.connect_url))

    @property
    def active(self) -> bool:
        """Whether anything will be logged: enabled and at least one sink."""
        return self.enabled and (self.save_path is not None or self.connect_url is not None)

    @staticmethod
    def add_arguments(parser: argparse.ArgumentParser) -> None:
        """Add ``--rerun-save``, ``--rerun-connect``, ``--rerun-recording-id``, ... to a CLI."""
        group = parser.add_argument_group("rerun run log")
        group.add_argument(
            "--rerun-save",
            metavar="PATH.rrd",
            type=Path,
            default=None,
            help="write this process's part of the run to PATH.rrd",
        )
        group.add_argument(
            "--rerun-connect",
            metavar="URL|PORT",
            default=None,
            help="stream into a live viewer, e.g. rerun+http://127.0.0.1:9876/proxy",
        )
        group.add_argument(
            "--rerun-recording-id",
            metavar="ID",
            default=None,
            help="recording id shared by both PCs (default: a fresh one)",
        )
        group.add_argument(
            "--rerun-image-every",
            metavar="N",
            type=int,
            default=10,
            help="log every N-th camera frame (default 10)",
        )
        group.add_argument(
            "--rerun-chart-every",
            metavar="N",
            type=int,
            default=20,
            help="log the ACSD and neighbour bar charts every N frames (default 20)",
        )
        group.add_argument(
            "--rerun-q-every",
            metavar="N",
            type=int,
            default=500,
            help="log the Q table every N frames (default 500)",
        )
        group.add_argument("--no-rerun", action="store_true", help="log nothing to rerun")

    @classmethod
    def from_args(cls, ns: argparse.Namespace, role: Role | None = None) -> RunLogConfig:
        """The config from the options :meth:`add_arguments` added."""
        return cls(
            role=role,
            save_path=ns.rerun_save,
            connect_url=ns.rerun_connect,
            recording_id=ns.rerun_recording_id or new_recording_id(),
            image_every_n=ns.rerun_image_every,
            chart_every_n=ns.rerun_chart_every,
            q_table_every_n=ns.rerun_q_every,
            enabled=not ns.no_rerun,
        )


__all__ = ["RunLogConfig", "new_recording_id", "normalize_connect_url"]
