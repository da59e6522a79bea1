"""Frame sources: one interface, the same `Frame` out, whatever delivers the pictures.

The System-PC reads frames through `FrameSource` so the same code runs on the simulator's zenoh
channel, on a real v4l2 framegrabber or camera, on a video file or folder of images, and on a
wire recording:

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

Analog sources (v4l2, files) have no header, so they synthesise one: ``seq`` comes from the
stamped pixel code (`bridge.seqcode`) when the picture carries one (flag ``SEQ_FROM_PIXELS``), else
it counts frames; ``sim_time_s`` is the capture time since the source opened (v4l2) or
``index / fps`` (files); the noise record says ``analog`` (unknown).

Every source counts what it saw (`LinkStats`: received, decoded, corrupt, dropped, gaps) and
never raises on a bad frame: ``read`` skips it, counts it, and returns the next good one or None
when ``timeout_s`` passes. Opening errors (missing or busy device, unreadable file) raise
`FrameSourceError` at once, naming the device or file.
"""

from __future__ import annotations

import abc
import errno
import fcntl
import os
import stat
import struct
import threading
import time
from collections.abc import Iterator
from dataclasses import replace
from pathlib import Path
from typing import Any
from urllib.parse import parse_qs, unquote, urlsplit

import cv2
import numpy as np
import zenoh

from bridge import keys, seqcode
from bridge.errors import FrameError, FrameSourceError, LinkConfigError, RecordingError
from bridge.frame import Frame, FrameFlags, FrameHeader, decode_frame, encode_jpeg
from bridge.noise.record import NoiseRecord
from bridge.recording import KIND_VIDEO, Player, Recorder, is_recording
from bridge.video import LinkStats, VideoSubscriber
from bridge.zenoh_config import ZenohConfig, open_session, parse_endpoint

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".pgm", ".ppm", ".webp")


class FrameSource(abc.ABC):
    """Where frames come from. A context manager; ``close`` twice is safe."""

    name: str = "source"

    @abc.abstractmethod
    def read(self, timeout_s: float) -> Frame | None:
        """The next (for live sources: the newest) frame, or None after ``timeout_s``."""

    @property
    @abc.abstractmethod
    def stats(self) -> LinkStats:
        """What the source has seen so far."""

    @property
    def at_end(self) -> bool:
        """True when a finite source (file, recording) has no more frames."""
        return False

    @abc.abstractmethod
    def close(self) -> None:
        """Release the device/session/file; idempotent."""

    def __enter__(self) -> FrameSource:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def frames(self, timeout_s: float = 1.0) -> Iterator[Frame]:
        """Iterate frames until the source ends or ``timeout_s`` passes without one."""
        while True:
            frame = self.read(timeout_s)
            if frame is None:
                return
            yield frame


class _Counters:
    """Mutable counters + sequence tracking shared by the non-zenoh sources."""

    def __init__(self) -> None:
        self.lock = threading.Lock()
        self.received = 0
        self.decoded = 0
        self.corrupt = 0
        self.dropped = 0
        self.gaps = 0
        self.restarts = 0
        self.pending = 0
        self.last_seq: int | None = None

    def track_seq(self, seq: int) -> None:
        last = self.last_seq
        if last is not None:
            if seq > last:
                self.gaps += seq - last - 1
            else:
                self.restarts += 1
        self.last_seq = seq

    def snapshot(self) -> LinkStats:
        with self.lock:
            return LinkStats(
                received=self.received,
                decoded=self.decoded,
                corrupt=self.corrupt,
                dropped=self.dropped,
                gaps=self.gaps,
                restarts=self.restarts,
                pending=self.pending,
                last_seq=self.last_seq,
            )


