"""The simulator core: a vehicle on a road seen by a camera, stepped at a fixed rate. No I/O.

One step = apply the target steering angle through the actuator, move the vehicle one ``dt_s``,
track its Frenet position, update lap and section timers, and decide whether the episode ended
(leaving the road). The picture comes from `render()`; the ground truth from `telemetry()`.
Both the Gymnasium environment and the Simulator-PC process drive this class.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, ClassVar

import numpy as np
from numpy.typing import NDArray

from common.config import Config, setting
from simulator_pc.camera import Camera, MarkTruth
from simulator_pc.camera_config import CameraConfig
from simulator_pc.errors import ConfigError
from simulator_pc.road import Road
from simulator_pc.vehicle import Vehicle, VehicleParams


@dataclass(frozen=True)
class SimConfig(Config):
    """Episode rules. Times in seconds, lengths in metres."""

    section: ClassVar[str] = "simulation"
    error: ClassVar[type[Exception]] = ConfigError

    dt_s: float = setting(0.04, ge=1e-3, le=0.5)
    """Simulation step: 40 ms, one PAL frame (25 frames/s)."""
    section_length_m: float = setting(50.0, gt=0.0)
    """Length of a timed road section (the section-timer reward's boundaries)."""
    offroad_margin_m: float = 0.0
    """The episode ends when the rear axle centre is this far beyond the road edge."""
    random_start: bool = False
    start_offset_max_m: float = setting(1.5, ge=0.0)
    start_heading_max_rad: float = setting(0.08, ge=0.0)


@dataclass
class Telemetry:
    """Ground truth of one step: for evaluation, plots and logs only, never for learning."""

    step: int
    sim_time_s: float
    x_m: float
    y_m: float
    yaw_rad: float
    s_m: float
    lateral_offset_m: float
    heading_error_rad: float
    steer_rad: float
    speed_mps: float
    lap: int
    lap_time_s: float
    last_lap_time_s: float | None
    section: int
    section_time_s: float
    last_section_time_s: float | None
    section_completed: bool
    offroad: bool
    episode: int
    curvature_1pm: float
    extra: dict[str, Any] = field(default_factory=dict)

    def as_dict(self) -> dict[str, Any]:
        d = {k: v for k, v in self.__dict__.items() if k != "extra"}
        d.update(self.extra)
        return d


class Simulation:
    """A vehicle on a road with a camera."""

    def __init__(
        self,
        road: Road,
        vehicle: VehicleParams,
        camera: CameraConfig | None = None,
        config: SimConfig | None = None,
    ) -> None:
        self.road = road
        self.config = config or SimConfig()
        self.vehicle = Vehicle(vehicle, self.config.dt_s)
        self.camera = Camera(camera)
        self.episode = 0
        self._rng = np.random.default_rng()
        self.reset()

    # -- episodes ---------------------------------------------------------------------------
    def reset(
        self, rng: np.random.Generator | None = None, *, random_start: bool | None = None
    ) -> Telemetry:
        """Start an episode at the track start, or at a seeded random pose on the road."""
        if rng is not None:
            self._rng = rng
        cfg = self.config
        rand = cfg.random_start if random_start is None else random_start
        s0 = self.road.start_s_m
        d0 = 0.0
        dyaw = 0.0
        if rand:
            s0 = float(
                self._rng.uniform(
                    0.0, self.road.length_m if self.road.closed else self.road.length_m * 0.5
                )
            )
            d0 = float(self._rng.uniform(-cfg.start_offset_max_m, cfg.start_offset_max_m))
            dyaw = float(self._rng.uniform(-cfg.start_heading_max_rad, cfg.start_heading_max_rad))
        x, y = self.road.to_world(s0, d0)
        yaw = float(self.road.heading_at(s0)) + dyaw
        self.vehicle.reset(float(x), float(y), yaw)
        self.step_count = 0
        self.sim_time_s = 0.0
        self.s_m = float(self.road.wrap_s(s0))
        self.d_m = d0
        self.distance_m = 0.0
        self.lap = 0
        self.lap_start_s = 0.0
        self.last_lap_time_s: float | None = None
        self.section = 0
        self.section_start_time_s = 0.0
        self.last_section_time_s: float | None = None
        self.section_completed = False
        self.offroad = False
        self.episode += 1
        return self.telemetry()

    def step(self, target_steer_rad: float) -> Telemetry:
        """Advance one ``dt_s`` with the given steering target (through the actuator)."""
        self.vehicle.step(target_steer_rad)
        st = self.vehicle.state
        self.step_count += 1
        self.sim_time_s += self.config.dt_s
        s_new, d_new = self.road.to_frenet_near(st.x_m, st.y_m, self.s_m)
        self.distance_m += self.road.progress(self.s_m, float(s_new))
        self.s_m, self.d_m = float(s_new), float(d_new)
        self.section_completed = False
        sec = int(math.floor(max(self.distance_m, 0.0) / self.config.section_length_m))
        if sec > self.section:
            self.last_section_time_s = self.sim_time_s - self.section_start_time_s
            self.section_start_time_s = self.sim_time_s
            self.section = sec
            self.section_completed = True
        if self.road.closed and self.distance_m >= (self.lap + 1) * self.road.length_m:
            self.last_lap_time_s = self.sim_time_s - self.lap_start_s
            self.lap_start_s = self.sim_time_s
            self.lap += 1
        limit = self.road.half_width_m + self.config.offroad_margin_m
        end_of_road = (not self.road.closed) and self.s_m >= self.road.length_m - 1e-6
        self.offroad = abs(self.d_m) > limit
        self.end_of_road = end_of_road
        return self.telemetry()

    @property
    def done(self) -> bool:
        """The episode ended: off the road, or at the end of an open road."""
        return self.offroad or getattr(self, "end_of_road", False)

    # -- sensing ----------------------------------------------------------------------------
    def _camera_s_hint(self) -> float:
        st = self.vehicle.state
        c = self.camera.config
        return self.s_m + c.forward_m * math.cos(self.road.heading_error(self.s_m, st.yaw_rad))

    def render(self) -> NDArray[np.uint8]:
        st = self.vehicle.state
        return self.camera.render(
            self.road, st.x_m, st.y_m, st.yaw_rad, s_hint=self._camera_s_hint()
        )

    def ground_truth(self) -> MarkTruth:
        st = self.vehicle.state
        return self.camera.ground_truth(
            self.road, st.x_m, st.y_m, st.yaw_rad, s_hint=self._camera_s_hint()
        )

    def telemetry(self) -> Telemetry:
        st = self.vehicle.state
        return Telemetry(
            step=self.step_count,
            sim_time_s=self.sim_time_s,
            x_m=st.x_m,
            y_m=st.y_m,
            yaw_rad=st.yaw_rad,
            s_m=self.s_m,
            lateral_offset_m=self.d_m,
            heading_error_rad=self.road.heading_error(self.s_m, st.yaw_rad),
            steer_rad=st.steer_rad,
            speed_mps=st.speed_mps,
            lap=self.lap,
            lap_time_s=self.sim_time_s - self.lap_start_s,
            last_lap_time_s=self.last_lap_time_s,
            section=self.section,
            section_time_s=self.sim_time_s - self.section_start_time_s,
            last_section_time_s=self.last_section_time_s,
            section_completed=self.section_completed,
            offroad=self.offroad,
            episode=self.episode,
            curvature_1pm=float(np.interp(self.s_m, self.road.s, self.road.kappa)),
        )
