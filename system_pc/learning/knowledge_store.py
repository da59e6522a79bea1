"""The knowledge base's file: one SQLite database (stdlib ``sqlite3``), written atomically.

`read_stored` and `write_atomically` move a `StoredKnowledge` (the tables' content) between
memory and the file; `system_pc.learning.knowledge` builds and checks the snapshot on top.

Crash safety: a save never writes into the live file. It builds a complete new database in a
temporary file in the same folder (``.<name>.<pid>.<random>.tmp``), commits, runs
``PRAGMA integrity_check``, fsyncs it, and moves it over the old file with ``os.replace``
(atomic on POSIX), then fsyncs the folder. A kill at any moment leaves either the previous good
file or the new good file; at worst an orphaned temp file, which the next save removes once
its process is gone.

Damage detection here: the SQLite header is checked (magic, size against the file length,
``application_id``), ``PRAGMA quick_check`` runs, and every table is checked for shape and
range (the content checksum is checked by `system_pc.learning.knowledge.load_knowledge`).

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
      -- content_sha256  hex digest over the decoded content (`knowledge.content_digest`)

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
import json
import math
import os
import sqlite3
import tempfile
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from system_pc.errors import KnowledgeError

FORMAT = "rlsteer-knowledge"
SCHEMA_VERSION = 1
APPLICATION_ID = 0x524C5354  # 'RLST'
SQLITE_MAGIC = b"SQLite format 3\x00"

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
ARRAY_KINDS = "biufc"
MAX_JSON_BYTES = 1 << 20
"""Largest JSON text a knowledge base's meta table or array shape may hold [bytes]."""
MAX_JSON_DEPTH = 32
"""Deepest nesting of objects and arrays in that JSON (what rlsteer writes stays below 8)."""
"""Numpy dtype kinds a named array may have: bool, signed, unsigned, float, complex."""

Fingerprint = tuple[int, int, int, int]


def canonical_json(obj: Any, what: str) -> str:
    """The one JSON text of ``obj`` (sorted keys, no spaces, no NaN), for the file and digest."""
    try:
        return json.dumps(obj, sort_keys=True, separators=(",", ":"), allow_nan=False)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{what} must be JSON-serialisable: {exc}") from exc


@dataclass(frozen=True, eq=False)
class StoredKnowledge:
    """What the tables of one file hold, decoded (shapes checked, content not yet validated).

    Arrays as in `system_pc.learning.knowledge.KnowledgeSnapshot`; ``config`` and ``metadata``
    as JSON values; ``vehicle`` the meta row (written for readers of the file, not read back);
    ``content_sha256`` the digest the content must match.
    """

    q: np.ndarray
    counts: np.ndarray
    situations: np.ndarray
    situation_actions: np.ndarray
    visits: np.ndarray
    arrays: Mapping[str, np.ndarray]
    history: Mapping[str, np.ndarray]
    seed: int
    config: Any
    metadata: Any
    vehicle: str
    content_sha256: str
    created_utc: str | None
    updated_utc: str | None


def bounded_json(text: Any, what: str, *, kind: type = object) -> Any:
    """``text`` parsed as JSON, within `MAX_JSON_BYTES` and `MAX_JSON_DEPTH`, of type ``kind``;
    ValueError naming ``what`` otherwise (a crafted base must not cost memory or the stack)."""
    if not isinstance(text, str):
        raise ValueError(f"{what} is not text")
    if len(text) > MAX_JSON_BYTES:
        raise ValueError(f"{what} is {len(text):,} characters, more than {MAX_JSON_BYTES:,}")
    try:
        value = json.loads(text)
    except RecursionError:
        raise ValueError(f"{what} is nested deeper than {MAX_JSON_DEPTH}") from None
    stack: list[tuple[Any, int]] = [(value, 1)]
    while stack:
        item, depth = stack.pop()
        if isinstance(item, dict | list):
            if depth > MAX_JSON_DEPTH:
                raise ValueError(f"{what} is nested deeper than {MAX_JSON_DEPTH}")
            children = item.values() if isinstance(item, dict) else item
            stack.extend((child, depth + 1) for child in children)
    if not isinstance(value, kind):
        raise ValueError(f"{what} is not a JSON {kind.__name__}")
    return value


