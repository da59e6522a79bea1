"""The Gymnasium environment ``rlsteer/Road-v0``: camera image in, one of 11 commands out.

Observation: the camera image (uint8, H x W x 3 BGR or H x W grey). Action: ``Discrete(11)``,
0 = sharp left ... 10 = sharp right (paper §6.1). The reward here is computed from the ground
truth, ``1 - (d / half_width)^2`` and ``-1`` on leaving the road, for generic RL baselines; the
System-PC never uses it: it generates its own reward from the image, as in the paper (§4).
``info`` carries the ground truth (lateral offset, heading error, s, lap and section timers).

Options of ``reset(options=...)``: ``random_start`` (bool). Constructor options: ``track``
(built-in name or track file), ``vehicle`` (preset name), ``camera`` (CameraConfig or mapping),
``sim`` (SimConfig or mapping).
"""

from __future__ import annotations

from dataclasses import fields
from typing import Any, SupportsFloat

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from simulator_pc.camera_config import CameraConfig
from simulator_pc.road import Road, resolve_track
from simulator_pc.simulation import SimConfig, Simulation, Telemetry
from simulator_pc.vehicle import N_COMMANDS, VehicleParams, vehicle_preset

ENV_ID = "rlsteer/Road-v0"


def _build(cls: type, value: Any) -> Any:
    if value is None:
        return cls()
    if isinstance(value, cls):
        return value
    if isinstance(value, dict):
        names = {f.name for f in fields(cls)}
        unknown = set(value) - names
        if unknown:
            raise ValueError(f"unknown {cls.__name__} option(s): {', '.join(sorted(unknown))}")
        return cls(**value)
    raise TypeError(f"expected {cls.__name__} or a mapping, got {type(value).__name__}")


class RoadEnv(gym.Env[np.ndarray, np.int64]):
    metadata = {"render_modes": ["rgb_array"], "render_fps": 25}

    def __init__(
        self,
        track: str | Road = "gentle",
        vehicle: str | VehicleParams = "compact",
        camera: CameraConfig | dict[str, Any] | None = None,
        sim: SimConfig | dict[str, Any] | None = None,
        render_mode: str | None = None,
    ) -> None:
        road = track if isinstance(track, Road) else resolve_track(track)
        params = vehicle if isinstance(vehicle, VehicleParams) else vehicle_preset(vehicle)
        self.sim = Simulation(road, params, _build(CameraConfig, camera), _build(SimConfig, sim))
        self.render_mode = render_mode
        self.observation_space = spaces.Box(
            0, 255, shape=self.sim.camera.config.shape, dtype=np.uint8
        )
        self.action_space = spaces.Discrete(N_COMMANDS)
        self._last_obs: np.ndarray | None = None

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=seed)
        random_start = None if not options else options.get("random_start")
        tel = self.sim.reset(self.np_random, random_start=random_start)
        self._last_obs = self.sim.render()
        return self._last_obs, self._info(tel)

    @staticmethod
    def _info(tel: Telemetry) -> dict[str, Any]:
        info = tel.as_dict()
        info.pop("episode")  # a counter across resets: seeded resets must give equal infos
        return info

    def step(
        self, action: np.int64 | int
    ) -> tuple[np.ndarray, SupportsFloat, bool, bool, dict[str, Any]]:
        a = int(action)
        if not 0 <= a < N_COMMANDS:  # action_space.contains, without its ~10 us of numpy checks
            raise ValueError(f"action must be in 0..{N_COMMANDS - 1}, got {action!r}")
        tel = self.sim.step(self.sim.vehicle.params.command_to_steer_rad(a))
        self._last_obs = self.sim.render()
        if tel.offroad:
            reward = -1.0
        else:
            reward = 1.0 - (tel.lateral_offset_m / self.sim.road.half_width_m) ** 2
        terminated = self.sim.done
        return self._last_obs, reward, terminated, False, self._info(tel)

    def render(self) -> np.ndarray | None:
        if self.render_mode != "rgb_array":
            return None
        img = self._last_obs if self._last_obs is not None else self.sim.render()
        if img.ndim == 2:
            img = np.repeat(img[:, :, None], 3, axis=2)
        return img[:, :, ::-1].copy()  # BGR -> RGB
