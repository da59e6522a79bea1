"""The video frame codec: JPEG payload plus a fixed, versioned binary header.

Wire contract (zenoh key ``rlsteer/<vehicle-id>/camera/jpeg``): the sample *payload* is the JPEG
file bytes; the sample *attachment* is the header below. The same two byte strings are what the
recorder stores, so a recording replays exactly what went over the wire.

Header, version 1: 76 bytes, little-endian::

    offset size type  field
     0      4  4s    magic b"RLSF"
     4      1  u8    version (1)
     5      1  u8    header length in bytes (76); a reader rejects other lengths for version 1
     6      2  u16   flags: bit0 SYNTHETIC (header made up by an analog source), bit1
                     SEQ_FROM_PIXELS (seq read back from the stamped pixel code), bit2 SEQ_STAMPED
                     (the sender stamped seq into the pixels, see bridge.seqcode)
     8      8  u64   seq: frame sequence number, +1 per frame of one publisher run
    16      8  f64   sim_time_s: simulation time of the rendered frame [s]
    24      8  i64   send_time_ns: sender wall clock (time.time_ns) when the frame was encoded [ns]
    32      2  u16   width [px]
    34      2  u16   height [px]
    36      1  u8    channels: 1 (gray) or 3 (BGR)
    37      1  u8    JPEG quality used (1..100, 0 = unknown)
    38      2  u16   reserved, 0
    40      4  u32   payload length in bytes
    44      4  u32   payload CRC-32 (zlib.crc32)
    48     24        noise record (bridge.noise.NoiseRecord.pack)
    72      4  u32   header CRC-32 over bytes 0..71

Why the CRCs: a JPEG decoder fills a truncated or bit-flipped stream with grey and reports
success, so without a checksum a damaged frame would reach perception as a valid picture.
Decoding checks every field and raises `FrameError` — one type callers count — for anything
truncated, corrupt or inconsistent; it never returns a half-valid frame.
"""

from __future__ import annotations

import enum
import math
import struct
import time
import zlib
from dataclasses import dataclass, field

import cv2
import numpy as np

from bridge.errors import FrameError
from bridge.noise.record import NoiseRecord

MAGIC = b"RLSF"
VERSION = 1
_FIXED = struct.Struct("<4sBBHQdqHHBBHII")
_CRC = struct.Struct("<I")
HEADER_SIZE = _FIXED.size + NoiseRecord.SIZE + _CRC.size
assert HEADER_SIZE == 76

MAX_SIDE_PX = 8192
"""Largest accepted width or height: anything bigger in a header is corruption."""

MAX_PIXELS = 3840 * 2160
"""Pixel budget of one decoded frame (4K UHD): a JPEG that declares more is refused before any
decoding, so a crafted frame costs microseconds, not gigabytes."""

DEFAULT_QUALITY = 85


class FrameFlags(enum.IntFlag):
    NONE = 0
    SYNTHETIC = 1 << 0
    SEQ_FROM_PIXELS = 1 << 1
    SEQ_STAMPED = 1 << 2


_KNOWN_FLAGS = int(FrameFlags.SYNTHETIC | FrameFlags.SEQ_FROM_PIXELS | FrameFlags.SEQ_STAMPED)


@dataclass(frozen=True)
class FrameHeader:
    """What travels with every frame. ``send_time_ns`` is wall-clock (comparable across processes
    of one host, and across hosts with synchronised clocks)."""

    seq: int
    sim_time_s: float
    send_time_ns: int
    width: int
    height: int
    channels: int
    noise: NoiseRecord = field(default_factory=NoiseRecord)
    flags: FrameFlags = FrameFlags.NONE
    quality: int = 0

    @property
    def shape(self) -> tuple[int, ...]:
        """The numpy shape of the image this header describes."""
        if self.channels == 1:
            return (self.height, self.width)
        return (self.height, self.width, self.channels)

    @property
    def synthetic(self) -> bool:
        return bool(self.flags & FrameFlags.SYNTHETIC)


