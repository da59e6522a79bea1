"""Both ends of the steering link over an in-process virtual bus: counting, lockstep, errors."""

from __future__ import annotations

import threading
import uuid
from collections.abc import Iterator

import can
import numpy as np
import pytest

from bridge.can_bus import CanBusConfig, opened_bus
from bridge.can_codec import (
    STEERING_CMD_ID,
    NodeState,
    SteeringCommand,
    VehicleState,
    default_codec,
)
from bridge.converter_box import ConverterBox, ConverterBoxConfig
from bridge.errors import CanBusError, CanMessageError
from bridge.steering_link import (
    SteeringReceiver,
    SteeringSender,
    VehicleStateReceiver,
    VehicleStateSender,
)
from simulator_pc.eps import Eps


@pytest.fixture
def channel() -> str:
    return f"link-{uuid.uuid4().hex}"


@pytest.fixture
def buses(channel: str) -> Iterator[tuple[can.BusABC, can.BusABC, can.BusABC]]:
    """System-side bus, simulator-side bus and a raw injector bus on one virtual channel."""
    opened = [can.Bus(interface="virtual", channel=channel) for _ in range(3)]
    try:
        yield opened[0], opened[1], opened[2]
    finally:
        for bus in opened:
            bus.shutdown()


def poll_until(receiver: SteeringReceiver, accepted: int, rounds: int = 50) -> int:
    total = 0
    for _ in range(rounds):
        total += receiver.poll(0.2)
        if total >= accepted:
            break
    return total


def test_sender_counts_and_receiver_feeds_the_eps(
    buses: tuple[can.BusABC, can.BusABC, can.BusABC],
) -> None:
    system_bus, sim_bus, _ = buses
    eps = Eps(0.4, 1e6, watchdog_s=5.0)
    tx = SteeringSender(system_bus)
    rx = SteeringReceiver(sim_bus, eps)
    for seq in range(40):  # 40 frames: the 4-bit counter wraps twice
        tx.send(seq % 11, seq)
    assert poll_until(rx, 40) == 40
    assert eps.stats.accepted == 40 and eps.stats.lost == 0 and eps.stats.rejected_total == 0
    assert eps.last_command == SteeringCommand.from_index(39 % 11, 39, 39 % 16)
    assert tx.frames_sent == 40 and rx.frames_received == 40


def test_injected_garbage_is_counted_by_the_eps(
    buses: tuple[can.BusABC, can.BusABC, can.BusABC],
) -> None:
    system_bus, sim_bus, injector = buses
    eps = Eps(0.4, 1e6, watchdog_s=5.0)
    tx = SteeringSender(system_bus)
    rx = SteeringReceiver(sim_bus, eps)
    tx.send(5, 1)
    good = default_codec().encode(SteeringCommand.from_index(5, 1, 0))
    injector.send(good)  # replay of the frame just sent: duplicate
    corrupt = default_codec().encode(SteeringCommand.from_index(3, 2, 1))
    corrupt.data[4] ^= 0x01
    injector.send(corrupt)
    injector.send(can.Message(arbitration_id=0x7E0, data=b"\x01\x02", is_extended_id=False))
    injector.send(
        can.Message(arbitration_id=STEERING_CMD_ID, data=b"\x00" * 3, is_extended_id=False)
    )
    tx.send(4, 2)
    frames = 0
    for _ in range(50):
        rx.poll(0.2)
        frames = rx.frames_received
        if frames >= 6:
            break
    stats = eps.stats
    assert stats.accepted == 2
    assert (stats.rejected_duplicate, stats.rejected_bad_checksum) == (1, 1)
    assert (stats.rejected_unknown_id, stats.rejected_bad_dlc) == (1, 1)
    assert eps.last_frame_seq == 2


def test_heartbeats_reach_the_other_side(buses: tuple[can.BusABC, can.BusABC, can.BusABC]) -> None:
    system_bus, sim_bus, _ = buses
    eps = Eps(0.4, 1e6, watchdog_s=5.0)
    tx, rx = SteeringSender(system_bus), SteeringReceiver(sim_bus, eps)
    state_tx, state_rx = VehicleStateSender(sim_bus), VehicleStateReceiver(system_bus)
    tx.send_status(NodeState.DEGRADED)
    state_tx.send_status(NodeState.FAULT, eps_stats=eps.stats)
    for _ in range(20):
        rx.poll(0.1)
        state_rx.poll(0.1)
        if rx.peer_status is not None and state_rx.peer_status is not None:
            break
    assert rx.peer_status is not None and rx.peer_status.state is NodeState.DEGRADED
    assert state_rx.peer_status is not None and state_rx.peer_status.state is NodeState.FAULT
    assert eps.stats.ignored == 1 and eps.stats.rejected_total == 0


def test_vehicle_state_receiver_rejects_duplicates(
    buses: tuple[can.BusABC, can.BusABC, can.BusABC],
) -> None:
    system_bus, sim_bus, injector = buses
    tx, rx = VehicleStateSender(sim_bus), VehicleStateReceiver(system_bus)
    tx.send(VehicleState(5.0, 0.0, frame_seq=1))
    injector.send(default_codec().encode(VehicleState(5.0, 0.0, frame_seq=1, counter=0)))
    bad = default_codec().encode(VehicleState(5.0, 0.0, frame_seq=2, counter=1))
    bad.data[0] ^= 0xFF
    injector.send(bad)
    tx.send(VehicleState(6.0, 0.1, frame_seq=2))
    states: list[VehicleState] = []
    for _ in range(20):
        states += rx.poll(0.2)
        if rx.frames_received >= 4:
            break
    assert [s.frame_seq for s in states] == [1, 2]
    assert rx.latest == states[-1]
    stats = rx.stats
    assert (stats.accepted, stats.rejected_duplicate, stats.rejected_bad_checksum) == (2, 1, 1)
    assert stats.rejected_total == 2


