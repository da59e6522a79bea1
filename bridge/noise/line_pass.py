"""The analog link's per-line pass: one sweep over a frame, compiled, with its numpy reference.

`bridge.noise.link.AnalogLink` draws every random quantity of a frame in Python (reproducibly,
from its generator) and hands them to `analog_pass`, which for each line

1. reads the line (BGR pixels converted to YCrCb on the fly, or YCrCb / gray as they are),
2. band-limits luma and chroma with their own horizontal low-pass kernels (replicated border),
3. moves the line by its time-base error: the value at x is the line at x + shift, linearly
   interpolated (what ``cv2.remap`` with ``BORDER_REPLICATE`` computes, for all channels: the
   sync is shared by luma and chroma, so both move),
4. applies the photometry to luma: gain per line (drift, flicker, rolling band), the static
   gain image (vignette, moire), additive noise from the link's bank and the offset, rounds and
   saturates to 8 bits; adds the chroma noise bank to chroma,
5. keeps the result as this frame's picture (the next frame's odd field under combing),

and then writes the output in BGR (or gray) with the interlace: progressive, combing (odd lines
from the previous picture) or single field (odd lines repeat the even line above).

Arithmetic is in float32 with one rounding per stored value. `analog_pass_reference` states
the same steps over whole frames in numpy, in the same float32 operations and order, so the two
give the same bytes (``tests/bridge/test_noise_kernels.py``); ``RLSTEER_NO_JIT=1`` runs it. The
kernel is kept because it pays (``docs/decisions.md``). Its only fast-math licences are
no NaN / inf / signed zero (for vector min / max): no fused multiply-adds or reordered sums, so
a seed gives the same frames on any x86-64 CPU, compiled or not.
"""

from __future__ import annotations

import math
from typing import Any, NamedTuple

import numpy as np
from numpy.typing import NDArray

from common.jit import NO_JIT, helper, kernel

MODE_PROGRESSIVE = 0
MODE_COMBING = 1
MODE_SINGLE_FIELD = 2

_FASTMATH = {"nnan", "ninf", "nsz"}

F32 = NDArray[np.float32]
U8 = NDArray[np.uint8]


class Raster(NamedTuple):
    """The frames' size and layout, and how the two fields are combined (fixed for a link)."""

    height: int
    width: int
    channels: int
    """3 (BGR or YCrCb) or 1 (gray)."""
    src_is_bgr: bool
    """A 3-channel input is BGR (else YCrCb)."""
    mode: int
    """``MODE_PROGRESSIVE``, ``MODE_COMBING`` or ``MODE_SINGLE_FIELD``."""


class Frame(NamedTuple):
    """The pictures of one call: flat views of C-contiguous (H, W, C) uint8 arrays."""

    src: U8
    """The input."""
    picture: U8
    """Receives this frame's YCrCb / gray picture (the next frame's ``previous``)."""
    previous: U8
    """The last frame's picture (read only when ``have_previous``)."""
    have_previous: bool
    out: U8
    """Receives the BGR / gray output."""


class Lines(NamedTuple):
    """What acts on whole lines: the band-limit taps and this frame's shift and gain per line."""

    luma_taps: F32
    """Symmetric low-pass kernel of luma, odd length (``[1]``: none)."""
    chroma_taps: F32
    shift: F32
    """Time-base error per line [px]: the value at x is the line at x + shift."""
    gain: F32
    """Luma gain per line [x] (drift, flicker, rolling band)."""


class Pixels(NamedTuple):
    """What acts on single pixels: the static gain, the noise banks and the luma offset."""

    static_gain: F32
    """H * W gain factors (vignette, moire), or empty for none."""
    luma_bank: F32
    """N(0, 1) samples read from ``luma_from`` on (H * W of them); empty adds none."""
    luma_from: int
    sigma_levels: float
    """Scale of the luma samples [8-bit levels]."""
    offset_levels: float
    """Luma offset [8-bit levels]."""
    chroma_bank: NDArray[np.int16]
    """Interleaved (Cr, Cb) int16 levels read from pixel ``chroma_from`` on, or empty."""
    chroma_from: int


def scratch_for(width: int) -> F32:
    """The float32 (9, W) scratch `analog_pass` needs for a frame of ``width``."""
    return np.empty((9, width), np.float32)


# ------------------------------------------------------------------------------ numpy reference


