"""Fig. 2 / eq. 8: the learned Q_max(i) of the delayed-reward chain matches the formula."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from system_pc.errors import AgentConfigError
from system_pc.learning.chain import (
    ACTION_MOVE,
    ACTION_STAY,
    STATE_I,
    STATE_J,
    STATE_K,
    ChainEnv,
    eq8_qmax,
    eq8_values,
    learn_chain,
    learn_chain_q_max,
    main,
)


def test_eq8_by_hand() -> None:
    assert eq8_values(0.9, 1.0, -5.0, 2.0) == pytest.approx((10.0, 13.0))  # -5 + 0.9 * 20
    assert eq8_qmax(0.9, 1.0, -5.0, 2.0) == pytest.approx(13.0)
    assert eq8_qmax(0.5, 1.0, -5.0, 2.0) == pytest.approx(2.0)  # stay: 1/(1-0.5)
    assert eq8_qmax(0.0, 1.0, -1.0, 5.0) == pytest.approx(1.0)
    with pytest.raises(AgentConfigError):
        eq8_qmax(1.0, 1.0, 1.0, 1.0)


def test_env_transitions_and_reward_timing() -> None:
    env = ChainEnv(1.0, -5.0, 2.0)
    assert env.reset() == STATE_I
    assert env.step(ACTION_STAY) == (STATE_I, 1.0)  # staying in i pays r_i
    assert env.step(ACTION_MOVE) == (STATE_J, -5.0)  # entering j pays the errand r_j once
    assert env.step(ACTION_STAY) == (STATE_K, 2.0)  # from j every action leads to k
    assert env.step(ACTION_STAY) == (STATE_K, 2.0)  # k is absorbing and pays r_k
    assert env.step(ACTION_MOVE) == (STATE_K, 2.0)
    with pytest.raises(AgentConfigError):
        env.step(2)
    with pytest.raises(AgentConfigError):
        ChainEnv(float("nan"), 0.0, 0.0)


@pytest.mark.parametrize("policy", [ACTION_STAY, ACTION_MOVE])
def test_env_discounted_returns_are_the_two_terms_of_eq8(policy: int) -> None:
    gamma, r_i, r_j, r_k = 0.9, 1.0, -5.0, 2.0
    env = ChainEnv(r_i, r_j, r_k)
    env.reset()
    ret = sum(gamma**t * env.step(policy)[1] for t in range(2000))
    stay, move = eq8_values(gamma, r_i, r_j, r_k)
    assert ret == pytest.approx(stay if policy == ACTION_STAY else move, rel=1e-9)


CASES = [
    # (gamma, r_i, r_j, r_k, best)
    (0.9, 1.0, -5.0, 2.0, "move"),  # 13 > 10: accept the errand reward
    (0.99, 0.5, -10.0, 1.0, "move"),  # 89 > 50
    (0.8, 1.0, -2.0, 3.0, "move"),  # 10 > 5
    (0.5, 1.0, -5.0, 2.0, "stay"),  # 2 > -3
    (0.95, 0.5, -10.0, 1.0, "stay"),  # 10 > 9: close call
    (0.0, 1.0, -1.0, 5.0, "stay"),  # myopic
]


@pytest.mark.parametrize("method", ["q-learning", "sarsa"])
@pytest.mark.parametrize(("gamma", "r_i", "r_j", "r_k", "best"), CASES)
def test_learned_q_max_matches_eq8_within_1_percent(
    method: str, gamma: float, r_i: float, r_j: float, r_k: float, best: str
) -> None:
    result, _ = learn_chain(gamma, r_i, r_j, r_k, method=method, seed=1)
    expected = eq8_qmax(gamma, r_i, r_j, r_k)
    assert result.expected == pytest.approx(expected)
    assert result.expected_best == best
    assert result.q_max_i == pytest.approx(expected, rel=0.01)
    assert result.learned_best == best
    assert result.reproduced


def test_too_short_learning_is_not_reproduced() -> None:
    """The criterion can fail: 30 actions are not enough to learn γ = 0.99."""
    result, _ = learn_chain(0.99, 0.5, -10.0, 1.0, n_actions=30, seed=0)
    assert not result.reproduced
    assert learn_chain_q_max(0.99, 0.5, -10.0, 1.0, n_actions=30, seed=0) == result.q_max_i


def test_main_json_and_outputs(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    code = main(
        [
            "--gamma",
            "0.9",
            "--r-i",
            "1",
            "--r-j",
            "-5",
            "--r-k",
            "2",
            "--json",
            "--out",
            str(tmp_path),
        ]
    )
    out = capsys.readouterr().out.strip().splitlines()
    assert code == 0
    summary = json.loads(out[-1])
    assert summary["experiment"] == "chain" and summary["reproduced"] is True
    (case,) = summary["cases"]
    assert case["q_max_i"] == pytest.approx(13.0, rel=0.01) and case["learned_best"] == "move"
    assert {Path(f).name for f in summary["files"]} == {"chain.json", "chain.md", "chain.png"}
    assert (tmp_path / "chain.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "REPRODUCED" in (tmp_path / "chain.md").read_text()
    assert json.loads((tmp_path / "chain.json").read_text())["reproduced"] is True


def test_main_reports_failure_and_bad_arguments(capsys: pytest.CaptureFixture[str]) -> None:
    assert (
        main(
            [
                "--gamma",
                "0.99",
                "--r-i",
                "0.5",
                "--r-j",
                "-10",
                "--r-k",
                "1",
                "--actions",
                "30",
                "--json",
            ]
        )
        == 1
    )
    assert json.loads(capsys.readouterr().out.strip().splitlines()[-1])["reproduced"] is False
    assert main(["--gamma", "1.0", "--r-i", "1", "--r-j", "1", "--r-k", "1"]) == 2
    assert "error:" in capsys.readouterr().err
    with pytest.raises(SystemExit) as exc:
        main(["--gamma", "0.9"])
    assert exc.value.code == 2
