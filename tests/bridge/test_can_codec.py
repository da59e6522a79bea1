"""The CAN codec: golden frames, rejections by reason, counters, and fuzzing of received frames."""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass, replace
from pathlib import Path

import can
import cantools
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from bridge.can_codec import (
    DBC_PATH,
    MESSAGES,
    SIM_STATUS_ID,
    STEERING_CMD_ID,
    SYSTEM_STATUS_ID,
    VEHICLE_STATE_ID,
    CanCodec,
    Choice,
    Counter,
    CounterCheck,
    CounterVerdict,
    Flag,
    MessageSpec,
    Node,
    NodeState,
    Rejection,
    RejectReason,
    RollingCounter,
    Rounded,
    Saturating,
    SeqNumber,
    Status,
    SteeringCommand,
    VehicleState,
    command_request,
    crc8_sae_j1850,
    default_codec,
    extend_seq,
    frame_checksum,
    seq_is_older,
)
from bridge.errors import CanMessageError

OUR_IDS = (STEERING_CMD_ID, VEHICLE_STATE_ID, SYSTEM_STATUS_ID, SIM_STATUS_ID)


def crc8_reference(data: bytes) -> int:
    """Bit-by-bit CRC-8 SAE-J1850 (poly 0x1D, init 0xFF, xorout 0xFF), independent of the table."""
    crc = 0xFF
    for byte in data:
        crc ^= byte
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1D) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
    return crc ^ 0xFF


def frame(arbitration_id: int, data: bytes, **flags: bool) -> can.Message:
    return can.Message(arbitration_id=arbitration_id, data=data, is_extended_id=False, **flags)


def with_crc(arbitration_id: int, payload7: bytes) -> bytes:
    """A frame body with a correct checksum byte, computed by the reference CRC."""
    id_bytes = bytes((arbitration_id & 0xFF, arbitration_id >> 8))
    return bytes((crc8_reference(id_bytes + payload7),)) + payload7


@pytest.fixture(scope="module")
def codec() -> CanCodec:
    return default_codec()


# --------------------------------------------------------------------------- checksum


def test_crc8_sae_j1850_check_value() -> None:
    # The catalogued check value of CRC-8/SAE-J1850 over ASCII "123456789".
    assert crc8_sae_j1850(b"123456789") == 0x4B
    assert crc8_reference(b"123456789") == 0x4B


@given(st.binary(max_size=64))
def test_table_crc_matches_bitwise_reference(data: bytes) -> None:
    assert crc8_sae_j1850(data) == crc8_reference(data)


def test_checksum_covers_the_arbitration_id() -> None:
    body = bytes(8)
    assert frame_checksum(STEERING_CMD_ID, body) != frame_checksum(VEHICLE_STATE_ID, body)


# --------------------------------------------------------------------------- golden vectors

# Hand-derived layouts (Intel byte order): byte 0 CRC, byte 1 = counter | index << 4 (or flags),
# then the signals as the DBC places them. The CRC byte is cross-checked with the reference.
GOLDEN = [
    pytest.param(
        SteeringCommand.from_index(0, frame_seq=7, counter=0),
        STEERING_CMD_ID,
        "09 00 10 27 07 00 00 00",  # u=+1.0 -> raw 10000 = 0x2710
        id="steer-index0-full-left",
    ),
    pytest.param(
        SteeringCommand.from_index(8, frame_seq=7, counter=8),
        STEERING_CMD_ID,
        "1a 88 90 e8 07 00 00 00",  # u=-0.6 -> raw -6000 = 0xE890
        id="steer-index8-right",
    ),
    pytest.param(
        SteeringCommand.from_index(5, frame_seq=0x01020304, counter=15),
        STEERING_CMD_ID,
        None,
        id="steer-straight-seq-bytes",
    ),
    pytest.param(
        VehicleState(
            speed_mps=12.34,
            steer_angle_rad=-0.1234,
            frame_seq=70000,  # low 16 bits 4464 = 0x1170
            episode_reset=True,
            episode_done=False,
            eps_fault=True,
            counter=5,
        ),
        VEHICLE_STATE_ID,
        None,
        id="vehicle-state-flags",
    ),
    pytest.param(
        Status(Node.SIMULATOR, NodeState.FAULT, 300, 2, 3, 4, 100000, counter=9),
        SIM_STATUS_ID,
        None,
        id="sim-status-saturating",
    ),
]