@dataclass(frozen=True, eq=False)
class Frame:
    """One decoded frame: the header, the image, the JPEG it came from, when it arrived."""

    header: FrameHeader
    image: np.ndarray
    jpeg: bytes | None
    recv_time_ns: int

    @property
    def seq(self) -> int:
        return self.header.seq

    @property
    def latency_s(self) -> float:
        """Arrival minus send time [s] (the link latency, excluding decoding)."""
        return (self.recv_time_ns - self.header.send_time_ns) * 1e-9


def _check_image(image: np.ndarray) -> int:
    if not isinstance(image, np.ndarray) or image.dtype != np.uint8:
        raise FrameError("frame image must be a uint8 numpy array")
    if image.ndim == 2:
        channels = 1
    elif image.ndim == 3 and image.shape[2] == 3:
        channels = 3
    else:
        raise FrameError(f"frame image must be HxW or HxWx3, got shape {image.shape}")
    h, w = image.shape[:2]
    if not (1 <= h <= MAX_SIDE_PX and 1 <= w <= MAX_SIDE_PX):
        raise FrameError(f"frame image {w}x{h} is outside 1..{MAX_SIDE_PX}")
    return channels


def encode_header(header: FrameHeader, jpeg: bytes) -> bytes:
    """The 76-byte header for ``jpeg`` (its length and CRC are taken from the bytes)."""
    if not (0 <= header.seq < 2**64):
        raise FrameError(f"seq {header.seq} out of range")
    if header.channels not in (1, 3):
        raise FrameError(f"channels must be 1 or 3, got {header.channels}")
    if not (1 <= header.width <= MAX_SIDE_PX and 1 <= header.height <= MAX_SIDE_PX):
        raise FrameError(f"size {header.width}x{header.height} outside 1..{MAX_SIDE_PX}")
    if not math.isfinite(header.sim_time_s):
        raise FrameError("sim_time_s must be finite")
    if not (0 <= header.quality <= 100):
        raise FrameError(f"quality {header.quality} outside 0..100")
    try:
        fixed = _FIXED.pack(
            MAGIC,
            VERSION,
            HEADER_SIZE,
            int(header.flags),
            header.seq,
            header.sim_time_s,
            header.send_time_ns,
            header.width,
            header.height,
            header.channels,
            header.quality,
            0,
            len(jpeg),
            zlib.crc32(jpeg),
        )
    except struct.error as exc:
        raise FrameError(f"frame header cannot be packed: {exc}") from exc
    body = fixed + header.noise.pack()
    return body + _CRC.pack(zlib.crc32(body))


def decode_header(data: bytes | bytearray | memoryview) -> tuple[FrameHeader, int, int]:
    """Parse and validate a header; returns ``(header, payload_len, payload_crc)``."""
    if data is None:
        raise FrameError("frame has no header")
    raw = bytes(data)
    if len(raw) < 6:
        raise FrameError(f"frame header truncated: {len(raw)} bytes")
    if raw[:4] != MAGIC:
        raise FrameError("frame header: bad magic")
    version, length = raw[4], raw[5]
    if version != VERSION:
        raise FrameError(f"frame header: unsupported version {version}")
    if length != HEADER_SIZE or len(raw) != HEADER_SIZE:
        raise FrameError(
            f"frame header: expected {HEADER_SIZE} bytes, header says {length}, got {len(raw)}"
        )
    (crc,) = _CRC.unpack_from(raw, HEADER_SIZE - _CRC.size)
    if zlib.crc32(raw[: HEADER_SIZE - _CRC.size]) != crc:
        raise FrameError("frame header: CRC mismatch")
    (_, _, _, flags, seq, sim_time_s, send_ns, width, height, channels, quality, reserved,
     payload_len, payload_crc) = _FIXED.unpack_from(raw, 0)  # fmt: skip
    if flags & ~_KNOWN_FLAGS:
        raise FrameError(f"frame header: unknown flag bits 0x{flags:04x}")
    if reserved != 0:
        raise FrameError("frame header: reserved field is not zero")
    if not math.isfinite(sim_time_s):
        raise FrameError("frame header: sim_time_s is not finite")
    if channels not in (1, 3):
        raise FrameError(f"frame header: channels {channels} not 1 or 3")
    if not (1 <= width <= MAX_SIDE_PX and 1 <= height <= MAX_SIDE_PX):
        raise FrameError(f"frame header: size {width}x{height} outside 1..{MAX_SIDE_PX}")
    if quality > 100:
        raise FrameError(f"frame header: quality {quality} > 100")
    noise = NoiseRecord.unpack(raw[_FIXED.size : _FIXED.size + NoiseRecord.SIZE])
    header = FrameHeader(
        seq=seq,
        sim_time_s=sim_time_s,
        send_time_ns=send_ns,
        width=width,
        height=height,
        channels=channels,
        noise=noise,
        flags=FrameFlags(flags),
        quality=quality,
    )
    return header, payload_len, payload_crc


