"""The RL agent: a Q table over situations x steering commands, learned online (paper §5).

The paper's learner is deliberately plain: a table ``Q(s, a)`` over the situations the
situation database has met so far and the 11 steering commands, updated from evaluative
feedback only (no teaching) with the TD error of eq. 3 and the step of eq. 4, and an
epsilon-greedy policy (eq. 7) that mixes exploration into driving.

`AgentConfig` holds the learning parameters; `greedy` and `epsilon_greedy` are the policy of
eq. 6-7 as pure functions; `QTable` holds the values and the per-(s, a) update counts the
Smoothness measure needs (§6.2), and grows when the situation database adds situations online;
`TDerrTrace` keeps TDerr(t). `Agent` is the online loop: each call to `Agent.act` hands it the
reward of the previous transition and the new state; it picks the next action and updates the
previous (s, a). The update itself is two composable parts: the rule that forms the TD error
(`system_pc.learning.update_rules`: SARSA, Q-learning, chosen by ``AgentConfig.method``) and
the step that spreads it over the table (`system_pc.learning.value_sharing`: the plain entry, or
kNN neighbours with ``k_share > 1``). The update count is incremented only for the matched
situation (the one the agent was really in), so the Smoothness measure still hides values no
situation has actually confirmed.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from common.config import Config, setting
from system_pc.errors import AgentConfigError, LearningError
from system_pc.learning.update_rules import UPDATE_RULES, UpdateRule, make_rule, td_error
from system_pc.learning.value_sharing import Neighbourhood, TabularValues, value_sharing

METHODS = tuple(UPDATE_RULES)
"""The values of ``AgentConfig.method``: the registered update rules."""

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
class AgentConfig(Config):
    """Learning parameters of the agent. All values are dimensionless unless stated.

    - ``n_actions``: number of steering commands (paper: 11, index 0 = sharp left).
    - ``alpha``: learning rate of eq. 4, in (0, 1].
    - ``gamma``: discount factor of eq. 1-3, in [0, 1].
    - ``epsilon``: exploration probability of eq. 7, in [0, 1]; the START of the schedule.
    - ``method``: the update rule, one of `METHODS`: ``"sarsa"`` (eq. 3 bootstraps on the
      action actually chosen next) or ``"q-learning"`` (on ``max_a Q(s', a)``, eq. 5).
    - ``epsilon_final`` / ``epsilon_decay_actions``: optional linear schedule; epsilon falls
      from ``epsilon`` to ``epsilon_final`` over the first ``epsilon_decay_actions`` actions
      and stays there. ``epsilon_final=None`` keeps epsilon constant.
    - ``k_share``: number of nearest situations sharing values (1 = plain tabular).
    - ``share_bandwidth``: ``h`` of the sharing weight ``exp(-d^2/h^2)``, in the distance
      units of the situation database (ACSD space).
    - ``initial_q``: value of a never-updated Q entry (also of situations added later).
    - ``trace_length``: number of most recent TD errors kept in the ring buffer.
    """

    section: ClassVar[str] = "agent"
    error: ClassVar[type[Exception]] = AgentConfigError

    n_actions: int = setting(11, ge=1)
    alpha: float = setting(0.1, gt=0.0, le=1.0)
    gamma: float = setting(0.9, ge=0.0, le=1.0)
    epsilon: float = setting(0.1, ge=0.0, le=1.0)
    method: str = setting("sarsa", choices=METHODS)
    epsilon_final: float | None = setting(None, ge=0.0, le=1.0)
    epsilon_decay_actions: int = setting(0, ge=0)
    k_share: int = setting(1, ge=1)
    share_bandwidth: float = setting(1.0, gt=0.0)
    initial_q: float = 0.0
    trace_length: int = setting(10_000, ge=1)

    def check(self) -> None:
        if self.epsilon_final is not None and self.epsilon_decay_actions < 1:
            raise self.invalid("epsilon_decay_actions", "must be >= 1 when epsilon_final is set")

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


# --------------------------------------------------------------------------------------------
# Policy (eq. 6-7)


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


@dataclass
class _Pending:
    """The (s, a) whose reward has not arrived yet, with its sharing neighbourhood."""

    state: int
    action: int
    nb: Neighbourhood | None


class Agent:
    """Online TD agent over a growing situation table: an update rule plus how values are shared.

    Protocol per perception cycle: ``a = agent.act(state, reward)`` where ``reward`` is
    ``r_{t+1}`` of the transition caused by the previous action (None on the first state of an
    episode) and ``state`` is ``s_{t+1}``. The agent picks ``a_{t+1}`` epsilon-greedily (eq. 7)
    and updates ``Q(s_t, a_t)`` (eq. 2-4) with ``rule`` (by default the one ``config.method``
    names in `UPDATE_RULES`), spreading the step as ``sharing`` says (by default from
    ``config.k_share``, see `system_pc.learning.value_sharing`).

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
        rule: UpdateRule | None = None,
        sharing: TabularValues | None = None,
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
        self.rule: UpdateRule = make_rule(config.method) if rule is None else rule
        self.sharing: TabularValues = (
            value_sharing(config.k_share, config.share_bandwidth) if sharing is None else sharing
        )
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
    ) -> Neighbourhood | None:
        """The sharing neighbourhood of ``state``, or None = the plain table entry."""
        if not self.sharing.shares or not neighbours:
            return None
        seen: dict[int, float] = {}
        # the common case (the situation database's own (int, float) pairs) checked cheaply;
        # anything else goes through the full validation below, with its clear errors
        try:
            for sid, dist in neighbours:
                if (
                    type(sid) is not int
                    or sid < 0
                    or type(dist) is not float
                    or not 0.0 <= dist < math.inf
                ):
                    raise TypeError
                if sid not in seen or dist < seen[sid]:
                    seen[sid] = dist
        except (TypeError, ValueError):
            seen = self._checked_neighbours(neighbours)
        return self.sharing.neighbourhood(state, seen)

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

    def _values(self, state: int, nb: Neighbourhood | None) -> np.ndarray:
        return self.sharing.values(self.table._q, state, nb)

    def _update(self, reward: float, values: np.ndarray | None, action: int | None) -> float:
        """TD step (eq. 2-4) on the pending (s, a).

        ``values``: the next state's values ``Q(s', .)``, None for a terminal transition (no
        bootstrap); ``action``: a' when the rule is on-policy (chosen from ``values``)."""
        p = self._pending
        assert p is not None
        cfg = self.config
        q = self.table._q
        q_next = 0.0 if values is None else self.rule.bootstrap(values, action)
        err = td_error(reward, q_next, self.sharing.estimate(q, p.state, p.action, p.nb), cfg.gamma)
        self.sharing.step(q, p.state, p.action, p.nb, cfg.alpha, err)  # eq. 4
        self.table._counts[p.state, p.action] += 1
        self.rule.credit(q, p.state, p.action, err, cfg.alpha, cfg.gamma)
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
        nb = self._neighbourhood(state, neighbours)
        # grow only after every input was validated: bad input leaves the table untouched
        self.table.ensure_states((state if nb is None else max(state, nb.top)) + 1)

        had_pending = self._pending is not None
        if had_pending and reward is None:
            self.n_skipped_updates += 1
            self._pending = None
            self.rule.reset()
        elif not had_pending and reward is not None:
            self.n_orphan_rewards += 1

        if self._pending is not None and reward is not None and self.learn:
            if self.rule.on_policy and not terminal:
                # choose a' first, then bootstrap on it (SARSA, eq. 3)
                values = self._values(state, nb)
                action = self._choose(values)
                self._update(reward, values, action)
            else:
                self._update(reward, None if terminal else self._values(state, nb), None)
                action = self._choose(self._values(state, nb))
        else:
            action = self._choose(self._values(state, nb))
        if terminal and had_pending:
            self.n_episodes += 1
            self.rule.reset()
        self._pending = _Pending(state, action, nb)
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
                err = self._update(float(final_reward), None, None)
            self.n_episodes += 1
            self.rule.reset()
        self._pending = None
        return err

    def truncate_episode(self) -> None:
        """Forget the pending (s, a) without updating it (time limit / manual reset)."""
        if self._pending is not None:
            self.n_episodes += 1
            self.rule.reset()
        self._pending = None

    def q_values(
        self, state: int, neighbours: Sequence[tuple[int, float]] | None = None
    ) -> np.ndarray:
        """A copy of the (shared, if k_share > 1) values of ``state``; unseen = initial_q."""
        state = self._check_state(state)
        if state >= self.table.n_states:
            return np.full(self.config.n_actions, self.config.initial_q)
        nb = self._neighbourhood(state, neighbours)
        if nb is not None:
            self.table.ensure_states(nb.top + 1)
        return np.array(self._values(state, nb), dtype=np.float64)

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