EXPECTED_BODIES = {
    "steer-straight-seq-bytes": "5f 00 00 04 03 02 01".replace(" ", ""),
    "vehicle-state-flags": "55 d2 04 2e fb 70 11".replace(" ", ""),
    "sim-status-saturating": "39 ff 02 03 04 ff ff".replace(" ", ""),
}


@pytest.mark.parametrize(("payload", "frame_id", "hex_data"), GOLDEN)
def test_golden_encode(
    codec: CanCodec,
    payload: object,
    frame_id: int,
    hex_data: str | None,
    request: pytest.FixtureRequest,
) -> None:
    msg = codec.encode(payload)  # type: ignore[arg-type]
    assert msg.arbitration_id == frame_id
    assert not msg.is_extended_id and msg.dlc == 8
    case = request.node.callspec.id
    if hex_data is None:
        body = bytes.fromhex(EXPECTED_BODIES[case])
        expected = with_crc(frame_id, body)
    else:
        expected = bytes.fromhex(hex_data)
        assert expected[0] == with_crc(frame_id, expected[1:])[0]
    assert bytes(msg.data) == expected


def test_golden_decode_of_literal_frames(codec: CanCodec) -> None:
    assert codec.decode(
        frame(STEERING_CMD_ID, bytes.fromhex("1a8890e807000000"))
    ) == SteeringCommand(request=-0.6, frame_seq=7, command_index=8, counter=8)
    state = codec.decode(
        frame(VEHICLE_STATE_ID, with_crc(VEHICLE_STATE_ID, bytes.fromhex("55d2042efb7011")))
    )
    assert isinstance(state, VehicleState)
    assert state.speed_mps == pytest.approx(12.34)
    assert state.steer_angle_rad == pytest.approx(-0.1234)
    assert (
        state.frame_seq,
        state.episode_reset,
        state.episode_done,
        state.eps_fault,
        state.counter,
    ) == (
        0x1170,
        True,
        False,
        True,
        5,
    )
    status = codec.decode(
        frame(SYSTEM_STATUS_ID, with_crc(SYSTEM_STATUS_ID, bytes.fromhex("11010203040a00")))
    )
    assert status == Status(Node.SYSTEM, NodeState.RUNNING, 1, 2, 3, 4, 10, counter=1)


def test_cantools_reads_our_frames_with_the_dbc(codec: CanCodec) -> None:
    db = cantools.database.load_file(str(DBC_PATH))
    assert isinstance(db, cantools.database.can.Database)
    msg = codec.encode(SteeringCommand.from_index(3, frame_seq=123456, counter=4))
    signals = db.decode_message(msg.arbitration_id, bytes(msg.data), decode_choices=False)
    assert isinstance(signals, dict)
    assert signals["STEER_CMD_INDEX"] == 3
    assert signals["STEER_REQUEST"] == pytest.approx(0.4)
    assert signals["STEER_FRAME_SEQ"] == 123456
    assert signals["STEER_COUNTER"] == 4


def test_command_request_matches_the_paper_convention() -> None:
    assert [command_request(i) for i in range(11)] == pytest.approx(
        [1 - 2 * i / 10 for i in range(11)]
    )
    assert command_request(0) == 1.0 and command_request(5) == 0.0 and command_request(10) == -1.0
    with pytest.raises(ValueError):
        command_request(11)


def test_frame_seq_wraps_modulo_2_32(codec: CanCodec) -> None:
    decoded = codec.decode(codec.encode(SteeringCommand.from_index(5, frame_seq=2**32 + 5)))
    assert isinstance(decoded, SteeringCommand)
    assert decoded.frame_seq == 5


def test_continuous_request_round_trips_within_one_step(codec: CanCodec) -> None:
    decoded = codec.decode(codec.encode(SteeringCommand(request=0.33333, frame_seq=1)))
    assert isinstance(decoded, SteeringCommand)
    assert decoded.command_index is None
    assert decoded.request == pytest.approx(0.3333, abs=1e-9)


# --------------------------------------------------------------------------- rejections


