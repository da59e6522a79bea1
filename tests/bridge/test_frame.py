"""The frame codec: documented header layout, round trips, and every way a frame can be bad."""

from __future__ import annotations

import struct
import zlib

import cv2
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from bridge.errors import FrameError
from bridge.frame import (
    HEADER_SIZE,
    Frame,
    FrameFlags,
    FrameHeader,
    decode_frame,
    decode_header,
    encode_frame,
    encode_header,
    encode_jpeg,
    jpeg_dimensions,
    peek_seq,
)
from bridge.noise.record import Effect, FieldMode, NoiseRecord
from bridge.video_tool import road_pattern

RECORD = NoiseRecord(
    preset="svideo",
    effects=Effect.NOISE | Effect.LINE_JITTER | Effect.INTERLACE,
    field_mode=FieldMode.COMBING,
    noise_sigma_levels=2.5,
    gain=1.03125,
    offset_levels=-1.5,
    jitter_rms_px=0.25,
    dropout_lines=2,
    tear_row=-1,
)


@pytest.fixture(scope="module")
def image() -> np.ndarray:
    return road_pattern(320, 240, 0.7)


@pytest.fixture(scope="module")
def wire(image: np.ndarray) -> tuple[bytes, bytes]:
    return encode_frame(
        image, seq=1234, sim_time_s=49.36, noise=RECORD, quality=85, send_time_ns=1_700_000_000_123
    )


def test_header_layout_is_the_documented_one(wire: tuple[bytes, bytes]) -> None:
    jpeg, header = wire
    assert len(header) == HEADER_SIZE == 76
    assert header[:4] == b"RLSF" and header[4] == 1 and header[5] == 76
    assert struct.unpack_from("<H", header, 6)[0] == 0  # flags
    assert struct.unpack_from("<Q", header, 8)[0] == 1234
    assert struct.unpack_from("<d", header, 16)[0] == 49.36
    assert struct.unpack_from("<q", header, 24)[0] == 1_700_000_000_123
    assert struct.unpack_from("<HHBB", header, 32) == (320, 240, 3, 85)
    assert struct.unpack_from("<II", header, 40) == (len(jpeg), zlib.crc32(jpeg))
    assert header[48:72] == RECORD.pack()
    assert struct.unpack_from("<I", header, 72)[0] == zlib.crc32(header[:72])
    # noise record layout: preset u8, field u8, effects u16, 4 x f32, u16, i16
    code, fmode, eff, sigma, gain, offset, jitter, drops, tear = struct.unpack(
        "<BBHffffHh", header[48:72]
    )
    assert (code, fmode, eff) == (1, 1, int(RECORD.effects))
    assert (sigma, gain, offset, jitter, drops, tear) == (2.5, 1.03125, -1.5, 0.25, 2, -1)


def test_round_trip_colour(image: np.ndarray, wire: tuple[bytes, bytes]) -> None:
    jpeg, header = wire
    frame = decode_frame(jpeg, header, recv_time_ns=1_700_000_001_123)
    assert isinstance(frame, Frame)
    h = frame.header
    assert (h.seq, h.sim_time_s, h.send_time_ns) == (1234, 49.36, 1_700_000_000_123)
    assert (h.width, h.height, h.channels, h.quality) == (320, 240, 3, 85)
    assert h.noise == RECORD
    assert frame.jpeg == jpeg
    assert frame.latency_s == pytest.approx(1e-6)
    assert frame.image.shape == image.shape and frame.image.dtype == np.uint8
    # JPEG is lossy, but at quality 85 the picture is the same picture
    assert np.abs(frame.image.astype(int) - image.astype(int)).mean() < 4.0


