"""The agent: eq. 6-7 by hand, online updates by hand, growth, kNN sharing, SARSA vs Q."""

from __future__ import annotations

import copy
import math
from typing import Any

import numpy as np
import pytest

from system_pc.errors import AgentConfigError, LearningError
from system_pc.learning.agent import (
    AGENT_COUNTERS,
    Agent,
    AgentConfig,
    QTable,
    TDerrTrace,
    epsilon_greedy,
    greedy,
)
from system_pc.learning.update_rules import q_max


def rng(seed: int = 0) -> np.random.Generator:
    return np.random.default_rng(seed)


# ---------------------------------------------------------------- policy, by hand


def test_greedy_and_q_max() -> None:
    row = np.array([0.0, 2.0, 1.0, 2.0])
    assert q_max(row) == 2.0
    assert greedy(row) == 1  # deterministic without rng: lowest index
    picks = {greedy(row, rng(s)) for s in range(50)}
    assert picks == {1, 3}  # ties broken at random, never a non-maximal action


# ---------------------------------------------------------------- eq. 7 frequencies


def _binomial_ok(k: int, n: int, p: float, sigmas: float = 5.0) -> bool:
    return abs(k - n * p) <= sigmas * math.sqrt(n * p * (1 - p))


def test_epsilon_greedy_frequencies() -> None:
    row = np.zeros(11)
    row[3] = 1.0
    g = rng(42)
    n = 20_000
    eps = 0.3
    picks = np.bincount([epsilon_greedy(row, eps, g) for _ in range(n)], minlength=11)
    # greedy with prob 1 - eps, plus its share eps/11 of the random branch
    assert _binomial_ok(int(picks[3]), n, 1 - eps + eps / 11)
    for a in range(11):
        if a != 3:
            assert _binomial_ok(int(picks[a]), n, eps / 11), (a, picks)


def test_epsilon_zero_is_greedy_and_one_is_uniform() -> None:
    row = np.linspace(0, 1, 11)
    g = rng(1)
    assert {epsilon_greedy(row, 0.0, g) for _ in range(500)} == {10}
    n = 11_000
    picks = np.bincount([epsilon_greedy(row, 1.0, g) for _ in range(n)], minlength=11)
    assert all(_binomial_ok(int(k), n, 1 / 11) for k in picks), picks


def test_fresh_row_does_not_always_pick_action_zero() -> None:
    row = np.zeros(11)
    g = rng(7)
    n = 11_000
    picks = np.bincount([epsilon_greedy(row, 0.0, g) for _ in range(n)], minlength=11)
    assert all(_binomial_ok(int(k), n, 1 / 11) for k in picks), picks


def test_epsilon_greedy_is_reproducible_with_seed() -> None:
    row = np.zeros(11)
    g1, g2 = rng(5), rng(5)
    seq1 = [epsilon_greedy(row, 0.5, g1) for _ in range(200)]
    seq2 = [epsilon_greedy(row, 0.5, g2) for _ in range(200)]
    assert seq1 == seq2 and len(set(seq1)) > 5


def test_epsilon_schedule_linear() -> None:
    cfg = AgentConfig(epsilon=1.0, epsilon_final=0.1, epsilon_decay_actions=100)
    assert cfg.epsilon_at(0) == 1.0
    assert cfg.epsilon_at(50) == pytest.approx(0.55)
    assert cfg.epsilon_at(100) == pytest.approx(0.1)
    assert cfg.epsilon_at(10_000) == pytest.approx(0.1)
    assert AgentConfig(epsilon=0.2).epsilon_at(10**6) == 0.2
    agent = Agent(cfg, rng())
    seen = []
    for t in range(120):
        seen.append(agent.epsilon)
        agent.act(0, None if t == 0 else 0.0)
    assert seen[0] == 1.0 and seen[50] == pytest.approx(0.55) and seen[110] == pytest.approx(0.1)


# ---------------------------------------------------------------- config