def _good_steer(codec: CanCodec) -> bytes:
    return bytes(codec.encode(SteeringCommand.from_index(2, frame_seq=9, counter=1)).data)


def test_unknown_id_is_rejected(codec: CanCodec) -> None:
    result = codec.check(frame(0x123, bytes(8)))
    assert isinstance(result, Rejection) and result.reason is RejectReason.UNKNOWN_ID


def test_bad_dlc_is_rejected(codec: CanCodec) -> None:
    result = codec.check(frame(STEERING_CMD_ID, _good_steer(codec)[:7]))
    assert isinstance(result, Rejection) and result.reason is RejectReason.BAD_DLC


@pytest.mark.parametrize("byte", range(8))
def test_any_corrupted_byte_fails_the_checksum(codec: CanCodec, byte: int) -> None:
    data = bytearray(_good_steer(codec))
    data[byte] ^= 0x10
    result = codec.check(frame(STEERING_CMD_ID, bytes(data)))
    assert isinstance(result, Rejection) and result.reason is RejectReason.BAD_CHECKSUM


def test_frame_copied_under_another_id_fails_the_checksum(codec: CanCodec) -> None:
    result = codec.check(frame(VEHICLE_STATE_ID, _good_steer(codec)))
    assert isinstance(result, Rejection) and result.reason is RejectReason.BAD_CHECKSUM


@pytest.mark.parametrize(
    "flags",
    [
        {"is_extended_id": True},
        {"is_remote_frame": True},
        {"is_error_frame": True},
        {"is_fd": True},
    ],
)
def test_foreign_frame_types_are_rejected(codec: CanCodec, flags: dict[str, bool]) -> None:
    kwargs = {"is_extended_id": False, **flags}
    data = b"" if flags.get("is_remote_frame") else _good_steer(codec)
    msg = can.Message(arbitration_id=STEERING_CMD_ID, data=data, dlc=8, **kwargs)
    result = codec.check(msg)
    assert isinstance(result, Rejection) and result.reason is RejectReason.BAD_FRAME


@pytest.mark.parametrize(
    ("body", "what"),
    [
        ("c0 10 27 07 00 00 00", "index 12"),  # counter 0, index 12: no such command
        ("f0 20 4e 07 00 00 00", "request 2.0"),  # index 15 (none), raw 20000
        ("00 00 00 07 00 00 00", "index 0 with u=0"),  # index/request mismatch
    ],
)
def test_out_of_range_steering_values_are_rejected(codec: CanCodec, body: str, what: str) -> None:
    data = with_crc(STEERING_CMD_ID, bytes.fromhex(body))
    result = codec.check(frame(STEERING_CMD_ID, data))
    assert isinstance(result, Rejection), what
    assert result.reason is RejectReason.OUT_OF_RANGE
    with pytest.raises(CanMessageError, match="out_of_range"):
        codec.decode(frame(STEERING_CMD_ID, data))


def test_unknown_node_state_is_rejected(codec: CanCodec) -> None:
    data = with_crc(SIM_STATUS_ID, bytes.fromhex("70000000000000"))  # state 7
    result = codec.check(frame(SIM_STATUS_ID, data))
    assert isinstance(result, Rejection) and result.reason is RejectReason.OUT_OF_RANGE


def test_decode_raises_with_the_reason(codec: CanCodec) -> None:
    with pytest.raises(CanMessageError, match="unknown_id"):
        codec.decode(frame(0x7FF, bytes(8)))
    with pytest.raises(CanMessageError, match="bad_checksum"):
        codec.decode(frame(STEERING_CMD_ID, bytes(8)))


@pytest.mark.parametrize(
    "payload",
    [
        SteeringCommand(request=0.0, frame_seq=1, command_index=11),
        SteeringCommand(request=1.5, frame_seq=1),
        SteeringCommand(request=math.nan, frame_seq=1),
        SteeringCommand(request=0.5, frame_seq=1, command_index=0),
        SteeringCommand(request=0.0, frame_seq=-1, command_index=5),
        VehicleState(speed_mps=-1.0, steer_angle_rad=0.0),
        VehicleState(speed_mps=1.0, steer_angle_rad=math.inf),
        VehicleState(speed_mps=1.0, steer_angle_rad=4.0),
    ],
)
def test_encode_refuses_what_the_wire_cannot_carry(codec: CanCodec, payload: object) -> None:
    with pytest.raises(CanMessageError):
        codec.encode(payload)  # type: ignore[arg-type]