def peek_seq(header: bytes | bytearray | memoryview | None) -> int | None:
    """The sequence number of a header, or None if it is not a well-formed header.

    Cheap enough for a receive callback: checks magic, version, length and header CRC only.
    """
    if header is None or len(header) != HEADER_SIZE:
        return None
    raw = bytes(header)
    if raw[:4] != MAGIC or raw[4] != VERSION or raw[5] != HEADER_SIZE:
        return None
    (crc,) = _CRC.unpack_from(raw, HEADER_SIZE - _CRC.size)
    if zlib.crc32(raw[: HEADER_SIZE - _CRC.size]) != crc:
        return None
    return int(struct.unpack_from("<Q", raw, 8)[0])


def encode_jpeg(image: np.ndarray, quality: int = DEFAULT_QUALITY) -> bytes:
    """JPEG bytes of a uint8 gray or BGR image."""
    _check_image(image)
    if not (1 <= quality <= 100):
        raise FrameError(f"JPEG quality {quality} outside 1..100")
    ok, buf = cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, int(quality)])
    if not ok:
        raise FrameError("JPEG encoding failed")
    return buf.tobytes()


def encode_frame(
    image: np.ndarray,
    *,
    seq: int,
    sim_time_s: float,
    noise: NoiseRecord | None = None,
    quality: int = DEFAULT_QUALITY,
    send_time_ns: int | None = None,
    flags: FrameFlags = FrameFlags.NONE,
) -> tuple[bytes, bytes]:
    """JPEG-encode ``image`` and build its header; returns ``(jpeg, header_bytes)``.

    ``send_time_ns`` defaults to the wall clock after encoding, so the measured latency is the
    link's, not the encoder's.
    """
    channels = _check_image(image)
    jpeg = encode_jpeg(image, quality)
    h, w = image.shape[:2]
    header = FrameHeader(
        seq=seq,
        sim_time_s=float(sim_time_s),
        send_time_ns=time.time_ns() if send_time_ns is None else int(send_time_ns),
        width=w,
        height=h,
        channels=channels,
        noise=noise if noise is not None else NoiseRecord(),
        flags=flags,
        quality=quality,
    )
    return jpeg, encode_header(header, jpeg)


def decode_frame(
    jpeg: bytes | bytearray | memoryview,
    header: bytes | bytearray | memoryview,
    *,
    recv_time_ns: int | None = None,
    gray: bool = False,
) -> Frame:
    """Validate header and payload and decode the JPEG; `FrameError` on anything wrong.

    ``gray=True`` decodes a colour frame straight to its luma (H x W), about twice as fast as
    decoding BGR and converting: for a System-PC whose perception reads only luma. The header
    keeps saying what was sent.
    """
    if recv_time_ns is None:
        recv_time_ns = time.time_ns()
    hdr, payload_len, payload_crc = decode_header(header)
    if jpeg is None:
        raise FrameError("frame has no payload")
    payload = bytes(jpeg)
    if len(payload) != payload_len:
        raise FrameError(f"payload is {len(payload)} bytes, header says {payload_len}")
    if zlib.crc32(payload) != payload_crc:
        raise FrameError("payload CRC mismatch")
    _check_jpeg_ends(payload)
    width, height, components = jpeg_dimensions(payload)
    if (width, height, components) != (hdr.width, hdr.height, hdr.channels):
        raise FrameError(
            f"JPEG declares {width}x{height}x{components}, header says"
            f" {hdr.width}x{hdr.height}x{hdr.channels}"
        )
    image = _imdecode(payload, 1 if gray else hdr.channels)
    if image.shape != (hdr.shape[:2] if gray else hdr.shape):
        raise FrameError(f"JPEG is {image.shape}, header says {hdr.shape}")
    return Frame(header=hdr, image=image, jpeg=payload, recv_time_ns=int(recv_time_ns))


