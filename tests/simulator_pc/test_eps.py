"""The simulator's EPS: checks, clamp, rate limit and watchdog, all on an injected clock."""

from __future__ import annotations

import math

import can
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from bridge.can_codec import (
    STEERING_CMD_ID,
    Node,
    Status,
    SteeringCommand,
    VehicleState,
    default_codec,
)
from simulator_pc.eps import Eps
from simulator_pc.errors import VehicleConfigError

MAX = 0.5  # [rad]


class FakeClock:
    def __init__(self, t: float = 0.0) -> None:
        self.t = t

    def __call__(self) -> float:
        return self.t


def make_eps(rate: float = math.inf, watchdog_s: float = 0.1) -> tuple[Eps, FakeClock]:
    clock = FakeClock()
    return Eps(MAX, rate, watchdog_s=watchdog_s, clock=clock), clock


def steer_frame(index: int, frame_seq: int, counter: int) -> can.Message:
    return default_codec().encode(SteeringCommand.from_index(index, frame_seq, counter))


@pytest.mark.parametrize(
    ("max_steer", "rate", "watchdog"),
    [
        (0.0, 1.0, 0.1),
        (-0.5, 1.0, 0.1),
        (math.inf, 1.0, 0.1),
        (0.5, 0.0, 0.1),
        (0.5, math.nan, 0.1),
        (0.5, 1.0, 0.0),
    ],
)
def test_impossible_parameters_are_refused(max_steer: float, rate: float, watchdog: float) -> None:
    with pytest.raises(VehicleConfigError):
        Eps(max_steer, rate, watchdog_s=watchdog)


def test_neutral_and_unarmed_before_any_command() -> None:
    eps, clock = make_eps()
    clock.t = 5.0
    assert eps.target_steer_rad() == 0.0
    assert not eps.faulted and not eps.armed
    assert eps.last_frame_seq is None


def test_command_maps_index_to_angle_with_the_sign_convention() -> None:
    eps, clock = make_eps()
    assert eps.on_frame(steer_frame(0, 1, 0))  # sharp LEFT = +max
    assert eps.target_steer_rad() == pytest.approx(MAX)
    assert eps.on_frame(steer_frame(10, 2, 1))  # sharp RIGHT = -max
    assert eps.target_steer_rad() == pytest.approx(-MAX)
    assert eps.on_frame(steer_frame(7, 3, 2))  # u = -0.4
    assert eps.target_steer_rad() == pytest.approx(-0.4 * MAX)
    assert eps.last_frame_seq == 3
    assert eps.stats.accepted == 3


def test_request_beyond_the_range_is_clamped_and_counted() -> None:
    eps, _ = make_eps()
    assert eps.on_command(SteeringCommand(request=1.7, frame_seq=1, counter=0))
    assert eps.target_steer_rad() == MAX
    assert eps.on_command(SteeringCommand(request=-3.0, frame_seq=2, counter=1))
    assert eps.target_steer_rad() == -MAX
    assert eps.stats.clamped == 2
    assert not eps.on_command(SteeringCommand(request=math.nan, frame_seq=3, counter=2))
    assert eps.stats.rejected_out_of_range == 1


def test_rate_limit_moves_the_wheels_at_most_rate_times_dt() -> None:
    eps, clock = make_eps(rate=1.0, watchdog_s=10.0)  # 1 rad/s
    eps.on_frame(steer_frame(0, 1, 0))  # target +0.5 at t=0
    clock.t = 0.1
    assert eps.target_steer_rad() == pytest.approx(0.1)
    assert eps.requested_steer_rad == pytest.approx(MAX)
    clock.t = 0.35
    assert eps.target_steer_rad() == pytest.approx(0.35)
    clock.t = 0.6
    assert eps.target_steer_rad() == pytest.approx(0.5)  # reached, no overshoot
    eps.on_frame(steer_frame(10, 2, 1))  # to -0.5 at t=0.6
    clock.t = 1.1
    assert eps.target_steer_rad() == pytest.approx(0.0)
    clock.t = 2.0
    assert eps.target_steer_rad() == pytest.approx(-MAX)