def test_colour_frame_decoded_to_luma_on_request(
    image: np.ndarray, wire: tuple[bytes, bytes]
) -> None:
    jpeg, header = wire
    frame = decode_frame(jpeg, header, gray=True)
    assert (
        frame.image.shape == (240, 320) and frame.header.channels == 3
    )  # the header says what was sent
    colour = decode_frame(jpeg, header).image
    luma = cv2.cvtColor(colour, cv2.COLOR_BGR2GRAY).astype(int)
    assert (
        np.abs(frame.image.astype(int) - luma).max() <= 2
    )  # the JPEG's own Y plane, not a recolouring
    with pytest.raises(FrameError):
        decode_frame(jpeg[: len(jpeg) // 2], header, gray=True)


def test_round_trip_gray_and_flags() -> None:
    gray = road_pattern(160, 120, 0.0)[:, :, 1].copy()
    jpeg, header = encode_frame(
        gray, seq=0, sim_time_s=0.0, flags=FrameFlags.SEQ_STAMPED | FrameFlags.SYNTHETIC
    )
    frame = decode_frame(jpeg, header)
    assert frame.image.shape == (120, 160)
    assert frame.header.channels == 1
    assert frame.header.flags == FrameFlags.SEQ_STAMPED | FrameFlags.SYNTHETIC
    assert frame.header.synthetic
    assert frame.header.noise == NoiseRecord()


def test_header_bytes_round_trip(wire: tuple[bytes, bytes]) -> None:
    jpeg, header = wire
    parsed, length, crc = decode_header(header)
    assert (length, crc) == (len(jpeg), zlib.crc32(jpeg))
    assert encode_header(parsed, jpeg) == header


def test_peek_seq(wire: tuple[bytes, bytes]) -> None:
    _, header = wire
    assert peek_seq(header) == 1234
    assert peek_seq(None) is None
    assert peek_seq(b"") is None
    assert peek_seq(header[:-1]) is None
    flipped = bytearray(header)
    flipped[9] ^= 0x01
    assert peek_seq(bytes(flipped)) is None  # header CRC catches it


def _with_header(jpeg: bytes, **changes: object) -> bytes:
    base = dict(
        seq=7, sim_time_s=0.28, send_time_ns=1, width=320, height=240, channels=3, noise=RECORD
    )
    base.update(changes)
    return encode_header(FrameHeader(**base), jpeg)  # type: ignore[arg-type]


def _flip(data: bytes, index: int) -> bytes:
    out = bytearray(data)
    out[index] ^= 0x40
    return bytes(out)


@pytest.mark.parametrize(
    ("case", "make"),
    [
        ("no header", lambda j, h: (j, b"")),
        ("header truncated", lambda j, h: (j, h[:40])),
        ("header too long", lambda j, h: (j, h + b"\0")),
        ("bad magic", lambda j, h: (j, b"XXXX" + h[4:])),
        ("future version", lambda j, h: (j, h[:4] + b"\x02" + h[5:])),
        ("header bit flip", lambda j, h: (j, _flip(h, 20))),
        ("header crc flip", lambda j, h: (j, _flip(h, 74))),
        ("payload bit flip", lambda j, h: (_flip(j, len(j) // 2), h)),
        ("payload truncated", lambda j, h: (j[: len(j) // 2], h)),
        ("payload empty", lambda j, h: (b"", h)),
        ("payload not jpeg", lambda j, h: (b"\x89PNG" + j[4:], _with_header(b"\x89PNG" + j[4:]))),
        ("jpeg cut, header recomputed", lambda j, h: (j[:-200], _with_header(j[:-200]))),
        ("size disagrees", lambda j, h: (j, _with_header(j, width=321))),
        ("height disagrees", lambda j, h: (j, _with_header(j, height=200))),
    ],
)
def test_bad_frames_raise_frame_error(wire: tuple[bytes, bytes], case: str, make) -> None:  # type: ignore[no-untyped-def]
    jpeg, header = wire
    bad_jpeg, bad_header = make(jpeg, header)
    with pytest.raises(FrameError):
        decode_frame(bad_jpeg, bad_header)


def test_header_field_validation(wire: tuple[bytes, bytes]) -> None:
    jpeg, header = wire
    body = bytearray(header[:72])

    def resealed(b: bytearray) -> bytes:
        return bytes(b) + struct.pack("<I", zlib.crc32(bytes(b)))

    for offset, fmt, value in [
        (6, "<H", 0x8000),  # unknown flag bit
        (36, "<B", 2),  # channels
        (37, "<B", 101),  # quality
        (38, "<H", 1),  # reserved
        (32, "<H", 0),  # width 0
        (48, "<B", 77),  # unknown preset code
        (49, "<B", 9),  # unknown field mode
        (16, "<d", float("nan")),  # sim time
    ]:
        b = bytearray(body)
        struct.pack_into(fmt, b, offset, value)
        with pytest.raises(FrameError):
            decode_frame(jpeg, resealed(b))


@pytest.mark.parametrize(
    "bad",
    [
        np.zeros((10, 10), np.float32),
        np.zeros((10, 10, 4), np.uint8),
        np.zeros((10,), np.uint8),
        np.zeros((0, 10), np.uint8),
    ],
)
def test_encoder_rejects_non_images(bad: np.ndarray) -> None:
    with pytest.raises(FrameError):
        encode_frame(bad, seq=0, sim_time_s=0.0)


def test_encoder_rejects_bad_fields(image: np.ndarray) -> None:
    with pytest.raises(FrameError):
        encode_frame(image, seq=-1, sim_time_s=0.0)
    with pytest.raises(FrameError):
        encode_frame(image, seq=0, sim_time_s=float("inf"))
    with pytest.raises(FrameError):
        encode_frame(image, seq=0, sim_time_s=0.0, quality=0)


# ------------------------------------------------------------------------------ fuzzing
def _decode_or_error(jpeg: bytes, header: bytes) -> Frame | None:
    try:
        frame = decode_frame(jpeg, header)
    except FrameError:
        return None
    # anything accepted is a complete, self-consistent frame
    assert frame.image.dtype == np.uint8
    assert frame.image.shape == frame.header.shape
    return frame


@settings(max_examples=300, deadline=None)
@given(header=st.binary(max_size=120), payload=st.binary(max_size=400))
def test_fuzz_random_bytes_never_crash(header: bytes, payload: bytes) -> None:
    assert _decode_or_error(payload, header) is None


@st.composite
def _mutations(draw: st.DrawFn, data: bytes) -> bytes:
    out = bytearray(data)
    for _ in range(draw(st.integers(1, 8))):
        kind = draw(st.sampled_from(["flip", "set", "cut", "insert", "delete"]))
        if not out:
            break
        i = draw(st.integers(0, len(out) - 1))
        if kind == "flip":
            out[i] ^= 1 << draw(st.integers(0, 7))
        elif kind == "set":
            out[i] = draw(st.integers(0, 255))
        elif kind == "cut":
            del out[i:]
        elif kind == "insert":
            out[i:i] = draw(st.binary(min_size=1, max_size=8))
        else:
            del out[i : i + draw(st.integers(1, 16))]
    return bytes(out)


_SMALL = road_pattern(64, 48, 0.3)
_SMALL_JPEG, _SMALL_HEADER = encode_frame(_SMALL, seq=99, sim_time_s=3.96, noise=RECORD)


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(data=st.data())
def test_fuzz_mutated_wire_frames(data: st.DataObject) -> None:
    """Mutating the header or the payload: always FrameError (the CRCs catch it)."""
    which = data.draw(st.sampled_from(["header", "payload", "both"]))
    header = data.draw(_mutations(_SMALL_HEADER)) if which != "payload" else _SMALL_HEADER
    payload = data.draw(_mutations(_SMALL_JPEG)) if which != "header" else _SMALL_JPEG
    frame = _decode_or_error(payload, header)
    if frame is not None:  # only possible if the mutations cancelled out
        assert payload == _SMALL_JPEG and frame.header.seq == 99


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(data=st.data())
def test_fuzz_corrupt_jpeg_behind_a_valid_header(data: st.DataObject) -> None:
    """The JPEG decoder itself on damaged streams (header CRCs recomputed to let them through)."""
    payload = data.draw(_mutations(_SMALL_JPEG))
    header = _with_header(payload, width=64, height=48)
    frame = _decode_or_error(payload, header)
    if frame is not None:
        assert frame.image.shape == (48, 64, 3)


@settings(max_examples=500, deadline=None)
@given(raw=st.binary(min_size=24, max_size=24))
def test_fuzz_noise_record(raw: bytes) -> None:
    try:
        record = NoiseRecord.unpack(raw)
    except FrameError:
        return
    assert record.pack() == raw  # whatever is accepted round-trips bit for bit


def _sof_at(jpeg: bytes) -> int:
    """Byte offset of the first start-of-frame marker (FF C0 / FF C2) of an OpenCV JPEG."""
    for marker in (b"\xff\xc0", b"\xff\xc2"):
        at = jpeg.find(marker)
        if at >= 0:
            return at
    raise AssertionError("no SOF marker")


def _declaring(jpeg: bytes, width: int, height: int) -> bytes:
    """The same JPEG with its start-of-frame segment declaring another size."""
    at = _sof_at(jpeg)
    forged = bytearray(jpeg)
    forged[at + 5 : at + 9] = struct.pack(">HH", height, width)
    return bytes(forged)


def test_jpeg_dimensions_reads_the_start_of_frame_without_decoding() -> None:
    bgr = encode_jpeg(np.full((240, 320, 3), 90, np.uint8))
    gray = encode_jpeg(np.full((48, 64), 90, np.uint8))
    assert jpeg_dimensions(bgr) == (320, 240, 3)
    assert jpeg_dimensions(gray) == (64, 48, 1)
    with pytest.raises(FrameError, match="no SOI"):
        jpeg_dimensions(b"GIF89a......")
    with pytest.raises(FrameError, match="runs past the end"):
        jpeg_dimensions(bgr[: _sof_at(bgr) + 6])
    with pytest.raises(FrameError, match="more than the 100-pixel budget"):
        jpeg_dimensions(gray, max_pixels=100)


def test_a_jpeg_declaring_a_huge_picture_is_refused_before_decoding(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    jpeg = encode_jpeg(np.full((240, 320, 3), 90, np.uint8))

    def no_decode(*_: object) -> None:
        raise AssertionError("the frame was decoded")

    monkeypatch.setattr(cv2, "imdecode", no_decode)
    # consistent with a header at the header's largest size: over the pixel budget
    huge = _declaring(jpeg, 8192, 8192)
    with pytest.raises(FrameError, match="more than the 8,294,400-pixel budget"):
        decode_frame(huge, _with_header(huge, width=8192, height=8192))
    # a size the header does not say
    other = _declaring(jpeg, 640, 480)
    with pytest.raises(FrameError, match="JPEG declares 640x480x3, header says 320x240x3"):
        decode_frame(other, _with_header(other))
    with pytest.raises(FrameError, match="JPEG declares 320x240x3, header says 320x240x1"):
        decode_frame(jpeg, _with_header(jpeg, channels=1))