def test_broken_dbc_gives_a_clear_error(tmp_path: object) -> None:
    import pathlib

    bad = pathlib.Path(str(tmp_path)) / "broken.dbc"
    bad.write_text("BO_ this is not a dbc\n")
    with pytest.raises(CanMessageError, match="broken.dbc"):
        CanCodec(bad)


# --------------------------------------------------------------------------- counters, sequences


def test_rolling_counter_wraps_after_15() -> None:
    counter = RollingCounter(14)
    assert [counter.next() for _ in range(4)] == [14, 15, 0, 1]


def test_counter_check_verdicts_and_lost_frames() -> None:
    check = CounterCheck()
    assert check.classify(9) is CounterVerdict.FRESH  # first frame: anything
    check.accept(9)
    assert check.classify(9) is CounterVerdict.DUPLICATE
    assert check.classify(10) is CounterVerdict.FRESH
    assert check.classify(0) is CounterVerdict.FRESH  # delta 7
    assert check.classify(1) is CounterVerdict.STALE  # delta 8
    assert check.classify(8) is CounterVerdict.STALE  # delta 15 = one behind
    check.accept(12)  # skipped 10, 11
    assert check.lost == 2
    check.resync()
    assert check.classify(12) is CounterVerdict.FRESH


def test_seq_is_older_across_the_wrap() -> None:
    top = 2**32 - 1
    assert seq_is_older(5, 6)
    assert not seq_is_older(6, 5)
    assert not seq_is_older(5, 5)
    assert seq_is_older(top, 0)  # 0 follows 4294967295
    assert not seq_is_older(0, top)


@given(st.integers(min_value=0, max_value=2**40), st.integers(min_value=-30000, max_value=30000))
def test_extend_seq_recovers_the_full_number(reference: int, offset: int) -> None:
    actual = max(0, reference + offset)
    assert extend_seq(actual & 0xFFFF, reference) == actual


# --------------------------------------------------------------------------- properties


@given(
    index=st.integers(0, 10),
    frame_seq=st.integers(0, 2**40),
    counter=st.integers(0, 100),
)
def test_steering_round_trip(index: int, frame_seq: int, counter: int) -> None:
    codec = default_codec()
    decoded = codec.decode(codec.encode(SteeringCommand.from_index(index, frame_seq, counter)))
    assert decoded == SteeringCommand(
        command_request(index), frame_seq % 2**32, index, counter % 16
    )


@given(
    speed=st.floats(0, 655.35),
    angle=st.floats(-3.2767, 3.2767),
    frame_seq=st.integers(0, 2**33),
    flags=st.tuples(st.booleans(), st.booleans(), st.booleans()),
)
def test_vehicle_state_round_trip(
    speed: float, angle: float, frame_seq: int, flags: tuple[bool, bool, bool]
) -> None:
    codec = default_codec()
    sent = VehicleState(speed, angle, frame_seq, *flags)
    got = codec.decode(codec.encode(sent))
    assert isinstance(got, VehicleState)
    assert got.speed_mps == pytest.approx(speed, abs=0.005 + 1e-9)
    assert got.steer_angle_rad == pytest.approx(angle, abs=0.00005 + 1e-9)
    assert got.frame_seq == frame_seq % 2**16
    assert (got.episode_reset, got.episode_done, got.eps_fault) == flags


def _within_limits(result: object) -> None:
    if isinstance(result, Rejection):
        assert isinstance(result.reason, RejectReason)
        return
    if isinstance(result, SteeringCommand):
        assert -1.0 <= result.request <= 1.0
        assert result.command_index is None or 0 <= result.command_index <= 10
        if result.command_index is not None:
            assert result.request == command_request(result.command_index)
        assert 0 <= result.frame_seq < 2**32
        assert 0 <= result.counter < 16
    elif isinstance(result, VehicleState):
        assert 0.0 <= result.speed_mps <= 655.35 + 1e-9
        assert abs(result.steer_angle_rad) <= 3.2768
        assert 0 <= result.frame_seq < 2**16 and 0 <= result.counter < 16
    elif isinstance(result, Status):
        assert isinstance(result.state, NodeState)
        for value in (
            result.rejected_checksum,
            result.rejected_counter,
            result.rejected_other,
            result.watchdog_trips,
        ):
            assert 0 <= value <= 255
        assert 0 <= result.uptime_s <= 65535 and 0 <= result.counter < 16
    else:  # pragma: no cover - would be a codec bug
        raise AssertionError(f"unexpected decode result {result!r}")


