"""Analog pictures through OpenCV: a v4l2 camera or framegrabber, a video file, a folder of images.

They carry no header: each source synthesises one (`bridge.sources.base`), ``sim_time_s`` from
the capture time since the source opened (v4l2) or ``index / fps`` (files).
"""

from __future__ import annotations

import errno
import fcntl
import os
import stat
import struct
import threading
import time
from pathlib import Path

import cv2
import numpy as np

from bridge.errors import FrameSourceError, LinkConfigError
from bridge.frame import Frame
from bridge.sources.base import FrameSource, _Counters, _HeaderSynth
from bridge.video import LinkStats

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".pgm", ".ppm", ".webp")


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


__all__ = ["IMAGE_SUFFIXES", "FileFrameSource", "V4l2FrameSource", "probe_v4l2_device"]