def _blur_reference(plane: F32, taps: F32) -> F32:
    """Each line convolved with the symmetric ``taps``, replicated border (H, W float32).

    Sums in the kernel's order: the ``half`` pixels at each border tap by tap from the left, the
    interior as the centre tap plus the symmetric pairs outwards."""
    w = plane.shape[1]
    half = taps.shape[0] // 2
    x = np.arange(w)
    edge = np.zeros_like(plane)
    for t in range(-half, half + 1):
        edge += taps[t + half] * plane[:, np.clip(x + t, 0, w - 1)]
    if w <= 2 * half:
        return edge
    inner = taps[half] * plane[:, half : w - half]
    for t in range(1, half + 1):
        inner += taps[half + t] * (
            plane[:, half - t : w - half - t] + plane[:, half + t : w - half + t]
        )
    edge[:, half : w - half] = inner
    return edge


def _move_reference(plane: F32, shift: F32) -> F32:
    """Line r at x + shift[r], linearly interpolated, replicated border (H, W float32)."""
    w = plane.shape[1]
    k0 = np.floor(shift).astype(np.int64)[:, None]
    f = (shift - k0[:, 0]).astype(np.float32)[:, None]
    x = np.arange(w)
    a = np.take_along_axis(plane, np.clip(x + k0, 0, w - 1), axis=1)
    b = np.take_along_axis(plane, np.clip(x + k0 + 1, 0, w - 1), axis=1)
    return a + f * (b - a)


def _to_u8(value: F32, offset: float = 0.5) -> U8:
    """Saturate to [0, 255], add ``offset`` and truncate: rounding for 0.5."""
    clipped = np.minimum(np.maximum(value, np.float32(0.0)), np.float32(255.0))
    return (clipped + np.float32(offset)).astype(np.int32).astype(np.uint8)


def analog_pass_reference(
    raster: tuple[Any, ...],
    frame: tuple[Any, ...],
    lines: tuple[Any, ...],
    pixels: tuple[Any, ...],
    scratch: F32,
) -> None:
    """The numpy form of the pass: the fields of `Raster`, `Frame`, `Lines` and `Pixels` (as
    tuples or as themselves) and ``scratch`` (unused), results as `analog_pass`."""
    h, w, c, src_is_bgr, mode = raster
    src, picture, previous, have_previous, out = frame
    luma_taps, chroma_taps, shift, line_gain = lines
    static_gain, luma_bank, luma_from, sigma, offset, chroma_bank, chroma_from = pixels
    f32 = np.float32
    img = src.reshape(h, w, c).astype(np.float32)
    # 1. the lines in YCrCb (float)
    if c == 3 and src_is_bgr:
        b, g, r = img[..., 0], img[..., 1], img[..., 2]
        y = f32(0.299) * r + f32(0.587) * g + f32(0.114) * b
        planes = [y, (r - y) * f32(0.713) + f32(128.0), (b - y) * f32(0.564) + f32(128.0)]
    else:
        planes = [img[..., k] for k in range(c)]
    # 2. bandwidths, 3. time-base error
    taps = (luma_taps, chroma_taps, chroma_taps)[:c]
    planes = [
        _move_reference(_blur_reference(p, t), shift) for p, t in zip(planes, taps, strict=True)
    ]
    # 4. photometry and noise
    luma = planes[0]
    if static_gain.shape[0] == h * w:
        luma = luma * static_gain.reshape(h, w)
    gain = line_gain[:, None]
    if luma_bank.shape[0] >= luma_from + h * w:
        bank = luma_bank[luma_from : luma_from + h * w].reshape(h, w)
        luma = luma * gain + (f32(sigma) * bank + f32(offset))
    else:
        luma = luma * gain + f32(offset)
    planes[0] = luma
    chroma_end = 2 * (chroma_from + h * w)
    if c == 3 and chroma_bank.shape[0] >= chroma_end:
        noise = chroma_bank[2 * chroma_from : chroma_end].reshape(h, w, 2)
        planes[1] = planes[1] + noise[..., 0].astype(np.float32)
        planes[2] = planes[2] + noise[..., 1].astype(np.float32)
    this = np.stack([_to_u8(p) for p in planes], axis=-1)
    picture[:] = this.reshape(-1)
    # 5. interlace and the output colour space
    rows = this.copy()
    if mode == MODE_COMBING and have_previous:
        rows[1::2] = previous.reshape(h, w, c)[1::2]
    elif mode == MODE_SINGLE_FIELD:
        rows[1::2] = rows[0 : h - 1 : 2]
    if c == 3:
        yv = rows[..., 0].astype(np.float32) + f32(0.5)
        crv = rows[..., 1].astype(np.float32) - f32(128.0)
        cbv = rows[..., 2].astype(np.float32) - f32(128.0)
        bgr = (
            yv + f32(1.773) * cbv,
            yv - f32(0.714) * crv - f32(0.344) * cbv,
            yv + f32(1.403) * crv,
        )
        rows = np.stack([_to_u8(v, 0.0) for v in bgr], axis=-1)
    out[:] = rows.reshape(-1)


# ------------------------------------------------------------------------------ compiled kernel


