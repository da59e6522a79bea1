"""The zenoh video channel (and the small ground-truth telemetry channel beside it).

Camera frames go out on ``rlsteer/<vehicle-id>/camera/jpeg`` with JPEG bytes as payload and the
`bridge.frame` header as attachment. The contract:

* **DROP congestion control**: a slow network or receiver never stalls the simulator; a frame
  that cannot be queued is dropped at the sender.
* **The receiver keeps only the latest frame.** A frame that arrives before the previous one
  was taken is *dropped* and counted; a sequence number that skips is a *gap* (frames that never
  arrived) and counted; a sequence number that goes backwards is a publisher *restart* and
  counted. Nothing is silent: every arrival ends as exactly one of decoded, corrupt, dropped or
  still pending, so ``received == decoded + corrupt + dropped + pending`` always holds.

Priority ``DATA_HIGH`` and ``express=True``, without shared memory (`bridge.zenoh_config`):
chosen by measurement (``bench/video_link.py``, its QoS sweep). At 25 fps the link itself stays
well inside 3 ms; the latency tail on a loaded machine is CPU scheduling, which running both
processes with real-time priority (``chrt -f``) removes. The figures behind both are in
``docs/decisions.md``.
"""

from __future__ import annotations

import contextlib
import json
import threading
import time
from collections import deque
from dataclasses import dataclass
from typing import Any

import zenoh

from bridge import keys
from bridge.errors import FrameError, ZenohSessionError
from bridge.frame import DEFAULT_QUALITY, Frame, FrameFlags, decode_frame, encode_frame, peek_seq
from bridge.noise.record import NoiseRecord

DEFAULT_PRIORITY = zenoh.Priority.DATA_HIGH
DEFAULT_EXPRESS = True
TELEMETRY_PRIORITY = zenoh.Priority.DATA

_PRIORITIES = {
    "real_time": zenoh.Priority.REAL_TIME,
    "interactive_high": zenoh.Priority.INTERACTIVE_HIGH,
    "interactive_low": zenoh.Priority.INTERACTIVE_LOW,
    "data_high": zenoh.Priority.DATA_HIGH,
    "data": zenoh.Priority.DATA,
    "data_low": zenoh.Priority.DATA_LOW,
    "background": zenoh.Priority.BACKGROUND,
}


def parse_priority(name: str) -> zenoh.Priority:
    """``"data_high"`` -> `zenoh.Priority.DATA_HIGH` (for CLIs and config files)."""
    try:
        return _PRIORITIES[name.lower().replace("-", "_")]
    except KeyError:
        from bridge.errors import LinkConfigError

        raise LinkConfigError(
            f"unknown zenoh priority {name!r}; choose one of {sorted(_PRIORITIES)}"
        ) from None


# --------------------------------------------------------------------------------- publisher
class VideoPublisher:
    """Publishes encoded frames; one per simulator (or per camera)."""

    def __init__(
        self,
        session: zenoh.Session,
        vehicle_id: str = keys.DEFAULT_VEHICLE_ID,
        *,
        priority: zenoh.Priority = DEFAULT_PRIORITY,
        express: bool = DEFAULT_EXPRESS,
    ) -> None:
        self.key = keys.camera(vehicle_id)
        self._matching = threading.Event()
        self._pub = session.declare_publisher(
            self.key,
            congestion_control=zenoh.CongestionControl.DROP,
            priority=priority,
            express=express,
        )
        self._listener = self._pub.declare_matching_listener(self._on_matching)
        status = self._pub.matching_status  # a MatchingStatus in zenoh 1.x (stubs say bool)
        if bool(getattr(status, "matching", status)):
            self._matching.set()
        self.published = 0
        self._closed = False

    def _on_matching(self, status: zenoh.MatchingStatus) -> None:
        if status.matching:
            self._matching.set()
        else:
            self._matching.clear()

    @property
    def matching(self) -> bool:
        """True while at least one subscriber matches the camera key."""
        return self._matching.is_set()

    def wait_for_subscriber(self, timeout_s: float) -> bool:
        """Block until a subscriber matches (True) or ``timeout_s`` passes (False)."""
        return self._matching.wait(timeout_s)

    def publish(self, jpeg: bytes, header: bytes) -> None:
        """Send one encoded frame (`bridge.frame.encode_frame` output)."""
        if self._closed:
            raise ZenohSessionError("publish on a closed VideoPublisher")
        try:
            self._pub.put(jpeg, attachment=header)
        except zenoh.ZError as exc:  # the session was closed under us
            raise ZenohSessionError(f"cannot publish on {self.key}: {exc}") from exc
        self.published += 1

    def publish_image(
        self,
        image: Any,
        *,
        seq: int,
        sim_time_s: float,
        noise: NoiseRecord | None = None,
        quality: int = DEFAULT_QUALITY,
        flags: FrameFlags = FrameFlags.NONE,
    ) -> bytes:
        """Encode and send an image; returns the header bytes that went out."""
        jpeg, header = encode_frame(
            image, seq=seq, sim_time_s=sim_time_s, noise=noise, quality=quality, flags=flags
        )
        self.publish(jpeg, header)
        return header

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        for obj in (self._listener, self._pub):
            # The session may have been closed first: the entity is gone already.
            with contextlib.suppress(zenoh.ZError):
                obj.undeclare()

    def __enter__(self) -> VideoPublisher:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


