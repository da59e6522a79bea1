"""The CLIs' bad-input paths: one clear line, exit code 2, nothing overwritten."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import pytest

from simulator_pc.cli import main as simulator_main
from system_pc.cli import main as system_main
from system_pc.rlsteer import main as rlsteer_main


def test_system_pc_refuses_a_damaged_knowledge_base_and_keeps_it(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    kb = tmp_path / "kb.db"
    kb.write_bytes(b"this is not a knowledge base" * 10)
    before = kb.read_bytes()
    code = system_main(
        [
            "run",
            "--video",
            "file:///nonexistent",
            "--knowledge",
            str(kb),
            "--can-interface",
            "virtual",
            "--can-channel",
            "t",
        ]
    )
    err = capsys.readouterr().err
    assert code == 2 and "Traceback" not in err and str(kb) in err
    assert kb.read_bytes() == before


def test_system_pc_names_a_missing_capture_device(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    code = system_main(
        [
            "run",
            "--video",
            "v4l2:///dev/video99",
            "--can-interface",
            "virtual",
            "--can-channel",
            "t",
        ]
    )
    err = capsys.readouterr().err
    assert code == 2 and "/dev/video99" in err and "Traceback" not in err


def test_system_pc_reports_a_malformed_config(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    cfg = tmp_path / "system.toml"
    cfg.write_text("[learner]\nagent = { alpha = 7.0 }\n", encoding="utf-8")
    code = system_main(
        [
            "run",
            "--config",
            str(cfg),
            "--video",
            "file:///x",
            "--can-interface",
            "virtual",
            "--can-channel",
            "t",
        ]
    )
    err = capsys.readouterr().err
    assert code == 2 and "alpha" in err and "Traceback" not in err


def test_simulator_pc_reports_a_malformed_config(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    cfg = tmp_path / "sim.toml"
    cfg.write_text("[simulator]\nmode = 'sometimes'\n", encoding="utf-8")
    assert simulator_main(["run", "--config", str(cfg)]) == 2
    err = capsys.readouterr().err
    assert "mode" in err and "Traceback" not in err
    cfg.write_text("[simulator]\nwarp = 9\n", encoding="utf-8")
    assert simulator_main(["run", "--config", str(cfg)]) == 2
    assert "simulator: unknown field 'warp'" in capsys.readouterr().err


def test_rlsteer_replay_of_a_foreign_file(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    bogus = tmp_path / "x.rec"
    bogus.write_bytes(b"\x00" * 100)
    assert rlsteer_main(["replay", str(bogus)]) == 2
    assert "Traceback" not in capsys.readouterr().err


_SYSTEM_ARGS = [
    "--video",
    "file:///nonexistent",
    "--can-interface",
    "virtual",
    "--can-channel",
    "cfg-test",
]


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("learner = 3\n", "learner: expected a table, got 3"),
        ("[learner]\nagent = 3\n", "learner.agent: expected a table, got 3"),
        (
            "[learner]\nperception = { acsd = 5 }\n",
            "learner.perception.acsd: expected a table, got 5",
        ),
        ("[learner]\nperception = 5\n", "learner.perception: expected a table, got 5"),
        ("[learner]\nsmoothness = 5\n", "learner.smoothness: expected a table, got 5"),
        ("[learner]\nreward = 'linear'\n", "learner.reward: expected a table, got 'linear'"),
        ('[learner]\nheading_weight = "x"\n', "learner.heading_weight: expected a number, got 'x'"),
        (
            '[learner]\nheading_scale_rad = "x"\n',
            "learner.heading_scale_rad: expected a number, got 'x'",
        ),
        ('[learner]\nk_neighbours = "x"\n', "learner.k_neighbours: expected an integer, got 'x'"),
        ("[learner]\nk_neighbours = 2.5\n", "learner.k_neighbours: expected an integer, got 2.5"),
        ("[learner]\nk_neighbours = 0\n", "learner.k_neighbours: must be >= 1, got 0"),
        (
            '[learner]\nnew_situation_radius = "x"\n',
            "learner.new_situation_radius: expected a number, got 'x'",
        ),
        (
            '[learner]\nsituation_capacity = "x"\n',
            "learner.situation_capacity: expected an integer, got 'x'",
        ),
        (
            "[learner]\nheading_weight = nan\n",
            "learner.heading_weight: expected a finite number, got nan",
        ),
        ('[learner]\nagent = { alpha = "x" }\n', "learner.agent.alpha: expected a number, got 'x'"),
        (
            "[learner]\nperception = { acsd = { lateral_bins = 'x' } }\n",
            "learner.perception.acsd.lateral_bins: expected an integer, got 'x'",
        ),
        (
            "[learner]\nperception = { acsd = { quantise = 'no' } }\n",
            "learner.perception.acsd.quantise: expected true or false, got 'no'",
        ),
        (
            "[learner]\nsmoothness = { lam = 'x' }\n",
            "learner.smoothness.lam: expected a number, got 'x'",
        ),
        ("[learner]\nspeed = 3\n", "learner: unknown field 'speed'"),
        ("[learner\n", "cannot read config"),
    ],
)
def test_system_pc_names_file_field_and_problem_of_a_malformed_config(
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
    text: str,
    message: str,
    one_line_error: Callable[..., None],
) -> None:
    cfg = tmp_path / "l.toml"
    cfg.write_text(text, encoding="utf-8")
    assert system_main(["run", "--config", str(cfg), *_SYSTEM_ARGS]) == 2
    one_line_error(capsys.readouterr().err, f"{cfg}: {message}")


def test_system_pc_rejects_a_binary_config_file(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], one_line_error: Callable[..., None]
) -> None:
    cfg = tmp_path / "l.toml"
    cfg.write_bytes(b"\xbd\xff\x00\x01" * 8)
    assert system_main(["run", "--config", str(cfg), *_SYSTEM_ARGS]) == 2
    one_line_error(capsys.readouterr().err, f"{cfg}: cannot read config")


def test_system_pc_blames_a_bad_flag_on_the_command_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], one_line_error: Callable[..., None]
) -> None:
    cfg = tmp_path / "l.toml"
    cfg.write_text("[learner]\nagent = { gamma = 0.9 }\n", encoding="utf-8")
    assert system_main(["run", "--config", str(cfg), "--alpha", "7", *_SYSTEM_ARGS]) == 2
    one_line_error(capsys.readouterr().err, "command line:", "alpha")
    assert system_main(["run", "--seed", "-1", *_SYSTEM_ARGS]) == 2
    one_line_error(capsys.readouterr().err, "command line: learner.seed: must be >= 0")


def test_the_learner_seed_comes_from_the_command_line_else_the_file_else_zero(
    tmp_path: Path,
) -> None:
    from system_pc.process import load_learner_config

    cfg = tmp_path / "l.toml"
    cfg.write_text("[learner]\nseed = 9\nagent = { alpha = 0.2 }\n", encoding="utf-8")
    assert load_learner_config(cfg).seed == 9
    assert load_learner_config(cfg, seed=3).seed == 3
    assert load_learner_config(None).seed == 0
    both = load_learner_config(cfg, alpha=0.4)
    assert both.agent.alpha == 0.4 and both.seed == 9  # a flag overrides only its own value
