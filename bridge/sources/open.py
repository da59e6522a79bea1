"""The frame source a URL names: `open_frame_source`.

==============================================  ============================================
URL                                             source
==============================================  ============================================
``zenoh`` / ``zenoh://``                        `ZenohFrameSource`, default endpoints
``zenoh://127.0.0.1:7447``                      connect to that endpoint
``zenoh://?listen=127.0.0.1:7447``              listen on that endpoint instead
``v4l2:///dev/video0?width=640&height=480``     `V4l2FrameSource` (also ``fps``, ``fourcc``)
``file:///path/video.avi`` / ``file://DIR``     `FileFrameSource` (``fps``, ``loop``, ``seq``)
``replay:///path/run.rlsrec``                   `RecordingFrameSource` (``pace``)
==============================================  ============================================

A ``file://`` URL that names a wire recording opens it as ``replay://`` does.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path
from typing import Any
from urllib.parse import parse_qs, unquote, urlsplit

from bridge import keys
from bridge.errors import LinkConfigError, RecordingError
from bridge.recording import Recorder, is_recording
from bridge.sources.base import FrameSource
from bridge.sources.capture import FileFrameSource, V4l2FrameSource
from bridge.sources.replay import RecordingFrameSource, RecordingTap
from bridge.sources.zenoh import ZenohFrameSource
from bridge.zenoh_config import ZenohConfig, parse_endpoint


def _options(query: str, allowed: set[str], url: str) -> dict[str, str]:
    raw = parse_qs(query, keep_blank_values=True, strict_parsing=False)
    unknown = sorted(set(raw) - allowed)
    if unknown:
        raise LinkConfigError(f"{url}: unknown option(s) {unknown}; allowed: {sorted(allowed)}")
    return {k: v[-1] for k, v in raw.items()}


def _int_opt(opts: dict[str, str], name: str, url: str) -> int | None:
    if name not in opts:
        return None
    try:
        value = int(opts[name])
    except ValueError:
        raise LinkConfigError(f"{url}: option {name}={opts[name]!r} is not an integer") from None
    if value <= 0:
        raise LinkConfigError(f"{url}: option {name} must be > 0")
    return value


def _float_opt(opts: dict[str, str], name: str, url: str) -> float | None:
    if name not in opts:
        return None
    try:
        value = float(opts[name])
    except ValueError:
        raise LinkConfigError(f"{url}: option {name}={opts[name]!r} is not a number") from None
    if not value > 0:
        raise LinkConfigError(f"{url}: option {name} must be > 0")
    return value


def _bool_opt(opts: dict[str, str], name: str, url: str, default: bool) -> bool:
    if name not in opts:
        return default
    text = opts[name].lower()
    if text in ("1", "true", "yes", "on", ""):
        return True
    if text in ("0", "false", "no", "off"):
        return False
    raise LinkConfigError(f"{url}: option {name}={opts[name]!r} is not a boolean")


def _url_path(parts: Any) -> str:
    """``file:///abs``, ``file://rel/dir`` and ``file:rel`` all name a path."""
    return unquote(parts.netloc + parts.path)


def open_frame_source(
    url: str = "zenoh",
    *,
    vehicle_id: str = keys.DEFAULT_VEHICLE_ID,
    zenoh: ZenohConfig | None = None,
    record: str | Path | None = None,
    gray: bool = False,
) -> FrameSource:
    """Open the source a URL names (table in the module docstring).

    ``zenoh`` is the session configuration for a bare ``zenoh`` URL (an endpoint in the URL wins);
    ``record`` wraps the source in a `RecordingTap` writing to that file. ``gray=True``: the
    JPEG sources (zenoh, replay) decode colour frames straight to luma (see `decode_frame`).
    """
    if not isinstance(url, str) or not url.strip():
        raise LinkConfigError("frame source URL is empty")
    text = url.strip()
    parts = urlsplit(text if "://" in text or ":" in text else text + "://")
    scheme = parts.scheme.lower()
    source: FrameSource
    if scheme == "zenoh":
        opts = _options(parts.query, {"listen", "mode", "vehicle"}, url)
        cfg = zenoh if zenoh is not None else ZenohConfig.connector()
        changes: dict[str, Any] = {}
        if parts.netloc or "listen" in opts:
            # Endpoints in the URL replace the configured ones.
            changes["connect"] = (parse_endpoint(parts.netloc, what=url),) if parts.netloc else ()
            changes["listen"] = (
                (parse_endpoint(opts["listen"], what=url),) if "listen" in opts else ()
            )
        if "mode" in opts:
            changes["mode"] = opts["mode"]
        if changes:
            cfg = replace(cfg, **changes)
        source = ZenohFrameSource(cfg, vehicle_id=opts.get("vehicle", vehicle_id), gray=gray)
    elif scheme == "v4l2":
        opts = _options(parts.query, {"width", "height", "fps", "fourcc", "seq"}, url)
        device = _url_path(parts) or "/dev/video0"
        source = V4l2FrameSource(
            device,
            width=_int_opt(opts, "width", url),
            height=_int_opt(opts, "height", url),
            fps=_float_opt(opts, "fps", url),
            fourcc=opts.get("fourcc"),
            decode_seq=_bool_opt(opts, "seq", url, True),
        )
    elif scheme == "file":
        opts = _options(parts.query, {"fps", "loop", "seq", "pace"}, url)
        path = _url_path(parts)
        if not path:
            raise LinkConfigError(f"{url}: file URL without a path")
        if is_recording(path):
            source = RecordingFrameSource(
                path,
                pace=_bool_opt(opts, "pace", url, False),
                loop=_bool_opt(opts, "loop", url, False),
                gray=gray,
            )
        else:
            source = FileFrameSource(
                path,
                fps=_float_opt(opts, "fps", url),
                loop=_bool_opt(opts, "loop", url, False),
                decode_seq=_bool_opt(opts, "seq", url, True),
            )
    elif scheme == "replay":
        opts = _options(parts.query, {"pace", "loop"}, url)
        path = _url_path(parts)
        if not path:
            raise LinkConfigError(f"{url}: replay URL without a path")
        source = RecordingFrameSource(
            path,
            pace=_bool_opt(opts, "pace", url, False),
            loop=_bool_opt(opts, "loop", url, False),
            gray=gray,
        )
    else:
        raise LinkConfigError(
            f"unknown frame source {url!r}; use zenoh[://HOST:PORT], v4l2:///dev/videoN, "
            "file://PATH or replay://PATH"
        )
    if record is not None:
        try:
            recorder = Recorder(record)
        except RecordingError:
            source.close()
            raise
        source = RecordingTap(source, recorder)
    return source


__all__ = ["open_frame_source"]
