"""Reward generation from the image (paper §4): lateral deviation, and a delayed section timer.

The paper's System-PC generates the reward itself: "a value representing the lateral deviation
from the middle of the road if the agent has to learn to follow any road course – however, the
reward can also be a timer value measuring the time needed for a road section if the agent is to
learn to pass a road section in the shortest possible time."

Lateral reward (`lateral_reward`), from the ACSD's estimated lateral offset d (never from the
simulator's truth unless a run explicitly asks for telemetry reward, via `lateral_reward_of`)::

    r = 1 - 2 * min(|d| / scale_m, 1) ** exponent            road found
    r = lost_penalty                                          road lost

so r is continuous in d, 1 on the centreline, -1 from ``scale_m`` (default: the road edge, 3 m)
outwards, i.e. bounded in [-1, 1] while the road is seen, and much lower (default -10) when the
road is lost, which is what ends a simulated episode (leaving the road).

Section-timer reward (`SectionTimer`): a *delayed* reward. Nothing is paid while a road section is
being driven; when a section ends, the time it took is paid as
``r = clip((reference_time_s - t) / reference_time_s, -1, 1)`` (faster than the reference is
positive), and losing the road pays ``lost_penalty`` and restarts the section. Where the section
boundaries come from is the caller's business: in simulation from the telemetry
(`simulator_pc.simulation.Telemetry.section_completed` and ``last_section_time_s``; sections are
``SimConfig.section_length_m`` of distance along the road), on a real track from a lap beacon or
an odometer. `SectionTimer.from_telemetry` reads any object with those attributes.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import ClassVar, Protocol

from common.config import Config, setting
from system_pc.errors import ConfigError
from system_pc.perception.acsd import Acsd


@dataclass(frozen=True)
class LateralRewardConfig(Config):
    """Shape of the lateral-deviation reward."""

    section: ClassVar[str] = "reward"
    error: ClassVar[type[Exception]] = ConfigError

    scale_m: float = setting(3.0, gt=0.0)
    """|d| at which the reward reaches -1 [m] (default: the road edge of a 2 x 3 m road)."""
    exponent: float = setting(2.0, ge=0.5, le=8.0)
    lost_penalty: float = setting(-10.0, lt=-1.0)
    """Reward when the road is lost (must be below -1: worse than any seen position)."""


def lateral_reward_of(
    offset_m: float, road_found: bool, config: LateralRewardConfig | None = None
) -> float:
    """The lateral reward of an offset d [m] (for a telemetry-reward run, or tests)."""
    cfg = config or LateralRewardConfig()
    if not road_found or not math.isfinite(offset_m):
        return cfg.lost_penalty
    x = min(abs(offset_m) / cfg.scale_m, 1.0)
    return 1.0 - 2.0 * x**cfg.exponent


def lateral_reward(acsd: Acsd, config: LateralRewardConfig | None = None) -> float:
    """The lateral reward of an image, from its ACSD's estimated lateral offset."""
    return lateral_reward_of(acsd.lateral_offset_m, acsd.road_found, config)


@dataclass(frozen=True)
class SectionRewardConfig(Config):
    """The section timer: reference time of a section and the penalty for losing the road."""

    section: ClassVar[str] = "section_reward"
    error: ClassVar[type[Exception]] = ConfigError

    reference_time_s: float = setting(5.0, gt=0.0)
    """Time the reward is measured against [s] (e.g. section length / a typical speed)."""
    lost_penalty: float = setting(-10.0, lt=-1.0)


class SectionEvents(Protocol):
    """What `SectionTimer.from_telemetry` reads (the simulator's Telemetry has these)."""

    sim_time_s: float
    section_completed: bool
    last_section_time_s: float | None


class SectionTimer:
    """Delayed reward: 0 while a section is driven, the timed result when it ends."""

    def __init__(self, config: SectionRewardConfig | None = None) -> None:
        self.config = config or SectionRewardConfig()
        self.elapsed_s = 0.0
        self.sections = 0
        self.last_time_s: float | None = None
        self._last_clock: float | None = None

    def reset(self) -> None:
        """A new episode: the section in progress is forgotten."""
        self.elapsed_s = 0.0
        self._last_clock = None

    def payout(self, section_time_s: float) -> float:
        ref = self.config.reference_time_s
        return max(-1.0, min(1.0, (ref - section_time_s) / ref))

    def step(
        self,
        dt_s: float,
        section_completed: bool,
        section_time_s: float | None = None,
        road_lost: bool = False,
    ) -> float:
        """Advance the timer by ``dt_s``; the reward of this step.

        ``section_time_s``: the section's measured time when the source provides it (telemetry),
        else the timer's own sum of ``dt_s``.
        """
        if not math.isfinite(dt_s) or dt_s < 0:
            raise ConfigError(f"section timer: dt_s must be finite and >= 0, got {dt_s}")
        self.elapsed_s += dt_s
        if road_lost:
            self.elapsed_s = 0.0
            return self.config.lost_penalty
        if not section_completed:
            return 0.0
        t = (
            self.elapsed_s
            if section_time_s is None or not math.isfinite(section_time_s)
            else float(section_time_s)
        )
        self.elapsed_s = 0.0
        self.sections += 1
        self.last_time_s = t
        return self.payout(t)

    def from_telemetry(self, telemetry: SectionEvents, road_lost: bool = False) -> float:
        """One step from a telemetry record: the clock is its simulation time."""
        now = float(telemetry.sim_time_s)
        dt = 0.0 if self._last_clock is None else max(now - self._last_clock, 0.0)
        self._last_clock = now
        return self.step(
            dt, bool(telemetry.section_completed), telemetry.last_section_time_s, road_lost
        )
