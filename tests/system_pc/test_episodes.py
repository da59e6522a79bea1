"""The episode tracker on hand-built sequences of VEHICLE_STATE frames and video frames."""

from __future__ import annotations

from hypothesis import given
from hypothesis import strategies as st

from system_pc.episodes import MAX_PENDING_FLAGS, EpisodeTracker


def answer(tracker: EpisodeTracker, seq: int) -> bool:
    """One pass of the loop over video frame ``seq`` (after the wait): whether it starts an
    episode."""
    tracker.take_frame(seq)
    tracker.restarted(seq)
    starts = tracker.starts_episode
    tracker.answered(seq)
    return starts


def test_without_any_state_nothing_is_awaited() -> None:
    tracker = EpisodeTracker()
    assert tracker.has_state_for(0) and tracker.has_state_for(12345)
    assert tracker.latest_state_seq is None


def test_state_of_this_or_a_newer_frame_counts_as_seen() -> None:
    tracker = EpisodeTracker()
    tracker.on_state(100, episode_reset=False)
    assert tracker.has_state_for(100)
    assert tracker.has_state_for(99) and tracker.has_state_for(0)
    assert not tracker.has_state_for(101)
    assert tracker.has_state_for(100 + 2**16)  # full frame numbers: only the low 16 bits count


def test_seen_across_the_wrap_at_2_16() -> None:
    tracker = EpisodeTracker()
    tracker.on_state(65535, episode_reset=False)
    assert not tracker.has_state_for(65536)  # frame 65536 (low bits 0) follows 65535
    assert not tracker.has_state_for(0)
    tracker.on_state(65536 + 2, episode_reset=False)  # low bits 2
    assert tracker.latest_state_seq == 2
    assert (
        tracker.has_state_for(65535) and tracker.has_state_for(65536) and tracker.has_state_for(2)
    )
    assert not tracker.has_state_for(3)


def test_half_the_range_apart_is_not_seen() -> None:
    # exactly 2**15 apart is undefined in serial-number arithmetic: the frame is waited for
    tracker = EpisodeTracker()
    tracker.on_state(0, episode_reset=False)
    assert not tracker.has_state_for(0x8000)
    assert tracker.has_state_for(0x8001)  # 0x7FFF behind 0 (mod 2**16): older, seen
    assert not tracker.has_state_for(0x7FFF)  # 0x7FFF ahead: not yet


@given(st.integers(0, 2**16 - 1), st.integers(0, 2**40))
def test_seen_is_the_serial_number_comparison(latest: int, frame_seq: int) -> None:
    tracker = EpisodeTracker()
    tracker.on_state(latest, episode_reset=False)
    delta = (latest - frame_seq) % 2**16  # how far the latest state is ahead of the frame
    assert tracker.has_state_for(frame_seq) == (delta < 2**15)


def test_first_frame_starts_an_episode_then_frames_continue_it() -> None:
    tracker = EpisodeTracker()
    assert [answer(tracker, seq) for seq in (10, 11, 12)] == [True, False, False]


def test_a_reset_flag_starts_the_episode_at_its_own_frame() -> None:
    tracker = EpisodeTracker()
    answer(tracker, 1)
    tracker.on_state(3, episode_reset=True)  # the state travels ahead of its frame
    assert tracker.pending_flags == 1
    assert answer(tracker, 2) is False
    assert answer(tracker, 3) is True
    assert answer(tracker, 4) is False
    assert tracker.pending_flags == 0


def test_a_reset_flag_given_as_low_bits_matches_the_full_frame_number() -> None:
    tracker = EpisodeTracker()
    answer(tracker, 70000)
    tracker.on_state((70001) & 0xFFFF, episode_reset=True)
    assert answer(tracker, 70001) is True


def test_the_flag_of_a_dropped_frame_waits_and_never_starts_another() -> None:
    tracker = EpisodeTracker()
    answer(tracker, 1)
    tracker.on_state(2, episode_reset=True)  # frame 2 is dropped on the video link
    tracker.on_state(3, episode_reset=False)
    assert answer(tracker, 3) is False
    assert tracker.pending_flags == 1 and tracker.dropped_flags == 0


def test_no_frame_consumes_no_flag() -> None:
    tracker = EpisodeTracker()
    answer(tracker, 1)
    tracker.on_state(2, episode_reset=True)
    tracker.take_frame(None)  # the frame timed out
    assert tracker.pending_flags == 1
    assert answer(tracker, 2) is True


def test_the_64_flag_bound_discards_the_flags_of_frames_that_never_came() -> None:
    tracker = EpisodeTracker()
    answer(tracker, 0)
    for seq in range(1, MAX_PENDING_FLAGS + 1):  # 64 flags of frames that never arrive
        tracker.on_state(seq, episode_reset=True)
    tracker.take_frame(None)
    assert tracker.pending_flags == MAX_PENDING_FLAGS and tracker.dropped_flags == 0
    tracker.on_state(MAX_PENDING_FLAGS + 1, episode_reset=True)  # the 65th
    tracker.take_frame(None)
    assert tracker.pending_flags == 0 and tracker.dropped_flags == MAX_PENDING_FLAGS + 1


def test_a_frame_takes_its_own_flag_before_the_bound_applies() -> None:
    tracker = EpisodeTracker()
    answer(tracker, 0)
    for seq in range(1, MAX_PENDING_FLAGS + 2):  # 65 flags, the last for the frame that comes
        tracker.on_state(seq, episode_reset=True)
    assert answer(tracker, MAX_PENDING_FLAGS + 1) is True
    assert tracker.pending_flags == MAX_PENDING_FLAGS and tracker.dropped_flags == 0


def test_a_late_state_is_counted() -> None:
    tracker = EpisodeTracker()
    tracker.on_state(5, episode_reset=False)
    assert not tracker.has_state_for(6)
    tracker.state_late()  # the loop gave up waiting and takes frame 6 as it is
    assert answer(tracker, 6) is True  # the very first frame
    assert tracker.states_late == 1
    tracker.on_state(7, episode_reset=True)  # a state arriving after its frame ...
    assert answer(tracker, 7) is True  # ... still marks its frame when the frame comes later


def test_a_restart_of_the_numbering_starts_an_episode() -> None:
    tracker = EpisodeTracker()
    assert [answer(tracker, seq) for seq in (500, 501)] == [True, False]
    assert tracker.restarted(0) is True  # the simulator started again from 0
    assert tracker.restarts == 1 and tracker.starts_episode
    tracker.answered(0)
    assert [answer(tracker, seq) for seq in (1, 2)] == [False, False]
    assert tracker.restarts == 1


def test_an_unanswered_frame_moves_nothing() -> None:
    # a frame the learner could not use (wrong size): not answered, the next still starts
    tracker = EpisodeTracker()
    tracker.take_frame(10)
    assert tracker.restarted(10) is False and tracker.starts_episode
    assert tracker.last_answered is None
    assert answer(tracker, 11) is True
    assert tracker.last_answered == 11


def test_full_numbers_decide_a_restart_not_the_low_bits() -> None:
    tracker = EpisodeTracker()
    answer(tracker, 65535)
    assert tracker.restarted(65536) is False  # low bits wrap to 0, the number goes on
    assert tracker.restarts == 0
