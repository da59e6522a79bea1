"""``simulator-pc render`` writes a real video that OpenCV reads back; malformed configuration and
track files are one clear line (file, field, problem) with exit code 2, never a traceback."""

from __future__ import annotations

import json
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path

import cv2
import pytest

from simulator_pc.cli import main
from simulator_pc.process import SimulatorPcConfig


def test_render_writes_a_readable_video(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "lap.avi"
    assert (
        main(
            [
                "render",
                "--track",
                "twisty",
                "--vehicle",
                "truck",
                "--out",
                str(out),
                "--steps",
                "40",
                "--json",
            ]
        )
        == 0
    )
    summary = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert summary["frames"] == 40 and not summary["left_road"]
    cap = cv2.VideoCapture(str(out))
    n = 0
    while True:
        ok, frame = cap.read()
        if not ok:
            break
        assert frame.shape == (240, 320, 3)
        n += 1
    cap.release()
    assert n == 40


def test_bad_track_is_a_one_line_error(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], one_line_error: Callable[..., None]
) -> None:
    assert (
        main(
            ["render", "--track", str(tmp_path / "missing.toml"), "--out", str(tmp_path / "x.avi")]
        )
        == 2
    )
    err = capsys.readouterr().err
    assert "missing.toml" in err and "Traceback" not in err


# -------------------------------------------------------------------------- malformed configuration


@pytest.mark.parametrize(
    ("table", "field", "problem"),
    [
        ('width_px = "x"', "simulator.width_px", "expected an integer, got 'x'"),
        ("width_px = 5", "simulator.width_px", "must be in [32, 768], got 5"),
        ("width_px = 320.0", "simulator.width_px", "expected an integer, got 320.0"),
        ('watchdog_s = "x"', "simulator.watchdog_s", "expected a number, got 'x'"),
        ("watchdog_s = 0", "simulator.watchdog_s", "must be > 0"),
        ("watchdog_s = inf", "simulator.watchdog_s", "expected a finite number, got inf"),
        ('seed = "a"', "simulator.seed", "expected an integer, got 'a'"),
        ("seed = -1", "simulator.seed", "must be >= 0"),
        ("track = 5", "simulator.track", "expected a string, got 5"),
        ('fps = "fast"', "simulator.fps", "expected a number, got 'fast'"),
        ("fps = nan", "simulator.fps", "expected a finite number, got nan"),
        ('jpeg_quality = "x"', "simulator.jpeg_quality", "expected an integer, got 'x'"),
        ('corrupt_fraction = "a"', "simulator.corrupt_fraction", "expected a number, got 'a'"),
        ('random_start = "no"', "simulator.random_start", "expected true or false, got 'no'"),
        ("random_start = 0", "simulator.random_start", "expected true or false, got 0"),
        ("zenoh_allow_remote = 1", "simulator.zenoh_allow_remote", "expected true or false, got 1"),
        ('noise = "fog"', "simulator.noise", "must name a noise preset, got 'fog'"),
        ('color = "cmyk"', "simulator.color", "must be one of bgr, gray, got 'cmyk'"),
        (
            'vehicle_id = "a/b"',
            "simulator.vehicle_id",
            "must be 1-64 letters, digits, '_', '-' or '.', got 'a/b'",
        ),
        ("max_frames = -1", "simulator.max_frames", "must be >= 0"),
        ("lockstep_timeout_s = -0.5", "simulator.lockstep_timeout_s", "must be > 0"),
        ("status_period_s = [1]", "simulator.status_period_s", "expected a number, got [1]"),
        (
            "mode = 'sometimes'",
            "simulator.mode",
            "must be one of lockstep, realtime, got 'sometimes'",
        ),
    ],
)
def test_run_names_file_field_and_problem_of_a_malformed_config(
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
    table: str,
    field: str,
    problem: str,
    one_line_error: Callable[..., None],
) -> None:
    cfg = tmp_path / "sim.toml"
    cfg.write_text(f"[simulator]\n{table}\n", encoding="utf-8")
    assert (
        main(
            ["run", "--config", str(cfg), "--can-interface", "virtual", "--can-channel", "cfg-test"]
        )
        == 2
    )
    one_line_error(capsys.readouterr().err, f"{cfg}: {field}: {problem}")


@pytest.mark.parametrize("text", ["simulator = 3\n", "[simulator\n", "[simulator]\nwarp = 9\n"])
def test_run_rejects_a_malformed_simulator_table(
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
    text: str,
    one_line_error: Callable[..., None],
) -> None:
    cfg = tmp_path / "sim.toml"
    cfg.write_text(text, encoding="utf-8")
    assert main(["run", "--config", str(cfg)]) == 2
    one_line_error(capsys.readouterr().err, str(cfg))


