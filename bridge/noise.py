"""Analog-link noise model: what a camera filming a monitor or an S-Video framegrabber does to a frame.

The paper's video went from the Simulator-PC to the System-PC over an analog path (a camera filming
the monitor, or S-Video into a framegrabber) and the authors credit that path with "realistic
measurement noise" (paper section 6). `AnalogLink` stands in for that path: a chain of seeded,
parameterised effects applied to every rendered frame before it is JPEG-encoded. Every frame's
header records what was injected (`NoiseRecord`), so a consumer can correlate perception errors
with the noise that caused them.

The chain, in the order applied (each effect is off when its parameter is 0):

1. geometry: the camera-on-monitor perspective (slight and fixed: the camera is not square to
   the screen), the capture's per-line time-base error (line jitter plus a slow wander along the
   frame) and occasional tearing (loss of horizontal sync: every line below a row shifted
   sideways). With a perspective all three are one ``cv2.remap`` of the picture; without one
   (S-Video) each line is moved by its shift in the compiled pass, as the linear interpolation
   with a replicated border that resampling computes, for luma and chroma alike (they share
   the sync), after the band limits (they commute).
2. optics (camera path): a Gaussian defocus blur of the picture.
3. luma bandwidth: ``luma_bandwidth_mhz`` over an ``active_line_us`` line (5 MHz over 52 us =
   260 cycles, about 520 samples a line) as a horizontal Gaussian whose -3 dB point sits at that
   bandwidth scaled to the image width (at 320 px only the attenuation at the capture's Nyquist,
   about 0.88, remains).
4. photometry and noise on luma: brightness/contrast drift (an Ornstein-Uhlenbeck walk of gain
   and offset, stateful across frames), per-frame flicker (AGC hunting), a rolling bright band
   (camera exposure beating with the monitor refresh), vignetting and a static moire fringe, then
   additive Gaussian noise; rounded and saturated to 8 bits in the same pass.
5. chroma bandwidth (colour bleed: colour only, ~4x blurrier than luma, luma edges stay sharp)
   and band-limited chroma noise.
6. interlace: ``combing`` builds each frame from the current even field and the *previous*
   frame's odd field (so motion combs, a still scene does not); ``single-field`` captures one field
   and line-doubles it (half the vertical resolution).
7. line dropouts: a lost line comes out black, with no colour.

Cost (the ``svideo`` chain plus JPEG encoding must fit in about 1 ms at 320x240; the in-process
learning loop wants the gray chain near 120 us): a fresh Gaussian draw for every pixel costs
about as much as that whole budget (``cv2.randn`` measured 150-660 us a 320x240 frame), so the
additive noise is read from a per-size bank of 2 x H x W seeded Gaussian samples at a random
offset each frame. Trade-off: every frame's field is white and Gaussian with the configured
sigma and reproducible for a seed, but two frames' fields are windows of the same sequence at
different raster offsets, so pixel (x, y) of two frames carries different samples (an offset
difference of 0 has probability 1 / (H W)) while the set of values repeats; a temporal average
over many frames still converges, and nothing downstream compares noise fields across frames.
Steps 1 (without perspective) and 3-6 run as one compiled pass over the frame
(`bridge.noise_kernels.analog_pass`): the chain of nine OpenCV calls it replaced spent most of
its time moving whole frames between scratch buffers and in per-call overhead (``svideo``
320x240: gray 274-363 us -> ~90 us, BGR ~510 -> ~280 us a frame, Python's random draws
included; 640x480 BGR 2.2 -> 1.1 ms). Python draws every random quantity of a frame (in a fixed order, from the link's
generator) and keeps the scratch buffers per size (fresh arrays per step cost page faults);
low-pass kernels and the wander's sin/cos basis are cached per size; effect bits are plain
ints (IntFlag arithmetic cost ~5 us a step). bench/video_link.py prints the figures (wall
clock and the thread's CPU time).
"""

from __future__ import annotations

import enum
import math
import struct
from collections.abc import Mapping
from dataclasses import dataclass, fields, replace
from typing import Any, ClassVar

import cv2
import numpy as np

