"""Vehicle models: a kinematic bicycle with a steering actuator, and presets of different vehicles.

The system must self-tune to "any combination of environment and vehicle" (paper §1), so the
presets differ in wheelbase, speed, steering range and, above all, steering dynamics: the truck
steers slowly and with lag, which a learner has to discover on its own.

Model (reference point: rear axle centre), with fixed time step ``dt_s``::

    delta' = clip((delta_cmd - delta) / tau_s, -rate_limit, +rate_limit)   (actuator)
    x'     = v cos(yaw),  y' = v sin(yaw),  yaw' = v tan(delta) / L          (kinematic bicycle)

Position is integrated exactly along the arc of constant curvature over one step, so a steady
steering angle gives a circle of radius L / tan(delta) to machine precision.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Any, ClassVar

import numpy as np

from common.config import Config, setting
from simulator_pc.errors import VehicleConfigError

N_COMMANDS = 11
"""The paper's 11 steering commands, equally spread from sharp left to sharp right (§6.1)."""


@dataclass(frozen=True)
class VehicleParams(Config):
    """Physical parameters of one vehicle. Units are in the names."""

    section: ClassVar[str] = "vehicle"
    error: ClassVar[type[Exception]] = VehicleConfigError

    name: str
    wheelbase_m: float = setting(ge=0.5, le=15.0)
    speed_mps: float = setting(gt=0.0, le=70.0)
    max_steer_rad: float = setting(gt=0.0, lt=math.radians(60))
    """Commanded steering range at the wheels: command 0 = +max (left), 10 = -max (right)."""
    steer_rate_limit_radps: float = setting(gt=0.0)
    steer_tau_s: float = setting(ge=0.0, le=2.0)
    """First-order lag time constant of the steering actuator (0 = no lag)."""
    width_m: float = setting(1.8, ge=0.5, le=3.0)
    length_m: float = 4.3

    def check(self) -> None:
        if self.length_m < self.wheelbase_m:
            raise self.invalid("length_m", f"must be >= wheelbase_m ({self.wheelbase_m})")

    @property
    def min_turn_radius_m(self) -> float:
        return self.wheelbase_m / math.tan(self.max_steer_rad)

    def command_to_steer_rad(self, index: int) -> float:
        """Steering angle of command ``index`` (0 = sharp left ... 10 = sharp right)."""
        if not (0 <= index < N_COMMANDS):
            raise VehicleConfigError(
                f"steering command must be in 0..{N_COMMANDS - 1}, got {index}"
            )
        return self.max_steer_rad * (1.0 - 2.0 * index / (N_COMMANDS - 1))

    def steer_to_command(self, steer_rad: float) -> int:
        """The nearest of the 11 commands to a continuous steering angle."""
        u = float(np.clip(steer_rad / self.max_steer_rad, -1.0, 1.0))
        return int(round((1.0 - u) * (N_COMMANDS - 1) / 2.0))

    @property
    def commands_rad(self) -> np.ndarray:
        return np.array([self.command_to_steer_rad(i) for i in range(N_COMMANDS)])

    def with_overrides(self, **changes: Any) -> VehicleParams:
        return replace(self, **changes)


PRESETS: dict[str, VehicleParams] = {
    "compact": VehicleParams(
        name="compact",
        wheelbase_m=2.6,
        speed_mps=12.0,
        max_steer_rad=0.20,
        steer_rate_limit_radps=0.8,
        steer_tau_s=0.05,
        width_m=1.75,
        length_m=4.2,
    ),
    "van": VehicleParams(
        name="van",
        wheelbase_m=3.4,
        speed_mps=10.0,
        max_steer_rad=0.22,
        steer_rate_limit_radps=0.5,
        steer_tau_s=0.12,
        width_m=2.0,
        length_m=5.4,
    ),
    "truck": VehicleParams(
        name="truck",
        wheelbase_m=5.8,
        speed_mps=8.0,
        max_steer_rad=0.32,
        steer_rate_limit_radps=0.3,
        steer_tau_s=0.25,
        width_m=2.5,
        length_m=9.0,
    ),
}


def vehicle_preset(name: str) -> VehicleParams:
    if name not in PRESETS:
        raise VehicleConfigError(f"unknown vehicle {name!r}; choose one of {', '.join(PRESETS)}")
    return PRESETS[name]


@dataclass
class VehicleState:
    """Mutable state of the vehicle: pose of the rear axle, speed, actual steering angle."""

    x_m: float = 0.0
    y_m: float = 0.0
    yaw_rad: float = 0.0
    speed_mps: float = 0.0
    steer_rad: float = 0.0


def step_actuator(steer_rad: float, target_rad: float, params: VehicleParams, dt_s: float) -> float:
    """One step of the steering actuator: first-order lag, then the rate limit, then the range."""
    # min/max rather than np.clip: the same value, without numpy's per-call cost on scalars
    target = float(min(max(target_rad, -params.max_steer_rad), params.max_steer_rad))
    if params.steer_tau_s > 0:
        desired = steer_rad + (target - steer_rad) * (1.0 - math.exp(-dt_s / params.steer_tau_s))
    else:
        desired = target
    max_step = params.steer_rate_limit_radps * dt_s
    return steer_rad + float(min(max(desired - steer_rad, -max_step), max_step))


def step_kinematics(state: VehicleState, params: VehicleParams, dt_s: float) -> None:
    """Advance the pose one step along the arc of the current steering angle (exact)."""
    v = state.speed_mps
    curvature = math.tan(state.steer_rad) / params.wheelbase_m
    dyaw = v * dt_s * curvature
    dist = v * dt_s
    if abs(dyaw) < 1e-9:
        mid = state.yaw_rad + dyaw / 2
        state.x_m += dist * math.cos(mid)
        state.y_m += dist * math.sin(mid)
    else:
        r = 1.0 / curvature
        state.x_m += r * (math.sin(state.yaw_rad + dyaw) - math.sin(state.yaw_rad))
        state.y_m += -r * (math.cos(state.yaw_rad + dyaw) - math.cos(state.yaw_rad))
    state.yaw_rad += dyaw


class Vehicle:
    """A vehicle of given parameters: the actuator follows a target angle, the body moves."""

    def __init__(self, params: VehicleParams, dt_s: float = 0.04) -> None:
        if not (1e-4 <= dt_s <= 0.5):
            raise VehicleConfigError(f"dt_s must be in [1e-4, 0.5], got {dt_s}")
        self.params = params
        self.dt_s = dt_s
        self.state = VehicleState(speed_mps=params.speed_mps)

    def reset(self, x_m: float, y_m: float, yaw_rad: float, steer_rad: float = 0.0) -> None:
        self.state = VehicleState(x_m, y_m, yaw_rad, self.params.speed_mps, steer_rad)

    def step(self, target_steer_rad: float) -> None:
        s = self.state
        s.steer_rad = step_actuator(s.steer_rad, target_steer_rad, self.params, self.dt_s)
        step_kinematics(s, self.params, self.dt_s)
