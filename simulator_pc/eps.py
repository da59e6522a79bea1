"""The simulator's electric power steering (EPS): the safety end of the CAN steering link.

Like a real EPS it trusts nothing it receives (the wire contract of `bridge/can_codec.py` and
`bridge/rlsteer.dbc`):

* a frame must decode (known id, DLC 8, good CRC-8 checksum, values in range: see
  ``bridge/can_codec.py``); otherwise it is rejected and counted by reason;
* the 4-bit rolling counter must move forward by 1..7 (0 = duplicate, 8..15 = stale) and
  the answered frame sequence number must not be older than the last accepted one
  (serial-number arithmetic, so it survives the 2**32 wrap-around); both are rejected and
  counted (``duplicate``, ``stale``); forward jumps > 1 are accepted and the skipped frames
  counted as ``lost``;
* the request u in [-1, +1] (positive = LEFT, ISO 8855) becomes the target angle
  ``u * max_steer_rad``, clamped to the vehicle's range (|u| > 1 can only come from an
  in-process :meth:`Eps.on_command`, the codec refuses it on the wire; counted as
  ``clamped``);
* the wheels follow the target at most ``rate_limit_radps`` [rad/s] (a steering actuator
  has a finite speed);
* watchdog: the first valid command arms it; when no valid command arrived for more than
  ``watchdog_s`` (default 0.1 s, the real-time mode's budget of 2.5 PAL frames) the EPS
  faults, steers back to neutral (0 rad, still rate limited, as a real EPS ramps down rather
  than snapping) and resynchronises its counter check; the next valid command clears the
  fault (``recoveries``).

The class is pure: time comes from the injected monotonic ``clock`` or the ``now`` argument
[s], so tests drive the watchdog and the rate limiter exactly. The simulator calls
:meth:`Eps.target_steer_rad` once per physics step and reads :attr:`Eps.last_frame_seq` for
lockstep (the frame the last accepted command answered).
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass

import can

from bridge.can_codec import (
    CanCodec,
    CounterCheck,
    CounterVerdict,
    Rejection,
    RejectReason,
    SteeringCommand,
    default_codec,
    seq_is_older,
)
from simulator_pc.errors import VehicleConfigError

logger = logging.getLogger(__name__)

DEFAULT_WATCHDOG_S = 0.1


@dataclass(frozen=True)
class EpsStats:
    """A snapshot of the EPS counters since construction (:meth:`Eps.reset` keeps them)."""

    accepted: int = 0
    rejected_bad_checksum: int = 0
    rejected_bad_dlc: int = 0
    rejected_bad_frame: int = 0
    rejected_unknown_id: int = 0
    rejected_out_of_range: int = 0
    rejected_duplicate: int = 0
    rejected_stale: int = 0
    lost: int = 0
    """Frames skipped by forward counter jumps (accepted frames with counter delta > 1)."""
    ignored: int = 0
    """Valid frames of ours not meant for the EPS (heartbeats, vehicle states)."""
    clamped: int = 0
    watchdog_trips: int = 0
    recoveries: int = 0

    @property
    def rejected_counter(self) -> int:
        """Rejected by the rolling counter or the frame sequence (duplicate + stale)."""
        return self.rejected_duplicate + self.rejected_stale

    @property
    def rejected_other(self) -> int:
        """Rejected for id, length, frame type or value range."""
        return (
            self.rejected_bad_dlc
            + self.rejected_bad_frame
            + self.rejected_unknown_id
            + self.rejected_out_of_range
        )

    @property
    def rejected_total(self) -> int:
        return self.rejected_bad_checksum + self.rejected_counter + self.rejected_other

    def as_dict(self) -> dict[str, int]:
        """Flat counters for JSON summaries and logs."""
        out = asdict(self)
        out["rejected_total"] = self.rejected_total
        return out


_REJECT_FIELD = {
    RejectReason.BAD_CHECKSUM: "rejected_bad_checksum",
    RejectReason.BAD_DLC: "rejected_bad_dlc",
    RejectReason.BAD_FRAME: "rejected_bad_frame",
    RejectReason.UNKNOWN_ID: "rejected_unknown_id",
    RejectReason.OUT_OF_RANGE: "rejected_out_of_range",
    RejectReason.DUPLICATE: "rejected_duplicate",
    RejectReason.STALE: "rejected_stale",
}


class Eps:
    """Checks, clamps and rate-limits steering commands; watchdog back to neutral.

    ``max_steer_rad`` [rad] the vehicle's steering range (> 0), ``rate_limit_radps`` [rad/s]
    the actuator speed (> 0, ``math.inf`` for none), ``watchdog_s`` [s] the command timeout,
    ``clock`` a monotonic clock [s] used when a method gets no ``now``.
    """

    def __init__(
        self,
        max_steer_rad: float,
        rate_limit_radps: float,
        watchdog_s: float = DEFAULT_WATCHDOG_S,
        clock: Callable[[], float] = time.monotonic,
        codec: CanCodec | None = None,
    ) -> None:
        if not (math.isfinite(max_steer_rad) and max_steer_rad > 0):
            raise VehicleConfigError(f"max_steer_rad must be > 0 and finite, got {max_steer_rad}")
        if math.isnan(rate_limit_radps) or rate_limit_radps <= 0:
            raise VehicleConfigError(f"rate_limit_radps must be > 0, got {rate_limit_radps}")
        if not (math.isfinite(watchdog_s) and watchdog_s > 0):
            raise VehicleConfigError(f"watchdog_s must be > 0 and finite, got {watchdog_s}")
        self.max_steer_rad = float(max_steer_rad)
        self.rate_limit_radps = float(rate_limit_radps)
        self.watchdog_s = float(watchdog_s)
        self._clock = clock
        self._codec = codec if codec is not None else default_codec()
        self._counts = dict.fromkeys(EpsStats.__dataclass_fields__, 0)
        self._counter = CounterCheck()
        self._reset_state()

    def _reset_state(self) -> None:
        self._output_rad = 0.0
        self._target_rad = 0.0
        self._time: float | None = None
        self._last_valid: float | None = None
        self._faulted = False
        self._counter.resync()
        self.last_frame_seq: int | None = None
        """Frame sequence number (mod 2**32) answered by the last accepted command."""
        self.last_command: SteeringCommand | None = None

    # ------------------------------------------------------------------ inputs

    def on_frame(self, msg: can.Message, now: float | None = None) -> bool:
        """Feed one received CAN frame; True when it was accepted as a steering command."""
        result = self._codec.check(msg)
        if isinstance(result, Rejection):
            self.on_rejection(result, now)
            return False
        if isinstance(result, SteeringCommand):
            return self.on_command(result, now)
        self._advance(self._now(now))
        self._counts["ignored"] += 1
        return False

    def on_rejection(self, rejection: Rejection, now: float | None = None) -> None:
        """Count a frame that a receiver's codec check already refused."""
        self._advance(self._now(now))
        self._reject(rejection.reason, rejection.detail)

    def on_command(self, cmd: SteeringCommand, now: float | None = None) -> bool:
        """Apply a decoded command after the counter, sequence and range checks."""
        t = self._now(now)
        self._advance(t)
        verdict = self._counter.classify(cmd.counter)
        if verdict is CounterVerdict.DUPLICATE:
            self._reject(RejectReason.DUPLICATE, f"counter {cmd.counter} repeated")
            return False
        if verdict is CounterVerdict.STALE:
            self._reject(RejectReason.STALE, f"counter {cmd.counter} behind {self._counter.last}")
            return False
        frame_seq = cmd.frame_seq % 2**32
        if self.last_frame_seq is not None and seq_is_older(frame_seq, self.last_frame_seq):
            self._reject(
                RejectReason.STALE, f"frame_seq {frame_seq} older than {self.last_frame_seq}"
            )
            return False
        request = cmd.request
        if not math.isfinite(request):
            self._reject(RejectReason.OUT_OF_RANGE, f"request {request}")
            return False
        self._counter.accept(cmd.counter)
        if abs(request) > 1.0:
            self._counts["clamped"] += 1
            request = max(-1.0, min(1.0, request))
        self._target_rad = max(
            -self.max_steer_rad, min(self.max_steer_rad, request * self.max_steer_rad)
        )
        self._last_valid = t
        self.last_frame_seq = frame_seq
        self.last_command = cmd
        self._counts["accepted"] += 1
        if self._faulted:
            self._faulted = False
            self._counts["recoveries"] += 1
            logger.warning("EPS watchdog recovered at frame_seq %d", frame_seq)
        return True

    def reset(self, *, keep_watchdog: bool = False) -> None:
        """Episode reset: wheels straight, counter and sequence forgotten, watchdog disarmed
        (unless ``keep_watchdog``).

        The statistics are kept. The simulator resets with ``keep_watchdog=True`` when it resets
        the vehicle for a new episode. ``keep_watchdog=True`` keeps the watchdog as it
        is (armed, the time of the last valid command, tripped or not): a vehicle reset is no
        sign of life from the System-PC, so one that died just before the reset is still
        reported, and one that is silent stays faulted until it sends again.
        """
        if not keep_watchdog:
            self._reset_state()
            return
        watchdog = (self._time, self._last_valid, self._faulted)
        self._reset_state()
        self._time, self._last_valid, self._faulted = watchdog

    # ------------------------------------------------------------------ outputs

    def target_steer_rad(self, now: float | None = None) -> float:
        """The steering angle [rad] to apply now: clamped, rate limited, neutral when faulted."""
        self._advance(self._now(now))
        return self._output_rad

    def update(self, now: float | None = None) -> None:
        """Advance the watchdog and the rate limiter to ``now`` without reading the angle."""
        self._advance(self._now(now))

    @property
    def faulted(self) -> bool:
        """Whether the watchdog is tripped, evaluated at the clock's current time."""
        self._advance(self._clock())
        return self._faulted

    @property
    def armed(self) -> bool:
        """Whether a valid command arrived since construction or the last reset that did not
        keep the watchdog."""
        return self._last_valid is not None

    @property
    def requested_steer_rad(self) -> float:
        """The clamped target before rate limiting (0 when faulted)."""
        return self._target_rad

    @property
    def stats(self) -> EpsStats:
        counts = dict(self._counts)
        counts["lost"] = self._counter.lost
        return EpsStats(**counts)

    # ------------------------------------------------------------------ internals

    def _now(self, now: float | None) -> float:
        return self._clock() if now is None else float(now)

    def _reject(self, reason: RejectReason, detail: str) -> None:
        self._counts[_REJECT_FIELD[reason]] += 1
        logger.info("EPS rejected frame (%s): %s", reason.value, detail)

    def _advance(self, now: float) -> None:
        """Move the wheels toward the target from the last update to ``now``.

        A watchdog trip between the two instants splits the interval: toward the old target
        until the trip, toward neutral after it. Time never runs backwards here: an older
        ``now`` changes nothing.
        """
        if self._time is None:
            self._time = now
        if now < self._time:
            return
        start = self._time
        if self._last_valid is not None and not self._faulted:
            trip_at = self._last_valid + self.watchdog_s
            if now > trip_at:
                if trip_at > start:
                    self._slew(trip_at - start)
                    start = trip_at
                self._faulted = True
                self._target_rad = 0.0
                self._counter.resync()
                self._counts["watchdog_trips"] += 1
                logger.warning(
                    "EPS watchdog: no valid steering command for %.0f ms, steering to neutral",
                    self.watchdog_s * 1e3,
                )
        self._slew(now - start)
        self._time = now

    def _slew(self, dt: float) -> None:
        if math.isinf(self.rate_limit_radps):
            self._output_rad = self._target_rad  # no actuator limit: follow at once
            return
        if dt <= 0:
            return
        error = self._target_rad - self._output_rad
        step = self.rate_limit_radps * dt
        if abs(error) <= step:
            self._output_rad = self._target_rad
        else:
            self._output_rad += math.copysign(step, error)
