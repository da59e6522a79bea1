"""Wire recordings as a frame source, and a tap that records what a source hands out."""

from __future__ import annotations

import time
from pathlib import Path

from bridge.errors import FrameError, FrameSourceError, RecordingError
from bridge.frame import Frame, decode_frame
from bridge.recording import KIND_VIDEO, Player, Recorder
from bridge.sources.base import FrameSource, _Counters
from bridge.video import LinkStats


class RecordingFrameSource(FrameSource):
    """Replays the video records of a wire recording (`bridge.recording`), deterministically.

    Frames come back with their recorded receive times. ``pace=True`` reproduces the recorded
    inter-arrival times; the default hands frames out as fast as they are asked for (offline
    re-runs). Damaged records and frames that fail to decode are counted as corrupt.
    """

    name = "replay"

    def __init__(
        self, path: str | Path, *, pace: bool = False, loop: bool = False, gray: bool = False
    ) -> None:
        self.path = Path(path)
        self.gray = gray
        try:
            self._player = Player(self.path)
        except RecordingError as exc:
            raise FrameSourceError(str(exc)) from exc
        self.pace = pace
        self.loop = loop
        self._counters = _Counters()
        self._end = False
        self._closed = False
        self._first_recv: int | None = None
        self._t0 = 0.0
        self._damage_seen = 0

    @property
    def at_end(self) -> bool:
        return self._end

    @property
    def truncated(self) -> bool:
        return self._player.truncated

    def read(self, timeout_s: float) -> Frame | None:
        if self._closed or self._end:
            return None
        while True:
            rec = self._player.next_record()
            if rec is None:
                self._counters.corrupt += self._player.damaged - self._damage_seen
                self._damage_seen = self._player.damaged
                if self.loop and self._player.records > 0:
                    self._player.rewind()
                    self._damage_seen = 0
                    continue
                self._end = True
                return None
            if rec.kind != KIND_VIDEO:
                continue
            self._counters.received += 1
            try:
                frame = decode_frame(
                    rec.payload, rec.header, recv_time_ns=rec.recv_time_ns, gray=self.gray
                )
            except FrameError:
                self._counters.corrupt += 1
                continue
            if self.pace:
                self._wait_for(rec.recv_time_ns)
            self._counters.decoded += 1
            self._counters.track_seq(frame.header.seq)
            return frame

    def _wait_for(self, recv_ns: int) -> None:
        now = time.monotonic()
        if self._first_recv is None:
            self._first_recv, self._t0 = recv_ns, now
            return
        due = self._t0 + (recv_ns - self._first_recv) * 1e-9
        if due > now:
            time.sleep(due - now)

    @property
    def stats(self) -> LinkStats:
        return self._counters.snapshot()

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        self._player.close()


class RecordingTap(FrameSource):
    """Wraps a source and records every frame it hands out (what the System-PC actually saw)."""

    def __init__(self, source: FrameSource, recorder: Recorder) -> None:
        self.source = source
        self.recorder = recorder
        self.name = f"{source.name}+record"

    def read(self, timeout_s: float) -> Frame | None:
        frame = self.source.read(timeout_s)
        if frame is not None:
            self.recorder.write_frame(frame)
        return frame

    @property
    def stats(self) -> LinkStats:
        return self.source.stats

    @property
    def at_end(self) -> bool:
        return self.source.at_end

    def close(self) -> None:
        self.source.close()
        self.recorder.close()


__all__ = ["RecordingFrameSource", "RecordingTap"]