@settings(max_examples=400)
@given(
    arbitration_id=st.one_of(st.sampled_from(OUR_IDS), st.integers(0, 0x7FF)),
    data=st.binary(max_size=8),
    extended=st.booleans(),
    remote=st.booleans(),
)
def test_fuzz_random_frames_never_crash(
    arbitration_id: int, data: bytes, extended: bool, remote: bool
) -> None:
    msg = can.Message(
        arbitration_id=arbitration_id,
        data=data,
        is_extended_id=extended,
        is_remote_frame=remote and not data,
    )
    _within_limits(default_codec().check(msg))


@settings(max_examples=600)
@given(arbitration_id=st.sampled_from(OUR_IDS), payload=st.binary(min_size=7, max_size=7))
def test_fuzz_frames_with_valid_checksum_decode_within_limits(
    arbitration_id: int, payload: bytes
) -> None:
    # A correct CRC gets random payloads past the checksum, down to the signal checks.
    result = default_codec().check(frame(arbitration_id, with_crc(arbitration_id, payload)))
    _within_limits(result)
    if isinstance(result, Rejection):
        assert result.reason is RejectReason.OUT_OF_RANGE


# --------------------------------------------------------------------------- the message table

ODOMETER_DBC = """VERSION ""

NS_ :
\tCM_

BS_:

BU_: SENSOR SYSTEM_PC

BO_ 1024 ODOMETER: 8 SENSOR
 SG_ ODO_CRC : 0|8@1+ (1,0) [0|255] "" SYSTEM_PC
 SG_ ODO_COUNTER : 8|4@1+ (1,0) [0|15] "" SYSTEM_PC
 SG_ ODO_GEAR : 12|3@1+ (1,0) [0|7] "" SYSTEM_PC
 SG_ ODO_PARKED : 15|1@1+ (1,0) [0|1] "" SYSTEM_PC
 SG_ ODO_DISTANCE : 16|24@1+ (0.1,0) [0|1677721.5] "m" SYSTEM_PC
 SG_ ODO_TRIP : 40|8@1+ (1,0) [0|255] "" SYSTEM_PC
 SG_ ODO_STOPS : 48|16@1+ (1,0) [0|65535] "" SYSTEM_PC
"""
ODOMETER_ID = 0x400


class Gear(enum.IntEnum):
    PARK = 0
    DRIVE = 1
    REVERSE = 2


@dataclass(frozen=True)
class Odometer:
    """A message the project does not have: declared in a test-only table and DBC."""

    distance_m: float
    gear: Gear
    parked: bool
    trip: int
    stops: int
    counter: int = 0


ODOMETER_TABLE = (
    MessageSpec(
        ODOMETER_ID,
        "ODOMETER",
        Odometer,
        checksum="ODO_CRC",
        fields=(
            Rounded("distance_m", "ODO_DISTANCE", digits=1),
            Choice("gear", "ODO_GEAR", Gear),
            Flag("parked", "ODO_PARKED"),
            SeqNumber("trip", "ODO_TRIP", 256),
            Saturating("stops", "ODO_STOPS", 65535),
            Counter("counter", "ODO_COUNTER"),
        ),
    ),
)


def _codec_from(tmp_path: Path, dbc: str, table: tuple[MessageSpec, ...]) -> CanCodec:
    path = tmp_path / "test.dbc"
    path.write_text(dbc)
    return CanCodec(path, table)


