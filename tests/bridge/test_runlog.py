"""The rerun run log: two real processes into one recording, merge, verify, read back; limits."""

from __future__ import annotations

import argparse
import json
import os
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest
from rerun.chunk import RrdReader

from bridge.errors import LinkConfigError, RunLogError
from bridge.runlog.analytics import rerun_analytics_config_path
from bridge.runlog.blueprint import blueprint
from bridge.runlog.cli import main
from bridge.runlog.config import RunLogConfig, new_recording_id
from bridge.runlog.entities import Entities
from bridge.runlog.log import RunLog, road_edges
from bridge.runlog.merge import merge_parts, part_path, rerun_cli, rerun_cli_env, verify
from bridge.runlog.readback import read_back

WORKER = Path(__file__).with_name("runlog_worker.py")
sys.path.insert(0, str(WORKER.parent))
import runlog_worker as W  # noqa: E402

FRAMES = 200
E = Entities


def jpeg_bytes() -> bytes:
    ok, enc = cv2.imencode(".jpg", np.full((24, 32), 128, np.uint8))
    assert ok
    return enc.tobytes()


def column(path: Path, entity: str, name: str) -> list[Any]:
    """All values of one column (a timeline or a component) of ``entity``, in frame order."""
    reader = RrdReader(path)
    rows: list[tuple[Any, Any]] = []
    for store in reader.recordings():
        for chunk in reader.stream(store=store):
            if chunk.entity_path == "/" + entity:
                batch = chunk.to_record_batch()
                frames = (
                    batch.column("frame").to_pylist()
                    if "frame" in batch.schema.names
                    else [0] * batch.num_rows
                )
                rows += zip(frames, batch.column(name).to_pylist(), strict=True)
    return [v for _, v in sorted(rows, key=lambda r: r[0])]


def spawn(*args: str) -> subprocess.Popen[str]:
    return subprocess.Popen(
        [sys.executable, str(WORKER), *args],
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )


def stop(proc: subprocess.Popen[str]) -> None:
    if proc.poll() is None:
        proc.kill()
    proc.wait(timeout=10)
    for stream in (proc.stdin, proc.stdout, proc.stderr):
        if stream is not None:
            stream.close()


@pytest.fixture(scope="module")
def run(tmp_path_factory: pytest.TempPathFactory) -> Iterator[dict[str, Any]]:
    """Both sides as two concurrent processes with one recording id, merged into one .rrd."""
    tmp = tmp_path_factory.mktemp("run")
    run_path = tmp / "run.rrd"
    rid = new_recording_id()
    parts = [part_path(run_path, "system"), part_path(run_path, "simulator")]
    procs = [
        spawn("system", str(parts[0]), rid, str(FRAMES)),
        spawn("simulator", str(parts[1]), rid, str(FRAMES)),
    ]
    try:
        outputs = [p.communicate(timeout=90) for p in procs]
    finally:
        for p in procs:
            stop(p)
    for p, (_, err) in zip(procs, outputs, strict=True):
        assert p.returncode == 0, err[-2000:]
    stats = [json.loads(out.strip().splitlines()[-1]) for out, _ in outputs]
    merged = merge_parts(parts, run_path)
    yield {
        "rid": rid,
        "parts": parts,
        "merged": merged,
        "stats": stats,
        "summary": read_back(merged),
    }


def test_two_processes_form_one_recording_in_one_verified_rrd(run: dict[str, Any]) -> None:
    s = run["summary"]
    assert run["merged"].is_file() and s.has_footer
    assert s.recording_ids == (run["rid"],)
    assert s.application_ids == ("rlsteer",)
    assert s.blueprints == 1  # sent by the system side
    views = {(kind, origin) for kind, _, origin in s.views}
    assert {
        ("2D", E.CAMERA_NOISY),
        ("2D", "map"),
        ("TimeSeries", "learning"),
        ("TimeSeries", "driving"),
        ("TimeSeries", E.LATENCY),
        ("Tensor", E.Q_TABLE),
        ("TextLog", "log"),
        ("BarChart", E.ACSD),
    } <= views
    assert "verified without error" in verify(run["merged"])
    for part in run["parts"]:  # each part is a complete rrd on its own
        verify(part)
        assert read_back(part).recording_ids == (run["rid"],)


