"""The effects of the analog chain, one function each, over numpy arrays and the link's generator.

Two kinds: what depends only on the frame size and the link's fixed draws (the camera's pose on
the monitor, the moire's angle), built once per size by `bridge.noise.link.AnalogLink`: the
perspective map, the static gain (vignette, moire), the noise banks, the band-limit taps and the
wander basis; and what every frame draws anew from the generator, in the fixed order
`AnalogLink` calls them: the time-base error, a tear, the drift, the flicker, the rolling band,
the noise offsets and the lost lines. The per-line work (band limits, the lines' shifts without
perspective, photometry, noise, interlace) is the compiled pass of `bridge.noise.line_pass`.

Cost: a fresh Gaussian draw for every pixel costs about as much as a frame's whole noise budget,
so the additive noise is read from a per-size bank of 2 x H x W seeded samples at a random offset
each frame (see `luma_noise_bank`; the trade-off and the figures are in
``docs/decisions.md``).
"""

from __future__ import annotations

import math

import cv2
import numpy as np
from numpy.typing import NDArray

from bridge.noise.config import NoiseConfig

F32 = NDArray[np.float32]

# ---------------------------------------------------------------------- per size: fixed parts


def pixel_grid(h: int, w: int) -> tuple[F32, F32]:
    """(x, y) of every pixel, float32 (H, W) each."""
    return np.meshgrid(np.arange(w, dtype=np.float32), np.arange(h, dtype=np.float32))


def perspective_map(
    cfg: NoiseConfig, corner_jitter: NDArray[np.float64], plain_x: F32, plain_y: F32
) -> tuple[F32, F32]:
    """The camera filming the monitor from slightly off square: for every output pixel, where it
    comes from on the monitor (float32 (H, W) x and y). ``corner_jitter`` (4, 2) in [-1, 1]
    moves the picture's corners by up to ``perspective_frac`` of the size."""
    h, w = plain_x.shape
    src = np.array([[0, 0], [w - 1, 0], [w - 1, h - 1], [0, h - 1]], dtype=np.float32)
    dst = src + (corner_jitter * cfg.perspective_frac * np.array([w, h])).astype(np.float32)
    hom = cv2.getPerspectiveTransform(dst.astype(np.float32), src)
    pts = np.stack([plain_x, plain_y, np.ones_like(plain_x)], axis=-1) @ hom.T.astype(np.float32)
    base_x = np.ascontiguousarray(pts[..., 0] / pts[..., 2], dtype=np.float32)
    base_y = np.ascontiguousarray(pts[..., 1] / pts[..., 2], dtype=np.float32)
    return base_x, base_y


def vignette(cfg: NoiseConfig, plain_x: F32, plain_y: F32) -> F32:
    """Gain falling off towards the corners: 1 - vignette_rel r^2 / 2, r = 1 at the edges."""
    h, w = plain_x.shape
    r2 = ((plain_x - (w - 1) / 2) / ((w - 1) / 2)) ** 2 + (
        (plain_y - (h - 1) / 2) / ((h - 1) / 2)
    ) ** 2
    return (1.0 - cfg.vignette_rel * r2 / 2.0).astype(np.float32)


def moire(cfg: NoiseConfig, angle: float, plain_x: F32, plain_y: F32) -> F32:
    """A static fringe: the camera's pixel grid beating with the monitor's, two plane waves."""
    w = plain_x.shape[1]
    period = cfg.moire_period_frac * w
    phase = (plain_x * math.cos(angle) + plain_y * math.sin(angle)) / period
    phase2 = (plain_x * math.cos(angle + 1.3) + plain_y * math.sin(angle + 1.3)) / (1.7 * period)
    return (
        1.0 + cfg.moire_rel * 0.5 * (np.cos(2 * np.pi * phase) + np.cos(2 * np.pi * phase2))
    ).astype(np.float32)


def static_gain(cfg: NoiseConfig, moire_angle: float, plain_x: F32, plain_y: F32) -> F32:
    """Vignette times moire, flat H * W float32; empty when both are off."""
    if cfg.vignette_rel <= 0 and cfg.moire_rel <= 0:
        return np.empty(0, np.float32)
    gain = np.ones(plain_x.shape, dtype=np.float32)
    if cfg.vignette_rel > 0:
        gain *= vignette(cfg, plain_x, plain_y)
    if cfg.moire_rel > 0:
        gain *= moire(cfg, moire_angle, plain_x, plain_y)
    return np.ascontiguousarray(gain.reshape(-1))


