"""`rlsteer experiment NAME`: verdicts computed from numbers, the in-process loop, every
experiment end to end in --quick mode (files promised exist and parse)."""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import numpy as np
import pytest

from system_pc.experiments import cli as ex
from system_pc.experiments.cli import (
    ClosedLoop,
    DriveResult,
    Finding,
    Report,
    RunCurves,
    Settings,
    alpha_finding,
    angle_finding,
    drive_baseline,
    drive_greedy,
    epsilon_finding,
    exploration_time,
    greedy_actions,
    half_time,
    lateral_finding,
    main,
    policy_flip_rate,
    policy_settle_time,
    q_change_rms,
    q_magnitude,
    rare_fraction,
    situation_truth,
    situations_finding,
    smoothness_rise_fall_finding,
    steering_u,
    target_finding,
    train,
    write_report,
)
from system_pc.learner import LearnerConfig
from system_pc.learning.agent import Agent, AgentConfig

# --------------------------------------------------------------------------------------------
# Pure helpers, by hand


def test_steering_u_follows_the_shared_sign_convention() -> None:
    assert steering_u(0) == pytest.approx(1.0)  # index 0 = sharp LEFT = u +1
    assert steering_u(5) == pytest.approx(0.0)
    assert steering_u(10) == pytest.approx(-1.0)
    assert steering_u(np.array([2, 8])) == pytest.approx([0.6, -0.6])


def test_greedy_actions_ignore_hidden_values() -> None:
    q = np.array([[0.0, 5.0, 1.0], [3.0, 2.0, 1.0], [9.0, 9.0, 9.0]])
    counts = np.array([[4, 1, 4], [4, 4, 4], [0, 0, 2]])
    # row 0: the 5.0 was updated once only -> hidden; row 2: nothing visible
    assert greedy_actions(q, counts, 3).tolist() == [2, 0, -1]
    assert greedy_actions(q, counts, 1).tolist() == [1, 0, 2]  # row 2: only action 2 seen


def test_situation_truth_means_by_hand() -> None:
    states = np.array([0, 0, 2, 2, 2])
    d = np.array([1.0, 3.0, -1.0, -2.0, -3.0])
    psi = np.array([0.1, 0.3, 0.0, 0.0, 0.3])
    visits, mean_d, mean_psi = situation_truth(states, d, psi, 4)
    assert visits.tolist() == [2, 0, 3, 0]
    assert mean_d[0] == pytest.approx(2.0) and mean_d[2] == pytest.approx(-2.0)
    assert mean_psi[0] == pytest.approx(0.2) and mean_psi[2] == pytest.approx(0.1)
    assert np.isnan(mean_d[1]) and np.isnan(mean_d[3])


def _lateral_table(best: list[int]) -> tuple[np.ndarray, np.ndarray]:
    q = np.zeros((len(best), 11))
    for s, a in enumerate(best):
        q[s] = -0.1 * (np.arange(11) - a) ** 2
    return q, np.full(q.shape, 10)


def test_lateral_finding_reproduced_when_edges_steer_to_centre() -> None:
    # situations from the left edge (d = +2.5) to the right edge (d = -2.5)
    mean_d = np.array([2.5, 1.5, 0.0, -1.5, -2.5])
    visits = np.full(5, 100)
    # left of the centre -> steer right (index > 5); right -> steer left
    q, counts = _lateral_table([9, 7, 5, 3, 1])
    f = lateral_finding(q, counts, mean_d, visits, 3.0, min_visits=20, edge_fraction=0.4)
    assert f.reproduced
    assert f.numbers["edge_situations_left"] == 2 and f.numbers["edge_situations_right"] == 2


