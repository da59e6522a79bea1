"""Suite-wide fixtures: rerun analytics off, no process may leak out of a test."""

from __future__ import annotations

import os
import tempfile
from collections.abc import Iterator

import pytest

# Rerun reads its analytics switch from $XDG_CONFIG_HOME/rerun/config.toml: point it at a
# private folder with analytics disabled before anything imports rerun.
_XDG = tempfile.mkdtemp(prefix="rlsteer-xdg-")
os.makedirs(os.path.join(_XDG, "rerun"), exist_ok=True)
with open(os.path.join(_XDG, "rerun", "config.toml"), "w", encoding="utf-8") as fh:
    fh.write("[analytics]\nenabled = false\n")
os.environ["XDG_CONFIG_HOME"] = _XDG
os.environ["RERUN_ANALYTICS"] = "0"
os.environ.setdefault("RUST_LOG", "error")


def _children() -> set[int]:
    try:
        import psutil
    except ImportError:  # pragma: no cover - psutil comes with the test extras
        return set()
    return {p.pid for p in psutil.Process().children(recursive=True) if p.is_running()}


@pytest.fixture(autouse=True)
def no_leaked_processes() -> Iterator[None]:
    """Fail a test that leaves a child process running (house style rule 6)."""
    before = _children()
    yield
    import psutil

    leaked = []
    for pid in _children() - before:
        try:
            proc = psutil.Process(pid)
            proc.wait(timeout=3.0)
        except psutil.NoSuchProcess:
            continue
        except psutil.TimeoutExpired:
            leaked.append(f"{pid} {' '.join(proc.cmdline())}")
            proc.kill()
    assert not leaked, f"test leaked processes: {leaked}"
