"""The analog link's line pass: each step against an independent numpy / OpenCV form, and the
compiled kernel against its numpy reference, byte for byte."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from bridge.noise.line_pass import (
    MODE_COMBING,
    MODE_PROGRESSIVE,
    MODE_SINGLE_FIELD,
    Frame,
    Lines,
    Pixels,
    Raster,
    analog_pass,
    analog_pass_reference,
    scratch_for,
)
from common.jit import NO_JIT

IDENTITY = np.ones(1, np.float32)
NONE_F32 = np.empty(0, np.float32)
NONE_I16 = np.empty(0, np.int16)


def arguments(
    image: np.ndarray,
    *,
    luma_taps: np.ndarray = IDENTITY,
    chroma_taps: np.ndarray = IDENTITY,
    shift: np.ndarray | None = None,
    line_gain: np.ndarray | None = None,
    static_gain: np.ndarray = NONE_F32,
    noise: np.ndarray = NONE_F32,
    noise_off: int = 0,
    sigma: float = 0.0,
    offset: float = 0.0,
    chroma_noise: np.ndarray = NONE_I16,
    chroma_off: int = 0,
    previous: np.ndarray | None = None,
    mode: int = MODE_PROGRESSIVE,
    src_is_bgr: bool | None = None,
) -> tuple[Raster, Frame, Lines, Pixels, np.ndarray]:
    """The line pass's arguments for one frame (fresh picture and output buffers)."""
    h, w = image.shape[:2]
    c = 1 if image.ndim == 2 else 3
    picture = np.empty(h * w * c, np.uint8)
    raster = Raster(h, w, c, c == 3 if src_is_bgr is None else src_is_bgr, mode)
    frame = Frame(
        src=np.ascontiguousarray(image).reshape(-1),
        picture=picture,
        previous=previous.reshape(-1) if previous is not None else picture,
        have_previous=previous is not None,
        out=np.empty(h * w * c, np.uint8),
    )
    lines = Lines(
        luma_taps,
        chroma_taps,
        shift if shift is not None else np.zeros(h, np.float32),
        line_gain if line_gain is not None else np.ones(h, np.float32),
    )
    pixels = Pixels(static_gain, noise, noise_off, sigma, offset, chroma_noise, chroma_off)
    return raster, frame, lines, pixels, scratch_for(w)


def run(image: np.ndarray, **kwargs: object) -> tuple[np.ndarray, np.ndarray]:
    """(output image, this frame's YCrCb / gray picture) of one call."""
    raster, frame, lines, pixels, scratch = arguments(image, **kwargs)  # type: ignore[arg-type]
    analog_pass(raster, frame, lines, pixels, scratch)
    return frame.out.reshape(image.shape), frame.picture.reshape(image.shape)


