"""The CLIs' bad-input paths: one clear line, exit code 2, nothing overwritten."""

from __future__ import annotations

from pathlib import Path

import pytest

from simulator_pc.cli import main as simulator_main
from system_pc.cli import main as system_main
from system_pc.rlsteer import main as rlsteer_main


def test_system_pc_refuses_a_damaged_knowledge_base_and_keeps_it(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    kb = tmp_path / "kb.db"
    kb.write_bytes(b"this is not a knowledge base" * 10)
    before = kb.read_bytes()
    code = system_main(["run", "--video", "file:///nonexistent", "--knowledge", str(kb), "--can-interface", "virtual", "--can-channel", "t"])
    err = capsys.readouterr().err
    assert code == 2 and "Traceback" not in err and str(kb) in err
    assert kb.read_bytes() == before


def test_system_pc_names_a_missing_capture_device(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    code = system_main(["run", "--video", "v4l2:///dev/video99", "--can-interface", "virtual", "--can-channel", "t"])
    err = capsys.readouterr().err
    assert code == 2 and "/dev/video99" in err and "Traceback" not in err


def test_system_pc_reports_a_malformed_config(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    cfg = tmp_path / "system.toml"
    cfg.write_text("[learner]\nagent = { alpha = 7.0 }\n", encoding="utf-8")
    code = system_main(["run", "--config", str(cfg), "--video", "file:///x", "--can-interface", "virtual", "--can-channel", "t"])
    err = capsys.readouterr().err
    assert code == 2 and "alpha" in err and "Traceback" not in err


def test_simulator_pc_reports_a_malformed_config(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    cfg = tmp_path / "sim.toml"
    cfg.write_text("[simulator]\nmode = 'sometimes'\n", encoding="utf-8")
    assert simulator_main(["run", "--config", str(cfg)]) == 2
    err = capsys.readouterr().err
    assert "mode" in err and "Traceback" not in err
    cfg.write_text("[simulator]\nwarp = 9\n", encoding="utf-8")
    assert simulator_main(["run", "--config", str(cfg)]) == 2
    assert "simulator.warp" in capsys.readouterr().err


def test_rlsteer_replay_of_a_foreign_file(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    bogus = tmp_path / "x.rec"
    bogus.write_bytes(b"\x00" * 100)
    assert rlsteer_main(["replay", str(bogus)]) == 2
    assert "Traceback" not in capsys.readouterr().err