def test_config_validation_names_the_field() -> None:
    bad: list[tuple[dict[str, object], str]] = [
        ({"alpha": 0.0}, "alpha"),
        ({"alpha": 1.5}, "alpha"),
        ({"gamma": -0.1}, "gamma"),
        ({"epsilon": 2.0}, "epsilon"),
        ({"method": "td-lambda"}, "method"),
        ({"n_actions": 0}, "n_actions"),
        ({"n_actions": True}, "n_actions"),
        ({"n_actions": 11.0}, "n_actions"),
        ({"k_share": 0}, "k_share"),
        ({"share_bandwidth": 0.0}, "share_bandwidth"),
        ({"initial_q": float("nan")}, "initial_q"),
        ({"alpha": "0.1"}, "alpha"),
        ({"epsilon_final": 0.1}, "epsilon_decay_actions"),
        ({"epsilon_final": 1.2, "epsilon_decay_actions": 10}, "epsilon_final"),
        ({"trace_length": 0}, "trace_length"),
    ]
    for fields, name in bad:
        with pytest.raises(AgentConfigError, match=name):
            AgentConfig.from_mapping(fields)
    with pytest.raises(AgentConfigError, match="unknown field.*alpah"):
        AgentConfig.from_mapping({"alpah": 0.1})
    with pytest.raises(AgentConfigError, match="table"):
        AgentConfig.from_mapping([("alpha", 0.1)])


def test_config_mapping_round_trip() -> None:
    cfg = AgentConfig(
        alpha=1, gamma=0.5, method="q-learning", epsilon_final=0.0, epsilon_decay_actions=5
    )
    assert isinstance(cfg.alpha, float)
    assert AgentConfig.from_mapping(cfg.to_mapping()) == cfg
    assert not cfg.sharing and AgentConfig(k_share=3).sharing


# ---------------------------------------------------------------- Q table growth


def test_qtable_grows_and_keeps_values() -> None:
    t = QTable(11, 2, initial_q=-1.0)
    assert t.q.shape == (2, 11) and np.all(t.q == -1.0) and np.all(t.counts == 0)
    t.q[1, 4] = 3.0
    t.counts[1, 4] = 7
    t.ensure_states(1000)
    assert t.n_states == 1000
    assert t.q[1, 4] == 3.0 and t.counts[1, 4] == 7
    assert np.all(t.q[2:] == -1.0) and t.counts[2:].sum() == 0
    t.ensure_states(10)  # never shrinks
    assert t.n_states == 1000
    with pytest.raises(LearningError):
        t.row(1000)
    q, c = t.to_arrays()
    t2 = QTable.from_arrays(q, c, initial_q=-1.0)
    assert np.array_equal(t2.q, t.q) and np.array_equal(t2.counts, t.counts)
    with pytest.raises(LearningError):
        QTable.from_arrays(q, c[:, :3])
    with pytest.raises(LearningError):
        QTable.from_arrays(np.full((2, 2), np.nan), np.zeros((2, 2), np.int64))
    with pytest.raises(LearningError):
        QTable.from_arrays(np.zeros((2, 2)), -np.ones((2, 2), np.int64))


def test_agent_grows_states_online() -> None:
    agent = Agent(AgentConfig(initial_q=0.25, epsilon=0.0), rng())
    assert agent.table.n_states == 0
    agent.act(0, None)
    agent.act(5, 1.0)
    assert agent.table.n_states == 6
    agent.act(999, 1.0)
    assert agent.table.n_states == 1000
    assert np.all(agent.table.q[1:5] == 0.25)
    assert agent.table.counts.sum() == 2
    # unseen state: initial values, no growth from a read
    assert np.all(agent.q_values(5000) == 0.25) and agent.table.n_states == 1000


# ---------------------------------------------------------------- the online agent


