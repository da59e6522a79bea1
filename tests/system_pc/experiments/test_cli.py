"""``rlsteer experiment`` (`system_pc.experiments.cli`): one-line errors, chain forwarded, help."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from system_pc.experiments.cli import main


def test_cli_errors_are_one_line_and_exit_2(
    capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    assert main(["bogus"]) == 2
    assert main(["lateral", "--actions", "0"]) == 2
    assert (
        main(["lateral", "--quick", "--track", str(tmp_path / "none.toml"), "--out", str(tmp_path)])
        == 2
    )
    err = capsys.readouterr().err
    assert "error" in err and "Traceback" not in err
    assert main(["lateral", "--quick", "--noise", "nope", "--out", str(tmp_path)]) == 2
    assert "unknown noise preset" in capsys.readouterr().err
    assert main(["lateral", "--track", "gentle", "--eval-track", "gentle"]) == 2
    a_file = tmp_path / "a_file"
    a_file.write_text("x")
    assert main(["lateral", "--quick", "--out", str(a_file)]) == 2
    assert "not a folder" in capsys.readouterr().err
    a_file.unlink()
    assert main(["lateral", "--help"]) == 0
    assert not list(tmp_path.iterdir())  # nothing written on bad input


def test_chain_is_delegated(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    rc = main(["chain", "--quick", "--out", str(tmp_path), "--json"])
    out = capsys.readouterr().out.strip().splitlines()
    summary = json.loads(out[-1])
    assert summary["experiment"] == "chain"
    assert rc == (0 if summary["reproduced"] else 1)
    for name in ("chain.json", "chain.md", "chain.png"):
        assert (tmp_path / name).stat().st_size > 0
    json.loads((tmp_path / "chain.json").read_text())


def test_rlsteer_experiment_help_is_the_experiments_help(
    capsys: pytest.CaptureFixture[str],
) -> None:
    from system_pc.rlsteer import main as rlsteer_main

    assert rlsteer_main(["experiment", "--help"]) == 0
    out = capsys.readouterr().out
    assert "usage: rlsteer experiment" in out and "--actions" in out