# --------------------------------------------------------------------------------- subscriber
@dataclass(frozen=True)
class LinkStats:
    """Counters of a receiving link (snapshot).

    received: samples that arrived; decoded: frames handed out; corrupt: rejected by the codec;
    dropped: replaced by a newer frame before anyone took them; gaps: sequence numbers that never
    arrived; restarts: times the sequence went backwards (a publisher restart); pending: 1 if a
    frame is waiting to be taken.
    """

    received: int = 0
    decoded: int = 0
    corrupt: int = 0
    dropped: int = 0
    gaps: int = 0
    restarts: int = 0
    pending: int = 0
    last_seq: int | None = None

    def as_dict(self) -> dict[str, Any]:
        return {
            "received": self.received,
            "decoded": self.decoded,
            "corrupt": self.corrupt,
            "dropped": self.dropped,
            "gaps": self.gaps,
            "restarts": self.restarts,
            "pending": self.pending,
            "last_seq": self.last_seq,
        }


@dataclass(frozen=True)
class RawFrame:
    """A frame as it arrived: the wire bytes and the arrival time (wall clock, ns)."""

    jpeg: bytes
    header: bytes
    recv_time_ns: int
    seq: int


class VideoSubscriber:
    """Receives the camera key and keeps only the newest frame."""

    def __init__(
        self,
        session: zenoh.Session,
        vehicle_id: str = keys.DEFAULT_VEHICLE_ID,
        *,
        gray: bool = False,
    ) -> None:
        self.key = keys.camera(vehicle_id)
        self.gray = gray
        """Decode frames to luma only (see `decode_frame`)."""
        self._cond = threading.Condition()
        self._latest: RawFrame | None = None
        self._received = 0
        self._decoded = 0
        self._corrupt = 0
        self._dropped = 0
        self._gaps = 0
        self._restarts = 0
        self._last_seq: int | None = None
        self._closed = False
        self._sub = session.declare_subscriber(self.key, self._on_sample)

    # Runs on a zenoh thread: copy the bytes, account, keep the newest; no decoding here.
    def _on_sample(self, sample: zenoh.Sample) -> None:
        now = time.time_ns()
        try:
            payload = sample.payload.to_bytes()
            att = sample.attachment
            header = att.to_bytes() if att is not None else b""
        except Exception:  # a sample we cannot even read (e.g. a DELETE): counted, not raised
            payload, header = b"", b""
        seq = peek_seq(header)
        with self._cond:
            self._received += 1
            if seq is None:
                self._corrupt += 1
                return
            last = self._last_seq
            if last is not None:
                if seq > last:
                    self._gaps += seq - last - 1
                else:
                    self._restarts += 1
            self._last_seq = seq
            if self._latest is not None:
                self._dropped += 1
            self._latest = RawFrame(payload, header, now, seq)
            self._cond.notify_all()

    @property
    def stats(self) -> LinkStats:
        with self._cond:
            return LinkStats(
                received=self._received,
                decoded=self._decoded,
                corrupt=self._corrupt,
                dropped=self._dropped,
                gaps=self._gaps,
                restarts=self._restarts,
                pending=1 if self._latest is not None else 0,
                last_seq=self._last_seq,
            )

    def take(self, timeout_s: float) -> RawFrame | None:
        """The newest undecoded frame, waiting up to ``timeout_s``; None on timeout or close."""
        deadline = time.monotonic() + max(0.0, timeout_s)
        with self._cond:
            while self._latest is None and not self._closed:
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    return None
                self._cond.wait(remaining)
            raw, self._latest = self._latest, None
            return raw

    def count_corrupt(self) -> None:
        """Account a taken frame that failed to decode."""
        with self._cond:
            self._corrupt += 1

    def count_decoded(self) -> None:
        with self._cond:
            self._decoded += 1

    def read(self, timeout_s: float) -> Frame | None:
        """The newest frame, decoded; corrupt frames are counted and skipped. None on timeout."""
        deadline = time.monotonic() + max(0.0, timeout_s)
        while True:
            raw = self.take(deadline - time.monotonic())
            if raw is None:
                return None
            try:
                frame = decode_frame(
                    raw.jpeg, raw.header, recv_time_ns=raw.recv_time_ns, gray=self.gray
                )
            except FrameError:
                self.count_corrupt()
                continue
            self.count_decoded()
            return frame

    def close(self) -> None:
        with self._cond:
            if self._closed:
                return
            self._closed = True
            self._cond.notify_all()
        with contextlib.suppress(zenoh.ZError):
            self._sub.undeclare()

    def __enter__(self) -> VideoSubscriber:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