class _HeaderSynth:
    """Makes headers for analog pictures: seq from the pixel code when present, else a count."""

    def __init__(self, decode_seq: bool) -> None:
        self.decode_seq = decode_seq
        self._code = seqcode.SeqCode()
        self._last_full: int | None = None
        self._count = 0

    def header(self, image: np.ndarray, sim_time_s: float, capture_ns: int) -> FrameHeader:
        flags = FrameFlags.SYNTHETIC
        seq: int
        value = self._code.decode(image) if self.decode_seq else None
        if value is not None:
            seq = seqcode.unwrap(value, self._last_full)
            self._last_full = seq
            flags |= FrameFlags.SEQ_FROM_PIXELS
        else:
            seq = self._count if self._last_full is None else self._last_full + 1
            if self._last_full is not None:
                self._last_full = seq
        self._count += 1
        h, w = image.shape[:2]
        return FrameHeader(
            seq=seq,
            sim_time_s=sim_time_s,
            send_time_ns=capture_ns,
            width=w,
            height=h,
            channels=1 if image.ndim == 2 else 3,
            noise=NoiseRecord.analog(),
            flags=flags,
        )


# --------------------------------------------------------------------------------- zenoh
class ZenohFrameSource(FrameSource):
    """Frames from the simulator's zenoh video channel (keeps only the newest)."""

    name = "zenoh"

    def __init__(
        self,
        config: ZenohConfig | None = None,
        *,
        vehicle_id: str = keys.DEFAULT_VEHICLE_ID,
        session: zenoh.Session | None = None,
        gray: bool = False,
    ) -> None:
        self.config = config if config is not None else ZenohConfig.connector()
        self._own_session = session is None
        self._session = session if session is not None else open_session(self.config)
        try:
            self._sub = VideoSubscriber(self._session, vehicle_id, gray=gray)
        except Exception:
            if self._own_session:
                self._session.close()
            raise
        self._closed = False

    def read(self, timeout_s: float) -> Frame | None:
        if self._closed:
            return None
        return self._sub.read(timeout_s)

    @property
    def stats(self) -> LinkStats:
        return self._sub.stats

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        self._sub.close()
        if self._own_session:
            self._session.close()


# --------------------------------------------------------------------------------- v4l2
# VIDIOC_QUERYCAP = _IOR('V', 0, struct v4l2_capability), sizeof(v4l2_capability) = 104
_VIDIOC_QUERYCAP = (2 << 30) | (104 << 16) | (ord("V") << 8) | 0
_V4L2_CAP_VIDEO_CAPTURE = 0x00000001
_V4L2_CAP_VIDEO_CAPTURE_MPLANE = 0x00001000
_V4L2_CAP_DEVICE_CAPS = 0x80000000


def probe_v4l2_device(device: str) -> str:
    """Check that ``device`` is a V4L2 video capture node; returns its card name.

    Done with plain ``open`` + ``VIDIOC_QUERYCAP`` before OpenCV sees the device, so a wrong path,
    a missing device, a permission problem or a non-video node gives a clear `FrameSourceError`
    naming the device at once instead of an OpenCV hang or a silent empty capture.
    """
    try:
        st = os.stat(device)
    except FileNotFoundError:
        raise FrameSourceError(f"{device}: no such capture device") from None
    except OSError as exc:
        raise FrameSourceError(f"{device}: cannot stat: {exc.strerror}") from exc
    if not stat.S_ISCHR(st.st_mode):
        raise FrameSourceError(f"{device}: not a character device (not a v4l2 capture device)")
    try:
        fd = os.open(device, os.O_RDWR | os.O_NONBLOCK)
    except OSError as exc:
        reason = {
            errno.EBUSY: "device busy (in use by another program)",
            errno.EACCES: "permission denied (add the user to the 'video' group)",
            errno.ENODEV: "device vanished",
            errno.ENXIO: "no device behind this node",
        }.get(exc.errno or 0, exc.strerror or str(exc))
        raise FrameSourceError(f"{device}: cannot open: {reason}") from exc
    try:
        buf = bytearray(104)
        try:
            fcntl.ioctl(fd, _VIDIOC_QUERYCAP, buf, True)
        except OSError as exc:
            raise FrameSourceError(
                f"{device}: not a v4l2 device (VIDIOC_QUERYCAP: {exc.strerror})"
            ) from exc
    finally:
        os.close(fd)
    card = bytes(buf[16:48]).split(b"\0", 1)[0].decode("utf-8", "replace")
    caps, device_caps = struct.unpack_from("<II", buf, 84)
    effective = device_caps if caps & _V4L2_CAP_DEVICE_CAPS else caps
    if not effective & (_V4L2_CAP_VIDEO_CAPTURE | _V4L2_CAP_VIDEO_CAPTURE_MPLANE):
        raise FrameSourceError(f"{device}: {card or 'device'} is not a video capture device")
    return card


