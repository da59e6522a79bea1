"""The knowledge base: everything learned, in ONE crash-safe SQLite file (stdlib ``sqlite3``).

A learning run of the paper takes hours of driving (~170,000 actions), so what was learned must
survive a crash, a kill or a power cut, continue on resume, and can seed another vehicle
(transfer). One SQLite file holds it: readable with the ``sqlite3`` command-line tool, one file
to copy, and SQLite itself guards its page structure.

Crash safety: `save_knowledge` never writes into the live file. It builds a complete new
database in a temporary file in the same folder (``.<name>.<pid>.<random>.tmp``), commits,
runs ``PRAGMA integrity_check``, fsyncs it, and moves it over the old file with ``os.replace``
(atomic on POSIX), then fsyncs the folder. A kill at any moment leaves either the previous good
file or the new good file; at worst an orphaned temp file, which the next save removes once
its process is gone. A file that is not a valid rlsteer knowledge base (damaged, truncated,
foreign SQLite, not SQLite at all) is never overwritten unless ``force=True``.

Damage detection: the SQLite header is checked (magic, size against the file length,
``application_id``), ``PRAGMA quick_check`` runs, every table is checked for shape and range,
and a SHA-256 of the decoded content (``meta.content_sha256``) must match: a flipped bit inside
a stored number is caught too.

Schema (version 1)
------------------
``PRAGMA application_id = 0x524C5354`` ('RLST') and ``PRAGMA user_version = 1`` mark the file.

::

    CREATE TABLE meta (            -- one row per key, values as text
        key   TEXT PRIMARY KEY,
        value TEXT NOT NULL);
      -- format          'rlsteer-knowledge'
      -- schema_version  '1'
      -- created_utc     ISO 8601, when this knowledge base was first written
      -- updated_utc     ISO 8601, this save
      -- seed            the run's integer seed
      -- vehicle         vehicle id the knowledge was learned with (default 'ego')
      -- config          JSON: the run configuration (the agent's under "agent")
      -- metadata        JSON: run metadata (vehicle, lineage list of earlier vehicles, ...)
      -- n_states, n_actions, situation_dim   integers, the table sizes
      -- content_sha256  hex digest over the decoded content (see `content_digest`)

    CREATE TABLE situations (      -- the situation database: one row per state s
        id      INTEGER PRIMARY KEY,   -- state index 0 .. n_states-1
        acsd    BLOB NOT NULL,         -- ACSD vector: situation_dim little-endian float32
        action  INTEGER NOT NULL,      -- action stored with the situation (-1 = none)
        visits  INTEGER NOT NULL);     -- how often the situation was met

    CREATE TABLE qvalues (         -- Q(s, a) and its update count, every s x a present
        situation_id INTEGER NOT NULL REFERENCES situations(id),
        action       INTEGER NOT NULL,  -- 0 = sharp left ... n_actions-1 = sharp right
        q            REAL NOT NULL,
        count        INTEGER NOT NULL,  -- number of TD updates of this value
        PRIMARY KEY (situation_id, action)
) WITHOUT ROWID;

    CREATE TABLE arrays (          -- named numpy arrays of other components
        name  TEXT PRIMARY KEY,        -- e.g. 'marks/position_counts', 'agent/counters'
        dtype TEXT NOT NULL,           -- numpy dtype string with byte order, e.g. '<f4'
        shape TEXT NOT NULL,           -- JSON list, e.g. '[11, 64]'
        data  BLOB NOT NULL);          -- C-order raw bytes

    CREATE TABLE history (         -- learning curves: TDerr(t), Smoothness(t), ...
        series TEXT NOT NULL,          -- e.g. 'tderr', 'smoothness'
        idx    INTEGER NOT NULL,       -- 0, 1, 2, ... within the series
        step   INTEGER NOT NULL,       -- action index t
        value  REAL,                   -- NULL = NaN
        PRIMARY KEY (series, idx)) WITHOUT ROWID;

Example: ``sqlite3 kb.db "SELECT action, q, count FROM qvalues WHERE situation_id = 3"``.
"""

from __future__ import annotations

import contextlib
import datetime as _dt
import hashlib
import itertools
import json
import math
import os
import signal
import sqlite3
import sys
import tempfile
import threading
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field, replace
from pathlib import Path
from types import FrameType
from typing import Any

import numpy as np

from system_pc.errors import KnowledgeError
from system_pc.learning.agent import AGENT_COUNTERS, Agent, AgentConfig
from system_pc.learning.smoothness import SmoothnessTracker

FORMAT = "rlsteer-knowledge"
SCHEMA_VERSION = 1
APPLICATION_ID = 0x524C5354  # 'RLST'
SQLITE_MAGIC = b"SQLite format 3\x00"
DEFAULT_VEHICLE = "ego"

