"""Checkpoints of a learning run: the knowledge base saved every N actions and on a signal.

A run of hours must not lose more than the last few thousand actions to a crash, and a
SIGINT/SIGTERM (Ctrl-C, ``docker stop``) should save before the process ends.
"""

from __future__ import annotations

import os
import sys
from collections.abc import Callable, Iterable
from pathlib import Path
from types import FrameType

from common.signals import DEFAULT_SIGNALS, SignalHandlers, exit_status
from system_pc.learning.knowledge import KnowledgeSnapshot, save_knowledge_again
from system_pc.learning.knowledge_store import Fingerprint


class Checkpointer:
    """Saves a snapshot every ``every_actions`` actions, on demand, and (opt-in) on signals.

    ``snapshot_fn`` builds the snapshot to save (e.g. ``lambda: agent_snapshot(agent, ...)``).
    Call `step` once per action. `install_signal_handlers` (main thread of a process main only)
    makes SIGINT/SIGTERM checkpoint and then exit with status 128 + signal number; a signal
    arriving while a save runs lets that save finish, then exits.

    Only the first save (or a save after someone else replaced the file) re-validates the
    existing file; later saves recognise the file they wrote themselves by its inode and
    modification time.
    """

    def __init__(
        self,
        path: str | os.PathLike[str],
        snapshot_fn: Callable[[], KnowledgeSnapshot],
        *,
        every_actions: int = 5000,
        force: bool = False,
    ) -> None:
        if (
            isinstance(every_actions, bool)
            or not isinstance(every_actions, int)
            or every_actions < 1
        ):
            raise ValueError(f"every_actions must be an integer >= 1, got {every_actions!r}")
        self.path = Path(path)
        self.snapshot_fn = snapshot_fn
        self.every_actions = every_actions
        self.force = force
        self.n_saves = 0
        self.actions_since_save = 0
        self._trusted: Fingerprint | None = None
        self._saving = False
        self._exit_signal: int | None = None
        self._handlers = SignalHandlers()

    def step(self, n_actions: int = 1) -> bool:
        """Count actions; save when ``every_actions`` have passed. True when it saved."""
        self.actions_since_save += n_actions
        if self.actions_since_save >= self.every_actions:
            self.checkpoint()
            return True
        return False

    def checkpoint(self) -> None:
        """Save now."""
        self._saving = True
        try:
            snap = self.snapshot_fn()
            self._trusted = save_knowledge_again(
                self.path, snap, trusted=self._trusted, force=self.force
            )
            self.n_saves += 1
            self.actions_since_save = 0
        finally:
            self._saving = False
            sig = self._exit_signal
            if sig is not None:
                raise SystemExit(exit_status(sig))

    def _on_signal(self, signum: int, frame: FrameType | None) -> None:
        if self._saving:
            self._exit_signal = signum  # the running save exits when done
            return
        try:
            self.checkpoint()
        except Exception as exc:  # still exit: the previous checkpoint is intact
            print(f"checkpoint on signal {signum} failed: {exc}", file=sys.stderr)
        raise SystemExit(exit_status(signum))

    def install_signal_handlers(self, signals: Iterable[int] = DEFAULT_SIGNALS) -> None:
        """Checkpoint then exit on these signals (opt-in; main thread only)."""
        self._handlers.install(self._on_signal, signals)

    def uninstall_signal_handlers(self) -> None:
        """Restore the handlers that were there before (safe to call twice)."""
        self._handlers.restore()

    def __enter__(self) -> Checkpointer:
        return self

    def __exit__(self, *exc: object) -> None:
        self.uninstall_signal_handlers()