def test_agent_online_updates_by_hand() -> None:
    cfg = AgentConfig(n_actions=2, alpha=0.5, gamma=0.5, epsilon=0.0)
    agent = Agent(cfg, rng(0), n_states=2)
    a0 = agent.act(0, None)  # fresh row: a random tie-break
    a1 = agent.act(1, 1.0)  # Q(0,a0) = 0 + 0.5*(1 + 0.5*0 - 0) = 0.5
    assert agent.table.q[0, a0] == pytest.approx(0.5)
    a2 = agent.act(0, 2.0)  # greedy in state 0 is a0; Q(1,a1) = 0.5*(2 + 0.5*0.5) = 1.125
    assert a2 == a0
    assert agent.table.q[1, a1] == pytest.approx(1.125)
    err = agent.end_episode(-1.0)  # Q(0,a0) = 0.5 + 0.5*(-1 - 0.5) = -0.25
    assert err == pytest.approx(-1.5)
    assert agent.table.q[0, a0] == pytest.approx(-0.25)
    assert np.allclose(agent.trace.values(), [1.0, 2.25, -1.5])
    assert agent.trace.count == 3 and agent.trace.total_abs == pytest.approx(4.75)
    assert agent.n_updates == 3 and agent.n_episodes == 1 and agent.pending is None
    assert agent.table.counts.sum() == 3


def test_terminal_flag_updates_without_bootstrap_and_starts_new_episode() -> None:
    cfg = AgentConfig(n_actions=2, alpha=1.0, gamma=0.9, epsilon=0.0)
    agent = Agent(cfg, rng(0), n_states=3)
    agent.table.q[2] = [100.0, 100.0]  # would be bootstrapped if terminal were ignored
    a0 = agent.act(0, None)
    agent.act(2, 5.0, terminal=True)
    assert agent.table.q[0, a0] == pytest.approx(5.0)
    assert agent.n_episodes == 1
    # the new state is pending as the first of the next episode
    assert agent.pending is not None and agent.pending[0] == 2


def test_missing_reward_skips_update_and_orphan_reward_is_counted() -> None:
    agent = Agent(AgentConfig(epsilon=0.0), rng())
    agent.act(0, 3.0)  # reward with nothing pending
    assert agent.n_orphan_rewards == 1 and agent.n_updates == 0
    agent.act(1, None)  # reward missing for the pending (0, a)
    assert agent.n_skipped_updates == 1 and agent.n_updates == 0
    assert np.all(agent.table.q == 0.0)
    agent.act(2, 1.0)
    assert agent.n_updates == 1


def test_bad_input_raises_and_leaves_table_untouched() -> None:
    agent = Agent(AgentConfig(k_share=2), rng())
    agent.act(0, None)
    before = agent.table.q.copy()
    for reward in (float("nan"), float("inf"), "1.0"):
        with pytest.raises(LearningError):
            agent.act(1, reward)  # type: ignore[arg-type]
    for state in (-1, 1.5, "3"):
        with pytest.raises(LearningError):
            agent.act(state, 0.0)  # type: ignore[arg-type]
    for nb in ([(1, -0.1)], [(1, float("nan"))], [(1,)], [(-2, 0.1)]):
        with pytest.raises(LearningError):
            agent.act(1, 0.0, neighbours=nb)  # type: ignore[arg-type]
    with pytest.raises(LearningError):
        agent.end_episode(float("nan"))
    assert np.array_equal(agent.table.q, before)
    with pytest.raises(AgentConfigError):
        Agent(AgentConfig(), np.random.RandomState(0))  # type: ignore[arg-type]


def test_learn_false_evaluates_without_changing_anything() -> None:
    agent = Agent(AgentConfig(epsilon=1.0), rng(), n_states=3)
    agent.table.q[:, 7] = 1.0
    agent.learn = False
    actions = [agent.act(s % 3, 1.0) for s in range(200)]
    assert set(actions) == {7}  # eval_epsilon = 0: pure greedy
    assert agent.n_updates == 0 and agent.table.counts.sum() == 0
    assert np.all(agent.table.q[:, 7] == 1.0) and np.count_nonzero(agent.table.q) == 3
    assert agent.greedy_action(1) == 7
    agent.learn = True
    agent.act(0, 0.0)
    assert agent.n_updates == 1