def test_a_new_message_is_one_table_entry_plus_its_dbc(tmp_path: Path) -> None:
    codec = _codec_from(tmp_path, ODOMETER_DBC, ODOMETER_TABLE)
    sent = Odometer(1234.56, Gear.REVERSE, True, trip=300, stops=70000, counter=17)
    msg = codec.encode(sent)
    assert (msg.arbitration_id, msg.dlc, msg.is_extended_id) == (ODOMETER_ID, 8, False)
    # byte 1: counter 17 % 16 = 1, gear 2 << 4, parked 1 << 7; distance 12346 = 0x00303A (0.1 m
    # steps); trip 300 % 256 = 44 = 0x2C; stops saturated at 65535
    body = bytes.fromhex("a13a30002cffff")
    assert bytes(msg.data) == with_crc(ODOMETER_ID, body)
    assert codec.name_of(ODOMETER_ID) == "ODOMETER" and codec.known_ids == {ODOMETER_ID}
    got = codec.decode(msg)
    assert isinstance(got, Odometer) and got.distance_m == pytest.approx(1234.6, abs=1e-9)
    assert replace(got, distance_m=0.0) == Odometer(0.0, Gear.REVERSE, True, 44, 65535, 1)
    assert type(got.gear) is Gear and got.parked is True
    unknown_gear = with_crc(ODOMETER_ID, bytes.fromhex("513a30002cffff"))  # gear 5
    result = codec.check(frame(ODOMETER_ID, unknown_gear))
    assert result == Rejection(RejectReason.OUT_OF_RANGE, "ODO_GEAR 5", ODOMETER_ID)
    with pytest.raises(CanMessageError, match="finite"):
        codec.encode(Odometer(math.nan, Gear.PARK, False, 0, 0))
    with pytest.raises(CanMessageError, match="no message in the table"):
        codec.encode(SteeringCommand.from_index(5, frame_seq=1))


@pytest.mark.parametrize(
    ("table", "match"),
    [
        pytest.param(
            (replace(ODOMETER_TABLE[0], fields=ODOMETER_TABLE[0].fields[:-1]),),
            "the table maps signals",
            id="dbc-signal-not-mapped",
        ),
        pytest.param(
            (
                replace(
                    ODOMETER_TABLE[0],
                    fields=(*ODOMETER_TABLE[0].fields[:-1], Counter("counter", "ODO_COUNT")),
                ),
            ),
            "the table maps signals",
            id="signal-not-in-dbc",
        ),
        pytest.param(
            (replace(ODOMETER_TABLE[0], fields=ODOMETER_TABLE[0].fields[1:]),),
            "the table maps signals",
            id="field-dropped-with-its-signal",
        ),
        pytest.param(
            (replace(ODOMETER_TABLE[0], checksum="ODO_TRIP"),),
            "the table maps signals",
            id="checksum-named-twice",
        ),
        pytest.param(
            (replace(ODOMETER_TABLE[0], fixed={"gear": Gear.PARK}),),
            "the table maps fields",
            id="field-mapped-and-fixed",
        ),
        pytest.param(
            (replace(ODOMETER_TABLE[0], name="ODOMETER_2"),),
            "must be ODOMETER_2",
            id="name-differs",
        ),
        pytest.param(
            (replace(ODOMETER_TABLE[0], frame_id=0x401),),
            "no message with id 0x401",
            id="id-not-in-dbc",
        ),
        pytest.param((ODOMETER_TABLE[0], ODOMETER_TABLE[0]), "declared twice", id="id-twice"),
    ],
)
def test_a_table_that_disagrees_with_the_dbc_is_refused(
    tmp_path: Path, table: tuple[MessageSpec, ...], match: str
) -> None:
    with pytest.raises(CanMessageError, match=match):
        _codec_from(tmp_path, ODOMETER_DBC, table)


def test_the_checksum_signal_must_be_byte_0(tmp_path: Path) -> None:
    moved = ODOMETER_DBC.replace("ODO_CRC : 0|8", "ODO_CRC : 56|8").replace(
        "ODO_STOPS : 48|16", "ODO_STOPS : 0|8"
    )
    with pytest.raises(CanMessageError, match="checksum signal ODO_CRC must be byte 0"):
        _codec_from(tmp_path, moved, ODOMETER_TABLE)


def test_the_packaged_table_covers_every_dbc_message(codec: CanCodec) -> None:
    assert codec.known_ids == {m.frame_id for m in codec.database.messages}
    assert [spec.frame_id for spec in MESSAGES] == list(OUR_IDS)
