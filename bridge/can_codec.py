"""The CAN codec of the steering link, built once from ``bridge/rlsteer.dbc``.

Wire contract (the DBC's comments say the same; keep the two in step):

* Classic CAN, 11-bit identifiers, DLC 8 for every message:
  ``STEERING_CMD`` 0x100 (System-PC), ``VEHICLE_STATE`` 0x200 (Simulator-PC),
  ``SYSTEM_STATUS`` 0x300 and ``SIM_STATUS`` 0x301 (heartbeats).
* Byte 0 of every message is a checksum: CRC-8 SAE-J1850 as AUTOSAR E2E profile 1 uses it
  (polynomial 0x1D, initial value 0xFF, final XOR 0xFF, not reflected; check value 0x4B over
  ``b"123456789"``), computed over the arbitration id as two little-endian bytes followed by
  payload bytes 1..7. Including the id (AUTOSAR's "data id") makes a frame copied under
  another id fail the check.
* Bits 8..11 are a 4-bit rolling counter per message id and sender, +1 per frame, 15 -> 0.
  :class:`CounterCheck` classifies a received counter: delta 0 = duplicate, 1..7 = fresh
  (delta > 1: frames were lost), 8..15 = stale.
* ``STEER_FRAME_SEQ`` is the answered video frame's sequence number modulo 2**32 and is
  compared in serial-number arithmetic (RFC 1982, :func:`seq_is_older`), so 0 follows
  4294967295. ``VS_FRAME_SEQ`` carries the low 16 bits only.

Domain code sees only the typed messages :class:`SteeringCommand`, :class:`VehicleState` and
:class:`Status`; raw bytes stay in this module. :meth:`CanCodec.check` never raises on a
received frame: it returns the typed message or a :class:`Rejection` with a reason, so
receivers count rejections without paying for exceptions; :meth:`CanCodec.decode` is the
raising form (:class:`~bridge.errors.CanMessageError`).
"""

from __future__ import annotations

import enum
import functools
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Final

import can
import cantools
from cantools.database.can import Database
from cantools.database.can import Message as DbcMessage

from bridge.errors import CanMessageError

DBC_PATH: Final = Path(__file__).with_name("rlsteer.dbc")

STEERING_CMD_ID: Final = 0x100
VEHICLE_STATE_ID: Final = 0x200
SYSTEM_STATUS_ID: Final = 0x300
SIM_STATUS_ID: Final = 0x301
FRAME_DLC: Final = 8

NUM_COMMANDS: Final = 11
"""The paper's 11 steering commands, index 0 = sharp LEFT ... 10 = sharp RIGHT."""
NO_COMMAND_INDEX: Final = 15
"""``STEER_CMD_INDEX`` value for a continuous request without a discrete command."""
COUNTER_MODULO: Final = 16
FRAME_SEQ_MODULO: Final = 2**32
STATE_FRAME_SEQ_MODULO: Final = 2**16
REQUEST_STEP: Final = 1e-4
"""Resolution of ``STEER_REQUEST`` (its DBC factor)."""


# --------------------------------------------------------------------------- checksum


def _crc8_table() -> tuple[int, ...]:
    table = []
    for byte in range(256):
        crc = byte
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1D) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
        table.append(crc)
    return tuple(table)


_CRC8_TABLE: Final = _crc8_table()


def crc8_sae_j1850(data: bytes | bytearray, initial: int = 0xFF) -> int:
    """CRC-8 SAE-J1850 (poly 0x1D, init 0xFF, xorout 0xFF), the AUTOSAR E2E profile 1 CRC."""
    crc = initial
    for byte in data:
        crc = _CRC8_TABLE[crc ^ byte]
    return crc ^ 0xFF


def frame_checksum(arbitration_id: int, data: bytes | bytearray) -> int:
    """The checksum byte of one of our frames: CRC over id (2 bytes LE) + payload bytes 1..7."""
    return crc8_sae_j1850(bytes((arbitration_id & 0xFF, (arbitration_id >> 8) & 0xFF)) + data[1:])


# --------------------------------------------------------------------------- sequence numbers


def seq_is_older(a: int, b: int, modulo: int = FRAME_SEQ_MODULO) -> bool:
    """Whether sequence number ``a`` is older than ``b`` in serial-number arithmetic (RFC 1982).

    ``a`` is older when ``(b - a) mod modulo`` lies in ``1 .. modulo/2 - 1``; equal numbers are
    not older, and a jump of exactly half the range is undefined and treated as not older.
    """
    delta = (b - a) % modulo
    return 0 < delta < modulo // 2


