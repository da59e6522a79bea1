"""Signal handlers a process installs for a while and then gives back.

`SignalHandlers` installs one handler on a few signals (SIGINT and SIGTERM by default) from the
main thread, remembers the handlers it replaced and restores them on `SignalHandlers.restore`
or at the end of a ``with`` block (safe to call twice). `exit_status` is the shell's status of
a process ended by a signal.
"""

from __future__ import annotations

import signal
import threading
from collections.abc import Callable, Iterable
from types import FrameType
from typing import Any

Handler = Callable[[int, FrameType | None], Any]

DEFAULT_SIGNALS = (signal.SIGINT, signal.SIGTERM)


def exit_status(signum: int) -> int:
    """``128 + signum``: the status a shell reports for a process ended by signal ``signum``."""
    return 128 + signum


class SignalHandlers:
    """One handler on some signals, the previous handlers restored afterwards."""

    def __init__(self) -> None:
        self._previous: dict[int, Any] = {}

    @property
    def installed(self) -> tuple[int, ...]:
        """The signals whose handler this object replaced (and has not restored yet)."""
        return tuple(self._previous)

    def install(self, handler: Handler, signals: Iterable[int] = DEFAULT_SIGNALS) -> None:
        """Make ``handler`` handle ``signals``; a signal already installed here is left as is.

        Raises RuntimeError off the main thread (Python runs signal handlers only there)."""
        if threading.current_thread() is not threading.main_thread():
            raise RuntimeError("signal handlers can only be installed from the main thread")
        for sig in signals:
            if sig not in self._previous:
                self._previous[sig] = signal.signal(sig, handler)

    def restore(self) -> None:
        """Put the replaced handlers back (safe to call twice)."""
        for sig, old in self._previous.items():
            signal.signal(sig, old)
        self._previous.clear()

    def __enter__(self) -> SignalHandlers:
        return self

    def __exit__(self, *exc: object) -> None:
        self.restore()


__all__ = ["DEFAULT_SIGNALS", "Handler", "SignalHandlers", "exit_status"]