_SCHEMA = """
CREATE TABLE meta (  -- rlsteer knowledge base, see system_pc/learning/knowledge.py
    key TEXT PRIMARY KEY,  -- format, schema_version, created_utc, updated_utc, seed, vehicle,
                           -- config (JSON), metadata (JSON), n_states, n_actions,
                           -- situation_dim, content_sha256
    value TEXT NOT NULL
);
CREATE TABLE situations (  -- one row per state s
    id INTEGER PRIMARY KEY,  -- state index 0 .. n_states-1
    acsd BLOB NOT NULL,  -- ACSD vector, situation_dim little-endian float32
    action INTEGER NOT NULL,  -- action stored with the situation, -1 = none
    visits INTEGER NOT NULL  -- how often the situation was met
);
CREATE TABLE qvalues (  -- Q(s, a) for every situation x action
    situation_id INTEGER NOT NULL REFERENCES situations(id),
    action INTEGER NOT NULL,  -- 0 = sharp left ... n_actions-1 = sharp right
    q REAL NOT NULL,
    count INTEGER NOT NULL,  -- number of TD updates of this value
    PRIMARY KEY (situation_id, action)
) WITHOUT ROWID;
CREATE TABLE arrays (  -- named numpy arrays of other components
    name TEXT PRIMARY KEY,  -- e.g. marks/position_counts, agent/counters
    dtype TEXT NOT NULL,  -- numpy dtype string with byte order, e.g. <f4
    shape TEXT NOT NULL,  -- JSON list, e.g. [11, 64]
    data BLOB NOT NULL  -- C-order raw bytes
);
CREATE TABLE history (  -- learning curves: tderr, smoothness, ...
    series TEXT NOT NULL,
    idx INTEGER NOT NULL,  -- 0, 1, 2, ... within the series
    step INTEGER NOT NULL,  -- action index t
    value REAL,  -- NULL = NaN
    PRIMARY KEY (series, idx)
) WITHOUT ROWID;
"""
_TABLES = ("arrays", "history", "meta", "qvalues", "situations")
_ARRAY_KINDS = "biufc"


def _now_utc() -> str:
    return _dt.datetime.now(_dt.UTC).isoformat(timespec="milliseconds")


def _json(obj: Any, what: str) -> str:
    try:
        return json.dumps(obj, sort_keys=True, separators=(",", ":"), allow_nan=False)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{what} must be JSON-serialisable: {exc}") from exc


# --------------------------------------------------------------------------------------------
# Snapshot


@dataclass(frozen=True, eq=False)
class KnowledgeSnapshot:
    """Everything a knowledge base holds, as numpy arrays and plain dicts.

    - ``q``: float64 (n_states, n_actions), finite; ``counts``: int64, same shape, >= 0.
    - ``situations``: float32 (n_states, dim) ACSD vectors; empty default = no vectors (dim 0).
    - ``situation_actions``: int16 (n_states,), the action stored with each situation
      (empty default = -1 everywhere).
    - ``arrays``: named numeric arrays of other components (mark-position statistics, ...).
    - ``config``: JSON-ready run configuration; ``seed``: the run seed.
    - ``metadata``: JSON-ready run metadata; ``vehicle`` and ``lineage`` live here.
    - ``history``: name -> float64 (n, 2) of (action index, value), e.g. 'tderr', 'smoothness'.
    - ``visits``: int64 (n_states,) situation visits (empty default = row sums of counts).
    - ``created_utc``/``updated_utc``: set by `load_knowledge`; `save_knowledge` keeps
      ``created_utc`` (or the replaced file's) and stamps a new ``updated_utc``.

    Arrays are copied and coerced on construction; invalid contents raise ValueError.
    """

    q: np.ndarray
    counts: np.ndarray
    situations: np.ndarray = field(default_factory=lambda: np.zeros((0, 0), np.float32))
    situation_actions: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int16))
    arrays: Mapping[str, np.ndarray] = field(default_factory=dict)
    config: Mapping[str, Any] = field(default_factory=dict)
    seed: int = 0
    metadata: Mapping[str, Any] = field(default_factory=dict)
    history: Mapping[str, np.ndarray] = field(default_factory=dict)
    visits: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    created_utc: str | None = None
    updated_utc: str | None = None

    def __post_init__(self) -> None:
        put = object.__setattr__
        q = np.array(self.q, dtype=np.float64)
        if q.ndim != 2 or q.shape[1] < 1:
            raise ValueError(f"q must have shape (n_states, n_actions), got {q.shape}")
        if not np.all(np.isfinite(q)):
            raise ValueError("q contains non-finite values")
        counts = np.asarray(self.counts)
        if counts.shape != q.shape:
            raise ValueError(f"counts shape {counts.shape} differs from q shape {q.shape}")
        if counts.size and (not np.issubdtype(counts.dtype, np.integer) or counts.min() < 0):
            raise ValueError("counts must be non-negative integers")
        n = q.shape[0]
        situations = np.array(self.situations, dtype=np.float32)
        if situations.shape == (0, 0):
            situations = np.zeros((n, 0), np.float32)
        if situations.ndim != 2 or situations.shape[0] != n:
            raise ValueError(f"situations must have shape ({n}, dim), got {situations.shape}")
        actions = np.asarray(self.situation_actions)
        if actions.size == 0 and n:
            actions = np.full(n, -1, np.int16)
        if actions.shape != (n,) or (actions.size and not np.issubdtype(actions.dtype, np.integer)):
            raise ValueError(f"situation_actions must be {n} integers, got shape {actions.shape}")
        visits = np.asarray(self.visits)
        if visits.size == 0 and n:
            visits = counts.sum(axis=1)
        if visits.shape != (n,) or (visits.size and not np.issubdtype(visits.dtype, np.integer)):
            raise ValueError(f"visits must be {n} integers, got shape {visits.shape}")
        if visits.size and visits.min() < 0:
            raise ValueError("visits must be >= 0")
        arrays: dict[str, np.ndarray] = {}
        for name, arr in dict(self.arrays).items():
            if not isinstance(name, str) or not name:
                raise ValueError(f"array names must be non-empty strings, got {name!r}")
            a = np.array(arr)
            if a.dtype.kind not in _ARRAY_KINDS:
                raise ValueError(f"array {name!r}: dtype {a.dtype} is not numeric")
            arrays[name] = np.ascontiguousarray(a)
        history: dict[str, np.ndarray] = {}
        for name, arr in dict(self.history).items():
            if not isinstance(name, str) or not name:
                raise ValueError(f"history names must be non-empty strings, got {name!r}")
            h = np.array(arr, dtype=np.float64).reshape(-1, 2) if np.size(arr) else np.zeros((0, 2))
            steps = h[:, 0]
            if not np.all(np.isfinite(steps)) or not np.all(steps == np.round(steps)):
                raise ValueError(f"history {name!r}: steps (column 0) must be integers")
            if len(h):  # an empty series has no rows in the file: it is not kept either
                history[name] = h
        if isinstance(self.seed, bool) or not isinstance(self.seed, int | np.integer):
            raise ValueError(f"seed must be an integer, got {self.seed!r}")
        config = dict(self.config)
        metadata = dict(self.metadata)
        _json(config, "config")
        _json(metadata, "metadata")
        put(self, "q", q)
        put(self, "counts", counts.astype(np.int64))
        put(self, "situations", situations)
        put(self, "situation_actions", actions.astype(np.int16))
        put(self, "visits", visits.astype(np.int64))
        put(self, "arrays", arrays)
        put(self, "history", history)
        put(self, "config", config)
        put(self, "metadata", metadata)
        put(self, "seed", int(self.seed))

    @property
    def n_states(self) -> int:
        return int(self.q.shape[0])

    @property
    def n_actions(self) -> int:
        return int(self.q.shape[1])

    @property
    def situation_dim(self) -> int:
        return int(self.situations.shape[1])

    @property
    def vehicle(self) -> str:
        return str(self.metadata.get("vehicle", DEFAULT_VEHICLE))

    @property
    def lineage(self) -> list[dict[str, Any]]:
        return list(self.metadata.get("lineage", []))


