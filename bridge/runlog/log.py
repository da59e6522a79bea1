"""What one process logs about a run: `RunLog`, rate-limited and buffered, never raising.

Call :meth:`RunLog.set_frame` once per frame: it sets the ``frame`` timeline (the video frame
sequence number, the same on both PCs, so their data lines up) and ``sim_time``.

Bounded size and cost: frames are sampled, not all logged. Camera JPEGs on the first frame of
every block of ``image_every_n`` frame numbers (robust to dropped frames, and the same frames on
both PCs); marks drawn over an image exactly when that image was; bar charts (ACSD, neighbours)
every ``chart_every_n`` and the Q table every ``q_table_every_n`` frames. Scalars and vehicle
poses are kept for every frame but buffered and sent in columns (``send_columns``), about ten
times cheaper per value than one ``log`` call each. A disabled :class:`RunLog` returns from every
method after one attribute test. Memory stays bounded too: the column buffers hold at most
``batch_rows`` rows or ``batch_period_s`` of data per entity, rerun's batcher flushes every
200 ms / 1 MiB to the sink, and only the rrd footer's chunk index grows with the run. Size and
cost per action: ``bench/runlog.py``, figures in ``docs/decisions.md``.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections.abc import Mapping
from pathlib import Path
from types import TracebackType
from typing import Any, Final

import numpy as np
from numpy.typing import ArrayLike, NDArray

from bridge.errors import RunLogError
from bridge.runlog.analytics import disable_rerun_analytics
from bridge.runlog.blueprint import blueprint
from bridge.runlog.config import RunLogConfig
from bridge.runlog.entities import TIMELINE_FRAME, TIMELINE_SIM

disable_rerun_analytics()  # before rerun is imported

import rerun as rr  # noqa: E402
import rerun.blueprint as rrb  # noqa: E402

_logger = logging.getLogger(__name__)

TEXT_LEVELS: Final = ("CRITICAL", "ERROR", "WARN", "INFO", "DEBUG", "TRACE")
_LEVEL_ALIASES: Final = {"WARNING": "WARN", "FATAL": "CRITICAL", "ERR": "ERROR"}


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
            "frames": 0,
            "rows": 0,
            "images": 0,
            "images_skipped": 0,
            "marks_skipped": 0,
            "charts_skipped": 0,
            "q_tables": 0,
            "texts": 0,
            "rejected": 0,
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
                rr.TimeColumn(
                    "log_time", timestamp=np.asarray(cols.log_ns, dtype="datetime64[ns]")
                ),
            ]
            if cols.has_sim:
                indexes.append(
                    rr.TimeColumn(
                        TIMELINE_SIM, duration=np.asarray(cols.sim_ns, dtype="timedelta64[ns]")
                    )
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

    def marks(
        self,
        entity: str,
        points_xy: ArrayLike,
        colors: ArrayLike | None = None,
        radius_px: float = 2.0,
    ) -> bool:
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

    def vehicle_pose(
        self, entity: str, x: float, y: float, yaw: float, arrow_m: float = 3.0
    ) -> None:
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


def road_edges(
    centre_xy: NDArray[np.float64], half_width_m: float
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Left and right road edges: the centreline offset by ``half_width_m`` along its normals."""
    c = np.asarray(centre_xy, dtype=np.float64)
    tangent = np.gradient(c, axis=0)
    norm = np.linalg.norm(tangent, axis=1, keepdims=True)
    tangent = tangent / np.where(norm > 0, norm, 1.0)
    left_normal = np.column_stack([-tangent[:, 1], tangent[:, 0]])  # CCW of the heading
    return c + half_width_m * left_normal, c - half_width_m * left_normal


__all__ = ["TEXT_LEVELS", "RunLog", "road_edges"]
