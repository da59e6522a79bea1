"""Switching rerun's analytics off for this process and the rerun CLI children it starts.

rerun 0.41 reads its analytics switch from ``$XDG_CONFIG_HOME/rerun/analytics.json``
(``"analytics_enabled": false``; Linux, ``~/.config`` without ``XDG_CONFIG_HOME``) and turns
analytics off when the ``CI`` variable is set; it does not read ``RERUN_ANALYTICS`` nor a
``config.toml``. Every module of `bridge.runlog` that imports rerun calls
:func:`disable_rerun_analytics` first: unless the config rerun would read already disables
analytics, the process's ``XDG_CONFIG_HOME`` is pointed at a private folder
(``<tmp>/rlsteer-rerun-config-<uid>``) holding a disabled ``analytics.json``, and
``FORCE_RERUN_ANALYTICS`` is removed. The rerun CLI children (merge, verify) also get ``CI=1``
(`bridge.runlog.merge.rerun_cli_env`). Nothing is written into the user's own config. (On macOS
and Windows rerun does not use ``XDG_CONFIG_HOME``; run ``rerun analytics disable`` or set
``CI=1`` there.)
"""

from __future__ import annotations

import json
import os
import stat
import tempfile
from collections.abc import Mapping
from pathlib import Path
from typing import Final

ANALYTICS_FILE: Final = "analytics.json"
"""The file rerun reads its analytics switch from, under ``<config dir>/rerun/``."""


def rerun_analytics_config_path(env: Mapping[str, str] | None = None) -> Path:
    """The analytics config rerun would read under ``env`` (Linux rules of the ``directories``
    crate)."""
    env = os.environ if env is None else env
    xdg = env.get("XDG_CONFIG_HOME", "")
    base = Path(xdg) if xdg and Path(xdg).is_absolute() else Path.home() / ".config"
    return base / "rerun" / ANALYTICS_FILE


def _disables_analytics(path: Path) -> bool:
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return False
    return isinstance(data, dict) and data.get("analytics_enabled") is False


def _private_config_home() -> Path:
    """``<tmp>/rlsteer-rerun-config-<uid>``, or a fresh private folder if that one is not ours."""
    uid = os.getuid() if hasattr(os, "getuid") else 0
    home = Path(tempfile.gettempdir()) / f"rlsteer-rerun-config-{uid}"
    try:
        home.mkdir(mode=0o700, exist_ok=True)
        st = home.lstat()
        if stat.S_ISDIR(st.st_mode) and (not hasattr(os, "getuid") or st.st_uid == uid):
            return home
    except OSError:
        pass
    return Path(tempfile.mkdtemp(prefix="rlsteer-rerun-config-"))


def disable_rerun_analytics() -> Path:
    """Make sure rerun's analytics are off for this process and its children; idempotent.

    Returns the analytics config rerun will read. See the module docstring for the rules.
    """
    os.environ.pop("FORCE_RERUN_ANALYTICS", None)
    current = rerun_analytics_config_path()
    if _disables_analytics(current):
        return current
    home = _private_config_home()
    config = home / "rerun" / ANALYTICS_FILE
    if not _disables_analytics(config):
        config.parent.mkdir(parents=True, exist_ok=True)
        body = {
            "analytics_enabled": False,
            "analytics_id": "rlsteer-analytics-disabled",
            "metadata": {},
            "config_file_path": str(config),
            "data_dir_path": str(home / "rerun" / "analytics-data"),
        }
        tmp = config.with_name(f".{ANALYTICS_FILE}.{os.getpid()}.tmp")
        tmp.write_text(json.dumps(body), encoding="utf-8")
        os.replace(tmp, config)
    os.environ["XDG_CONFIG_HOME"] = str(home)
    return config


__all__ = ["ANALYTICS_FILE", "disable_rerun_analytics", "rerun_analytics_config_path"]