def test_read_back_shows_both_processes_entities(run: dict[str, Any]) -> None:
    s = run["summary"]
    system = [
        E.CAMERA_NOISY,
        E.MARKS,
        E.ACSD,
        E.NEIGHBOURS,
        E.REWARD,
        E.TD_ERROR,
        E.ACTION,
        E.Q_TABLE,
        f"{E.Q_TABLE}/counts",
        f"{E.LATENCY}/frame_to_command_ms",
    ]
    simulator = [E.CAMERA_RAW, E.ROAD, E.VEHICLE, E.LATERAL_ERROR, E.STEER]
    for entity in system + simulator + [E.CAN_LOG]:
        assert s.rows_of(entity) > 0, entity
    assert "EncodedImage:blob" in s.components["/" + E.CAMERA_NOISY]
    assert "Points2D:positions" in s.components["/" + E.MARKS]
    assert "Tensor:data" in s.components["/" + E.Q_TABLE]
    assert "TextLog:text" in s.components["/" + E.CAN_LOG]
    assert {"Points2D:positions", "Arrows2D:vectors"} <= set(s.components["/" + E.VEHICLE])
    assert s.static_entities == ("/" + E.ROAD,)
    # every frame's scalar of both processes is there, with its value and both timelines
    assert s.rows_of(E.REWARD) == FRAMES and s.rows_of(E.LATERAL_ERROR) == FRAMES
    assert s.rows_of(E.VEHICLE) == FRAMES
    assert column(run["merged"], E.REWARD, "Scalars:scalars") == [[float(i)] for i in range(FRAMES)]
    assert column(run["merged"], E.REWARD, "frame") == list(range(FRAMES))
    sim_ns = [
        int(v.value) if hasattr(v, "value") else int(v.total_seconds() * 1e9)
        for v in column(run["merged"], E.LATERAL_ERROR, "sim_time")
    ]
    assert sim_ns == [round(i * 0.04 * 1e9) for i in range(FRAMES)]
    # text lines of both processes in one CAN log
    texts = column(run["merged"], E.CAN_LOG, "TextLog:text")
    assert len(texts) == FRAMES // W.SYSTEM_TEXT_EVERY + FRAMES // W.SIMULATOR_TEXT_EVERY
    assert any("rejected" in t[0] for t in texts) and any("sent" in t[0] for t in texts)


def test_rate_limits_bound_what_is_logged(run: dict[str, Any]) -> None:
    s = run["summary"]
    assert s.rows_of(E.CAMERA_NOISY) == FRAMES // W.IMAGE_EVERY
    assert s.rows_of(E.CAMERA_RAW) == FRAMES // W.IMAGE_EVERY
    assert s.rows_of(E.ACSD) == FRAMES // W.CHART_EVERY
    assert s.rows_of(E.Q_TABLE) == FRAMES // W.Q_EVERY
    # marks are logged exactly with the images they are drawn over
    assert column(run["merged"], E.MARKS, "frame") == column(run["merged"], E.CAMERA_NOISY, "frame")
    system_stats = run["stats"][0]
    assert system_stats["images"] == FRAMES // W.IMAGE_EVERY
    assert system_stats["images_skipped"] == FRAMES - FRAMES // W.IMAGE_EVERY
    assert system_stats["rejected"] == 0


def test_image_rate_limit_survives_dropped_frames(tmp_path: Path) -> None:
    """Only odd frame numbers arrive: still one image per block of image_every_n frames."""
    path = tmp_path / "odd.rrd"
    jpeg = jpeg_bytes()
    with RunLog(RunLogConfig(save_path=path, image_every_n=10)) as log:
        for seq in range(1, 200, 2):
            log.set_frame(seq)
            log.jpeg(E.CAMERA_NOISY, jpeg)
            if seq % 3:  # marks only on some frames: never drawn over a stale image
                log.marks(E.MARKS, [[1.0, 2.0]])
    images = column(path, E.CAMERA_NOISY, "frame")
    assert images == [10 * k + 1 for k in range(20)]
    marks = column(path, E.MARKS, "frame")
    assert marks and set(marks) <= set(images)
    assert marks == [f for f in images if f % 3]


