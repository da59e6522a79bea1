"""The rerun run log: what both PCs log about a run, into ONE rerun recording.

Why this lives in ``bridge``: the simulator-pc and the system-pc are two processes (two hosts in
the paper's set-up) that log into the same recording, so a run is inspected as one timeline: the
rendered frame next to the noisy frame the System-PC saw, the marks it found, the command it sent
and the EPS's answer. Sharing one recording is a contract between the two sides like the video
header and the DBC: the recording id, the application id, the timelines, the entity paths
(:class:`Entities`), the rate limits and the view layout (:func:`blueprint`). ``bridge`` holds what
both sides share; neither package imports the other.

How a run is logged
-------------------
* Both processes get the same ``recording_id`` (the launcher makes one with
  :func:`new_recording_id` and passes ``--rerun-recording-id``). Each writes its OWN part file,
  ``<run>.system.rrd`` and ``<run>.simulator.rrd`` (:func:`part_path`), because two processes
  cannot append to one file. After the run :func:`merge_parts` joins them with
  ``rerun rrd merge`` into ``<run>.rrd`` and :func:`verify` runs ``rerun rrd verify`` on it.
  A part of a process that was killed lacks the rrd footer; it still merges (checked in tests).
* ``--rerun-connect URL`` streams into a live viewer (``rerun+http://127.0.0.1:9876/proxy``,
  or just the port) instead of, or as well as, a file.
* Timelines: ``frame`` (sequence) is the video frame sequence number from the frame header, the
  same number on both PCs, so their data lines up; ``sim_time`` (duration) is simulation time.
  rerun adds ``log_time`` (wall clock). Call :meth:`RunLog.set_frame` once per frame.

Bounded size and cost
---------------------
Frames are sampled, not all logged: camera JPEGs on the first frame of every block of
``image_every_n`` frame numbers (robust to dropped frames, and the same frames on both PCs);
marks drawn over an image are logged exactly when that image was; bar charts (ACSD, neighbours)
every ``chart_every_n`` and the Q table every ``q_table_every_n`` frames. Scalars and vehicle
poses are kept for every frame but buffered and sent in columns (``send_columns``), about ten
times cheaper per value than one ``log`` call each. A disabled :class:`RunLog` returns from every
method after one attribute test. Measured with ``bench/runlog.py`` (defaults: image_every_n=10,
chart_every_n=20, q_table_every_n=500; both sides' 320x240 JPEGs of 11.8 KB, 8 + 3 scalars, pose,
12 marks, ACSD of 16, 5 neighbours, 200x11 Q table per action; 2 shared cores)::

     actions img/n  jpeg B      MB  MB/10k us/act sys us/act sim us/act off
       10000    10   11817  27.646   27.65      122.3       39.4       2.16
        2000     1   11817  48.127  240.63      317.6      151.5       1.38

So about 28 MB per 10,000 actions, 85 % of it the two sides' JPEGs (2 x 1000 x 11.8 KB); the
file grows linearly with actions and the size scales with 1 / image_every_n. Logging costs about
0.12 ms per action on the system side (half of it the two bar charts, rerun's tensor
conversion is slow: raise ``chart_every_n`` to cut it), 0.04 ms on the simulator side.
Memory stays bounded too: the column buffers hold at most ``batch_rows`` rows or
``batch_period_s`` of data per entity, rerun's batcher flushes every 200 ms / 1 MiB to the sink,
and only the rrd footer's chunk index (a few hundred bytes per chunk) grows with the run.

Analytics
---------
rerun 0.41 reads its analytics switch from ``$XDG_CONFIG_HOME/rerun/analytics.json``
(``"analytics_enabled": false``; Linux, ``~/.config`` without ``XDG_CONFIG_HOME``) and turns
analytics off when the ``CI`` variable is set; it does not read ``RERUN_ANALYTICS`` nor a
``config.toml``. Importing this module calls :func:`disable_rerun_analytics`: unless the config
rerun would read already disables analytics, the process's ``XDG_CONFIG_HOME`` is pointed at a
private folder (``<tmp>/rlsteer-rerun-config-<uid>``) holding a disabled ``analytics.json``, and
``FORCE_RERUN_ANALYTICS`` is removed. The rerun CLI children (merge, verify) also get ``CI=1``.
Nothing is written into the user's own config. (On macOS and Windows rerun does not use
``XDG_CONFIG_HOME``; run ``rerun analytics disable`` or set ``CI=1`` there.)
"""

from __future__ import annotations

import argparse
import contextlib
import json
import logging
import math
import os
import stat
import subprocess
import sys
import tempfile
import threading
import time
import uuid
import warnings
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field, fields
from pathlib import Path
from types import TracebackType
from typing import Any, Final, Literal
from urllib.parse import urlsplit

import numpy as np
from numpy.typing import ArrayLike, NDArray

from bridge.errors import LinkConfigError, RunLogError

_logger = logging.getLogger(__name__)

ANALYTICS_FILE: Final = "analytics.json"
"""The file rerun reads its analytics switch from, under ``<config dir>/rerun/``."""


def rerun_analytics_config_path(env: Mapping[str, str] | None = None) -> Path:
    """The analytics config rerun would read under ``env`` (Linux rules of the ``directories`` crate)."""
    env = os.environ if env is None else env
    xdg = env.get("XDG_CONFIG_HOME", "")
    base = Path(xdg) if xdg and Path(xdg).is_absolute() else Path.home() / ".config"
    return base / "rerun" / ANALYTICS_FILE


def _disables_analytics(path: Path) -> bool:
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return False
    return isinstance(data, dict) and data.get("analytics_enabled") is False


