"""The pixel-stamped sequence code: exact round trips, and robustness to every noise preset."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from bridge.errors import LinkConfigError
from bridge.frame import decode_jpeg, encode_jpeg
from bridge.noise.config import PRESET_ORDER
from bridge.noise.link import AnalogLink
from bridge.seqcode import (
    SEQ_MODULUS,
    SeqCode,
    SeqCodeLayout,
    crc8,
    decode,
    is_newer,
    stamp,
    unwrap,
)
from bridge.video_tool import road_pattern


def test_crc8_is_crc8_i432_1() -> None:
    # CRC-8/I-432-1 (poly 0x07, init 0, xorout 0x55): published check value for "123456789"
    assert crc8(int.from_bytes(b"123456789", "big"), 72) == 0xA1
    assert crc8(0) == 0x55


@settings(max_examples=60, deadline=None)
@given(seq=st.integers(0, 2**40), gray=st.booleans())
def test_round_trip_clean(seq: int, gray: bool) -> None:
    img = road_pattern(320, 240, 0.1)
    if gray:
        img = np.ascontiguousarray(img[:, :, 0])
    stamp(img, seq)
    assert decode(img) == seq % SEQ_MODULUS


def test_stamp_stays_in_the_sky_band() -> None:
    img = road_pattern(320, 240, 0.0)
    before = img.copy()
    stamp(img, 12345)
    changed_rows = np.nonzero(np.any(img != before, axis=(1, 2)))[0]
    lay = SeqCodeLayout()
    assert changed_rows.min() >= int(lay.y0_frac * 240) - 1
    assert changed_rows.max() <= int(np.ceil(lay.bottom_frac * 240))
    assert changed_rows.max() < 0.4 * 240  # above the horizon of a road camera


@pytest.mark.parametrize("preset", PRESET_ORDER)
@pytest.mark.parametrize("size", [(320, 240), (640, 480)])
def test_survives_every_preset_and_jpeg(preset: str, size: tuple[int, int]) -> None:
    """Sequential frames through the analog link and JPEG, across the 16-bit wrap."""
    w, h = size
    link = AnalogLink.from_seed(preset, 11)
    code = SeqCode()
    n = 80 if w == 320 else 30
    results = []
    for i in range(n):
        seq = (SEQ_MODULUS - n // 2 + i) % SEQ_MODULUS
        img = code.stamp(road_pattern(w, h, i * 0.1), seq)
        noisy, _ = link.apply(img)
        got = code.decode(decode_jpeg(encode_jpeg(noisy, 85)))
        results.append((seq, got))
    wrong = [(s, g) for s, g in results if g is not None and g != s]
    missed = [s for s, g in results if g is None]
    assert not wrong  # a misread is never reported as a number
    limit = 0 if preset in ("clean", "svideo") else n // 50  # <= 2 % unreadable when harsh
    assert len(missed) <= limit, missed


@pytest.mark.parametrize("preset", PRESET_ORDER)
def test_no_code_no_number(preset: str) -> None:
    link = AnalogLink.from_seed(preset, 2)
    code = SeqCode()
    for i in range(25):
        noisy, _ = link.apply(road_pattern(320, 240, i * 0.3))
        assert code.decode(decode_jpeg(encode_jpeg(noisy))) is None
    rng = np.random.default_rng(0)
    for _ in range(25):
        noise = rng.integers(0, 256, size=(240, 320, 3), dtype=np.uint8)
        assert code.decode(noise) is None


def test_combed_frame_reads_the_newer_field() -> None:
    code = SeqCode()
    prev = code.stamp(road_pattern(320, 240, 0.0), 65535)
    cur = code.stamp(road_pattern(320, 240, 0.04), 0)
    combed = cur.copy()
    combed[1::2] = prev[1::2]
    assert code.decode(combed) == 0  # 0 follows 65535
    combed2 = prev.copy()
    combed2[1::2] = cur[1::2]
    assert code.decode(combed2) == 0


def test_serial_arithmetic_and_unwrap() -> None:
    assert is_newer(1, 0) and is_newer(0, 65535) and not is_newer(0, 1)
    assert not is_newer(5, 5)
    assert unwrap(7, None) == 7
    assert unwrap(2, 65534) == 65538
    assert unwrap(65535, 65538) == 65535
    assert unwrap(10, 3 * SEQ_MODULUS + 8) == 3 * SEQ_MODULUS + 10
    assert unwrap(65535, 0) == 0  # the nearest candidate would be -1: clamped, never negative


def test_layout_validation_and_small_images() -> None:
    with pytest.raises(LinkConfigError):
        SeqCodeLayout(rows=5)
    with pytest.raises(LinkConfigError):
        SeqCodeLayout(x0_frac=0.9, x1_frac=0.1)
    with pytest.raises(LinkConfigError):
        SeqCodeLayout(dark_level=200, bright_level=100)
    small = np.zeros((20, 40, 3), np.uint8)
    with pytest.raises(LinkConfigError):
        stamp(small, 1)
    assert decode(small) is None
    assert decode(np.zeros((240, 320, 4), np.uint8)) is None
    assert decode(np.zeros((240, 320), np.float32)) is None


def test_custom_layout_round_trip() -> None:
    lay = SeqCodeLayout(rows=3, y0_frac=0.05, row_height_frac=0.06)
    code = SeqCode(lay)
    img = code.stamp(road_pattern(320, 240, 0.0), 4242)
    assert code.decode(img) == 4242
    assert SeqCode().decode(img) is None  # the default layout does not see it