def fail(path: Path, why: str) -> KnowledgeError:
    """The error for ``path``: ``<path>: <why>``."""
    return KnowledgeError(f"{path}: {why}")


# --------------------------------------------------------------------------------------------
# Reading


def _check_header(path: Path) -> None:
    """Cheap checks before SQLite touches the file: exists, SQLite magic, size vs header."""
    if not path.exists():
        raise fail(path, "no such knowledge base file")
    if not path.is_file():
        raise fail(path, "not a regular file")
    size = path.stat().st_size
    if size == 0:
        raise fail(path, "empty file, not an rlsteer knowledge base")
    with path.open("rb") as fh:
        header = fh.read(100)
    if len(header) < 100 or not header.startswith(SQLITE_MAGIC):
        raise fail(path, "not an SQLite file, so not an rlsteer knowledge base")
    page_size = int.from_bytes(header[16:18], "big")
    page_size = 65536 if page_size == 1 else page_size
    n_pages = int.from_bytes(header[28:32], "big")
    change, valid_for = header[24:28], header[92:96]
    if n_pages and change == valid_for and n_pages * page_size != size:
        raise fail(
            path,
            f"truncated or damaged: the SQLite header says {n_pages * page_size} bytes, "
            f"the file has {size}",
        )


def _connect_ro(path: Path) -> sqlite3.Connection:
    uri = path.resolve().as_uri() + "?mode=ro&immutable=1"
    return sqlite3.connect(uri, uri=True)