def test_lateral_finding_not_reproduced_when_one_edge_steers_outwards() -> None:
    mean_d = np.array([2.5, 1.5, 0.0, -1.5, -2.5])
    visits = np.full(5, 100)
    q, counts = _lateral_table([9, 7, 5, 3, 8])  # right edge steers further right
    f = lateral_finding(q, counts, mean_d, visits, 3.0)
    assert not f.reproduced
    assert f.numbers["edge_situations_steering_to_centre"] == 3
    # straight ahead from an edge does not lead to the centre either
    q, counts = _lateral_table([9, 7, 5, 3, 5])
    assert not lateral_finding(q, counts, mean_d, visits, 3.0).reproduced
    # ... unless that situation is no position class (the lost road): then it is not judged
    f = lateral_finding(q, counts, mean_d, visits, 3.0,
                        eligible=np.array([True, True, True, True, False]))
    assert f.reproduced and f.numbers["edge_situations"] == 3


def test_lateral_finding_needs_both_edges_visited() -> None:
    mean_d = np.array([2.5, 1.5, 0.0, -1.5, -2.5])
    q, counts = _lateral_table([9, 7, 5, 3, 1])
    visits = np.array([100, 100, 100, 2, 2])  # right of the centre almost never met
    f = lateral_finding(q, counts, mean_d, visits, 3.0, min_visits=20)
    assert not f.reproduced and f.numbers["edge_situations_right"] == 0
    assert lateral_finding(q, counts, mean_d, visits, 3.0, min_visits=2).reproduced


def test_smoothness_rise_fall_by_hand() -> None:
    steps = np.arange(0, 1000, 100)
    rise_fall = np.array([0, 2, 5, 9, 8, 6, 4, 3, 3, 2.5])
    f = smoothness_rise_fall_finding(steps, rise_fall)
    assert f.reproduced
    assert f.numbers["peak"] == 9 and f.numbers["peak_at_action"] == 300
    assert f.numbers["relative_drop"] == pytest.approx(1 - 2.5 / 9)
    assert not smoothness_rise_fall_finding(steps, np.arange(10.0)).reproduced  # only rising
    flat_drop = np.array([0, 2, 5, 9, 9, 9, 9, 9, 9, 8.5])  # falls by < 20 %
    assert not smoothness_rise_fall_finding(steps, flat_drop).reproduced
    assert not smoothness_rise_fall_finding(steps[:2], rise_fall[:2]).reproduced


def test_angle_finding_by_hand() -> None:
    # heading error from pointing right (-) to pointing left (+): steer left ... steer right
    psi = np.array([-0.2, -0.1, 0.0, 0.1, 0.2])
    d = np.zeros(5)
    visits = np.full(5, 50)
    q, counts = _lateral_table([1, 3, 5, 7, 9])
    f = angle_finding(q, counts, psi, d, visits)
    assert f.reproduced
    assert f.numbers["distinct_greedy_actions"] == 5
    assert f.numbers["spearman_u_vs_heading_error"] == pytest.approx(-1.0)
    assert f.numbers["spearman_u_vs_restoring_direction"] == pytest.approx(1.0)
    # pointing straight but at different offsets: steering back depends on the offset
    offsets = np.array([2.0, 1.0, 0.0, -1.0, -2.0])  # left ... right of the centreline
    q, counts = _lateral_table([9, 7, 5, 3, 1])  # left of it -> steer right
    f = angle_finding(q, counts, np.zeros(5), offsets, visits)
    assert f.reproduced and f.numbers["spearman_u_vs_restoring_direction"] == pytest.approx(1.0)
    # the same action everywhere: the best action does not depend on the situation
    q, counts = _lateral_table([5, 5, 5, 5, 5])
    assert not angle_finding(q, counts, psi, d, visits).reproduced
    # different actions, but steering INTO the heading error
    q, counts = _lateral_table([9, 7, 5, 3, 1])
    assert not angle_finding(q, counts, psi, d, visits).reproduced


