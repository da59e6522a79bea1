"""Rewards from the image: lateral deviation (continuous, bounded, lost penalty), section timer."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from simulator_pc.baseline import PurePursuit
from simulator_pc.road import builtin_track
from simulator_pc.simulation import SimConfig, Simulation
from simulator_pc.vehicle import PRESETS
from system_pc.errors import ConfigError
from system_pc.learning.reward import (
    LateralRewardConfig,
    SectionRewardConfig,
    SectionTimer,
    lateral_reward,
    lateral_reward_of,
)
from system_pc.perception.acsd import Acsd


def acsd(d: float, found: bool = True) -> Acsd:
    nan = np.full((3, 4), np.nan)
    return Acsd(nan, np.zeros((3, 4), dtype=bool), d, 0.0, 0.0, found)


def test_hand_computed_values() -> None:
    cfg = LateralRewardConfig(scale_m=3.0, exponent=2.0, lost_penalty=-10.0)
    assert lateral_reward(acsd(0.0), cfg) == 1.0
    assert lateral_reward(acsd(1.5), cfg) == pytest.approx(1 - 2 * 0.25)  # 0.5
    assert lateral_reward(acsd(-1.5), cfg) == pytest.approx(0.5)  # symmetric
    assert lateral_reward(acsd(3.0), cfg) == pytest.approx(-1.0)
    assert lateral_reward(acsd(4.0), cfg) == pytest.approx(-1.0)  # flat beyond the edge
    assert lateral_reward(acsd(0.0, found=False), cfg) == -10.0
    assert lateral_reward_of(float("nan"), True, cfg) == -10.0


@given(d=st.floats(-20, 20, allow_nan=False), e=st.floats(-1e-3, 1e-3, allow_nan=False))
def test_bounded_and_continuous(d: float, e: float) -> None:
    r = lateral_reward_of(d, True)
    assert -1.0 <= r <= 1.0
    assert (
        abs(lateral_reward_of(d + e, True) - r) <= 4.0 / 3.0 * abs(e) + 1e-12
    )  # Lipschitz 4/scale
    assert lateral_reward_of(d, False) < -1.0  # losing the road is worse than anything seen


def test_reward_falls_with_the_deviation() -> None:
    rs = [lateral_reward_of(d, True) for d in np.linspace(0, 3, 31)]
    assert all(b < a for a, b in zip(rs, rs[1:], strict=False))


def test_config_errors() -> None:
    with pytest.raises(ConfigError, match="lost_penalty"):
        LateralRewardConfig(lost_penalty=-0.5)
    with pytest.raises(ConfigError, match="scale_m"):
        LateralRewardConfig(scale_m=0.0)
    with pytest.raises(ConfigError, match="unknown"):
        LateralRewardConfig.from_mapping({"scale": 1})
    with pytest.raises(ConfigError, match="reference_time_s"):
        SectionRewardConfig(reference_time_s=-1.0)


def test_section_timer_pays_only_at_section_ends() -> None:
    timer = SectionTimer(SectionRewardConfig(reference_time_s=4.0))
    rewards = [timer.step(0.04, False) for _ in range(99)]
    assert rewards == [0.0] * 99  # delayed: nothing while the section is driven
    r = timer.step(0.04, True)  # 100 steps = 4.0 s: exactly the reference
    assert r == pytest.approx(0.0, abs=1e-9) and timer.sections == 1
    for _ in range(79):
        timer.step(0.04, False)
    assert timer.step(0.04, True) == pytest.approx((4.0 - 3.2) / 4.0)  # faster: positive
    assert timer.step(0.04, True, section_time_s=100.0) == -1.0  # bounded below
    assert timer.step(0.04, False, road_lost=True) == -10.0
    assert timer.elapsed_s == 0.0  # the section restarts after losing the road
    with pytest.raises(ConfigError):
        timer.step(-1.0, False)


def test_section_timer_from_simulator_telemetry() -> None:
    """The simulator's telemetry marks section ends; the timer pays the telemetry's section time."""
    road = builtin_track("gentle")
    vp = PRESETS["compact"]
    sim = Simulation(road, vp, config=SimConfig(section_length_m=20.0))
    pilot = PurePursuit()
    timer = SectionTimer(SectionRewardConfig(reference_time_s=20.0 / vp.speed_mps))
    paid = []
    tel = sim.telemetry()
    timer.from_telemetry(tel)
    for _ in range(200):
        tel = sim.step(pilot.steer_rad(road, vp, sim.vehicle.state, sim.s_m))
        r = timer.from_telemetry(tel)
        if tel.section_completed:
            assert tel.last_section_time_s is not None
            assert r == pytest.approx(timer.payout(tel.last_section_time_s))
            paid.append(r)
        else:
            assert r == 0.0
    # 200 steps at 12 m/s = 96 m: four 20 m sections, each driven in about the reference time
    assert len(paid) == 4
    assert all(abs(r) < 0.1 for r in paid)
    assert timer.last_time_s is not None and math.isfinite(timer.last_time_s)