def test_run_rejects_a_binary_config_file(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], one_line_error: Callable[..., None]
) -> None:
    cfg = tmp_path / "sim.toml"
    cfg.write_bytes(b"\xbd\xff\x00\x01" * 8)
    assert main(["run", "--config", str(cfg)]) == 2
    one_line_error(capsys.readouterr().err, str(cfg), "cannot read config")


def test_bad_command_line_value_is_named_as_such(
    capsys: pytest.CaptureFixture[str], one_line_error: Callable[..., None]
) -> None:
    assert (
        main(["run", "--fps", "0", "--can-interface", "virtual", "--can-channel", "cfg-test"]) == 2
    )
    one_line_error(
        capsys.readouterr().err, "command line: simulator.fps: must be in [1, 1000], got 0.0"
    )


def test_a_frame_longer_than_the_eps_watchdog_is_refused(
    capsys: pytest.CaptureFixture[str], one_line_error: Callable[..., None]
) -> None:
    # at 8 frames/s a command comes every 125 ms: a 100 ms watchdog would trip on every frame
    assert (
        main(["run", "--fps", "8", "--can-interface", "virtual", "--can-channel", "cfg-test"]) == 2
    )
    one_line_error(
        capsys.readouterr().err,
        "simulator.fps: at 8 frames/s a frame lasts 125 ms, "
        "not less than the EPS watchdog's 100 ms",
    )
    assert SimulatorPcConfig(fps=8.0, watchdog_s=0.2).fps == 8.0  # with a longer watchdog it runs


def test_well_formed_config_is_read_with_cli_precedence(tmp_path: Path) -> None:
    cfg = tmp_path / "sim.toml"
    cfg.write_text(
        "[simulator]\nfps = 50\nrandom_start = false\nwidth_px = 640\nnoise = 'clean'\n",
        encoding="utf-8",
    )
    config = SimulatorPcConfig.load(str(cfg), {"width_px": 400, "seed": None})
    assert (config.fps, config.random_start, config.width_px, config.noise, config.seed) == (
        50,
        False,
        400,
        "clean",
        0,
    )


@pytest.mark.parametrize(
    ("body", "field"),
    [
        (
            "[[segment]]\nkind = 'straight'\nlength_m = inf\n",
            "'segment[0].length_m': expected a finite number, got inf",
        ),
        (
            "[[segment]]\nkind = 'straight'\nlength_m = nan\n",
            "'segment[0].length_m': expected a finite number, got nan",
        ),
        (
            "[[segment]]\nkind = 'straight'\nlength_m = 1e12\n",
            "'segment[0].length_m' must be > 0 and <= 100000 m",
        ),
        (
            "[[segment]]\nkind = 'straight'\nlength_m = 'far'\n",
            "'segment[0].length_m': expected a number, got 'far'",
        ),
    ],
)
@pytest.mark.parametrize("command", ["render", "run"])
def test_malformed_track_file_is_one_line_naming_file_and_field(
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
    body: str,
    field: str,
    command: str,
    one_line_error: Callable[..., None],
) -> None:
    track = tmp_path / "track.toml"
    track.write_text("[track]\nclosed = false\n" + body, encoding="utf-8")
    extra = (
        ["--out", str(tmp_path / "x.avi")]
        if command == "render"
        else ["--can-interface", "virtual", "--can-channel", "cfg-test"]
    )
    assert main([command, "--track", str(track), *extra]) == 2
    one_line_error(capsys.readouterr().err, f"{track}: field {field}")


@pytest.mark.parametrize(
    ("module", "text", "needle"),
    [
        (
            "simulator_pc.cli",
            '[simulator]\nwidth_px = "x"\n',
            "simulator.width_px: expected an integer, got 'x'",
        ),
        ("system_pc.cli", "learner = 3\n", "learner: expected a table, got 3"),
    ],
)
def test_the_real_processes_exit_2_with_one_line(
    tmp_path: Path, module: str, text: str, needle: str, one_line_error: Callable[..., None]
) -> None:
    cfg = tmp_path / "bad.toml"
    cfg.write_text(text, encoding="utf-8")
    extra = ["--video", "file:///nonexistent"] if module == "system_pc.cli" else []
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            module,
            "run",
            "--config",
            str(cfg),
            *extra,
            "--can-interface",
            "virtual",
            "--can-channel",
            "cfg-test",
        ],
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )
    assert proc.returncode == 2, proc.stderr
    one_line_error(proc.stderr, f"{cfg}: {needle}")
