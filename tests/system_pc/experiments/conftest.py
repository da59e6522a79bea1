"""A scripted driver for the loop tests: the `Learner` surface `train` and the drives use, without
perception, always giving the same command."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from types import SimpleNamespace

import numpy as np
import pytest

from system_pc.learner import LearnerConfig
from system_pc.learning.agent import Agent, AgentConfig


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


class ConstantDriver:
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


@pytest.fixture
def constant_driver() -> Callable[[int], ConstantDriver]:
    """``constant_driver(action)``: a new scripted driver that always commands ``action``."""
    return ConstantDriver
