"""The System-PC's camera model: its own geometry agrees with the simulator's camera, config
errors."""

from __future__ import annotations

import math

import numpy as np
import pytest

from simulator_pc.camera import Camera
from simulator_pc.camera_config import CameraConfig
from system_pc.errors import PerceptionConfigError
from system_pc.perception.camera_model import CameraModel, calibrate_straight_road, fit_image_line


def test_ground_of_pixel_matches_the_simulator_camera() -> None:
    sim = Camera(CameraConfig())
    cam = CameraModel()  # configured independently with the same numbers
    u = np.array([10.5, 160.0, 300.25, 5.0])
    v = np.array([230.5, 150.5, 110.5, 200.0])
    fwd, left = sim.ground_point_of_pixel(u, v)
    x, y = cam.ground_of_pixel(u, v)
    np.testing.assert_allclose(x, fwd + 1.5, atol=1e-9)  # vehicle frame: camera 1.5 m ahead
    np.testing.assert_allclose(y, left, atol=1e-9)


def test_pixel_and_ground_are_inverse() -> None:
    cam = CameraModel(yaw_deg=2.0, lateral_m=0.3, pitch_deg=10.0)
    x = np.array([4.0, 8.0, 15.0, 30.0])
    y = np.array([-2.0, 0.5, 3.0, -6.0])
    u, v = cam.pixel_of_ground(x, y)
    x2, y2 = cam.ground_of_pixel(u, v)
    np.testing.assert_allclose(x2, x, atol=1e-9)
    np.testing.assert_allclose(y2, y, atol=1e-9)


def test_above_the_horizon_is_nan() -> None:
    cam = CameraModel()
    x, y = cam.ground_of_pixel(160.0, cam.horizon_v_px - 1.0)
    assert math.isnan(float(x)) and math.isnan(float(y))


def test_row_line_is_the_ground_under_a_row() -> None:
    cam = CameraModel(yaw_deg=3.0)
    v = np.array([120.5, 180.5])
    g0, g1 = cam.row_line(v)
    for u in (0.0, 77.0, 319.0):
        x, y = cam.ground_of_pixel(np.full(2, u), v)
        np.testing.assert_allclose(g0[:, 0] + u * g1[:, 0], x, atol=1e-9)
        np.testing.assert_allclose(g0[:, 1] + u * g1[:, 1], y, atol=1e-9)


def test_homography_round_trip_and_row_line_approximation() -> None:
    cam = CameraModel(homography=(1.01, 0.004, -2.0, 0.003, 0.995, 1.5, 2e-5, -1e-5, 1.0))
    x = np.array([6.0, 12.0, 20.0])
    y = np.array([1.0, -2.0, 3.0])
    u, v = cam.pixel_of_ground(x, y)
    x2, y2 = cam.ground_of_pixel(u, v)
    np.testing.assert_allclose(x2, x, atol=1e-9)
    np.testing.assert_allclose(y2, y, atol=1e-9)
    g0, g1 = cam.row_line(np.array([150.5]))
    xr, yr = cam.ground_of_pixel(np.array([200.0]), np.array([150.5]))
    assert abs(g0[0, 0] + 200 * g1[0, 0] - xr[0]) < 0.01
    assert abs(g0[0, 1] + 200 * g1[0, 1] - yr[0]) < 0.01


def test_scaled_keeps_the_geometry() -> None:
    cam = CameraModel()
    big = cam.scaled(640, 480)
    x, y = cam.ground_of_pixel(100.0, 150.5)
    x2, y2 = big.ground_of_pixel(200.0, 301.0)
    assert abs(float(x) - float(x2)) < 1e-9 and abs(float(y) - float(y2)) < 1e-9


@pytest.mark.parametrize(
    ("changes", "field"),
    [
        ({"pitch_deg": -40.0}, "pitch_deg"),
        ({"height_m": 0.0}, "height_m"),
        ({"width_px": 10}, "width_px"),
        ({"hfov_deg": float("nan")}, "hfov_deg"),
        ({"width_px": 320.5}, "width_px"),
        ({"homography": (1.0, 2.0)}, "homography"),
    ],
)
def test_bad_values_name_the_field(changes: dict[str, object], field: str) -> None:
    with pytest.raises(PerceptionConfigError, match=field):
        CameraModel(**changes)  # type: ignore[arg-type]


def test_from_mapping_and_toml(tmp_path) -> None:  # type: ignore[no-untyped-def]
    cam = CameraModel.from_mapping({"height_m": 1.4, "pitch_deg": 9})
    assert cam.height_m == 1.4 and cam.pitch_deg == 9.0
    with pytest.raises(PerceptionConfigError, match="unknown field"):
        CameraModel.from_mapping({"hieght_m": 1.4})
    p = tmp_path / "cam.toml"
    p.write_text("[camera]\nheight_m = 1.2\nhomography = [1,0,0, 0,1,0, 0,0,1]\n")
    assert CameraModel.from_toml(p).height_m == 1.2
    p.write_text("[camera\n")
    with pytest.raises(PerceptionConfigError, match="malformed TOML"):
        CameraModel.from_toml(p)
    with pytest.raises(PerceptionConfigError, match="cannot read"):
        CameraModel.from_toml(tmp_path / "missing.toml")


def test_straight_road_calibration_recovers_pitch_and_height() -> None:
    """Frames of a straight road seen by a camera pitched 9 deg at 1.45 m; the model starts at
    8 deg / 1.3 m."""
    truth = CameraModel(pitch_deg=9.0, height_m=1.45)
    spacing = 2.925
    frames = []
    for d, psi in ((0.0, 0.0), (0.6, 0.02), (-0.8, -0.03)):
        lines = []
        for o in (spacing, 0.0, -spacing):
            xs = np.array([6.0, 10.0, 16.0, 24.0])
            # a straight mark at offset o seen from offset d, heading psi (vehicle frame)
            ys = (o - d - xs * math.sin(psi)) / math.cos(psi)
            u, v = truth.pixel_of_ground(xs, ys)
            lines.append(fit_image_line(v, u))
        frames.append(lines)
    cal = calibrate_straight_road(frames, spacing, CameraModel())
    assert abs(cal.camera.pitch_deg - 9.0) < 0.05
    assert abs(cal.camera.height_m - 1.45) < 0.03
    with pytest.raises(PerceptionConfigError):
        calibrate_straight_road([[(1.0, 0.1)]], spacing, CameraModel())
