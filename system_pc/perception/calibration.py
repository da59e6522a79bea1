"""Calibration of the System-PC's camera model from a few frames with known poses.

A camera filming the Simulator-PC's monitor (or any real camera) does not see the picture the
configured pinhole model predicts: the camera is not square to the screen, so the picture is
in slight perspective — a homography of the ideal image. Perception measures marks in the
observed image and converts them to the ground with `CameraModel`; an uncorrected homography of
a few pixels biases the lateral offset by decimetres (the far rows are metres per pixel).

`calibrate_homography` estimates that homography H (observed = H(ideal)) from frames whose road
pose is known: the marks seen in each frame must lie on the marks of the road model at that
pose. In simulation the poses of a short calibration drive come from the telemetry; on a real
vehicle from frames taken at measured positions (e.g. centred on a straight road at a few
offsets and headings — one pose alone leaves the direction along the marks unobserved). The
fit is a robust Gauss-Newton over the 8 free entries of H, in normalised image coordinates,
with residuals in pixels (each point's ground distance from its mark over the ground size of a
pixel there) and Tukey weights, so the odd mislabelled mark does not pull.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np
from numpy.typing import NDArray

from system_pc.errors import PerceptionConfigError
from system_pc.perception.camera_model import CameraModel
from system_pc.perception.lane_model import (
    DEFAULT_PROFILE,
    CurvatureProfile,
    LaneGeometry,
    mark_distance,
)

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class CalibrationFrame:
    """One frame for calibration: where the marks were seen, and the true road pose."""

    rows_v_px: FloatArray
    """Continuous image row of each scan row (row index + 0.5), shape (R,)."""
    columns_px: FloatArray
    """Observed centre column of each mark (left, centre, right) on each scan row, (M, R),
    NaN = none."""
    params: FloatArray
    """The road pose in the lane model: (d, psi, curvature at each knot)."""


@dataclass(frozen=True)
class HomographyCalibration:
    camera: CameraModel
    rms_px: float
    """RMS residual of the inliers after calibration [px]."""
    rms_before_px: float
    n_points: int
    n_inliers: int


def calibrate_homography(
    frames: Sequence[CalibrationFrame],
    base: CameraModel,
    lane: LaneGeometry | None = None,
    profile: CurvatureProfile = DEFAULT_PROFILE,
    iterations: int = 12,
    tukey_px: float = 4.0,
) -> HomographyCalibration:
    """Estimate the homography observed = H(ideal) of ``base`` (its own homography is ignored)."""
    lane = lane or LaneGeometry()
    ideal_cam = replace(base, homography=None)
    us, vs, offs, params = [], [], [], []
    offsets = lane.offsets_m
    for fr in frames:
        cols = np.asarray(fr.columns_px, dtype=np.float64)
        rows = np.asarray(fr.rows_v_px, dtype=np.float64)
        m_idx, r_idx = np.nonzero(np.isfinite(cols))
        us.append(cols[m_idx, r_idx])
        vs.append(rows[r_idx])
        offs.append(offsets[m_idx])
        params.append(
            np.broadcast_to(np.asarray(fr.params, dtype=np.float64), (len(m_idx), profile.n_params))
        )
    if not us or sum(len(u) for u in us) < 20:
        raise PerceptionConfigError("calibration needs at least 20 mark points over a few frames")
    u = np.concatenate(us)
    v = np.concatenate(vs)
    o = np.concatenate(offs)
    P = np.concatenate(params)
    W, H = base.width_px, base.height_px
    N = np.array([[2.0 / W, 0.0, -1.0], [0.0, 2.0 / W, -H / W], [0.0, 0.0, 1.0]])
    Ninv = np.linalg.inv(N)

    def g_of(theta: FloatArray) -> FloatArray:
        delta = np.append(theta, 0.0).reshape(3, 3)
        return Ninv @ (np.eye(3) + delta) @ N  # ideal = G(observed)

    def residual(theta: FloatArray) -> FloatArray:
        G = g_of(theta)
        w = G[2, 0] * u + G[2, 1] * v + G[2, 2]
        ui = (G[0, 0] * u + G[0, 1] * v + G[0, 2]) / w
        vi = (G[1, 0] * u + G[1, 1] * v + G[1, 2]) / w
        x, y = ideal_cam.ground_of_pixel(ui, vi)
        mpp = ideal_cam.metres_per_px(vi)
        f = mark_distance(P, x, y, o, profile)
        return np.where(np.isfinite(f) & np.isfinite(mpp), f / np.where(mpp > 0, mpp, 1.0), 1e3)

    theta = np.zeros(8)
    r0 = residual(theta)
    h = 1e-6
    for _ in range(iterations):
        r = residual(theta)
        J = np.empty((len(r), 8))
        for i in range(8):
            t2 = theta.copy()
            t2[i] += h
            J[:, i] = (residual(t2) - r) / h
        wt = np.square(np.maximum(1.0 - np.square(r / tukey_px), 0.0))
        A = (J * wt[:, None]).T @ J + np.eye(8) * 1e-9
        b = (J * wt[:, None]).T @ r
        step = np.linalg.solve(A, -b)
        theta = theta + step
        if np.max(np.abs(step)) < 1e-9:
            break
    r = residual(theta)
    inl = np.abs(r) < tukey_px
    if np.count_nonzero(inl) < 20:
        raise PerceptionConfigError(
            "calibration did not converge: too few marks fit any homography"
        )
    G = g_of(theta)
    Hm = np.linalg.inv(G)
    cam = replace(base, homography=tuple(float(x) for x in (Hm / Hm[2, 2]).ravel()))
    inl0 = np.abs(r0) < tukey_px
    return HomographyCalibration(
        cam,
        float(np.sqrt(np.mean(r[inl] ** 2))),
        float(np.sqrt(np.mean(r0[inl0] ** 2))) if np.any(inl0) else float("nan"),
        int(len(r)),
        int(np.count_nonzero(inl)),
    )