def test_values_logged_before_the_first_frame_and_from_other_threads(tmp_path: Path) -> None:
    import threading

    path = tmp_path / "threads.rrd"
    with RunLog(RunLogConfig(save_path=path)) as log:
        log.scalar("early", 7.0)  # no frame yet: logged directly, no frame timeline
        log.set_frame(5, 0.2)
        worker = threading.Thread(target=lambda: log.text(E.FAULTS, "from a thread", "warning"))
        worker.start()
        worker.join()
    s = read_back(path)
    assert s.rows_of("early") == 1
    assert column(path, E.FAULTS, "frame") == [5]  # the frame time reached the other thread
    assert column(path, E.FAULTS, "TextLog:level") == [["WARN"]]


def test_disabled_run_log_logs_nothing_and_writes_no_file(tmp_path: Path) -> None:
    path = tmp_path / "off.rrd"
    for config in (RunLogConfig(save_path=path, enabled=False), RunLogConfig()):
        assert not config.active
        with RunLog(config) as log:
            assert not log.active
            log.send_blueprint()
            log.set_frame(1, 0.04)
            assert log.jpeg(E.CAMERA_NOISY, jpeg_bytes()) is False
            assert log.marks(E.MARKS, np.zeros((3, 2))) is False
            log.scalar(E.REWARD, 1.0)
            log.scalars({"a": 1.0}, E.LATENCY)
            assert log.q_table(E.Q_TABLE, np.zeros((2, 11))) is False
            assert log.road_map(E.ROAD, np.zeros((5, 2))) is False
            log.vehicle_pose(E.VEHICLE, 0.0, 0.0, 0.0)
            log.text(E.CAN_LOG, "x")
            assert log.vector(E.ACSD, [1.0]) is False
            assert log.neighbours(E.NEIGHBOURS, [1], [0.5]) is False
            log.flush()
        assert all(v == 0 for v in log.stats.values())
    assert not path.exists()


def test_close_twice_is_safe_and_logging_after_close_is_ignored(tmp_path: Path) -> None:
    path = tmp_path / "twice.rrd"
    log = RunLog(RunLogConfig(save_path=path))
    log.set_frame(0)
    log.scalar(E.REWARD, 1.0)
    log.close()
    log.close()
    log.scalar(E.REWARD, 2.0)
    log.text(E.CAN_LOG, "late")
    with log:
        pass
    assert not log.active and log.close_error is None
    verify(path)
    assert read_back(path).rows == {"/" + E.REWARD: 1}


def test_missing_or_unwritable_save_path_is_a_clear_error(tmp_path: Path) -> None:
    with pytest.raises(RunLogError, match="system run log .* does not exist"):
        RunLog(RunLogConfig(save_path=tmp_path / "no" / "such" / "run.rrd", role="system"))
    blocker = tmp_path / "a-file"
    blocker.write_text("x")
    with pytest.raises(RunLogError, match="does not exist|cannot be written"):
        RunLog(RunLogConfig(save_path=blocker / "run.rrd"))
    (tmp_path / "dir.rrd").mkdir()
    with pytest.raises(RunLogError, match="is a folder"):
        RunLog(RunLogConfig(save_path=tmp_path / "dir.rrd"))
    with pytest.raises(LinkConfigError, match="save_path"):
        RunLogConfig(save_path=tmp_path / "run.txt")


def test_bad_values_are_counted_not_raised(tmp_path: Path) -> None:
    path = tmp_path / "bad.rrd"
    with RunLog(
        RunLogConfig(save_path=path, image_every_n=1, chart_every_n=1, q_table_every_n=1)
    ) as log:
        log.set_frame(0)
        assert log.jpeg(E.CAMERA_NOISY, b"not a jpeg") is False
        assert log.marks(E.MARKS, [[1.0, 2.0]]) is False  # its image was not logged
        log.set_frame(1)
        assert log.jpeg(E.CAMERA_NOISY, jpeg_bytes())
        assert log.marks(E.MARKS, np.zeros((4, 3))) is False  # wrong shape
        assert log.q_table(E.Q_TABLE, np.zeros(11)) is False
        assert log.neighbours(E.NEIGHBOURS, [1, 2], [0.5]) is False
        assert log.road_map(E.ROAD, np.zeros((1, 2))) is False
        log.scalar(E.REWARD, "nan-ish")  # type: ignore[arg-type]
        log.text(E.CAN_LOG, "odd level", level="LOUD")  # logged as INFO, counted
        assert log.road_map(E.ROAD, np.zeros((4, 2)))
        assert not log.road_map(E.ROAD, np.ones((4, 2)))  # static road: logged once
    assert log.stats["rejected"] == 7 and log.stats["marks_skipped"] == 1
    s = read_back(path)
    assert s.rows_of(E.CAMERA_NOISY) == 1 and s.rows_of(E.MARKS) == 0 and s.rows_of(E.ROAD) == 1
    assert column(path, E.CAN_LOG, "TextLog:level") == [["INFO"]]