def test_watchdog_trips_after_the_timeout_and_recovers() -> None:
    eps, clock = make_eps(rate=math.inf, watchdog_s=0.1)
    eps.on_frame(steer_frame(2, 1, 0))  # u = 0.6 at t = 0
    clock.t = 0.1  # exactly T: still fine
    assert eps.target_steer_rad() == pytest.approx(0.3)
    assert not eps.faulted
    clock.t = 0.1001  # just over T without a valid command
    assert eps.faulted
    assert eps.target_steer_rad() == 0.0
    assert eps.stats.watchdog_trips == 1
    clock.t = 0.5
    assert eps.faulted and eps.stats.watchdog_trips == 1  # one trip, not one per call
    # Recovery: counter resynchronised, so even the counter of the last frame is accepted.
    assert eps.on_frame(steer_frame(0, 2, 0))
    assert not eps.faulted
    assert eps.target_steer_rad() == pytest.approx(MAX)
    assert eps.stats.recoveries == 1


def test_watchdog_default_is_100_ms() -> None:
    clock = FakeClock()
    eps = Eps(MAX, math.inf, clock=clock)
    eps.on_frame(steer_frame(0, 1, 0))
    clock.t = 0.0999
    assert not eps.faulted
    clock.t = 0.1002
    assert eps.faulted


def test_watchdog_returns_to_neutral_at_the_rate_limit() -> None:
    eps, clock = make_eps(rate=1.0, watchdog_s=0.1)
    eps.on_frame(steer_frame(0, 1, 0))
    clock.t = 0.05
    eps.on_frame(steer_frame(0, 2, 1))  # valid again at 0.05 -> trip at 0.15
    clock.t = 0.25
    # up at 1 rad/s until the trip at 0.15 (0.15 rad), then back toward 0 for 0.1 s
    assert eps.target_steer_rad() == pytest.approx(0.05)
    assert eps.faulted


def test_rejected_frames_do_not_feed_the_watchdog() -> None:
    eps, clock = make_eps()
    eps.on_frame(steer_frame(0, 1, 0))
    bad = steer_frame(0, 2, 1)
    bad.data[3] ^= 0xFF
    for step in range(1, 20):
        clock.t = step * 0.01
        assert not eps.on_frame(bad)
    assert eps.stats.rejected_bad_checksum == 19
    assert eps.faulted
    assert eps.target_steer_rad() == 0.0


def test_duplicate_stale_and_bad_frames_are_counted_by_reason() -> None:
    eps, _ = make_eps(watchdog_s=10.0)
    assert eps.on_frame(steer_frame(5, 100, 3))
    assert not eps.on_frame(steer_frame(5, 100, 3))  # same frame twice
    assert not eps.on_frame(steer_frame(5, 101, 2))  # counter one behind
    assert not eps.on_frame(steer_frame(5, 99, 4))  # counter fresh, answers an older frame
    assert eps.on_frame(steer_frame(5, 101, 4))
    bad = steer_frame(5, 102, 5)
    bad.data[0] ^= 0x01
    assert not eps.on_frame(bad)
    short = can.Message(
        arbitration_id=STEERING_CMD_ID,
        data=bytes(steer_frame(5, 102, 5).data)[:6],
        is_extended_id=False,
    )
    assert not eps.on_frame(short)
    assert not eps.on_frame(can.Message(arbitration_id=0x555, data=bytes(8), is_extended_id=False))
    stats = eps.stats
    assert (stats.accepted, stats.rejected_duplicate, stats.rejected_stale) == (2, 1, 2)
    assert (stats.rejected_bad_checksum, stats.rejected_bad_dlc, stats.rejected_unknown_id) == (
        1,
        1,
        1,
    )
    assert stats.rejected_counter == 3 and stats.rejected_other == 2
    assert stats.rejected_total == 6
    assert stats.as_dict()["rejected_total"] == 6
    assert eps.last_frame_seq == 101


def test_counter_gaps_are_accepted_and_counted_as_lost() -> None:
    eps, _ = make_eps(watchdog_s=10.0)
    eps.on_frame(steer_frame(5, 1, 14))
    assert eps.on_frame(steer_frame(5, 2, 2))  # 15, 0, 1 lost (delta 4 across the wrap)
    assert eps.stats.lost == 3


