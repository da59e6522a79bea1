"""Frame sources: files, folders, devices, URLs, and one contract every source keeps."""

from __future__ import annotations

import os
from pathlib import Path

import cv2
import numpy as np
import pytest

from bridge.errors import FrameSourceError, LinkConfigError
from bridge.frame import Frame, FrameFlags
from bridge.recording import Recorder
from bridge.seqcode import SeqCode
from bridge.sources.base import FrameSource
from bridge.sources.capture import FileFrameSource, V4l2FrameSource, probe_v4l2_device
from bridge.sources.open import open_frame_source
from bridge.sources.replay import RecordingFrameSource, RecordingTap
from bridge.sources.zenoh import ZenohFrameSource
from bridge.video import VideoPublisher
from bridge.video_tool import road_pattern
from bridge.zenoh_config import ZenohConfig, free_tcp_port, open_session


def _write_avi(path: Path, n: int, start_seq: int = 500, stamp: bool = True) -> None:
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter.fourcc(*"MJPG"), 25.0, (320, 240))
    assert writer.isOpened()
    code = SeqCode()
    for i in range(n):
        img = road_pattern(320, 240, i * 0.04)
        if stamp:
            code.stamp(img, start_seq + i)
        writer.write(img)
    writer.release()


@pytest.fixture()
def avi(tmp_path: Path) -> Path:
    path = tmp_path / "drive.avi"
    _write_avi(path, 20)
    return path


def test_avi_written_by_cv2_videowriter(avi: Path) -> None:
    with FileFrameSource(avi) as src:
        frames = list(src.frames(timeout_s=0.1))
        assert src.at_end and src.read(0.1) is None
        stats = src.stats
    assert len(frames) == 20
    for i, f in enumerate(frames):
        assert f.image.shape == (240, 320, 3) and f.image.dtype == np.uint8
        assert f.jpeg is None
        h = f.header
        assert h.flags & FrameFlags.SYNTHETIC and h.flags & FrameFlags.SEQ_FROM_PIXELS
        assert h.seq == 500 + i  # read back from the pixels
        assert h.sim_time_s == pytest.approx(i / 25.0)
        assert h.noise.preset == "analog"
    assert (stats.received, stats.decoded, stats.corrupt, stats.gaps) == (20, 20, 0, 0)


def test_avi_without_code_counts_frames(tmp_path: Path) -> None:
    path = tmp_path / "plain.avi"
    _write_avi(path, 5, stamp=False)
    with open_frame_source(f"file://{path}?fps=10") as src:
        frames = list(src.frames(0.1))
    assert [f.header.seq for f in frames] == [0, 1, 2, 3, 4]
    assert not any(f.header.flags & FrameFlags.SEQ_FROM_PIXELS for f in frames)
    assert frames[2].header.sim_time_s == pytest.approx(0.2)


def test_loop_restarts_a_file(avi: Path) -> None:
    with FileFrameSource(avi, loop=True, decode_seq=False) as src:
        got = [src.read(0.1) for _ in range(45)]
    assert all(f is not None for f in got) and not src.at_end


def test_folder_of_images(tmp_path: Path) -> None:
    code = SeqCode()
    for i in range(4):
        img = code.stamp(road_pattern(160, 120, i * 0.1), 70 + i)
        cv2.imwrite(str(tmp_path / f"frame_{i:03d}.png"), img)
    cv2.imwrite(str(tmp_path / "frame_004.jpg"), code.stamp(road_pattern(160, 120, 0.5), 74))
    gray = code.stamp(road_pattern(160, 120, 0.6)[:, :, 1].copy(), 75)
    cv2.imwrite(str(tmp_path / "frame_005.png"), gray)
    (tmp_path / "frame_002b.png").write_bytes(b"not a png at all")
    (tmp_path / "notes.txt").write_text("ignored")
    with open_frame_source(f"file://{tmp_path}") as src:
        frames = list(src.frames(0.1))
        stats = src.stats
    assert [f.header.seq for f in frames] == [70, 71, 72, 73, 74, 75]
    assert frames[-1].image.ndim == 2 and frames[-1].header.channels == 1
    assert (stats.received, stats.decoded, stats.corrupt) == (7, 6, 1)


def test_file_source_errors(tmp_path: Path) -> None:
    with pytest.raises(FrameSourceError, match="no such file"):
        FileFrameSource(tmp_path / "missing.avi")
    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(FrameSourceError, match="no images"):
        FileFrameSource(empty)
    junk = tmp_path / "junk.avi"
    junk.write_bytes(b"\0" * 100)
    with pytest.raises(FrameSourceError, match="junk.avi"):
        FileFrameSource(junk)


# ------------------------------------------------------------------------------ devices
def test_missing_device_names_it() -> None:
    assert not os.path.exists("/dev/video99")
    with pytest.raises(FrameSourceError, match="/dev/video99"):
        V4l2FrameSource("/dev/video99")
    with pytest.raises(FrameSourceError, match="/dev/video99"):
        open_frame_source("v4l2:///dev/video99?width=640&height=480&fps=25&fourcc=MJPG")