_SOF_MARKERS = frozenset(range(0xC0, 0xD0)) - {0xC4, 0xC8, 0xCC}
"""Start-of-frame markers (baseline, progressive, lossless, arithmetic); C4/C8/CC are others."""
_STANDALONE_MARKERS = frozenset(range(0xD0, 0xD8)) | {0x01}
"""Markers without a length field (restart markers, TEM)."""


def jpeg_dimensions(payload: bytes, max_pixels: int = MAX_PIXELS) -> tuple[int, int, int]:
    """(width, height, components) that a JPEG's start-of-frame segment declares, read from the
    markers without decoding; `FrameError` if there is none before the scan, if a segment runs
    past the end, or if the picture would exceed ``max_pixels``."""
    if len(payload) < 4 or payload[:2] != b"\xff\xd8":
        raise FrameError("payload is not a JPEG (no SOI marker)")
    pos = 2
    end = len(payload)
    while pos + 4 <= end:
        if payload[pos] != 0xFF:
            raise FrameError(f"JPEG: no marker at byte {pos}")
        marker = payload[pos + 1]
        if marker == 0xFF:  # fill byte
            pos += 1
            continue
        if marker in _STANDALONE_MARKERS:
            pos += 2
            continue
        length = (payload[pos + 2] << 8) | payload[pos + 3]
        if length < 2 or pos + 2 + length > end:
            raise FrameError(f"JPEG: segment 0x{marker:02X} at byte {pos} runs past the end")
        if marker in _SOF_MARKERS:
            if length < 8:
                raise FrameError("JPEG: start-of-frame segment too short")
            height = (payload[pos + 5] << 8) | payload[pos + 6]
            width = (payload[pos + 7] << 8) | payload[pos + 8]
            components = payload[pos + 9]
            if width < 1 or height < 1 or components not in (1, 3):
                raise FrameError(f"JPEG declares {width}x{height} with {components} components")
            if width * height > max_pixels:
                raise FrameError(
                    f"JPEG declares {width}x{height}, more than the {max_pixels:,}-pixel budget"
                )
            return width, height, components
        if marker == 0xDA:  # start of scan before any frame header
            break
        pos += 2 + length
    raise FrameError("JPEG has no start-of-frame segment")


def decode_jpeg(payload: bytes, channels: int = 3, max_pixels: int = MAX_PIXELS) -> np.ndarray:
    """Decode JPEG bytes to a uint8 image with ``channels`` (1 or 3); `FrameError` if not a JPEG
    or if it declares more than ``max_pixels`` (checked before decoding)."""
    _check_jpeg_ends(payload)
    jpeg_dimensions(payload, max_pixels)
    return _imdecode(payload, channels)


def _check_jpeg_ends(payload: bytes) -> None:
    if len(payload) < 4 or payload[:2] != b"\xff\xd8" or payload[-2:] != b"\xff\xd9":
        raise FrameError("payload is not a complete JPEG (SOI/EOI markers missing)")


def _imdecode(payload: bytes, channels: int) -> np.ndarray:
    """OpenCV's decode of a JPEG whose size was checked already."""
    flag = cv2.IMREAD_GRAYSCALE if channels == 1 else cv2.IMREAD_COLOR
    try:
        image = cv2.imdecode(np.frombuffer(payload, dtype=np.uint8), flag)
    except cv2.error as exc:
        raise FrameError(f"JPEG decoding failed: {exc}") from exc
    if image is None:
        raise FrameError("JPEG decoding failed")
    return image


__all__ = [
    "DEFAULT_QUALITY",
    "HEADER_SIZE",
    "MAX_PIXELS",
    "MAGIC",
    "VERSION",
    "Frame",
    "FrameFlags",
    "FrameHeader",
    "decode_frame",
    "decode_header",
    "decode_jpeg",
    "jpeg_dimensions",
    "encode_frame",
    "encode_header",
    "encode_jpeg",
    "peek_seq",
]
