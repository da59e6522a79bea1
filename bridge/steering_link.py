"""Both ends of the CAN steering link, over any python-can bus.

System-PC:     :class:`SteeringSender` (STEERING_CMD, SYSTEM_STATUS)
               :class:`VehicleStateReceiver` (VEHICLE_STATE, SIM_STATUS in)
Simulator-PC:  :class:`SteeringReceiver` (STEERING_CMD in, fed to the EPS)
               :class:`VehicleStateSender` (VEHICLE_STATE, SIM_STATUS)

Senders fill in the rolling counter per message id; the codec adds the checksum
(``bridge/can_codec.py`` documents the wire contract). Receivers never raise on a bad frame:
they count it by reason. A lost bus (hub gone, device down) raises
:class:`~bridge.errors.CanBusError`.

Each end takes an open bus (``owns_bus=False``: the caller closes it) or opens one from a
:class:`~bridge.can_bus.CanBusConfig` with ``open(config)`` and then owns it. Ends are context
managers; closing twice is safe.
"""

from __future__ import annotations

import dataclasses
import operator
import time
from collections import Counter
from dataclasses import dataclass
from types import TracebackType
from typing import TYPE_CHECKING, Self, SupportsIndex

import can

from bridge.can_bus import CanBusConfig, open_bus, shutdown_bus
from bridge.can_codec import (
    CanCodec,
    CanPayload,
    CounterCheck,
    CounterVerdict,
    Node,
    NodeState,
    Rejection,
    RejectReason,
    RollingCounter,
    Status,
    SteeringCommand,
    VehicleState,
    default_codec,
    seq_is_older,
)
from bridge.errors import CanBusError, CanMessageError

if TYPE_CHECKING:
    from simulator_pc.eps import Eps, EpsStats


class _Endpoint:
    """A bus plus the codec, per-id rolling counters and error wrapping."""

    def __init__(self, bus: can.BusABC, *, owns_bus: bool = False, codec: CanCodec | None = None):
        self._bus = bus
        self._owns_bus = owns_bus
        self._codec = codec if codec is not None else default_codec()
        self._counters: dict[type, RollingCounter] = {}
        self._closed = False
        self.frames_sent = 0
        self.frames_received = 0

    @classmethod
    def open(cls, config: CanBusConfig, *args: object, **kwargs: object) -> Self:
        """Open the configured bus and own it (closed with this end)."""
        bus = open_bus(config)
        try:
            return cls(bus, *args, owns_bus=True, **kwargs)  # type: ignore[arg-type]
        except BaseException:
            shutdown_bus(bus)
            raise

    @property
    def bus(self) -> can.BusABC:
        return self._bus

    def _send(self, payload: CanPayload) -> None:
        if self._closed:
            raise CanBusError("CAN link is closed")
        key = type(payload) if not isinstance(payload, Status) else Status
        counter = self._counters.setdefault(key, RollingCounter())
        frame = self._codec.encode(dataclasses.replace(payload, counter=counter.next()))
        try:
            self._bus.send(frame)
        except Exception as exc:  # can.CanError, websocket closed, OSError
            raise CanBusError(
                f"cannot send {self._codec.name_of(frame.arbitration_id)}: {exc}"
            ) from exc
        self.frames_sent += 1

    def _recv(self, timeout_s: float) -> can.Message | None:
        if self._closed:
            raise CanBusError("CAN link is closed")
        try:
            frame = self._bus.recv(timeout_s)
        except Exception as exc:  # can.CanError, can_remote's WebsocketClosed, OSError
            raise CanBusError(f"CAN bus lost: {type(exc).__name__}: {exc}") from exc
        if frame is not None:
            self.frames_received += 1
        return frame

    def _drain(self, timeout_s: float, max_frames: int | None) -> list[can.Message]:
        """Wait up to ``timeout_s`` for a first frame, then take whatever else is queued."""
        frames: list[can.Message] = []
        frame = self._recv(max(0.0, timeout_s))
        while frame is not None:
            frames.append(frame)
            if max_frames is not None and len(frames) >= max_frames:
                break
            frame = self._recv(0.0)
        return frames

    def close(self) -> None:
        """Close the link (and the bus when owned). Safe to call twice."""
        if self._closed:
            return
        self._closed = True
        if self._owns_bus:
            shutdown_bus(self._bus)

    def __enter__(self) -> Self:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()


