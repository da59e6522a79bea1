"""Calibration of the camera model: a known perspective of the picture is recovered from marks."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from simulator_pc.camera import Camera
from simulator_pc.camera_config import CameraConfig
from simulator_pc.road import builtin_track
from system_pc.errors import PerceptionConfigError
from system_pc.perception.calibration import CalibrationFrame, calibrate_homography
from system_pc.perception.camera_model import CameraModel
from system_pc.perception.marks import MarkDetector
from system_pc.perception.scan import scan_bands

ROAD = builtin_track("gentle")
PROFILE_T = np.arange(5, dtype=np.float64) * 6.0

# the true perspective of the picture: corners moved by up to 1.5 % of the image (a camera
# filming a monitor slightly askew)
SRC = np.array([[0, 0], [320, 0], [320, 240], [0, 240]], dtype=np.float32)
DST = SRC + np.array([[3.0, -2.0], [-4.0, 1.5], [2.5, 3.0], [-1.5, -2.5]], dtype=np.float32)
H_TRUE = cv2.getPerspectiveTransform(SRC, DST)  # ideal -> observed


def warped_frames(
    poses: list[tuple[float, float, float]],
) -> list[tuple[np.ndarray, np.ndarray, float]]:
    cam = Camera(CameraConfig(color="gray"))
    out = []
    for s, d, dpsi in poses:
        x, y = ROAD.to_world(s, d)
        yaw = float(ROAD.heading_at(s)) + dpsi
        img = cam.render(ROAD, float(x), float(y), yaw)
        # OpenCV pixel centres are integers: shift continuous coordinates by half a pixel
        shift = np.array([[1, 0, 0.5], [0, 1, 0.5], [0, 0, 1]])
        h = np.linalg.inv(shift) @ H_TRUE @ shift
        warped = cv2.warpPerspective(
            img, h, (320, 240), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE
        )
        params = np.concatenate([[d, ROAD.heading_error(s, yaw)], ROAD.curvature_at(s + PROFILE_T)])
        out.append((warped, params, d))
    return out


def test_a_known_perspective_is_recovered() -> None:
    poses = [
        (s, d, p)
        for s in (10.0, 30.0, 50.0, 150.0)
        for d in (-1.0, 0.0, 1.0)
        for p in (-0.04, 0.04)
    ]
    frames = warped_frames(poses)
    base = CameraModel()
    cal_frames = []
    for img, params, _ in frames:
        det = MarkDetector(base)
        obs = det.detect(scan_bands(img, det.geometry))
        assert obs.found
        cal_frames.append(CalibrationFrame(det.geometry.v_px, obs.columns_px, params))
    cal = calibrate_homography(cal_frames, base)
    assert cal.rms_px < 0.5 < cal.rms_before_px
    # the estimate maps the scanned part of the picture (rows 100 .. 185) close to the true
    # perspective (marks constrain positions across them, not along them: a little slack)
    est = cal.camera
    u, v = np.meshgrid(np.linspace(20, 300, 8), np.linspace(100, 185, 6))
    uo, vo = est.observed_of_ideal(u.ravel(), v.ravel())
    pts = cv2.perspectiveTransform(
        np.stack([u.ravel(), v.ravel()], axis=1)[None].astype(np.float64), H_TRUE
    )[0]
    assert np.max(np.hypot(uo - pts[:, 0], vo - pts[:, 1])) < 2.5
    # and the lateral offset of a new drive is measured better with the calibrated camera
    weave = [
        (60.0 + 0.48 * k, 0.9 * np.sin(k / 12.0), np.arctan(0.9 / 12.0 / 0.48 * np.cos(k / 12.0)))
        for k in range(60)
    ]
    drive = warped_frames(weave)
    mean_err = {}
    for name, cam in (("before", base), ("after", est)):
        det = MarkDetector(cam)
        errs = []
        for img, _, d in drive:
            obs = det.detect(scan_bands(img, det.geometry), travel_m=0.48)
            assert obs.fit is not None
            errs.append(abs(obs.fit.lateral_offset_m - d))
        mean_err[name] = float(np.mean(errs))
    print(mean_err)
    assert mean_err["after"] < 0.1
    assert mean_err["after"] < 0.5 * mean_err["before"]


def test_too_little_data_is_refused() -> None:
    frame = CalibrationFrame(np.array([150.5, 120.5]), np.full((3, 2), np.nan), np.zeros(7))
    with pytest.raises(PerceptionConfigError, match="at least 20"):
        calibrate_homography([frame], CameraModel())