class V4l2FrameSource(FrameSource):
    """A real camera or framegrabber through OpenCV's V4L2 backend.

    A capture thread reads continuously and keeps only the newest picture (as the zenoh link
    does), so ``read`` never returns a stale buffered frame; pictures replaced before they were
    read are counted as dropped.
    """

    name = "v4l2"

    def __init__(
        self,
        device: str = "/dev/video0",
        *,
        width: int | None = None,
        height: int | None = None,
        fps: float | None = None,
        fourcc: str | None = None,
        decode_seq: bool = True,
        open_timeout_s: float = 2.0,
    ) -> None:
        self.device = device
        self.card = probe_v4l2_device(device)
        if fourcc is not None and len(fourcc) != 4:
            raise LinkConfigError(f"v4l2 fourcc must be 4 characters, got {fourcc!r}")
        cap = cv2.VideoCapture(device, cv2.CAP_V4L2)
        if not cap.isOpened():
            cap.release()
            raise FrameSourceError(f"{device}: OpenCV cannot open it (busy or unsupported)")
        if fourcc is not None:
            cap.set(cv2.CAP_PROP_FOURCC, cv2.VideoWriter.fourcc(*fourcc))
        if width is not None:
            cap.set(cv2.CAP_PROP_FRAME_WIDTH, width)
        if height is not None:
            cap.set(cv2.CAP_PROP_FRAME_HEIGHT, height)
        if fps is not None:
            cap.set(cv2.CAP_PROP_FPS, fps)
        cap.set(cv2.CAP_PROP_BUFFERSIZE, 1)
        self._cap = cap
        self._counters = _Counters()
        self._synth = _HeaderSynth(decode_seq)
        self._cond = threading.Condition(self._counters.lock)
        self._latest: tuple[np.ndarray, int] | None = None
        self._first_result = threading.Event()
        self._error: str | None = None
        self._stop = False
        self._closed = False
        self._t0 = time.monotonic_ns()
        self._thread = threading.Thread(target=self._run, name=f"v4l2:{device}", daemon=True)
        self._thread.start()
        # A busy device typically fails its first read (VIDIOC_STREAMON: EBUSY): report it now.
        # No answer within open_timeout_s is not an error (a framegrabber without signal).
        self._first_result.wait(open_timeout_s)
        if self._error is not None:
            self.close()
            raise FrameSourceError(f"{device}: {self._error}")

    def _run(self) -> None:
        failures = 0
        while not self._stop:
            ok, image = self._cap.read()
            now = time.time_ns()
            if not ok or image is None:
                failures += 1
                if not self._first_result.is_set() or failures >= 25:
                    self._error = "capture failed (device busy, unplugged or no stream)"
                    self._first_result.set()
                    with self._cond:
                        self._cond.notify_all()
                    return
                continue
            failures = 0
            self._first_result.set()
            with self._cond:
                self._counters.received += 1
                if self._latest is not None:
                    self._counters.dropped += 1
                self._latest = (image, now)
                self._counters.pending = 1
                self._cond.notify_all()

    def read(self, timeout_s: float) -> Frame | None:
        deadline = time.monotonic() + max(0.0, timeout_s)
        with self._cond:
            while self._latest is None and not self._closed and self._error is None:
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    return None
                self._cond.wait(remaining)
            if self._latest is None:
                if self._error is not None and not self._closed:
                    raise FrameSourceError(f"{self.device}: {self._error}")
                return None
            (image, t_ns), self._latest = self._latest, None
            self._counters.pending = 0
        if image.dtype != np.uint8 or image.ndim not in (2, 3):
            with self._cond:
                self._counters.corrupt += 1
            return None
        sim_time_s = (time.monotonic_ns() - self._t0) * 1e-9
        header = self._synth.header(image, sim_time_s, t_ns)
        with self._cond:
            self._counters.decoded += 1
            self._counters.track_seq(header.seq)
        return Frame(header=header, image=image, jpeg=None, recv_time_ns=t_ns)

    @property
    def stats(self) -> LinkStats:
        return self._counters.snapshot()

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        self._stop = True
        with self._cond:
            self._cond.notify_all()
        if threading.current_thread() is not self._thread and self._thread.is_alive():
            self._thread.join(timeout=3.0)
        if not self._thread.is_alive():
            self._cap.release()
        # else: the capture thread is stuck inside a driver read; releasing the capture under
        # it could crash the process, so the (daemon) thread keeps it until exit.


