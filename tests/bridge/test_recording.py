"""Wire recordings: round trip, a truncated tail, damage in the middle, foreign files, replay."""

from __future__ import annotations

import os
import struct
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from bridge.errors import FrameSourceError, RecordingError
from bridge.frame import decode_frame, encode_frame
from bridge.noise.link import AnalogLink
from bridge.recording import (
    FILE_HEADER_SIZE,
    KIND_TELEMETRY,
    KIND_VIDEO,
    MAGIC,
    RECORD_FIXED_SIZE,
    Player,
    Recorder,
    is_recording,
)
from bridge.sources.open import open_frame_source
from bridge.sources.replay import RecordingFrameSource
from bridge.video_tool import road_pattern


def _wire_frames(n: int, start: int = 0) -> list[tuple[bytes, bytes, int]]:
    link = AnalogLink.from_seed("svideo", 1)
    out = []
    for i in range(start, start + n):
        noisy, rec = link.apply(road_pattern(96, 72, i * 0.1))
        jpeg, header = encode_frame(noisy, seq=i, sim_time_s=i * 0.04, noise=rec)
        out.append((jpeg, header, 1_000_000_000 + i * 40_000_000))
    return out


def _write(path: Path, frames: list[tuple[bytes, bytes, int]]) -> None:
    with Recorder(path) as rec:
        for jpeg, header, t in frames:
            rec.write_video(jpeg, header, t)


def test_round_trip(tmp_path: Path) -> None:
    path = tmp_path / "run.rlsrec"
    frames = _wire_frames(5)
    with Recorder(path) as rec:
        for i, (jpeg, header, t) in enumerate(frames):
            rec.write_video(jpeg, header, t)
            rec.write_telemetry({"seq": i, "lateral_offset_m": 0.1 * i}, t + 1)
        assert rec.records == 10
    assert is_recording(path)
    with Player(path) as player:
        records = list(player)
        assert not player.truncated and player.damaged == 0
    assert [r.kind for r in records] == [KIND_VIDEO, KIND_TELEMETRY] * 5
    video = [r for r in records if r.kind == KIND_VIDEO]
    assert [(r.payload, r.header, r.recv_time_ns) for r in video] == frames
    assert [r.telemetry()["seq"] for r in records if r.kind == KIND_TELEMETRY] == list(range(5))
    offsets = [r.offset for r in records]
    assert offsets[0] == FILE_HEADER_SIZE and offsets == sorted(offsets)
    assert path.stat().st_size == offsets[-1] + RECORD_FIXED_SIZE + len(records[-1].payload)
    with pytest.raises(RecordingError):
        video[0].telemetry()


def test_file_layout_is_the_documented_one(tmp_path: Path) -> None:
    path = tmp_path / "one.rlsrec"
    jpeg, header, t = _wire_frames(1)[0]
    _write(path, [(jpeg, header, t)])
    raw = path.read_bytes()
    assert raw[:12] == MAGIC == b"\x89RLSTEER-REC"
    assert struct.unpack_from("<HH", raw, 12) == (1, 0)
    sync, kind, recv, hlen, plen = struct.unpack_from("<4sB3xqII", raw, 16)
    assert (sync, kind, recv, hlen, plen) == (b"RREC", 1, t, len(header), len(jpeg))
    assert raw[16 + 28 : 16 + 28 + hlen] == header
    assert raw[16 + 28 + hlen :] == jpeg


@pytest.mark.parametrize("cut", [1, RECORD_FIXED_SIZE - 1, RECORD_FIXED_SIZE + 3, -1])
def test_truncated_tail_is_reported_and_earlier_records_survive(tmp_path: Path, cut: int) -> None:
    path = tmp_path / "cut.rlsrec"
    frames = _wire_frames(5)
    _write(path, frames)
    with Player(path) as p:
        last_offset = [r.offset for r in p][-1]
    size = path.stat().st_size
    keep = last_offset + cut if cut > 0 else size + cut
    os.truncate(path, keep)
    with Player(path) as player:
        got = [r.payload for r in player]
        assert got == [f[0] for f in frames[:4]]
        assert player.truncated and player.truncated_at == last_offset
        assert player.damaged == 0


def test_cut_on_a_record_boundary_is_not_truncation(tmp_path: Path) -> None:
    path = tmp_path / "b.rlsrec"
    _write(path, _wire_frames(3))
    with Player(path) as p:
        last_offset = [r.offset for r in p][-1]
    os.truncate(path, last_offset)
    with Player(path) as player:
        assert len(list(player)) == 2 and not player.truncated


def test_damage_in_the_middle_is_skipped_and_counted(tmp_path: Path) -> None:
    path = tmp_path / "d.rlsrec"
    frames = _wire_frames(5)
    _write(path, frames)
    with Player(path) as p:
        offsets = [r.offset for r in p]
    raw = bytearray(path.read_bytes())
    raw[offsets[2] + RECORD_FIXED_SIZE + 100] ^= 0xFF  # inside record 3
    raw[offsets[3] + 2] ^= 0xFF  # record 4's sync marker
    path.write_bytes(bytes(raw))
    with Player(path) as player:
        got = [r.payload for r in player]
        assert got == [frames[0][0], frames[1][0], frames[4][0]]
        assert player.damaged == 1 and not player.truncated