def _image(seed: int, h: int, w: int, colour: bool) -> np.ndarray:
    rng = np.random.default_rng(seed)
    shape = (h, w, 3) if colour else (h, w)
    # smooth content plus edges: interpolation errors would show
    base = cv2.GaussianBlur(rng.integers(0, 256, shape, dtype=np.uint8), (5, 5), 1.5)
    base[:, w // 3 : w // 2] = 230
    return np.ascontiguousarray(base)


def test_all_effects_off_returns_the_picture() -> None:
    gray = _image(1, 24, 40, colour=False)
    out, picture = run(gray)
    assert np.array_equal(out, gray) and np.array_equal(picture, gray)
    bgr = _image(2, 24, 40, colour=True)
    out, picture = run(bgr)
    # the YCrCb picture is OpenCV's conversion, the BGR output the round trip (8-bit YCrCb)
    assert np.abs(picture.astype(int) - cv2.cvtColor(bgr, cv2.COLOR_BGR2YCrCb)).max() <= 1
    assert np.abs(out.astype(int) - bgr).max() <= 2


@settings(max_examples=40, deadline=None)
@given(
    seed=st.integers(0, 2**16),
    w=st.integers(8, 90),
    colour=st.booleans(),
    amplitude=st.floats(0.0, 8.0),
)
def test_line_shift_is_linear_resampling(seed: int, w: int, colour: bool, amplitude: float) -> None:
    """Each line at x reads x + shift, linearly interpolated with a replicated border, for all
    channels: cv2.remap on the same picture (within its fixed-point rounding)."""
    h = 12
    img = _image(seed, h, w, colour)
    shift = np.random.default_rng(seed + 1).uniform(-amplitude, amplitude, h).astype(np.float32)
    shift[0] = amplitude  # the extremes, whole lines off the picture included
    shift[1] = -amplitude
    out, picture = run(img, shift=shift)
    xs, ys = np.meshgrid(np.arange(w, dtype=np.float32), np.arange(h, dtype=np.float32))
    if colour:
        ycc = cv2.cvtColor(img, cv2.COLOR_BGR2YCrCb)
        ref = cv2.remap(
            ycc, xs + shift[:, None], ys, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE
        )
        assert np.abs(picture.astype(int) - ref).max() <= 2
    else:
        ref = cv2.remap(
            img, xs + shift[:, None], ys, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE
        )
        assert np.abs(out.astype(int) - ref).max() <= 1


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 2**16), w=st.integers(3, 60), half=st.integers(0, 4))
def test_band_limit_is_a_convolution_with_replicated_border(seed: int, w: int, half: int) -> None:
    img = _image(seed, 6, w, colour=False)
    taps = cv2.getGaussianKernel(2 * half + 1, 0.4 + half).ravel().astype(np.float32)
    out, _ = run(img, luma_taps=taps)
    padded = np.pad(img.astype(np.float64), ((0, 0), (half, half)), mode="edge")
    ref = np.stack([np.convolve(row, taps[::-1], mode="valid") for row in padded])
    assert np.abs(out.astype(float) - ref).max() <= 0.5 + 1e-3


def test_chroma_has_its_own_bandwidth() -> None:
    img = np.zeros((4, 40, 3), np.uint8)
    img[:, :20] = (0, 0, 200)  # red: Cr high, Cb low
    img[:, 20:] = (200, 0, 0)  # blue: Cr low, Cb high
    wide = cv2.getGaussianKernel(9, 2.0).ravel().astype(np.float32)
    _, sharp = run(img)
    _, bled = run(img, chroma_taps=wide)
    assert np.array_equal(bled[:, :, 0], sharp[:, :, 0])  # luma untouched
    for ch in (1, 2):  # Cr and Cb change over several pixels instead of one
        assert int(np.sum(np.abs(np.diff(bled[1, :, ch].astype(int))) > 0)) >= 6
        assert int(np.sum(np.abs(np.diff(sharp[1, :, ch].astype(int))) > 0)) == 1


def test_photometry_noise_rounding_and_saturation() -> None:
    h, w = 8, 16
    flat = np.full((h, w), 100, np.uint8)
    gain = np.linspace(0.5, 3.0, h).astype(np.float32)
    out, _ = run(flat, line_gain=gain, offset=4.0)
    expected = np.clip(np.floor(100 * gain.astype(np.float64) + 4.0 + 0.5), 0, 255)
    assert np.array_equal(out, np.repeat(expected[:, None], w, axis=1).astype(np.uint8))
    assert out[-1, 0] == 255  # saturated, not wrapped
    static = np.linspace(0.0, 1.0, h * w).astype(np.float32)
    out, _ = run(flat, static_gain=static)
    assert np.array_equal(
        out.reshape(-1), np.floor(100 * static.astype(np.float64) + 0.5).astype(np.uint8)
    )
    bank = np.random.default_rng(3).standard_normal(3 * h * w).astype(np.float32)
    out, _ = run(flat, noise=bank, noise_off=h * w, sigma=2.0)
    ref = np.clip(np.floor(100 + 2.0 * bank[h * w : 2 * h * w].astype(np.float64) + 0.5), 0, 255)
    assert np.abs(out.reshape(-1).astype(float) - ref).max() <= 1  # float32 arithmetic
    assert float(np.abs(out.astype(float) - 100).max()) > 2  # the noise is there


def test_chroma_noise_is_added_to_cr_and_cb() -> None:
    img = np.full((4, 6, 3), 128, np.uint8)
    _, plain = run(img)
    cn = np.arange(4 * 6 * 2, dtype=np.int16) % 7 - 3
    _, noisy = run(img, chroma_noise=cn)
    diff = noisy.astype(int) - plain.astype(int)
    assert np.array_equal(diff[:, :, 0], np.zeros((4, 6), int))
    assert np.array_equal(diff[:, :, 1:].reshape(-1), cn.astype(int))