def test_trace_ring_buffer_and_totals() -> None:
    tr = TDerrTrace(3)
    for i, v in enumerate([1.0, -2.0, 3.0, -4.0, 5.0]):
        tr.append(10 + i, v)
    assert list(tr.values()) == [3.0, -4.0, 5.0]
    assert list(tr.steps()) == [12, 13, 14]
    assert tr.count == 5 and tr.total == 3.0 and tr.total_abs == 15.0 and tr.total_sq == 55.0
    assert tr.mean_abs == 3.0 and tr.rms == pytest.approx(math.sqrt(11.0))
    back = TDerrTrace.from_arrays(3, tr.to_arrays())
    assert list(back.values()) == [3.0, -4.0, 5.0] and back.count == 5 and back.total_sq == 55.0


def _toy_step(state: int, action: int) -> tuple[int, float]:
    """A 5-state ring: action index pushes the state; reward prefers the middle action."""
    nxt = (state + action) % 5
    return nxt, -abs(action - 5) / 5.0


def test_snapshot_resume_continues_exactly() -> None:
    cfg = AgentConfig(alpha=0.3, gamma=0.8, epsilon=0.4)
    a = Agent(cfg, rng(11))
    state, reward = 0, None
    for _ in range(300):
        act = a.act(state, reward)
        state, reward = _toy_step(state, act)
    a.truncate_episode()
    arrays = a.to_arrays()
    b = Agent.from_arrays(cfg, arrays, copy.deepcopy(a.rng))
    assert b.counters() == a.counters()
    assert np.array_equal(b.trace.values(), a.trace.values())
    sa, sb, ra, rb = state, state, None, None
    for _ in range(300):
        xa, xb = a.act(sa, ra), b.act(sb, rb)
        assert xa == xb
        sa, ra = _toy_step(sa, xa)
        sb, rb = _toy_step(sb, xb)
    assert np.array_equal(a.table.q, b.table.q) and np.array_equal(a.table.counts, b.table.counts)
    assert set(arrays["counters"].shape) == {len(AGENT_COUNTERS)}
    with pytest.raises(LearningError):
        Agent.from_arrays(cfg, {"q": arrays["q"]}, rng())


# ---------------------------------------------------------------- kNN sharing


def test_k1_is_plain_tabular_even_with_neighbours() -> None:
    cfg = AgentConfig(alpha=0.3, epsilon=0.3, k_share=1)
    a, b = Agent(cfg, rng(2)), Agent(cfg, rng(2))
    state, reward = 0, None
    for _ in range(200):
        xa = a.act(state, reward, neighbours=[(state, 0.0), ((state + 1) % 5, 0.1)])
        xb = b.act(state, reward)
        assert xa == xb
        state, reward = _toy_step(state, xa)
    assert np.array_equal(a.table.q, b.table.q)


def test_knn_sharing_spreads_the_update_by_weight() -> None:
    cfg = AgentConfig(
        n_actions=2, alpha=0.5, gamma=0.0, epsilon=0.0, k_share=2, share_bandwidth=1.0
    )
    agent = Agent(cfg, rng(0), n_states=3)
    agent.table.q[0] = [1.0, 0.0]  # greedy action 0 in the shared value
    agent.table.q[1] = [3.0, 0.0]
    a = agent.act(0, None, neighbours=[(0, 0.0), (1, 0.0), (2, 5.0)])  # k=2: 0 and 1, w=.5/.5
    assert a == 0
    assert agent.q_values(0, [(0, 0.0), (1, 0.0)])[0] == pytest.approx(2.0)
    agent.act(2, 4.0)  # gamma 0: TDerr = 4 - (0.5*1 + 0.5*3) = 2
    assert agent.last_tderr == pytest.approx(2.0)
    assert agent.table.q[0, 0] == pytest.approx(1.0 + 0.5 * 0.5 * 2.0)
    assert agent.table.q[1, 0] == pytest.approx(3.0 + 0.5 * 0.5 * 2.0)
    assert agent.table.q[2, 0] == 0.0  # the third neighbour is beyond k
    assert agent.table.counts[0, 0] == 1 and agent.table.counts[1, 0] == 0