def _private_config_home() -> Path:
    """``<tmp>/rlsteer-rerun-config-<uid>``, or a fresh private folder if that one is not ours."""
    uid = os.getuid() if hasattr(os, "getuid") else 0
    home = Path(tempfile.gettempdir()) / f"rlsteer-rerun-config-{uid}"
    try:
        home.mkdir(mode=0o700, exist_ok=True)
        st = home.lstat()
        if stat.S_ISDIR(st.st_mode) and (not hasattr(os, "getuid") or st.st_uid == uid):
            return home
    except OSError:
        pass
    return Path(tempfile.mkdtemp(prefix="rlsteer-rerun-config-"))


def disable_rerun_analytics() -> Path:
    """Make sure rerun's analytics are off for this process and its children; idempotent.

    Returns the analytics config rerun will read. See the module docstring for the rules.
    """
    os.environ.pop("FORCE_RERUN_ANALYTICS", None)
    current = rerun_analytics_config_path()
    if _disables_analytics(current):
        return current
    home = _private_config_home()
    config = home / "rerun" / ANALYTICS_FILE
    if not _disables_analytics(config):
        config.parent.mkdir(parents=True, exist_ok=True)
        body = {
            "analytics_enabled": False,
            "analytics_id": "rlsteer-analytics-disabled",
            "metadata": {},
            "config_file_path": str(config),
            "data_dir_path": str(home / "rerun" / "analytics-data"),
        }
        tmp = config.with_name(f".{ANALYTICS_FILE}.{os.getpid()}.tmp")
        tmp.write_text(json.dumps(body), encoding="utf-8")
        os.replace(tmp, config)
    os.environ["XDG_CONFIG_HOME"] = str(home)
    return config


# Before rerun is imported: the SDK's native side reads the switch lazily, but be first anyway.
disable_rerun_analytics()

import rerun as rr  # noqa: E402
import rerun.blueprint as rrb  # noqa: E402
from rerun.chunk import RrdReader  # noqa: E402

APPLICATION_ID: Final = "rlsteer"
TIMELINE_FRAME: Final = "frame"
TIMELINE_SIM: Final = "sim_time"
ROLES: Final = ("system", "simulator")
Role = Literal["system", "simulator"]
TEXT_LEVELS: Final = ("CRITICAL", "ERROR", "WARN", "INFO", "DEBUG", "TRACE")
_LEVEL_ALIASES: Final = {"WARNING": "WARN", "FATAL": "CRITICAL", "ERR": "ERROR"}
_URL_SCHEMES: Final = ("rerun", "rerun+http", "rerun+https")
CLI_TIMEOUT_S: Final = 120.0
"""Upper bound for one ``rerun rrd`` subprocess (merge or verify)."""


class Entities:
    """The entity paths both processes log to, and the :func:`blueprint` lays out.

    Who logs what: ``simulator`` = simulator-pc, ``system`` = system-pc.
    """

    CAMERA_RAW: Final = "camera/raw"
    """simulator: the rendered frame before the analog noise (JPEG)."""
    CAMERA_NOISY: Final = "camera/noisy"
    """system: the frame as received (JPEG)."""
    MARKS: Final = "camera/noisy/marks"
    """system: detected road marks, pixel coordinates drawn over :attr:`CAMERA_NOISY`."""
    ACSD: Final = "perception/acsd"
    """system: the ACSD vector (bar chart)."""
    NEIGHBOURS: Final = "situation/neighbours"
    """system: k nearest stored situations, distance per situation id (bar chart)."""
    SITUATION: Final = "learning/situation"
    """system: id of the matched situation (the state s)."""
    ACTION: Final = "learning/action"
    """system: the action index 0..10 (0 = sharp left)."""
    REWARD: Final = "learning/reward"
    TD_ERROR: Final = "learning/td_error"
    Q_TABLE: Final = "learning/q_table"
    """system: Q(s, a) as a (situations x actions) tensor; visit counts under ``.../counts``."""
    SMOOTHNESS: Final = "driving/smoothness"
    LATERAL_ERROR: Final = "driving/lateral_error_m"
    """simulator: ground truth lateral offset d [m], positive = left of the centreline."""
    STEER: Final = "driving/steer_rad"
    """simulator: steering angle applied by the EPS [rad], positive = left."""
    LATENCY: Final = "latency"
    """prefix for per-stage latencies, e.g. ``latency/frame_to_command_ms``."""
    ROAD: Final = "map/road"
    """simulator: static road centreline and edges (world metres)."""
    VEHICLE: Final = "map/vehicle"
    """simulator: the vehicle pose on the map."""
    CAN_LOG: Final = "log/can"
    """both: CAN traffic worth a line (rejects, watchdog)."""
    FAULTS: Final = "log/faults"
    """both: faults, restarts, corrupt frames."""


def new_recording_id() -> str:
    """A fresh recording id (UUIDv4) for one run, shared by both processes."""
    return str(uuid.uuid4())


def part_path(run_path: str | Path, role: Role) -> Path:
    """The part file one process writes for run ``<run>.rrd``: ``<run>.<role>.rrd``."""
    if role not in ROLES:
        raise LinkConfigError(f"run log role must be one of {ROLES}, got {role!r}")
    run = Path(run_path)
    return run.with_name(f"{run.stem if run.suffix == '.rrd' else run.name}.{role}.rrd")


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