def test_config_validation_and_cli_options(tmp_path: Path) -> None:
    with pytest.raises(LinkConfigError, match="image_every_n"):
        RunLogConfig(image_every_n=0)
    with pytest.raises(LinkConfigError, match="connect_url"):
        RunLogConfig(connect_url="http://127.0.0.1:9876/proxy")
    with pytest.raises(LinkConfigError, match="path must be /proxy"):
        RunLogConfig(connect_url="rerun+http://127.0.0.1:9876/")
    with pytest.raises(LinkConfigError, match="recording_id"):
        RunLogConfig(recording_id="has space")
    with pytest.raises(LinkConfigError, match="role"):
        RunLogConfig(role="converter")  # type: ignore[arg-type]
    assert RunLogConfig(connect_url="9877").connect_url == "rerun+http://127.0.0.1:9877/proxy"
    with pytest.raises(LinkConfigError, match="unknown field"):
        RunLogConfig.from_mapping({"image_every": 3})
    cfg = RunLogConfig.from_mapping({"save_path": str(tmp_path / "x.rrd"), "image_every_n": 5})
    assert cfg.save_path == tmp_path / "x.rrd" and cfg.image_every_n == 5 and cfg.active
    ap = argparse.ArgumentParser()
    RunLogConfig.add_arguments(ap)
    ns = ap.parse_args(
        [
            "--rerun-save",
            str(tmp_path / "p.system.rrd"),
            "--rerun-recording-id",
            "abc",
            "--rerun-image-every",
            "4",
        ]
    )
    cfg = RunLogConfig.from_args(ns, role="system")
    assert (cfg.recording_id, cfg.image_every_n, cfg.active, cfg.role) == ("abc", 4, True, "system")
    assert not RunLogConfig.from_args(ap.parse_args(["--no-rerun", "--rerun-save", "x.rrd"])).active
    assert part_path(tmp_path / "run.rrd", "simulator") == tmp_path / "run.simulator.rrd"
    with pytest.raises(LinkConfigError):
        part_path(tmp_path / "run.rrd", "converter")  # type: ignore[arg-type]