def content_digest(snap: KnowledgeSnapshot) -> str:
    """SHA-256 over the canonical bytes of a snapshot's content (timestamps excluded)."""
    h = hashlib.sha256()

    def add(tag: str, data: bytes) -> None:
        h.update(tag.encode())
        h.update(len(data).to_bytes(8, "little"))
        h.update(data)

    def f8(a: np.ndarray) -> bytes:
        a = np.ascontiguousarray(a, dtype="<f8") + 0.0  # -0.0 -> 0.0 (SQLite may drop the sign)
        return np.where(np.isnan(a), np.nan, a).tobytes()

    add("q", f8(snap.q))
    add("counts", np.ascontiguousarray(snap.counts, "<i8").tobytes())
    add("situations", json.dumps(list(snap.situations.shape)).encode())
    add("situations", np.ascontiguousarray(snap.situations, "<f4").tobytes())
    add("situation_actions", np.ascontiguousarray(snap.situation_actions, "<i2").tobytes())
    add("visits", np.ascontiguousarray(snap.visits, "<i8").tobytes())
    for name in sorted(snap.arrays):
        a = snap.arrays[name]
        add("array", f"{name}|{a.dtype.str}|{json.dumps(list(a.shape))}".encode())
        add("data", a.tobytes())
    for name in sorted(snap.history):
        add("history:" + name, f8(snap.history[name]))
    add("config", _json(snap.config, "config").encode())
    add("seed", str(snap.seed).encode())
    add("metadata", _json(snap.metadata, "metadata").encode())
    return h.hexdigest()


# --------------------------------------------------------------------------------------------
# Loading


_LEARNER_SERIES = ("smoothness", "tderr")
"""The learning curves a System-PC always writes (possibly empty)."""


def _digest_with_empty_series(snap: KnowledgeSnapshot, digest: str) -> bool:
    """Files saved before the first update held empty learning curves in their digest, but no
    rows for them: such a file is intact when the digest matches with those series put back."""
    missing = [name for name in _LEARNER_SERIES if name not in snap.history]
    for k in range(1, len(missing) + 1):
        for names in itertools.combinations(missing, k):
            digest_of = content_digest(_with_series(snap, {name: np.zeros((0, 2)) for name in names}))
            if digest_of == digest:
                return True
    return False


