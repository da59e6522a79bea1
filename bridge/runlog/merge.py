"""A run's part files after the run: their names, ``rerun rrd merge`` into one ``.rrd``, verify.

Two processes cannot append to one file, so each writes its OWN part, ``<run>.system.rrd`` and
``<run>.simulator.rrd`` (:func:`part_path`); after the run :func:`merge_parts` joins them with
``rerun rrd merge`` into ``<run>.rrd`` and :func:`verify` runs ``rerun rrd verify`` on it. A part
of a process that was killed lacks the rrd footer; it still merges (checked in the tests). The
rerun CLI runs as a child process with analytics off (:func:`rerun_cli_env`).
"""

from __future__ import annotations

import contextlib
import os
import subprocess
import sys
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Final

from bridge.errors import LinkConfigError, RunLogError
from bridge.runlog.analytics import disable_rerun_analytics
from bridge.runlog.entities import ROLES, Role

CLI_TIMEOUT_S: Final = 120.0
"""Upper bound for one ``rerun rrd`` subprocess (merge or verify)."""


def part_path(run_path: str | Path, role: Role) -> Path:
    """The part file one process writes for run ``<run>.rrd``: ``<run>.<role>.rrd``."""
    if role not in ROLES:
        raise LinkConfigError(f"run log role must be one of {ROLES}, got {role!r}")
    run = Path(run_path)
    return run.with_name(f"{run.stem if run.suffix == '.rrd' else run.name}.{role}.rrd")


def rerun_cli() -> list[str]:
    """The command that runs the installed rerun CLI (its binary inside ``rerun_cli``)."""
    try:
        import rerun_cli as _cli
    except ImportError:
        pass
    else:
        exe = Path(_cli.__file__).with_name("rerun" + (".exe" if sys.platform == "win32" else ""))
        if exe.is_file() and os.access(exe, os.X_OK):
            return [str(exe)]
    return [sys.executable, "-m", "rerun_cli"]


def rerun_cli_env() -> dict[str, str]:
    """Environment for rerun CLI children: analytics off twice over (config and ``CI``)."""
    disable_rerun_analytics()
    env = dict(os.environ)
    env.pop("FORCE_RERUN_ANALYTICS", None)
    env["CI"] = "1"
    env.setdefault("RUST_LOG", "warn")
    return env


def _run_cli(args: Sequence[str], timeout_s: float) -> subprocess.CompletedProcess[str]:
    cmd = [*rerun_cli(), *args]
    try:
        return subprocess.run(
            cmd,
            capture_output=True,
            text=True,
            timeout=timeout_s,
            env=rerun_cli_env(),
            stdin=subprocess.DEVNULL,
            check=False,
        )
    except FileNotFoundError as exc:
        raise RunLogError(f"rerun CLI not found ({cmd[0]}): {exc}") from exc
    except subprocess.TimeoutExpired as exc:
        raise RunLogError(f"rerun {' '.join(args[:2])} took longer than {timeout_s:g} s") from exc


def _tail(text: str, limit: int = 2000) -> str:
    text = text.strip()
    return text if len(text) <= limit else "..." + text[-limit:]


def verify(path: str | Path, *, timeout_s: float = CLI_TIMEOUT_S) -> str:
    """Run ``rerun rrd verify`` (footers checked) on ``path``; return its output or raise."""
    p = Path(path)
    if not p.is_file():
        raise RunLogError(f"rerun rrd verify: {p} does not exist")
    done = _run_cli(["rrd", "verify", str(p)], timeout_s)
    output = _tail("\n".join(s for s in (done.stdout, done.stderr) if s.strip()))
    if done.returncode != 0:
        raise RunLogError(f"rerun rrd verify {p} failed (exit {done.returncode}): {output}")
    return output


def merge_parts(
    parts: Iterable[str | Path],
    out: str | Path,
    *,
    missing_ok: bool = False,
    check: bool = True,
    timeout_s: float = CLI_TIMEOUT_S,
) -> Path:
    """Join the processes' part files into ONE ``.rrd`` (``rerun rrd merge``), then verify it.

    Parts with the same recording id become one recording. A missing part is an error unless
    ``missing_ok`` (e.g. a process that never started); at least one part must exist. The output
    is written to a temporary name and renamed, so ``out`` is never half-written.
    """
    out_path = Path(out)
    paths = [Path(p) for p in parts]
    missing = [str(p) for p in paths if not p.is_file()]
    if missing and not missing_ok:
        raise RunLogError(f"merge: part file(s) missing: {', '.join(missing)}")
    present = [p for p in paths if p.is_file()]
    if not present:
        raise RunLogError(f"merge: no part file to merge into {out_path}")
    if out_path.suffix != ".rrd":
        raise RunLogError(f"merge: output must end in .rrd, got {out_path}")
    if not out_path.parent.is_dir():
        raise RunLogError(f"merge: folder {out_path.parent} does not exist")
    if any(p.resolve() == out_path.resolve() for p in present):
        raise RunLogError(f"merge: output {out_path} is one of the parts")
    tmp = out_path.with_name(f".{out_path.stem}.{os.getpid()}.merging.rrd")
    try:
        done = _run_cli(["rrd", "merge", *map(str, present), "-o", str(tmp)], timeout_s)
        if done.returncode != 0 or not tmp.is_file():
            raise RunLogError(
                f"rerun rrd merge into {out_path} failed (exit {done.returncode}): "
                f"{_tail(done.stderr)}"
            )
        os.replace(tmp, out_path)
    finally:
        with contextlib.suppress(FileNotFoundError):
            tmp.unlink()
    if check:
        verify(out_path, timeout_s=timeout_s)
    return out_path


__all__ = ["CLI_TIMEOUT_S", "merge_parts", "part_path", "rerun_cli", "rerun_cli_env", "verify"]