from bridge.errors import FrameError, LinkConfigError
from bridge.noise_kernels import analog_pass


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


_INTERLACE_MODES = {
    "progressive": FieldMode.PROGRESSIVE,
    "combing": FieldMode.COMBING,
    "single-field": FieldMode.SINGLE_FIELD,
}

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

# The effect bits as plain ints, for the per-frame bookkeeping of `AnalogLink.apply`.
_LUMA_BANDLIMIT = int(Effect.LUMA_BANDLIMIT)
_CHROMA_BLEED = int(Effect.CHROMA_BLEED)
_NOISE = int(Effect.NOISE)
_LINE_JITTER = int(Effect.LINE_JITTER)
_DROPOUT = int(Effect.DROPOUT)
_TEAR = int(Effect.TEAR)
_INTERLACE = int(Effect.INTERLACE)
_DRIFT = int(Effect.DRIFT)
_FLICKER = int(Effect.FLICKER)
_VIGNETTE = int(Effect.VIGNETTE)
_PERSPECTIVE = int(Effect.PERSPECTIVE)
_OPTICAL_BLUR = int(Effect.OPTICAL_BLUR)
_MOIRE = int(Effect.MOIRE)
_ROLLING_BAND = int(Effect.ROLLING_BAND)


@dataclass(frozen=True)
class NoiseConfig:
    """Parameters of every effect of the chain; an effect is off when its parameter is 0.

    Sizes that should look the same at 320x240 and 640x480 are fractions of the image size
    (``_frac``); intensities are in 8-bit levels (``_levels``) or relative (``_rel``).
    """

    name: str = "custom"
    # bandwidth (S-Video: luma ~5 MHz, chroma ~1.3 MHz over a 52 us active PAL line)
    luma_bandwidth_mhz: float = 0.0
    chroma_bandwidth_mhz: float = 0.0
    active_line_us: float = 52.0
    # additive noise
    noise_sigma_levels: float = 0.0
    chroma_noise_sigma_levels: float = 0.0
    # time-base error
    jitter_rms_px: float = 0.0
    jitter_wander_px: float = 0.0
    # line dropouts and tearing
    dropout_prob: float = 0.0
    dropout_max_lines: int = 0
    tear_prob: float = 0.0
    tear_shift_frac: float = 0.0
    # interlace: "progressive", "combing" or "single-field"
    interlace: str = "progressive"
    # brightness/contrast drift (Ornstein-Uhlenbeck, time constant in frames) and flicker
    drift_gain_rel: float = 0.0
    drift_offset_levels: float = 0.0
    drift_time_const_frames: float = 250.0
    flicker_rel: float = 0.0
    band_rel: float = 0.0
    band_period_frac: float = 0.5
    band_speed_cycles_per_frame: float = 0.03
    # camera filming a monitor
    vignette_rel: float = 0.0
    perspective_frac: float = 0.0
    optical_blur_frac: float = 0.0
    moire_rel: float = 0.0
    moire_period_frac: float = 0.035

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if f.name in ("name", "interlace"):
                if not isinstance(value, str):
                    raise LinkConfigError(f"noise.{f.name}: expected a string, got {value!r}")
                continue
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                raise LinkConfigError(f"noise.{f.name}: expected a number, got {value!r}")
            if not math.isfinite(value) or value < 0:
                raise LinkConfigError(f"noise.{f.name}: must be finite and >= 0, got {value!r}")
        if self.interlace not in _INTERLACE_MODES:
            raise LinkConfigError(
                f"noise.interlace: expected one of {sorted(_INTERLACE_MODES)}, got {self.interlace!r}"
            )
        for name in ("dropout_prob", "tear_prob"):
            if getattr(self, name) > 1:
                raise LinkConfigError(f"noise.{name}: a probability must be <= 1")
        if not isinstance(self.dropout_max_lines, int):
            raise LinkConfigError("noise.dropout_max_lines: expected an integer")
        if self.dropout_prob > 0 and self.dropout_max_lines < 1:
            raise LinkConfigError("noise.dropout_max_lines: must be >= 1 when dropout_prob > 0")
        for name in (
            "active_line_us",
            "drift_time_const_frames",
            "band_period_frac",
            "moire_period_frac",
        ):
            if getattr(self, name) <= 0:
                raise LinkConfigError(f"noise.{name}: must be > 0")
        if self.perspective_frac > 0.1 or self.tear_shift_frac > 0.5:
            raise LinkConfigError("noise: perspective_frac must be <= 0.1, tear_shift_frac <= 0.5")
        if self.vignette_rel > 1 or self.band_rel >= 1 or self.moire_rel >= 1:
            raise LinkConfigError("noise: vignette_rel <= 1, band_rel and moire_rel < 1")
        if self.name not in PRESET_CODES or self.name == "analog":
            raise LinkConfigError(
                f"noise.name: expected a preset name or 'custom', got {self.name!r}"
            )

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
    def from_mapping(cls, mapping: Mapping[str, Any]) -> NoiseConfig:
        """A preset (key ``preset``, default ``svideo``) with fields overridden from a mapping.

        An override turns the name into ``custom`` unless it is given explicitly.
        """
        if not isinstance(mapping, Mapping):
            raise LinkConfigError(f"noise: expected a table, got {type(mapping).__name__}")
        data = dict(mapping)
        base = cls.preset(str(data.pop("preset", "svideo")))
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(data) - known)
        if unknown:
            raise LinkConfigError(f"noise: unknown field(s) {unknown}")
        if data and "name" not in data:
            data["name"] = "custom"
        try:
            return replace(base, **data)
        except TypeError as exc:  # pragma: no cover - guarded by the unknown-field check
            raise LinkConfigError(f"noise: {exc}") from exc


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