def test_merge_and_verify_errors(tmp_path: Path, run: dict[str, Any]) -> None:
    good = run["parts"][0]
    with pytest.raises(RunLogError, match="missing"):
        merge_parts([good, tmp_path / "gone.simulator.rrd"], tmp_path / "m.rrd")
    out = merge_parts([good, tmp_path / "gone.simulator.rrd"], tmp_path / "m.rrd", missing_ok=True)
    assert read_back(out).rows_of(E.CAMERA_RAW) == 0 and read_back(out).rows_of(E.CAMERA_NOISY) > 0
    junk = tmp_path / "junk.rrd"
    junk.write_bytes(os.urandom(300))
    with pytest.raises(RunLogError, match="merge"):
        merge_parts([good, junk], tmp_path / "m2.rrd")
    assert not (tmp_path / "m2.rrd").exists()
    with pytest.raises(RunLogError, match="verify"):
        verify(junk)
    with pytest.raises(RunLogError, match="not a readable rrd"):
        read_back(junk)
    truncated = tmp_path / "truncated.rrd"
    truncated.write_bytes(good.read_bytes()[: good.stat().st_size // 2])
    with pytest.raises(RunLogError):
        verify(truncated)
    with pytest.raises(RunLogError, match="does not exist"):
        merge_parts([good], tmp_path / "nope" / "m.rrd")


def test_part_of_a_killed_process_still_merges(tmp_path: Path, run: dict[str, Any]) -> None:
    part = tmp_path / "k.system.rrd"
    proc = spawn("system", str(part), run["rid"], "120", "kill")
    try:
        assert proc.stdout is not None
        line = proc.stdout.readline()  # readiness: data flushed to the part file
        assert line.strip() == "FLUSHED", proc.stderr.read() if proc.stderr else ""
        proc.send_signal(signal.SIGKILL)
    finally:
        stop(proc)
    assert not read_back(part).has_footer
    out = merge_parts([part, run["parts"][1]], tmp_path / "k.rrd")
    s = read_back(out)
    assert s.has_footer and s.recording_ids == (run["rid"],)
    assert s.rows_of(E.REWARD) == 120 and s.rows_of(E.CAMERA_RAW) == FRAMES // W.IMAGE_EVERY


def test_summary_cli_prints_json_last(
    run: dict[str, Any], capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["--json", "summary", str(run["merged"])]) == 0
    last = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert last["recording_ids"] == [run["rid"]] and last["rows"]["/" + E.REWARD] == FRAMES
    assert main(["verify", str(run["merged"].with_name("missing.rrd"))]) == 1
    assert "does not exist" in capsys.readouterr().err


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def test_connect_streams_into_a_live_grpc_proxy(tmp_path: Path) -> None:
    """A headless rerun gRPC proxy on 127.0.0.1 (no viewer): flushing succeeds only if connected."""
    port = _free_port()
    server = subprocess.Popen(
        [*rerun_cli(), "--serve-grpc", "--bind", "127.0.0.1", "--port", str(port)],
        stdin=subprocess.DEVNULL,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
        env={**rerun_cli_env(), "RUST_LOG": "info"},
    )
    try:
        assert server.stderr is not None
        deadline = time.monotonic() + 20
        while time.monotonic() < deadline:
            line = server.stderr.readline()
            if not line or "Listening for gRPC connections" in line:
                break
        assert f"127.0.0.1:{port}" in line, line
        path = tmp_path / "live.rrd"
        with RunLog(RunLogConfig(connect_url=str(port), save_path=path, flush_timeout_s=15)) as log:
            log.set_frame(0)
            log.scalar(E.REWARD, 1.0)
            log.flush()
            assert log.close_error is None
        assert log.close_error is None
        assert read_back(path).rows_of(E.REWARD) == 1
    finally:
        server.terminate()
        server.wait(timeout=10)
        if server.stderr is not None:
            server.stderr.close()


def test_analytics_are_disabled_without_touching_the_users_config(tmp_path: Path) -> None:
    # importing the module that imports rerun switches analytics off first
    code = (
        "import os, bridge.runlog.log, bridge.runlog.analytics as r; "
        "print(os.environ['XDG_CONFIG_HOME']); print(r.rerun_analytics_config_path())"
    )
    home = tmp_path / "home"
    home.mkdir()
    env = {k: v for k, v in os.environ.items() if k not in ("XDG_CONFIG_HOME", "CI")}
    env.update(HOME=str(home), TMPDIR=str(tmp_path), FORCE_RERUN_ANALYTICS="1")
    out = subprocess.run(
        [sys.executable, "-c", code],
        env=env,
        capture_output=True,
        text=True,
        timeout=60,
        check=True,
    ).stdout.split()
    private, config = Path(out[0]), Path(out[1])
    assert private.parent == tmp_path and config == private / "rerun" / "analytics.json"
    assert json.loads(config.read_text())["analytics_enabled"] is False
    assert not (home / ".config").exists()  # the user's config is left alone
    # rerun itself reads that file and reports analytics off (CI unset, FORCE removed)
    plain = {k: v for k, v in env.items() if k != "FORCE_RERUN_ANALYTICS"}
    shown = subprocess.run(
        [*rerun_cli(), "analytics", "config"],
        env={**plain, "XDG_CONFIG_HOME": str(private)},
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert json.loads(shown.stdout)["analytics_enabled"] is False
    # a user config that already disables analytics is used as it is
    env["XDG_CONFIG_HOME"] = str(private)
    out = subprocess.run(
        [sys.executable, "-c", code],
        env=env,
        capture_output=True,
        text=True,
        timeout=60,
        check=True,
    ).stdout.split()
    assert out[0] == str(private)
    assert rerun_analytics_config_path({"XDG_CONFIG_HOME": "/x"}) == Path("/x/rerun/analytics.json")
    assert rerun_cli_env()["CI"] == "1"


def test_blueprint_and_road_edges() -> None:
    assert len(list(blueprint().root_container.contents)) == 3
    centre = np.column_stack([np.linspace(0, 10, 11), np.zeros(11)])
    left, right = road_edges(centre, 2.0)
    np.testing.assert_allclose(left[:, 1], 2.0)  # left of an eastward road is north (+y)
    np.testing.assert_allclose(right[:, 1], -2.0)
