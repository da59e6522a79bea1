"""The parameters of the analog link's effects (`NoiseConfig`) and its named presets.

Each effect is off when its parameter is 0; the chain they configure, in the order applied, is
described in `bridge.noise.link`. Sizes that should look the same at 320x240 and 640x480 are
fractions of the image size (``_frac``); intensities are in 8-bit levels (``_levels``) or
relative (``_rel``).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, fields
from typing import Any, ClassVar

from bridge.errors import LinkConfigError
from bridge.noise.record import PRESET_CODES, FieldMode
from common.config import Config, setting
from common.config_fields import shown

_INTERLACE_MODES = {
    "progressive": FieldMode.PROGRESSIVE,
    "combing": FieldMode.COMBING,
    "single-field": FieldMode.SINGLE_FIELD,
}


@dataclass(frozen=True)
class NoiseConfig(Config):
    """Parameters of every effect of the chain; an effect is off when its parameter is 0.

    Sizes that should look the same at 320x240 and 640x480 are fractions of the image size
    (``_frac``); intensities are in 8-bit levels (``_levels``) or relative (``_rel``).
    """

    section: ClassVar[str] = "noise"
    error: ClassVar[type[Exception]] = LinkConfigError

    name: str = setting(
        "custom",
        test=lambda n: n in PRESET_CODES and n != "analog",
        test_says="must be a preset name or 'custom'",
    )
    # bandwidth (S-Video: luma ~5 MHz, chroma ~1.3 MHz over a 52 us active PAL line)
    luma_bandwidth_mhz: float = setting(0.0, ge=0.0)
    chroma_bandwidth_mhz: float = setting(0.0, ge=0.0)
    active_line_us: float = setting(52.0, gt=0.0)
    # additive noise
    noise_sigma_levels: float = setting(0.0, ge=0.0)
    chroma_noise_sigma_levels: float = setting(0.0, ge=0.0)
    # time-base error
    jitter_rms_px: float = setting(0.0, ge=0.0)
    jitter_wander_px: float = setting(0.0, ge=0.0)
    # line dropouts and tearing
    dropout_prob: float = setting(0.0, ge=0.0, le=1.0)
    dropout_max_lines: int = setting(0, ge=0)
    tear_prob: float = setting(0.0, ge=0.0, le=1.0)
    tear_shift_frac: float = setting(0.0, ge=0.0, le=0.5)
    # interlace: "progressive", "combing" or "single-field"
    interlace: str = setting("progressive", choices=tuple(_INTERLACE_MODES))
    # brightness/contrast drift (Ornstein-Uhlenbeck, time constant in frames) and flicker
    drift_gain_rel: float = setting(0.0, ge=0.0)
    drift_offset_levels: float = setting(0.0, ge=0.0)
    drift_time_const_frames: float = setting(250.0, gt=0.0)
    flicker_rel: float = setting(0.0, ge=0.0)
    band_rel: float = setting(0.0, ge=0.0, lt=1.0)
    band_period_frac: float = setting(0.5, gt=0.0)
    band_speed_cycles_per_frame: float = setting(0.03, ge=0.0)
    # camera filming a monitor
    vignette_rel: float = setting(0.0, ge=0.0, le=1.0)
    perspective_frac: float = setting(0.0, ge=0.0, le=0.1)
    optical_blur_frac: float = setting(0.0, ge=0.0)
    moire_rel: float = setting(0.0, ge=0.0, lt=1.0)
    moire_period_frac: float = setting(0.035, gt=0.0)

    def check(self) -> None:
        if self.dropout_prob > 0 and self.dropout_max_lines < 1:
            raise self.invalid("dropout_max_lines", "must be >= 1 when dropout_prob > 0")

    # ----------------------------------------------------------------------------- derived values
    @property
    def field_mode(self) -> FieldMode:
        return _INTERLACE_MODES[self.interlace]

    @property
    def is_clean(self) -> bool:
        """True when no effect is on: `AnalogLink.apply` returns an exact copy."""
        return (
            all(
                getattr(self, f.name) == 0
                for f in fields(self)
                if f.name
                not in (
                    "name",
                    "interlace",
                    "active_line_us",
                    "drift_time_const_frames",
                    "band_period_frac",
                    "band_speed_cycles_per_frame",
                    "moire_period_frac",
                    "dropout_max_lines",
                )
            )
            and self.interlace == "progressive"
        )

    def luma_sigma_px(self, width: int) -> float:
        """Horizontal Gaussian sigma [px] whose -3 dB point is the luma bandwidth at ``width``."""
        return _bandwidth_sigma_px(self.luma_bandwidth_mhz, self.active_line_us, width)

    def chroma_sigma_px(self, width: int) -> float:
        return _bandwidth_sigma_px(self.chroma_bandwidth_mhz, self.active_line_us, width)

    # ----------------------------------------------------------------------------- constructors
    @classmethod
    def preset(cls, name: str) -> NoiseConfig:
        """The named preset (`PRESETS`); `LinkConfigError` lists the valid names otherwise."""
        try:
            return PRESETS[name]
        except KeyError:
            raise LinkConfigError(
                f"unknown noise preset {name!r}; choose one of {sorted(PRESETS)}"
            ) from None

    @classmethod
    def from_mapping(cls, mapping: Any, *, section: str | None = None) -> NoiseConfig:
        """A preset (key ``preset``, default ``svideo``) with fields overridden from a mapping.

        An override turns the name into ``custom`` unless it is given explicitly.
        """
        if not isinstance(mapping, Mapping):
            raise LinkConfigError(f"{section or 'noise'}: expected a table, got {shown(mapping)}")
        data = dict(mapping)
        base = cls.preset(str(data.pop("preset", "svideo")))
        if data and "name" not in data:
            data["name"] = "custom"
        return super().from_mapping({**base.to_mapping(), **data}, section=section)


def _bandwidth_sigma_px(bandwidth_mhz: float, line_us: float, width: int) -> float:
    """Sigma of a Gaussian low-pass with its -3 dB point at ``bandwidth_mhz`` over a line.

    The line carries ``bandwidth * line_us`` cycles; at ``width`` pixels that is
    ``f_c = cycles / width`` cycles per pixel. A Gaussian's response exp(-2 pi^2 s^2 f^2) is
    -3 dB (1/sqrt 2) at s = sqrt(ln 2 / 4) / (pi f_c).
    """
    if bandwidth_mhz <= 0:
        return 0.0
    cycles = bandwidth_mhz * line_us
    f_c = cycles / width
    return math.sqrt(math.log(2) / 4) / (math.pi * f_c)


PRESETS: dict[str, NoiseConfig] = {
    "clean": NoiseConfig(name="clean"),
    # S-Video into a framegrabber: separate luma/chroma, mild noise, small time-base error,
    # interlaced capture, slow drift. No optics.
    "svideo": NoiseConfig(
        name="svideo",
        luma_bandwidth_mhz=5.0,
        chroma_bandwidth_mhz=1.3,
        noise_sigma_levels=2.5,
        jitter_rms_px=0.15,
        jitter_wander_px=0.25,
        dropout_prob=0.01,
        dropout_max_lines=2,
        interlace="combing",
        drift_gain_rel=0.02,
        drift_offset_levels=2.0,
        flicker_rel=0.005,
    ),
    # A camera filming the Simulator-PC's monitor: perspective, defocus, vignetting, moire,
    # rolling bands from exposure/refresh beating, stronger drift.
    "camera-on-monitor": NoiseConfig(
        name="camera-on-monitor",
        luma_bandwidth_mhz=4.0,
        chroma_bandwidth_mhz=1.0,
        noise_sigma_levels=4.0,
        chroma_noise_sigma_levels=1.5,
        jitter_rms_px=0.2,
        jitter_wander_px=0.3,
        dropout_prob=0.01,
        dropout_max_lines=2,
        interlace="combing",
        drift_gain_rel=0.05,
        drift_offset_levels=4.0,
        flicker_rel=0.015,
        band_rel=0.04,
        vignette_rel=0.25,
        perspective_frac=0.012,
        optical_blur_frac=0.0025,
        moire_rel=0.03,
    ),
    # Everything at once and strong: a worn composite-like link filmed off a screen.
    "harsh": NoiseConfig(
        name="harsh",
        luma_bandwidth_mhz=3.0,
        chroma_bandwidth_mhz=0.6,
        noise_sigma_levels=9.0,
        chroma_noise_sigma_levels=4.0,
        jitter_rms_px=0.8,
        jitter_wander_px=1.5,
        dropout_prob=0.15,
        dropout_max_lines=4,
        tear_prob=0.03,
        tear_shift_frac=0.025,
        interlace="combing",
        drift_gain_rel=0.10,
        drift_offset_levels=8.0,
        drift_time_const_frames=100.0,
        flicker_rel=0.04,
        band_rel=0.06,
        vignette_rel=0.35,
        perspective_frac=0.02,
        optical_blur_frac=0.004,
        moire_rel=0.05,
    ),
}

PRESET_ORDER: tuple[str, ...] = ("clean", "svideo", "camera-on-monitor", "harsh")
"""Presets from mildest to harshest (the noise property tests check this order by PSNR)."""

DEFAULT_PRESET = "svideo"


__all__ = ["DEFAULT_PRESET", "PRESETS", "PRESET_ORDER", "NoiseConfig"]