def _gaussian_ksize(sigma: float) -> int:
    return max(3, 2 * math.ceil(3.0 * sigma) + 1)


def _lowpass(sigma: float) -> tuple[int, float] | None:
    """``(ksize, sigma)`` for cv2.GaussianBlur realising a Gaussian low-pass of ``sigma`` [px].

    From sigma 0.8 up the sampled Gaussian kernel is accurate. Narrower ones sample badly (a
    sampled sigma of 0.3 is the identity although its response at Nyquist is 0.8), so a 3-tap
    kernel [a, 1-2a, a] is matched to the continuous response at the -3 dB frequency, or at
    Nyquist when that lies beyond it, and returned as the sigma whose sampled 3-tap kernel is
    exactly that one. None when no uint8 pixel could change (a < 1/512).
    """
    if sigma <= 0:
        return None
    if sigma >= 0.8:
        return _gaussian_ksize(sigma), sigma
    f_c = math.sqrt(math.log(2) / 4) / (math.pi * sigma)  # -3 dB point [cycles/px]
    omega = min(2 * math.pi * f_c, math.pi)
    target = math.exp(-0.5 * (sigma * omega) ** 2)
    a = (1 - target) / (2 * (1 - math.cos(omega)))
    if a < 1.0 / 512.0:
        return None
    ratio = a / (1 - 2 * a)  # side/centre weight of the sampled kernel = exp(-1 / (2 s^2))
    return 3, math.sqrt(-1.0 / (2.0 * math.log(ratio)))


def _taps(lowpass: tuple[int, float] | None) -> np.ndarray:
    """The sampled kernel of a `_lowpass` result as float32 taps (``[1]``: no filtering)."""
    if lowpass is None:
        return np.ones(1, np.float32)
    ksize, sigma = lowpass
    return np.ascontiguousarray(cv2.getGaussianKernel(ksize, sigma).ravel(), dtype=np.float32)


def _wander_basis(h: int) -> np.ndarray:
    """Columns sin(2 pi t), cos(2 pi t), sin(4 pi t), cos(4 pi t) at t = row / h: with
    sin(x + p) = sin x cos p + cos x sin p, the wander of any phase is this times 4 numbers."""
    t = np.arange(h, dtype=np.float64) / h
    basis = np.stack(
        [
            np.sin(2 * np.pi * t),
            np.cos(2 * np.pi * t),
            np.sin(4 * np.pi * t),
            np.cos(4 * np.pi * t),
        ],
        axis=1,
    )
    return np.ascontiguousarray(basis, dtype=np.float32)