def test_q_magnitude_half_time_and_change_rms_by_hand() -> None:
    snaps = [np.zeros((1, 2)), np.array([[1.0, 1.0]]), np.array([[2.0, 2.0], [0.0, 0.0]]),
             np.array([[2.0, 4.0], [2.0, 0.0]])]
    mag = q_magnitude(snaps, n_states=2)
    assert mag.tolist() == pytest.approx([0.0, 0.5, 1.0, 2.0])
    assert half_time(np.array([0, 10, 20, 30]), mag) == 20
    assert half_time(np.array([0, 10, 20, 30]), mag, fraction=0.25) == 10
    assert half_time(np.array([0]), np.array([0.0])) is None
    # last 50 %: snapshots 2 -> 3 (rows 0..1) and 1 -> 2 (row 0 only)
    rms = q_change_rms(snaps, last_fraction=0.5)
    assert rms == pytest.approx(np.sqrt((1 + 1 + 0 + 4 + 0 + 4) / 6))


def _curves(label: str, alpha: float, noise: float, seed: int) -> RunCurves:
    """A run whose Q approaches 10 at rate alpha with update noise proportional to alpha."""
    rng = np.random.default_rng(seed)
    q = np.zeros((4, 11))
    snaps, counts = [], []
    for _ in range(60):
        q += alpha * (10.0 - q) + alpha * noise * rng.standard_normal(q.shape)
        snaps.append(q.copy())
        counts.append(np.full(q.shape, 10))
    steps = np.arange(1, 61) * 100
    return RunCurves(label, steps, snaps, counts, np.ones(60))


def test_alpha_finding_on_synthetic_runs() -> None:
    small = _curves("alpha=0.1", 0.1, 2.0, 1)
    large = _curves("alpha=0.5", 0.5, 2.0, 2)
    f = alpha_finding(small, large)
    assert f.reproduced
    s, lg = f.numbers["alpha=0.1"], f.numbers["alpha=0.5"]
    assert s["half_time_actions"] > lg["half_time_actions"]
    assert s["q_change_rms_last"] < lg["q_change_rms_last"]
    # reversed roles: the "small" run is the fast, noisy one -> not reproduced
    assert not alpha_finding(large, small).reproduced


def test_policy_flip_rate_by_hand() -> None:
    q1 = np.array([[1.0, 0.0], [0.0, 1.0]])
    q2 = np.array([[0.0, 1.0], [0.0, 1.0]])  # situation 0 flips
    c = np.ones((2, 2), int)
    assert policy_flip_rate([q1, q2], [c, c], 1, last_fraction=1.0) == pytest.approx(0.5)
    assert policy_flip_rate([q1, q1], [c, c], 1, last_fraction=1.0) == pytest.approx(0.0)


def test_rare_fraction_and_epsilon_finding_by_hand() -> None:
    low = np.zeros((4, 11), int)
    low[:, 4:7] = 40  # only middle actions tried: 8 of 11 values never updated
    high = np.full((4, 11), 12)
    never, rare, rows = rare_fraction(low, 3, 50)
    assert (never, rare, rows) == (pytest.approx(8 / 11), pytest.approx(8 / 11), 4)
    assert rare_fraction(high, 3, 50) == (0.0, 0.0, 4)
    assert rare_fraction(np.zeros((2, 11), int), 3, 50)[2] == 0
    f = epsilon_finding(low, high)
    assert f.reproduced
    assert f.numbers["epsilon=0.1"]["middle_actions_update_share"] == pytest.approx(1.0)
    assert not epsilon_finding(high, high).reproduced
    assert not epsilon_finding(high, low).reproduced