def test_frame_seq_wrap_around_is_not_stale() -> None:
    eps, _ = make_eps(watchdog_s=10.0)
    assert eps.on_frame(steer_frame(5, 2**32 - 1, 0))
    assert eps.on_frame(steer_frame(5, 0, 1))
    assert eps.last_frame_seq == 0


def test_other_messages_of_ours_are_ignored_not_rejected() -> None:
    eps, _ = make_eps()
    codec = default_codec()
    assert not eps.on_frame(codec.encode(Status(Node.SYSTEM)))
    assert not eps.on_frame(codec.encode(VehicleState(1.0, 0.0)))
    assert eps.stats.ignored == 2 and eps.stats.rejected_total == 0
    assert not eps.armed


def test_reset_centres_the_wheels_and_forgets_the_sequence() -> None:
    eps, clock = make_eps(watchdog_s=10.0)
    eps.on_frame(steer_frame(0, 500, 7))
    assert eps.target_steer_rad() == pytest.approx(MAX)
    eps.reset()
    assert eps.target_steer_rad() == 0.0 and not eps.armed and eps.last_frame_seq is None
    assert eps.on_frame(steer_frame(10, 0, 7))  # new numbering, same counter: accepted
    assert eps.stats.accepted == 2
    clock.t = 1.0
    assert eps.target_steer_rad() == pytest.approx(-MAX)


def test_an_episode_reset_that_keeps_the_watchdog_still_trips_and_stays_tripped() -> None:
    eps, clock = make_eps(watchdog_s=0.1)
    eps.on_frame(steer_frame(0, 500, 7))
    clock.t = 0.06
    eps.reset(keep_watchdog=True)  # the vehicle is reset 60 ms after the last command
    assert eps.target_steer_rad() == 0.0 and eps.armed and eps.last_frame_seq is None
    clock.t = 0.11
    assert eps.faulted and eps.stats.watchdog_trips == 1  # counted from the command, not the reset
    eps.reset(keep_watchdog=True)
    assert eps.faulted and eps.target_steer_rad() == 0.0  # a reset is no sign of life
    assert eps.stats.watchdog_trips == 1  # and no new trip: the same silence
    assert eps.on_frame(steer_frame(10, 0, 7))  # new numbering, the counter goes on: recovered
    assert not eps.faulted and eps.stats.recoveries == 1
    clock.t = 0.2
    assert eps.target_steer_rad() == pytest.approx(-MAX)


def test_time_running_backwards_changes_nothing() -> None:
    eps, clock = make_eps(rate=1.0, watchdog_s=10.0)
    clock.t = 1.0
    eps.on_frame(steer_frame(0, 1, 0))
    assert eps.target_steer_rad(now=1.2) == pytest.approx(0.2)
    assert eps.target_steer_rad(now=0.5) == pytest.approx(0.2)


@settings(max_examples=150, deadline=None)
@given(
    st.lists(
        st.tuples(st.floats(0.0, 0.2), st.integers(0, 10), st.integers(0, 15), st.booleans()),
        min_size=1,
        max_size=40,
    ),
    st.floats(0.1, 20.0),
)
def test_output_stays_in_range_and_respects_the_rate(
    events: list[tuple[float, int, int, bool]], rate: float
) -> None:
    eps, clock = make_eps(rate=rate, watchdog_s=0.1)
    previous = eps.target_steer_rad()
    for seq, (dt, index, counter, corrupt) in enumerate(events):
        clock.t += dt
        msg = steer_frame(index, seq, counter)
        if corrupt:
            msg.data[2] ^= 0x5A
        eps.on_frame(msg)
        now = eps.target_steer_rad()
        assert -MAX <= now <= MAX
        assert abs(now - previous) <= rate * dt + 1e-9
        previous = now


def test_the_simulators_episode_reset_keeps_the_watchdog() -> None:
    """`SimulatorPc._new_episode` resets the vehicle and the EPS but not the EPS's watchdog."""
    from simulator_pc.process import SimulatorPc, SimulatorPcConfig

    node = SimulatorPc(SimulatorPcConfig(), can_config=None)
    assert node.eps.on_frame(steer_frame(0, 0, 1))
    node._new_episode()
    assert node.eps.armed and node.eps.target_steer_rad() == 0.0 and node.episodes == 2