def test_interlace_modes() -> None:
    a = _image(5, 9, 20, colour=False)
    b = _image(6, 9, 20, colour=False)
    _, pic_a = run(a)
    out, _ = run(b, previous=pic_a, mode=MODE_COMBING)
    assert np.array_equal(out[0::2], b[0::2]) and np.array_equal(out[1::2], a[1::2])
    out, _ = run(b, mode=MODE_COMBING)  # no previous picture yet: the frame itself
    assert np.array_equal(out, b)
    out, _ = run(b, previous=pic_a, mode=MODE_SINGLE_FIELD)
    assert np.array_equal(out[0::2], b[0::2]) and np.array_equal(out[1::2], b[0:8:2])
    bgr_a, bgr_b = _image(7, 9, 20, colour=True), _image(8, 9, 20, colour=True)
    _, ycc_a = run(bgr_a)
    out, _ = run(bgr_b, previous=ycc_a, mode=MODE_COMBING)
    assert np.abs(out[1::2].astype(int) - bgr_a[1::2]).max() <= 2
    assert np.abs(out[0::2].astype(int) - bgr_b[0::2]).max() <= 2


@pytest.mark.skipif(NO_JIT, reason="RLSTEER_NO_JIT: analog_pass is its reference")
@settings(max_examples=60, deadline=None)
@given(
    seed=st.integers(0, 2**16),
    h=st.integers(2, 13),
    w=st.integers(2, 70),
    colour=st.booleans(),
    bgr=st.booleans(),
    half=st.integers(0, 4),
    chroma_half=st.integers(0, 6),
    amplitude=st.floats(0.0, 30.0),
    mode=st.sampled_from([MODE_PROGRESSIVE, MODE_COMBING, MODE_SINGLE_FIELD]),
    extras=st.booleans(),
)
def test_kernel_gives_the_bytes_of_its_numpy_reference(
    seed: int, h: int, w: int, colour: bool, bgr: bool, half: int, chroma_half: int,
    amplitude: float, mode: int, extras: bool,
) -> None:  # fmt: skip
    """Every step at once, taps wider than the line and shifts off the picture included: the
    compiled pass and `analog_pass_reference` write the same picture and output."""
    rng = np.random.default_rng(seed)
    shape = (h, w, 3) if colour else (h, w)
    image = rng.integers(0, 256, shape, dtype=np.uint8)
    previous = rng.integers(0, 256, h * w * (3 if colour else 1), dtype=np.uint8)
    n = h * w
    kwargs: dict[str, object] = {
        "luma_taps": cv2.getGaussianKernel(2 * half + 1, 0.4 + half).ravel().astype(np.float32),
        "chroma_taps": cv2.getGaussianKernel(2 * chroma_half + 1, 0.5 + chroma_half)
        .ravel()
        .astype(np.float32),
        "shift": rng.uniform(-amplitude, amplitude, h).astype(np.float32),
        "line_gain": rng.uniform(0.3, 2.5, h).astype(np.float32),
        "previous": previous if extras else None,
        "mode": mode,
        "src_is_bgr": bgr if colour else False,
    }
    if extras:
        kwargs.update(
            static_gain=rng.uniform(0.5, 1.2, n).astype(np.float32),
            noise=rng.standard_normal(2 * n).astype(np.float32),
            noise_off=int(rng.integers(0, n)),
            sigma=float(rng.uniform(0.0, 9.0)),
            offset=float(rng.uniform(-8.0, 8.0)),
            chroma_noise=rng.integers(-6, 7, 4 * n).astype(np.int16),
            chroma_off=int(rng.integers(0, n)),
        )
    compiled = arguments(image, **kwargs)  # type: ignore[arg-type]
    reference = arguments(image, **kwargs)  # type: ignore[arg-type]
    analog_pass(*compiled)
    analog_pass_reference(*reference)
    assert np.array_equal(compiled[1].picture, reference[1].picture)
    assert np.array_equal(compiled[1].out, reference[1].out)