def _read(con: sqlite3.Connection, path: Path) -> StoredKnowledge:
    app_id = con.execute("PRAGMA application_id").fetchone()[0]
    tables = {r[0] for r in con.execute("SELECT name FROM sqlite_master WHERE type = 'table'")}
    if app_id == APPLICATION_ID and "meta" not in tables:
        raise fail(path, "damaged or incompletely written rlsteer knowledge base (no meta table)")
    if app_id != APPLICATION_ID or "meta" not in tables:
        raise fail(
            path,
            f"an SQLite database but not an rlsteer knowledge base "
            f"(application_id {app_id:#x}, tables: {', '.join(sorted(tables)) or 'none'})",
        )
    meta = dict(con.execute("SELECT key, value FROM meta").fetchall())
    if meta.get("format") != FORMAT:
        raise fail(path, f"meta.format is {meta.get('format')!r}, not {FORMAT!r}")
    try:
        version = int(meta.get("schema_version", ""))
    except ValueError:
        raise fail(path, f"bad schema_version {meta.get('schema_version')!r}") from None
    if version != SCHEMA_VERSION:
        raise fail(
            path,
            f"knowledge base schema {version}; this rlsteer reads schema {SCHEMA_VERSION}",
        )
    missing = set(_TABLES) - tables
    if missing:
        raise fail(path, f"damaged: missing table(s) {', '.join(sorted(missing))}")
    check = con.execute("PRAGMA quick_check").fetchall()
    if check != [("ok",)]:
        raise fail(path, f"damaged (SQLite quick_check: {check[0][0]})")
    try:
        n_states = int(meta["n_states"])
        n_actions = int(meta["n_actions"])
        dim = int(meta["situation_dim"])
        seed = int(meta["seed"])
        config = bounded_json(meta["config"], "meta.config", kind=dict)
        metadata = bounded_json(meta["metadata"], "meta.metadata", kind=dict)
        digest = meta["content_sha256"]
    except (KeyError, ValueError) as exc:
        raise fail(path, f"damaged meta table: {exc}") from None
    if n_states < 0 or n_actions < 1 or dim < 0:
        raise fail(path, "damaged meta table (impossible sizes)")

    # situations
    rows = con.execute("SELECT id, acsd, action, visits FROM situations ORDER BY id").fetchall()
    if len(rows) != n_states or any(r[0] != i for i, r in enumerate(rows)):
        raise fail(path, f"damaged: situations must be ids 0..{n_states - 1}")
    situations = np.zeros((n_states, dim), np.float32)
    for i, (_, blob, _, _) in enumerate(rows):
        if not isinstance(blob, bytes) or len(blob) != 4 * dim:
            raise fail(path, f"damaged: situation {i} ACSD blob is not {dim} float32")
        situations[i] = np.frombuffer(blob, "<f4")
    actions = np.array([r[2] for r in rows], dtype=np.int64)
    visits = np.array([r[3] for r in rows], dtype=np.int64)
    if actions.size and (actions.min() < -1 or actions.max() >= max(n_actions, 1)):
        raise fail(path, "damaged: situation action out of range")

    # Q-values
    cur = con.execute(
        "SELECT situation_id, action, q, count FROM qvalues ORDER BY situation_id, action"
    )
    qrows = cur.fetchall()
    if len(qrows) != n_states * n_actions:
        raise fail(path, f"damaged: {len(qrows)} Q-values, expected {n_states * n_actions}")
    if qrows:
        sid, act, qv, cnt = zip(*qrows, strict=True)
        expect_s, expect_a = np.divmod(np.arange(n_states * n_actions), n_actions)
        if not (np.array_equal(sid, expect_s) and np.array_equal(act, expect_a)):
            raise fail(path, "damaged: Q-values do not cover every situation x action once")
        try:
            q = np.array(qv, dtype=np.float64).reshape(n_states, n_actions)
            counts = np.array(cnt, dtype=np.int64).reshape(n_states, n_actions)
        except (TypeError, ValueError):
            raise fail(path, "damaged: non-numeric Q-values or counts") from None
    else:
        q = np.zeros((n_states, n_actions))
        counts = np.zeros((n_states, n_actions), np.int64)

    # named arrays
    arrays: dict[str, np.ndarray] = {}
    for name, dtype, shape_s, data in con.execute("SELECT name, dtype, shape, data FROM arrays"):
        try:
            dt = np.dtype(dtype)
            shape = tuple(int(x) for x in bounded_json(shape_s, "shape", kind=list))
            if dt.kind not in ARRAY_KINDS:
                raise ValueError(f"dtype {dt}")
            arrays[name] = np.frombuffer(data, dtype=dt).reshape(shape).copy()
        except (TypeError, ValueError) as exc:
            raise fail(path, f"damaged: array {name!r} ({exc})") from None

    # history
    series: dict[str, list[tuple[int, int, float]]] = {}
    for name, idx, step, value in con.execute(
        "SELECT series, idx, step, value FROM history ORDER BY series, idx"
    ):
        series.setdefault(name, []).append((idx, step, math.nan if value is None else value))
    history: dict[str, np.ndarray] = {}
    for name, items in series.items():
        if [it[0] for it in items] != list(range(len(items))):
            raise fail(path, f"damaged: history {name!r} has gaps")
        history[name] = np.array([[it[1], it[2]] for it in items], dtype=np.float64)

    return StoredKnowledge(
        q=q,
        counts=counts,
        situations=situations,
        situation_actions=actions,
        visits=visits,
        arrays=arrays,
        history=history,
        seed=seed,
        config=config,
        metadata=metadata,
        vehicle=meta.get("vehicle", ""),
        content_sha256=digest,
        created_utc=meta.get("created_utc"),
        updated_utc=meta.get("updated_utc"),
    )


def read_stored(path: Path) -> StoredKnowledge:
    """The tables of the knowledge base file ``path`` (read-only, never modifies the file).

    Files that are not SQLite, foreign SQLite, damaged or truncated raise `KnowledgeError`
    naming the file and the reason.
    """
    _check_header(path)
    try:
        con = _connect_ro(path)
    except sqlite3.Error as exc:
        raise fail(path, f"cannot open as SQLite ({exc})") from exc
    try:
        return _read(con, path)
    except sqlite3.Error as exc:
        raise fail(path, f"damaged SQLite file ({exc})") from exc
    finally:
        con.close()