class _Buffers:
    """Scratch arrays of one frame size, reused frame after frame (two sets alternate, so the
    previous frame's picture stays intact for the next frame's odd field)."""

    def __init__(self, h: int, w: int, c: int) -> None:
        self.picture = np.empty(h * w * c, np.uint8)  # this frame's YCrCb / gray picture, flat
        self.warp = np.empty((h, w, c) if c > 1 else (h, w), np.uint8)  # camera-path geometry
        self.defocus = np.empty_like(self.warp)
        self.map_x = np.empty((h, w), np.float32)
        self.line_gain = np.empty(h, np.float32)
        self.scratch = np.empty((9, w), np.float32)


@dataclass
class _SizeCache:
    """Everything that depends only on the frame size (built once per size)."""

    height: int
    width: int
    base_x: np.ndarray  # (H, W) float32 source x of each pixel (perspective applied)
    base_y: np.ndarray  # (H, W) float32 source y
    channels: int
    static_gain: np.ndarray  # vignette x moire, flat H * W float32; empty when flat
    luma_bank: np.ndarray  # flat float32 N(0,1) samples (2 H W); empty without noise
    chroma_bank: np.ndarray  # flat interleaved (Cr, Cb) int16 chroma noise [levels]; or empty
    rows: np.ndarray  # (H,) float32 row index
    wander_basis: np.ndarray  # (H, 4) float32 sin/cos(2 pi t), sin/cos(4 pi t), t = row / H
    luma_taps: np.ndarray  # float32 low-pass kernel of the luma bandwidth at this width ([1]: none)
    chroma_taps: np.ndarray
    zero_shift: np.ndarray  # (H,) float32 zeros: lines already moved by the geometry remap
    buffer_sets: tuple[_Buffers, _Buffers]
    which: int = 0

    @property
    def buffers(self) -> _Buffers:
        return self.buffer_sets[self.which]

    def flip(self) -> None:
        self.which ^= 1