def _with_series(snap: KnowledgeSnapshot, extra: Mapping[str, np.ndarray]) -> KnowledgeSnapshot:
    """``snap`` with extra (empty) series in its history, bypassing the constructor's pruning."""
    clone = replace(snap)
    object.__setattr__(clone, "history", {**dict(snap.history), **dict(extra)})
    return clone


def _fail(path: Path, why: str) -> KnowledgeError:
    return KnowledgeError(f"{path}: {why}")


def _check_header(path: Path) -> None:
    """Cheap checks before SQLite touches the file: exists, SQLite magic, size vs header."""
    if not path.exists():
        raise _fail(path, "no such knowledge base file")
    if not path.is_file():
        raise _fail(path, "not a regular file")
    size = path.stat().st_size
    if size == 0:
        raise _fail(path, "empty file, not an rlsteer knowledge base")
    with path.open("rb") as fh:
        header = fh.read(100)
    if len(header) < 100 or not header.startswith(SQLITE_MAGIC):
        raise _fail(path, "not an SQLite file, so not an rlsteer knowledge base")
    page_size = int.from_bytes(header[16:18], "big")
    page_size = 65536 if page_size == 1 else page_size
    n_pages = int.from_bytes(header[28:32], "big")
    change, valid_for = header[24:28], header[92:96]
    if n_pages and change == valid_for and n_pages * page_size != size:
        raise _fail(
            path,
            f"truncated or damaged: the SQLite header says {n_pages * page_size} bytes, "
            f"the file has {size}",
        )


def _connect_ro(path: Path) -> sqlite3.Connection:
    uri = path.resolve().as_uri() + "?mode=ro&immutable=1"
    return sqlite3.connect(uri, uri=True)


def _read(con: sqlite3.Connection, path: Path) -> KnowledgeSnapshot:
    app_id = con.execute("PRAGMA application_id").fetchone()[0]
    tables = {r[0] for r in con.execute("SELECT name FROM sqlite_master WHERE type = 'table'")}
    if app_id == APPLICATION_ID and "meta" not in tables:
        raise _fail(path, "damaged or incompletely written rlsteer knowledge base (no meta table)")
    if app_id != APPLICATION_ID or "meta" not in tables:
        raise _fail(
            path,
            f"an SQLite database but not an rlsteer knowledge base "
            f"(application_id {app_id:#x}, tables: {', '.join(sorted(tables)) or 'none'})",
        )
    meta = dict(con.execute("SELECT key, value FROM meta").fetchall())
    if meta.get("format") != FORMAT:
        raise _fail(path, f"meta.format is {meta.get('format')!r}, not {FORMAT!r}")
    try:
        version = int(meta.get("schema_version", ""))
    except ValueError:
        raise _fail(path, f"bad schema_version {meta.get('schema_version')!r}") from None
    if version != SCHEMA_VERSION:
        raise _fail(
            path,
            f"knowledge base schema {version}; this rlsteer reads schema {SCHEMA_VERSION}",
        )
    missing = set(_TABLES) - tables
    if missing:
        raise _fail(path, f"damaged: missing table(s) {', '.join(sorted(missing))}")
    check = con.execute("PRAGMA quick_check").fetchall()
    if check != [("ok",)]:
        raise _fail(path, f"damaged (SQLite quick_check: {check[0][0]})")
    try:
        n_states = int(meta["n_states"])
        n_actions = int(meta["n_actions"])
        dim = int(meta["situation_dim"])
        seed = int(meta["seed"])
        config = json.loads(meta["config"])
        metadata = json.loads(meta["metadata"])
        digest = meta["content_sha256"]
    except (KeyError, ValueError) as exc:
        raise _fail(path, f"damaged meta table ({exc!r})") from None
    if n_states < 0 or n_actions < 1 or dim < 0:
        raise _fail(path, "damaged meta table (impossible sizes)")

    # situations
    rows = con.execute("SELECT id, acsd, action, visits FROM situations ORDER BY id").fetchall()
    if len(rows) != n_states or any(r[0] != i for i, r in enumerate(rows)):
        raise _fail(path, f"damaged: situations must be ids 0..{n_states - 1}")
    situations = np.zeros((n_states, dim), np.float32)
    for i, (_, blob, _, _) in enumerate(rows):
        if not isinstance(blob, bytes) or len(blob) != 4 * dim:
            raise _fail(path, f"damaged: situation {i} ACSD blob is not {dim} float32")
        situations[i] = np.frombuffer(blob, "<f4")
    actions = np.array([r[2] for r in rows], dtype=np.int64)
    visits = np.array([r[3] for r in rows], dtype=np.int64)
    if actions.size and (actions.min() < -1 or actions.max() >= max(n_actions, 1)):
        raise _fail(path, "damaged: situation action out of range")

    # Q-values
    cur = con.execute(
        "SELECT situation_id, action, q, count FROM qvalues ORDER BY situation_id, action"
    )
    qrows = cur.fetchall()
    if len(qrows) != n_states * n_actions:
        raise _fail(path, f"damaged: {len(qrows)} Q-values, expected {n_states * n_actions}")
    if qrows:
        sid, act, qv, cnt = zip(*qrows, strict=True)
        expect_s, expect_a = np.divmod(np.arange(n_states * n_actions), n_actions)
        if not (np.array_equal(sid, expect_s) and np.array_equal(act, expect_a)):
            raise _fail(path, "damaged: Q-values do not cover every situation x action once")
        try:
            q = np.array(qv, dtype=np.float64).reshape(n_states, n_actions)
            counts = np.array(cnt, dtype=np.int64).reshape(n_states, n_actions)
        except (TypeError, ValueError):
            raise _fail(path, "damaged: non-numeric Q-values or counts") from None
    else:
        q = np.zeros((n_states, n_actions))
        counts = np.zeros((n_states, n_actions), np.int64)

    # named arrays
    arrays: dict[str, np.ndarray] = {}
    for name, dtype, shape_s, data in con.execute("SELECT name, dtype, shape, data FROM arrays"):
        try:
            dt = np.dtype(dtype)
            shape = tuple(int(x) for x in json.loads(shape_s))
            if dt.kind not in _ARRAY_KINDS:
                raise ValueError(f"dtype {dt}")
            arrays[name] = np.frombuffer(data, dtype=dt).reshape(shape).copy()
        except (TypeError, ValueError) as exc:
            raise _fail(path, f"damaged: array {name!r} ({exc})") from None

    # history
    series: dict[str, list[tuple[int, int, float]]] = {}
    for name, idx, step, value in con.execute(
        "SELECT series, idx, step, value FROM history ORDER BY series, idx"
    ):
        series.setdefault(name, []).append((idx, step, math.nan if value is None else value))
    history: dict[str, np.ndarray] = {}
    for name, items in series.items():
        if [it[0] for it in items] != list(range(len(items))):
            raise _fail(path, f"damaged: history {name!r} has gaps")
        history[name] = np.array([[it[1], it[2]] for it in items], dtype=np.float64)

    try:
        snap = KnowledgeSnapshot(
            q=q,
            counts=counts,
            situations=situations,
            situation_actions=actions,
            arrays=arrays,
            config=config,
            seed=seed,
            metadata=metadata,
            history=history,
            visits=visits,
            created_utc=meta.get("created_utc"),
            updated_utc=meta.get("updated_utc"),
        )
    except ValueError as exc:
        raise _fail(path, f"damaged: {exc}") from None
    if content_digest(snap) != digest and not _digest_with_empty_series(snap, digest):
        raise _fail(path, "damaged: content checksum mismatch (a stored value was altered)")
    return snap