def extend_seq(low: int, reference: int, bits: int = 16) -> int:
    """Extend the low ``bits`` of a sequence number to the full number closest to ``reference``.

    ``VS_FRAME_SEQ`` carries 16 bits; a receiver that knows roughly which frame it is at
    (``reference``) recovers the full sequence number, across wrap-arounds.
    """
    modulo = 1 << bits
    candidate = (reference & ~(modulo - 1)) | (low & (modulo - 1))
    if candidate - reference > modulo // 2:
        candidate -= modulo
    elif reference - candidate > modulo // 2:
        candidate += modulo
    return candidate


def command_request(index: int) -> float:
    """The normalised request u = 1 - 2*index/10 of the paper's command ``index`` (u=+1 LEFT)."""
    if not 0 <= index < NUM_COMMANDS:
        raise ValueError(f"steering command index must be 0..{NUM_COMMANDS - 1}, got {index}")
    # (5 - index) / 5 is the same u, computed without rounding error: index 4 gives exactly 0.2.
    return (5 - index) / 5


# --------------------------------------------------------------------------- typed messages


class NodeState(enum.IntEnum):
    """``ST_NODE_STATE`` of a heartbeat."""

    INIT = 0
    RUNNING = 1
    DEGRADED = 2
    FAULT = 3
    STOPPING = 4


class Node(enum.Enum):
    """Which PC sent a heartbeat; decides the message id."""

    SYSTEM = "system"
    SIMULATOR = "simulator"


@dataclass(frozen=True)
class SteeringCommand:
    """``STEERING_CMD``: the System-PC's answer to one video frame.

    ``command_index`` is the paper's command 0..10 (0 = sharp LEFT) or None for a continuous
    request; ``request`` is u in [-1, +1] (positive = LEFT). ``frame_seq`` is taken modulo
    2**32 on the wire. ``counter`` is filled in by the sender.
    """

    request: float
    frame_seq: int
    command_index: int | None = None
    counter: int = 0

    @classmethod
    def from_index(cls, index: int, frame_seq: int, counter: int = 0) -> SteeringCommand:
        """The paper's discrete command ``index`` (0..10) answering frame ``frame_seq``."""
        return cls(command_request(index), frame_seq, index, counter)


@dataclass(frozen=True)
class VehicleState:
    """``VEHICLE_STATE``: what the simulator reports once per step.

    ``frame_seq`` is carried modulo 2**16 on the wire (see :func:`extend_seq`).
    """

    speed_mps: float
    steer_angle_rad: float
    frame_seq: int = 0
    episode_reset: bool = False
    episode_done: bool = False
    eps_fault: bool = False
    counter: int = 0


@dataclass(frozen=True)
class Status:
    """``SYSTEM_STATUS`` / ``SIM_STATUS``: a heartbeat with rejection counters.

    Counts saturate on the wire (255, uptime 65535 s), so a receiver sees "at least".
    """

    node: Node
    state: NodeState = NodeState.RUNNING
    rejected_checksum: int = 0
    rejected_counter: int = 0
    rejected_other: int = 0
    watchdog_trips: int = 0
    uptime_s: int = 0
    counter: int = 0


CanPayload = SteeringCommand | VehicleState | Status


class RejectReason(enum.Enum):
    """Why a received frame was not accepted; receivers count rejections per reason."""

    UNKNOWN_ID = "unknown_id"
    BAD_FRAME = "bad_frame"
    """Remote, error, extended-id or CAN FD frame: never one of ours."""
    BAD_DLC = "bad_dlc"
    BAD_CHECKSUM = "bad_checksum"
    OUT_OF_RANGE = "out_of_range"
    DUPLICATE = "duplicate"
    STALE = "stale"


@dataclass(frozen=True)
class Rejection:
    """A frame that :meth:`CanCodec.check` refused, with the reason and a one-line detail."""

    reason: RejectReason
    detail: str
    arbitration_id: int


# --------------------------------------------------------------------------- counters


class RollingCounter:
    """The sender's 4-bit alive counter of one message id: 0, 1, ..., 15, 0, ..."""

    def __init__(self, start: int = 0) -> None:
        self._next = start % COUNTER_MODULO

    def next(self) -> int:
        value = self._next
        self._next = (value + 1) % COUNTER_MODULO
        return value


