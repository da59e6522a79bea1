"""The camera: perspective geometry, symmetry, and rendered edges against the ground truth."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from common.jit import NO_JIT
from simulator_pc.camera import Camera
from simulator_pc.camera_config import CameraConfig
from simulator_pc.camera_kernels import (
    FrontVertices,
    FrontView,
    RoadTable,
    front_polygons_reference,
)
from simulator_pc.errors import CameraConfigError
from simulator_pc.road import Road, builtin_track

STRAIGHT = Road.from_curvature(np.zeros(2001), closed=False, name="straight")  # 500 m along +x


def test_horizon_and_ground_distance_by_hand() -> None:
    cfg = CameraConfig()
    f = 160 / math.tan(math.radians(35))
    assert cfg.focal_px == pytest.approx(f)
    assert cfg.horizon_v_px == pytest.approx(120 - f * math.tan(math.radians(8)))
    cam = Camera(cfg)
    # the centre pixel's ray hits the ground at h / tan(pitch) ahead
    fwd, left = cam.ground_point_of_pixel(np.array([160.0]), np.array([120.0]))
    assert fwd[0] == pytest.approx(1.3 / math.tan(math.radians(8)))
    assert left[0] == pytest.approx(0.0)
    above, _ = cam.ground_point_of_pixel(np.array([160.0]), np.array([cfg.horizon_v_px - 1]))
    assert np.isnan(above[0])


def test_projection_inverts_ground_point_of_pixel() -> None:
    cam = Camera()
    u = np.array([10.5, 160.0, 300.2])
    v = np.array([200.0, 150.0, 230.7])
    fwd, left = cam.ground_point_of_pixel(u, v)
    # ground point relative to the camera foot point -> world with the camera at the origin
    xc, yc, zc = cam.world_to_camera(fwd, left, (0.0, 0.0, 0.0))
    u2, v2 = cam.project(xc, yc, zc)
    np.testing.assert_allclose(u2, u, atol=1e-9)
    np.testing.assert_allclose(v2, v, atol=1e-9)


def test_centred_on_a_straight_road_the_marks_are_symmetric() -> None:
    cam = Camera(CameraConfig(color="gray"))
    truth = cam.ground_truth(STRAIGHT, 50.0 - 1.5, 0.0, 0.0)
    left, right = truth.edges[0], truth.edges[2]
    rows = np.isfinite(left[:, 0]) & np.isfinite(right[:, 0])
    assert rows.sum() > 50
    # mirror image: right mark's right edge = W - left mark's left edge
    np.testing.assert_allclose(right[rows, 1], 320 - left[rows, 0], atol=1e-6)
    img = cam.render(STRAIGHT, 50.0 - 1.5, 0.0, 0.0).astype(int)
    # the centre dashes are symmetric too, so the picture mirrors: exactly but for the rounding
    # of supersampled vertices, which shows only on sub-pixel-thin marks near the horizon
    diff = np.abs(img - img[:, ::-1])
    assert diff.mean() < 0.1
    assert diff[int(cam.config.horizon_v_px) + 10 :].max() <= 40


def test_offset_vehicle_sees_the_road_shifted_the_right_way() -> None:
    cam = Camera()
    centred = cam.ground_truth(STRAIGHT, 50.0, 0.0, 0.0).centre_columns()
    left_of_centre = cam.ground_truth(STRAIGHT, 50.0, 1.0, 0.0).centre_columns()
    row = 110  # both edge lines are visible on this row
    # vehicle moved left: the marks move right in the image
    assert np.all(left_of_centre[[0, 2], row] > centred[[0, 2], row])


def _edges_in_row(
    profile: np.ndarray, lo: float, hi: float, dark: float, bright: float
) -> tuple[float, float]:
    """Sub-pixel rising and falling crossings of the mid level inside [lo, hi]."""
    mid = (dark + bright) / 2
    a, b = max(int(lo) - 3, 0), min(int(hi) + 4, len(profile) - 1)
    seg = profile[a : b + 1].astype(float)
    centres = np.arange(a, b + 1) + 0.5
    rise = fall = math.nan
    for i in range(len(seg) - 1):
        if math.isnan(rise) and seg[i] < mid <= seg[i + 1]:
            rise = centres[i] + (mid - seg[i]) / (seg[i + 1] - seg[i])
        if not math.isnan(rise) and seg[i] >= mid > seg[i + 1]:
            fall = centres[i] + (seg[i] - mid) / (seg[i] - seg[i + 1])
            break
    return rise, fall


@pytest.mark.parametrize(
    ("track", "s", "d", "dyaw"),
    [
        ("gentle", 40.0, 0.0, 0.0),
        ("twisty", 150.0, 0.8, 0.05),
        ("mixed", 300.0, -1.0, -0.04),
        ("twisty", 60.0, -0.5, 0.45),
    ],
)
def test_rendered_mark_edges_within_one_pixel_of_ground_truth(
    track: str, s: float, d: float, dyaw: float
) -> None:
    road = builtin_track(track)
    cfg = CameraConfig(color="gray")
    cam = Camera(cfg)
    x, y = road.to_world(s, d)
    yaw = float(road.heading_at(s)) + dyaw
    img = cam.render(road, float(x), float(y), yaw)
    truth = cam.ground_truth(road, float(x), float(y), yaw)
    dark = cam._colors["asphalt"][0]
    bright = cam._colors["mark"][0]
    errors = []
    for m in range(3):
        for v in range(cfg.height_px):
            lo, hi = truth.edges[m, v]
            # marks at least 2.5 px wide and well inside the image, away from the horizon
            if (
                not (np.isfinite(lo) and np.isfinite(hi))
                or hi - lo < 2.5
                or lo < 4
                or hi > cfg.width_px - 4
            ):
                continue
            if v < cfg.horizon_v_px + 15:
                continue
            # area sampling and row-centre sampling differ where an edge runs nearly along the
            # row: compare only edges steeper than 1.5 px per row
            if v + 1 < cfg.height_px and not np.all(
                np.abs(truth.edges[m, v + 1] - truth.edges[m, v]) <= 1.5
            ):
                continue
            rise, fall = _edges_in_row(img[v], lo, hi, dark, bright)
            if math.isnan(rise) or math.isnan(fall):
                # a dash end cuts this row obliquely; the row above/below decides
                continue
            errors += [abs(rise - lo), abs(fall - hi)]
    assert len(errors) > 40
    assert max(errors) <= 1.0, f"max edge error {max(errors):.2f} px"
    assert float(np.median(errors)) < 0.3


def test_dashes_move_as_the_vehicle_travels() -> None:
    cam = Camera(CameraConfig(color="gray"))
    a = cam.ground_truth(STRAIGHT, 50.0, 0.0, 0.0).visible()[1]
    b = cam.ground_truth(STRAIGHT, 51.5, 0.0, 0.0).visible()[1]
    c = cam.ground_truth(STRAIGHT, 50.0 + STRAIGHT.mark_spec.period_m, 0.0, 0.0).visible()[1]
    assert not np.array_equal(a, b)
    np.testing.assert_array_equal(a, c)  # one dash period later the picture repeats


@pytest.mark.parametrize(
    ("w", "h", "color"), [(320, 240, "bgr"), (768, 576, "gray"), (640, 480, "bgr")]
)
def test_sizes_and_colour_modes(w: int, h: int, color: str) -> None:
    cam = Camera(CameraConfig(width_px=w, height_px=h, color=color))
    img = cam.render(STRAIGHT, 20.0, 0.0, 0.0)
    assert img.dtype == np.uint8
    assert img.shape == ((h, w, 3) if color == "bgr" else (h, w))
    # sky above the horizon is brighter than the grass below
    gray = img if img.ndim == 2 else cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
    assert gray[2].mean() > gray[-2, :5].mean()


def test_camera_far_off_the_road_renders_without_error() -> None:
    cam = Camera()
    road = builtin_track("twisty")
    for yaw in np.linspace(-math.pi, math.pi, 13):
        img = cam.render(road, 0.0, 0.0, float(yaw))
        assert img.shape == (240, 320, 3)


@pytest.mark.parametrize(
    "kw",
    [
        {"width_px": 1000},
        {"hfov_deg": 1.0},
        {"color": "rgba"},
        {"pitch_deg": -10.0, "hfov_deg": 20.0, "height_px": 24},
    ],
)
def test_impossible_cameras_raise(kw: dict[str, object]) -> None:
    with pytest.raises(CameraConfigError):
        CameraConfig(**kw)  # type: ignore[arg-type]


POSES = [
    ("gentle", 40.0, 0.0, 0.0),
    ("twisty", 150.0, 0.8, 0.05),
    ("mixed", 300.0, -1.0, -0.04),
    ("twisty", 60.0, -0.5, 0.45),
]


@pytest.mark.parametrize("color", ["gray", "bgr"])
def test_unclipped_and_clipped_renders_agree(color: str, monkeypatch: pytest.MonkeyPatch) -> None:
    """Driving poses render without clipping; the general clipping path draws the same scene."""
    cams = Camera(CameraConfig(color=color)), Camera(CameraConfig(color=color))
    seen = []
    original = Camera._scene_in_front

    def spy(self: Camera, *args: object) -> object:
        polys = original(self, *args)  # type: ignore[arg-type]
        seen.append(polys is not None)
        return polys

    monkeypatch.setattr(Camera, "_scene_in_front", spy)
    monkeypatch.setattr(cams[1], "_nearest_station", lambda *args: None)
    for track, s, d, dyaw in POSES:
        road = builtin_track(track)
        x, y = road.to_world(s, d)
        yaw = float(road.heading_at(s)) + dyaw
        fast, clipped = (cam.render(road, float(x), float(y), yaw).astype(int) for cam in cams)
        diff = np.abs(fast - clipped)
        # the two paths sample the start of the road differently, so single supersamples
        # along an edge may flip: a handful of pixels, never a shifted or missing region
        assert np.count_nonzero(diff) < 0.005 * diff.size
        assert diff.mean() < 0.2
    assert seen == [True, False] * len(POSES)  # the first camera never fell back to clipping


def test_every_render_returns_a_new_frame() -> None:
    cam = Camera()
    road = builtin_track("twisty")
    x, y = road.to_world(100.0, 0.0)
    first = cam.render(road, float(x), float(y), float(road.heading_at(100.0)))
    kept = first.copy()
    x2, y2 = road.to_world(130.0, 1.0)
    second = cam.render(road, float(x2), float(y2), float(road.heading_at(130.0)))
    assert not np.shares_memory(first, second)
    np.testing.assert_array_equal(first, kept)  # a later render does not overwrite an earlier frame
    assert not np.array_equal(first, second)


@pytest.mark.skipif(NO_JIT, reason="RLSTEER_NO_JIT: front_polygons is its reference")
def test_compiled_in_front_geometry_is_its_numpy_reference(monkeypatch: pytest.MonkeyPatch) -> None:
    """Every polygon vertex of the usual rendering path (stations -> road points -> projection
    -> erosion, dash ends included -> fixed point) and both depths are what
    `front_polygons_reference` gives, exactly, on five poses (closed and open roads)."""
    import simulator_pc.camera as camera_module

    compiled = camera_module.front_polygons
    checked = []

    def spy(
        stations: np.ndarray, road: RoadTable, vertices: FrontVertices, view: FrontView,
        xyz: np.ndarray, uv: np.ndarray, out: np.ndarray,
    ) -> tuple[float, float]:  # fmt: skip
        z_min, z_first = compiled(stations, road, vertices, view, xyz, uv, out)
        ref_out = np.empty_like(out)
        ref_min, ref_first = front_polygons_reference(
            stations, road, vertices, view, np.empty_like(xyz), np.empty_like(uv), ref_out
        )
        assert (z_min, z_first) == (ref_min, ref_first)
        assert np.array_equal(out, ref_out)
        checked.append(len(out))
        return z_min, z_first

    monkeypatch.setattr(camera_module, "front_polygons", spy)
    cam = Camera()
    for track, s, d, dyaw in POSES[:3] + [("gentle", 0.5, 0.3, 0.0), ("twisty", 399.0, 1.2, -0.1)]:
        road = builtin_track(track)
        x, y = road.to_world(s, d)
        cam.render(road, float(x), float(y), float(road.heading_at(s)) + dyaw)
    assert len(checked) == 5 and min(checked) > 50