def test_append_continues_and_survives_an_earlier_crash(tmp_path: Path) -> None:
    path = tmp_path / "a.rlsrec"
    first, second = _wire_frames(3), _wire_frames(2, start=3)
    _write(path, first)
    os.truncate(path, path.stat().st_size - 10)  # the writer died mid-record
    with pytest.raises(RecordingError, match="exists"):
        Recorder(path)
    with Recorder(path, append=True) as rec:
        for jpeg, header, t in second:
            rec.write_video(jpeg, header, t)
    with Player(path) as player:
        got = [r.payload for r in player]
        assert got == [f[0] for f in first[:2] + second]
        assert player.damaged == 1


@pytest.mark.parametrize(
    "content",
    [
        b"",
        b"\x89RLS",
        b"GIF89a" + bytes(100),
        b"\x89PNG\r\n\x1a\n" + bytes(64),
        MAGIC + b"\x02\x00\x00\x00",
    ],
)
def test_foreign_or_damaged_files_are_refused(tmp_path: Path, content: bytes) -> None:
    path = tmp_path / "foreign.bin"
    path.write_bytes(content)
    with pytest.raises(RecordingError):
        Player(path)
    if content:
        with pytest.raises(RecordingError):
            Recorder(path, append=True)
    with pytest.raises(FrameSourceError):
        RecordingFrameSource(path)


def test_missing_recording(tmp_path: Path) -> None:
    with pytest.raises(RecordingError, match="no such recording"):
        Player(tmp_path / "nope.rlsrec")
    with pytest.raises(RecordingError, match="is a folder, not a recording file"):
        Player(tmp_path)
    with pytest.raises(FrameSourceError):
        open_frame_source(f"replay://{tmp_path / 'nope.rlsrec'}")


def test_replay_source(tmp_path: Path) -> None:
    path = tmp_path / "r.rlsrec"
    frames = _wire_frames(6)
    with Recorder(path) as rec:
        for jpeg, header, t in frames:
            rec.write_video(jpeg, header, t)
            rec.write_telemetry({"x": 1}, t)
        rec.write_video(b"garbage", frames[0][1], 5)  # recorded as it arrived: corrupt
    for url in (f"replay://{path}", f"file://{path}"):
        with open_frame_source(url) as src:
            assert isinstance(src, RecordingFrameSource)
            got = list(src.frames(timeout_s=0.1))
            assert src.at_end and src.read(0.1) is None
            assert [f.header.seq for f in got] == list(range(6))
            assert [f.recv_time_ns for f in got] == [f[2] for f in frames]
            for f, (jpeg, header, t) in zip(got, frames, strict=True):
                ref = decode_frame(jpeg, header, recv_time_ns=t)
                assert np.array_equal(f.image, ref.image) and f.header == ref.header
            st_ = src.stats
            assert (st_.received, st_.decoded, st_.corrupt, st_.gaps) == (7, 6, 1, 0)


def test_replay_is_deterministic(tmp_path: Path) -> None:
    path = tmp_path / "det.rlsrec"
    _write(path, _wire_frames(4))
    runs = []
    for _ in range(2):
        with RecordingFrameSource(path) as src:
            runs.append([(f.header, f.image.tobytes(), f.recv_time_ns) for f in src.frames(0.1)])
    assert runs[0] == runs[1] and len(runs[0]) == 4


def test_write_frame_of_an_analog_frame(tmp_path: Path) -> None:
    """A frame without JPEG (v4l2/file) is encoded on the way into the recording."""
    from bridge.frame import Frame, FrameFlags, FrameHeader
    from bridge.noise.record import NoiseRecord

    img = road_pattern(96, 72, 0.0)
    hdr = FrameHeader(3, 0.12, 7, 96, 72, 3, NoiseRecord.analog(), FrameFlags.SYNTHETIC)
    path = tmp_path / "w.rlsrec"
    with Recorder(path) as rec:
        rec.write_frame(Frame(hdr, img, None, 9))
    with RecordingFrameSource(path) as src:
        f = src.read(0.1)
        assert f is not None and f.header == hdr and f.recv_time_ns == 9


_BASE: bytes | None = None


def _base_recording(tmp_dir: Path) -> bytes:
    global _BASE
    if _BASE is None:
        path = tmp_dir / "base.rlsrec"
        _write(path, _wire_frames(4))
        _BASE = path.read_bytes()
    return _BASE


@settings(
    max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(data=st.data())
def test_fuzz_damaged_recordings_yield_only_original_records(
    tmp_path: Path, data: st.DataObject
) -> None:
    base = _base_recording(tmp_path)
    with Player(_path_with(tmp_path, base)) as p:
        originals = {(r.kind, r.header, r.payload, r.recv_time_ns) for r in p}
    raw = bytearray(base)
    for _ in range(data.draw(st.integers(1, 6))):
        i = data.draw(st.integers(FILE_HEADER_SIZE, len(raw) - 1))
        action = data.draw(st.sampled_from(["flip", "cut", "insert", "delete"]))
        if action == "flip":
            raw[i] ^= 1 << data.draw(st.integers(0, 7))
        elif action == "cut":
            del raw[i:]
        elif action == "insert":
            raw[i:i] = data.draw(st.binary(min_size=1, max_size=40))
        else:
            del raw[i : i + data.draw(st.integers(1, 64))]
        if len(raw) <= FILE_HEADER_SIZE + 1:
            break
    with Player(_path_with(tmp_path, bytes(raw), "mut.rlsrec")) as player:
        for r in player:
            assert (r.kind, r.header, r.payload, r.recv_time_ns) in originals


def _path_with(tmp_dir: Path, content: bytes, name: str = "copy.rlsrec") -> Path:
    path = tmp_dir / name
    path.write_bytes(content)
    return path
