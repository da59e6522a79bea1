"""Every experiment end to end in --quick mode (`system_pc.experiments.run`, through the command
line): the files promised exist and parse, the verdicts are the findings' conjunction."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from system_pc.experiments.cli import main
from system_pc.experiments.settings import BUDGETS

_PROMISED = {
    "lateral": ["qspace.png", "tderr.png", "smoothness.png", "counts.png", "evaluation.png"],
    "angle": ["qspace.png", "tderr.png", "smoothness.png", "counts.png", "evaluation.png"],
    "alpha": [
        "smoothness_alpha.png",
        "q_magnitude_alpha.png",
        "alpha0.1_qspace.png",
        "alpha0.5_qspace.png",
        "alpha0.1_smoothness.png",
        "alpha0.5_tderr.png",
    ],
    "epsilon": ["counts_epsilon.png", "epsilon0.1_qspace.png", "epsilon1_qspace.png"],
    "situations": ["learning_time.png", "smoothness_situations.png", "counts_situations.png"],
}


@pytest.mark.parametrize("name", ["lateral", "angle", "alpha", "epsilon", "situations"])
def test_quick_experiment_writes_what_it_promises(
    name: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    rc = main([name, "--quick", "--out", str(tmp_path), "--json", "--seed", "1"])
    out = capsys.readouterr().out.strip().splitlines()
    summary = json.loads(out[-1])  # --json: the summary is the last stdout line
    assert summary["experiment"] == name
    assert rc == (0 if summary["reproduced"] and summary["targets_met"] is not False else 1)
    for png in _PROMISED[name]:
        data = (tmp_path / png).read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n", png
    report = json.loads((tmp_path / f"{name}.json").read_text())
    assert report["reproduced"] == summary["reproduced"]
    assert report["findings"] and all(isinstance(f["reproduced"], bool) for f in report["findings"])
    # the verdict is the conjunction of the paper's findings
    paper = [f["reproduced"] for f in report["findings"] if f["kind"] == "paper"]
    assert report["reproduced"] == all(paper)
    assert sorted(Path(f).name for f in report["files"]) == sorted(
        p.name for p in tmp_path.iterdir()
    )
    md = (tmp_path / f"{name}.md").read_text()
    assert md.startswith(f"# Experiment `{name}`")
    for run in report["runs"].values():
        assert run["actions"] == BUDGETS[name][1]
    if name in ("lateral", "angle"):
        target = [f for f in report["findings"] if f["kind"] == "target"][0]
        tracks = {d["track"] for d in target["numbers"]["learned"]}
        assert len(tracks) == 2  # training track and an unseen one
        assert len(target["numbers"]["baseline"]) == 2
