"""The analog link: what a camera filming a monitor or an S-Video framegrabber does to a frame.

The paper's video went from the Simulator-PC to the System-PC over an analog path (a camera filming
the monitor, or S-Video into a framegrabber) and the authors credit that path with "realistic
measurement noise" (paper section 6). `AnalogLink` stands in for that path: a chain of seeded,
parameterised effects (`bridge.noise.config.NoiseConfig`, `bridge.noise.effects`) applied to
every rendered frame before it is JPEG-encoded. Every frame's header records what was injected
(`bridge.noise.record.NoiseRecord`).

The chain, in the order applied (each effect is off when its parameter is 0):

1. geometry: the camera-on-monitor perspective (slight and fixed: the camera is not square to
   the screen), the capture's per-line time-base error (line jitter plus a slow wander along the
   frame) and occasional tearing (loss of horizontal sync: every line below a row shifted
   sideways). With a perspective all three are one ``cv2.remap`` of the picture; without one
   (S-Video) each line is moved by its shift in the line pass, as the linear interpolation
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

Steps 1 (without perspective) and 3-6 are one pass over the frame
(`bridge.noise.line_pass.analog_pass`); Python draws every random quantity of a frame first, in
a fixed order, from the link's generator. What depends only on the frame size (maps, static
gain, noise banks, filter taps, scratch buffers) is built once per size: fresh arrays every
frame cost page faults. The cost per frame is printed by ``bench/video_link.py``; the budget
and the figures behind these choices are in ``docs/decisions.md``.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from bridge.errors import FrameError, LinkConfigError
from bridge.noise.config import DEFAULT_PRESET, NoiseConfig
from bridge.noise.effects import (
    band_limit_taps,
    chroma_noise_bank,
    defocus,
    drift,
    drop_lines,
    flicker,
    line_shifts,
    lost_lines,
    luma_noise_bank,
    perspective,
    perspective_map,
    pixel_grid,
    rms,
    rolling_band,
    static_gain,
    tear,
    wander_basis,
)
from bridge.noise.line_pass import Frame, Lines, Pixels, Raster, analog_pass, scratch_for
from bridge.noise.record import Effect, FieldMode, NoiseRecord

# Effect bits as plain ints: IntFlag arithmetic costs microseconds a step.
_TEAR = int(Effect.TEAR)
_DROPOUT = int(Effect.DROPOUT)


@functools.cache
def _effect(bits: int) -> Effect:
    """``Effect(bits)``, remembered: a link sees a handful of combinations."""
    return Effect(bits)


class _Buffers:
    """Scratch arrays of one frame size, reused frame after frame (two sets alternate, so the
    previous frame's picture stays intact for the next frame's odd field)."""

    def __init__(self, h: int, w: int, c: int) -> None:
        self.picture = np.empty(h * w * c, np.uint8)  # this frame's YCrCb / gray picture, flat
        self.warp = np.empty((h, w, c) if c > 1 else (h, w), np.uint8)  # camera-path geometry
        self.defocus = np.empty_like(self.warp)
        self.map_x = np.empty((h, w), np.float32)
        self.line_gain = np.empty(h, np.float32)
        self.scratch = scratch_for(w)


@dataclass
class _SizeCache:
    """Everything that depends only on the frame size (built once per size)."""

    height: int
    width: int
    channels: int
    base_x: np.ndarray  # (H, W) float32 source x of each pixel (perspective applied)
    base_y: np.ndarray  # (H, W) float32 source y
    static_gain: np.ndarray  # vignette x moire, flat H * W float32; empty when flat
    luma_bank: np.ndarray  # flat float32 N(0,1) samples (2 H W); empty without noise
    chroma_bank: np.ndarray  # flat interleaved (Cr, Cb) int16 chroma noise [levels]; or empty
    rows: np.ndarray  # (H,) float32 row index
    wander_basis: np.ndarray  # (H, 4) float32 sin/cos(2 pi t), sin/cos(4 pi t), t = row / H
    luma_taps: np.ndarray  # float32 low-pass kernel of the luma bandwidth at this width ([1]: none)
    chroma_taps: np.ndarray
    zero_shift: np.ndarray  # (H,) float32 zeros: lines already moved by the geometry remap
    effects: int  # the Effect bits every frame of this size gets (all but tear and dropout)
    raster: Raster  # size, layout and field mode, as the line pass takes them
    sigma_levels: float  # the luma noise's sigma, as the line pass takes it
    buffer_sets: tuple[_Buffers, _Buffers]
    which: int = 0

    @property
    def buffers(self) -> _Buffers:
        return self.buffer_sets[self.which]

    def flip(self) -> None:
        self.which ^= 1


class _Draws(NamedTuple):
    """One frame's random quantities (`AnalogLink._draw`)."""

    shift: np.ndarray | None  # time-base error per line [px], None without any
    tear_row: int  # -1: not torn
    jitter_rms_px: float
    gain: float  # drift x flicker (the rolling band is in the line gains)
    offset_levels: float
    noise_from: int  # where this frame reads the luma noise bank
    chroma_from: int
    lost_rows: list[int]
    effects: int


