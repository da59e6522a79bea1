"""The RL agent: tabular SARSA / Q-learning over situations x steering commands (paper §5).

The paper's learner is deliberately plain: a table ``Q(s, a)`` over the situations the
situation database has met so far and the 11 steering commands, updated from evaluative
feedback only (no teaching) with the TD error of eq. 3 and the step of eq. 4, and an
epsilon-greedy policy (eq. 7) that mixes exploration into driving.

The core is a handful of pure functions over numpy arrays (`td_error`, `sarsa_update`,
`q_learning_update`, `epsilon_greedy`, `greedy`) so the maths is testable with hand-computed
numbers. `QTable` holds the values and the per-(s, a) update counts the Smoothness measure needs
(§6.2), and grows when the situation database adds situations online. `Agent` is the online
loop: each call to `Agent.act` hands it the reward of the previous transition and the new
state; it picks the next action and updates the previous (s, a).

Optional kNN value sharing (``k_share > 1``): the value of a situation is the weighted mean of
the rows of its k nearest stored situations, ``Q~(s, .) = sum_n w_n Q(n, .)`` with
``w_n ∝ exp(-d_n^2 / h^2)`` normalised to sum 1, and the TD step is spread over the same rows
in proportion to their weights (``Q(n, a) += alpha * w_n * TDerr``) — the gradient of that
linear average, i.e. kNN-TD. With ``k_share == 1`` it is exactly the plain table. The update
count is incremented only for the matched situation (the one the agent was really in), so the
Smoothness measure still hides values no situation has actually confirmed.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass, fields
from typing import Any

import numpy as np

from system_pc.errors import AgentConfigError, LearningError

METHODS = ("sarsa", "q-learning")

#: Names (in order) of the integer counters in `Agent.to_arrays()["counters"]`.
AGENT_COUNTERS = (
    "n_actions_taken",
    "n_updates",
    "n_episodes",
    "n_random_actions",
    "n_skipped_updates",
    "n_orphan_rewards",
)


# --------------------------------------------------------------------------------------------
# Configuration


def _is_int(value: object) -> bool:
    return isinstance(value, int | np.integer) and not isinstance(value, bool | np.bool_)


def _is_real(value: object) -> bool:
    return isinstance(value, int | float | np.integer | np.floating) and not isinstance(
        value, bool | np.bool_
    )


@dataclass(frozen=True)
class AgentConfig:
    """Learning parameters of the agent. All values are dimensionless unless stated.

    - ``n_actions``: number of steering commands (paper: 11, index 0 = sharp left).
    - ``alpha``: learning rate of eq. 4, in (0, 1].
    - ``gamma``: discount factor of eq. 1-3, in [0, 1].
    - ``epsilon``: exploration probability of eq. 7, in [0, 1]; the START of the schedule.
    - ``method``: ``"sarsa"`` (eq. 3 bootstraps on the action actually chosen next) or
      ``"q-learning"`` (bootstraps on ``max_a Q(s', a)``, eq. 5).
    - ``epsilon_final`` / ``epsilon_decay_actions``: optional linear schedule; epsilon falls
      from ``epsilon`` to ``epsilon_final`` over the first ``epsilon_decay_actions`` actions
      and stays there. ``epsilon_final=None`` keeps epsilon constant.
    - ``k_share``: number of nearest situations sharing values (1 = plain tabular).
    - ``share_bandwidth``: ``h`` of the sharing weight ``exp(-d^2/h^2)``, in the distance
      units of the situation database (ACSD space).
    - ``initial_q``: value of a never-updated Q entry (also of situations added later).
    - ``trace_length``: number of most recent TD errors kept in the ring buffer.
    """

    n_actions: int = 11
    alpha: float = 0.1
    gamma: float = 0.9
    epsilon: float = 0.1
    method: str = "sarsa"
    epsilon_final: float | None = None
    epsilon_decay_actions: int = 0
    k_share: int = 1
    share_bandwidth: float = 1.0
    initial_q: float = 0.0
    trace_length: int = 10_000

    def __post_init__(self) -> None:
        def fail(name: str, why: str) -> None:
            raise AgentConfigError(
                f"agent config field '{name}': {why} (got {getattr(self, name)!r})"
            )

        for name in ("n_actions", "epsilon_decay_actions", "k_share", "trace_length"):
            if not _is_int(getattr(self, name)):
                fail(name, "must be an integer")
        for name in ("alpha", "gamma", "epsilon", "share_bandwidth", "initial_q"):
            value = getattr(self, name)
            if not _is_real(value) or not math.isfinite(float(value)):
                fail(name, "must be a finite number")
            object.__setattr__(self, name, float(value))
        for name in ("n_actions", "epsilon_decay_actions", "k_share", "trace_length"):
            object.__setattr__(self, name, int(getattr(self, name)))
        if self.n_actions < 1:
            fail("n_actions", "must be >= 1")
        if not 0.0 < self.alpha <= 1.0:
            fail("alpha", "must be in (0, 1]")
        if not 0.0 <= self.gamma <= 1.0:
            fail("gamma", "must be in [0, 1]")
        if not 0.0 <= self.epsilon <= 1.0:
            fail("epsilon", "must be in [0, 1]")
        if not isinstance(self.method, str) or self.method not in METHODS:
            fail("method", f"must be one of {', '.join(METHODS)}")
        if self.epsilon_final is not None:
            if not _is_real(self.epsilon_final) or not math.isfinite(float(self.epsilon_final)):
                fail("epsilon_final", "must be a finite number or None")
            object.__setattr__(self, "epsilon_final", float(self.epsilon_final))
            assert self.epsilon_final is not None
            if not 0.0 <= self.epsilon_final <= 1.0:
                fail("epsilon_final", "must be in [0, 1]")
            if self.epsilon_decay_actions < 1:
                fail("epsilon_decay_actions", "must be >= 1 when epsilon_final is set")
        elif self.epsilon_decay_actions < 0:
            fail("epsilon_decay_actions", "must be >= 0")
        if self.k_share < 1:
            fail("k_share", "must be >= 1 (1 = plain tabular)")
        if self.share_bandwidth <= 0.0:
            fail("share_bandwidth", "must be > 0")
        if self.trace_length < 1:
            fail("trace_length", "must be >= 1")

    def epsilon_at(self, n_actions_taken: int) -> float:
        """Exploration probability for the action chosen after ``n_actions_taken`` actions."""
        if self.epsilon_final is None:
            return self.epsilon
        frac = min(max(n_actions_taken, 0) / self.epsilon_decay_actions, 1.0)
        return self.epsilon + (self.epsilon_final - self.epsilon) * frac

    @property
    def sharing(self) -> bool:
        """True when kNN value sharing is on (``k_share > 1``)."""
        return self.k_share > 1

    @classmethod
    def from_mapping(cls, data: Mapping[str, Any]) -> AgentConfig:
        """Build from a TOML/JSON table; unknown or mistyped fields raise `AgentConfigError`."""
        if not isinstance(data, Mapping):
            raise AgentConfigError(f"agent config must be a table, got {type(data).__name__}")
        known = {f.name for f in fields(cls)}
        unknown = sorted(str(k) for k in data if k not in known)
        if unknown:
            raise AgentConfigError(
                f"agent config: unknown field(s) {', '.join(unknown)}; known: {', '.join(sorted(known))}"
            )
        return cls(**dict(data))

    def to_mapping(self) -> dict[str, Any]:
        """Plain dict (JSON/TOML-ready) that `from_mapping` reads back."""
        return asdict(self)


# --------------------------------------------------------------------------------------------
# Pure core


def td_error(r_next: float, q_next: float, q_sa: float, gamma: float) -> float:
    """Eq. 3: ``TDerr = r_{t+1} + gamma * Q(s_{t+1}, a_{t+1}) - Q(s_t, a_t)``."""
    return float(r_next + gamma * q_next - q_sa)


def sarsa_update(
    q: np.ndarray,
    counts: np.ndarray,
    s: int,
    a: int,
    r_next: float,
    s_next: int | None,
    a_next: int | None,
    alpha: float,
    gamma: float,
    terminal: bool = False,
) -> float:
    """SARSA step (eq. 2-4) on ``q[s, a]`` in place; returns TDerr and counts the update.

    ``terminal=True``: the transition ended the episode, the future is worth 0 (no bootstrap),
    and ``s_next``/``a_next`` are ignored (may be None).
    """
    if terminal:
        q_next = 0.0
    else:
        if s_next is None or a_next is None:
            raise LearningError("sarsa_update needs s_next and a_next unless terminal=True")
        q_next = float(q[s_next, a_next])
    err = td_error(r_next, q_next, float(q[s, a]), gamma)
    q[s, a] += alpha * err  # eq. 4
    counts[s, a] += 1
    return err


def q_learning_update(
    q: np.ndarray,
    counts: np.ndarray,
    s: int,
    a: int,
    r_next: float,
    s_next: int | None,
    alpha: float,
    gamma: float,
    terminal: bool = False,
) -> float:
    """Q-learning step: eq. 3 with ``max_a Q(s_{t+1}, a)`` (eq. 5) instead of the chosen action."""
    if terminal:
        q_next = 0.0
    else:
        if s_next is None:
            raise LearningError("q_learning_update needs s_next unless terminal=True")
        q_next = float(np.max(q[s_next]))
    err = td_error(r_next, q_next, float(q[s, a]), gamma)
    q[s, a] += alpha * err  # eq. 4
    counts[s, a] += 1
    return err


def q_max(q_row: np.ndarray) -> float:
    """Eq. 5: the best value of a state over all actions."""
    return float(np.max(q_row))


def greedy(q_row: np.ndarray, rng: np.random.Generator | None = None) -> int:
    """Eq. 6: an action with the highest value.

    Ties are broken uniformly at random with ``rng`` (so a fresh all-equal row does not always
    steer sharp left); without ``rng`` the lowest index wins, deterministically.
    """
    # on Python floats: a row is 11 values, where numpy's per-call overhead is most of the work
    values = np.asarray(q_row).tolist()
    best = max(values)
    ties = [i for i, v in enumerate(values) if v == best]
    if len(ties) == 1 or rng is None:
        return ties[0]
    return ties[int(rng.integers(len(ties)))]


def _epsilon_greedy(
    q_row: np.ndarray, epsilon: float, rng: np.random.Generator
) -> tuple[int, bool]:
    if rng.random() >= epsilon:
        return greedy(q_row, rng), False
    return int(rng.integers(len(q_row))), True


def epsilon_greedy(q_row: np.ndarray, epsilon: float, rng: np.random.Generator) -> int:
    """Eq. 7: greedy when ``rng.random() >= epsilon``, else a uniformly random action.

    The random action is drawn over ALL actions (the greedy one included), as in the paper's
    ``a = rand()``; greedy ties are broken at random with the same ``rng``.
    """
    return _epsilon_greedy(q_row, epsilon, rng)[0]


def share_weights(distances: np.ndarray, bandwidth: float) -> np.ndarray:
    """Normalised kNN weights ``w_n = exp(-d_n^2/h^2) / sum`` (shift-stable: never all zero)."""
    # on Python floats: k_share is a handful of neighbours, where numpy's call overhead dominates
    d2 = [d * d for d in np.asarray(distances, dtype=np.float64).tolist()]
    lo, h2 = min(d2), bandwidth * bandwidth
    w = [math.exp(-(x - lo) / h2) for x in d2]
    total = sum(w)
    return np.array([x / total for x in w])


def shared_values(q: np.ndarray, ids: np.ndarray, weights: np.ndarray) -> np.ndarray:
    """``Q~(s, .) = sum_n w_n Q(n, .)`` over the neighbour rows ``ids``."""
    return np.asarray(weights @ q[ids], dtype=np.float64)


# --------------------------------------------------------------------------------------------
# Q table


class QTable:
    """Q-values and per-(s, a) update counts over a GROWING set of situations.

    The situation database adds situations online, so the table grows by `ensure_states`
    (amortised: the buffers double). `q` and `counts` are views of the used rows.
    """

    def __init__(self, n_actions: int, n_states: int = 0, initial_q: float = 0.0) -> None:
        if not _is_int(n_actions) or n_actions < 1:
            raise AgentConfigError(f"QTable n_actions must be an integer >= 1, got {n_actions!r}")
        if not _is_int(n_states) or n_states < 0:
            raise LearningError(f"QTable n_states must be an integer >= 0, got {n_states!r}")
        if not math.isfinite(initial_q):
            raise AgentConfigError(f"QTable initial_q must be finite, got {initial_q!r}")
        self._n_actions = int(n_actions)
        self._initial_q = float(initial_q)
        self._n = 0
        capacity = max(16, int(n_states))
        self._q = np.full((capacity, self._n_actions), self._initial_q, dtype=np.float64)
        self._counts = np.zeros((capacity, self._n_actions), dtype=np.int64)
        self.ensure_states(int(n_states))

    @property
    def n_states(self) -> int:
        return self._n

    @property
    def n_actions(self) -> int:
        return self._n_actions

    @property
    def initial_q(self) -> float:
        return self._initial_q

    @property
    def q(self) -> np.ndarray:
        """Values, shape (n_states, n_actions), a writable view."""
        return self._q[: self._n]

    @property
    def counts(self) -> np.ndarray:
        """Update counts, shape (n_states, n_actions), a writable view."""
        return self._counts[: self._n]

    def ensure_states(self, n: int) -> None:
        """Make rows ``0 .. n-1`` exist (new rows: ``initial_q``, count 0). Never shrinks."""
        if n <= self._n:
            return
        if n > self._q.shape[0]:
            capacity = max(n, 2 * self._q.shape[0])
            q = np.full((capacity, self._n_actions), self._initial_q, dtype=np.float64)
            c = np.zeros((capacity, self._n_actions), dtype=np.int64)
            q[: self._n] = self._q[: self._n]
            c[: self._n] = self._counts[: self._n]
            self._q, self._counts = q, c
        self._n = int(n)

    def row(self, s: int) -> np.ndarray:
        """Values of one state (a view)."""
        if not 0 <= s < self._n:
            raise LearningError(f"state {s} is not in the table (0 .. {self._n - 1})")
        return self._q[s]

    def to_arrays(self) -> tuple[np.ndarray, np.ndarray]:
        """Copies of (q float64, counts int64), shape (n_states, n_actions)."""
        return self.q.copy(), self.counts.copy()

    @classmethod
    def from_arrays(cls, q: np.ndarray, counts: np.ndarray, initial_q: float = 0.0) -> QTable:
        """Rebuild a table from saved arrays (validated: shapes match, finite, counts >= 0)."""
        q = np.asarray(q, dtype=np.float64)
        counts = np.asarray(counts)
        if q.ndim != 2 or q.shape[1] < 1:
            raise LearningError(f"q must have shape (n_states, n_actions), got {q.shape}")
        if counts.shape != q.shape:
            raise LearningError(f"counts shape {counts.shape} differs from q shape {q.shape}")
        if not np.all(np.isfinite(q)):
            raise LearningError("q contains non-finite values")
        if counts.size and (counts.min() < 0 or not np.issubdtype(counts.dtype, np.integer)):
            raise LearningError("counts must be non-negative integers")
        table = cls(q.shape[1], q.shape[0], initial_q)
        table.q[...] = q
        table.counts[...] = counts.astype(np.int64)
        return table


# --------------------------------------------------------------------------------------------
# TDerr trace


class TDerrTrace:
    """The most recent TD errors (bounded ring buffer) plus running totals over all of them.

    TDerr(t) is what Figs. 4-9 plot beside the Q state space; the totals survive any length
    of run in constant memory.
    """

    def __init__(self, capacity: int) -> None:
        if capacity < 1:
            raise AgentConfigError(f"TDerr trace capacity must be >= 1, got {capacity}")
        self._steps = np.zeros(capacity, dtype=np.int64)
        self._values = np.zeros(capacity, dtype=np.float64)
        self._next = 0
        self.count = 0
        self.total = 0.0
        self.total_abs = 0.0
        self.total_sq = 0.0

    @property
    def capacity(self) -> int:
        return int(self._values.size)

    def append(self, step: int, tderr: float) -> None:
        i = self._next
        self._steps[i] = step
        self._values[i] = tderr
        self._next = (i + 1) % self._values.size
        self.count += 1
        self.total += tderr
        self.total_abs += abs(tderr)
        self.total_sq += tderr * tderr

    def _order(self) -> np.ndarray:
        n = min(self.count, self.capacity)
        if self.count <= self.capacity:
            return np.arange(n)
        return (np.arange(n) + self._next) % self.capacity

    def steps(self) -> np.ndarray:
        """Action index of each kept TD error, oldest first."""
        return self._steps[self._order()].copy()

    def values(self) -> np.ndarray:
        """The kept TD errors, oldest first."""
        return self._values[self._order()].copy()

    @property
    def mean_abs(self) -> float:
        return self.total_abs / self.count if self.count else 0.0

    @property
    def rms(self) -> float:
        return math.sqrt(self.total_sq / self.count) if self.count else 0.0

    def to_arrays(self) -> dict[str, np.ndarray]:
        return {
            "tderr_step": self.steps(),
            "tderr": self.values(),
            "tderr_totals": np.array(
                [float(self.count), self.total, self.total_abs, self.total_sq], dtype=np.float64
            ),
        }

    @classmethod
    def from_arrays(cls, capacity: int, arrays: Mapping[str, np.ndarray]) -> TDerrTrace:
        trace = cls(capacity)
        steps = np.asarray(arrays.get("tderr_step", np.zeros(0)), dtype=np.int64)
        values = np.asarray(arrays.get("tderr", np.zeros(0)), dtype=np.float64)
        if steps.shape != values.shape or steps.ndim != 1:
            raise LearningError("tderr_step and tderr must be 1-D arrays of equal length")
        for st, v in zip(steps[-capacity:], values[-capacity:], strict=True):
            trace.append(int(st), float(v))
        totals = arrays.get("tderr_totals")
        if totals is not None:
            t = np.asarray(totals, dtype=np.float64)
            if t.shape != (4,):
                raise LearningError("tderr_totals must have 4 values (count, sum, sum_abs, sum_sq)")
            trace.count = max(int(t[0]), trace.count)
            trace.total, trace.total_abs, trace.total_sq = float(t[1]), float(t[2]), float(t[3])
        return trace


# --------------------------------------------------------------------------------------------
# Online agent


def _distance_then_id(item: tuple[int, float]) -> tuple[float, int]:
    return item[1], item[0]


@dataclass
class _Pending:
    """The (s, a) whose reward has not arrived yet, with its sharing neighbourhood."""

    state: int
    action: int
    ids: np.ndarray | None
    weights: np.ndarray | None


class Agent:
    """Online SARSA / Q-learning agent over a growing situation table.

    Protocol per perception cycle: ``a = agent.act(state, reward)`` where ``reward`` is
    ``r_{t+1}`` of the transition caused by the previous action (None on the first state of an
    episode) and ``state`` is ``s_{t+1}``. The agent picks ``a_{t+1}`` epsilon-greedily (eq. 7)
    and updates ``Q(s_t, a_t)`` (eq. 2-4).

    Episode ends: ``act(state, reward, terminal=True)`` means the transition that produced
    ``reward`` ended the episode (updated without bootstrap) and ``state`` is the first state
    of the NEXT episode; `end_episode` does the terminal update when no next state follows;
    `truncate_episode` drops the pending (s, a) without any update (time limit, reset by hand).

    Bad input never corrupts the table: a non-finite reward, a negative state or bad
    neighbours raise `LearningError`; a missing reward (``None`` while an (s, a) is pending,
    e.g. perception failed on a frame) drops that update and counts it in
    ``n_skipped_updates``; a reward with nothing pending is counted in ``n_orphan_rewards``.
    """

    def __init__(
        self,
        config: AgentConfig,
        rng: np.random.Generator,
        *,
        n_states: int = 0,
        learn: bool = True,
        table: QTable | None = None,
    ) -> None:
        if not isinstance(rng, np.random.Generator):
            raise AgentConfigError("Agent needs an injected numpy.random.Generator")
        self.config = config
        self.rng = rng
        if table is None:
            table = QTable(config.n_actions, n_states, config.initial_q)
        elif table.n_actions != config.n_actions:
            raise AgentConfigError(
                f"table has {table.n_actions} actions, config.n_actions is {config.n_actions}"
            )
        else:
            table.ensure_states(n_states)
        self.table = table
        self.trace = TDerrTrace(config.trace_length)
        self.learn = bool(learn)
        #: exploration probability used while ``learn`` is False (0 = pure greedy evaluation)
        self.eval_epsilon = 0.0
        self.n_actions_taken = 0
        self.n_updates = 0
        self.n_episodes = 0
        self.n_random_actions = 0
        self.n_skipped_updates = 0
        self.n_orphan_rewards = 0
        self.last_tderr: float | None = None
        self._pending: _Pending | None = None

    # -- helpers -----------------------------------------------------------------------------

    @property
    def epsilon(self) -> float:
        """Exploration probability the next action will use."""
        if not self.learn:
            return self.eval_epsilon
        return self.config.epsilon_at(self.n_actions_taken)

    @property
    def pending(self) -> tuple[int, int] | None:
        """The (state, action) waiting for its reward, if any."""
        p = self._pending
        return None if p is None else (p.state, p.action)

    @staticmethod
    def _check_state(state: int) -> int:
        if not _is_int(state) or state < 0:
            raise LearningError(f"state must be an integer >= 0, got {state!r}")
        return int(state)

    def _neighbourhood(
        self, state: int, neighbours: Sequence[tuple[int, float]] | None
    ) -> tuple[np.ndarray | None, np.ndarray | None]:
        """(ids, weights) of the k_share nearest situations, or (None, None) = plain tabular."""
        k = self.config.k_share
        if k == 1 or not neighbours:
            return None, None
        seen: dict[int, float] = {}
        # the common case (the situation database's own (int, float) pairs) checked cheaply;
        # anything else goes through the full validation below, with its clear errors
        try:
            for sid, dist in neighbours:
                if type(sid) is not int or sid < 0 or type(dist) is not float or not 0.0 <= dist < math.inf:
                    raise TypeError
                if sid not in seen or dist < seen[sid]:
                    seen[sid] = dist
        except (TypeError, ValueError):
            seen = self._checked_neighbours(neighbours)
        seen.setdefault(state, 0.0)
        nearest = sorted(seen.items(), key=_distance_then_id)[:k]
        if all(sid != state for sid, _ in nearest):
            # the matched situation always takes part: it replaces the farthest neighbour
            nearest = [*nearest[:-1], (state, seen[state])]
        ids = np.array([sid for sid, _ in nearest], dtype=np.intp)
        weights = share_weights(np.array([d for _, d in nearest]), self.config.share_bandwidth)
        return ids, weights

    def _checked_neighbours(self, neighbours: Sequence[tuple[int, float]]) -> dict[int, float]:
        """Validate (state, distance) pairs; the nearest distance per state."""
        seen: dict[int, float] = {}
        for item in neighbours:
            try:
                sid, dist = item
            except (TypeError, ValueError):
                raise LearningError(f"neighbour must be (state, distance), got {item!r}") from None
            sid = self._check_state(sid)
            if not _is_real(dist) or not math.isfinite(float(dist)) or float(dist) < 0.0:
                raise LearningError(f"neighbour distance must be finite and >= 0, got {dist!r}")
            d = float(dist)
            if sid not in seen or d < seen[sid]:
                seen[sid] = d
        return seen

    def _values(self, state: int, ids: np.ndarray | None, weights: np.ndarray | None) -> np.ndarray:
        if ids is None or weights is None:
            return self.table._q[state]
        return shared_values(self.table._q, ids, weights)

    def _update(
        self,
        reward: float,
        state: int,
        ids: np.ndarray | None,
        weights: np.ndarray | None,
        action: int | None,
        terminal: bool,
        values: np.ndarray | None = None,
    ) -> float:
        """TD step (eq. 2-4) on the pending (s, a); ``state``/``action`` is (s', a').

        ``values``: Q~(s', .) when the caller already has it (SARSA chose a' from it)."""
        p = self._pending
        assert p is not None
        cfg = self.config
        q, counts = self.table._q, self.table._counts
        if p.ids is None and ids is None:
            # plain tabular: exactly the pure functions
            if cfg.method == "sarsa":
                err = sarsa_update(
                    q,
                    counts,
                    p.state,
                    p.action,
                    reward,
                    state,
                    action,
                    cfg.alpha,
                    cfg.gamma,
                    terminal,
                )
            else:
                err = q_learning_update(
                    q, counts, p.state, p.action, reward, state, cfg.alpha, cfg.gamma, terminal
                )
        else:
            if terminal:
                q_next = 0.0
            else:
                if values is None:
                    values = self._values(state, ids, weights)
                q_next = float(values[action]) if cfg.method == "sarsa" else float(values.max())
            p_ids = np.array([p.state]) if p.ids is None else p.ids
            p_w = np.ones(1) if p.weights is None else p.weights
            err = td_error(reward, q_next, float(p_w @ q[p_ids, p.action]), cfg.gamma)
            q[p_ids, p.action] += cfg.alpha * p_w * err  # eq. 4, spread by the kNN weights
            counts[p.state, p.action] += 1
        self.n_updates += 1
        self.last_tderr = err
        self.trace.append(self.n_actions_taken, err)
        return err

    def _choose(self, values: np.ndarray) -> int:
        a, explored = _epsilon_greedy(values, self.epsilon, self.rng)
        if explored:
            self.n_random_actions += 1
        return a

    # -- public API --------------------------------------------------------------------------

    def act(
        self,
        state: int,
        reward: float | None,
        terminal: bool = False,
        neighbours: Sequence[tuple[int, float]] | None = None,
    ) -> int:
        """Take ``r_{t+1}`` and ``s_{t+1}``; update ``Q(s_t, a_t)``; return ``a_{t+1}``.

        ``neighbours``: the k nearest stored situations as (state id, distance), used only
        when ``config.k_share > 1``; the matched ``state`` always takes part.
        """
        state = self._check_state(state)
        if reward is not None:
            if not _is_real(reward) or not math.isfinite(float(reward)):
                raise LearningError(f"reward must be a finite number, got {reward!r}")
            reward = float(reward)
        ids, weights = self._neighbourhood(state, neighbours)
        # grow only after every input was validated: bad input leaves the table untouched
        self.table.ensure_states(state + 1 if ids is None else max(state, int(ids.max())) + 1)

        had_pending = self._pending is not None
        if had_pending and reward is None:
            self.n_skipped_updates += 1
            self._pending = None
        elif not had_pending and reward is not None:
            self.n_orphan_rewards += 1

        if self._pending is not None and reward is not None and self.learn:
            if terminal:
                self._update(reward, state, ids, weights, None, terminal=True)
                action = self._choose(self._values(state, ids, weights))
            elif self.config.method == "sarsa":
                # SARSA: choose a' first, then bootstrap on Q(s', a') (eq. 3)
                values = self._values(state, ids, weights)
                action = self._choose(values)
                self._update(reward, state, ids, weights, action, terminal=False, values=values)
            else:
                self._update(reward, state, ids, weights, None, terminal=False)
                action = self._choose(self._values(state, ids, weights))
        else:
            action = self._choose(self._values(state, ids, weights))
        if terminal and had_pending:
            self.n_episodes += 1
        self._pending = _Pending(state, action, ids, weights)
        self.n_actions_taken += 1
        return action

    def end_episode(self, final_reward: float | None = None) -> float | None:
        """Terminal update of the pending (s, a) with ``final_reward`` (no bootstrap).

        Returns the TD error, or None when nothing was updated (nothing pending, no reward or
        learning off). The next `act` starts a new episode.
        """
        err: float | None = None
        if final_reward is not None and (
            not _is_real(final_reward) or not math.isfinite(float(final_reward))
        ):
            raise LearningError(f"final reward must be a finite number, got {final_reward!r}")
        if self._pending is not None:
            if final_reward is None:
                self.n_skipped_updates += 1
            elif self.learn:
                err = self._update(
                    float(final_reward), self._pending.state, None, None, None, terminal=True
                )
            self.n_episodes += 1
        self._pending = None
        return err

    def truncate_episode(self) -> None:
        """Forget the pending (s, a) without updating it (time limit / manual reset)."""
        if self._pending is not None:
            self.n_episodes += 1
        self._pending = None

    def q_values(
        self, state: int, neighbours: Sequence[tuple[int, float]] | None = None
    ) -> np.ndarray:
        """A copy of the (shared, if k_share > 1) values of ``state``; unseen = initial_q."""
        state = self._check_state(state)
        if state >= self.table.n_states:
            return np.full(self.config.n_actions, self.config.initial_q)
        ids, weights = self._neighbourhood(state, neighbours)
        if ids is not None:
            self.table.ensure_states(int(ids.max()) + 1)
        return np.array(self._values(state, ids, weights), dtype=np.float64)

    def greedy_action(
        self, state: int, neighbours: Sequence[tuple[int, float]] | None = None
    ) -> int:
        """Eq. 6 without exploration and without any update (ties broken with the rng)."""
        return greedy(self.q_values(state, neighbours), self.rng)

    def counters(self) -> dict[str, int]:
        return {name: int(getattr(self, name)) for name in AGENT_COUNTERS}

    def to_arrays(self) -> dict[str, np.ndarray]:
        """Snapshot for persistence: q, counts, the TDerr trace and the counters.

        The pending (s, a) is not saved: a resumed agent starts a new episode.
        """
        q, counts = self.table.to_arrays()
        out = {"q": q, "counts": counts, **self.trace.to_arrays()}
        out["counters"] = np.array([getattr(self, n) for n in AGENT_COUNTERS], dtype=np.int64)
        return out

    @classmethod
    def from_arrays(
        cls,
        config: AgentConfig,
        arrays: Mapping[str, np.ndarray],
        rng: np.random.Generator,
        *,
        learn: bool = True,
    ) -> Agent:
        """Resume from `to_arrays` output (missing trace/counters start from zero)."""
        if "q" not in arrays or "counts" not in arrays:
            raise LearningError("agent arrays need 'q' and 'counts'")
        table = QTable.from_arrays(arrays["q"], arrays["counts"], config.initial_q)
        agent = cls(config, rng, table=table, learn=learn)
        agent.trace = TDerrTrace.from_arrays(config.trace_length, arrays)
        if "counters" in arrays:
            c = np.asarray(arrays["counters"], dtype=np.int64)
            if c.shape != (len(AGENT_COUNTERS),):
                raise LearningError(
                    f"counters must hold {len(AGENT_COUNTERS)} values: {AGENT_COUNTERS}"
                )
            for name, value in zip(AGENT_COUNTERS, c, strict=True):
                setattr(agent, name, int(value))
        return agent