def _signature() -> Any:
    """numba's signature of `_analog_pass` (None under ``NO_JIT``: numba is not imported)."""
    if NO_JIT:
        return None
    from numba import types

    u8, f32, flag, i64, f64 = (
        types.uint8[::1],
        types.float32[::1],
        types.boolean,
        types.int64,
        types.float64,
    )
    raster = types.Tuple((i64, i64, i64, flag, i64))
    frame = types.Tuple((u8, u8, u8, flag, u8))
    lines = types.UniTuple(f32, 4)
    pixels = types.Tuple((f32, f32, i64, f64, f64, types.int16[::1], i64))
    return types.void(raster, frame, lines, pixels, types.float32[:, ::1])


@helper(fastmath=_FASTMATH)
def _blur_at(src: F32, taps: F32, x: int) -> np.float32:
    """The filtered value at x, reading clamped (replicated) neighbours."""
    w = src.shape[0]
    half = taps.shape[0] // 2
    acc = np.float32(0.0)
    for t in range(-half, half + 1):
        acc += taps[t + half] * src[min(max(x + t, 0), w - 1)]
    return acc


@helper(fastmath=_FASTMATH)
def _blur(src: F32, dst: F32, taps: F32) -> None:
    """dst = src convolved with the symmetric ``taps`` (odd length), replicated border."""
    w = src.shape[0]
    half = taps.shape[0] // 2
    if w <= 2 * half:
        for x in range(w):
            dst[x] = _blur_at(src, taps, x)
        return
    # The interior, one tap at a time over slices (indices from 0 up: the loops compile to
    # vector code, a per-sample loop over the taps does not).
    n = w - 2 * half
    d = dst[half : half + n]
    c = src[half : half + n]
    t0 = taps[half]
    for i in range(n):
        d[i] = t0 * c[i]
    for t in range(1, half + 1):
        wt = taps[half + t]
        lo = src[half - t : half - t + n]
        hi = src[half + t : half + t + n]
        for i in range(n):
            d[i] += wt * (lo[i] + hi[i])
    for i in range(half):
        dst[i] = _blur_at(src, taps, i)
        dst[w - 1 - i] = _blur_at(src, taps, w - 1 - i)


@helper(fastmath=_FASTMATH)
def _move(src: F32, dst: F32, k0: int, f: np.float32) -> None:
    """dst[x] = src at x + k0 + f, linear interpolation, replicated border."""
    w = src.shape[0]
    lo = min(max(-k0, 0), w)
    hi = max(min(w - 1 - k0, w), lo)
    if hi > lo:
        # slices with non-negative indices: the loop compiles to vector code
        a = src[lo + k0 : hi + k0]
        b = src[lo + k0 + 1 : hi + k0 + 1]
        d = dst[lo:hi]
        for i in range(hi - lo):
            d[i] = a[i] + f * (b[i] - a[i])
    for x in range(0, lo):
        i0 = min(max(x + k0, 0), w - 1)
        i1 = min(max(x + k0 + 1, 0), w - 1)
        dst[x] = src[i0] + f * (src[i1] - src[i0])
    for x in range(hi, w):
        i0 = min(max(x + k0, 0), w - 1)
        i1 = min(max(x + k0 + 1, 0), w - 1)
        dst[x] = src[i0] + f * (src[i1] - src[i0])


def analog_pass(raster: Raster, frame: Frame, lines: Lines, pixels: Pixels, scratch: F32) -> None:
    """One frame of the analog link (see the module docstring); ``scratch``: `scratch_for`.

    The groups go to the compiled pass as plain tuples: numba's dispatcher types a NamedTuple
    argument on a slow path at every call, a plain tuple on its fast one (the cost is in
    ``docs/decisions.md``).
    """
    _analog_pass(tuple(raster), tuple(frame), tuple(lines), tuple(pixels), scratch)