def _fixed_effects(
    cfg: NoiseConfig, luma_taps: np.ndarray, chroma_taps: np.ndarray, colour: bool
) -> int:
    """The Effect bits that depend on the config and the frame size only."""
    on = (
        (Effect.LINE_JITTER, cfg.jitter_rms_px > 0 or cfg.jitter_wander_px > 0),
        (Effect.DRIFT, cfg.drift_gain_rel > 0 or cfg.drift_offset_levels > 0),
        (Effect.FLICKER, cfg.flicker_rel > 0),
        (Effect.ROLLING_BAND, cfg.band_rel > 0),
        (Effect.NOISE, cfg.noise_sigma_levels > 0),
        (Effect.PERSPECTIVE, cfg.perspective_frac > 0),
        (Effect.OPTICAL_BLUR, cfg.optical_blur_frac > 0),
        (Effect.LUMA_BANDLIMIT, luma_taps.size > 1),
        (Effect.CHROMA_BLEED, colour and chroma_taps.size > 1),
        (Effect.VIGNETTE, cfg.vignette_rel > 0),
        (Effect.MOIRE, cfg.moire_rel > 0),
        (Effect.INTERLACE, cfg.field_mode is not FieldMode.PROGRESSIVE),
    )
    return sum(int(bit) for bit, is_on in on if is_on)


