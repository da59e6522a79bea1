"""Reading a run's ``.rrd`` back: which entities got how many rows, and the views it lays out."""

from __future__ import annotations

import warnings
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from bridge.errors import RunLogError
from bridge.runlog.analytics import disable_rerun_analytics

disable_rerun_analytics()  # before rerun is imported

from rerun.chunk import RrdReader  # noqa: E402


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
            "path": str(self.path),
            "size_bytes": self.size_bytes,
            "application_ids": list(self.application_ids),
            "recording_ids": list(self.recording_ids),
            "blueprints": self.blueprints,
            "rows": dict(self.rows),
            "static_entities": list(self.static_entities),
            "has_footer": self.has_footer,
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
    cols = (
        "ViewBlueprint:class_identifier",
        "ViewBlueprint:display_name",
        "ViewBlueprint:space_origin",
    )
    if not all(c in names for c in cols):
        return []
    kinds, titles, origins = (batch.column(c).to_pylist() for c in cols)
    out = []
    for kind, title, origin in zip(kinds, titles, origins, strict=True):
        if kind and origin:
            out.append((str(kind[0]), str(title[0]) if title else "", str(origin[0])))
    return out


__all__ = ["RrdSummary", "read_back"]