def test_lockstep_wait_for_command(buses: tuple[can.BusABC, can.BusABC, can.BusABC]) -> None:
    system_bus, sim_bus, _ = buses
    eps = Eps(0.4, 1e6, watchdog_s=5.0)
    tx, rx = SteeringSender(system_bus), SteeringReceiver(sim_bus, eps)
    assert not rx.wait_for_command(0, timeout_s=0.05)  # nothing sent: times out
    tx.send(5, 10)
    assert rx.wait_for_command(10, timeout_s=5.0)
    assert rx.wait_for_command(9, timeout_s=0.0)  # already answered a newer frame


def test_sender_refuses_bad_commands(buses: tuple[can.BusABC, can.BusABC, can.BusABC]) -> None:
    tx = SteeringSender(buses[0])
    for index in (-1, 11, True, 2.0, None):
        with pytest.raises(CanMessageError):
            tx.send(index, 1)  # type: ignore[arg-type]
    with pytest.raises(CanMessageError):
        tx.send_request(1.2, 1)
    assert tx.frames_sent == 0
    tx.send(np.int64(3), np.uint32(7))  # what an agent built on numpy hands over
    assert tx.frames_sent == 1


def test_closed_link_and_lost_bus_raise_can_bus_error(channel: str) -> None:
    bus = can.Bus(interface="virtual", channel=channel)
    rx = SteeringReceiver(bus, Eps(0.4, 1.0), owns_bus=True)
    bus.shutdown()  # the bus goes away underneath the link
    with pytest.raises(CanBusError, match="CAN bus lost"):
        rx.poll(0.0)
    rx.close()
    rx.close()  # twice is safe
    with pytest.raises(CanBusError, match="closed"):
        rx.poll(0.0)
    tx = SteeringSender(can.Bus(interface="virtual", channel=channel), owns_bus=True)
    with tx:
        pass
    with pytest.raises(CanBusError, match="closed"):
        tx.send(5, 1)


# --------------------------------------------------------------------------- contract: every bus


@pytest.fixture(params=["virtual", "remote"])
def link_config(request: pytest.FixtureRequest) -> Iterator[CanBusConfig]:
    """The same link contract over python-can's virtual bus and over a converter box hub."""
    if request.param == "virtual":
        yield CanBusConfig("virtual", f"contract-{uuid.uuid4().hex}")
        return
    box = ConverterBox(ConverterBoxConfig(port=0))
    box.start()
    try:
        yield CanBusConfig("remote", box.url)
    finally:
        summary = box.stop()
        assert summary["frames_failing_checks"] == {}


def test_contract_commands_and_states_round_trip_in_order(link_config: CanBusConfig) -> None:
    eps = Eps(0.4, 1e6, watchdog_s=30.0)
    with (
        SteeringSender.open(link_config) as tx,
        SteeringReceiver.open(link_config, eps) as rx,
        VehicleStateSender.open(link_config) as state_tx,
        VehicleStateReceiver.open(link_config) as state_rx,
    ):
        states: list[VehicleState] = []
        for seq in range(100):
            tx.send(seq % 11, seq)
            assert rx.wait_for_command(seq, timeout_s=10.0)
            assert eps.last_command == SteeringCommand.from_index(seq % 11, seq, seq % 16)
            state_tx.send(VehicleState(3.0, eps.target_steer_rad(), frame_seq=seq))
            for _ in range(50):
                got = state_rx.poll(0.2)
                states += got
                if got:
                    break
        assert [s.frame_seq for s in states] == list(range(100))
        assert eps.stats.accepted == 100 and eps.stats.rejected_total == 0
        assert state_rx.stats.rejected_total == 0 and state_rx.stats.lost == 0


def test_a_node_shares_one_bus_between_its_two_ends(link_config: CanBusConfig) -> None:
    """As the two processes do: one connection per node, its receiving end on a thread of its
    own (the simulator's EPS thread) while the node sends on the same bus. A node never gets
    its own frames back, and neither end loses or reorders anything."""
    eps = Eps(0.4, 1e6, watchdog_s=30.0)
    n = 200
    with opened_bus(link_config) as system_bus, opened_bus(link_config) as simulator_bus:
        tx, state_rx = SteeringSender(system_bus), VehicleStateReceiver(system_bus)
        rx, state_tx = SteeringReceiver(simulator_bus, eps), VehicleStateSender(simulator_bus)
        failures: list[BaseException] = []

        def eps_thread() -> None:
            try:
                accepted = 0
                for _ in range(2000):
                    accepted += rx.feed(rx.receive(0.05))
                    if accepted >= n:
                        return
            except BaseException as exc:  # reported by the test below
                failures.append(exc)

        worker = threading.Thread(target=eps_thread)
        worker.start()
        states: list[VehicleState] = []
        for seq in range(n):
            state_tx.send(VehicleState(3.0, 0.0, frame_seq=seq))  # the simulator's main thread
            tx.send(seq % 11, seq)
            for _ in range(50):
                got = state_rx.poll(0.2)
                states += got
                if got:
                    break
        worker.join(30.0)
        assert not worker.is_alive() and failures == []
        assert [s.frame_seq for s in states] == list(range(n))
        assert (
            eps.stats.accepted == n
            and eps.stats.rejected_total == 0
            and eps.last_frame_seq == n - 1
        )
        assert eps.stats.ignored == 0  # the simulator's own VEHICLE_STATEs never came back to it
        assert (
            state_rx.stats.ignored == 0 and state_rx.stats.rejected_total == 0
        )  # nor the commands
    assert system_bus._is_shutdown and simulator_bus._is_shutdown
