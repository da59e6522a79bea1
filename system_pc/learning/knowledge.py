"""The knowledge base: everything learned, as one snapshot, loaded and saved crash-safely.

A learning run of the paper takes hours of driving (~170,000 actions), so what was learned must
survive a crash, a kill or a power cut, continue on resume, and can seed another vehicle
(transfer). `KnowledgeSnapshot` is all of it in memory (the Q table and its update counts, the
situations, other components' arrays, the learning curves, the configuration and seed);
`load_knowledge` and `save_knowledge` move it to and from ONE SQLite file, readable with the
``sqlite3`` command-line tool (the file, its schema and the atomic replace:
`system_pc.learning.knowledge_store`).

Contract: a save never writes into the live file, so a kill at any moment leaves the previous
good file or the new one. A file that is not a valid rlsteer knowledge base (damaged, truncated,
foreign SQLite, not SQLite at all) is never overwritten unless ``force=True``. A load checks
the file's structure and then a SHA-256 of the decoded content (`content_digest`, stored in
``meta.content_sha256``): a flipped bit inside a stored number is caught too.

Example: ``sqlite3 kb.db "SELECT action, q, count FROM qvalues WHERE situation_id = 3"``.
"""

from __future__ import annotations

import datetime as _dt
import hashlib
import itertools
import json
import os
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from system_pc.errors import KnowledgeError
from system_pc.learning.knowledge_store import (
    ARRAY_KINDS,
    Fingerprint,
    StoredKnowledge,
    canonical_json,
    fail,
    fingerprint,
    read_stored,
    stored_created_utc,
    write_atomically,
)

DEFAULT_VEHICLE = "ego"


def _now_utc() -> str:
    return _dt.datetime.now(_dt.UTC).isoformat(timespec="milliseconds")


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
            if a.dtype.kind not in ARRAY_KINDS:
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
        canonical_json(config, "config")
        canonical_json(metadata, "metadata")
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
    add("config", canonical_json(snap.config, "config").encode())
    add("seed", str(snap.seed).encode())
    add("metadata", canonical_json(snap.metadata, "metadata").encode())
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
            digest_of = content_digest(
                _with_series(snap, {name: np.zeros((0, 2)) for name in names})
            )
            if digest_of == digest:
                return True
    return False


def _with_series(snap: KnowledgeSnapshot, extra: Mapping[str, np.ndarray]) -> KnowledgeSnapshot:
    """``snap`` with extra (empty) series in its history, bypassing the constructor's pruning."""
    clone = replace(snap)
    object.__setattr__(clone, "history", {**dict(snap.history), **dict(extra)})
    return clone


def load_knowledge(path: str | os.PathLike[str]) -> KnowledgeSnapshot:
    """Read a knowledge base (read-only, never modifies the file).

    Damaged, truncated, foreign SQLite or non-SQLite files raise `KnowledgeError` naming the
    file and the reason.
    """
    p = Path(path)
    stored = read_stored(p)
    try:
        snap = KnowledgeSnapshot(
            q=stored.q,
            counts=stored.counts,
            situations=stored.situations,
            situation_actions=stored.situation_actions,
            arrays=stored.arrays,
            config=stored.config,
            seed=stored.seed,
            metadata=stored.metadata,
            history=stored.history,
            visits=stored.visits,
            created_utc=stored.created_utc,
            updated_utc=stored.updated_utc,
        )
    except ValueError as exc:
        raise fail(p, f"damaged: {exc}") from None
    if content_digest(snap) != stored.content_sha256 and not _digest_with_empty_series(
        snap, stored.content_sha256
    ):
        raise fail(p, "damaged: content checksum mismatch (a stored value was altered)")
    return snap


# --------------------------------------------------------------------------------------------
# Saving


def _stored(snap: KnowledgeSnapshot, created: str, updated: str) -> StoredKnowledge:
    return StoredKnowledge(
        q=snap.q,
        counts=snap.counts,
        situations=snap.situations,
        situation_actions=snap.situation_actions,
        visits=snap.visits,
        arrays=snap.arrays,
        history=snap.history,
        seed=snap.seed,
        config=snap.config,
        metadata=snap.metadata,
        vehicle=snap.vehicle,
        content_sha256=content_digest(snap),
        created_utc=created,
        updated_utc=updated,
    )


def save_knowledge_again(
    path: str | os.PathLike[str],
    snapshot: KnowledgeSnapshot,
    *,
    trusted: Fingerprint | None,
    force: bool = False,
) -> Fingerprint | None:
    """`save_knowledge` for a writer that saves one file again and again (`Checkpointer`).

    When ``path`` still has the fingerprint ``trusted`` (the file this writer saved last), it
    is not loaded and validated again. Returns the new file's fingerprint, to pass next time.
    """
    path = Path(path)
    snap = snapshot
    if not isinstance(snap, KnowledgeSnapshot):
        raise TypeError(f"save_knowledge needs a KnowledgeSnapshot, got {type(snap).__name__}")
    created = snap.created_utc
    if path.is_dir():
        raise fail(path, "is a folder; refusing to replace it")
    if os.path.lexists(path) and (trusted is None or fingerprint(path) != trusted):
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
        created = stored_created_utc(path)
    updated = _now_utc()
    created = created or updated
    return write_atomically(path, _stored(snap, created, updated))


def save_knowledge(
    path: str | os.PathLike[str], snapshot: KnowledgeSnapshot, *, force: bool = False
) -> None:
    """Write ``snapshot`` to ``path`` atomically (temp file, fsync, integrity check, replace).

    Refuses (`KnowledgeError`, file untouched) to replace a file that is not a valid rlsteer
    knowledge base unless ``force=True``. A crash at any moment leaves the previous good file.
    """
    save_knowledge_again(path, snapshot, trusted=None, force=force)