def stored_created_utc(path: Path) -> str | None:
    """``meta.created_utc`` of an existing file, None when it cannot be read."""
    created = None
    with contextlib.suppress(KnowledgeError, sqlite3.Error):
        con = _connect_ro(path)
        try:
            row = con.execute("SELECT value FROM meta WHERE key = 'created_utc'").fetchone()
            created = row[0] if row else None
        finally:
            con.close()
    return created


# --------------------------------------------------------------------------------------------
# Writing


def fingerprint(path: Path) -> Fingerprint | None:
    """(device, inode, size, mtime) of ``path``: a file this process wrote, while unchanged."""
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


def write_database(tmp: Path, stored: StoredKnowledge) -> None:
    """Write ``stored`` as a complete new database into the fresh file ``tmp`` (then checked)."""
    con = sqlite3.connect(tmp, isolation_level=None)
    try:
        con.execute("PRAGMA journal_mode = OFF")  # a fresh temp file: nothing to roll back to
        con.execute("PRAGMA synchronous = OFF")  # we fsync the finished file ourselves
        con.execute(f"PRAGMA application_id = {APPLICATION_ID}")
        con.execute(f"PRAGMA user_version = {SCHEMA_VERSION}")
        con.executescript(_SCHEMA)
        con.execute("BEGIN")
        n_states, n_actions = stored.q.shape
        meta = {
            "format": FORMAT,
            "schema_version": str(SCHEMA_VERSION),
            "created_utc": stored.created_utc,
            "updated_utc": stored.updated_utc,
            "seed": str(stored.seed),
            "vehicle": stored.vehicle,
            "config": canonical_json(stored.config, "config"),
            "metadata": canonical_json(stored.metadata, "metadata"),
            "n_states": str(n_states),
            "n_actions": str(n_actions),
            "situation_dim": str(stored.situations.shape[1]),
            "content_sha256": stored.content_sha256,
        }
        con.executemany("INSERT INTO meta VALUES (?, ?)", sorted(meta.items()))
        sit = np.ascontiguousarray(stored.situations, "<f4")
        con.executemany(
            "INSERT INTO situations VALUES (?, ?, ?, ?)",
            zip(
                range(n_states),
                (row.tobytes() for row in sit),
                stored.situation_actions.tolist(),
                stored.visits.tolist(),
                strict=True,
            ),
        )
        s, a = np.divmod(np.arange(n_states * n_actions), n_actions)
        con.executemany(
            "INSERT INTO qvalues VALUES (?, ?, ?, ?)",
            zip(
                s.tolist(),
                a.tolist(),
                stored.q.ravel().tolist(),
                stored.counts.ravel().tolist(),
                strict=True,
            ),
        )
        con.executemany(
            "INSERT INTO arrays VALUES (?, ?, ?, ?)",
            (
                (name, arr.dtype.str, json.dumps(list(arr.shape)), arr.tobytes())
                for name, arr in sorted(stored.arrays.items())
            ),
        )
        for name, h in sorted(stored.history.items()):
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


def write_atomically(path: Path, stored: StoredKnowledge) -> Fingerprint | None:
    """Replace ``path`` by a database of ``stored``: temp file in the same folder, integrity
    check, fsync, ``os.replace``, fsync of the folder. Returns the new file's fingerprint."""
    folder = path.parent if str(path.parent) else Path(".")
    if not folder.is_dir():
        raise fail(path, f"folder {folder} does not exist")
    _remove_stale_temps(path)
    fd, tmp_s = tempfile.mkstemp(
        prefix=f"{_temp_prefix(path)}{os.getpid()}.", suffix=".tmp", dir=folder
    )
    os.close(fd)
    tmp = Path(tmp_s)
    try:
        try:
            write_database(tmp, stored)
            os.chmod(tmp, 0o644)
            _fsync_path(tmp)
            os.replace(tmp, path)
        except (OSError, sqlite3.Error) as exc:
            raise fail(path, f"could not write the knowledge base ({exc})") from exc
        with contextlib.suppress(OSError):
            _fsync_path(folder, directory=True)
    except BaseException:
        with contextlib.suppress(OSError):
            tmp.unlink()
        raise
    return fingerprint(path)
