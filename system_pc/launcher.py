"""Starting the three processes of the loop and waiting on them: readiness lines, not sleeps.

`ManagedProcess` runs one command, reads its stdout on a thread, lets the caller wait for a
readiness line (``converter-box ready ...``, ``simulator-pc ready ...``) with a bounded timeout,
stops it with SIGTERM (then SIGKILL), and hands back its JSON summary (the last stdout line).
`rlsteer loop` and the end-to-end tests both use it, so the tests exercise exactly the commands
users and docker compose run.
"""

from __future__ import annotations

import json
import os
import queue
import signal
import subprocess
import threading
import time
from collections import deque
from pathlib import Path
from types import TracebackType
from typing import IO, Any, Self

from system_pc.errors import SystemPcError


class LaunchError(SystemPcError):
    """A process of the loop did not start, did not get ready in time, or failed."""


class ManagedProcess:
    """One child process with line-buffered stdout captured on a reader thread."""

    def __init__(
        self,
        name: str,
        argv: list[str],
        *,
        env: dict[str, str] | None = None,
        log_dir: Path | None = None,
    ) -> None:
        self.name = name
        self.argv = argv
        self.lines: deque[str] = deque(maxlen=2000)
        self._queue: queue.Queue[str | None] = queue.Queue()
        self._stderr_path = (log_dir / f"{name}.stderr.log") if log_dir else None
        self._stderr: IO[bytes] | int
        if self._stderr_path is not None:
            self._stderr_path.parent.mkdir(parents=True, exist_ok=True)
            self._stderr = open(self._stderr_path, "wb")  # noqa: SIM115 - closed in stop()
        else:
            self._stderr = subprocess.DEVNULL
        full_env = dict(os.environ)
        full_env.update(env or {})
        full_env.setdefault("PYTHONUNBUFFERED", "1")
        try:
            self.proc = subprocess.Popen(
                argv,
                stdout=subprocess.PIPE,
                stderr=self._stderr,
                stdin=subprocess.DEVNULL,
                env=full_env,
                text=True,
                bufsize=1,
            )
        except OSError as exc:
            raise LaunchError(f"{name}: cannot start {argv[0]}: {exc}") from exc
        self._reader = threading.Thread(target=self._read, name=f"{name}-stdout", daemon=True)
        self._reader.start()

    def _read(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            line = line.rstrip("\n")
            self.lines.append(line)
            self._queue.put(line)
        self._queue.put(None)

    def wait_for_line(self, prefix: str, timeout_s: float) -> str:
        """Block until a stdout line starts with ``prefix``; LaunchError on exit or timeout."""
        deadline = time.monotonic() + timeout_s
        while True:
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                raise LaunchError(
                    f"{self.name}: not ready after {timeout_s:.0f} s{self._stderr_tail()}"
                )
            try:
                line = self._queue.get(timeout=remaining)
            except queue.Empty:
                continue
            if line is None:
                self.proc.wait()
                raise LaunchError(
                    f"{self.name}: exited with code {self.proc.returncode} "
                    f"before '{prefix}'{self._stderr_tail()}"
                )
            if line.startswith(prefix):
                return line

    def skip_pending(self) -> int:
        """Forget the lines read so far, so the next wait sees only what comes after now."""
        n = 0
        while True:
            try:
                line = self._queue.get_nowait()
            except queue.Empty:
                return n
            if line is None:  # keep the end-of-output marker for later waits
                self._queue.put(None)
                return n
            n += 1

    def wait(self, timeout_s: float | None = None) -> int:
        try:
            return self.proc.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired as exc:
            raise LaunchError(f"{self.name}: still running after {timeout_s} s") from exc

    @property
    def running(self) -> bool:
        return self.proc.poll() is None

    def stop(self, timeout_s: float = 10.0) -> int:
        """SIGTERM, wait, SIGKILL if needed. Safe to call twice."""
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(timeout=timeout_s)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        self._reader.join(timeout=5.0)
        if not isinstance(self._stderr, int) and not self._stderr.closed:
            self._stderr.close()
        return self.proc.returncode

    def kill(self) -> None:
        """SIGKILL at once: a crash, for the fault tests."""
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait()
        self._reader.join(timeout=5.0)

    def summary(self) -> dict[str, Any] | None:
        """The JSON summary: the last stdout line that parses as a JSON object."""
        for line in reversed(self.lines):
            if line.startswith("{"):
                try:
                    value = json.loads(line)
                except json.JSONDecodeError:
                    continue
                if isinstance(value, dict):
                    return value
        return None

    def _stderr_tail(self) -> str:
        if self._stderr_path is None or not self._stderr_path.exists():
            return ""
        if not isinstance(self._stderr, int):
            self._stderr.flush()
        tail = (
            self._stderr_path.read_text(encoding="utf-8", errors="replace")
            .strip()
            .splitlines()[-8:]
        )
        return ("\n  " + "\n  ".join(tail)) if tail else ""

    def __enter__(self) -> Self:
        return self

    def __exit__(
        self, et: type[BaseException] | None, e: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.stop()
