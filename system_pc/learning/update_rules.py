"""The TD update rules of the agent (paper §5, eq. 2-5): one small protocol, one class per rule.

Every rule here learns from the TD error of eq. 3,

    TDerr = r_{t+1} + gamma * V(s_{t+1}) - Q(s_t, a_t),        Q(s_t, a_t) += alpha * TDerr (eq. 4)

and differs only in ``V(s_{t+1})``, the value of the next state the target bootstraps on:
SARSA takes the action actually chosen next, ``Q(s_{t+1}, a_{t+1})`` (on-policy: the agent
chooses ``a_{t+1}`` before it updates), Q-learning the best one, ``max_a Q(s_{t+1}, a)``
(eq. 5). A terminal transition bootstraps on nothing (``V = 0``).

`UpdateRule` is what `system_pc.learning.agent.Agent` asks of a rule: `UpdateRule.bootstrap`
(the TD target's ``V(s_{t+1})``), `UpdateRule.reset` (a break in the chain of transitions: an
episode ended or an update was dropped) and `UpdateRule.credit` (the eligibility-traces hook:
called after every TD step; one-step rules do nothing there, a Q(λ) would hand the same TD error
to the pairs it traces). Adding a rule is one class and one entry in `UPDATE_RULES`, whose keys
are the values ``AgentConfig.method`` accepts. How the step of eq. 4 is spread over the table
(the plain entry, or kNN neighbours) is not the rule's business:
`system_pc.learning.value_sharing`.

`td_error`, `sarsa_update` and `q_learning_update` are the same maths as pure functions on a
plain table, checked by hand in the tests.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import ClassVar, Protocol

import numpy as np

from system_pc.errors import AgentConfigError, LearningError


def td_error(r_next: float, q_next: float, q_sa: float, gamma: float) -> float:
    """Eq. 3: ``TDerr = r_{t+1} + gamma * Q(s_{t+1}, a_{t+1}) - Q(s_t, a_t)``."""
    return float(r_next + gamma * q_next - q_sa)


def q_max(q_row: np.ndarray) -> float:
    """Eq. 5: the best value of a state over all actions."""
    return float(np.asarray(q_row).max())  # the method: np.max's dispatch costs more than a row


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
        q_next = q_max(q[s_next])
    err = td_error(r_next, q_next, float(q[s, a]), gamma)
    q[s, a] += alpha * err  # eq. 4
    counts[s, a] += 1
    return err


class UpdateRule(Protocol):
    """What the agent asks of a TD update rule."""

    name: ClassVar[str]
    """The ``AgentConfig.method`` value that selects the rule."""
    on_policy: ClassVar[bool]
    """True: the target needs ``a_{t+1}``, so the agent chooses it before the update."""

    def bootstrap(self, values: np.ndarray, action: int | None) -> float:
        """``V(s_{t+1})`` of eq. 3 from the next state's values and the chosen next action
        (None unless `on_policy`)."""
        ...

    def reset(self) -> None:
        """The chain of transitions broke (episode end, truncation, a dropped update)."""
        ...

    def credit(
        self, q: np.ndarray, state: int, action: int, tderr: float, alpha: float, gamma: float
    ) -> None:
        """Eligibility-traces hook, called after each TD step of ``(state, action)`` with its
        TD error (the step itself is already in ``q``)."""
        ...


class OneStepRule:
    """Base of the one-step rules: nothing to reset, no traces."""

    def reset(self) -> None:
        return None

    def credit(
        self, q: np.ndarray, state: int, action: int, tderr: float, alpha: float, gamma: float
    ) -> None:
        return None


class Sarsa(OneStepRule):
    """SARSA (eq. 3): bootstraps on the action actually chosen next."""

    name: ClassVar[str] = "sarsa"
    on_policy: ClassVar[bool] = True

    def bootstrap(self, values: np.ndarray, action: int | None) -> float:
        if action is None:
            raise LearningError("SARSA bootstraps on the next action; none was chosen")
        return float(values[action])


class QLearning(OneStepRule):
    """Q-learning: eq. 3 with ``max_a Q(s_{t+1}, a)`` (eq. 5), whatever is chosen next."""

    name: ClassVar[str] = "q-learning"
    on_policy: ClassVar[bool] = False

    def bootstrap(self, values: np.ndarray, action: int | None) -> float:
        return q_max(values)


UPDATE_RULES: dict[str, Callable[[], UpdateRule]] = {
    Sarsa.name: Sarsa,
    QLearning.name: QLearning,
}
"""The rules by ``AgentConfig.method``."""


def make_rule(method: str) -> UpdateRule:
    """A fresh rule for ``method`` (one of `UPDATE_RULES`)."""
    try:
        factory = UPDATE_RULES[method]
    except (KeyError, TypeError):
        known = ", ".join(UPDATE_RULES)
        raise AgentConfigError(f"unknown update rule {method!r}; known: {known}") from None
    return factory()