def test_exploration_time_and_situations_finding_by_hand() -> None:
    steps = np.array([10, 20, 30])
    snaps = [np.array([[0, 0], [0, 0]]), np.array([[3, 3], [3, 0]]), np.array([[5, 5], [5, 5]])]
    kw: dict[str, Any] = {"min_count": 3, "weighted": False}
    assert exploration_time(steps, snaps, coverage=0.75, **kw) == 20
    assert exploration_time(steps, snaps, coverage=1.0, **kw) == 30
    assert exploration_time(steps, snaps, min_count=6, coverage=1.0, weighted=False) is None
    # weighted by the final updates per situation: a rarely met situation weighs little
    snaps = [np.array([[0, 0], [0, 0]]), np.array([[40, 40], [0, 0]]), np.array([[90, 90], [1, 9]])]
    assert exploration_time(steps, snaps, min_count=3, coverage=0.9) == 20  # 180 of 190
    assert exploration_time(steps, snaps, min_count=3, coverage=0.9, weighted=False) is None
    assert exploration_time(steps, snaps, min_count=3, coverage=0.99) is None  # 185/190
    measure = "exploration time"
    assert situations_finding([5, 11, 21], [100, 400, 900], 1000, measure=measure).reproduced
    assert situations_finding([21, 5, 11], [900, 100, 400], 1000, measure=measure).reproduced
    assert not situations_finding([5, 11, 21], [100, 400, 300], 1000, measure=measure).reproduced
    # the largest never got there: longer than the budget, still increasing
    assert situations_finding([5, 11, 21], [100, 400, None], 1000, measure=measure).reproduced
    # two runs that never got there cannot be ordered
    assert not situations_finding([5, 11, 21], [100, None, None], 1000, measure=measure).reproduced


def test_policy_settle_time_by_hand() -> None:
    good = np.array([[0.0, 1.0]])
    bad = np.array([[1.0, 0.0]])
    c = np.ones((1, 2), int)
    steps = np.array([1, 2, 3, 4])
    assert policy_settle_time(steps, [bad, good, bad, good], [c] * 4, 1) == 4
    assert policy_settle_time(steps, [bad, good, good, good], [c] * 4, 1) == 2
    assert policy_settle_time(steps, [good] * 4, [c] * 4, 1) == 1


def _drive(driver: str, steps: int, mean: float, left: bool = False) -> DriveResult:
    return DriveResult(driver, "gentle", 100, steps, left, mean, 2 * mean, mean)


def test_target_finding_by_hand() -> None:
    ok = [_drive("learned", 100, 0.2), _drive("learned", 100, 0.29)]
    base = [_drive("baseline", 100, 0.05)]
    assert target_finding("lateral", 20_000, ok, base, max_actions=20_000).reproduced
    assert target_finding("lateral", 20_000, ok, base, max_actions=20_000).kind == "target"
    assert not target_finding("lateral", 20_001, ok, base, max_actions=20_000).reproduced
    too_far = [ok[0], _drive("learned", 100, 0.31)]
    assert not target_finding("lateral", 100, too_far, base, max_actions=20_000).reproduced
    left = [ok[0], _drive("learned", 40, 0.1, left=True)]
    assert not target_finding("lateral", 100, left, base, max_actions=20_000).reproduced


def test_report_verdicts_and_files(tmp_path: Path) -> None:
    s = Settings(name="lateral", actions=10, out=tmp_path)
    paper = Finding("k", "a claim", "a criterion", True, {"x": 1.5, "nan": float("nan")})
    target = Finding("t", "a target", "crit", False, {"drives": [{"a": 1, "b": 2.0}]},
                     kind="target")
    report = Report("lateral", s, [paper, target])
    assert report.reproduced and report.targets_met is False and not report.success
    files = write_report(report)
    data = json.loads((tmp_path / "lateral.json").read_text())
    assert data["reproduced"] is True and data["targets_met"] is False
    assert data["findings"][0]["numbers"]["nan"] is None  # NaN is not JSON
    md = (tmp_path / "lateral.md").read_text()
    assert "REPRODUCED" in md and "MISSED" in md
    assert [Path(f).name for f in files] == ["lateral.json", "lateral.md"]
    assert not Report("x", s, []).reproduced  # no finding is no reproduction


# --------------------------------------------------------------------------------------------
# The loop with scripted drivers (no perception involved)


@dataclass
class _Step:
    action: int
    state: int = 0
    reward: float | None = None
    tderr: float | None = None
    road_found: bool = True
    lateral_offset_est_m: float = 0.0
    heading_est_rad: float = 0.0
    timings_ms: dict[str, float] = field(default_factory=dict)


