"""Vehicle kinematics by hand, the actuator, the presets and the 11 commands."""

from __future__ import annotations

import math

import pytest

from simulator_pc.errors import VehicleConfigError
from simulator_pc.vehicle import (
    N_COMMANDS,
    PRESETS,
    Vehicle,
    VehicleParams,
    step_actuator,
    vehicle_preset,
)


def _params(**kw: float) -> VehicleParams:
    base = dict(
        name="t",
        wheelbase_m=2.5,
        speed_mps=10.0,
        max_steer_rad=0.3,
        steer_rate_limit_radps=100.0,
        steer_tau_s=0.0,
    )
    base.update(kw)
    return VehicleParams(**base)  # type: ignore[arg-type]


def test_straight_line() -> None:
    v = Vehicle(_params(), dt_s=0.04)
    v.reset(1.0, 2.0, math.radians(30))
    for _ in range(100):
        v.step(0.0)
    # 4 s at 10 m/s along 30 degrees
    assert v.state.x_m == pytest.approx(1.0 + 40 * math.cos(math.radians(30)))
    assert v.state.y_m == pytest.approx(2.0 + 40 * math.sin(math.radians(30)))
    assert v.state.yaw_rad == pytest.approx(math.radians(30))


def test_steady_circle_of_radius_L_over_tan_delta() -> None:
    p = _params()
    v = Vehicle(p, dt_s=0.04)
    delta = 0.2
    v.reset(0.0, 0.0, 0.0, steer_rad=delta)
    radius = p.wheelbase_m / math.tan(delta)  # 12.33 m, turning left: centre at (0, R)
    for _ in range(500):
        v.step(delta)
        assert math.hypot(v.state.x_m, v.state.y_m - radius) == pytest.approx(radius, abs=1e-9)
    travelled = 500 * 0.04 * p.speed_mps
    assert v.state.yaw_rad == pytest.approx(travelled / radius)


def test_actuator_rate_limit_and_lag() -> None:
    p = _params(steer_rate_limit_radps=0.5, steer_tau_s=0.0)
    # 0.5 rad/s * 0.04 s = 0.02 rad per step
    assert step_actuator(0.0, 0.3, p, 0.04) == pytest.approx(0.02)
    assert step_actuator(0.0, -0.3, p, 0.04) == pytest.approx(-0.02)
    lag = _params(steer_tau_s=0.2)
    # first-order lag: 1 - exp(-dt/tau) of the way per step
    assert step_actuator(0.0, 0.1, lag, 0.04) == pytest.approx(0.1 * (1 - math.exp(-0.2)))
    # the range clamps the target
    assert step_actuator(0.29, 5.0, p, 0.04) == pytest.approx(0.3)


def test_eleven_commands_equally_spread_left_to_right() -> None:
    for p in PRESETS.values():
        angles = p.commands_rad
        assert len(angles) == N_COMMANDS == 11
        assert angles[0] == pytest.approx(p.max_steer_rad)  # sharp left
        assert angles[5] == pytest.approx(0.0)
        assert angles[10] == pytest.approx(-p.max_steer_rad)  # sharp right
        steps = angles[:-1] - angles[1:]
        assert steps == pytest.approx([steps[0]] * 10)
        assert [p.steer_to_command(a) for a in angles] == list(range(11))


def test_presets_differ_in_dynamics() -> None:
    truck, compact = vehicle_preset("truck"), vehicle_preset("compact")
    assert truck.steer_rate_limit_radps < compact.steer_rate_limit_radps
    assert truck.wheelbase_m > compact.wheelbase_m


@pytest.mark.parametrize(
    ("kw", "needle"),
    [
        ({"wheelbase_m": 0.0}, "wheelbase_m"),
        ({"speed_mps": -1.0}, "speed_mps"),
        ({"max_steer_rad": 2.0}, "max_steer_rad"),
        ({"steer_rate_limit_radps": 0.0}, "steer_rate_limit_radps"),
        ({"steer_tau_s": -0.1}, "steer_tau_s"),
    ],
)
def test_impossible_parameters_raise(kw: dict[str, float], needle: str) -> None:
    with pytest.raises(VehicleConfigError, match=needle):
        _params(**kw)


def test_bad_command_and_preset() -> None:
    with pytest.raises(VehicleConfigError):
        _params().command_to_steer_rad(11)
    with pytest.raises(VehicleConfigError, match="unknown vehicle"):
        vehicle_preset("tank")
