"""The update rules: the TD maths of eq. 3-5 by hand, the registry, and the rule hooks the agent
calls (bootstrap, reset at every break of the transition chain, the traces hook)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from system_pc.errors import AgentConfigError, LearningError
from system_pc.learning.agent import METHODS, Agent, AgentConfig
from system_pc.learning.update_rules import (
    UPDATE_RULES,
    QLearning,
    Sarsa,
    make_rule,
    q_learning_update,
    q_max,
    sarsa_update,
    td_error,
)

# ---------------------------------------------------------------- pure functions, by hand


def test_td_error_eq3_by_hand() -> None:
    # 1 + 0.9 * 2 - 0.5 = 2.3
    assert td_error(1.0, 2.0, 0.5, 0.9) == pytest.approx(2.3, abs=1e-15)
    assert td_error(-1.0, 4.0, 1.0, 0.0) == pytest.approx(-2.0, abs=1e-15)


def test_sarsa_update_by_hand() -> None:
    q = np.zeros((2, 3))
    counts = np.zeros((2, 3), np.int64)
    q[0, 1] = 0.5
    q[1, 2] = 2.0
    err = sarsa_update(q, counts, 0, 1, 1.0, 1, 2, alpha=0.1, gamma=0.9)
    assert err == pytest.approx(2.3)  # 1 + 0.9*2 - 0.5
    assert q[0, 1] == pytest.approx(0.73)  # 0.5 + 0.1*2.3
    assert counts[0, 1] == 1 and counts.sum() == 1
    # nothing else moved
    assert q[1, 2] == 2.0 and np.count_nonzero(q) == 2
    # terminal: no bootstrap, s_next / a_next ignored
    err = sarsa_update(q, counts, 0, 1, 1.0, None, None, alpha=0.5, gamma=0.9, terminal=True)
    assert err == pytest.approx(1.0 - 0.73)
    assert q[0, 1] == pytest.approx(0.73 + 0.5 * 0.27)
    assert counts[0, 1] == 2


def test_sarsa_bootstraps_on_chosen_action_q_learning_on_max() -> None:
    base = np.zeros((2, 3))
    base[0, 0] = 0.5
    base[1] = [3.0, 2.0, 1.0]
    q1, q2 = base.copy(), base.copy()
    c1, c2 = np.zeros((2, 3), np.int64), np.zeros((2, 3), np.int64)
    e_sarsa = sarsa_update(q1, c1, 0, 0, 1.0, 1, 2, alpha=0.1, gamma=0.9)
    e_q = q_learning_update(q2, c2, 0, 0, 1.0, 1, alpha=0.1, gamma=0.9)
    assert e_sarsa == pytest.approx(1.0 + 0.9 * 1.0 - 0.5)  # a' = 2 has value 1
    assert e_q == pytest.approx(1.0 + 0.9 * 3.0 - 0.5)  # max_a Q(1, a) = 3
    assert q1[0, 0] == pytest.approx(0.5 + 0.1 * 1.4)
    assert q2[0, 0] == pytest.approx(0.5 + 0.1 * 3.2)
    assert c1[0, 0] == c2[0, 0] == 1


def test_updates_need_next_state_unless_terminal() -> None:
    q, c = np.zeros((1, 2)), np.zeros((1, 2), np.int64)
    with pytest.raises(LearningError):
        sarsa_update(q, c, 0, 0, 1.0, None, None, 0.1, 0.9)
    with pytest.raises(LearningError):
        q_learning_update(q, c, 0, 0, 1.0, None, 0.1, 0.9)


@given(
    q_sa=st.floats(-100, 100),
    q_next=st.floats(-100, 100),
    r=st.floats(-100, 100),
    alpha=st.floats(0.01, 1.0),
    gamma=st.floats(0.0, 1.0),
)
def test_update_moves_toward_target_by_alpha(
    q_sa: float, q_next: float, r: float, alpha: float, gamma: float
) -> None:
    q = np.array([[q_sa, 0.0], [q_next, 0.0]])
    c = np.zeros((2, 2), np.int64)
    target = r + gamma * q_next
    sarsa_update(q, c, 0, 0, r, 1, 0, alpha, gamma)
    # eq. 4: the new value is the alpha-mix of old value and TD target
    assert q[0, 0] == pytest.approx((1 - alpha) * q_sa + alpha * target, abs=1e-9)


# ---------------------------------------------------------------- the rules and their registry


def test_rules_bootstrap_by_hand() -> None:
    values = np.array([3.0, 2.0, 1.0])
    assert Sarsa().bootstrap(values, 2) == 1.0  # eq. 3: the action chosen next
    assert QLearning().bootstrap(values, None) == 3.0  # eq. 5: the best one
    assert QLearning().bootstrap(values, 2) == 3.0 == q_max(values)
    with pytest.raises(LearningError):
        Sarsa().bootstrap(values, None)
    assert Sarsa.on_policy and not QLearning.on_policy


def test_the_registry_is_what_the_config_accepts() -> None:
    assert METHODS == tuple(UPDATE_RULES) == ("sarsa", "q-learning")
    for method in METHODS:
        rule = make_rule(method)
        assert rule.name == method
        assert Agent(AgentConfig(method=method), np.random.default_rng()).rule.name == method
    with pytest.raises(AgentConfigError, match="unknown update rule 'q-lambda'; known: sarsa"):
        make_rule("q-lambda")


class Recording(QLearning):
    """Q-learning that records the hooks the agent calls."""

    def __init__(self) -> None:
        self.resets = 0
        self.credits: list[tuple[int, int, float, float, float]] = []
        self.q_at_credit: list[float] = []

    def reset(self) -> None:
        self.resets += 1

    def credit(
        self, q: np.ndarray, state: int, action: int, tderr: float, alpha: float, gamma: float
    ) -> None:
        self.credits.append((state, action, tderr, alpha, gamma))
        self.q_at_credit.append(float(q[state, action]))


def test_the_agent_calls_the_traces_hook_after_each_step_and_resets_at_every_break() -> None:
    rule = Recording()
    cfg = AgentConfig(n_actions=2, alpha=0.5, gamma=0.9, epsilon=0.0)
    agent = Agent(cfg, np.random.default_rng(0), n_states=3, rule=rule)
    a0 = agent.act(0, None)
    agent.act(1, 1.0)  # Q(0, a0) = 0 + 0.5 * (1 + 0.9 * 0 - 0) = 0.5
    assert rule.credits == [(0, a0, 1.0, 0.5, 0.9)]
    assert rule.q_at_credit == [0.5]  # the step is in the table when the hook runs
    assert rule.resets == 0
    agent.act(2, 2.0, terminal=True)  # the episode ended
    assert rule.resets == 1 and len(rule.credits) == 2
    agent.act(0, None)  # a missing reward drops the pending update: the chain broke
    assert rule.resets == 2 and len(rule.credits) == 2
    agent.end_episode(1.0)
    assert rule.resets == 3 and len(rule.credits) == 3
    agent.act(1, None)
    agent.truncate_episode()
    assert rule.resets == 4 and len(rule.credits) == 3
    agent.truncate_episode()  # nothing pending: nothing broke
    assert rule.resets == 4


def test_an_injected_rule_learns_like_the_registered_one() -> None:
    cfg = AgentConfig(method="q-learning", epsilon=0.3, k_share=3)
    a = Agent(cfg, np.random.default_rng(5))
    b = Agent(cfg, np.random.default_rng(5), rule=Recording())
    reward = None
    for t in range(300):
        nb = [(t % 6, 0.0), ((t + 1) % 6, 0.4), ((t + 3) % 6, 0.9)]
        assert a.act(t % 6, reward, neighbours=nb) == b.act(t % 6, reward, neighbours=nb)
        reward = float(np.cos(t))
    assert np.array_equal(a.table.q, b.table.q)
