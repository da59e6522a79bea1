"""`Report`'s verdicts and the files `write_report` writes (`system_pc.experiments.report`)."""

from __future__ import annotations

import json
from pathlib import Path

from system_pc.experiments.findings import Finding
from system_pc.experiments.report import Report, write_report
from system_pc.experiments.settings import Settings


def test_report_verdicts_and_files(tmp_path: Path) -> None:
    s = Settings(name="lateral", actions=10, out=tmp_path)
    paper = Finding("k", "a claim", "a criterion", True, {"x": 1.5, "nan": float("nan")})
    target = Finding(
        "t", "a target", "crit", False, {"drives": [{"a": 1, "b": 2.0}]}, kind="target"
    )
    report = Report("lateral", s, [paper, target])
    assert report.reproduced and report.targets_met is False and not report.success
    files = write_report(report)
    data = json.loads((tmp_path / "lateral.json").read_text())
    assert data["reproduced"] is True and data["targets_met"] is False
    assert data["findings"][0]["numbers"]["nan"] is None  # NaN is not JSON
    md = (tmp_path / "lateral.md").read_text()
    assert "REPRODUCED" in md and "MISSED" in md
    assert [Path(f).name for f in files] == ["lateral.json", "lateral.md"]
    assert not Report("x", s, []).reproduced  # no finding is no reproduction
