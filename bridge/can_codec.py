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

The codec is table-driven: :data:`MESSAGES` declares each message once (frame id, DBC name,
typed dataclass, checksum signal, and which field maps to which DBC signal with what
conversion); the generic :meth:`CanCodec.encode` / :meth:`CanCodec.check` read that table and
cantools does the bit packing. A new message is one :class:`MessageSpec` in the table plus its
``BO_`` entry in the DBC; the codec refuses to build when the two disagree.
"""

from __future__ import annotations

import dataclasses
import enum
import functools
import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, ClassVar, Final, NamedTuple, Protocol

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
    id_bytes = bytes((arbitration_id & 0xFF, (arbitration_id >> 8) & 0xFF))
    return crc8_sae_j1850(id_bytes + data[1:])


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


class CanPayload(Protocol):
    """A typed message: a frozen dataclass with a rolling ``counter``, declared in a table."""

    __dataclass_fields__: ClassVar[dict[str, dataclasses.Field[Any]]]

    @property
    def counter(self) -> int: ...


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


# --------------------------------------------------------------------------- field <-> signal

SignalValues = dict[str, int | float]  # physical values by DBC signal name, to cantools
Decoded = Mapping[str, Any]  # the same from cantools (numbers only: decode_choices=False)


@dataclass(frozen=True, slots=True)
class Plain:
    """Dataclass field ``attr`` carried unchanged as the integer DBC signal ``signal``.

    The subclasses convert where field and signal differ. :meth:`put` writes a payload's signal
    values (CanMessageError for a value the wire cannot carry); :meth:`take` reads a received
    frame's field values, or returns a one-line detail when the contract forbids the value
    (the frame is then rejected as out of range).
    """

    attr: str
    signal: str

    @property
    def attrs(self) -> tuple[str, ...]:
        return (self.attr,)

    @property
    def signals(self) -> tuple[str, ...]:
        return (self.signal,)

    def put(self, payload: Any, out: SignalValues) -> None:
        out[self.signal] = int(getattr(payload, self.attr))

    def take(self, signals: Decoded, out: dict[str, Any]) -> str | None:
        out[self.attr] = int(signals[self.signal])
        return None


@dataclass(frozen=True, slots=True)
class Counter(Plain):
    """The 4-bit rolling counter: taken modulo 16 on the wire."""

    def put(self, payload: Any, out: SignalValues) -> None:
        out[self.signal] = getattr(payload, self.attr) % COUNTER_MODULO


@dataclass(frozen=True, slots=True)
class SeqNumber(Plain):
    """A sequence number >= 0, carried modulo ``modulo`` (its low bits)."""

    modulo: int = FRAME_SEQ_MODULO

    def put(self, payload: Any, out: SignalValues) -> None:
        value = getattr(payload, self.attr)
        if value < 0:
            raise CanMessageError(f"{self.attr} must be >= 0, got {value}")
        out[self.signal] = value % self.modulo


@dataclass(frozen=True, slots=True)
class Flag(Plain):
    """A bool field as a one-bit signal."""

    def take(self, signals: Decoded, out: dict[str, Any]) -> str | None:
        out[self.attr] = bool(int(signals[self.signal]))
        return None


@dataclass(frozen=True, slots=True)
class Rounded(Plain):
    """A finite float, rounded to ``digits`` decimals (the DBC factor) before cantools scales it;
    the signal's DBC range is the range check (cantools' strict encode)."""

    digits: int = 0

    def put(self, payload: Any, out: SignalValues) -> None:
        value = getattr(payload, self.attr)
        if not math.isfinite(value):
            raise CanMessageError(
                f"{type(payload).__name__}.{self.attr} must be finite, got {value}"
            )
        out[self.signal] = round(value, self.digits)

    def take(self, signals: Decoded, out: dict[str, Any]) -> str | None:
        out[self.attr] = float(signals[self.signal])
        return None


@dataclass(frozen=True, slots=True)
class Saturating(Plain):
    """A count clipped to 0 .. ``maximum`` on the wire, so a receiver reads "at least"."""

    maximum: int = 255

    def put(self, payload: Any, out: SignalValues) -> None:
        out[self.signal] = max(0, min(int(getattr(payload, self.attr)), self.maximum))


@dataclass(frozen=True, slots=True)
class Choice(Plain):
    """An :class:`enum.IntEnum` field; a received value outside the enum is out of range."""

    enum_type: type[enum.IntEnum] = enum.IntEnum

    def take(self, signals: Decoded, out: dict[str, Any]) -> str | None:
        raw = int(signals[self.signal])
        try:
            out[self.attr] = self.enum_type(raw)
        except ValueError:
            return f"{self.signal} {raw}"
        return None


@dataclass(frozen=True, slots=True)
class SteeringRequest:
    """``request`` and ``command_index`` of :class:`SteeringCommand`, one mapping as each checks
    the other. Sent: u in [-1, 1] rounded to the DBC step, index 0..10 with its u within one
    step, or 15 (none). Received: u within half a step of [-1, 1] (clamped); index 15 = none,
    0..10 with u within 1.5 steps of the command's u (then exactly that u), 11..14 refused.
    """

    request_signal: str
    index_signal: str

    @property
    def attrs(self) -> tuple[str, ...]:
        return ("request", "command_index")

    @property
    def signals(self) -> tuple[str, ...]:
        return (self.request_signal, self.index_signal)

    def put(self, payload: Any, out: SignalValues) -> None:
        request, index = payload.request, payload.command_index
        if not math.isfinite(request) or abs(request) > 1.0:
            raise CanMessageError(f"steering request must be in [-1, 1], got {request}")
        if index is not None and not 0 <= index < NUM_COMMANDS:
            raise CanMessageError(f"steering command index must be 0..10, got {index}")
        if index is not None and abs(command_request(index) - request) > REQUEST_STEP:
            raise CanMessageError(
                f"steering request {request} does not match command index {index}"
            )
        out[self.index_signal] = NO_COMMAND_INDEX if index is None else index
        out[self.request_signal] = round(request / REQUEST_STEP) * REQUEST_STEP

    def take(self, signals: Decoded, out: dict[str, Any]) -> str | None:
        index = int(signals[self.index_signal])
        request = float(signals[self.request_signal])
        if abs(request) > 1.0 + REQUEST_STEP / 2:
            return f"{self.request_signal} {request:.4f}"
        request = max(-1.0, min(1.0, request))
        if index == NO_COMMAND_INDEX:
            out["command_index"] = None
        elif index < NUM_COMMANDS:
            if abs(command_request(index) - request) > REQUEST_STEP * 1.5:
                return (
                    f"{self.request_signal} {request:.4f} does not match "
                    f"{self.index_signal} {index}"
                )
            out["command_index"] = index
            request = command_request(index)
        else:
            return f"{self.index_signal} {index}"
        out["request"] = request
        return None


class FieldMap(Protocol):
    """A field-to-signal mapping of a :class:`MessageSpec`, as :class:`Plain` describes it."""

    @property
    def attrs(self) -> tuple[str, ...]: ...
    @property
    def signals(self) -> tuple[str, ...]: ...
    def put(self, payload: Any, out: SignalValues) -> None: ...
    def take(self, signals: Decoded, out: dict[str, Any]) -> str | None: ...


@dataclass(frozen=True)
class MessageSpec:
    """One CAN message, declared once: what the codec needs beside its DBC entry.

    ``frame_id`` and ``name`` match the DBC's ``BO_`` line (DLC 8); ``checksum`` is the DBC
    signal in byte 0 (the CRC the codec fills in); ``fields`` map every other signal to fields
    of the dataclass ``payload``, in the order they are checked; ``fixed`` are fields the id
    implies (a heartbeat's sender): matched on encode, filled in on decode.
    """

    frame_id: int
    name: str
    payload: type[Any]
    checksum: str
    fields: tuple[FieldMap, ...]
    fixed: Mapping[str, Any] = field(default_factory=dict)


def _heartbeat(frame_id: int, name: str, node: Node) -> MessageSpec:
    """``SYSTEM_STATUS`` / ``SIM_STATUS``: one layout, the id says which node sent it."""
    return MessageSpec(
        frame_id,
        name,
        Status,
        checksum="ST_CRC",
        fields=(
            Choice("state", "ST_NODE_STATE", NodeState),
            Saturating("rejected_checksum", "ST_REJ_CHECKSUM", 255),
            Saturating("rejected_counter", "ST_REJ_COUNTER", 255),
            Saturating("rejected_other", "ST_REJ_OTHER", 255),
            Saturating("watchdog_trips", "ST_WATCHDOG_TRIPS", 255),
            Saturating("uptime_s", "ST_UPTIME", 65535),
            Counter("counter", "ST_COUNTER"),
        ),
        fixed={"node": node},
    )


MESSAGES: Final[tuple[MessageSpec, ...]] = (
    MessageSpec(
        STEERING_CMD_ID,
        "STEERING_CMD",
        SteeringCommand,
        checksum="STEER_CRC",
        fields=(
            SteeringRequest("STEER_REQUEST", "STEER_CMD_INDEX"),
            SeqNumber("frame_seq", "STEER_FRAME_SEQ", FRAME_SEQ_MODULO),
            Counter("counter", "STEER_COUNTER"),
        ),
    ),
    MessageSpec(
        VEHICLE_STATE_ID,
        "VEHICLE_STATE",
        VehicleState,
        checksum="VS_CRC",
        fields=(
            Rounded("speed_mps", "VS_SPEED", digits=2),
            Rounded("steer_angle_rad", "VS_STEER_ANGLE", digits=4),
            SeqNumber("frame_seq", "VS_FRAME_SEQ", STATE_FRAME_SEQ_MODULO),
            Flag("episode_reset", "VS_EPISODE_RESET"),
            Flag("episode_done", "VS_EPISODE_DONE"),
            Flag("eps_fault", "VS_EPS_FAULT"),
            Counter("counter", "VS_COUNTER"),
        ),
    ),
    _heartbeat(SYSTEM_STATUS_ID, "SYSTEM_STATUS", Node.SYSTEM),
    _heartbeat(SIM_STATUS_ID, "SIM_STATUS", Node.SIMULATOR),
)
"""The messages of the steering link, the table :class:`CanCodec` is built from."""


# --------------------------------------------------------------------------- codec


class _Entry(NamedTuple):
    """A :class:`MessageSpec` bound to its parsed DBC message, with its mappings' halves."""

    spec: MessageSpec
    dbc: DbcMessage
    puts: tuple[Callable[[Any, SignalValues], None], ...]
    takes: tuple[Callable[[Decoded, dict[str, Any]], str | None], ...]
    fixed: tuple[tuple[str, Any], ...]


class CanCodec:
    """Encode typed messages to :class:`can.Message` and check/decode received frames.

    Build it once (:func:`default_codec`); it holds the parsed DBC and the message table, and
    refuses a table that does not match the DBC (:class:`~bridge.errors.CanMessageError`).
    """

    def __init__(
        self, dbc_path: Path | str = DBC_PATH, messages: tuple[MessageSpec, ...] = MESSAGES
    ) -> None:
        try:
            db = cantools.database.load_file(str(dbc_path), strict=True)
        except Exception as exc:  # cantools raises several parse error types
            raise CanMessageError(f"cannot load DBC {dbc_path}: {exc}") from exc
        if not isinstance(db, Database):
            raise CanMessageError(f"{dbc_path} is not a CAN database")
        self.database: Database = db
        self._by_id: dict[int, _Entry] = {}
        self._by_type: dict[type, list[_Entry]] = {}
        for spec in messages:
            puts, takes = tuple(f.put for f in spec.fields), tuple(f.take for f in spec.fields)
            entry = _Entry(spec, self._message(spec), puts, takes, tuple(spec.fixed.items()))
            if spec.frame_id in self._by_id:
                raise CanMessageError(f"message id 0x{spec.frame_id:X} declared twice")
            same_type = self._by_type.setdefault(spec.payload, [])
            if any(e.spec.fixed == spec.fixed for e in same_type):
                raise CanMessageError(
                    f"{spec.name}: {spec.payload.__name__} needs fixed fields to tell its ids apart"
                )
            self._by_id[spec.frame_id] = entry
            same_type.append(entry)

    def _message(self, spec: MessageSpec) -> DbcMessage:
        """The DBC message of ``spec``, checked against the declaration."""
        frame_id, name = spec.frame_id, spec.name
        try:
            msg = self.database.get_message_by_frame_id(frame_id)
        except KeyError as exc:
            raise CanMessageError(f"DBC has no message with id 0x{frame_id:X} ({name})") from exc
        if msg.name != name or msg.length != FRAME_DLC:
            raise CanMessageError(f"DBC message 0x{frame_id:X} must be {name} with DLC 8")
        mapped = sorted([spec.checksum, *(s for f in spec.fields for s in f.signals)])
        in_dbc = sorted(s.name for s in msg.signals)
        if mapped != in_dbc:
            raise CanMessageError(f"{name}: the table maps signals {mapped}, the DBC has {in_dbc}")
        crc = msg.get_signal_by_name(spec.checksum)
        if (crc.start, crc.length, crc.byte_order, crc.is_signed) != (0, 8, "little_endian", False):
            raise CanMessageError(f"{name}: checksum signal {spec.checksum} must be byte 0")
        attrs = sorted([*(a for f in spec.fields for a in f.attrs), *spec.fixed])
        declared = sorted(f.name for f in dataclasses.fields(spec.payload) if f.init)
        if attrs != declared:
            raise CanMessageError(
                f"{name}: the table maps fields {attrs}, {spec.payload.__name__} has {declared}"
            )
        return msg

    @property
    def known_ids(self) -> frozenset[int]:
        return frozenset(self._by_id)

    def name_of(self, arbitration_id: int) -> str:
        entry = self._by_id.get(arbitration_id)
        return entry.spec.name if entry is not None else f"0x{arbitration_id:X}"

    # ------------------------------------------------------------------ encode

    def _entry_for(self, payload: object) -> _Entry:
        for entry in self._by_type.get(type(payload), ()):
            for attr, value in entry.fixed:  # a plain loop: all() over a generator costs 1 us
                if getattr(payload, attr) != value:
                    break
            else:
                return entry
        raise CanMessageError(f"no message in the table for {payload!r}")

    def encode(self, payload: CanPayload) -> can.Message:
        """Encode a typed message into a classic CAN frame with checksum.

        Raises CanMessageError for values the wire cannot carry (command index out of
        0..10, request outside [-1, 1] or inconsistent with the index, negative speed, ...).
        """
        entry = self._entry_for(payload)
        spec = entry.spec
        signals: SignalValues = {spec.checksum: 0}
        for put in entry.puts:
            put(payload, signals)
        try:
            data = bytearray(entry.dbc.encode(signals, strict=True))
        except Exception as exc:  # cantools EncodeError / ValueError on out-of-range values
            raise CanMessageError(f"cannot encode {spec.name}: {exc}") from exc
        data[0] = frame_checksum(spec.frame_id, data)
        return can.Message(
            arbitration_id=spec.frame_id, data=data, is_extended_id=False, dlc=FRAME_DLC
        )

    # ------------------------------------------------------------------ decode

    def check(self, frame: can.Message) -> CanPayload | Rejection:
        """Decode a received frame, or say why it is not one of ours. Never raises."""
        frame_id = frame.arbitration_id
        if frame.is_error_frame or frame.is_remote_frame or frame.is_extended_id or frame.is_fd:
            return Rejection(
                RejectReason.BAD_FRAME, "error, remote, extended or FD frame", frame_id
            )
        entry = self._by_id.get(frame_id)
        if entry is None:
            return Rejection(RejectReason.UNKNOWN_ID, f"unknown id 0x{frame_id:X}", frame_id)
        spec = entry.spec
        data = bytes(frame.data)
        if frame.dlc != FRAME_DLC or len(data) != FRAME_DLC:
            return Rejection(
                RejectReason.BAD_DLC,
                f"{spec.name}: dlc {frame.dlc} with {len(data)} data bytes, expected 8",
                frame_id,
            )
        expected = frame_checksum(frame_id, data)
        if data[0] != expected:
            return Rejection(
                RejectReason.BAD_CHECKSUM,
                f"{spec.name}: checksum 0x{data[0]:02X}, expected 0x{expected:02X}",
                frame_id,
            )
        try:
            sig = entry.dbc.decode(data, decode_choices=False, scaling=True)
        except Exception as exc:  # cantools DecodeError: unreachable for DLC 8, kept as a net
            return Rejection(RejectReason.BAD_DLC, f"{spec.name}: {exc}", frame_id)
        assert isinstance(sig, dict)
        values: dict[str, Any] = dict(spec.fixed)
        for take in entry.takes:
            detail = take(sig, values)
            if detail is not None:
                return Rejection(RejectReason.OUT_OF_RANGE, detail, frame_id)
        payload: CanPayload = spec.payload(**values)
        return payload

    def decode(self, frame: can.Message) -> CanPayload:
        """Decode a received frame; raise CanMessageError naming the reason otherwise."""
        result = self.check(frame)
        if isinstance(result, Rejection):
            raise CanMessageError(f"{result.reason.value}: {result.detail}")
        return result


@functools.cache
def default_codec() -> CanCodec:
    """The process-wide codec over the packaged DBC, parsed on first use."""
    return CanCodec(DBC_PATH)
