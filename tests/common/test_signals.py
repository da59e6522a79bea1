"""SignalHandlers: installs on the main thread only, restores what it replaced, twice is safe."""

from __future__ import annotations

import signal
import threading
from types import FrameType

import pytest

from common.signals import SignalHandlers, exit_status


def test_installs_then_restores_the_previous_handlers() -> None:
    before = signal.getsignal(signal.SIGUSR1)
    seen: list[int] = []

    def on_signal(signum: int, frame: FrameType | None) -> None:
        seen.append(signum)

    with SignalHandlers() as handlers:
        handlers.install(on_signal, (signal.SIGUSR1,))
        assert handlers.installed == (signal.SIGUSR1,)
        assert signal.getsignal(signal.SIGUSR1) is on_signal
        signal.raise_signal(signal.SIGUSR1)
        assert seen == [signal.SIGUSR1]
        # installing again keeps the handler it replaced first, so restore gives that back
        handlers.install(lambda signum, frame: None, (signal.SIGUSR1,))
        assert signal.getsignal(signal.SIGUSR1) is on_signal
    assert signal.getsignal(signal.SIGUSR1) is before and handlers.installed == ()
    handlers.restore()  # twice is safe
    assert signal.getsignal(signal.SIGUSR1) is before


def test_refuses_off_the_main_thread() -> None:
    errors: list[BaseException] = []

    def install() -> None:
        try:
            SignalHandlers().install(lambda signum, frame: None, (signal.SIGUSR1,))
        except RuntimeError as exc:
            errors.append(exc)

    before = signal.getsignal(signal.SIGUSR1)
    t = threading.Thread(target=install)
    t.start()
    t.join()
    assert len(errors) == 1 and "main thread" in str(errors[0])
    assert signal.getsignal(signal.SIGUSR1) is before


@pytest.mark.parametrize(("sig", "status"), [(signal.SIGINT, 130), (signal.SIGTERM, 143)])
def test_exit_status_is_the_shells(sig: int, status: int) -> None:
    assert exit_status(sig) == status