def luma_noise_bank(rng: np.random.Generator, cfg: NoiseConfig, h: int, w: int) -> F32:
    """2 H W seeded N(0, 1) float32 samples; a frame reads H W of them from a random offset
    (empty without luma noise)."""
    if cfg.noise_sigma_levels <= 0:
        return np.empty(0, np.float32)
    return rng.standard_normal(2 * h * w, dtype=np.float32)


def chroma_noise_bank(
    rng: np.random.Generator, cfg: NoiseConfig, h: int, w: int
) -> NDArray[np.int16]:
    """Band-limited chroma noise for 2 H frames' lines: interleaved (Cr, Cb) int16 levels with
    the configured sigma, flat (empty without chroma noise)."""
    if cfg.chroma_noise_sigma_levels <= 0:
        return np.empty(0, np.int16)
    white = rng.standard_normal((2 * h, w, 2), dtype=np.float32)
    sc = max(cfg.chroma_sigma_px(w), 1.0)
    raw = np.asarray(cv2.GaussianBlur(white, (gaussian_ksize(sc), 1), sc), dtype=np.float32)
    raw *= cfg.chroma_noise_sigma_levels / max(float(raw.std()), 1e-6)
    return np.ascontiguousarray(np.rint(raw).astype(np.int16).reshape(-1))


def gaussian_ksize(sigma: float) -> int:
    """An odd kernel size covering +-3 sigma (3 at least)."""
    return max(3, 2 * math.ceil(3.0 * sigma) + 1)


def lowpass(sigma: float) -> tuple[int, float] | None:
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
        return gaussian_ksize(sigma), sigma
    f_c = math.sqrt(math.log(2) / 4) / (math.pi * sigma)  # -3 dB point [cycles/px]
    omega = min(2 * math.pi * f_c, math.pi)
    target = math.exp(-0.5 * (sigma * omega) ** 2)
    a = (1 - target) / (2 * (1 - math.cos(omega)))
    if a < 1.0 / 512.0:
        return None
    ratio = a / (1 - 2 * a)  # side/centre weight of the sampled kernel = exp(-1 / (2 s^2))
    return 3, math.sqrt(-1.0 / (2.0 * math.log(ratio)))


def band_limit_taps(sigma: float) -> F32:
    """The sampled kernel of the low-pass of ``sigma`` [px] as float32 taps (``[1]``: none)."""
    spec = lowpass(sigma)
    if spec is None:
        return np.ones(1, np.float32)
    ksize, s = spec
    return np.ascontiguousarray(cv2.getGaussianKernel(ksize, s).ravel(), dtype=np.float32)


def wander_basis(h: int) -> F32:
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


# ---------------------------------------------------------------------- per frame: random draws


def line_shifts(rng: np.random.Generator, cfg: NoiseConfig, basis: F32) -> F32 | None:
    """The capture's time-base error per line [px]: white jitter of ``jitter_rms_px`` plus a
    slow wander along the frame; None when both are off.

    The wander is two low-order sinusoids of random amplitude and phase (a skewing, bending
    picture) with RMS ``jitter_wander_px``: a z[h] sin(2 pi (t + u0)) + a z[h+1] sin(2 pi (2t +
    u1)), expanded over ``basis`` (`wander_basis`: one matrix product instead of two np.sin).
    """
    if cfg.jitter_rms_px <= 0 and cfg.jitter_wander_px <= 0:
        return None
    h = basis.shape[0]
    z = rng.standard_normal(h + 2, dtype=np.float32)
    u = rng.random(2)
    shift = z[:h] * np.float32(cfg.jitter_rms_px)
    if cfg.jitter_wander_px > 0:
        amp0 = cfg.jitter_wander_px * float(z[h])
        amp1 = cfg.jitter_wander_px * float(z[h + 1])
        p0, p1 = 2 * math.pi * float(u[0]), 2 * math.pi * float(u[1])
        coef = np.array(
            [amp0 * math.cos(p0), amp0 * math.sin(p0), amp1 * math.cos(p1), amp1 * math.sin(p1)],
            dtype=np.float32,
        )
        shift += basis @ coef
    return shift


