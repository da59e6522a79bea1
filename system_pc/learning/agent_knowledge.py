"""The bridge between the agent and the knowledge base: an `Agent` as a snapshot, and back.

`agent_snapshot` stores the agent's table, TDerr trace, counters and random generator state
(plus whatever the other components hand over); `restore_agent` rebuilds an agent that
continues where the saved one stopped (resume) or starts from another's values (transfer,
`system_pc.learning.transfer`).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

from system_pc.errors import KnowledgeError
from system_pc.learning.agent import AGENT_COUNTERS, Agent, AgentConfig
from system_pc.learning.knowledge import DEFAULT_VEHICLE, KnowledgeSnapshot
from system_pc.learning.smoothness import SmoothnessTracker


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
