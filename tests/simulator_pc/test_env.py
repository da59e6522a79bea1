"""The Gymnasium environment, the simulator core's episodes and timers, and the baseline."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import simulator_pc  # noqa: F401  (registers rlsteer/Road-v0)
from simulator_pc.baseline import PurePursuit
from simulator_pc.env import RoadEnv
from simulator_pc.road import BUILTIN_TRACKS, builtin_track
from simulator_pc.simulation import SimConfig, Simulation
from simulator_pc.vehicle import PRESETS


def test_check_env_passes() -> None:
    env = gym.make("rlsteer/Road-v0", track="mixed", vehicle="van")
    check_env(env.unwrapped)
    env.close()


def test_spaces_and_info() -> None:
    env = RoadEnv(camera={"color": "gray", "width_px": 160, "height_px": 120})
    obs, info = env.reset(seed=3)
    assert obs.shape == (120, 160)
    assert isinstance(env.action_space, gym.spaces.Discrete) and env.action_space.n == 11
    for key in ("lateral_offset_m", "heading_error_rad", "s_m", "lap_time_s", "section"):
        assert key in info


def _rollout(seed: int) -> tuple[list[np.ndarray], list[float]]:
    env = RoadEnv(track="twisty")
    obs, _ = env.reset(seed=seed, options={"random_start": True})
    frames, offsets = [obs], []
    rng = np.random.default_rng(seed)
    for _ in range(60):
        obs, _, term, trunc, info = env.step(int(rng.integers(3, 8)))
        frames.append(obs)
        offsets.append(info["lateral_offset_m"])
        if term:
            break
    return frames, offsets


def test_same_seed_same_rollout() -> None:
    a, da = _rollout(5)
    b, db = _rollout(5)
    c, dc = _rollout(6)
    assert da == db and all(np.array_equal(x, y) for x, y in zip(a, b, strict=True))
    assert da != dc


def test_leaving_the_road_ends_the_episode() -> None:
    env = RoadEnv(track="gentle")
    env.reset(seed=0)
    for _ in range(400):
        _, reward, term, _, info = env.step(0)  # sharp left forever
        if term:
            break
    assert term and info["offroad"] and reward == -1.0
    assert abs(info["lateral_offset_m"]) > 3.0


def test_bad_action_is_rejected() -> None:
    env = RoadEnv()
    env.reset(seed=0)
    for bad in (11, -1):
        with pytest.raises(ValueError):
            env.step(bad)


def test_section_timer_and_lap_timer() -> None:
    road = builtin_track("gentle")
    v = PRESETS["compact"]
    sim = Simulation(road, v, config=SimConfig(section_length_m=60.0))
    pp = PurePursuit()
    sections: list[float] = []
    while sim.lap < 1:
        tel = sim.step(pp.steer_rad(road, v, sim.vehicle.state, sim.s_m))
        if tel.section_completed:
            assert tel.last_section_time_s is not None
            sections.append(tel.last_section_time_s)
    # 60 m at 12 m/s with a centred vehicle takes about 5 s per section
    assert len(sections) == int(road.length_m // 60.0)
    assert np.allclose(sections, 5.0, atol=0.2)
    assert sim.last_lap_time_s == pytest.approx(road.length_m / v.speed_mps, rel=0.02)


@pytest.mark.parametrize("track", BUILTIN_TRACKS)
@pytest.mark.parametrize("vehicle", sorted(PRESETS))
def test_baseline_keeps_every_course_for_a_full_lap(track: str, vehicle: str) -> None:
    road = builtin_track(track)
    params = PRESETS[vehicle]
    sim = Simulation(road, params)
    pp = PurePursuit()
    worst = 0.0
    for _ in range(int(road.length_m / params.speed_mps / sim.config.dt_s * 1.2)):
        cmd = pp.command(road, params, sim.vehicle.state, sim.s_m)  # the 11 discrete commands
        sim.step(params.command_to_steer_rad(cmd))
        worst = max(worst, abs(sim.d_m))
        assert not sim.done
        if sim.lap >= 1:
            break
    assert sim.lap == 1
    assert worst < 0.5