class CounterVerdict(enum.Enum):
    FRESH = "fresh"
    DUPLICATE = "duplicate"
    STALE = "stale"


@dataclass
class CounterCheck:
    """Receiver side of the rolling counter (AUTOSAR E2E style, max delta 7).

    The first frame, and the first after :meth:`resync`, is always fresh. ``lost`` accumulates
    the frames skipped by fresh deltas > 1. Only an accepted frame moves the reference
    (:meth:`accept`), so a receiver can still reject a fresh-counter frame for other reasons.
    """

    max_delta: int = 7
    last: int | None = None
    lost: int = field(default=0)

    def classify(self, counter: int) -> CounterVerdict:
        if self.last is None:
            return CounterVerdict.FRESH
        delta = (counter - self.last) % COUNTER_MODULO
        if delta == 0:
            return CounterVerdict.DUPLICATE
        if delta <= self.max_delta:
            return CounterVerdict.FRESH
        return CounterVerdict.STALE

    def accept(self, counter: int) -> None:
        if self.last is not None:
            self.lost += (counter - self.last) % COUNTER_MODULO - 1
        self.last = counter % COUNTER_MODULO

    def resync(self) -> None:
        self.last = None


# --------------------------------------------------------------------------- codec


def _saturate(value: int, maximum: int) -> int:
    return max(0, min(int(value), maximum))


def _float(signals: Mapping[str, object], name: str) -> float:
    value = signals[name]
    if not isinstance(value, int | float):
        raise TypeError(f"{name} decoded to {value!r}")
    return float(value)


def _int(signals: Mapping[str, object], name: str) -> int:
    return int(_float(signals, name))