# --------------------------------------------------------------------------------- files
class FileFrameSource(FrameSource):
    """A video file (anything OpenCV reads) or a folder of images, in name order.

    Files are not live: ``read`` returns the next picture at once and None at the end
    (``at_end``); ``loop=True`` starts again from the beginning.
    """

    name = "file"

    def __init__(
        self,
        path: str | Path,
        *,
        fps: float | None = None,
        loop: bool = False,
        decode_seq: bool = True,
    ) -> None:
        self.path = Path(path)
        self.loop = loop
        self._counters = _Counters()
        self._synth = _HeaderSynth(decode_seq)
        self._index = 0
        self._bad_in_a_row = 0
        self._end = False
        self._closed = False
        self._cap: cv2.VideoCapture | None = None
        self._images: list[Path] = []
        if self.path.is_dir():
            self._images = sorted(
                p for p in self.path.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES and p.is_file()
            )
            if not self._images:
                raise FrameSourceError(
                    f"{self.path}: folder holds no images ({', '.join(IMAGE_SUFFIXES)})"
                )
            self.fps = float(fps) if fps else 25.0
        elif self.path.is_file():
            cap = cv2.VideoCapture(str(self.path))
            if not cap.isOpened():
                cap.release()
                raise FrameSourceError(f"{self.path}: not a video file OpenCV can read")
            self._cap = cap
            file_fps = cap.get(cv2.CAP_PROP_FPS)
            self.fps = float(fps) if fps else (file_fps if file_fps and file_fps > 0 else 25.0)
        else:
            raise FrameSourceError(f"{self.path}: no such file or folder")
        if self.fps <= 0:
            raise LinkConfigError(f"file source fps must be > 0, got {self.fps}")

    @property
    def at_end(self) -> bool:
        return self._end

    def _next_image(self) -> np.ndarray | None | bool:
        """An image, None for an unreadable one, or False at the end."""
        if self._cap is not None:
            ok, image = self._cap.read()
            if not ok:
                if self.loop and self._index > 0:
                    self._cap.set(cv2.CAP_PROP_POS_FRAMES, 0)
                    ok, image = self._cap.read()
                if not ok:
                    return False
            return image if image is not None else None
        if self._index >= len(self._images):
            if not self.loop:
                return False
            self._index = 0
        path = self._images[self._index % len(self._images)]
        loaded = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
        if loaded is None or loaded.dtype != np.uint8:
            return None  # unreadable, or 16-bit/float: not a camera frame
        if loaded.ndim == 3 and loaded.shape[2] == 4:
            return np.asarray(cv2.cvtColor(loaded, cv2.COLOR_BGRA2BGR))
        if loaded.ndim == 3 and loaded.shape[2] == 1:
            return np.asarray(loaded[:, :, 0])
        return np.asarray(loaded)

    def read(self, timeout_s: float) -> Frame | None:
        if self._closed or self._end:
            return None
        while True:
            image = self._next_image()
            if image is False:
                self._end = True
                return None
            index = self._index
            self._index += 1
            self._counters.received += 1
            if image is None or not isinstance(image, np.ndarray):
                self._counters.corrupt += 1
                self._bad_in_a_row += 1
                if self._images and self._bad_in_a_row >= len(self._images):
                    self._end = True  # looping over a folder with nothing readable left
                    return None
                continue
            self._bad_in_a_row = 0
            now = time.time_ns()
            header = self._synth.header(image, index / self.fps, now)
            self._counters.decoded += 1
            self._counters.track_seq(header.seq)
            return Frame(header=header, image=image, jpeg=None, recv_time_ns=now)

    @property
    def stats(self) -> LinkStats:
        return self._counters.snapshot()

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        if self._cap is not None:
            self._cap.release()


