"""Wire recordings: what arrived on the links, byte for byte, for offline deterministic re-runs.

The format is append-only and survives a crash mid-write: every record is self-delimiting and
checksummed, so a file cut off anywhere keeps every complete record readable and the cut is
reported (``Player.truncated``), and a damaged record in the middle is skipped, counted
(``Player.damaged``) and reading resynchronises on the next record.

File layout, version 1, little-endian::

    file header, 16 bytes
      0  12  magic b"\\x89RLSTEER-REC" (the high-bit first byte catches 7-bit/text mangling)
     12   2  u16 format version (1)
     14   2  u16 reserved (0)

    record, 28-byte fixed part + header + payload
      0   4  sync b"RREC"
      4   1  u8  kind: 1 video frame (header = bridge.frame header, payload = JPEG bytes),
                       2 telemetry (header empty, payload = UTF-8 JSON object);
                       16..255 free for other wire traffic (e.g. CAN frames) of other modules
      5   3  reserved (0)
      8   8  i64 receive time, wall clock [ns]
     16   4  u32 header length
     20   4  u32 payload length
     24   4  u32 CRC-32 of bytes 0..23, the header and the payload
     28      header bytes, then payload bytes

A file that does not start with the magic is refused with `RecordingError` ("not an rlsteer
recording"), so a foreign file is never half-read as frames.
"""

from __future__ import annotations

import json
import mmap
import os
import struct
import time
import zlib
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from bridge.errors import RecordingError
from bridge.frame import Frame, encode_header, encode_jpeg

MAGIC = b"\x89RLSTEER-REC"
VERSION = 1
_FILE_HEADER = struct.Struct("<12sHH")
FILE_HEADER_SIZE = _FILE_HEADER.size  # 16
SYNC = b"RREC"
_RECORD = struct.Struct("<4sB3xqIII")
RECORD_FIXED_SIZE = _RECORD.size  # 28

KIND_VIDEO = 1
KIND_TELEMETRY = 2

MAX_HEADER_BYTES = 4096
MAX_PAYLOAD_BYTES = 64 * 1024 * 1024

SUFFIX = ".rlsrec"


def is_recording(path: str | Path) -> bool:
    """True when ``path`` is a file that starts with the recording magic."""
    try:
        with open(path, "rb") as fh:
            return fh.read(len(MAGIC)) == MAGIC
    except OSError:
        return False


@dataclass(frozen=True)
class Record:
    """One recorded arrival."""

    kind: int
    recv_time_ns: int
    header: bytes
    payload: bytes
    offset: int  # byte offset of the record in the file

    def telemetry(self) -> dict[str, Any]:
        """The payload of a telemetry record as a dict."""
        if self.kind != KIND_TELEMETRY:
            raise RecordingError(f"record at {self.offset} is kind {self.kind}, not telemetry")
        try:
            data = json.loads(self.payload.decode("utf-8"))
        except (UnicodeDecodeError, ValueError) as exc:
            raise RecordingError(f"telemetry record at {self.offset} is not JSON: {exc}") from exc
        if not isinstance(data, dict):
            raise RecordingError(f"telemetry record at {self.offset} is not a JSON object")
        return data


def _record_crc(fixed_without_crc: bytes, header: bytes, payload: bytes) -> int:
    return zlib.crc32(payload, zlib.crc32(header, zlib.crc32(fixed_without_crc)))


class Recorder:
    """Appends records to a recording file.

    ``append=False`` (default) refuses to touch an existing non-empty file, so a recording is
    never overwritten by accident; ``append=True`` continues an existing recording after checking
    that it is one. Each record is flushed to the OS as it is written, so a crash of the process
    loses at most the record being written.
    """

    def __init__(self, path: str | Path, *, append: bool = False) -> None:
        self.path = Path(path)
        self.records = 0
        self.bytes_written = 0
        self._closed = False
        exists = self.path.exists() and self.path.stat().st_size > 0
        if exists and not append:
            raise RecordingError(f"{self.path}: exists (use append to continue it)")
        try:
            if exists:
                _read_file_header(self.path)
                self._fh = open(self.path, "ab")  # noqa: SIM115 - held for the recorder's life
            else:
                self._fh = open(self.path, "wb")  # noqa: SIM115 - held for the recorder's life
                self._fh.write(_FILE_HEADER.pack(MAGIC, VERSION, 0))
                self._fh.flush()
        except OSError as exc:
            raise RecordingError(f"{self.path}: cannot open for writing: {exc}") from exc

    def write(
        self, kind: int, header: bytes, payload: bytes, recv_time_ns: int | None = None
    ) -> None:
        """Append one record of ``kind`` (see the module docstring for the kinds)."""
        if self._closed:
            raise RecordingError(f"{self.path}: recorder is closed")
        if not 1 <= kind <= 255:
            raise RecordingError(f"record kind {kind} outside 1..255")
        if len(header) > MAX_HEADER_BYTES or len(payload) > MAX_PAYLOAD_BYTES:
            raise RecordingError("record header or payload too large")
        t = time.time_ns() if recv_time_ns is None else int(recv_time_ns)
        head = struct.pack("<4sB3xqII", SYNC, kind, t, len(header), len(payload))
        crc = _record_crc(head, header, payload)
        data = b"".join((head, struct.pack("<I", crc), header, payload))
        try:
            self._fh.write(data)
            self._fh.flush()
        except OSError as exc:
            raise RecordingError(f"{self.path}: write failed: {exc}") from exc
        self.records += 1
        self.bytes_written += len(data)

    def write_video(self, jpeg: bytes, header: bytes, recv_time_ns: int | None = None) -> None:
        """Record one camera frame exactly as it came over the wire."""
        self.write(KIND_VIDEO, header, jpeg, recv_time_ns)

    def write_frame(self, frame: Frame) -> None:
        """Record a decoded frame (its JPEG, or the image JPEG-encoded when it has none)."""
        jpeg = frame.jpeg if frame.jpeg is not None else encode_jpeg(frame.image)
        self.write_video(jpeg, encode_header(frame.header, jpeg), frame.recv_time_ns)

    def write_telemetry(self, data: dict[str, Any], recv_time_ns: int | None = None) -> None:
        payload = json.dumps(data, separators=(",", ":"), allow_nan=False).encode("utf-8")
        self.write(KIND_TELEMETRY, b"", payload, recv_time_ns)

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        self._fh.close()

    def __enter__(self) -> Recorder:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _read_file_header(path: Path) -> int:
    try:
        with open(path, "rb") as fh:
            head = fh.read(FILE_HEADER_SIZE)
    except OSError as exc:
        raise RecordingError(f"{path}: cannot read: {exc}") from exc
    if len(head) < len(MAGIC) or head[: len(MAGIC)] != MAGIC:
        raise RecordingError(f"{path}: not an rlsteer recording (bad magic)")
    if len(head) < FILE_HEADER_SIZE:
        raise RecordingError(f"{path}: recording file header truncated")
    _, version, _ = _FILE_HEADER.unpack(head)
    if version != VERSION:
        raise RecordingError(f"{path}: unsupported recording version {version}")
    return version


