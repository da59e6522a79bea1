"""What the analog link injected into a frame: `NoiseRecord`, 24 bytes of the frame header.

Every frame's header records the noise (`bridge.frame`), so a consumer can correlate perception
errors with the noise that caused them; `Effect` says which effects touched the frame and
`FieldMode` how its two fields were combined.
"""

from __future__ import annotations

import enum
import math
import struct
from dataclasses import dataclass
from typing import ClassVar

from bridge.errors import FrameError


class Effect(enum.IntFlag):
    """Bits of `NoiseRecord.effects`: which effects actually touched a frame."""

    NONE = 0
    LUMA_BANDLIMIT = 1 << 0
    CHROMA_BLEED = 1 << 1
    NOISE = 1 << 2
    LINE_JITTER = 1 << 3
    DROPOUT = 1 << 4
    TEAR = 1 << 5
    INTERLACE = 1 << 6
    DRIFT = 1 << 7
    FLICKER = 1 << 8
    VIGNETTE = 1 << 9
    PERSPECTIVE = 1 << 10
    OPTICAL_BLUR = 1 << 11
    MOIRE = 1 << 12
    ROLLING_BAND = 1 << 13


class FieldMode(enum.IntEnum):
    """How the frame's two fields were combined."""

    PROGRESSIVE = 0
    COMBING = 1  # even field from this frame, odd field from the previous one
    SINGLE_FIELD = 2  # even field line-doubled


# Preset codes as written in the frame header. 254/255 are for frames whose noise we did not
# inject: an analog capture (unknown) or a hand-made configuration (custom).
PRESET_CODES: dict[str, int] = {
    "clean": 0,
    "svideo": 1,
    "camera-on-monitor": 2,
    "harsh": 3,
    "analog": 254,
    "custom": 255,
}
_PRESET_NAMES = {v: k for k, v in PRESET_CODES.items()}


@dataclass(frozen=True)
class NoiseRecord:
    """What the link injected into one frame: 24 bytes in the frame header.

    Attributes:
        preset: preset name (``clean``, ``svideo``, ``camera-on-monitor``, ``harsh``), ``custom``
            for a hand-made config, or ``analog`` for a frame captured from a real device, where
            the noise is unknown.
        effects: the `Effect` bits of effects that touched this frame.
        field_mode: `FieldMode` of the interlace step.
        noise_sigma_levels: standard deviation of the additive luma noise [8-bit levels].
        gain: luma gain of this frame (drift times flicker; 1 = none).
        offset_levels: luma offset of this frame [8-bit levels].
        jitter_rms_px: RMS of the per-line horizontal shift actually applied [px].
        dropout_lines: number of lines lost in this frame.
        tear_row: first torn row, -1 when the frame is not torn.
    """

    preset: str = "clean"
    effects: Effect = Effect.NONE
    field_mode: FieldMode = FieldMode.PROGRESSIVE
    noise_sigma_levels: float = 0.0
    gain: float = 1.0
    offset_levels: float = 0.0
    jitter_rms_px: float = 0.0
    dropout_lines: int = 0
    tear_row: int = -1

    STRUCT: ClassVar[struct.Struct] = struct.Struct("<BBHffffHh")
    SIZE: ClassVar[int] = 24

    @classmethod
    def clean(cls) -> NoiseRecord:
        return cls()

    @classmethod
    def analog(cls) -> NoiseRecord:
        """The record of a frame from a real capture device: noise unknown."""
        return cls(preset="analog")

    def pack(self) -> bytes:
        """The 24-byte little-endian form: preset u8, field u8, effects u16, sigma f32, gain f32,
        offset f32, jitter f32, dropout lines u16, tear row i16."""
        try:
            return self.STRUCT.pack(
                PRESET_CODES[self.preset],
                int(self.field_mode),
                int(self.effects),
                self.noise_sigma_levels,
                self.gain,
                self.offset_levels,
                self.jitter_rms_px,
                min(int(self.dropout_lines), 0xFFFF),
                max(-1, min(int(self.tear_row), 0x7FFF)),
            )
        except (KeyError, struct.error, OverflowError) as exc:
            raise FrameError(f"noise record cannot be packed: {exc}") from exc

    @classmethod
    def unpack(cls, data: bytes | memoryview) -> NoiseRecord:
        """Inverse of `pack`; raises `FrameError` on unknown codes or non-finite numbers."""
        if len(data) != cls.SIZE:
            raise FrameError(f"noise record: expected {cls.SIZE} bytes, got {len(data)}")
        code, fmode, eff, sigma, gain, offset, jitter, drops, tear = cls.STRUCT.unpack(data)
        if code not in _PRESET_NAMES:
            raise FrameError(f"noise record: unknown preset code {code}")
        try:
            field_mode = FieldMode(fmode)
        except ValueError:
            raise FrameError(f"noise record: unknown field mode {fmode}") from None
        if eff & ~int(_ALL_EFFECTS):
            raise FrameError(f"noise record: unknown effect bits 0x{eff:04x}")
        for name, value in (
            ("sigma", sigma),
            ("gain", gain),
            ("offset", offset),
            ("jitter", jitter),
        ):
            if not math.isfinite(value):
                raise FrameError(f"noise record: {name} is not finite")
        if sigma < 0 or jitter < 0 or gain < 0:
            raise FrameError("noise record: negative sigma, jitter or gain")
        if tear < -1:
            raise FrameError(f"noise record: tear row {tear} is invalid")
        return cls(
            preset=_PRESET_NAMES[code],
            effects=Effect(eff),
            field_mode=field_mode,
            noise_sigma_levels=sigma,
            gain=gain,
            offset_levels=offset,
            jitter_rms_px=jitter,
            dropout_lines=drops,
            tear_row=tear,
        )


_ALL_EFFECTS = Effect(0)
for _e in Effect:
    _ALL_EFFECTS |= _e


__all__ = ["PRESET_CODES", "Effect", "FieldMode", "NoiseRecord"]
