"""``python -m bridge.runlog merge|verify|summary``: a run's rerun files after the run."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from bridge.errors import LinkConfigError, RunLogError
from bridge.runlog.merge import merge_parts, verify
from bridge.runlog.readback import read_back


def main(argv: list[str] | None = None) -> int:
    """``python -m bridge.runlog merge|verify|summary``: a run's rerun files after the run."""
    ap = argparse.ArgumentParser(prog="python -m bridge.runlog", description=main.__doc__)
    ap.add_argument("--json", action="store_true", help="print a JSON summary as the last line")
    ap.add_argument("--debug", action="store_true", help="show tracebacks")
    sub = ap.add_subparsers(dest="command", required=True)
    m = sub.add_parser("merge", help="merge part files into one verified .rrd")
    m.add_argument("out", type=Path)
    m.add_argument("parts", type=Path, nargs="+")
    m.add_argument("--missing-ok", action="store_true")
    v = sub.add_parser("verify", help="rerun rrd verify")
    v.add_argument("path", type=Path)
    s = sub.add_parser("summary", help="rows per entity, read with RrdReader")
    s.add_argument("path", type=Path)
    args = ap.parse_args(argv)
    try:
        if args.command == "merge":
            out = merge_parts(args.parts, args.out, missing_ok=args.missing_ok)
            summary = read_back(out)
            print(
                f"merged {len(args.parts)} part(s) into {out} ({summary.size_bytes / 1e6:.2f} MB)"
            )
        elif args.command == "verify":
            print(verify(args.path))
            summary = read_back(args.path)
        else:
            summary = read_back(args.path)
            for entity, n in summary.rows.items():
                print(f"{n:8d}  {entity}")
        if args.json:
            print(json.dumps(summary.to_json()))
    except (RunLogError, LinkConfigError) as exc:
        if args.debug:
            raise
        print(f"error: {exc}", file=sys.stderr)
        return 1
    return 0


__all__ = ["main"]