# --------------------------------------------------------------------------------- telemetry
class TelemetryPublisher:
    """Ground truth as a UTF-8 JSON object on ``rlsteer/<id>/telemetry`` (evaluation only)."""

    def __init__(self, session: zenoh.Session, vehicle_id: str = keys.DEFAULT_VEHICLE_ID) -> None:
        self.key = keys.telemetry(vehicle_id)
        self._pub = session.declare_publisher(
            self.key,
            congestion_control=zenoh.CongestionControl.DROP,
            priority=TELEMETRY_PRIORITY,
        )
        self.published = 0
        self._closed = False

    def publish(self, data: dict[str, Any]) -> None:
        """Send one telemetry record; values must be JSON-serialisable and finite."""
        if not isinstance(data, dict):
            raise TypeError(f"telemetry must be a dict, got {type(data).__name__}")
        try:
            text = json.dumps(data, separators=(",", ":"), allow_nan=False)
        except (TypeError, ValueError) as exc:
            raise ValueError(
                f"telemetry is not JSON-serialisable with finite numbers: {exc}"
            ) from exc
        if self._closed:
            raise ZenohSessionError("publish on a closed TelemetryPublisher")
        try:
            self._pub.put(text.encode("utf-8"))
        except zenoh.ZError as exc:
            raise ZenohSessionError(f"cannot publish on {self.key}: {exc}") from exc
        self.published += 1

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        with contextlib.suppress(zenoh.ZError):
            self._pub.undeclare()

    def __enter__(self) -> TelemetryPublisher:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class TelemetrySubscriber:
    """Receives telemetry records in order into a bounded queue (overflow counted as dropped)."""

    def __init__(
        self,
        session: zenoh.Session,
        vehicle_id: str = keys.DEFAULT_VEHICLE_ID,
        *,
        capacity: int = 1024,
    ) -> None:
        self.key = keys.telemetry(vehicle_id)
        self._cond = threading.Condition()
        self._queue: deque[dict[str, Any]] = deque()
        self._capacity = max(1, capacity)
        self._latest: dict[str, Any] | None = None
        self.received = 0
        self.corrupt = 0
        self.dropped = 0
        self._closed = False
        self._sub = session.declare_subscriber(self.key, self._on_sample)

    def _on_sample(self, sample: zenoh.Sample) -> None:
        try:
            data = json.loads(sample.payload.to_bytes().decode("utf-8"))
        except (UnicodeDecodeError, ValueError):
            data = None
        with self._cond:
            self.received += 1
            if not isinstance(data, dict):
                self.corrupt += 1
                return
            if len(self._queue) >= self._capacity:
                self._queue.popleft()
                self.dropped += 1
            self._queue.append(data)
            self._latest = data
            self._cond.notify_all()

    @property
    def latest(self) -> dict[str, Any] | None:
        """The most recent valid record (also after it was read)."""
        with self._cond:
            return self._latest

    def read(self, timeout_s: float) -> dict[str, Any] | None:
        """The oldest unread record, waiting up to ``timeout_s``; None on timeout."""
        deadline = time.monotonic() + max(0.0, timeout_s)
        with self._cond:
            while not self._queue and not self._closed:
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    return None
                self._cond.wait(remaining)
            return self._queue.popleft() if self._queue else None

    def close(self) -> None:
        with self._cond:
            if self._closed:
                return
            self._closed = True
            self._cond.notify_all()
        with contextlib.suppress(zenoh.ZError):
            self._sub.undeclare()

    def __enter__(self) -> TelemetrySubscriber:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


__all__ = [
    "DEFAULT_EXPRESS",
    "DEFAULT_PRIORITY",
    "LinkStats",
    "RawFrame",
    "TelemetryPublisher",
    "TelemetrySubscriber",
    "VideoPublisher",
    "VideoSubscriber",
    "parse_priority",
]
