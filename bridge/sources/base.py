"""The frame source interface and what every source shares.

Every source counts what it saw (`LinkStats`: received, decoded, corrupt, dropped, gaps) and
never raises on a bad frame: ``read`` skips it, counts it, and returns the next good one or None
when ``timeout_s`` passes. Opening errors (missing or busy device, unreadable file) raise
`FrameSourceError` at once, naming the device or file.

Analog sources (v4l2, files) have no header, so they synthesise one: ``seq`` comes from the
stamped pixel code (`bridge.seqcode`) when the picture carries one (flag ``SEQ_FROM_PIXELS``), else
it counts frames; ``sim_time_s`` is the capture time since the source opened (v4l2) or
``index / fps`` (files); the noise record says ``analog`` (unknown).
"""

from __future__ import annotations

import abc
import threading
from collections.abc import Iterator

import numpy as np

from bridge import seqcode
from bridge.frame import Frame, FrameFlags, FrameHeader, encode_jpeg
from bridge.noise.record import NoiseRecord
from bridge.video import LinkStats


class FrameSource(abc.ABC):
    """Where frames come from. A context manager; ``close`` twice is safe."""

    name: str = "source"

    @abc.abstractmethod
    def read(self, timeout_s: float) -> Frame | None:
        """The next (for live sources: the newest) frame, or None after ``timeout_s``."""

    @property
    @abc.abstractmethod
    def stats(self) -> LinkStats:
        """What the source has seen so far."""

    @property
    def at_end(self) -> bool:
        """True when a finite source (file, recording) has no more frames."""
        return False

    @abc.abstractmethod
    def close(self) -> None:
        """Release the device/session/file; idempotent."""

    def __enter__(self) -> FrameSource:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def frames(self, timeout_s: float = 1.0) -> Iterator[Frame]:
        """Iterate frames until the source ends or ``timeout_s`` passes without one."""
        while True:
            frame = self.read(timeout_s)
            if frame is None:
                return
            yield frame


class _Counters:
    """Mutable counters + sequence tracking shared by the non-zenoh sources."""

    def __init__(self) -> None:
        self.lock = threading.Lock()
        self.received = 0
        self.decoded = 0
        self.corrupt = 0
        self.dropped = 0
        self.gaps = 0
        self.restarts = 0
        self.pending = 0
        self.last_seq: int | None = None

    def track_seq(self, seq: int) -> None:
        last = self.last_seq
        if last is not None:
            if seq > last:
                self.gaps += seq - last - 1
            else:
                self.restarts += 1
        self.last_seq = seq

    def snapshot(self) -> LinkStats:
        with self.lock:
            return LinkStats(
                received=self.received,
                decoded=self.decoded,
                corrupt=self.corrupt,
                dropped=self.dropped,
                gaps=self.gaps,
                restarts=self.restarts,
                pending=self.pending,
                last_seq=self.last_seq,
            )


class _HeaderSynth:
    """Makes headers for analog pictures: seq from the pixel code when present, else a count."""

    def __init__(self, decode_seq: bool) -> None:
        self.decode_seq = decode_seq
        self._code = seqcode.SeqCode()
        self._last_full: int | None = None
        self._count = 0

    def header(self, image: np.ndarray, sim_time_s: float, capture_ns: int) -> FrameHeader:
        flags = FrameFlags.SYNTHETIC
        seq: int
        value = self._code.decode(image) if self.decode_seq else None
        if value is not None:
            seq = seqcode.unwrap(value, self._last_full)
            self._last_full = seq
            flags |= FrameFlags.SEQ_FROM_PIXELS
        else:
            seq = self._count if self._last_full is None else self._last_full + 1
            if self._last_full is not None:
                self._last_full = seq
        self._count += 1
        h, w = image.shape[:2]
        return FrameHeader(
            seq=seq,
            sim_time_s=sim_time_s,
            send_time_ns=capture_ns,
            width=w,
            height=h,
            channels=1 if image.ndim == 2 else 3,
            noise=NoiseRecord.analog(),
            flags=flags,
        )


def frame_to_jpeg(frame: Frame, quality: int = 85) -> bytes:
    """The frame's JPEG bytes (encoded now for analog frames that have none)."""
    return frame.jpeg if frame.jpeg is not None else encode_jpeg(frame.image, quality)


__all__ = ["FrameSource", "frame_to_jpeg"]
