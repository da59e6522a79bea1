"""The in-process loop (`system_pc.experiments.training`): episodes, records, reproducibility."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

from system_pc.experiments.settings import Settings
from system_pc.experiments.tasks import learner_mapping
from system_pc.experiments.training import ClosedLoop, TrainingRecord, learning_run, train


def test_train_counts_offroad_and_truncated_episodes(
    constant_driver: Callable[[int], Any],
) -> None:
    loop = ClosedLoop("gentle", "compact", "svideo", 0)
    driver: Any = constant_driver(0)  # sharp left: leaves the road again and again
    rec = train(driver, loop, 300, snapshot_every=50, min_count=1, max_episode_actions=1000)
    assert rec.n == 300 and rec.actions.tolist() == [0] * 300
    assert rec.offroad_episodes >= 2 and rec.truncated_episodes == 0
    assert driver.episode_starts == rec.offroad_episodes + 1  # every new episode flagged
    assert sum(rec.episode_lengths) == 300
    assert rec.snapshot_steps.tolist() == [50, 100, 150, 200, 250, 300]
    assert np.max(rec.d_true_m) > 2.0  # the ground truth saw it drift off to the left
    straight: Any = constant_driver(5)
    rec = train(straight, loop, 120, snapshot_every=50, min_count=1, max_episode_actions=50)
    # time limits: no lost-road penalty (end_episode), just a fresh start for perception
    assert rec.truncated_episodes == 2 and straight.ended == []
    assert straight.perception.resets == 2
    assert rec.snapshot_steps.tolist() == [50, 100, 120]


def test_a_learning_run_is_reproducible_from_its_seed() -> None:
    settings = Settings(name="lateral", actions=150, seed=4)

    def once() -> TrainingRecord:
        return learning_run(settings, "lateral", learner_mapping(settings, "lateral")).record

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