def test_non_device_path_names_it(tmp_path: Path) -> None:
    regular = tmp_path / "video0"
    regular.write_bytes(b"")
    with pytest.raises(FrameSourceError, match=f"{regular}.*not a character device"):
        V4l2FrameSource(str(regular))
    with pytest.raises(FrameSourceError, match="not a character device"):
        probe_v4l2_device(str(tmp_path))


def test_character_device_that_is_not_v4l2() -> None:
    with pytest.raises(FrameSourceError, match="/dev/null: not a v4l2 device"):
        V4l2FrameSource("/dev/null")


# ------------------------------------------------------------------------------ URLs
@pytest.mark.parametrize(
    ("url", "match"),
    [
        ("", "empty"),
        ("rtsp://camera/stream", "unknown frame source"),
        ("v4l2:///dev/video0?width=abc", "width"),
        ("v4l2:///dev/video0?resolution=hd", "resolution"),
        ("v4l2:///dev/video0?fps=-5", "fps"),
        ("file://", "without a path"),
        ("file:///tmp/x?loop=maybe", "loop"),
        ("zenoh://0.0.0.0:7447", "wildcard"),
        ("zenoh://10.1.2.3:7447", "not a loopback"),
        ("zenoh://localhost:7447", "host names need allow_remote"),
        ("zenoh://127.0.0.1", "port"),
        ("zenoh://?speed=fast", "speed"),
        ("replay://", "without a path"),
    ],
)
def test_bad_urls(url: str, match: str) -> None:
    with pytest.raises(LinkConfigError, match=match):
        open_frame_source(url)


# ------------------------------------------------------------------------------ contract


@pytest.fixture(params=["file", "folder", "replay", "zenoh", "tap"])
def any_source(request: pytest.FixtureRequest, tmp_path: Path):  # type: ignore[no-untyped-def]
    """Every FrameSource implementation holding (or receiving) 6 frames."""
    kind = request.param
    if kind == "file":
        _write_avi(tmp_path / "c.avi", 6)
        yield open_frame_source(f"file://{tmp_path / 'c.avi'}"), None
    elif kind == "folder":
        for i in range(6):
            cv2.imwrite(str(tmp_path / f"{i}.png"), road_pattern(160, 120, i * 0.1))
        yield open_frame_source(f"file://{tmp_path}"), None
    elif kind == "replay":
        from bridge.frame import encode_frame

        with Recorder(tmp_path / "c.rlsrec") as rec:
            for i in range(6):
                jpeg, hdr = encode_frame(road_pattern(160, 120, i * 0.1), seq=i, sim_time_s=i)
                rec.write_video(jpeg, hdr)
        yield open_frame_source(f"replay://{tmp_path / 'c.rlsrec'}"), None
    elif kind == "tap":
        _write_avi(tmp_path / "t.avi", 6)
        src = open_frame_source(f"file://{tmp_path / 't.avi'}", record=tmp_path / "tap.rlsrec")
        yield src, tmp_path / "tap.rlsrec"
    else:
        port = free_tcp_port()
        src = open_frame_source(f"zenoh://?listen=127.0.0.1:{port}")
        session = open_session(ZenohConfig.connector(port))
        pub = VideoPublisher(session)
        try:
            assert pub.wait_for_subscriber(10.0)
            yield src, (pub, session)
        finally:
            pub.close()
            session.close()


def test_source_contract(any_source) -> None:  # type: ignore[no-untyped-def]
    src, extra = any_source
    assert isinstance(src, FrameSource)
    with src:
        got: list[Frame] = []
        if isinstance(src, ZenohFrameSource):
            pub, _ = extra
            from bridge.frame import encode_frame

            for i in range(6):
                jpeg, hdr = encode_frame(road_pattern(160, 120, i * 0.1), seq=i, sim_time_s=i)
                pub.publish(jpeg, hdr)
                f = src.read(5.0)
                assert f is not None
                got.append(f)
            assert src.read(0.05) is None  # live source: timeout gives None
            assert not src.at_end
        else:
            got = list(src.frames(timeout_s=0.5))
            assert src.at_end and src.read(0.05) is None
        assert len(got) == 6
        for f in got:
            assert isinstance(f, Frame)
            assert f.image.dtype == np.uint8 and f.image.shape == f.header.shape
            assert isinstance(f.recv_time_ns, int)
        seqs = [f.header.seq for f in got]
        assert seqs == sorted(seqs) and len(set(seqs)) == 6
        s = src.stats
        assert s.decoded == 6 and s.received >= 6 and s.corrupt == 0
        assert s.received == s.decoded + s.corrupt + s.dropped + s.pending
    src.close()  # closing twice is safe
    if isinstance(src, RecordingTap):
        with RecordingFrameSource(extra) as replay:
            again = list(replay.frames(0.1))
        assert [f.header for f in again] == [f.header for f in got]


def test_looping_over_unreadable_images_ends(tmp_path: Path) -> None:
    for i in range(3):
        (tmp_path / f"{i}.png").write_bytes(b"broken")
    with FileFrameSource(tmp_path, loop=True) as src:
        assert src.read(0.1) is None and src.at_end
        assert src.stats.corrupt == 3
