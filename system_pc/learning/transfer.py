"""Transfer learning: one vehicle's knowledge base as the start of another vehicle's.

The Q-values, situations and other arrays carry over; the lineage in the metadata records
where they came from, so a knowledge base tells which vehicles learned it.
"""

from __future__ import annotations

import os
from dataclasses import replace
from typing import Any

import numpy as np

from system_pc.learning.knowledge import KnowledgeSnapshot, load_knowledge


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
