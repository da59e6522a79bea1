"""The options of one experiment (`Settings`) and the defaults the command line resolves them from.

Budgets are actions per learning run; every experiment of `system_pc.experiments.run` makes one
or more learning runs of ``Settings.actions`` actions each.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import ClassVar

from common.config import Config, setting
from system_pc.errors import ConfigError
from system_pc.learning.smoothness import DEFAULT_LAM

#: Actions per learning run: (full, --quick). The paper's series: ~7,000 / ~30,000 / ~170,000.
BUDGETS: dict[str, tuple[int, int]] = {
    "lateral": (20_000, 500),
    "angle": (50_000, 500),
    "alpha": (7_000, 300),
    "epsilon": (10_000, 300),
    "situations": (10_000, 250),
}
#: Evaluation drive length (steps of 40 ms): (full, --quick).
EVAL_STEPS = (2_000, 120)
#: Unseen built-in track used to evaluate a policy learned on a given track.
UNSEEN_TRACK = {"gentle": "mixed", "mixed": "gentle", "twisty": "mixed"}


@dataclass(frozen=True)
class Settings(Config):
    """Options shared by every experiment (units in the names; actions are per learning run)."""

    section: ClassVar[str] = "experiment"
    error: ClassVar[type[Exception]] = ConfigError

    name: str
    actions: int = setting(ge=1)
    seed: int = setting(0, ge=0)
    track: str = "gentle"
    eval_track: str = "mixed"
    vehicle: str = "compact"
    noise: str = "svideo"
    jpeg_quality: int = setting(85, ge=1, le=100)
    eval_steps: int = setting(EVAL_STEPS[0], ge=1)
    quick: bool = False
    out: Path = Path("runs/experiments")
    max_episode_actions: int = setting(1_500, ge=1)
    """Training episodes are truncated after this many actions (a time limit, no penalty)."""
    random_start: bool = True
    """Training episodes start at a random pose, so edge situations are met early."""
    start_offset_max_m: float = setting(2.0, ge=0.0)
    start_heading_max_rad: float = setting(0.1, ge=0.0)
    min_count: int = setting(3, ge=0)
    """Q-values updated fewer times are hidden in figures, Smoothness and greedy choices."""
    smoothness_lam: float = setting(DEFAULT_LAM, ge=0.0)
    alpha: float | None = setting(None, gt=0.0, le=1.0)
    gamma: float | None = setting(None, ge=0.0, le=1.0)
    epsilon: float | None = setting(None, ge=0.0, le=1.0)
    progress: bool = False

    @property
    def snapshot_every(self) -> int:
        """Actions between two recorded Q tables (about 200 per run)."""
        return max(10, self.actions // 200)
