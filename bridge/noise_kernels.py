"""The compiled analog-link pass: one sweep over a frame does what nine OpenCV calls did.

`bridge.noise.AnalogLink` draws every random quantity of a frame in Python (reproducibly, from
its generator) and hands them to `analog_pass`, which for each line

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

Arithmetic is in float32 with one rounding per stored value (the OpenCV chain rounded to 8 bits
after each stage), so results differ from it by a level here and there.
`tests/bridge/test_noise_kernels.py` checks each step against an independent numpy / OpenCV
form (``cv2.remap``, ``np.convolve``, ``cv2.cvtColor``, hand-computed photometry) and
`tests/bridge/test_noise.py` the effects themselves (bandwidths, noise sigma, combing, field
doubling). ``svideo`` at 320x240, this pass alone: ~60 us gray, ~225 us BGR a frame (the OpenCV
chain it replaced: ~180 / ~400 us, plus its Python). Compiled for its one signature when this
module is imported and cached next to it, like `system_pc.perception.kernels`; ``nogil`` so the simulator's
link threads run meanwhile. The only fast-math licences are no NaN / inf / signed zero (for
vector min / max): no fused multiply-adds or reordered sums, so a seed gives the same frames
on any x86-64 CPU the kernel is compiled for, not only on this one.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

MODE_PROGRESSIVE = 0
MODE_COMBING = 1
MODE_SINGLE_FIELD = 2

_SIGNATURE = (
    "void(uint8[::1], int64, int64, int64, boolean, float32[::1], float32[::1], float32[::1],"
    " float32[::1], float32[::1], float32[::1], int64, float32, float32, int16[::1], int64,"
    " uint8[::1], uint8[::1], boolean, int64, uint8[::1], float32[:, ::1])"
)


@njit(cache=True, nogil=True, inline="always", fastmath={"nnan", "ninf", "nsz"})
def _blur_at(src: np.ndarray, taps: np.ndarray, x: int) -> np.float32:  # pragma: no cover
    """The filtered value at x, reading clamped (replicated) neighbours."""
    w = src.shape[0]
    half = taps.shape[0] // 2
    acc = np.float32(0.0)
    for t in range(-half, half + 1):
        acc += taps[t + half] * src[min(max(x + t, 0), w - 1)]
    return acc


@njit(cache=True, nogil=True, inline="always", fastmath={"nnan", "ninf", "nsz"})
def _blur(src: np.ndarray, dst: np.ndarray, taps: np.ndarray) -> None:  # pragma: no cover
    """dst = src convolved with the symmetric ``taps`` (odd length), replicated border."""
    w = src.shape[0]
    half = taps.shape[0] // 2
    if w <= 2 * half:
        for x in range(w):
            dst[x] = _blur_at(src, taps, x)
        return
    # The interior, one tap at a time over slices (indices from 0 up: the loops compile to
    # vector code; a per-sample loop over the taps measured ~10x slower for 9 taps at 640 px).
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


@njit(cache=True, nogil=True, inline="always", fastmath={"nnan", "ninf", "nsz"})
def _move(src: np.ndarray, dst: np.ndarray, k0: int, f: float | np.float32) -> None:  # pragma: no cover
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


@njit(_SIGNATURE, cache=True, nogil=True, fastmath={"nnan", "ninf", "nsz"})
def analog_pass(
    src: np.ndarray,
    h: int,
    w: int,
    c: int,
    src_is_bgr: bool,
    luma_taps: np.ndarray,
    chroma_taps: np.ndarray,
    shift: np.ndarray,
    line_gain: np.ndarray,
    static_gain: np.ndarray,
    noise: np.ndarray,
    noise_off: int,
    sigma: float,
    offset: float,
    chroma_noise: np.ndarray,
    chroma_off: int,
    picture: np.ndarray,
    previous: np.ndarray,
    have_previous: bool,
    mode: int,
    out: np.ndarray,
    scratch: np.ndarray,
) -> None:  # pragma: no cover - compiled
    """One frame of the analog link (see the module docstring).

    Images are flat views of C-contiguous (H, W, C) arrays (flat indexing compiles to vector
    code; 3-D indexing measured 4-5x slower). ``src``: C = 3 (BGR when ``src_is_bgr``, else
    YCrCb) or 1 (gray). ``shift``, ``line_gain``: per line [px], [x]. ``static_gain``: H * W
    factors, or empty for none. ``noise``: N(0, 1) bank read from ``noise_off`` on (H * W
    values), scaled by ``sigma``; an empty bank adds none. ``chroma_noise``: interleaved (Cr, Cb)
    int16 levels read from pixel ``chroma_off`` on, or empty. ``picture`` receives this frame's
    YCrCb / gray picture, ``previous`` is the last one; ``out`` receives BGR / gray.
    ``scratch``: float32 (9, W).
    """
    colour = c == 3
    use_static = static_gain.shape[0] == h * w
    use_noise = noise.shape[0] >= noise_off + h * w
    use_cnoise = colour and chroma_noise.shape[0] >= 2 * (chroma_off + h * w)
    y_raw = scratch[0]
    cr_raw = scratch[1]
    cb_raw = scratch[2]
    y_b = scratch[3]
    cr_b = scratch[4]
    cb_b = scratch[5]
    y_m = scratch[6]
    cr_m = scratch[7]
    cb_m = scratch[8]
    zero = np.float32(0.0)
    top = np.float32(255.0)
    half = np.float32(0.5)
    for r in range(h):
        row = r * w * c
        # Row slices: indices from 0 up compile to vector code (offsets the compiler cannot
        # prove non-negative keep every access scalar, measured 3-4x slower).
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


__all__ = ["MODE_COMBING", "MODE_PROGRESSIVE", "MODE_SINGLE_FIELD", "analog_pass"]