def test_knn_sharing_generalises_to_unvisited_neighbours() -> None:
    # only state 0 is ever the matched situation; state 1 is its near neighbour
    cfg = AgentConfig(n_actions=3, alpha=0.2, gamma=0.0, epsilon=1.0, k_share=2)
    agent = Agent(cfg, rng(4), n_states=2)
    reward = None
    for _ in range(3000):
        a = agent.act(0, reward, neighbours=[(0, 0.0), (1, 0.5)])
        reward = [0.0, 1.0, 0.0][a]
    agent.end_episode(reward)
    assert int(np.argmax(agent.table.q[1])) == 1  # learned without ever visiting state 1
    assert agent.table.counts[1].sum() == 0
    # the shared value converges to the reward of each action
    assert agent.q_values(0, [(0, 0.0), (1, 0.5)]) == pytest.approx([0.0, 1.0, 0.0], abs=0.05)


# ---------------------------------------------------------------- SARSA vs Q-learning


def _run_risky_mdp(method: str, episodes: int = 20_000) -> Agent:
    """State 0: 'safe' (action 1) ends with 0.5; 'risky' (action 0) goes to state 1 (reward 0).
    State 1: action 0 ends with +1, action 1 ends with -10. Exploration stays at eps = 0.5."""
    cfg = AgentConfig(n_actions=2, alpha=0.005, gamma=1.0, epsilon=0.5, method=method)
    agent = Agent(cfg, rng(9), n_states=2)
    for _ in range(episodes):
        a = agent.act(0, None)
        if a == 1:
            agent.end_episode(0.5)
            continue
        b = agent.act(1, 0.0)
        agent.end_episode(1.0 if b == 0 else -10.0)
    return agent


def test_sarsa_vs_q_learning_on_a_tiny_mdp() -> None:
    q_agent = _run_risky_mdp("q-learning")
    s_agent = _run_risky_mdp("sarsa")
    # Q-learning learns the optimal values whatever the exploration: Q(0, risky) = max Q(1) = 1
    assert q_agent.table.q[0, 0] == pytest.approx(1.0, abs=1e-3)
    assert q_agent.table.q[0, 1] == pytest.approx(0.5, abs=1e-3)
    assert q_agent.greedy_action(0) == 0
    # SARSA learns the values of the exploring policy: 0.75 * 1 + 0.25 * (-10) = -1.75
    assert s_agent.table.q[0, 0] == pytest.approx(-1.75, abs=1.0)
    assert s_agent.greedy_action(0) == 1  # so it prefers the safe action
    assert s_agent.table.q[1, 0] == pytest.approx(1.0, abs=1e-3)
    assert s_agent.table.q[1, 1] == pytest.approx(-10.0, abs=0.1)  # rarely tried


def test_neighbours_of_numpy_types_share_like_python_ones() -> None:
    # the database hands (int, float) pairs; numpy scalars take the fully validated path
    plain = Agent(AgentConfig(k_share=3), rng())
    numpy_typed = Agent(AgentConfig(k_share=3), rng())
    for step in range(40):
        reward = None if step == 0 else float(np.sin(step))
        nb = [(step % 4, 0.0), ((step + 1) % 4, 0.3), ((step + 2) % 4, 0.7)]
        a1 = plain.act(step % 4, reward, neighbours=nb)
        typed: list[Any] = [(np.int64(s), np.float32(d)) for s, d in nb]
        a2 = numpy_typed.act(step % 4, reward, neighbours=typed)
        assert a1 == a2
    assert np.allclose(plain.table.q, numpy_typed.table.q)
    bad_inputs: list[list[Any]] = [[(1, float("inf"))], [(True, 0.1)], [(1, 0.1, 2)]]
    for bad in bad_inputs:
        with pytest.raises(LearningError):
            plain.act(1, 0.0, neighbours=bad)
