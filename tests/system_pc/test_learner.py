"""The Learner glue: one image -> one action, persistence, configuration errors."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from simulator_pc.road import builtin_track
from simulator_pc.simulation import Simulation
from simulator_pc.vehicle import vehicle_preset
from system_pc.errors import ConfigError, KnowledgeError
from system_pc.learner import Learner, LearnerConfig
from system_pc.learning.knowledge import load_knowledge, save_knowledge


def _drive(learner: Learner, n: int, seed: int = 0) -> list[int]:
    road, params = builtin_track("gentle"), vehicle_preset("compact")
    sim = Simulation(road, params)
    sim.reset(np.random.default_rng(seed), random_start=True)
    actions = []
    for i in range(n):
        step = learner.step(sim.render(), episode_start=i == 0)
        actions.append(step.action)
        sim.step(params.command_to_steer_rad(step.action))
        if sim.done:
            sim.reset(random_start=True)
            learner.end_episode()
    return actions


def test_steps_learn_and_grow_situations() -> None:
    learner = Learner(LearnerConfig.from_mapping({"seed": 1}))
    actions = _drive(learner, 300)
    assert set(actions) <= set(range(11)) and len(set(actions)) > 3
    assert len(learner.situations) >= 3
    assert learner.agent.table.counts.sum() >= 290  # every transition but episode starts updated
    assert learner.smoothness() is not None


def test_same_seed_same_actions() -> None:
    a = _drive(Learner(LearnerConfig.from_mapping({"seed": 5})), 200)
    b = _drive(Learner(LearnerConfig.from_mapping({"seed": 5})), 200)
    assert a == b


def test_snapshot_round_trip_resumes_the_same_knowledge(tmp_path: Path) -> None:
    learner = Learner(LearnerConfig.from_mapping({"seed": 2}))
    _drive(learner, 250)
    path = tmp_path / "kb.db"
    save_knowledge(path, learner.snapshot({"note": "test"}))
    snap = load_knowledge(path)
    resumed = Learner(LearnerConfig.from_mapping({"seed": 2}), snapshot=snap)
    np.testing.assert_array_equal(
        resumed.agent.table.q[: snap.n_states], learner.agent.table.q[: snap.n_states]
    )
    assert len(resumed.situations) == len(learner.situations)
    np.testing.assert_array_equal(resumed.situations.vectors, learner.situations.vectors)
    # the mark statistics came back too: the guided search is ready at once
    assert resumed.perception.statistics.n_samples == learner.perception.statistics.n_samples


def test_knowledge_of_another_granularity_is_refused(tmp_path: Path) -> None:
    learner = Learner(LearnerConfig.from_mapping({"seed": 2}))
    _drive(learner, 50)
    path = tmp_path / "kb.db"
    save_knowledge(path, learner.snapshot())
    other = LearnerConfig.from_mapping(
        {"perception": {"acsd": {"lateral_bins": 11, "heading_bins": 1}}}
    )
    with pytest.raises(KnowledgeError, match="granularity"):
        Learner(other, snapshot=load_knowledge(path))


def test_ranges_of_single_bin_dimensions_do_not_make_another_granularity(tmp_path: Path) -> None:
    learner = Learner(
        LearnerConfig.from_mapping({"seed": 2, "perception": {"acsd": {"heading_range_rad": 0.1}}})
    )
    _drive(learner, 30)
    path = tmp_path / "kb.db"
    save_knowledge(path, learner.snapshot())
    # the default has one heading bin too: its range shapes no situation
    resumed = Learner(LearnerConfig.from_mapping({"seed": 2}), snapshot=load_knowledge(path))
    assert len(resumed.situations) == len(learner.situations)
    with pytest.raises(KnowledgeError, match="granularity"):
        Learner(
            LearnerConfig.from_mapping({"perception": {"acsd": {"position_bins": 9}}}),
            snapshot=load_knowledge(path),
        )


def test_heading_term_of_the_reward() -> None:
    learner = Learner(LearnerConfig.from_mapping({"heading_weight": 1.0}))

    class A:
        lateral_offset_m = 0.0
        road_found = True
        heading_error_rad = 0.05

    assert learner.reward(A()) == pytest.approx(1.0 - 0.25)  # (0.05 / 0.1)^2
    A.heading_error_rad = 1.0
    assert learner.reward(A()) == pytest.approx(0.0)  # capped at the scale
    plain = Learner(LearnerConfig.from_mapping({"heading_weight": 0.0}))
    assert plain.reward(A()) == pytest.approx(1.0)


@pytest.mark.parametrize(
    "bad", [{"speed": 3}, {"agent": {"alpha": 2.0}}, {"perception": {"acsd": {"lateral_bins": 0}}}]
)
def test_malformed_config_is_a_clear_error(bad: dict[str, object]) -> None:
    with pytest.raises((ConfigError, ValueError)):
        LearnerConfig.from_mapping(bad)


@pytest.mark.parametrize(
    ("bad", "message"),
    [
        (3, "learner: expected a table, got 3"),
        ({"agent": 3}, "learner.agent: expected a table, got 3"),
        ({"perception": {"acsd": 5}}, "learner.perception.acsd: expected a table, got 5"),
        ({"smoothness": 5}, "learner.smoothness: expected a table, got 5"),
        ({"heading_weight": "x"}, "learner.heading_weight: expected a number, got 'x'"),
        ({"heading_weight": True}, "learner.heading_weight: expected a number, got True"),
        ({"heading_weight": -1.0}, "learner.heading_weight: must be >= 0, got -1.0"),
        ({"k_neighbours": "x"}, "learner.k_neighbours: expected an integer, got 'x'"),
        ({"situation_capacity": 0}, "learner.situation_capacity: must be >= 1, got 0"),
        ({"seed": 1.5}, "learner.seed: expected an integer, got 1.5"),
        (
            {"perception": {"camera": {"homography": [1.0, "a"]}}},
            "learner.perception.camera.homography[1]: expected a number, got 'a'",
        ),
        (
            {"agent": {"epsilon_final": "x"}},
            "learner.agent.epsilon_final: expected a number, got 'x'",
        ),
    ],
)
def test_mistyped_config_names_the_field(bad: object, message: str) -> None:
    with pytest.raises(ConfigError) as err:
        LearnerConfig.from_mapping(bad)
    assert str(err.value) == message


def test_well_typed_config_is_accepted_with_integers_for_floats() -> None:
    config = LearnerConfig.from_mapping(
        {
            "heading_weight": 1,
            "k_neighbours": 3,
            "agent": {"alpha": 0.5, "epsilon_final": None},
            "perception": {"acsd": {"lateral_bins": 5}},
        }
    )
    assert (
        config.heading_weight,
        config.k_neighbours,
        config.agent.alpha,
        config.perception.acsd.lateral_bins,
    ) == (1.0, 3, 0.5, 5)


def test_greedy_policy_stays_on_the_road_after_a_ci_sized_budget() -> None:
    """The seeded, in-process version of the loop (svideo noise, JPEG), so the result is exact.

    The real loop's end-to-end test holds the same property through the processes; this one is
    exact and every time, and so guards the whole perception -> situation -> SARSA chain.
    """
    import cv2

    from bridge.noise.config import NoiseConfig
    from bridge.noise.link import AnalogLink

    road, params = builtin_track("gentle"), vehicle_preset("compact")
    links: dict[int, AnalogLink] = {}

    def camera(image: np.ndarray, seed: int) -> np.ndarray:
        link = links.setdefault(
            seed, AnalogLink(NoiseConfig.preset("svideo"), np.random.default_rng(seed + 100))
        )
        noisy, _ = link.apply(image)
        ok, jpeg = cv2.imencode(".jpg", noisy, [cv2.IMWRITE_JPEG_QUALITY, 85])
        assert ok
        decoded = cv2.imdecode(jpeg, cv2.IMREAD_COLOR)
        assert decoded is not None
        return decoded

    def run(learner: Learner, n: int, random_start: bool, seed: int) -> tuple[int, float]:
        sim = Simulation(road, params)
        sim.reset(np.random.default_rng(seed), random_start=random_start)
        departures, offsets = 0, []
        for i in range(n):
            step = learner.step(camera(sim.render(), seed), episode_start=i == 0)
            sim.step(params.command_to_steer_rad(step.action))
            offsets.append(abs(sim.d_m))
            if sim.done:
                departures += 1
                sim.reset(random_start=random_start)
                learner.end_episode()
        return departures, float(np.mean(offsets))

    learner = Learner(LearnerConfig.from_mapping({"seed": 1}))
    before, _ = run(Learner(LearnerConfig.from_mapping({"seed": 1}), learn=False), 1000, False, 5)
    run(learner, 10_000, True, 1)
    learner.learn = learner.agent.learn = False
    after, mean_offset = run(learner, 1000, False, 5)
    assert before >= 5  # with no knowledge it leaves the road again and again
    assert after == 0, (before, after)
    assert mean_offset < 2.0


def test_truncation_drops_the_pending_transition_without_penalty() -> None:
    learner = Learner(LearnerConfig.from_mapping({"seed": 3}))
    _drive(learner, 20)
    q_before = learner.agent.table.q.copy()
    learner.truncate_episode()
    assert learner.agent.pending is None
    np.testing.assert_array_equal(learner.agent.table.q, q_before)  # no terminal update, no penalty
    labels = learner.situation_labels()
    assert len(labels) == len(learner.situations) and len(set(labels)) == len(labels)