class AnalogLink:
    """The noise chain of `NoiseConfig`, stateful across frames (drift, bands, interlace).

    ``rng`` is the only source of randomness: the same config, seed and frame sequence give the
    same output, bit for bit.
    """

    def __init__(self, config: NoiseConfig | None = None, rng: np.random.Generator | None = None):
        self.config = config if config is not None else NoiseConfig.preset(DEFAULT_PRESET)
        if rng is None:
            raise LinkConfigError(
                "AnalogLink needs an explicit np.random.Generator (reproducibility)"
            )
        self.rng = rng
        cfg = self.config
        self._gain_x = float(rng.normal(0.0, 1.0)) * cfg.drift_gain_rel
        self._offset_x = float(rng.normal(0.0, 1.0)) * cfg.drift_offset_levels
        self._band_phase = float(rng.uniform(0.0, 1.0))
        # The camera's pose relative to the monitor is fixed for the life of the link.
        self._corner_jitter = rng.uniform(-1.0, 1.0, size=(4, 2))
        self._moire_angle = float(rng.uniform(0.15, 0.45))
        self._prev: np.ndarray | None = None  # previous frame's picture (in a scratch buffer)
        self._cache: _SizeCache | None = None
        self.frames = 0
        self._clean = self.config.is_clean

    @classmethod
    def from_seed(cls, config: NoiseConfig | str | None = None, seed: int = 0) -> AnalogLink:
        cfg = NoiseConfig.preset(config) if isinstance(config, str) else config
        return cls(cfg, np.random.default_rng(seed))

    def reset(self) -> None:
        """Forget the previous field (a new episode starts with a still picture)."""
        self._prev = None

    # ----------------------------------------------------------------------------- size cache
    def _size_cache(self, h: int, w: int, channels: int) -> _SizeCache:
        c = self._cache
        if c is not None and c.height == h and c.width == w and c.channels == channels:
            return c
        cfg = self.config
        xs = np.arange(w, dtype=np.float32)
        ys = np.arange(h, dtype=np.float32)
        plain_x, plain_y = np.meshgrid(xs, ys)
        base_x, base_y = plain_x, plain_y
        if cfg.perspective_frac > 0:
            src = np.array([[0, 0], [w - 1, 0], [w - 1, h - 1], [0, h - 1]], dtype=np.float32)
            dst = src + (self._corner_jitter * cfg.perspective_frac * np.array([w, h])).astype(
                np.float32
            )
            # Map each output pixel to where it comes from on the monitor.
            hom = cv2.getPerspectiveTransform(dst.astype(np.float32), src)
            pts = np.stack([plain_x, plain_y, np.ones_like(plain_x)], axis=-1) @ hom.T.astype(
                np.float32
            )
            base_x = np.ascontiguousarray(pts[..., 0] / pts[..., 2], dtype=np.float32)
            base_y = np.ascontiguousarray(pts[..., 1] / pts[..., 2], dtype=np.float32)
        static = np.empty(0, np.float32)
        if cfg.vignette_rel > 0 or cfg.moire_rel > 0:
            static = np.ones((h, w), dtype=np.float32)
            if cfg.vignette_rel > 0:
                r2 = ((plain_x - (w - 1) / 2) / ((w - 1) / 2)) ** 2 + (
                    (plain_y - (h - 1) / 2) / ((h - 1) / 2)
                ) ** 2
                static *= (1.0 - cfg.vignette_rel * r2 / 2.0).astype(np.float32)
            if cfg.moire_rel > 0:
                period = cfg.moire_period_frac * w
                a = self._moire_angle
                phase = (plain_x * math.cos(a) + plain_y * math.sin(a)) / period
                phase2 = (plain_x * math.cos(a + 1.3) + plain_y * math.sin(a + 1.3)) / (
                    1.7 * period
                )
                static *= (
                    1.0
                    + cfg.moire_rel * 0.5 * (np.cos(2 * np.pi * phase) + np.cos(2 * np.pi * phase2))
                ).astype(np.float32)
            static = np.ascontiguousarray(static.reshape(-1))
        n = h * w
        luma_bank = np.empty(0, np.float32)
        if cfg.noise_sigma_levels > 0:
            luma_bank = self.rng.standard_normal(2 * n, dtype=np.float32)
        chroma_bank = np.empty(0, np.int16)
        if cfg.chroma_noise_sigma_levels > 0:
            white = self.rng.standard_normal((2 * h, w, 2), dtype=np.float32)
            sc = max(cfg.chroma_sigma_px(w), 1.0)
            raw = np.asarray(
                cv2.GaussianBlur(white, (_gaussian_ksize(sc), 1), sc), dtype=np.float32
            )
            raw *= cfg.chroma_noise_sigma_levels / max(float(raw.std()), 1e-6)
            chroma_bank = np.ascontiguousarray(np.rint(raw).astype(np.int16).reshape(-1))
        self._cache = _SizeCache(
            height=h,
            width=w,
            base_x=base_x,
            base_y=base_y,
            channels=channels,
            static_gain=static,
            luma_bank=luma_bank,
            chroma_bank=chroma_bank,
            rows=ys,
            wander_basis=_wander_basis(h),
            luma_taps=_taps(_lowpass(cfg.luma_sigma_px(w))),
            chroma_taps=_taps(_lowpass(cfg.chroma_sigma_px(w))),
            zero_shift=np.zeros(h, np.float32),
            buffer_sets=(_Buffers(h, w, channels), _Buffers(h, w, channels)),
        )
        self._prev = None
        return self._cache

    # ----------------------------------------------------------------------------- the chain
    def apply(self, image: np.ndarray) -> tuple[np.ndarray, NoiseRecord]:
        """Return a noisy copy of ``image`` (uint8, HxW gray or HxWx3 BGR) and its record."""
        if not isinstance(image, np.ndarray) or image.dtype != np.uint8:
            raise FrameError("noise: expected a uint8 numpy image")
        if not (image.ndim == 2 or (image.ndim == 3 and image.shape[2] == 3)):
            raise FrameError(f"noise: expected HxW or HxWx3, got shape {image.shape}")
        h, w = image.shape[:2]
        if h < 2 or w < 2:
            raise FrameError(f"noise: image {w}x{h} is too small")
        cfg = self.config
        self.frames += 1
        if self._clean:
            return image.copy(), NoiseRecord(preset=cfg.name)
        rng = self.rng
        colour = image.ndim == 3
        cache = self._size_cache(h, w, 3 if colour else 1)

        # --- per-frame random draws (fixed order, one call where possible: reproducible and cheap).
        # Effect bits are collected as a plain int: IntFlag arithmetic costs microseconds a step.
        eff = 0
        shift: np.ndarray | None = None
        if cfg.jitter_rms_px > 0 or cfg.jitter_wander_px > 0:
            z = rng.standard_normal(h + 2, dtype=np.float32)
            u = rng.random(2)
            shift = z[:h] * np.float32(cfg.jitter_rms_px)
            if cfg.jitter_wander_px > 0:
                # Slow time-base wander along the frame: two low-order sinusoids of random
                # amplitude and phase (a skewing, bending picture), RMS = jitter_wander_px:
                # a z[h] sin(2 pi (t + u0)) + b z[h+1] sin(2 pi (2t + u1)), expanded over the
                # cached sin/cos basis of the rows (one matrix product instead of two np.sin).
                amp0 = cfg.jitter_wander_px * float(z[h])
                amp1 = cfg.jitter_wander_px * float(z[h + 1])
                p0, p1 = 2 * math.pi * float(u[0]), 2 * math.pi * float(u[1])
                coef = np.array(
                    [
                        amp0 * math.cos(p0),
                        amp0 * math.sin(p0),
                        amp1 * math.cos(p1),
                        amp1 * math.sin(p1),
                    ],
                    dtype=np.float32,
                )
                shift += cache.wander_basis @ coef
            eff |= _LINE_JITTER
        tear_row = -1
        if cfg.tear_prob > 0 and rng.random() < cfg.tear_prob:
            tear_row = int(rng.integers(h // 8, h))
            amount = (
                cfg.tear_shift_frac
                * w
                * rng.uniform(0.5, 1.0)
                * (1.0 if rng.random() < 0.5 else -1.0)
            )
            if shift is None:
                shift = np.zeros(h, dtype=np.float32)
            shift[tear_row:] += np.float32(amount)
            eff |= _TEAR
        jitter_rms = math.sqrt(float(np.dot(shift, shift)) / h) if shift is not None else 0.0
        buf = cache.buffers
        gain, offset = 1.0, 0.0
        if cfg.drift_gain_rel > 0 or cfg.drift_offset_levels > 0:
            a = math.exp(-1.0 / cfg.drift_time_const_frames)
            sq = math.sqrt(1.0 - a * a)
            zg, zo = rng.standard_normal(2)
            self._gain_x = a * self._gain_x + sq * cfg.drift_gain_rel * float(zg)
            self._offset_x = a * self._offset_x + sq * cfg.drift_offset_levels * float(zo)
            gain *= 1.0 + self._gain_x
            offset += self._offset_x
            eff |= _DRIFT
        if cfg.flicker_rel > 0:
            gain *= 1.0 + cfg.flicker_rel * float(rng.standard_normal())
            eff |= _FLICKER
        gain = max(gain, 0.05)
        line_gain = buf.line_gain
        if cfg.band_rel > 0:
            self._band_phase = (
                self._band_phase
                + cfg.band_speed_cycles_per_frame
                + 0.005 * float(rng.standard_normal())
            ) % 1.0
            period = cfg.band_period_frac * h
            np.multiply(cache.rows, np.float32(1.0 / period), out=line_gain)
            line_gain += np.float32(self._band_phase)
            line_gain *= np.float32(2 * np.pi)
            np.sin(line_gain, out=line_gain)
            line_gain *= np.float32(gain * cfg.band_rel)
            line_gain += np.float32(gain)
            eff |= _ROLLING_BAND
        else:
            line_gain.fill(gain)
        noise_off = 0
        if cache.luma_bank.size:
            noise_off = int(rng.integers(0, h * w))
            eff |= _NOISE
        chroma_off = 0
        if cache.chroma_bank.size and colour:
            chroma_off = int(rng.integers(0, h * w))
        dropout_rows: np.ndarray | None = None
        if cfg.dropout_prob > 0 and rng.random() < cfg.dropout_prob:
            k = int(rng.integers(1, cfg.dropout_max_lines + 1))
            dropout_rows = rng.integers(0, h, size=k)
            eff |= _DROPOUT

        # --- camera path: the fixed perspective (with the lines' time-base error and any tear
        # folded into its map) and the defocus, by OpenCV on the BGR / gray picture
        # the compiled pass takes writable C-contiguous arrays (a view or a read-only frame: a copy)
        src = image if image.flags.c_contiguous and image.flags.writeable else np.array(image, order="C")
        line_shift = shift if shift is not None else cache.zero_shift
        if cfg.perspective_frac > 0:
            map_x = cache.base_x
            if shift is not None:
                map_x = np.add(cache.base_x, shift[:, None], out=buf.map_x)
            src = cv2.remap(
                image, map_x, cache.base_y, cv2.INTER_LINEAR, dst=buf.warp,
                borderMode=cv2.BORDER_REPLICATE,
            )  # fmt: skip
            line_shift = cache.zero_shift
            eff |= _PERSPECTIVE
        if cfg.optical_blur_frac > 0:
            src = cv2.GaussianBlur(src, (0, 0), cfg.optical_blur_frac * w, dst=buf.defocus)
            eff |= _OPTICAL_BLUR
        if cache.luma_taps.size > 1:
            eff |= _LUMA_BANDLIMIT
        if colour and cache.chroma_taps.size > 1:
            eff |= _CHROMA_BLEED
        if cache.static_gain.size:
            if cfg.vignette_rel > 0:
                eff |= _VIGNETTE
            if cfg.moire_rel > 0:
                eff |= _MOIRE

        # --- everything per line, in one compiled pass (`bridge.noise_kernels`): YCrCb, band
        # limits, time-base error, photometry, noise, this frame's picture, interlace, BGR out
        mode = cfg.field_mode
        prev = self._prev if self._prev is not None and self._prev.shape == buf.picture.shape else None
        out = np.empty(image.shape, np.uint8)
        analog_pass(
            src.reshape(-1), h, w, cache.channels, colour, cache.luma_taps, cache.chroma_taps,
            line_shift, line_gain, cache.static_gain, cache.luma_bank, noise_off,
            cfg.noise_sigma_levels, offset, cache.chroma_bank, chroma_off, buf.picture,
            prev if prev is not None else buf.picture, prev is not None, int(mode),
            out.reshape(-1), buf.scratch,
        )  # fmt: skip
        if mode is not FieldMode.PROGRESSIVE:
            eff |= _INTERLACE
        self._prev = buf.picture
        cache.flip()

        # --- lost lines: black, no colour
        n_drop = 0
        if dropout_rows is not None:
            rows_lost = sorted({int(r) for r in dropout_rows})
            n_drop = len(rows_lost)
            out[rows_lost] = 16

        record = NoiseRecord(
            preset=cfg.name,
            effects=Effect(eff),
            field_mode=mode,
            noise_sigma_levels=cfg.noise_sigma_levels,
            gain=float(gain),
            offset_levels=float(offset),
            jitter_rms_px=jitter_rms,
            dropout_lines=n_drop,
            tear_row=tear_row,
        )
        return out, record


def psnr_db(reference: np.ndarray, image: np.ndarray) -> float:
    """Peak signal-to-noise ratio [dB] of ``image`` against ``reference`` (inf when equal)."""
    if reference.shape != image.shape:
        raise ValueError(f"shapes differ: {reference.shape} vs {image.shape}")
    mse = float(np.mean((reference.astype(np.float64) - image.astype(np.float64)) ** 2))
    if mse == 0.0:
        return math.inf
    return 10.0 * math.log10(255.0**2 / mse)


__all__ = [
    "DEFAULT_PRESET",
    "PRESETS",
    "PRESET_CODES",
    "PRESET_ORDER",
    "AnalogLink",
    "Effect",
    "FieldMode",
    "NoiseConfig",
    "NoiseRecord",
    "psnr_db",
]
