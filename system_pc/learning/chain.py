"""The delayed-reward chain of Fig. 2 and eq. 8: does the agent accept an errand reward?

Three states: from ``i`` the action 'stay' keeps the agent in ``i``; 'move' leads to ``j``
(a low, "errand" reward) and from ``j`` every action leads on to ``k``, which is absorbing:
every action there stays in ``k``.

Reward timing, chosen so the values are EXACTLY those of eq. 8: the reward ``r_{t+1}`` of a
transition is the reward of the state it ENTERS (the paper's "reward r_{t+1} corresponding to
s_{t+1}", §4): staying in ``i`` pays ``r_i``, entering ``j`` pays ``r_j`` once, entering or
staying in ``k`` pays ``r_k``. Hence, with the discounted return of eq. 1,

    Q(i, stay) = r_i + γ r_i + γ² r_i + ...        = r_i / (1 − γ)     (if staying is best)
    Q(i, move) = r_j + γ r_k + γ² r_k + ...        = r_j + γ r_k / (1 − γ)
    Q_max(i)   = max{ r_i / (1 − γ) ; r_j + γ r_k / (1 − γ) }          (eq. 8)

(If moving is best, Q(i, stay) = r_i + γ Q_max(i) instead, which does not change Q_max(i).)

The task is continuing; learning runs in episodes that start in ``i`` and are truncated after
a fixed number of steps (time limit, no terminal update), so every value keeps bootstrapping.
`main` is the ``chain`` experiment: it learns several (γ, r_i, r_j, r_k) cases, prints a table
and a JSON summary, and writes figures and a markdown report with ``--out``.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import traceback
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from system_pc.errors import AgentConfigError, SystemPcError
from system_pc.learning.agent import METHODS, Agent, AgentConfig

STATE_I, STATE_J, STATE_K = 0, 1, 2
STATE_NAMES = ("i", "j", "k")
ACTION_STAY, ACTION_MOVE = 0, 1
ACTION_NAMES = ("stay", "move")
N_STATES, N_ACTIONS = 3, 2


class ChainEnv:
    """The deterministic 3-state chain of Fig. 2 (reward = reward of the state entered)."""

    def __init__(self, r_i: float, r_j: float, r_k: float) -> None:
        for name, value in (("r_i", r_i), ("r_j", r_j), ("r_k", r_k)):
            if not math.isfinite(value):
                raise AgentConfigError(f"chain reward {name} must be finite, got {value!r}")
        self.r_i, self.r_j, self.r_k = float(r_i), float(r_j), float(r_k)
        self.state = STATE_I

    def reset(self) -> int:
        self.state = STATE_I
        return self.state

    def step(self, action: int) -> tuple[int, float]:
        """Apply ``action``; returns (next state, reward r_{t+1} of entering it)."""
        if action not in (ACTION_STAY, ACTION_MOVE):
            raise AgentConfigError(f"chain action must be 0 (stay) or 1 (move), got {action!r}")
        if self.state == STATE_I:
            nxt, reward = (STATE_I, self.r_i) if action == ACTION_STAY else (STATE_J, self.r_j)
        else:  # from j every action goes on to k; k is absorbing
            nxt, reward = STATE_K, self.r_k
        self.state = nxt
        return nxt, reward


def eq8_values(gamma: float, r_i: float, r_j: float, r_k: float) -> tuple[float, float]:
    """The two candidates of eq. 8: (stay forever, accept the errand then r_k forever)."""
    if not 0.0 <= gamma < 1.0:
        raise AgentConfigError(f"eq. 8 needs 0 <= gamma < 1, got {gamma!r}")
    return r_i / (1.0 - gamma), r_j + gamma * r_k / (1.0 - gamma)


def eq8_qmax(gamma: float, r_i: float, r_j: float, r_k: float) -> float:
    """Eq. 8: ``Q_max(i) = max{ r_i/(1-γ) ; r_j + γ r_k/(1-γ) }``."""
    return max(eq8_values(gamma, r_i, r_j, r_k))


@dataclass(frozen=True)
class ChainResult:
    """Outcome of learning one chain case."""

    gamma: float
    r_i: float
    r_j: float
    r_k: float
    method: str
    n_actions: int
    q: list[list[float]]  # learned Q, rows i, j, k; columns stay, move
    q_max_i: float  # learned max_a Q(i, a)
    expected: float  # eq. 8
    relative_error: float
    learned_best: str  # greedy action at i after learning
    expected_best: str  # 'move' when accepting the errand reward wins

    @property
    def reproduced(self) -> bool:
        """Within 1 % of eq. 8 and the same decision (accept the errand or stay)."""
        return self.relative_error <= 0.01 and self.learned_best == self.expected_best


def learn_chain(
    gamma: float,
    r_i: float,
    r_j: float,
    r_k: float,
    *,
    method: str = "q-learning",
    n_actions: int | None = None,
    alpha: float = 0.5,
    episode_steps: int = 10,
    seed: int = 0,
    record_every: int = 0,
) -> tuple[ChainResult, np.ndarray]:
    """Learn the chain with the `Agent`; returns the result and the Q(i, .) curve.

    Exploration: epsilon falls linearly from 1 to 0 over the first 60 % of the actions, then
    the agent acts greedily (so SARSA, which learns the values of the policy it follows, ends on
    the greedy policy's values = eq. 8). ``n_actions`` defaults to enough for
    the slowest contraction ``(1 - alpha (1 - γ))`` to shrink errors far below 1 %.
    The curve has rows (action index, Q(i, stay), Q(i, move)) every ``record_every`` actions.
    """
    stay, move = eq8_values(gamma, r_i, r_j, r_k)
    if n_actions is None:
        # errors contract by (1 - alpha (1 - gamma)) per update of a self-loop value; aim for
        # ~1e-6 after the exploration phase, with ~1/3 of the updates falling on each value
        per_update = math.log(max(1.0 - alpha * (1.0 - gamma), 1e-12))
        needed = math.ceil(math.log(1e-6) / per_update) if per_update < 0 else 1
        n_actions = int(min(max(20_000, 8 * needed * episode_steps // 3), 2_000_000))
    config = AgentConfig(
        n_actions=N_ACTIONS,
        alpha=alpha,
        gamma=gamma,
        epsilon=1.0,
        epsilon_final=0.0,
        epsilon_decay_actions=max(1, int(0.6 * n_actions)),
        method=method,
        trace_length=1,
    )
    env = ChainEnv(r_i, r_j, r_k)
    agent = Agent(config, np.random.default_rng(seed), n_states=N_STATES)
    curve: list[tuple[float, float, float]] = []
    state = env.reset()
    action = agent.act(state, None)
    t_in_episode = 0
    for t in range(1, n_actions):
        state, reward = env.step(action)
        t_in_episode += 1
        if t_in_episode >= episode_steps:
            # time limit: learn from the last transition, then start again in i
            agent.act(state, reward)
            agent.truncate_episode()
            state = env.reset()
            action = agent.act(state, None)
            t_in_episode = 0
        else:
            action = agent.act(state, reward)
        if record_every and t % record_every == 0:
            row = agent.table.q[STATE_I]
            curve.append((float(t), float(row[ACTION_STAY]), float(row[ACTION_MOVE])))
    q = agent.table.q.copy()
    q_max_i = float(q[STATE_I].max())
    expected = max(stay, move)
    rel = abs(q_max_i - expected) / max(abs(expected), 1e-12)
    result = ChainResult(
        gamma=float(gamma),
        r_i=float(r_i),
        r_j=float(r_j),
        r_k=float(r_k),
        method=method,
        n_actions=n_actions,
        q=q.tolist(),
        q_max_i=q_max_i,
        expected=expected,
        relative_error=rel,
        learned_best=ACTION_NAMES[int(np.argmax(q[STATE_I]))],
        expected_best="move" if move > stay else "stay",
    )
    return result, np.array(curve, dtype=np.float64).reshape(-1, 3)


def learn_chain_q_max(gamma: float, r_i: float, r_j: float, r_k: float, **kwargs: Any) -> float:
    """Learned ``Q_max(i)`` for one case (see `learn_chain` for the options)."""
    return learn_chain(gamma, r_i, r_j, r_k, **kwargs)[0].q_max_i


#: Default cases: (γ, r_i, r_j, r_k) — two where accepting the errand wins, two where staying
#: wins, one myopic (γ = 0).
DEFAULT_CASES: tuple[tuple[float, float, float, float], ...] = (
    (0.9, 1.0, -5.0, 2.0),  # move: -5 + 0.9*20 = 13 > 10
    (0.99, 0.5, -10.0, 1.0),  # move: -10 + 99 = 89 > 50
    (0.5, 1.0, -5.0, 2.0),  # stay: 2 > -3
    (0.95, 0.5, -10.0, 1.0),  # stay: 10 > 9
    (0.0, 1.0, -1.0, 5.0),  # stay: myopic, 1 > -1
)


def _write_outputs(out: Path, results: list[ChainResult], curves: list[np.ndarray]) -> list[str]:
    out.mkdir(parents=True, exist_ok=True)
    written = []
    summary = {
        "experiment": "chain",
        "reproduced": all(r.reproduced for r in results),
        "cases": [asdict(r) | {"reproduced": r.reproduced} for r in results],
    }
    (out / "chain.json").write_text(json.dumps(summary, indent=2) + "\n", encoding="utf-8")
    written.append(str(out / "chain.json"))
    lines = [
        "# Chain experiment (Fig. 2, eq. 8)",
        "",
        "Paper's finding: the learned value of state i is eq. 8, "
        "Q_max(i) = max{ r_i/(1-γ) ; r_j + γ r_k/(1-γ) }, so with γ near 1 the agent "
        "accepts the errand reward r_j to reach r_k.",
        "",
        "| γ | r_i | r_j | r_k | method | actions | learned Q_max(i) | eq. 8 | rel. error | "
        "learned best | eq. 8 best | reproduced |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in results:
        lines.append(
            f"| {r.gamma} | {r.r_i} | {r.r_j} | {r.r_k} | {r.method} | {r.n_actions} | "
            f"{r.q_max_i:.4f} | {r.expected:.4f} | {100 * r.relative_error:.3f} % | "
            f"{r.learned_best} | {r.expected_best} | {'yes' if r.reproduced else 'NO'} |"
        )
    verdict = "REPRODUCED" if summary["reproduced"] else "NOT reproduced"
    lines += ["", f"Result: {verdict} (criterion: within 1 % of eq. 8 and the same decision)."]
    (out / "chain.md").write_text("\n".join(lines) + "\n", encoding="utf-8")
    written.append(str(out / "chain.md"))
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:  # pragma: no cover - matplotlib is a dependency
        return written
    fig, axes = plt.subplots(len(results), 1, figsize=(7, 2.4 * len(results)), squeeze=False)
    for ax, r, curve in zip(axes[:, 0], results, curves, strict=True):
        stay, move = eq8_values(r.gamma, r.r_i, r.r_j, r.r_k)
        if curve.size:
            ax.plot(curve[:, 0], curve[:, 1], label="Q(i, stay)")
            ax.plot(curve[:, 0], curve[:, 2], label="Q(i, move)")
        ax.axhline(stay, ls=":", c="C0", label="r_i/(1-γ)")
        ax.axhline(move, ls=":", c="C1", label="r_j + γ r_k/(1-γ)")
        ax.set_title(f"γ={r.gamma} r_i={r.r_i} r_j={r.r_j} r_k={r.r_k} ({r.method})", fontsize=9)
        ax.set_xlabel("actions")
        ax.legend(fontsize=7, loc="lower right")
    fig.tight_layout()
    fig.savefig(out / "chain.png", dpi=100)
    plt.close(fig)
    written.append(str(out / "chain.png"))
    return written


def main(argv: list[str] | None = None) -> int:
    """``chain`` experiment. Exit 0: reproduced, 1: not reproduced, 2: bad arguments."""
    parser = argparse.ArgumentParser(
        prog="rlsteer experiment chain",
        description="Learn the delayed-reward chain of Fig. 2 and compare Q_max(i) with eq. 8.",
    )
    parser.add_argument("--gamma", type=float, help="discount factor (with --r-i/--r-j/--r-k)")
    parser.add_argument("--r-i", type=float, help="reward for staying in i")
    parser.add_argument("--r-j", type=float, help="errand reward on entering j")
    parser.add_argument("--r-k", type=float, help="reward in the absorbing state k")
    parser.add_argument("--method", choices=METHODS, default="q-learning")
    parser.add_argument("--alpha", type=float, default=0.5, help="learning rate (eq. 4)")
    parser.add_argument("--actions", type=int, default=None, help="actions per case")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path, help="folder for chain.json, chain.md, chain.png")
    parser.add_argument("--json", action="store_true", help="print a JSON summary last")
    parser.add_argument("--debug", action="store_true", help="tracebacks on errors")
    args = parser.parse_args(argv)
    custom = [args.gamma, args.r_i, args.r_j, args.r_k]
    if any(v is not None for v in custom) and not all(v is not None for v in custom):
        parser.error("--gamma, --r-i, --r-j and --r-k go together")
    cases = [tuple(custom)] if custom[0] is not None else list(DEFAULT_CASES)
    try:
        results, curves = [], []
        for gamma, r_i, r_j, r_k in cases:
            assert gamma is not None and r_i is not None and r_j is not None and r_k is not None
            n = args.actions
            res, curve = learn_chain(
                gamma,
                r_i,
                r_j,
                r_k,
                method=args.method,
                n_actions=n,
                alpha=args.alpha,
                seed=args.seed,
                record_every=max(1, (n or 20_000) // 400) if args.out else 0,
            )
            results.append(res)
            curves.append(curve)
            print(
                f"γ={gamma:<5} r_i={r_i:<5} r_j={r_j:<6} r_k={r_k:<5} "
                f"Q_max(i) learned {res.q_max_i:10.4f}  eq.8 {res.expected:10.4f}  "
                f"err {100 * res.relative_error:6.3f} %  best {res.learned_best:<4} "
                f"(eq.8: {res.expected_best})  {'ok' if res.reproduced else 'NOT REPRODUCED'}"
            )
        written = _write_outputs(args.out, results, curves) if args.out else []
    except (SystemPcError, OSError, ValueError) as exc:
        if args.debug:
            traceback.print_exc()
        print(f"error: {exc}", file=sys.stderr)
        return 2
    reproduced = all(r.reproduced for r in results)
    print(f"chain: {'reproduced' if reproduced else 'NOT reproduced'} ({len(results)} cases)")
    if args.json:
        print(
            json.dumps(
                {
                    "experiment": "chain",
                    "reproduced": reproduced,
                    "files": written,
                    "cases": [asdict(r) | {"reproduced": r.reproduced} for r in results],
                }
            )
        )
    return 0 if reproduced else 1


if __name__ == "__main__":
    sys.exit(main())
