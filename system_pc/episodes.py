"""Episode bookkeeping of the System-PC: which video frame starts an episode.

Pure: fed the ``VEHICLE_STATE`` frames as they arrive (their frame number and reset flag) and
the video frame numbers as the loop takes them; no clock, no I/O. The process loop
(:mod:`system_pc.process`) owns the waiting and asks this tracker what it has seen.

* ``VS_FRAME_SEQ`` carries the low 16 bits of the video frame number a state belongs to. The
  state of a frame counts as seen once the latest state is for that frame or a newer one, in
  serial-number arithmetic modulo 2**16 (:func:`bridge.can_codec.seq_is_older`), so numbering
  carries on across the wrap 65535 -> 0.
* A state with ``VS_EPISODE_RESET`` marks its frame as the first of an episode; the flag is
  kept until that frame arrives. Flags of frames that never arrive (dropped on the video link)
  are bounded: more than :data:`MAX_PENDING_FLAGS` pending flags are all discarded.
* A video frame number below the last answered one means the simulator restarted its
  numbering: that frame starts an episode too.
* The first frame answered starts an episode, and so does every frame up to the first one
  answered after an episode start.
"""

from __future__ import annotations

from typing import Final

from bridge.can_codec import STATE_FRAME_SEQ_MODULO, seq_is_older

MAX_PENDING_FLAGS: Final = 64
"""Pending episode-reset flags kept for frames not yet arrived; one more discards them all."""


class EpisodeTracker:
    """Episode starts, late states and simulator restarts of one System-PC run.

    Counters: ``states_late`` (frames taken without their state, see :meth:`state_late`),
    ``restarts`` (numbering restarts seen), ``dropped_flags`` (reset flags discarded by the
    bound, their frames never arrived).
    """

    def __init__(self, max_pending_flags: int = MAX_PENDING_FLAGS) -> None:
        self.max_pending_flags = max_pending_flags
        self.latest_state_seq: int | None = None
        """Low 16 bits of the frame number of the latest state received (None: no state yet)."""
        self._reset_seqs: set[int] = set()  # low 16 bits of frames that start a new episode
        self._last_answered: int | None = None
        self._episode_start = True
        self.states_late = 0
        self.restarts = 0
        self.dropped_flags = 0

    # ------------------------------------------------------------------ VEHICLE_STATE

    def on_state(self, frame_seq: int, episode_reset: bool) -> None:
        """A ``VEHICLE_STATE`` arrived for frame ``frame_seq`` (full or low 16 bits)."""
        low = frame_seq % STATE_FRAME_SEQ_MODULO
        self.latest_state_seq = low
        if episode_reset:
            self._reset_seqs.add(low)

    def has_state_for(self, frame_seq: int) -> bool:
        """Whether the state of video frame ``frame_seq``, or of a newer frame, has arrived.

        True while no state arrived at all: a vehicle or framegrabber without
        ``VEHICLE_STATE`` gives nothing to wait for.
        """
        latest = self.latest_state_seq
        if latest is None:
            return True
        target = frame_seq % STATE_FRAME_SEQ_MODULO
        return target == latest or seq_is_older(target, latest, STATE_FRAME_SEQ_MODULO)

    def state_late(self) -> None:
        """The loop stopped waiting for a frame's state and takes the frame as it is."""
        self.states_late += 1

    # ------------------------------------------------------------------ video frames

    def take_frame(self, frame_seq: int | None) -> None:
        """The loop took video frame ``frame_seq`` (None: no frame arrived in time).

        Consumes the frame's reset flag (the frame then starts an episode), then applies the
        bound on pending flags.
        """
        if frame_seq is not None:
            low = frame_seq % STATE_FRAME_SEQ_MODULO
            if low in self._reset_seqs:
                self._reset_seqs.discard(low)
                self._episode_start = True
        if len(self._reset_seqs) > self.max_pending_flags:
            self.dropped_flags += len(self._reset_seqs)
            self._reset_seqs.clear()

    def restarted(self, frame_seq: int) -> bool:
        """Whether frame ``frame_seq`` (full number) lies below the last answered frame: the
        simulator restarted its numbering, the frame starts an episode (counted in ``restarts``).
        """
        if self._last_answered is not None and frame_seq < self._last_answered:
            self.restarts += 1
            self._episode_start = True
            return True
        return False

    @property
    def starts_episode(self) -> bool:
        """Whether the frame the loop is about to answer starts an episode."""
        return self._episode_start

    @property
    def last_answered(self) -> int | None:
        """The full number of the last answered frame (None: none yet)."""
        return self._last_answered

    @property
    def pending_flags(self) -> int:
        """Reset flags waiting for their frame."""
        return len(self._reset_seqs)

    def answered(self, frame_seq: int) -> None:
        """The loop answered frame ``frame_seq`` (the learner stepped on it)."""
        self._episode_start = False
        self._last_answered = frame_seq