def load_knowledge(path: str | os.PathLike[str]) -> KnowledgeSnapshot:
    """Read a knowledge base (read-only, never modifies the file).

    Damaged, truncated, foreign SQLite or non-SQLite files raise `KnowledgeError` naming the
    file and the reason.
    """
    p = Path(path)
    _check_header(p)
    try:
        con = _connect_ro(p)
    except sqlite3.Error as exc:
        raise _fail(p, f"cannot open as SQLite ({exc})") from exc
    try:
        return _read(con, p)
    except sqlite3.Error as exc:
        raise _fail(p, f"damaged SQLite file ({exc})") from exc
    finally:
        con.close()


# --------------------------------------------------------------------------------------------
# Saving


def _fingerprint(path: Path) -> tuple[int, int, int, int] | None:
    try:
        st = path.stat()
    except OSError:
        return None
    return (st.st_dev, st.st_ino, st.st_size, st.st_mtime_ns)


def _temp_prefix(path: Path) -> str:
    return f".{path.name}."


def _remove_stale_temps(path: Path) -> None:
    """Delete temp files of earlier saves to ``path`` whose process no longer exists."""
    prefix = _temp_prefix(path)
    try:
        entries = list(path.parent.iterdir())
    except OSError:
        return
    for entry in entries:
        name = entry.name
        if not (name.startswith(prefix) and name.endswith(".tmp")):
            continue
        pid_s = name[len(prefix) :].split(".", 1)[0]
        if not pid_s.isdigit():
            continue
        pid = int(pid_s)
        if pid == os.getpid():
            continue
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            with contextlib.suppress(OSError):
                entry.unlink()
        except PermissionError:
            continue


