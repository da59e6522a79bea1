"""Real-time scheduling for the two PCs' processes (``--rt-priority``).

On a loaded two-core host the frame -> command tail is set by the scheduler, not by the links:
measured with ``bench/video_link.py``, the 25 fps one-way video latency p99 at 320x240 was
2.0 ms with both processes under SCHED_FIFO and 18 ms under the default policy at a load of ~5
(4.2-5.2 ms at a load of 0.5-1). A hardware-in-the-loop rig therefore runs its real-time loop
under SCHED_FIFO, the way ``chrt -f`` would.

The policy is set for the calling thread before the process opens its links, so the threads
zenoh, python-can and rerun start afterwards inherit it (Linux threads inherit the creator's
policy). It needs root or CAP_SYS_NICE (docker: ``cap_add: [SYS_NICE]``); without it the
process says so on one line and carries on under the default policy: slower, never broken.
Every thread of ours blocks on a wait between frames, so a FIFO process never spins a core.
"""

from __future__ import annotations

import argparse
import os
from typing import Final

MIN_PRIORITY: Final = 1
MAX_PRIORITY: Final = 99


def priority_arg(text: str) -> int:
    """argparse type: an int in 1..99 (0 is accepted and means: default policy)."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be an integer 1..99, got {text!r}") from None
    if value != 0 and not MIN_PRIORITY <= value <= MAX_PRIORITY:
        raise argparse.ArgumentTypeError(f"must be 1..99 (0 = default scheduling), got {value}")
    return value


def request_fifo(priority: int) -> str | None:
    """Put this process's calling thread under SCHED_FIFO at ``priority``.

    Returns None on success (or for ``priority`` 0: nothing asked), else a one-line reason the
    caller prints; the process keeps the default policy then.
    """
    if priority == 0:
        return None
    if not MIN_PRIORITY <= priority <= MAX_PRIORITY:
        return f"real-time priority {priority} is outside 1..99"
    if not hasattr(os, "sched_setscheduler"):
        return "real-time scheduling is not available on this platform"
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except PermissionError:
        return (
            f"SCHED_FIFO priority {priority} not permitted (needs root or CAP_SYS_NICE); "
            "running under the default policy"
        )
    except OSError as exc:
        return (
            f"SCHED_FIFO priority {priority} refused: {exc.strerror}; "
            "running under the default policy"
        )
    return None


def policy_name() -> str:
    """The calling thread's scheduling policy, as reported in summaries."""
    if not hasattr(os, "sched_getscheduler"):
        return "unknown"
    policy = os.sched_getscheduler(0)
    if policy == os.SCHED_FIFO:
        return f"fifo{os.sched_getparam(0).sched_priority}"
    return "other" if policy == os.SCHED_OTHER else str(policy)
