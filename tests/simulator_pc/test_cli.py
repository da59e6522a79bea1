"""``simulator-pc render`` writes a real video that OpenCV reads back."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import pytest

from simulator_pc.cli import main


def test_render_writes_a_readable_video(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "lap.avi"
    assert main(["render", "--track", "twisty", "--vehicle", "truck", "--out", str(out), "--steps", "40", "--json"]) == 0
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


def test_bad_track_is_a_one_line_error(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["render", "--track", str(tmp_path / "missing.toml"), "--out", str(tmp_path / "x.avi")]) == 2
    err = capsys.readouterr().err
    assert "missing.toml" in err and "Traceback" not in err
