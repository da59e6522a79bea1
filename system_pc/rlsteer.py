"""``rlsteer``: the project's front door.

* ``rlsteer loop``: the two-PC loop on this machine (converter box, Simulator-PC, System-PC as
  three processes over zenoh and CAN), N actions, a printed summary and a rerun recording.
* ``rlsteer experiment NAME``: the paper's experiments in-process (`system_pc.experiments.cli`).
* ``rlsteer replay FILE``: the System-PC offline on a wire recording, deterministically.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from bridge.errors import BridgeError
from common.config_fields import positive_int_arg
from common.realtime import priority_arg
from system_pc.errors import SystemPcError


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="rlsteer",
        description="Learn to steer from evaluative feedback, "
        "seeing the road only through a camera.",
    )
    p.add_argument("--debug", action="store_true", help="show tracebacks")
    sub = p.add_subparsers(dest="command", required=True)
    lp = sub.add_parser("loop", help="run the two-PC learning loop locally and print a summary")
    lp.add_argument(
        "--actions",
        type=positive_int_arg,
        default=3000,
        help="actions the System-PC takes (default 3000)",
    )
    lp.add_argument("--track", default="gentle")
    lp.add_argument("--vehicle", default="compact")
    lp.add_argument("--noise", default="svideo")
    lp.add_argument("--mode", default="lockstep", choices=["lockstep", "realtime"])
    lp.add_argument("--seed", type=int, default=0)
    lp.add_argument(
        "--run-dir",
        type=Path,
        default=Path("runs/latest"),
        help="where logs, CAN log, knowledge and .rrd go",
    )
    lp.add_argument(
        "--knowledge", type=Path, help="knowledge base to resume (default RUN_DIR/knowledge.db)"
    )
    lp.add_argument("--no-rerun", action="store_true", help="do not write a rerun recording")
    lp.add_argument("--rerun-connect", help="also stream into a live rerun viewer at this URL")
    lp.add_argument(
        "--corrupt-fraction",
        type=float,
        default=0.0,
        help="fault injection: fraction of corrupted frames",
    )
    lp.add_argument(
        "--rt-priority",
        type=priority_arg,
        default=0,
        metavar="PRIO",
        help="run both PCs under SCHED_FIFO at this priority "
        "(real-time mode on a loaded host; needs root or CAP_SYS_NICE)",
    )
    lp.add_argument("--json", action="store_true", help="print a JSON summary as the last line")
    rp = sub.add_parser(
        "replay", help="re-run the System-PC offline on a wire recording (system-pc run --record)"
    )
    rp.add_argument("recording", type=Path)
    rp.add_argument("--knowledge", type=Path, help="knowledge base to start from (read only)")
    rp.add_argument("--seed", type=int, default=0)
    rp.add_argument("--no-learn", action="store_true", help="evaluate greedily instead of learning")
    rp.add_argument(
        "--save",
        type=Path,
        help="write the knowledge learned during the replay here (a new file, or --overwrite)",
    )
    rp.add_argument(
        "--overwrite", action="store_true", help="let --save replace an existing knowledge base"
    )
    rp.add_argument(
        "--config", type=Path, help="TOML file with the [learner] table the recorded System-PC used"
    )
    rp.add_argument("--max-frames", type=int, default=0)
    rp.add_argument("--json", action="store_true", help="print a JSON summary as the last line")
    ex = sub.add_parser(
        "experiment", help="run one of the paper's experiments in-process", add_help=False
    )
    ex.add_argument("rest", nargs=argparse.REMAINDER)
    return p


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv[:1] == ["experiment"] and argv[1:] and argv[1] in ("-h", "--help"):
        from system_pc.experiments.cli import main as experiment_main

        return int(experiment_main(argv[1:]))  # the experiments' own help
    args = build_parser().parse_args(argv)
    try:
        if args.command == "experiment":
            from system_pc.experiments.cli import main as experiment_main

            return int(experiment_main(args.rest))
        if args.command == "replay":
            from system_pc.replay import replay

            out = replay(
                args.recording,
                knowledge=args.knowledge,
                seed=args.seed,
                learn=not args.no_learn,
                save_to=args.save,
                max_frames=args.max_frames,
                overwrite=args.overwrite,
                config=args.config,
            )
            print(
                f"rlsteer replay: {out['frames']} frames -> actions "
                f"{out['actions_sha256'][:16]}..., {out['situations']} situations, "
                f"{out['unusable_frames']} unusable"
            )
            if args.json:
                print(json.dumps(out))
            return 0
        from system_pc.loop import LoopConfig, print_summary, run_loop

        cfg = LoopConfig(
            actions=args.actions,
            track=args.track,
            vehicle=args.vehicle,
            noise=args.noise,
            mode=args.mode,
            seed=args.seed,
            run_dir=args.run_dir,
            knowledge=args.knowledge,
            rerun=not args.no_rerun,
            rerun_connect=args.rerun_connect,
            corrupt_fraction=args.corrupt_fraction,
            rt_priority=args.rt_priority,
        )
        summary = run_loop(cfg, progress=sys.stderr.isatty())
        print_summary(summary, args.json)
        return 0
    except (SystemPcError, BridgeError, ValueError, OSError) as exc:
        if args.debug:
            raise
        print(f"rlsteer: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