@dataclass(frozen=True)
class RunLogConfig:
    """Where and how densely one process logs its part of a run.

    ``save_path``: this process's part file (``.rrd``), see :func:`part_path`; its folder must
    exist. ``connect_url``: a live viewer's gRPC proxy. With neither, or ``enabled=False``, the
    :class:`RunLog` is a no-op. ``*_every_n`` are in frames (see the module docstring);
    ``batch_rows`` / ``batch_period_s`` bound how long scalars wait in the column buffer;
    ``flush_timeout_s`` bounds closing (an unreachable viewer). ``role`` (``system`` or
    ``simulator``, optional) says which side writes this part; it names the part in errors.
    """

    save_path: Path | None = None
    connect_url: str | None = None
    recording_id: str = field(default_factory=new_recording_id)
    application_id: str = APPLICATION_ID
    image_every_n: int = 10
    chart_every_n: int = 20
    q_table_every_n: int = 500
    batch_rows: int = 256
    batch_period_s: float = 0.25
    flush_timeout_s: float = 10.0
    enabled: bool = True
    role: Role | None = None

    def __post_init__(self) -> None:
        if self.role is not None and self.role not in ROLES:
            raise LinkConfigError(f"role: must be one of {ROLES} or unset, got {self.role!r}")
        if self.save_path is not None:
            path = Path(self.save_path)
            if path.suffix != ".rrd":
                raise LinkConfigError(f"save_path: must end in .rrd, got {str(path)!r}")
            object.__setattr__(self, "save_path", path)
        if self.connect_url is not None:
            object.__setattr__(self, "connect_url", normalize_connect_url(str(self.connect_url)))
        for name in ("recording_id", "application_id"):
            value = getattr(self, name)
            if not isinstance(value, str) or not value.strip() or len(value) > 128:
                raise LinkConfigError(f"{name}: must be a non-empty string of <= 128 chars, got {value!r}")
            if any(c.isspace() for c in value):
                raise LinkConfigError(f"{name}: must not contain whitespace, got {value!r}")
        for name in ("image_every_n", "chart_every_n", "q_table_every_n", "batch_rows"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise LinkConfigError(f"{name}: must be an integer >= 1, got {value!r}")
        for name in ("batch_period_s", "flush_timeout_s"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not (
                math.isfinite(value) and value > 0
            ):
                raise LinkConfigError(f"{name}: must be a finite number > 0, got {value!r}")
        if not isinstance(self.enabled, bool):
            raise LinkConfigError(f"enabled: must be true or false, got {self.enabled!r}")

    @property
    def active(self) -> bool:
        """Whether anything will be logged: enabled and at least one sink."""
        return self.enabled and (self.save_path is not None or self.connect_url is not None)

    @classmethod
    def from_mapping(cls, data: Mapping[str, Any]) -> RunLogConfig:
        """From a TOML table / dict; unknown keys and wrong types are errors naming the field."""
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(data) - known)
        if unknown:
            raise LinkConfigError(f"run log config: unknown field(s) {unknown}; known: {sorted(known)}")
        kwargs: dict[str, Any] = dict(data)
        for name in ("save_path", "connect_url"):
            if name in kwargs and kwargs[name] is not None and not isinstance(kwargs[name], (str, Path)):
                raise LinkConfigError(f"{name}: must be a string, got {kwargs[name]!r}")
        if kwargs.get("save_path") == "":
            kwargs["save_path"] = None
        if kwargs.get("connect_url") == "":
            kwargs["connect_url"] = None
        return cls(**kwargs)

    @staticmethod
    def add_arguments(parser: argparse.ArgumentParser) -> None:
        """Add ``--rerun-save``, ``--rerun-connect``, ``--rerun-recording-id``, ... to a CLI."""
        group = parser.add_argument_group("rerun run log")
        group.add_argument("--rerun-save", metavar="PATH.rrd", type=Path, default=None,
                           help="write this process's part of the run to PATH.rrd")
        group.add_argument("--rerun-connect", metavar="URL|PORT", default=None,
                           help="stream into a live viewer, e.g. rerun+http://127.0.0.1:9876/proxy")
        group.add_argument("--rerun-recording-id", metavar="ID", default=None,
                           help="recording id shared by both PCs (default: a fresh one)")
        group.add_argument("--rerun-image-every", metavar="N", type=int, default=10,
                           help="log every N-th camera frame (default 10)")
        group.add_argument("--rerun-chart-every", metavar="N", type=int, default=20,
                           help="log the ACSD and neighbour bar charts every N frames (default 20)")
        group.add_argument("--rerun-q-every", metavar="N", type=int, default=500,
                           help="log the Q table every N frames (default 500)")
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


class _Columns:
    """Rows of one buffered entity, sent as columns (one ``send_columns`` call per batch)."""

    __slots__ = ("kind", "has_sim", "seq", "sim_ns", "log_ns", "values")

    def __init__(self, kind: str, has_sim: bool) -> None:
        self.kind = kind
        self.has_sim = has_sim
        self.seq: list[int] = []
        self.sim_ns: list[int] = []
        self.log_ns: list[int] = []
        self.values: list[Any] = []


def _check_writable(path: Path, role: str | None) -> None:
    what = f"{role} run log" if role else "run log"
    if not path.parent.is_dir():
        raise RunLogError(f"{what} {path}: folder {path.parent} does not exist")
    if path.is_dir():
        raise RunLogError(f"{what} {path}: is a folder")
    try:
        with open(path, "wb"):
            pass
    except OSError as exc:
        raise RunLogError(f"{what} {path}: cannot be written ({exc.strerror or exc})") from exc


class RunLog:
    """One process's rerun logging of a run; a context manager, closing twice is safe.

    The per-frame methods never raise for bad data: a value that cannot be logged is counted in
    :attr:`stats` (``rejected``) and skipped, so logging cannot stop the loop. Call
    :meth:`set_frame` first in every frame, :meth:`jpeg` before :meth:`marks`. Methods may be
    called from several threads; the frame time is applied to each thread.

    Raises :class:`~bridge.errors.RunLogError` when the part file cannot be written.
    """

    def __init__(self, config: RunLogConfig) -> None:
        self.config = config
        self._rec: rr.RecordingStream | None = None
        self._closed = False
        self.close_error: str | None = None
        """The last flush/close failure of a sink (e.g. an unreachable viewer); None if none."""
        self.stats: dict[str, int] = {
            "frames": 0, "rows": 0, "images": 0, "images_skipped": 0, "marks_skipped": 0,
            "charts_skipped": 0,
            "q_tables": 0, "texts": 0, "rejected": 0,
        }
        self._time: tuple[int, int | None, int | None] = (0, None, None)  # generation, seq, sim ns
        self._tls = threading.local()
        self._lock = threading.Lock()
        self._columns: dict[tuple[str, str, bool], _Columns] = {}
        self._last_batch = time.monotonic()
        self._blocks: dict[str, int] = {}
        self._calls: dict[str, int] = {}
        self._images: dict[str, tuple[int | None, bool]] = {}  # entity -> (frame key, logged)
        self._static: set[str] = set()
        if not config.active:
            return
        disable_rerun_analytics()
        rec = rr.RecordingStream(
            config.application_id, recording_id=config.recording_id, send_properties=False
        )
        if not rr.is_enabled(recording=rec):  # RERUN=off in the environment
            _logger.warning("rerun is disabled by the RERUN environment variable: run log is off")
            return
        sinks: list[Any] = []
        if config.save_path is not None:
            _check_writable(config.save_path, config.role)
            sinks.append(rr.FileSink(config.save_path))
        if config.connect_url is not None:
            sinks.append(rr.GrpcSink(config.connect_url))
        try:
            rec.set_sinks(*sinks)
        except (RuntimeError, ValueError, OSError) as exc:
            raise RunLogError(f"run log: cannot open sink(s): {exc}") from exc
        self._rec = rec

    # -- lifecycle ---------------------------------------------------------------------------

    @property
    def active(self) -> bool:
        """Whether this run log writes anything (False when disabled or closed)."""
        return self._rec is not None

    @property
    def recording_id(self) -> str:
        return self.config.recording_id

    def __enter__(self) -> RunLog:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()

    def flush(self) -> None:
        """Send buffered columns and wait (bounded) until the sinks have the data."""
        rec = self._rec
        if rec is None:
            return
        self._send_columns()
        try:
            rec.flush(timeout_sec=self.config.flush_timeout_s)
        except RuntimeError as exc:  # e.g. an unreachable viewer
            self.close_error = str(exc)
            _logger.warning("run log flush: %s", exc)

    def close(self) -> None:
        """Flush and finalise the part file (rrd footer). Safe to call twice.

        With a ``connect_url`` whose viewer is unreachable rerun itself waits: about 6 s in
        flush and 5 s in disconnect (rerun 0.41), then drops the live data; the file is complete.
        """
        if self._closed:
            return
        self._closed = True
        rec = self._rec
        if rec is None:
            return
        try:
            self.flush()
        finally:
            self._rec = None
            try:
                rec.disconnect()
            except RuntimeError as exc:
                self.close_error = str(exc)
                _logger.warning("run log close: %s", exc)

    def send_blueprint(self, layout: rrb.Blueprint | None = None) -> None:
        """Send the view layout (default :func:`blueprint`); the system side does this once."""
        rec = self._rec
        if rec is None:
            return
        rec.send_blueprint(layout if layout is not None else blueprint())

    # -- time --------------------------------------------------------------------------------

    def set_frame(self, seq: int, sim_time_s: float | None = None) -> None:
        """Set the ``frame`` (and ``sim_time``) timeline for everything logged next."""
        if self._rec is None:
            return
        sim_ns = None
        if sim_time_s is not None and math.isfinite(sim_time_s):
            sim_ns = int(round(sim_time_s * 1e9))
        self._time = (self._time[0] + 1, int(seq), sim_ns)
        self.stats["frames"] += 1
        self._apply_time(self._rec)
        if time.monotonic() - self._last_batch >= self.config.batch_period_s:
            self._send_columns()

    def _apply_time(self, rec: rr.RecordingStream) -> None:
        gen, seq, sim_ns = self._time
        tls = self._tls
        if getattr(tls, "gen", -1) == gen:
            return
        tls.gen = gen
        if seq is None:
            return
        rec.set_time(TIMELINE_FRAME, sequence=seq)
        if sim_ns is None:
            rec.disable_timeline(TIMELINE_SIM)
        else:
            rec.set_time(TIMELINE_SIM, duration=np.timedelta64(sim_ns, "ns"))

    def _key(self, entity: str) -> int:
        seq = self._time[1]
        if seq is not None:
            return seq
        n = self._calls.get(entity, -1) + 1
        self._calls[entity] = n
        return n

    def _due(self, entity: str, every_n: int) -> bool:
        block = self._key(entity) // every_n
        if self._blocks.get(entity) == block:
            return False
        self._blocks[entity] = block
        return True

    def _reject(self, what: str, entity: str, why: object) -> None:
        self.stats["rejected"] += 1
        if self.stats["rejected"] <= 3:
            _logger.warning("run log: %s %s rejected: %s", what, entity, why)

    def _log(self, entity: str, *parts: Any, static: bool = False) -> None:
        rec = self._rec
        if rec is None:
            return
        self._apply_time(rec)
        rec.log(entity, *parts, static=static)
        self.stats["rows"] += 1

    # -- buffered per-frame values -------------------------------------------------------------

    def _buffer(self, kind: str, entity: str, value: Any) -> None:
        _, seq, sim_ns = self._time
        key = (kind, entity, sim_ns is not None)
        with self._lock:
            cols = self._columns.get(key)
            if cols is None:
                cols = self._columns[key] = _Columns(kind, sim_ns is not None)
            cols.seq.append(seq if seq is not None else 0)
            if sim_ns is not None:
                cols.sim_ns.append(sim_ns)
            cols.log_ns.append(time.time_ns())
            cols.values.append(value)
            full = len(cols.values) >= self.config.batch_rows
        if full:
            self._send_columns(key)

    def _send_columns(self, only: tuple[str, str, bool] | None = None) -> None:
        rec = self._rec
        if rec is None:
            return
        with self._lock:
            keys = [only] if only is not None else list(self._columns)
            batches = [(k, self._columns.pop(k)) for k in keys if k in self._columns]
            self._last_batch = time.monotonic()
        for (_, entity, _), cols in batches:
            indexes = [
                rr.TimeColumn(TIMELINE_FRAME, sequence=np.asarray(cols.seq, dtype=np.int64)),
                rr.TimeColumn("log_time", timestamp=np.asarray(cols.log_ns, dtype="datetime64[ns]")),
            ]
            if cols.has_sim:
                indexes.append(
                    rr.TimeColumn(TIMELINE_SIM, duration=np.asarray(cols.sim_ns, dtype="timedelta64[ns]"))
                )
            if cols.kind == "scalar":
                columns: Any = rr.Scalars.columns(scalars=np.asarray(cols.values, dtype=np.float64))
            else:  # pose rows (x, y, yaw, arrow length): drawn y-up, see vehicle_pose()
                pose = np.asarray(cols.values, dtype=np.float64).reshape(-1, 4)
                pos = np.column_stack([pose[:, 0], -pose[:, 1]])
                vec = pose[:, 3:4] * np.column_stack([np.cos(pose[:, 2]), -np.sin(pose[:, 2])])
                columns = [
                    *rr.Points2D.columns(positions=pos),
                    *rr.Arrows2D.columns(origins=pos, vectors=vec),
                ]
            rec.send_columns(entity, indexes=indexes, columns=columns)
            self.stats["rows"] += len(cols.values)

    # -- what is logged ----------------------------------------------------------------------

    def scalar(self, entity: str, value: float) -> None:
        """One value of a time series (``Scalars``), e.g. ``Entities.REWARD``."""
        if self._rec is None:
            return
        try:
            v = float(value)
        except (TypeError, ValueError) as exc:
            self._reject("scalar", entity, exc)
            return
        if self._time[1] is None:  # no frame yet: no column index to buffer under
            self._log(entity, rr.Scalars(v))
        else:
            self._buffer("scalar", entity, v)

    def scalars(self, mapping: Mapping[str, float], prefix: str = "") -> None:
        """Several series at once: ``prefix/name`` for each item (e.g. per-stage latencies)."""
        if self._rec is None:
            return
        base = prefix.rstrip("/")
        for name, value in mapping.items():
            self.scalar(f"{base}/{name}" if base else name, value)

    def jpeg(self, entity: str, jpeg: bytes) -> bool:
        """A camera frame as JPEG bytes (``EncodedImage``), rate-limited; True if logged."""
        if self._rec is None:
            return False
        key = self._time[1]
        if not isinstance(jpeg, (bytes, bytearray, memoryview)) or bytes(jpeg[:2]) != b"\xff\xd8":
            self._images[entity] = (key, False)
            self._reject("jpeg", entity, "not JPEG bytes (no SOI marker)")
            return False
        if not self._due(entity, self.config.image_every_n):
            self._images[entity] = (key, False)
            self.stats["images_skipped"] += 1
            return False
        self._images[entity] = (key, True)
        self._log(entity, rr.EncodedImage(contents=bytes(jpeg), media_type="image/jpeg"))
        self.stats["images"] += 1
        return True

    def _overlay_due(self, entity: str) -> bool:
        parts = entity.strip("/").split("/")
        for i in range(len(parts) - 1, 0, -1):
            image = self._images.get("/".join(parts[:i]))
            if image is not None:
                key, logged = image
                return logged and key == self._time[1]
        return self._due(entity, self.config.image_every_n)

    def marks(self, entity: str, points_xy: ArrayLike, colors: ArrayLike | None = None,
              radius_px: float = 2.0) -> bool:
        """Road marks in pixel coordinates (``Points2D``) under a camera entity.

        Logged exactly when the camera image above ``entity`` was logged in this frame (so the
        marks match the picture); an empty array clears them. True if logged.
        """
        if self._rec is None:
            return False
        if not self._overlay_due(entity):
            self.stats["marks_skipped"] += 1
            return False
        try:
            pts = np.asarray(points_xy, dtype=np.float32)
            if pts.size == 0:
                pts = pts.reshape(0, 2)
            if pts.ndim != 2 or pts.shape[1] != 2:
                raise ValueError(f"points_xy must be (N, 2), got shape {pts.shape}")
            pts = pts[np.isfinite(pts).all(axis=1)]
            cols = None if colors is None else np.asarray(colors)
        except (TypeError, ValueError) as exc:
            self._reject("marks", entity, exc)
            return False
        self._log(entity, rr.Points2D(pts, colors=cols, radii=radius_px))
        return True

    def vector(self, entity: str, values: ArrayLike) -> bool:
        """A vector as a bar chart (``BarChart``), e.g. the ACSD; every ``chart_every_n``."""
        if self._rec is None:
            return False
        if not self._due(entity, self.config.chart_every_n):
            self.stats["charts_skipped"] += 1
            return False
        try:
            v = np.asarray(values, dtype=np.float32).reshape(-1)
        except (TypeError, ValueError) as exc:
            self._reject("vector", entity, exc)
            return False
        self._log(entity, rr.BarChart(v))
        return True

    def neighbours(self, entity: str, ids: ArrayLike, distances: ArrayLike) -> bool:
        """The matched situation's k nearest neighbours: distance over situation id (bar chart)."""
        if self._rec is None:
            return False
        if not self._due(entity, self.config.chart_every_n):
            self.stats["charts_skipped"] += 1
            return False
        try:
            i = np.asarray(ids, dtype=np.float64).reshape(-1)
            d = np.asarray(distances, dtype=np.float32).reshape(-1)
            if i.shape != d.shape:
                raise ValueError(f"{i.size} ids but {d.size} distances")
        except (TypeError, ValueError) as exc:
            self._reject("neighbours", entity, exc)
            return False
        self._log(entity, rr.BarChart(d, abscissa=i))
        return True

    def q_table(self, entity: str, q: ArrayLike, counts: ArrayLike | None = None) -> bool:
        """Q(s, a) as a (situations x actions) tensor, every ``q_table_every_n`` frames.

        ``counts`` (visit counts, same shape) goes to ``<entity>/counts``. True if logged.
        """
        if self._rec is None:
            return False
        if not self._due(entity, self.config.q_table_every_n):
            return False
        try:
            qa = np.asarray(q, dtype=np.float32)
            if qa.ndim != 2:
                raise ValueError(f"q must be 2-D (situations x actions), got shape {qa.shape}")
            ca = None
            if counts is not None:
                ca = np.asarray(counts)
                if ca.shape != qa.shape:
                    raise ValueError(f"counts shape {ca.shape} != q shape {qa.shape}")
                ca = ca.astype(np.uint32, copy=False)
        except (TypeError, ValueError) as exc:
            self._reject("q_table", entity, exc)
            return False
        names = ("situation", "action")
        self._log(entity, rr.Tensor(qa, dim_names=names))
        if ca is not None:
            self._log(f"{entity.rstrip('/')}/counts", rr.Tensor(ca, dim_names=names))
        self.stats["q_tables"] += 1
        return True

    def road_map(self, entity: str, xy: ArrayLike, half_width_m: float | None = None) -> bool:
        """The road as static line strips (world metres, drawn y-up), logged once per entity.

        ``xy``: the centreline, shape (N, 2); with ``half_width_m`` the two edges are added
        (offset along the polyline normals). Or several strips, shape (K, N, 2), centre first.
        Returns False when this entity was logged before (or on bad input).
        """
        if self._rec is None or entity in self._static:
            return False
        try:
            arr = np.asarray(xy, dtype=np.float64)
            if arr.ndim == 2:
                arr = arr[None]
            if arr.ndim != 3 or arr.shape[2] != 2 or arr.shape[1] < 2:
                raise ValueError(f"xy must be (N, 2) or (K, N, 2) with N >= 2, got {np.shape(xy)}")
            strips = [s for s in arr]
            if half_width_m is not None:
                strips += list(road_edges(arr[0], float(half_width_m)))
        except (TypeError, ValueError) as exc:
            self._reject("road_map", entity, exc)
            return False
        flipped = [np.column_stack([s[:, 0], -s[:, 1]]) for s in strips]
        colors = [(230, 230, 230)] + [(120, 120, 120)] * (len(flipped) - 1)
        self._log(entity, rr.LineStrips2D(flipped, colors=colors, radii=0.15), static=True)
        self._static.add(entity)
        return True

    def vehicle_pose(self, entity: str, x: float, y: float, yaw: float, arrow_m: float = 3.0) -> None:
        """The vehicle on the map: a point and a heading arrow (world metres, yaw [rad] CCW).

        Buffered like scalars; drawn y-up (y negated) to match :meth:`road_map`.
        """
        if self._rec is None:
            return
        try:
            row = (float(x), float(y), float(yaw), float(arrow_m))
        except (TypeError, ValueError) as exc:
            self._reject("vehicle_pose", entity, exc)
            return
        if self._time[1] is None:
            pos = [[row[0], -row[1]]]
            vec = [[row[3] * math.cos(row[2]), -row[3] * math.sin(row[2])]]
            self._log(entity, rr.Points2D(pos), rr.Arrows2D(origins=pos, vectors=vec))
        else:
            self._buffer("pose", entity, row)

    def text(self, entity: str, message: str, level: str = "INFO") -> None:
        """A line in a text log (``TextLog``): CAN rejects, watchdog, faults. Never rate-limited."""
        if self._rec is None:
            return
        lvl = str(level).upper()
        lvl = _LEVEL_ALIASES.get(lvl, lvl)
        if lvl not in TEXT_LEVELS:
            self._reject("text", entity, f"unknown level {level!r}; use one of {TEXT_LEVELS}")
            lvl = "INFO"
        self._log(entity, rr.TextLog(str(message), level=lvl))
        self.stats["texts"] += 1


def road_edges(centre_xy: NDArray[np.float64], half_width_m: float) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Left and right road edges: the centreline offset by ``half_width_m`` along its normals."""
    c = np.asarray(centre_xy, dtype=np.float64)
    tangent = np.gradient(c, axis=0)
    norm = np.linalg.norm(tangent, axis=1, keepdims=True)
    tangent = tangent / np.where(norm > 0, norm, 1.0)
    left_normal = np.column_stack([-tangent[:, 1], tangent[:, 0]])  # CCW of the heading
    return c + half_width_m * left_normal, c - half_width_m * left_normal


def blueprint() -> rrb.Blueprint:
    """The view layout of a run: camera + marks, map, time series, Q table, text log.

    Sent by the system side (:meth:`RunLog.send_blueprint`); stored in the merged ``.rrd``.
    """
    e = Entities
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Vertical(
                rrb.Spatial2DView(name="camera: noisy frame + marks", origin=e.CAMERA_NOISY),
                rrb.Spatial2DView(name="camera: rendered", origin=e.CAMERA_RAW),
                rrb.BarChartView(name="ACSD", origin=e.ACSD),
                row_shares=[3, 2, 1],
            ),
            rrb.Vertical(
                rrb.Spatial2DView(name="map", origin="map"),
                rrb.Tabs(
                    rrb.TensorView(name="Q table", origin=e.Q_TABLE, contents="$origin"),
                    rrb.TensorView(name="visit counts", origin=f"{e.Q_TABLE}/counts"),
                    rrb.BarChartView(name="neighbours", origin=e.NEIGHBOURS),
                ),
                row_shares=[3, 2],
            ),
            rrb.Vertical(
                rrb.TimeSeriesView(
                    name="learning: reward, TDerr, action",
                    origin="learning",
                    contents=[f"+ {e.REWARD}", f"+ {e.TD_ERROR}", f"+ {e.ACTION}"],
                ),
                rrb.TimeSeriesView(name="driving: Smoothness, lateral error, steering", origin="driving"),
                rrb.TimeSeriesView(name="latency [ms]", origin=e.LATENCY),
                rrb.TextLogView(name="CAN and faults", origin="log"),
            ),
            column_shares=[3, 2, 3],
        ),
        collapse_panels=True,
    )


# -- after the run: merge, verify, read back -------------------------------------------------


def rerun_cli() -> list[str]:
    """The command that runs the installed rerun CLI (its binary inside ``rerun_cli``)."""
    try:
        import rerun_cli as _cli
    except ImportError:
        pass
    else:
        exe = Path(_cli.__file__).with_name("rerun" + (".exe" if sys.platform == "win32" else ""))
        if exe.is_file() and os.access(exe, os.X_OK):
            return [str(exe)]
    return [sys.executable, "-m", "rerun_cli"]


def rerun_cli_env() -> dict[str, str]:
    """Environment for rerun CLI children: analytics off twice over (config and ``CI``)."""
    disable_rerun_analytics()
    env = dict(os.environ)
    env.pop("FORCE_RERUN_ANALYTICS", None)
    env["CI"] = "1"
    env.setdefault("RUST_LOG", "warn")
    return env


def _run_cli(args: Sequence[str], timeout_s: float) -> subprocess.CompletedProcess[str]:
    cmd = [*rerun_cli(), *args]
    try:
        return subprocess.run(
            cmd, capture_output=True, text=True, timeout=timeout_s, env=rerun_cli_env(),
            stdin=subprocess.DEVNULL, check=False,
        )
    except FileNotFoundError as exc:
        raise RunLogError(f"rerun CLI not found ({cmd[0]}): {exc}") from exc
    except subprocess.TimeoutExpired as exc:
        raise RunLogError(f"rerun {' '.join(args[:2])} took longer than {timeout_s:g} s") from exc


def _tail(text: str, limit: int = 2000) -> str:
    text = text.strip()
    return text if len(text) <= limit else "..." + text[-limit:]


def verify(path: str | Path, *, timeout_s: float = CLI_TIMEOUT_S) -> str:
    """Run ``rerun rrd verify`` (footers checked) on ``path``; return its output or raise."""
    p = Path(path)
    if not p.is_file():
        raise RunLogError(f"rerun rrd verify: {p} does not exist")
    done = _run_cli(["rrd", "verify", str(p)], timeout_s)
    output = _tail("\n".join(s for s in (done.stdout, done.stderr) if s.strip()))
    if done.returncode != 0:
        raise RunLogError(f"rerun rrd verify {p} failed (exit {done.returncode}): {output}")
    return output


def merge_parts(
    parts: Iterable[str | Path],
    out: str | Path,
    *,
    missing_ok: bool = False,
    check: bool = True,
    timeout_s: float = CLI_TIMEOUT_S,
) -> Path:
    """Join the processes' part files into ONE ``.rrd`` (``rerun rrd merge``), then verify it.

    Parts with the same recording id become one recording. A missing part is an error unless
    ``missing_ok`` (e.g. a process that never started); at least one part must exist. The output
    is written to a temporary name and renamed, so ``out`` is never half-written.
    """
    out_path = Path(out)
    paths = [Path(p) for p in parts]
    missing = [str(p) for p in paths if not p.is_file()]
    if missing and not missing_ok:
        raise RunLogError(f"merge: part file(s) missing: {', '.join(missing)}")
    present = [p for p in paths if p.is_file()]
    if not present:
        raise RunLogError(f"merge: no part file to merge into {out_path}")
    if out_path.suffix != ".rrd":
        raise RunLogError(f"merge: output must end in .rrd, got {out_path}")
    if not out_path.parent.is_dir():
        raise RunLogError(f"merge: folder {out_path.parent} does not exist")
    if any(p.resolve() == out_path.resolve() for p in present):
        raise RunLogError(f"merge: output {out_path} is one of the parts")
    tmp = out_path.with_name(f".{out_path.stem}.{os.getpid()}.merging.rrd")
    try:
        done = _run_cli(["rrd", "merge", *map(str, present), "-o", str(tmp)], timeout_s)
        if done.returncode != 0 or not tmp.is_file():
            raise RunLogError(
                f"rerun rrd merge into {out_path} failed (exit {done.returncode}): {_tail(done.stderr)}"
            )
        os.replace(tmp, out_path)
    finally:
        with contextlib.suppress(FileNotFoundError):
            tmp.unlink()
    if check:
        verify(out_path, timeout_s=timeout_s)
    return out_path


@dataclass(frozen=True)
class RrdSummary:
    """What an ``.rrd`` holds: stores, and rows per entity path (summed over chunks)."""

    path: Path
    size_bytes: int
    application_ids: tuple[str, ...]
    recording_ids: tuple[str, ...]
    blueprints: int
    rows: Mapping[str, int]
    """entity path (with leading ``/``) -> rows, over all recording stores."""
    components: Mapping[str, tuple[str, ...]]
    static_entities: tuple[str, ...]
    has_footer: bool
    views: tuple[tuple[str, str, str], ...] = ()
    """(kind, name, origin) of every view in the blueprint store(s), e.g. ('2D', 'map', 'map')."""

    def rows_of(self, entity: str) -> int:
        """Rows logged to ``entity`` (with or without the leading ``/``); 0 if none."""
        return self.rows.get("/" + entity.strip("/"), 0)

    def rows_under(self, prefix: str) -> int:
        """Rows logged to ``prefix`` and everything below it."""
        p = "/" + prefix.strip("/")
        return sum(n for e, n in self.rows.items() if e == p or e.startswith(p + "/"))

    def to_json(self) -> dict[str, Any]:
        return {
            "path": str(self.path), "size_bytes": self.size_bytes,
            "application_ids": list(self.application_ids), "recording_ids": list(self.recording_ids),
            "blueprints": self.blueprints, "rows": dict(self.rows),
            "static_entities": list(self.static_entities), "has_footer": self.has_footer,
            "views": [list(v) for v in self.views],
        }


def read_back(path: str | Path) -> RrdSummary:
    """Read an ``.rrd`` with rerun's :class:`RrdReader`: which entities got how many rows."""
    p = Path(path)
    if not p.is_file():
        raise RunLogError(f"read back: {p} does not exist")
    rows: dict[str, int] = {}
    comps: dict[str, set[str]] = {}
    static: set[str] = set()
    views: set[tuple[str, str, str]] = set()
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        try:
            reader = RrdReader(p)
            recordings = reader.recordings()
            blueprints = reader.blueprints()
            for store in recordings:
                for chunk in reader.stream(store=store):
                    entity = chunk.entity_path
                    rows[entity] = rows.get(entity, 0) + chunk.num_rows
                    names = chunk.to_record_batch().schema.names
                    comps.setdefault(entity, set()).update(n for n in names if ":" in n)
                    if chunk.is_static:
                        static.add(entity)
            for store in blueprints:
                for chunk in reader.stream(store=store):
                    views.update(_views_of(chunk.to_record_batch()))
        except (RuntimeError, ValueError, OSError) as exc:
            raise RunLogError(f"read back {p}: not a readable rrd file: {exc}") from exc
    no_footer = any("footer" in str(w.message).lower() for w in caught)
    return RrdSummary(
        path=p,
        size_bytes=p.stat().st_size,
        application_ids=tuple(sorted({s.application_id for s in recordings})),
        recording_ids=tuple(sorted({s.recording_id for s in recordings})),
        blueprints=len(blueprints),
        rows=dict(sorted(rows.items())),
        components={k: tuple(sorted(v)) for k, v in sorted(comps.items())},
        static_entities=tuple(sorted(static)),
        has_footer=not no_footer,
        views=tuple(sorted(views)),
    )


def _views_of(batch: Any) -> list[tuple[str, str, str]]:
    names = batch.schema.names
    cols = ("ViewBlueprint:class_identifier", "ViewBlueprint:display_name", "ViewBlueprint:space_origin")
    if not all(c in names for c in cols):
        return []
    kinds, titles, origins = (batch.column(c).to_pylist() for c in cols)
    out = []
    for kind, title, origin in zip(kinds, titles, origins, strict=True):
        if kind and origin:
            out.append((str(kind[0]), str(title[0]) if title else "", str(origin[0])))
    return out


def main(argv: list[str] | None = None) -> int:
    """``python -m bridge.runlog merge|verify|summary``: a run's rerun files after the run."""
    ap = argparse.ArgumentParser(prog="python -m bridge.runlog", description=main.__doc__)
    ap.add_argument("--json", action="store_true", help="print a JSON summary as the last line")
    ap.add_argument("--debug", action="store_true", help="show tracebacks")
    sub = ap.add_subparsers(dest="command", required=True)
    m = sub.add_parser("merge", help="merge part files into one verified .rrd")
    m.add_argument("out", type=Path)
    m.add_argument("parts", type=Path, nargs="+")
    m.add_argument("--missing-ok", action="store_true")
    v = sub.add_parser("verify", help="rerun rrd verify")
    v.add_argument("path", type=Path)
    s = sub.add_parser("summary", help="rows per entity, read with RrdReader")
    s.add_argument("path", type=Path)
    args = ap.parse_args(argv)
    try:
        if args.command == "merge":
            out = merge_parts(args.parts, args.out, missing_ok=args.missing_ok)
            summary = read_back(out)
            print(f"merged {len(args.parts)} part(s) into {out} ({summary.size_bytes / 1e6:.2f} MB)")
        elif args.command == "verify":
            print(verify(args.path))
            summary = read_back(args.path)
        else:
            summary = read_back(args.path)
            for entity, n in summary.rows.items():
                print(f"{n:8d}  {entity}")
        if args.json:
            print(json.dumps(summary.to_json()))
    except (RunLogError, LinkConfigError) as exc:
        if args.debug:
            raise
        print(f"error: {exc}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