class Player:
    """Reads a recording record by record (memory-mapped: large files are fine).

    After iterating, ``truncated`` tells whether the file ended inside a record (its byte offset
    in ``truncated_at``) and ``damaged`` how many damaged stretches were skipped.
    """

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        if self.path.is_dir():
            raise RecordingError(f"{self.path}: is a folder, not a recording file")
        if not self.path.is_file():
            raise RecordingError(f"{self.path}: no such recording")
        _read_file_header(self.path)
        self.truncated = False
        self.truncated_at: int | None = None
        self.damaged = 0
        self.records = 0
        self._fh = open(self.path, "rb")  # noqa: SIM115 - held for the player's life
        size = os.fstat(self._fh.fileno()).st_size
        self._mm: mmap.mmap | None = (
            mmap.mmap(self._fh.fileno(), 0, access=mmap.ACCESS_READ) if size else None
        )
        self._size = size
        self._pos = FILE_HEADER_SIZE
        self._in_damage = False
        self._closed = False

    def __iter__(self) -> Iterator[Record]:
        while True:
            rec = self.next_record()
            if rec is None:
                return
            yield rec

    def next_record(self) -> Record | None:
        """The next intact record, or None at the end of the file."""
        mm = self._mm
        if mm is None or self._closed:
            return None
        while self._pos < self._size:
            pos = self._pos
            if self._size - pos < RECORD_FIXED_SIZE:
                self._fail(pos, beyond_eof=True)
                continue
            sync, kind, t, hlen, plen, crc = _RECORD.unpack_from(mm, pos)
            if sync != SYNC or hlen > MAX_HEADER_BYTES or plen > MAX_PAYLOAD_BYTES:
                self._fail(pos, beyond_eof=False)
                continue
            end = pos + RECORD_FIXED_SIZE + hlen + plen
            if end > self._size:
                # The tail was cut off, or the length field is damaged: whether another record
                # follows tells the two apart (see _fail).
                self._fail(pos, beyond_eof=True)
                continue
            header = bytes(mm[pos + RECORD_FIXED_SIZE : pos + RECORD_FIXED_SIZE + hlen])
            payload = bytes(mm[pos + RECORD_FIXED_SIZE + hlen : end])
            if _record_crc(bytes(mm[pos : pos + 24]), header, payload) != crc:
                self._fail(pos, beyond_eof=False)
                continue
            self._pos = end
            self._in_damage = False
            self.records += 1
            return Record(kind, t, header, payload, pos)
        return None

    def _fail(self, pos: int, *, beyond_eof: bool) -> None:
        """Handle a bad record at ``pos``: skip to the next sync marker, or end the file.

        A record that runs past the end of the file with no sync marker after it is the cut-off
        tail (``truncated``); anything else is a damaged stretch, counted once however many
        false starts it contains.
        """
        assert self._mm is not None
        nxt = self._mm.find(SYNC, pos + 1)
        if nxt == -1 and beyond_eof and not self._in_damage:
            self.truncated = True
            self.truncated_at = pos
        elif not self._in_damage:
            self.damaged += 1
        self._in_damage = nxt != -1
        self._pos = self._size if nxt == -1 else nxt

    def rewind(self) -> None:
        """Start again from the first record (counters restart too)."""
        self._pos = FILE_HEADER_SIZE
        self.truncated = False
        self.truncated_at = None
        self.damaged = 0
        self.records = 0
        self._in_damage = False

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        if self._mm is not None:
            self._mm.close()
        self._fh.close()

    def __enter__(self) -> Player:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


__all__ = [
    "FILE_HEADER_SIZE",
    "KIND_TELEMETRY",
    "KIND_VIDEO",
    "MAGIC",
    "RECORD_FIXED_SIZE",
    "SUFFIX",
    "VERSION",
    "Player",
    "Record",
    "Recorder",
    "is_recording",
]