# --------------------------------------------------------------------------------- replay
class RecordingFrameSource(FrameSource):
    """Replays the video records of a wire recording (`bridge.recording`), deterministically.

    Frames come back with their recorded receive times. ``pace=True`` reproduces the recorded
    inter-arrival times; the default hands frames out as fast as they are asked for (offline
    re-runs). Damaged records and frames that fail to decode are counted as corrupt.
    """

    name = "replay"

    def __init__(
        self, path: str | Path, *, pace: bool = False, loop: bool = False, gray: bool = False
    ) -> None:
        self.path = Path(path)
        self.gray = gray
        try:
            self._player = Player(self.path)
        except RecordingError as exc:
            raise FrameSourceError(str(exc)) from exc
        self.pace = pace
        self.loop = loop
        self._counters = _Counters()
        self._end = False
        self._closed = False
        self._first_recv: int | None = None
        self._t0 = 0.0
        self._damage_seen = 0

    @property
    def at_end(self) -> bool:
        return self._end

    @property
    def truncated(self) -> bool:
        return self._player.truncated

    def read(self, timeout_s: float) -> Frame | None:
        if self._closed or self._end:
            return None
        while True:
            rec = self._player.next_record()
            if rec is None:
                self._counters.corrupt += self._player.damaged - self._damage_seen
                self._damage_seen = self._player.damaged
                if self.loop and self._player.records > 0:
                    self._player.rewind()
                    self._damage_seen = 0
                    continue
                self._end = True
                return None
            if rec.kind != KIND_VIDEO:
                continue
            self._counters.received += 1
            try:
                frame = decode_frame(
                    rec.payload, rec.header, recv_time_ns=rec.recv_time_ns, gray=self.gray
                )
            except FrameError:
                self._counters.corrupt += 1
                continue
            if self.pace:
                self._wait_for(rec.recv_time_ns)
            self._counters.decoded += 1
            self._counters.track_seq(frame.header.seq)
            return frame

    def _wait_for(self, recv_ns: int) -> None:
        now = time.monotonic()
        if self._first_recv is None:
            self._first_recv, self._t0 = recv_ns, now
            return
        due = self._t0 + (recv_ns - self._first_recv) * 1e-9
        if due > now:
            time.sleep(due - now)

    @property
    def stats(self) -> LinkStats:
        return self._counters.snapshot()

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        self._player.close()


class RecordingTap(FrameSource):
    """Wraps a source and records every frame it hands out (what the System-PC actually saw)."""

    def __init__(self, source: FrameSource, recorder: Recorder) -> None:
        self.source = source
        self.recorder = recorder
        self.name = f"{source.name}+record"

    def read(self, timeout_s: float) -> Frame | None:
        frame = self.source.read(timeout_s)
        if frame is not None:
            self.recorder.write_frame(frame)
        return frame

    @property
    def stats(self) -> LinkStats:
        return self.source.stats

    @property
    def at_end(self) -> bool:
        return self.source.at_end

    def close(self) -> None:
        self.source.close()
        self.recorder.close()


# --------------------------------------------------------------------------------- URLs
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


def frame_to_jpeg(frame: Frame, quality: int = 85) -> bytes:
    """The frame's JPEG bytes (encoded now for analog frames that have none)."""
    return frame.jpeg if frame.jpeg is not None else encode_jpeg(frame.image, quality)


__all__ = [
    "FileFrameSource",
    "FrameSource",
    "RecordingFrameSource",
    "RecordingTap",
    "V4l2FrameSource",
    "ZenohFrameSource",
    "frame_to_jpeg",
    "open_frame_source",
    "probe_v4l2_device",
]
