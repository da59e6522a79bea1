"""The scan rows: where in the picture the marks are searched, and the luma read there.

Marks are searched only on a few configurable image rows (`MarkConfig`: by ground distance ahead
of the camera, or explicit rows), of one field of an interlaced picture (the analog link's two
fields are 20-40 ms apart). `ScanGeometry` holds everything about those rows that depends only on
the camera and the configuration: where each row lies on the ground, how wide a mark is there,
the sizes of the edge operators and their index tables. `scan_bands` reads the rows' luma out of
a picture: the first stage of the mark search.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from system_pc.errors import PerceptionConfigError, PerceptionInputError
from system_pc.perception.camera_model import CameraModel
from system_pc.perception.lane_model import LaneGeometry

if TYPE_CHECKING:
    from system_pc.perception.marks import MarkConfig

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]
BoolArray = NDArray[np.bool_]


@dataclass(frozen=True)
class ScanGeometry:
    """Everything about the scan rows that depends only on the camera and the configuration."""

    rows_px: IntArray
    """Image row index of every scan row, nearest (bottom) first."""
    v_px: FloatArray
    """Continuous image coordinate of the scan rows' centres (row + 0.5)."""
    band_rows: int
    g0: FloatArray
    g1: FloatArray
    gc: FloatArray
    """Ground of each scan row: ground(u) = (g0 + u g1) / (1 + gc u) (vehicle frame) [m];
    gc = 0 (affine) for a camera without a homography."""
    metres_per_px: FloatArray
    mark_px: FloatArray
    """Expected width of a mark on each scan row [px]."""
    operator_px: IntArray
    """Half size of the box derivative per row [px]."""
    stripe_px: IntArray
    """Inner box of the stripe response per row [px] (the expected mark width)."""
    flank_px: IntArray
    gap_px: IntArray
    max_width_px: FloatArray
    """Widest plausible mark on each row [px] (slanted marks cross a row wider)."""
    width_px: int
    height_px: int
    index: dict[str, IntArray]
    """Flat indices into the rows' cumulative sums for the box operators (precomputed)."""
    fits: BoolArray
    """Where the stripe operator fits inside the row (R, W+1)."""
    dfits: BoolArray
    """Where the edge operator fits inside the row (R, W+1)."""
    row_basis: FloatArray | None
    """Curvature basis at each row's distance (R, K) when rows are lines of constant distance."""

    @property
    def n_rows(self) -> int:
        return len(self.rows_px)

    @classmethod
    def build(cls, camera: CameraModel, config: MarkConfig, lane: LaneGeometry) -> ScanGeometry:
        h, w = camera.height_px, camera.width_px
        band = config.band_rows
        half = band // 2
        if config.rows_px is not None:
            rows = np.array(sorted(config.rows_px, reverse=True), dtype=np.int64)
            if rows.max() + half >= h or rows.min() - half < 0:
                raise PerceptionConfigError(
                    f"marks field 'rows_px': rows must lie inside the {h}-line image"
                )
        else:
            v_near = float(camera.row_of_distance(config.near_m))
            v_far = float(camera.row_of_distance(config.far_m))
            if not (math.isfinite(v_near) and math.isfinite(v_far)):
                raise PerceptionConfigError(
                    "marks: the scan distances are not in view of the camera"
                )
            lo = max(v_far, camera.horizon_v_px + 2.0)
            hi = min(v_near, h - 1 - half - 0.5)
            if hi - lo < config.n_rows:
                raise PerceptionConfigError(
                    f"marks: rows for {config.near_m}..{config.far_m} m "
                    f"span only {hi - lo:.1f} px; "
                    "change near_m/far_m or the camera"
                )
            rows = np.floor(np.linspace(hi, lo, config.n_rows) - 0.5).astype(np.int64)
            if config.field != "both":
                parity = 0 if config.field == "even" else 1
                rows = rows - ((rows - parity) % 2)
            rows = np.unique(np.clip(rows, half, h - 1 - half))[::-1]
        v = rows.astype(np.float64) + 0.5
        if np.any(v <= camera.horizon_v_px + 0.5):
            raise PerceptionConfigError("marks: a scan row lies above the horizon")
        g0, g1, gc = camera.row_ground(v)
        # ground size of a pixel step at the row's centre: |d ground / du|
        uc = w / 2.0
        den = 1.0 + gc * uc
        dpx = (g1 * den[:, None] - (g0 + uc * g1) * gc[:, None]) / (den * den)[:, None]
        mpp = np.hypot(dpx[:, 0], dpx[:, 1])
        mark_px = lane.mark_width_m / mpp
        op = np.clip(np.rint(0.5 * mark_px), 1, max(1, w // 40)).astype(np.int64)
        stripe = np.clip(np.rint(mark_px), 1, max(1, w // 16)).astype(np.int64)
        flank = np.clip(np.rint(0.5 * mark_px) + 1, 2, max(2, w // 32)).astype(np.int64)
        gap = (stripe >= 3).astype(np.int64)
        wmax = np.minimum(np.maximum(4.0 * mark_px, mark_px + 6.0), w / 4.0)
        R = len(rows)
        x = np.arange(w + 1)[None, :]
        base = (np.arange(R) * (w + 1))[:, None]

        def at(a: IntArray) -> IntArray:
            return np.asarray(base + np.clip(a, 0, w), dtype=np.int64)

        sw, fl, gp, k = stripe[:, None], flank[:, None], gap[:, None], op[:, None]
        index = {
            "in_a": at(x),
            "in_b": at(x + sw),
            "l_a": at(x - gp - fl),
            "l_b": at(x - gp),
            "r_a": at(x + sw + gp),
            "r_b": at(x + sw + gp + fl),
            "d_m": at(x - k),
            "d_p": at(x + k),
        }
        fits = (x - gp - fl >= 0) & (x + sw + gp + fl <= w)
        dfits = (x >= k) & (x <= w - k)
        row_basis = None
        if np.all(np.abs(g1[:, 0]) < 1e-12) and np.all(np.abs(gc) < 1e-15):
            row_basis = config.profile.basis(g0[:, 0])
        return cls(
            rows,
            v,
            band,
            g0,
            g1,
            gc,
            mpp,
            mark_px,
            op,
            stripe,
            flank,
            gap,
            wmax,
            w,
            h,
            index,
            fits,
            dfits,
            row_basis,
        )


def scan_bands(image: NDArray[Any], geometry: ScanGeometry) -> NDArray[np.float32]:
    """Mean luma of each scan row's band of lines, shape (R, W). Accepts gray or BGR uint8."""
    if not isinstance(image, np.ndarray):
        raise PerceptionInputError(f"perception needs a numpy image, got {type(image).__name__}")
    if image.dtype != np.uint8:
        raise PerceptionInputError(f"perception needs a uint8 image, got {image.dtype}")
    if image.ndim == 3 and image.shape[2] == 1:
        image = image[:, :, 0]
    if image.shape[:2] != (geometry.height_px, geometry.width_px) or image.ndim not in (2, 3):
        raise PerceptionInputError(
            f"image of shape {image.shape} does not match the camera model "
            f"({geometry.height_px}x{geometry.width_px}); configure the camera for this size"
        )
    half = geometry.band_rows // 2
    if half:
        idx = (geometry.rows_px[:, None] + np.arange(-half, half + 1)[None, :]).ravel()
    else:
        idx = geometry.rows_px
    lines = image[idx]
    if lines.ndim == 3:
        if lines.shape[2] != 3:
            raise PerceptionInputError(f"colour images need 3 channels (BGR), got {lines.shape[2]}")
        lines = lines.astype(np.float32) @ np.array([0.114, 0.587, 0.299], dtype=np.float32)
    else:
        lines = lines.astype(np.float32)
    if half:
        return lines.reshape(geometry.n_rows, geometry.band_rows, -1).mean(axis=1)
    return lines


__all__ = ["ScanGeometry", "scan_bands"]
