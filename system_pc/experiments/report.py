"""What an experiment hands back (`Report`) and how it is written: ``NAME.json``, ``NAME.md`` and
the summary lines on stdout."""

from __future__ import annotations

import dataclasses
import json
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from system_pc.experiments.findings import Finding, jsonable
from system_pc.experiments.settings import Settings


@dataclass
class Report:
    """Everything an experiment hands back: findings, numbers, files."""

    experiment: str
    settings: Settings
    findings: list[Finding] = field(default_factory=list)
    runs: dict[str, Any] = field(default_factory=dict)
    files: list[str] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)

    @property
    def reproduced(self) -> bool:
        """Every finding of the paper this experiment checks was reproduced."""
        paper = [f for f in self.findings if f.kind == "paper"]
        return bool(paper) and all(f.reproduced for f in paper)

    @property
    def targets_met(self) -> bool | None:
        """Every learning target was met; None when the experiment has none."""
        targets = [f for f in self.findings if f.kind == "target"]
        return all(f.reproduced for f in targets) if targets else None

    @property
    def success(self) -> bool:
        """Reproduced, and no target missed: the command's exit status 0."""
        return self.reproduced and self.targets_met is not False

    def to_json(self) -> dict[str, Any]:
        s = dataclasses.asdict(self.settings)
        s["out"] = str(self.settings.out)
        return jsonable(
            {
                "experiment": self.experiment,
                "reproduced": self.reproduced,
                "targets_met": self.targets_met,
                "findings": [f.to_json() for f in self.findings],
                "runs": self.runs,
                "settings": s,
                "files": self.files,
                "notes": self.notes,
            }
        )


def format_value(v: Any) -> str:
    """A number as the reports print it: 4 significant digits, yes/no, n/a for None and NaN."""
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, float):
        if not math.isfinite(v):
            return "n/a"
        return f"{v:.4g}"
    if v is None:
        return "n/a"
    return str(v)


def _md_numbers(numbers: Mapping[str, Any], indent: str = "") -> list[str]:
    lines = []
    for k, v in numbers.items():
        if isinstance(v, Mapping):
            lines.append(f"{indent}- {k}:")
            lines += _md_numbers(v, indent + "  ")
        elif isinstance(v, list) and v and isinstance(v[0], Mapping):
            lines.append(f"{indent}- {k}:")
            keys = list(v[0].keys())
            lines.append(f"{indent}  | " + " | ".join(keys) + " |")
            lines.append(f"{indent}  |" + "---|" * len(keys))
            for row in v:
                lines.append(
                    f"{indent}  | " + " | ".join(format_value(row.get(c)) for c in keys) + " |"
                )
        else:
            lines.append(f"{indent}- {k}: {format_value(v) if not isinstance(v, list) else v}")
    return lines


def write_report(report: Report) -> list[str]:
    """Write ``NAME.json`` and ``NAME.md`` into the output folder; returns their paths."""
    out = report.settings.out
    out.mkdir(parents=True, exist_ok=True)
    json_path = out / f"{report.experiment}.json"
    md_path = out / f"{report.experiment}.md"
    report.files += [str(json_path), str(md_path)]
    data = report.to_json()
    json_path.write_text(json.dumps(data, indent=2) + "\n", encoding="utf-8")
    s = report.settings
    verdict = (
        "paper's finding REPRODUCED" if report.reproduced else "paper's finding NOT reproduced"
    )
    if report.targets_met is not None:
        verdict += "; learning target " + ("MET" if report.targets_met else "MISSED")
    lines = [
        f"# Experiment `{report.experiment}`: {verdict}",
        "",
        f"Track {s.track} (unseen: {s.eval_track}), vehicle {s.vehicle}, noise {s.noise}, "
        f"JPEG q{s.jpeg_quality}, seed {s.seed}, {s.actions} actions per run"
        + (" (--quick)" if s.quick else "")
        + ".",
        "",
    ]
    for i, f in enumerate(report.findings):
        what = "learning target" if f.kind == "target" else "paper's finding"
        word = (
            ("met" if f.reproduced else "MISSED")
            if f.kind == "target"
            else ("reproduced" if f.reproduced else "NOT reproduced")
        )
        lines += [
            f"## {what}: {f.claim}",
            "",
            f"- verdict: **{word}**",
            f"- criterion: {f.criterion}",
        ]
        lines += _md_numbers(data["findings"][i]["numbers"])
        lines.append("")
    if report.runs:
        lines += ["## Runs", ""]
        lines += _md_numbers(data["runs"])
        lines.append("")
    if report.notes:
        lines += ["## Notes", ""] + [f"- {n}" for n in report.notes] + [""]
    pngs = [Path(p).name for p in report.files if p.endswith(".png")]
    if pngs:
        lines += ["## Figures", ""] + [f"![{p}]({p})" for p in pngs] + [""]
    md_path.write_text("\n".join(lines), encoding="utf-8")
    return [str(json_path), str(md_path)]


def print_summary(report: Report) -> None:
    """One stdout line per finding and per run, then where the files went."""
    for f in report.findings:
        if f.kind == "target":
            word = "target met" if f.reproduced else "target MISSED"
        else:
            word = "reproduced" if f.reproduced else "NOT reproduced"
        print(f"{report.experiment}: {word}: {f.claim}")
    for label, run in report.runs.items():
        wall, rate = format_value(run.get("wall_s")), format_value(run.get("actions_per_s"))
        print(
            f"  run {label}: {run.get('actions')} actions in {wall} s ({rate} actions/s), "
            f"{run.get('situations')} situations"
        )
    print(f"{report.experiment}: wrote {len(report.files)} files to {report.settings.out}")
