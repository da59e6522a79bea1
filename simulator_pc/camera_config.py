"""What the camera is: its intrinsics, its mounting on the vehicle and the colours of its scene.

The renderer that uses them is `simulator_pc.camera`; perception reads the same `CameraConfig` to
invert the projection.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import ClassVar

from common.config import Config, setting
from simulator_pc.errors import CameraConfigError


@dataclass(frozen=True)
class Palette:
    """Colours (BGR) of the scene; grey renders use their luma."""

    sky: tuple[int, int, int] = (225, 200, 160)
    grass: tuple[int, int, int] = (55, 115, 65)
    asphalt: tuple[int, int, int] = (85, 85, 85)
    mark: tuple[int, int, int] = (235, 235, 235)


@dataclass(frozen=True)
class CameraConfig(Config):
    """Camera intrinsics and mounting. Default 320x240; up to PAL 768x576."""

    section: ClassVar[str] = "camera"
    error: ClassVar[type[Exception]] = CameraConfigError

    width_px: int = setting(320, ge=32, le=768)
    height_px: int = setting(240, ge=24, le=576)
    hfov_deg: float = setting(70.0, ge=10.0, le=150.0)
    height_m: float = setting(1.3, ge=0.2, le=6.0)
    pitch_deg: float = setting(8.0, ge=-10.0, le=60.0)
    """Downward pitch of the optical axis [deg]."""
    forward_m: float = 1.5
    """Mounting position ahead of the rear axle [m]."""
    lateral_m: float = 0.0
    """Mounting position to the left of the vehicle centre line [m]."""
    color: str = setting("bgr", choices=("bgr", "gray"))
    """"bgr" (H x W x 3) or "gray" (H x W)."""
    view_distance_m: float = setting(60.0, ge=10.0, le=500.0)
    palette: Palette = setting(factory=Palette)

    def check(self) -> None:
        if self.horizon_v_px >= self.height_px:
            raise self.invalid(
                "pitch_deg", "the camera sees no ground: pitch it down or widen the view"
            )

    @property
    def focal_px(self) -> float:
        return (self.width_px / 2.0) / math.tan(math.radians(self.hfov_deg) / 2.0)

    @property
    def cx_px(self) -> float:
        return self.width_px / 2.0

    @property
    def cy_px(self) -> float:
        return self.height_px / 2.0

    @property
    def horizon_v_px(self) -> float:
        """Image row (continuous) of the horizon of a flat ground plane."""
        return self.cy_px - self.focal_px * math.tan(math.radians(self.pitch_deg))

    @property
    def channels(self) -> int:
        return 3 if self.color == "bgr" else 1

    @property
    def shape(self) -> tuple[int, ...]:
        if self.color == "bgr":
            return (self.height_px, self.width_px, 3)
        return (self.height_px, self.width_px)


__all__ = ["CameraConfig", "Palette"]