def _checked_size(image: np.ndarray) -> tuple[int, int]:
    """(height, width) of a uint8 HxW or HxWx3 image; `FrameError` for anything else."""
    if not isinstance(image, np.ndarray) or image.dtype != np.uint8:
        raise FrameError("noise: expected a uint8 numpy image")
    if not (image.ndim == 2 or (image.ndim == 3 and image.shape[2] == 3)):
        raise FrameError(f"noise: expected HxW or HxWx3, got shape {image.shape}")
    h, w = image.shape[:2]
    if h < 2 or w < 2:
        raise FrameError(f"noise: image {w}x{h} is too small")
    return h, w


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

    def apply(self, image: np.ndarray) -> tuple[np.ndarray, NoiseRecord]:
        """Return a noisy copy of ``image`` (uint8, HxW gray or HxWx3 BGR) and its record."""
        h, w = _checked_size(image)
        self.frames += 1
        if self._clean:
            return image.copy(), NoiseRecord(preset=self.config.name)
        cache = self._size_cache(h, w, 3 if image.ndim == 3 else 1)
        draws = self._draw(cache)
        src, line_shift = self._camera_path(image, draws.shift, cache)
        out = self._line_pass(src, line_shift, draws, cache)
        lost = drop_lines(out, draws.lost_rows) if draws.lost_rows else 0
        return out, self._record(draws, lost)

    # ----------------------------------------------------------------------------- the stages
    def _draw(self, cache: _SizeCache) -> _Draws:
        """This frame's random quantities, from the link's generator in a fixed order."""
        cfg, rng, h, w = self.config, self.rng, cache.height, cache.width
        shift = line_shifts(rng, cfg, cache.wander_basis)
        tear_row = -1
        if cfg.tear_prob > 0:
            shift, tear_row = tear(rng, cfg, shift, h, w)
        gain, offset = 1.0, 0.0
        if cfg.drift_gain_rel > 0 or cfg.drift_offset_levels > 0:
            self._gain_x, self._offset_x = drift(rng, cfg, self._gain_x, self._offset_x)
            gain *= 1.0 + self._gain_x
            offset += self._offset_x
        if cfg.flicker_rel > 0:
            gain *= flicker(rng, cfg)
        gain = max(gain, 0.05)
        line_gain = cache.buffers.line_gain
        if cfg.band_rel > 0:
            self._band_phase = rolling_band(rng, cfg, self._band_phase, gain, cache.rows, line_gain)
        else:
            line_gain.fill(gain)
        noise_from = int(rng.integers(0, h * w)) if cache.luma_bank.size else 0
        colour = cache.channels == 3
        chroma_from = int(rng.integers(0, h * w)) if cache.chroma_bank.size and colour else 0
        lost = lost_lines(rng, cfg, h) if cfg.dropout_prob > 0 else []
        effects = cache.effects | (_TEAR if tear_row >= 0 else 0) | (_DROPOUT if lost else 0)
        return _Draws(shift, tear_row, rms(shift), gain, offset, noise_from, chroma_from, lost,
                      effects)  # fmt: skip

    def _camera_path(
        self, image: np.ndarray, shift: np.ndarray | None, cache: _SizeCache
    ) -> tuple[np.ndarray, np.ndarray]:
        """The camera's view of the monitor by OpenCV: the perspective (the lines' time-base
        error and any tear folded into its map) and the defocus. Returns the picture for the
        line pass and the line shifts left for it to apply."""
        cfg, buf = self.config, cache.buffers
        line_shift = shift if shift is not None else cache.zero_shift
        if cfg.perspective_frac > 0:
            map_x = cache.base_x
            if shift is not None:
                map_x = np.add(cache.base_x, shift[:, None], out=buf.map_x)
            src = perspective(image, map_x, cache.base_y, buf.warp)
            line_shift = cache.zero_shift
        elif image.flags.c_contiguous and image.flags.writeable:
            src = image
        else:  # the line pass takes writable C-contiguous arrays: a view or a read-only frame
            src = np.array(image, order="C")
        if cfg.optical_blur_frac > 0:
            src = defocus(src, cfg.optical_blur_frac * cache.width, buf.defocus)
        return src, line_shift

    def _line_pass(
        self, src: np.ndarray, line_shift: np.ndarray, draws: _Draws, cache: _SizeCache
    ) -> np.ndarray:
        """Everything per line in one pass (`analog_pass`): YCrCb, band limits, the lines'
        shifts, photometry, noise, this frame's picture, interlace, BGR out."""
        buf = cache.buffers
        prev = (
            self._prev if self._prev is not None and self._prev.shape == buf.picture.shape else None
        )
        out = np.empty(src.shape, np.uint8)
        frame = Frame(src.reshape(-1), buf.picture, prev if prev is not None else buf.picture,
                      prev is not None, out.reshape(-1))  # fmt: skip
        lines = Lines(cache.luma_taps, cache.chroma_taps, line_shift, buf.line_gain)
        pixels = Pixels(cache.static_gain, cache.luma_bank, draws.noise_from, cache.sigma_levels,
                        draws.offset_levels, cache.chroma_bank, draws.chroma_from)  # fmt: skip
        analog_pass(cache.raster, frame, lines, pixels, buf.scratch)
        self._prev = buf.picture
        cache.flip()
        return out

    def _record(self, draws: _Draws, lost_lines: int) -> NoiseRecord:
        """What this frame got, for its header."""
        cfg = self.config
        return NoiseRecord(
            preset=cfg.name,
            effects=_effect(draws.effects),
            field_mode=cfg.field_mode,
            noise_sigma_levels=cfg.noise_sigma_levels,
            gain=float(draws.gain),
            offset_levels=float(draws.offset_levels),
            jitter_rms_px=draws.jitter_rms_px,
            dropout_lines=lost_lines,
            tear_row=draws.tear_row,
        )

    # ----------------------------------------------------------------------------- size cache
    def _size_cache(self, h: int, w: int, channels: int) -> _SizeCache:
        c = self._cache
        if c is not None and c.height == h and c.width == w and c.channels == channels:
            return c
        cfg = self.config
        plain_x, plain_y = pixel_grid(h, w)
        base_x, base_y = plain_x, plain_y
        if cfg.perspective_frac > 0:
            base_x, base_y = perspective_map(cfg, self._corner_jitter, plain_x, plain_y)
        luma_taps = band_limit_taps(cfg.luma_sigma_px(w))
        chroma_taps = band_limit_taps(cfg.chroma_sigma_px(w))
        self._cache = _SizeCache(
            height=h,
            width=w,
            channels=channels,
            base_x=base_x,
            base_y=base_y,
            static_gain=static_gain(cfg, self._moire_angle, plain_x, plain_y),
            luma_bank=luma_noise_bank(self.rng, cfg, h, w),
            chroma_bank=chroma_noise_bank(self.rng, cfg, h, w),
            rows=np.arange(h, dtype=np.float32),
            wander_basis=wander_basis(h),
            luma_taps=luma_taps,
            chroma_taps=chroma_taps,
            zero_shift=np.zeros(h, np.float32),
            effects=_fixed_effects(cfg, luma_taps, chroma_taps, channels == 3),
            raster=Raster(h, w, channels, channels == 3, int(cfg.field_mode)),
            sigma_levels=float(cfg.noise_sigma_levels),
            buffer_sets=(_Buffers(h, w, channels), _Buffers(h, w, channels)),
        )
        self._prev = None
        return self._cache


def psnr_db(reference: np.ndarray, image: np.ndarray) -> float:
    """Peak signal-to-noise ratio [dB] of ``image`` against ``reference`` (inf when equal)."""
    if reference.shape != image.shape:
        raise ValueError(f"shapes differ: {reference.shape} vs {image.shape}")
    mse = float(np.mean((reference.astype(np.float64) - image.astype(np.float64)) ** 2))
    if mse == 0.0:
        return math.inf
    return 10.0 * math.log10(255.0**2 / mse)


__all__ = ["AnalogLink", "psnr_db"]