def tear(
    rng: np.random.Generator, cfg: NoiseConfig, shift: F32 | None, h: int, w: int
) -> tuple[F32 | None, int]:
    """Occasional loss of horizontal sync: every line from a random row on shifted sideways by
    up to ``tear_shift_frac`` of the width. Returns the shifts and the first torn row (-1: the
    frame is not torn)."""
    if cfg.tear_prob <= 0 or rng.random() >= cfg.tear_prob:
        return shift, -1
    row = int(rng.integers(h // 8, h))
    amount = cfg.tear_shift_frac * w * rng.uniform(0.5, 1.0) * (1.0 if rng.random() < 0.5 else -1.0)
    if shift is None:
        shift = np.zeros(h, dtype=np.float32)
    shift[row:] += np.float32(amount)
    return shift, row


def rms(shift: F32 | None) -> float:
    """Root mean square of the lines' shifts [px] (0 without any)."""
    return math.sqrt(float(np.dot(shift, shift)) / shift.shape[0]) if shift is not None else 0.0


def drift(
    rng: np.random.Generator, cfg: NoiseConfig, gain_x: float, offset_x: float
) -> tuple[float, float]:
    """One frame's step of the brightness/contrast drift: an Ornstein-Uhlenbeck walk of the
    relative gain and the offset [levels] with time constant ``drift_time_const_frames``, whose
    stationary deviations are ``drift_gain_rel`` and ``drift_offset_levels``."""
    a = math.exp(-1.0 / cfg.drift_time_const_frames)
    sq = math.sqrt(1.0 - a * a)
    zg, zo = rng.standard_normal(2)
    gain_x = a * gain_x + sq * cfg.drift_gain_rel * float(zg)
    offset_x = a * offset_x + sq * cfg.drift_offset_levels * float(zo)
    return gain_x, offset_x


def flicker(rng: np.random.Generator, cfg: NoiseConfig) -> float:
    """This frame's gain factor of the camera's AGC hunting."""
    return 1.0 + cfg.flicker_rel * float(rng.standard_normal())


def rolling_band(
    rng: np.random.Generator, cfg: NoiseConfig, phase: float, gain: float, rows: F32, out: F32
) -> float:
    """The bright band of the camera's exposure beating with the monitor's refresh, rolling
    down the picture: ``out`` receives each line's gain (``gain`` times the band); returns the
    band's new phase [cycles]."""
    phase = (phase + cfg.band_speed_cycles_per_frame + 0.005 * float(rng.standard_normal())) % 1.0
    period = cfg.band_period_frac * rows.shape[0]
    np.multiply(rows, np.float32(1.0 / period), out=out)
    out += np.float32(phase)
    out *= np.float32(2 * np.pi)
    np.sin(out, out=out)
    out *= np.float32(gain * cfg.band_rel)
    out += np.float32(gain)
    return phase


def lost_lines(rng: np.random.Generator, cfg: NoiseConfig, h: int) -> list[int]:
    """The rows this frame loses (line dropouts), sorted and distinct; usually none."""
    if cfg.dropout_prob <= 0 or rng.random() >= cfg.dropout_prob:
        return []
    k = int(rng.integers(1, cfg.dropout_max_lines + 1))
    return sorted({int(r) for r in rng.integers(0, h, size=k)})


# ---------------------------------------------------------------------- the camera path


def perspective(
    image: NDArray[np.uint8], map_x: F32, map_y: F32, out: NDArray[np.uint8]
) -> NDArray[np.uint8]:
    """The picture as the camera sees the monitor: ``image`` resampled at (``map_x``,
    ``map_y``), linear, replicated border (the lines' shifts may be folded into ``map_x``)."""
    return np.asarray(
        cv2.remap(image, map_x, map_y, cv2.INTER_LINEAR, dst=out, borderMode=cv2.BORDER_REPLICATE)
    )


def defocus(image: NDArray[np.uint8], sigma_px: float, out: NDArray[np.uint8]) -> NDArray[np.uint8]:
    """The camera's optics slightly out of focus: a Gaussian blur of ``sigma_px``, all channels."""
    return np.asarray(cv2.GaussianBlur(image, (0, 0), sigma_px, dst=out))


def drop_lines(out: NDArray[np.uint8], rows: list[int]) -> int:
    """Lost lines come out black, with no colour (level 16); returns how many."""
    if rows:
        out[rows] = 16
    return len(rows)