class CanCodec:
    """Encode typed messages to :class:`can.Message` and check/decode received frames.

    Build it once (:func:`default_codec`); it holds the parsed DBC.
    """

    def __init__(self, dbc_path: Path | str = DBC_PATH) -> None:
        try:
            db = cantools.database.load_file(str(dbc_path), strict=True)
        except Exception as exc:  # cantools raises several parse error types
            raise CanMessageError(f"cannot load DBC {dbc_path}: {exc}") from exc
        if not isinstance(db, Database):
            raise CanMessageError(f"{dbc_path} is not a CAN database")
        self.database: Database = db
        self._steer = self._message(STEERING_CMD_ID, "STEERING_CMD")
        self._state = self._message(VEHICLE_STATE_ID, "VEHICLE_STATE")
        self._status = {
            SYSTEM_STATUS_ID: self._message(SYSTEM_STATUS_ID, "SYSTEM_STATUS"),
            SIM_STATUS_ID: self._message(SIM_STATUS_ID, "SIM_STATUS"),
        }
        self._by_id: dict[int, DbcMessage] = {
            STEERING_CMD_ID: self._steer,
            VEHICLE_STATE_ID: self._state,
            **self._status,
        }

    def _message(self, frame_id: int, name: str) -> DbcMessage:
        try:
            msg = self.database.get_message_by_frame_id(frame_id)
        except KeyError as exc:
            raise CanMessageError(f"DBC has no message with id 0x{frame_id:X} ({name})") from exc
        if msg.name != name or msg.length != FRAME_DLC:
            raise CanMessageError(f"DBC message 0x{frame_id:X} must be {name} with DLC 8")
        return msg

    @property
    def known_ids(self) -> frozenset[int]:
        return frozenset(self._by_id)

    def name_of(self, arbitration_id: int) -> str:
        msg = self._by_id.get(arbitration_id)
        return msg.name if msg is not None else f"0x{arbitration_id:X}"

    # ------------------------------------------------------------------ encode

    def encode(self, payload: CanPayload) -> can.Message:
        """Encode a typed message into a classic CAN frame with checksum.

        Raises CanMessageError for values the wire cannot carry (command index out of
        0..10, request outside [-1, 1] or inconsistent with the index, negative speed, ...).
        """
        if isinstance(payload, SteeringCommand):
            frame_id, signals = STEERING_CMD_ID, self._steer_signals(payload)
        elif isinstance(payload, VehicleState):
            frame_id, signals = VEHICLE_STATE_ID, self._state_signals(payload)
        elif isinstance(payload, Status):
            frame_id = SYSTEM_STATUS_ID if payload.node is Node.SYSTEM else SIM_STATUS_ID
            signals = self._status_signals(payload)
        else:  # pragma: no cover - guarded by the type checker
            raise CanMessageError(f"cannot encode {type(payload).__name__}")
        try:
            data = bytearray(self._by_id[frame_id].encode(signals, strict=True))
        except Exception as exc:  # cantools EncodeError / ValueError on out-of-range values
            raise CanMessageError(f"cannot encode {self.name_of(frame_id)}: {exc}") from exc
        data[0] = frame_checksum(frame_id, data)
        return can.Message(
            arbitration_id=frame_id, data=data, is_extended_id=False, dlc=FRAME_DLC
        )

    @staticmethod
    def _steer_signals(cmd: SteeringCommand) -> dict[str, int | float]:
        if not math.isfinite(cmd.request) or abs(cmd.request) > 1.0:
            raise CanMessageError(f"steering request must be in [-1, 1], got {cmd.request}")
        if cmd.command_index is None:
            index = NO_COMMAND_INDEX
        else:
            index = cmd.command_index
            if not 0 <= index < NUM_COMMANDS:
                raise CanMessageError(f"steering command index must be 0..10, got {index}")
            if abs(command_request(index) - cmd.request) > REQUEST_STEP:
                raise CanMessageError(
                    f"steering request {cmd.request} does not match command index {index}"
                )
        if cmd.frame_seq < 0:
            raise CanMessageError(f"frame_seq must be >= 0, got {cmd.frame_seq}")
        return {
            "STEER_CRC": 0,
            "STEER_COUNTER": cmd.counter % COUNTER_MODULO,
            "STEER_CMD_INDEX": index,
            "STEER_REQUEST": round(cmd.request / REQUEST_STEP) * REQUEST_STEP,
            "STEER_FRAME_SEQ": cmd.frame_seq % FRAME_SEQ_MODULO,
        }

    @staticmethod
    def _state_signals(state: VehicleState) -> dict[str, int | float]:
        for name, value in (("speed_mps", state.speed_mps), ("steer_angle_rad", state.steer_angle_rad)):
            if not math.isfinite(value):
                raise CanMessageError(f"VehicleState.{name} must be finite, got {value}")
        if state.frame_seq < 0:
            raise CanMessageError(f"frame_seq must be >= 0, got {state.frame_seq}")
        return {
            "VS_CRC": 0,
            "VS_COUNTER": state.counter % COUNTER_MODULO,
            "VS_EPISODE_RESET": int(state.episode_reset),
            "VS_EPISODE_DONE": int(state.episode_done),
            "VS_EPS_FAULT": int(state.eps_fault),
            "VS_SPEED": round(state.speed_mps, 2),
            "VS_STEER_ANGLE": round(state.steer_angle_rad, 4),
            "VS_FRAME_SEQ": state.frame_seq % STATE_FRAME_SEQ_MODULO,
        }

    @staticmethod
    def _status_signals(status: Status) -> dict[str, int | float]:
        return {
            "ST_CRC": 0,
            "ST_COUNTER": status.counter % COUNTER_MODULO,
            "ST_NODE_STATE": int(status.state),
            "ST_REJ_CHECKSUM": _saturate(status.rejected_checksum, 255),
            "ST_REJ_COUNTER": _saturate(status.rejected_counter, 255),
            "ST_REJ_OTHER": _saturate(status.rejected_other, 255),
            "ST_WATCHDOG_TRIPS": _saturate(status.watchdog_trips, 255),
            "ST_UPTIME": _saturate(status.uptime_s, 65535),
        }

    # ------------------------------------------------------------------ decode

    def check(self, frame: can.Message) -> CanPayload | Rejection:
        """Decode a received frame, or say why it is not one of ours. Never raises."""
        frame_id = frame.arbitration_id
        if frame.is_error_frame or frame.is_remote_frame or frame.is_extended_id or frame.is_fd:
            return Rejection(RejectReason.BAD_FRAME, "error, remote, extended or FD frame", frame_id)
        dbc_msg = self._by_id.get(frame_id)
        if dbc_msg is None:
            return Rejection(RejectReason.UNKNOWN_ID, f"unknown id 0x{frame_id:X}", frame_id)
        data = bytes(frame.data)
        if frame.dlc != FRAME_DLC or len(data) != FRAME_DLC:
            return Rejection(
                RejectReason.BAD_DLC,
                f"{dbc_msg.name}: dlc {frame.dlc} with {len(data)} data bytes, expected 8",
                frame_id,
            )
        expected = frame_checksum(frame_id, data)
        if data[0] != expected:
            return Rejection(
                RejectReason.BAD_CHECKSUM,
                f"{dbc_msg.name}: checksum 0x{data[0]:02X}, expected 0x{expected:02X}",
                frame_id,
            )
        try:
            sig = dbc_msg.decode(data, decode_choices=False, scaling=True)
        except Exception as exc:  # cantools DecodeError: unreachable for DLC 8, kept as a net
            return Rejection(RejectReason.BAD_DLC, f"{dbc_msg.name}: {exc}", frame_id)
        assert isinstance(sig, dict)
        if frame_id == STEERING_CMD_ID:
            return self._steer_from(sig, frame_id)
        if frame_id == VEHICLE_STATE_ID:
            return self._state_from(sig)
        return self._status_from(sig, frame_id)

    def decode(self, frame: can.Message) -> CanPayload:
        """Decode a received frame; raise CanMessageError naming the reason otherwise."""
        result = self.check(frame)
        if isinstance(result, Rejection):
            raise CanMessageError(f"{result.reason.value}: {result.detail}")
        return result

    @staticmethod
    def _steer_from(sig: Mapping[str, object], frame_id: int) -> SteeringCommand | Rejection:
        index = _int(sig, "STEER_CMD_INDEX")
        request = _float(sig, "STEER_REQUEST")
        if abs(request) > 1.0 + REQUEST_STEP / 2:
            return Rejection(RejectReason.OUT_OF_RANGE, f"STEER_REQUEST {request:.4f}", frame_id)
        request = max(-1.0, min(1.0, request))
        command_index: int | None
        if index == NO_COMMAND_INDEX:
            command_index = None
        elif index < NUM_COMMANDS:
            if abs(command_request(index) - request) > REQUEST_STEP * 1.5:
                return Rejection(
                    RejectReason.OUT_OF_RANGE,
                    f"STEER_REQUEST {request:.4f} does not match STEER_CMD_INDEX {index}",
                    frame_id,
                )
            command_index = index
            request = command_request(index)
        else:
            return Rejection(RejectReason.OUT_OF_RANGE, f"STEER_CMD_INDEX {index}", frame_id)
        return SteeringCommand(
            request=request,
            frame_seq=_int(sig, "STEER_FRAME_SEQ"),
            command_index=command_index,
            counter=_int(sig, "STEER_COUNTER"),
        )

    @staticmethod
    def _state_from(sig: Mapping[str, object]) -> VehicleState:
        return VehicleState(
            speed_mps=_float(sig, "VS_SPEED"),
            steer_angle_rad=_float(sig, "VS_STEER_ANGLE"),
            frame_seq=_int(sig, "VS_FRAME_SEQ"),
            episode_reset=bool(_int(sig, "VS_EPISODE_RESET")),
            episode_done=bool(_int(sig, "VS_EPISODE_DONE")),
            eps_fault=bool(_int(sig, "VS_EPS_FAULT")),
            counter=_int(sig, "VS_COUNTER"),
        )

    @staticmethod
    def _status_from(sig: Mapping[str, object], frame_id: int) -> Status | Rejection:
        raw_state = _int(sig, "ST_NODE_STATE")
        try:
            state = NodeState(raw_state)
        except ValueError:
            return Rejection(RejectReason.OUT_OF_RANGE, f"ST_NODE_STATE {raw_state}", frame_id)
        return Status(
            node=Node.SYSTEM if frame_id == SYSTEM_STATUS_ID else Node.SIMULATOR,
            state=state,
            rejected_checksum=_int(sig, "ST_REJ_CHECKSUM"),
            rejected_counter=_int(sig, "ST_REJ_COUNTER"),
            rejected_other=_int(sig, "ST_REJ_OTHER"),
            watchdog_trips=_int(sig, "ST_WATCHDOG_TRIPS"),
            uptime_s=_int(sig, "ST_UPTIME"),
            counter=_int(sig, "ST_COUNTER"),
        )


@functools.cache
def default_codec() -> CanCodec:
    """The process-wide codec over the packaged DBC, parsed on first use."""
    return CanCodec(DBC_PATH)