def _status(
    node: Node,
    state: NodeState,
    uptime_s: float,
    stats: EpsStats | LinkStats | None,
) -> Status:
    if stats is None:
        return Status(node, state, uptime_s=int(uptime_s))
    return Status(
        node,
        state,
        rejected_checksum=stats.rejected_bad_checksum,
        rejected_counter=stats.rejected_counter,
        rejected_other=stats.rejected_other,
        watchdog_trips=getattr(stats, "watchdog_trips", 0),
        uptime_s=int(uptime_s),
    )


# --------------------------------------------------------------------------- System-PC


class SteeringSender(_Endpoint):
    """System-PC end: sends the chosen steering command for a video frame."""

    def __init__(self, bus: can.BusABC, *, owns_bus: bool = False, codec: CanCodec | None = None):
        super().__init__(bus, owns_bus=owns_bus, codec=codec)
        self._started = time.monotonic()

    def send(self, command_index: SupportsIndex, frame_seq: SupportsIndex) -> None:
        """Send the paper's command ``command_index`` (0 = sharp LEFT .. 10 = sharp RIGHT)
        answering video frame ``frame_seq`` (sent modulo 2**32).

        Raises CanMessageError for an index outside 0..10 or a negative frame_seq.
        """
        try:
            index, seq = operator.index(command_index), operator.index(frame_seq)
        except TypeError as exc:  # floats, None, ...; numpy integers are fine
            raise CanMessageError(f"command index and frame_seq must be integers: {exc}") from exc
        if isinstance(command_index, bool) or not 0 <= index <= 10:
            raise CanMessageError(f"steering command index must be 0..10, got {command_index!r}")
        self._send(SteeringCommand.from_index(index, seq))

    def send_request(self, request: float, frame_seq: int) -> None:
        """Send a continuous request u in [-1, +1] (positive = LEFT) without a command index."""
        self._send(SteeringCommand(request=request, frame_seq=frame_seq))

    def send_status(
        self, state: NodeState = NodeState.RUNNING, stats: LinkStats | None = None
    ) -> None:
        """Send the SYSTEM_STATUS heartbeat (>= 1 Hz), with the receive-side counters."""
        self._send(_status(Node.SYSTEM, state, time.monotonic() - self._started, stats))


@dataclass(frozen=True)
class LinkStats:
    """Counters of a receiving end other than the EPS."""

    accepted: int = 0
    rejected_bad_checksum: int = 0
    rejected_duplicate: int = 0
    rejected_stale: int = 0
    rejected_other: int = 0
    lost: int = 0
    ignored: int = 0

    @property
    def rejected_counter(self) -> int:
        return self.rejected_duplicate + self.rejected_stale

    @property
    def rejected_total(self) -> int:
        return self.rejected_bad_checksum + self.rejected_counter + self.rejected_other


class VehicleStateReceiver(_Endpoint):
    """System-PC end: receives VEHICLE_STATE and the simulator's heartbeat.

    States pass a counter check (duplicates and stale frames are rejected and counted).
    """

    def __init__(self, bus: can.BusABC, *, owns_bus: bool = False, codec: CanCodec | None = None):
        super().__init__(bus, owns_bus=owns_bus, codec=codec)
        self._check = CounterCheck()
        self._status_check = CounterCheck()
        self._counts: Counter[str] = Counter()
        self.latest: VehicleState | None = None
        self.peer_status: Status | None = None

    def poll(self, timeout_s: float = 0.0, max_frames: int | None = None) -> list[VehicleState]:
        """Wait up to ``timeout_s`` for frames; return the newly accepted states in order."""
        states: list[VehicleState] = []
        for frame in self._drain(timeout_s, max_frames):
            result = self._codec.check(frame)
            if isinstance(result, Rejection):
                self._reject(result.reason)
            elif isinstance(result, VehicleState):
                if self._admit(self._check, result.counter):
                    self.latest = result
                    states.append(result)
            elif isinstance(result, Status) and result.node is Node.SIMULATOR:
                if self._admit(self._status_check, result.counter):
                    self.peer_status = result
            else:
                self._counts["ignored"] += 1
        return states

    def _admit(self, check: CounterCheck, counter: int) -> bool:
        verdict = check.classify(counter)
        if verdict is CounterVerdict.FRESH:
            check.accept(counter)
            self._counts["accepted"] += 1
            return True
        self._reject(
            RejectReason.DUPLICATE if verdict is CounterVerdict.DUPLICATE else RejectReason.STALE
        )
        return False

    def _reject(self, reason: RejectReason) -> None:
        name = {
            RejectReason.BAD_CHECKSUM: "rejected_bad_checksum",
            RejectReason.DUPLICATE: "rejected_duplicate",
            RejectReason.STALE: "rejected_stale",
        }.get(reason, "rejected_other")
        self._counts[name] += 1

    @property
    def stats(self) -> LinkStats:
        return LinkStats(
            lost=self._check.lost + self._status_check.lost,
            **{
                f.name: self._counts[f.name]
                for f in dataclasses.fields(LinkStats)
                if f.name != "lost"
            },
        )


