"""Suite-wide fixtures: rerun analytics off, no process may leak out of a test."""

from __future__ import annotations

import json
import os
import tempfile
from collections.abc import Callable, Iterator

import pytest

# Rerun 0.41 reads its analytics switch from $XDG_CONFIG_HOME/rerun/analytics.json and turns
# analytics off when CI is set: point it at a private folder with analytics disabled before
# anything imports rerun, and set CI for every child process too.
_XDG = tempfile.mkdtemp(prefix="rlsteer-xdg-")
os.makedirs(os.path.join(_XDG, "rerun"), exist_ok=True)
with open(os.path.join(_XDG, "rerun", "analytics.json"), "w", encoding="utf-8") as fh:
    json.dump(
        {
            "analytics_id": "00000000-0000-0000-0000-000000000000",
            "analytics_enabled": False,
            "metadata": {},
            "config_file_path": os.path.join(_XDG, "rerun", "analytics.json"),
            "data_dir_path": os.path.join(_XDG, "rerun-data"),
        },
        fh,
    )
os.environ["XDG_CONFIG_HOME"] = _XDG
os.environ.setdefault("CI", "1")
os.environ.pop("FORCE_RERUN_ANALYTICS", None)
os.environ.setdefault("RUST_LOG", "error")


def _one_line_error(err: str, *needles: str) -> None:
    """A config error is exactly one stderr line naming what it must name, never a traceback."""
    assert "Traceback" not in err
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    for needle in needles:
        assert needle in lines[0], (needle, lines[0])


@pytest.fixture
def one_line_error() -> Callable[..., None]:
    """The check of a CLI's configuration error: ``one_line_error(stderr, *needles)``."""
    return _one_line_error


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