class _Perception:
    def __init__(self) -> None:
        self.resets = 0

    def reset(self) -> None:
        self.resets += 1


class _ConstantDriver:
    """Always the same command; counts the calls the loop makes."""

    def __init__(self, action: int) -> None:
        self.action = action
        self.config = LearnerConfig()
        self.agent = Agent(AgentConfig(), np.random.default_rng(0), n_states=1)
        self.situations = SimpleNamespace(vectors=np.zeros((0, self.config.perception.acsd.dim)))
        self.perception = _Perception()
        self.episode_starts = 0
        self.ended: list[float | None] = []

    def step(self, image: np.ndarray, *, episode_start: bool = False) -> _Step:
        assert image.dtype == np.uint8 and image.shape[:2] == (240, 320)
        self.episode_starts += bool(episode_start)
        return _Step(self.action)

    def end_episode(self, final_reward: float | None = None) -> None:
        self.ended.append(final_reward)

    def situation_labels(self) -> list[str]:
        return ["only"]


def test_train_counts_offroad_and_truncated_episodes() -> None:
    loop = ClosedLoop("gentle", "compact", "svideo", 0)
    driver: Any = _ConstantDriver(0)  # sharp left: leaves the road again and again
    rec = train(driver, loop, 300, snapshot_every=50, min_count=1, max_episode_actions=1000)
    assert rec.n == 300 and rec.actions.tolist() == [0] * 300
    assert rec.offroad_episodes >= 2 and rec.truncated_episodes == 0
    assert driver.episode_starts == rec.offroad_episodes + 1  # every new episode flagged
    assert sum(rec.episode_lengths) == 300
    assert rec.snapshot_steps.tolist() == [50, 100, 150, 200, 250, 300]
    assert np.max(rec.d_true_m) > 2.0  # the ground truth saw it drift off to the left
    straight: Any = _ConstantDriver(5)
    rec = train(straight, loop, 120, snapshot_every=50, min_count=1, max_episode_actions=50)
    # time limits: no lost-road penalty (end_episode), just a fresh start for perception
    assert rec.truncated_episodes == 2 and straight.ended == []
    assert straight.perception.resets == 2
    assert rec.snapshot_steps.tolist() == [50, 100, 120]


def test_drives_stop_when_leaving_the_road_and_baseline_keeps_to_it() -> None:
    loop = ClosedLoop("gentle", "compact", "clean", 0)
    sharp: Any = _ConstantDriver(10)
    r = drive_greedy(sharp, loop, 400)
    assert r.left_road and r.steps_driven < 400 and not r.passed
    assert r.offsets_m[-1] < -loop.half_width_m  # off to the right
    b = drive_baseline(loop, 400)
    assert not b.left_road and b.steps_driven == 400
    assert b.mean_abs_offset_m < 0.3 and b.passed


def test_a_learning_run_is_reproducible_from_its_seed() -> None:
    settings = Settings(name="lateral", actions=150, seed=4)

    def once() -> ex.TrainingRecord:
        return ex.learning_run(settings, "lateral", ex.learner_mapping(settings, "lateral")).record

    a, b = once(), once()
    assert np.array_equal(a.actions, b.actions) and np.array_equal(a.states, b.states)
    assert np.array_equal(a.d_true_m, b.d_true_m)
    assert np.array_equal(a.q, b.q, equal_nan=True)
    assert len(set(a.actions.tolist())) > 1  # it did explore


def test_picture_is_noisy_and_jpeg_decoded() -> None:
    loop = ClosedLoop("gentle", "compact", "svideo", 3)
    loop.reset()
    assert loop.obs is not None
    img = loop.picture()
    assert img.shape == loop.obs.shape and img.dtype == np.uint8
    assert not np.array_equal(img, loop.obs)


# --------------------------------------------------------------------------------------------
# CLI