@kernel(_signature(), reference=analog_pass_reference, fastmath=_FASTMATH)
def _analog_pass(
    raster: tuple[Any, ...],
    frame: tuple[Any, ...],
    lines: tuple[Any, ...],
    pixels: tuple[Any, ...],
    scratch: F32,
) -> None:
    """`analog_pass` compiled: the groups' fields as plain tuples. Images are flat (flat
    indexing compiles to vector code, 3-D indexing does not)."""
    h, w, c, src_is_bgr, mode = raster
    src, picture, previous, have_previous, out = frame
    luma_taps, chroma_taps, shift, line_gain = lines
    static_gain, noise, noise_off, sigma_levels, offset_levels, chroma_noise, chroma_off = pixels
    colour = c == 3
    sigma, offset = np.float32(sigma_levels), np.float32(offset_levels)
    use_static = static_gain.shape[0] == h * w
    use_noise = noise.shape[0] >= noise_off + h * w
    use_cnoise = colour and chroma_noise.shape[0] >= 2 * (chroma_off + h * w)
    y_raw, cr_raw, cb_raw = scratch[0], scratch[1], scratch[2]
    y_b, cr_b, cb_b = scratch[3], scratch[4], scratch[5]
    y_m, cr_m, cb_m = scratch[6], scratch[7], scratch[8]
    zero = np.float32(0.0)
    top = np.float32(255.0)
    half = np.float32(0.5)
    for r in range(h):
        row = r * w * c
        # Row slices: indices from 0 up compile to vector code (offsets the compiler cannot
        # prove non-negative keep every access scalar).
        s_row = src[row : row + w * c]
        p_row = picture[row : row + w * c]
        # 1. the line in YCrCb (float)
        if colour:
            if src_is_bgr:
                for x in range(w):
                    b = np.float32(s_row[3 * x])
                    g = np.float32(s_row[3 * x + 1])
                    rr = np.float32(s_row[3 * x + 2])
                    yv = np.float32(0.299) * rr + np.float32(0.587) * g + np.float32(0.114) * b
                    y_raw[x] = yv
                    cr_raw[x] = (rr - yv) * np.float32(0.713) + np.float32(128.0)
                    cb_raw[x] = (b - yv) * np.float32(0.564) + np.float32(128.0)
            else:
                for x in range(w):
                    y_raw[x] = np.float32(s_row[3 * x])
                    cr_raw[x] = np.float32(s_row[3 * x + 1])
                    cb_raw[x] = np.float32(s_row[3 * x + 2])
        else:
            for x in range(w):
                y_raw[x] = np.float32(s_row[x])
        # 2. bandwidths, 3. time-base error
        s = shift[r]
        k0 = int(math.floor(s))
        f = np.float32(s - k0)
        _blur(y_raw, y_b, luma_taps)
        _move(y_b, y_m, k0, f)
        if colour:
            _blur(cr_raw, cr_b, chroma_taps)
            _blur(cb_raw, cb_b, chroma_taps)
            _move(cr_b, cr_m, k0, f)
            _move(cb_b, cb_m, k0, f)
        # 4. photometry and noise
        gain = line_gain[r]
        if use_static:
            g_row = static_gain[r * w : (r + 1) * w]
            for x in range(w):
                y_m[x] *= g_row[x]
        if use_noise:
            n_row = noise[noise_off + r * w : noise_off + (r + 1) * w]
            for x in range(w):
                y_m[x] = y_m[x] * gain + (sigma * n_row[x] + offset)
        else:
            for x in range(w):
                y_m[x] = y_m[x] * gain + offset
        if colour:
            if use_cnoise:
                c_row = chroma_noise[2 * (chroma_off + r * w) : 2 * (chroma_off + (r + 1) * w)]
                for x in range(w):
                    cr_m[x] += np.float32(c_row[2 * x])
                    cb_m[x] += np.float32(c_row[2 * x + 1])
            for x in range(w):
                p_row[3 * x] = np.int32(min(max(y_m[x], zero), top) + half)
                p_row[3 * x + 1] = np.int32(min(max(cr_m[x], zero), top) + half)
                p_row[3 * x + 2] = np.int32(min(max(cb_m[x], zero), top) + half)
        else:
            for x in range(w):
                p_row[x] = np.int32(min(max(y_m[x], zero), top) + half)
    # 5. interlace and the output colour space
    n = w * c
    for r in range(h):
        row = r * n
        o_row = out[row : row + n]
        odd = (r & 1) == 1
        if odd and mode == MODE_SINGLE_FIELD:
            above = out[row - n : row]
            for i in range(n):
                o_row[i] = above[i]
            continue
        line = previous if (odd and mode == MODE_COMBING and have_previous) else picture
        l_row = line[row : row + n]
        if colour:
            for x in range(w):
                yv = np.float32(l_row[3 * x]) + half
                crv = np.float32(l_row[3 * x + 1]) - np.float32(128.0)
                cbv = np.float32(l_row[3 * x + 2]) - np.float32(128.0)
                o_row[3 * x] = np.int32(min(max(yv + np.float32(1.773) * cbv, zero), top))
                o_row[3 * x + 1] = np.int32(
                    min(max(yv - np.float32(0.714) * crv - np.float32(0.344) * cbv, zero), top)
                )
                o_row[3 * x + 2] = np.int32(min(max(yv + np.float32(1.403) * crv, zero), top))
        else:
            for i in range(n):
                o_row[i] = l_row[i]


__all__ = [
    "MODE_COMBING",
    "MODE_PROGRESSIVE",
    "MODE_SINGLE_FIELD",
    "Frame",
    "Lines",
    "Pixels",
    "Raster",
    "analog_pass",
    "analog_pass_reference",
    "scratch_for",
]