# --------------------------------------------------------------------------- Simulator-PC


class SteeringReceiver(_Endpoint):
    """Simulator-PC end: reads STEERING_CMD frames and feeds them to the EPS.

    Every frame goes to the EPS's checks (rejections are counted there); the System-PC's
    heartbeat is kept as :attr:`peer_status`.
    """

    def __init__(
        self,
        bus: can.BusABC,
        eps: Eps,
        *,
        owns_bus: bool = False,
        codec: CanCodec | None = None,
    ):
        super().__init__(bus, owns_bus=owns_bus, codec=codec)
        self.eps = eps
        self.peer_status: Status | None = None

    def poll(self, timeout_s: float = 0.0, max_frames: int | None = None) -> int:
        """Wait up to ``timeout_s`` for frames and feed all queued ones to the EPS.

        Returns the number of steering commands the EPS accepted.
        """
        return self.feed(self.receive(timeout_s, max_frames))

    def receive(self, timeout_s: float = 0.0, max_frames: int | None = None) -> list[can.Message]:
        """Wait up to ``timeout_s`` for a first frame and take every queued one, without
        touching the EPS: a CAN thread waits here without holding the EPS's lock, wakes the
        moment a frame arrives, and then hands the frames to `feed` under the lock."""
        return self._drain(timeout_s, max_frames)

    def feed(self, frames: list[can.Message]) -> int:
        """Give received frames to the EPS's checks; returns the commands it accepted."""
        accepted = 0
        for frame in frames:
            result = self._codec.check(frame)
            if isinstance(result, Rejection):
                self.eps.on_rejection(result)
            elif isinstance(result, SteeringCommand):
                accepted += self.eps.on_command(result)
            else:
                if isinstance(result, Status) and result.node is Node.SYSTEM:
                    self.peer_status = result
                self.eps.on_frame(frame)  # counted as ignored by the EPS
        return accepted

    def wait_for_command(self, frame_seq: int, timeout_s: float) -> bool:
        """Lockstep: poll until the EPS accepted a command answering ``frame_seq`` or a newer
        frame; False after ``timeout_s`` [s] (the caller counts the timeout)."""
        target = frame_seq % 2**32
        deadline = time.monotonic() + timeout_s
        while True:
            last = self.eps.last_frame_seq
            if last is not None and not seq_is_older(last, target):
                return True
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                return False
            self.poll(min(remaining, 0.05))


class VehicleStateSender(_Endpoint):
    """Simulator-PC end: sends VEHICLE_STATE per step and the SIM_STATUS heartbeat."""

    def __init__(self, bus: can.BusABC, *, owns_bus: bool = False, codec: CanCodec | None = None):
        super().__init__(bus, owns_bus=owns_bus, codec=codec)
        self._started = time.monotonic()

    def send(self, state: VehicleState) -> None:
        """Send one vehicle state (its ``counter`` field is replaced by the rolling counter)."""
        self._send(state)

    def send_status(
        self, state: NodeState = NodeState.RUNNING, eps_stats: EpsStats | None = None
    ) -> None:
        """Send the SIM_STATUS heartbeat (>= 1 Hz) with the EPS rejection counters."""
        self._send(_status(Node.SIMULATOR, state, time.monotonic() - self._started, eps_stats))