def _fsync_path(path: Path, directory: bool = False) -> None:
    flags = os.O_RDONLY | (getattr(os, "O_DIRECTORY", 0) if directory else 0)
    fd = os.open(path, flags)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _write_db(tmp: Path, snap: KnowledgeSnapshot, created: str, updated: str) -> None:
    con = sqlite3.connect(tmp, isolation_level=None)
    try:
        con.execute("PRAGMA journal_mode = OFF")  # a fresh temp file: nothing to roll back to
        con.execute("PRAGMA synchronous = OFF")  # we fsync the finished file ourselves
        con.execute(f"PRAGMA application_id = {APPLICATION_ID}")
        con.execute(f"PRAGMA user_version = {SCHEMA_VERSION}")
        con.executescript(_SCHEMA)
        con.execute("BEGIN")
        meta = {
            "format": FORMAT,
            "schema_version": str(SCHEMA_VERSION),
            "created_utc": created,
            "updated_utc": updated,
            "seed": str(snap.seed),
            "vehicle": snap.vehicle,
            "config": _json(snap.config, "config"),
            "metadata": _json(snap.metadata, "metadata"),
            "n_states": str(snap.n_states),
            "n_actions": str(snap.n_actions),
            "situation_dim": str(snap.situation_dim),
            "content_sha256": content_digest(snap),
        }
        con.executemany("INSERT INTO meta VALUES (?, ?)", sorted(meta.items()))
        sit = np.ascontiguousarray(snap.situations, "<f4")
        con.executemany(
            "INSERT INTO situations VALUES (?, ?, ?, ?)",
            zip(
                range(snap.n_states),
                (row.tobytes() for row in sit),
                snap.situation_actions.tolist(),
                snap.visits.tolist(),
                strict=True,
            ),
        )
        s, a = np.divmod(np.arange(snap.n_states * snap.n_actions), snap.n_actions)
        con.executemany(
            "INSERT INTO qvalues VALUES (?, ?, ?, ?)",
            zip(
                s.tolist(),
                a.tolist(),
                snap.q.ravel().tolist(),
                snap.counts.ravel().tolist(),
                strict=True,
            ),
        )
        con.executemany(
            "INSERT INTO arrays VALUES (?, ?, ?, ?)",
            (
                (name, arr.dtype.str, json.dumps(list(arr.shape)), arr.tobytes())
                for name, arr in sorted(snap.arrays.items())
            ),
        )
        for name, h in sorted(snap.history.items()):
            con.executemany(
                "INSERT INTO history VALUES (?, ?, ?, ?)",
                (
                    (name, i, int(step), None if math.isnan(v) else float(v))
                    for i, (step, v) in enumerate(h.tolist())
                ),
            )
        con.execute("COMMIT")
        check = con.execute("PRAGMA integrity_check").fetchall()
        if check != [("ok",)]:
            raise KnowledgeError(f"{tmp}: integrity check of the new file failed: {check[0][0]}")
    finally:
        con.close()


def _save(
    path: Path,
    snap: KnowledgeSnapshot,
    *,
    force: bool,
    trusted: tuple[int, int, int, int] | None,
) -> tuple[int, int, int, int] | None:
    if not isinstance(snap, KnowledgeSnapshot):
        raise TypeError(f"save_knowledge needs a KnowledgeSnapshot, got {type(snap).__name__}")
    created = snap.created_utc
    if path.is_dir():
        raise _fail(path, "is a folder; refusing to replace it")
    if os.path.lexists(path) and (trusted is None or _fingerprint(path) != trusted):
        try:
            old = load_knowledge(path)
        except KnowledgeError as exc:
            if not force:
                raise KnowledgeError(
                    f"refusing to overwrite {path}: not a valid rlsteer knowledge base ({exc}); "
                    "pass force=True to replace it"
                ) from exc
        else:
            created = created or old.created_utc
    elif os.path.lexists(path) and created is None:
        with contextlib.suppress(KnowledgeError, sqlite3.Error):
            con = _connect_ro(path)
            try:
                row = con.execute("SELECT value FROM meta WHERE key = 'created_utc'").fetchone()
                created = row[0] if row else None
            finally:
                con.close()
    updated = _now_utc()
    created = created or updated
    folder = path.parent if str(path.parent) else Path(".")
    if not folder.is_dir():
        raise _fail(path, f"folder {folder} does not exist")
    _remove_stale_temps(path)
    fd, tmp_s = tempfile.mkstemp(
        prefix=f"{_temp_prefix(path)}{os.getpid()}.", suffix=".tmp", dir=folder
    )
    os.close(fd)
    tmp = Path(tmp_s)
    try:
        try:
            _write_db(tmp, snap, created, updated)
            os.chmod(tmp, 0o644)
            _fsync_path(tmp)
            os.replace(tmp, path)
        except (OSError, sqlite3.Error) as exc:
            raise _fail(path, f"could not write the knowledge base ({exc})") from exc
        with contextlib.suppress(OSError):
            _fsync_path(folder, directory=True)
    except BaseException:
        with contextlib.suppress(OSError):
            tmp.unlink()
        raise
    return _fingerprint(path)


def save_knowledge(
    path: str | os.PathLike[str], snapshot: KnowledgeSnapshot, *, force: bool = False
) -> None:
    """Write ``snapshot`` to ``path`` atomically (temp file, fsync, integrity check, replace).

    Refuses (`KnowledgeError`, file untouched) to replace a file that is not a valid rlsteer
    knowledge base unless ``force=True``. A crash at any moment leaves the previous good file.
    """
    _save(Path(path), snapshot, force=force, trusted=None)


# --------------------------------------------------------------------------------------------
# Checkpoints


