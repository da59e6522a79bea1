"""Benchmark: one Smoothness evaluation, the agent's cost per action, knowledge save/load.

Prints figures (never asserts them): the batched count-weighted smoother over 1,000 and 10,000
situations x 11 actions (with scipy's make_smoothing_spline per row for comparison), the
Agent.act cost per action (tabular SARSA / Q-learning, kNN sharing with k = 5), and the time to
save and load a knowledge base. ``python bench/smoothness.py [--json]``.
"""

from __future__ import annotations

import argparse
import json
import platform
import tempfile
import time
from collections.abc import Callable
from functools import partial
from pathlib import Path

import numpy as np
from scipy.interpolate import make_smoothing_spline

from system_pc.learning.agent import Agent, AgentConfig
from system_pc.learning.checkpoint import Checkpointer
from system_pc.learning.knowledge import KnowledgeSnapshot, load_knowledge, save_knowledge
from system_pc.learning.smoothness import DEFAULT_LAM, smoothness


def _best_of(fn: Callable[[], object], repeats: int) -> float:
    """Best wall time of ``repeats`` calls [s] (the least disturbed by other load)."""
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def _table(n: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    x = np.arange(11.0)
    q = -0.05 * (x - rng.uniform(0, 10, (n, 1))) ** 2 + rng.normal(scale=0.3, size=(n, 11))
    counts = rng.integers(0, 60, size=(n, 11))
    return q, counts


def bench_smoothness(rng: np.random.Generator) -> dict[str, float]:
    out: dict[str, float] = {}
    for n in (1_000, 10_000):
        q, counts = _table(n, rng)
        smoothness(q, counts, DEFAULT_LAM, 5)
        out[f"smoothness_{n}_ms"] = 1e3 * _best_of(
            partial(smoothness, q, counts, DEFAULT_LAM, 5), 20 if n == 1_000 else 5
        )
    q, counts = _table(1_000, rng)
    x = np.arange(11.0)

    def scipy_rows() -> float:
        total = 0.0
        for row, c in zip(q, counts, strict=True):
            vis = c >= 5
            if vis.sum() < 5:
                continue
            w = np.maximum(c[vis], 1) / np.maximum(c[vis], 1).mean()
            fit = make_smoothing_spline(x[vis], row[vis], w=w, lam=DEFAULT_LAM)(x[vis])
            total += float(np.sum((row[vis] - fit) ** 2))
        return total

    out["scipy_per_row_1000_ms"] = 1e3 * _best_of(scipy_rows, 3)
    ours = smoothness(q, counts, DEFAULT_LAM, 5)
    out["scipy_vs_batched_rel_diff"] = abs(scipy_rows() - ours) / max(ours, 1e-300)
    return out


def bench_agent(rng: np.random.Generator, n_actions: int = 50_000) -> dict[str, float]:
    out: dict[str, float] = {}
    n_states = 1_000
    states = rng.integers(0, n_states, size=n_actions)
    rewards = rng.normal(size=n_actions)
    neigh = [
        [(int(s), 0.0)] + [(int((s + j) % n_states), 0.1 * j) for j in range(1, 5)]
        for s in states[:n_actions]
    ]
    for name, cfg, use_neigh in (
        ("sarsa", AgentConfig(epsilon=0.1), False),
        ("q_learning", AgentConfig(epsilon=0.1, method="q-learning"), False),
        ("sarsa_knn5", AgentConfig(epsilon=0.1, k_share=5), True),
    ):
        agent = Agent(cfg, np.random.default_rng(0), n_states=n_states)

        def run(agent: Agent = agent, use_neigh: bool = use_neigh) -> None:
            reward = None
            for t in range(n_actions):
                agent.act(int(states[t]), reward, neighbours=neigh[t] if use_neigh else None)
                reward = float(rewards[t])

        out[f"agent_{name}_us_per_action"] = 1e6 * _best_of(run, 2) / n_actions
    return out


def bench_knowledge(rng: np.random.Generator) -> dict[str, float]:
    out: dict[str, float] = {}
    with tempfile.TemporaryDirectory() as tmp:
        for n in (1_000, 10_000):
            q, counts = _table(n, rng)
            snap = KnowledgeSnapshot(
                q=q,
                counts=counts,
                situations=rng.normal(size=(n, 16)).astype(np.float32),
                history={"tderr": np.column_stack([np.arange(10_000), rng.normal(size=10_000)])},
            )
            path = Path(tmp) / f"kb{n}.db"

            def save_new(p: Path = path, snap: KnowledgeSnapshot = snap) -> None:
                p.unlink(missing_ok=True)
                save_knowledge(p, snap)

            out[f"save_new_{n}_ms"] = 1e3 * _best_of(save_new, 3)
            # replacing an existing file first validates it (a full load)
            out[f"save_replace_{n}_ms"] = 1e3 * _best_of(partial(save_knowledge, path, snap), 3)
            # a Checkpointer recognises the file it wrote itself and skips that validation
            cp = Checkpointer(path, partial(lambda s: s, snap))
            cp.checkpoint()
            out[f"checkpoint_{n}_ms"] = 1e3 * _best_of(cp.checkpoint, 3)
            out[f"load_{n}_ms"] = 1e3 * _best_of(partial(load_knowledge, path), 3)
            out[f"file_{n}_kib"] = path.stat().st_size / 1024
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--json", action="store_true", help="print a JSON summary last")
    args = parser.parse_args(argv)
    rng = np.random.default_rng(0)
    print(f"python {platform.python_version()}, numpy {np.__version__}, {platform.machine()}")
    results: dict[str, float] = {}
    s = bench_smoothness(rng)
    results.update(s)
    print(
        "Smoothness, one evaluation (count-weighted, lam=0.1, min_count=5):\n"
        f"  1,000 situations x 11 actions : {s['smoothness_1000_ms']:8.2f} ms (batched solve)\n"
        f"  10,000 situations x 11 actions: {s['smoothness_10000_ms']:8.2f} ms (batched solve)\n"
        f"  1,000 situations, scipy make_smoothing_spline per row: "
        f"{s['scipy_per_row_1000_ms']:8.1f} ms (relative difference of the sums "
        f"{s['scipy_vs_batched_rel_diff']:.1e})"
    )
    a = bench_agent(rng)
    results.update(a)
    print(
        "Agent.act (choose + TD update) per action, 1,000 situations:\n"
        f"  SARSA tabular          : {a['agent_sarsa_us_per_action']:6.1f} us\n"
        f"  Q-learning tabular     : {a['agent_q_learning_us_per_action']:6.1f} us\n"
        f"  SARSA, kNN sharing k=5 : {a['agent_sarsa_knn5_us_per_action']:6.1f} us"
    )
    k = bench_knowledge(rng)
    results.update(k)
    print("Knowledge base (atomic save: temp file, integrity check, fsync, replace):")
    for n in (1_000, 10_000):
        print(
            f"  {n:>6,} situations: new file {k[f'save_new_{n}_ms']:6.1f} ms, "
            f"replace (validates old) {k[f'save_replace_{n}_ms']:6.1f} ms, "
            f"checkpoint {k[f'checkpoint_{n}_ms']:6.1f} ms, load {k[f'load_{n}_ms']:6.1f} ms, "
            f"{k[f'file_{n}_kib']:.0f} KiB"
        )
    if args.json:
        print(json.dumps({"bench": "smoothness", **results}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