def test_cli_errors_are_one_line_and_exit_2(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    assert main(["bogus"]) == 2
    assert main(["lateral", "--actions", "0"]) == 2
    assert main(["lateral", "--quick", "--track", str(tmp_path / "none.toml"),
                 "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert "error" in err and "Traceback" not in err
    assert main(["lateral", "--quick", "--noise", "nope", "--out", str(tmp_path)]) == 2
    assert "unknown noise preset" in capsys.readouterr().err
    assert main(["lateral", "--track", "gentle", "--eval-track", "gentle"]) == 2
    a_file = tmp_path / "a_file"
    a_file.write_text("x")
    assert main(["lateral", "--quick", "--out", str(a_file)]) == 2
    assert "not a folder" in capsys.readouterr().err
    a_file.unlink()
    assert main(["lateral", "--help"]) == 0
    assert not list(tmp_path.iterdir())  # nothing written on bad input


def test_chain_is_delegated(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    rc = main(["chain", "--quick", "--out", str(tmp_path), "--json"])
    out = capsys.readouterr().out.strip().splitlines()
    summary = json.loads(out[-1])
    assert summary["experiment"] == "chain"
    assert rc == (0 if summary["reproduced"] else 1)
    for name in ("chain.json", "chain.md", "chain.png"):
        assert (tmp_path / name).stat().st_size > 0
    json.loads((tmp_path / "chain.json").read_text())


# --------------------------------------------------------------------------------------------
# Every experiment end to end in --quick mode

_PROMISED = {
    "lateral": ["qspace.png", "tderr.png", "smoothness.png", "counts.png", "evaluation.png"],
    "angle": ["qspace.png", "tderr.png", "smoothness.png", "counts.png", "evaluation.png"],
    "alpha": ["smoothness_alpha.png", "q_magnitude_alpha.png", "alpha0.1_qspace.png",
              "alpha0.5_qspace.png", "alpha0.1_smoothness.png", "alpha0.5_tderr.png"],
    "epsilon": ["counts_epsilon.png", "epsilon0.1_qspace.png", "epsilon1_qspace.png"],
    "situations": ["learning_time.png", "smoothness_situations.png", "counts_situations.png"],
}


@pytest.mark.parametrize("name", ["lateral", "angle", "alpha", "epsilon", "situations"])
def test_quick_experiment_writes_what_it_promises(
    name: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    rc = main([name, "--quick", "--out", str(tmp_path), "--json", "--seed", "1"])
    out = capsys.readouterr().out.strip().splitlines()
    summary = json.loads(out[-1])  # --json: the summary is the last stdout line
    assert summary["experiment"] == name
    assert rc == (0 if summary["reproduced"] and summary["targets_met"] is not False else 1)
    for png in _PROMISED[name]:
        data = (tmp_path / png).read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n", png
    report = json.loads((tmp_path / f"{name}.json").read_text())
    assert report["reproduced"] == summary["reproduced"]
    assert report["findings"] and all(isinstance(f["reproduced"], bool) for f in report["findings"])
    # the verdict is the conjunction of the paper's findings
    paper = [f["reproduced"] for f in report["findings"] if f["kind"] == "paper"]
    assert report["reproduced"] == all(paper)
    assert sorted(Path(f).name for f in report["files"]) == sorted(
        p.name for p in tmp_path.iterdir()
    )
    md = (tmp_path / f"{name}.md").read_text()
    assert md.startswith(f"# Experiment `{name}`")
    for run in report["runs"].values():
        assert run["actions"] == ex.BUDGETS[name][1]
    if name in ("lateral", "angle"):
        target = [f for f in report["findings"] if f["kind"] == "target"][0]
        tracks = {d["track"] for d in target["numbers"]["learned"]}
        assert len(tracks) == 2  # training track and an unseen one
        assert len(target["numbers"]["baseline"]) == 2


def test_rlsteer_experiment_help_is_the_experiments_help(capsys: pytest.CaptureFixture[str]) -> None:
    from system_pc.rlsteer import main as rlsteer_main

    assert rlsteer_main(["experiment", "--help"]) == 0
    out = capsys.readouterr().out
    assert "usage: rlsteer experiment" in out and "--actions" in out