class Checkpointer:
    """Saves a snapshot every ``every_actions`` actions, on demand, and (opt-in) on signals.

    ``snapshot_fn`` builds the snapshot to save (e.g. ``lambda: agent_snapshot(agent, ...)``).
    Call `step` once per action. `install_signal_handlers` (main thread of a process main only)
    makes SIGINT/SIGTERM checkpoint and then exit with status 128 + signal number; a signal
    arriving while a save runs lets that save finish, then exits.

    Only the first save (or a save after someone else replaced the file) re-validates the
    existing file; later saves recognise the file they wrote themselves by its inode and
    modification time.
    """

    def __init__(
        self,
        path: str | os.PathLike[str],
        snapshot_fn: Callable[[], KnowledgeSnapshot],
        *,
        every_actions: int = 5000,
        force: bool = False,
    ) -> None:
        if (
            isinstance(every_actions, bool)
            or not isinstance(every_actions, int)
            or every_actions < 1
        ):
            raise ValueError(f"every_actions must be an integer >= 1, got {every_actions!r}")
        self.path = Path(path)
        self.snapshot_fn = snapshot_fn
        self.every_actions = every_actions
        self.force = force
        self.n_saves = 0
        self.actions_since_save = 0
        self._trusted: tuple[int, int, int, int] | None = None
        self._saving = False
        self._exit_signal: int | None = None
        self._old_handlers: dict[int, Any] = {}

    def step(self, n_actions: int = 1) -> bool:
        """Count actions; save when ``every_actions`` have passed. True when it saved."""
        self.actions_since_save += n_actions
        if self.actions_since_save >= self.every_actions:
            self.checkpoint()
            return True
        return False

    def checkpoint(self) -> None:
        """Save now."""
        self._saving = True
        try:
            snap = self.snapshot_fn()
            self._trusted = _save(self.path, snap, force=self.force, trusted=self._trusted)
            self.n_saves += 1
            self.actions_since_save = 0
        finally:
            self._saving = False
            sig = self._exit_signal
            if sig is not None:
                raise SystemExit(128 + sig)

    def _on_signal(self, signum: int, frame: FrameType | None) -> None:
        if self._saving:
            self._exit_signal = signum  # the running save exits when done
            return
        try:
            self.checkpoint()
        except Exception as exc:  # still exit: the previous checkpoint is intact
            print(f"checkpoint on signal {signum} failed: {exc}", file=sys.stderr)
        raise SystemExit(128 + signum)

    def install_signal_handlers(
        self, signals: Iterable[int] = (signal.SIGINT, signal.SIGTERM)
    ) -> None:
        """Checkpoint then exit on these signals (opt-in; main thread only)."""
        if threading.current_thread() is not threading.main_thread():
            raise RuntimeError("signal handlers can only be installed from the main thread")
        for sig in signals:
            if sig not in self._old_handlers:
                self._old_handlers[sig] = signal.signal(sig, self._on_signal)

    def uninstall_signal_handlers(self) -> None:
        """Restore the handlers that were there before (safe to call twice)."""
        for sig, old in self._old_handlers.items():
            signal.signal(sig, old)
        self._old_handlers.clear()

    def __enter__(self) -> Checkpointer:
        return self

    def __exit__(self, *exc: object) -> None:
        self.uninstall_signal_handlers()


# --------------------------------------------------------------------------------------------
# Agent bridge and transfer


def agent_snapshot(
    agent: Agent,
    *,
    seed: int,
    config: Mapping[str, Any] | None = None,
    metadata: Mapping[str, Any] | None = None,
    situations: np.ndarray | None = None,
    situation_actions: np.ndarray | None = None,
    visits: np.ndarray | None = None,
    arrays: Mapping[str, np.ndarray] | None = None,
    smoothness: SmoothnessTracker | None = None,
    vehicle: str | None = None,
) -> KnowledgeSnapshot:
    """A snapshot of an agent plus the other components' data.

    Stores the agent's config under ``config["agent"]``, its TDerr trace as history 'tderr',
    its trace totals and counters as arrays 'agent/...', its rng state in metadata
    (so a resumed run draws the same numbers), and Smoothness(t) as history 'smoothness'.
    Situations not yet in the agent's table get ``initial_q`` rows with count 0.
    """
    data = agent.to_arrays()
    q, counts = data["q"], data["counts"]
    n = q.shape[0]
    if situations is not None:
        situations = np.asarray(situations, dtype=np.float32)
        if situations.ndim != 2 or situations.shape[0] < n:
            raise ValueError(
                f"situations must have shape (>= {n}, dim) to cover the agent's table, "
                f"got {situations.shape}"
            )
        extra = situations.shape[0] - n
        if extra:
            q = np.vstack([q, np.full((extra, q.shape[1]), agent.config.initial_q)])
            counts = np.vstack([counts, np.zeros((extra, q.shape[1]), np.int64)])
    full_config = dict(config or {})
    full_config["agent"] = agent.config.to_mapping()
    meta = dict(metadata or {})
    meta["vehicle"] = vehicle or str(meta.get("vehicle", DEFAULT_VEHICLE))
    meta["rng_state"] = agent.rng.bit_generator.state
    meta["counters"] = agent.counters()
    all_arrays = dict(arrays or {})
    all_arrays["agent/tderr_totals"] = data["tderr_totals"]
    all_arrays["agent/counters"] = data["counters"]
    history = {"tderr": np.column_stack([data["tderr_step"], data["tderr"]])}
    if smoothness is not None:
        history["smoothness"] = smoothness.history()
    kwargs: dict[str, Any] = {}
    if situations is not None:
        kwargs["situations"] = situations
    if situation_actions is not None:
        kwargs["situation_actions"] = situation_actions
    if visits is not None:
        kwargs["visits"] = visits
    return KnowledgeSnapshot(
        q=q,
        counts=counts,
        arrays=all_arrays,
        config=full_config,
        seed=seed,
        metadata=meta,
        history=history,
        **kwargs,
    )


_BIT_GENERATORS = ("PCG64", "PCG64DXSM", "MT19937", "Philox", "SFC64")


def _rng_from_state(state: Any) -> np.random.Generator | None:
    if not isinstance(state, Mapping) or state.get("bit_generator") not in _BIT_GENERATORS:
        return None
    bitgen = getattr(np.random, str(state["bit_generator"]))()
    try:
        bitgen.state = dict(state)
    except (TypeError, ValueError, KeyError):
        return None
    return np.random.Generator(bitgen)


def restore_agent(
    snapshot: KnowledgeSnapshot,
    rng: np.random.Generator | None = None,
    *,
    config: AgentConfig | None = None,
    learn: bool = True,
) -> Agent:
    """Rebuild an `Agent` from a snapshot (resume or transfer).

    ``config`` defaults to the stored ``config["agent"]``; ``rng`` defaults to the stored
    generator state (same draws as the interrupted run) or, failing that, ``snapshot.seed``.
    """
    if config is None:
        stored = snapshot.config.get("agent")
        if stored is None:
            raise KnowledgeError("the knowledge base stores no agent config; pass config=")
        config = AgentConfig.from_mapping(stored)
    if config.n_actions != snapshot.n_actions:
        raise KnowledgeError(
            f"knowledge base has {snapshot.n_actions} actions, the agent config {config.n_actions}"
        )
    if rng is None:
        rng = _rng_from_state(snapshot.metadata.get("rng_state")) or np.random.default_rng(
            snapshot.seed
        )
    arrays: dict[str, np.ndarray] = {"q": snapshot.q, "counts": snapshot.counts}
    tderr = snapshot.history.get("tderr")
    if tderr is not None:
        arrays["tderr_step"] = tderr[:, 0].astype(np.int64)
        arrays["tderr"] = tderr[:, 1]
    for name in ("tderr_totals", "counters"):
        if f"agent/{name}" in snapshot.arrays:
            arrays[name] = snapshot.arrays[f"agent/{name}"]
    if "counters" in arrays and arrays["counters"].shape != (len(AGENT_COUNTERS),):
        del arrays["counters"]
    return Agent.from_arrays(config, arrays, rng, learn=learn)


def transfer_knowledge(
    snapshot: KnowledgeSnapshot,
    vehicle: str,
    *,
    source: str | os.PathLike[str] | None = None,
    reset_counts: bool = False,
    keep_history: bool = False,
) -> KnowledgeSnapshot:
    """Start a new vehicle's knowledge from another vehicle's (transfer learning).

    The Q-values, situations and other arrays are kept; ``metadata['lineage']`` gains an entry
    naming the vehicle, source file and amount of experience it came from; the learning curves
    are dropped (unless ``keep_history``) and ``reset_counts`` zeroes the update counts (so
    Smoothness hides values until the new vehicle has confirmed them). The result is a new
    knowledge base (no ``created_utc``).
    """
    if not isinstance(vehicle, str) or not vehicle:
        raise ValueError(f"vehicle must be a non-empty string, got {vehicle!r}")
    meta = dict(snapshot.metadata)
    lineage = list(meta.get("lineage", []))
    lineage.append(
        {
            "vehicle": snapshot.vehicle,
            "source": None if source is None else str(source),
            "created_utc": snapshot.created_utc,
            "updated_utc": snapshot.updated_utc,
            "n_states": snapshot.n_states,
            "total_updates": int(snapshot.counts.sum()),
            "seed": snapshot.seed,
        }
    )
    meta["lineage"] = lineage
    meta["vehicle"] = vehicle
    meta.pop("rng_state", None)
    arrays = dict(snapshot.arrays)
    if not keep_history:
        arrays.pop("agent/tderr_totals", None)
        arrays.pop("agent/counters", None)
        meta.pop("counters", None)
    return replace(
        snapshot,
        counts=np.zeros_like(snapshot.counts) if reset_counts else snapshot.counts,
        visits=snapshot.visits,
        arrays=arrays,
        metadata=meta,
        history=dict(snapshot.history) if keep_history else {},
        created_utc=None,
        updated_utc=None,
    )


def load_for_transfer(
    path: str | os.PathLike[str], vehicle: str, **kwargs: Any
) -> KnowledgeSnapshot:
    """`load_knowledge` then `transfer_knowledge` with the file recorded as the source."""
    return transfer_knowledge(load_knowledge(path), vehicle, source=path, **kwargs)
