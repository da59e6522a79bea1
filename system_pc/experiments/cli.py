"""``rlsteer experiment NAME``: the command line of the paper's experiments (`experiments.run`).

``main`` parses the arguments into `Settings`, checks the names they give before any learning,
runs the experiment and prints its summary (``--json``: a JSON summary as the last line);
``chain`` is forwarded to `system_pc.learning.chain.main`. Exit status: 0 when every finding was
reproduced and every target met, 1 when not, 2 on bad arguments or errors.
"""

from __future__ import annotations

import argparse
import json
import sys
import traceback
from pathlib import Path

from common.config_fields import positive_int_arg
from system_pc.errors import ConfigError, SystemPcError
from system_pc.experiments.report import print_summary
from system_pc.experiments.run import run_experiment
from system_pc.experiments.settings import BUDGETS, EVAL_STEPS, UNSEEN_TRACK, Settings

#: The experiments ``rlsteer experiment`` runs, in the order of its help.
EXPERIMENTS = ("lateral", "angle", "alpha", "epsilon", "situations", "chain")


def _probability(text: str) -> float:
    """An argparse type: a number in [0, 1]."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not 0.0 <= value <= 1.0:
        raise argparse.ArgumentTypeError(f"must be in [0, 1], got {value}")
    return value


#: One help line per experiment.
DESCRIPTIONS = {
    "lateral": "task (a), Figs. 4-6: lateral position classes; edges steer to the centre",
    "angle": "task (b): driving angle x position; the best action depends on the situation",
    "alpha": "alpha 0.1 vs 0.5, Figs. 7-8: 0.1 learns slower but more stable",
    "epsilon": "epsilon 0.1 vs 1.0, Fig. 9: little exploration leaves actions untried",
    "situations": "granularity of the situations vs learning time",
    "chain": "Fig. 2 / eq. 8: delayed reward (options: rlsteer experiment chain --help)",
}


def build_parser() -> argparse.ArgumentParser:
    """The options of every experiment but ``chain`` (which has its own, `_chain`)."""
    p = argparse.ArgumentParser(
        prog="rlsteer experiment",
        description="Run one of the paper's experiments in-process (simulator + analog noise + "
        "JPEG + learner, no links) and write figures and a summary stating whether the "
        "paper's finding was reproduced.",
        epilog="experiments:\n"
        + "\n".join(f"  {k:<11} {v}" for k, v in DESCRIPTIONS.items())
        + "\n\nexit status: 0 reproduced (and targets met), 1 not, 2 bad arguments or errors",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("name", choices=EXPERIMENTS, help="which experiment")
    p.add_argument(
        "--actions",
        type=positive_int_arg,
        help="actions per learning run (default: "
        + ", ".join(f"{k} {v[0]}" for k, v in BUDGETS.items())
        + ")",
    )
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--track", default="gentle", help="training track: built-in name or file")
    p.add_argument(
        "--eval-track", help="unseen track for the evaluation (default: another built-in track)"
    )
    p.add_argument("--vehicle", default="compact", help="vehicle preset")
    p.add_argument("--noise", default="svideo", help="analog noise preset")
    p.add_argument("--jpeg-quality", type=int, default=85)
    p.add_argument(
        "--eval-steps",
        type=positive_int_arg,
        help=f"steps of each evaluation drive (default {EVAL_STEPS[0]}, --quick {EVAL_STEPS[1]})",
    )
    p.add_argument("--alpha", type=_probability, help="learning rate (not for 'alpha')")
    p.add_argument("--gamma", type=_probability, help="discount factor")
    p.add_argument("--epsilon", type=_probability, help="exploration (not for 'epsilon')")
    p.add_argument(
        "--min-count",
        type=positive_int_arg,
        default=3,
        help="hide Q-values updated fewer times (default 3)",
    )
    p.add_argument("--out", type=Path, help="output folder (default runs/experiments/NAME)")
    p.add_argument("--quick", action="store_true", help="CI-sized budgets")
    p.add_argument("--json", action="store_true", help="print a JSON summary as the last line")
    p.add_argument("--debug", action="store_true", help="tracebacks on errors")
    return p


def settings_from_args(args: argparse.Namespace) -> Settings:
    """Resolve defaults (budgets, unseen track, output folder) from parsed arguments."""
    name = args.name
    actions = args.actions or BUDGETS[name][1 if args.quick else 0]
    if args.eval_track is not None:
        eval_track = args.eval_track
    else:
        eval_track = UNSEEN_TRACK.get(args.track, "mixed")
    if eval_track == args.track:
        raise ConfigError(f"--eval-track must differ from --track (both {args.track!r})")
    if not 1 <= args.jpeg_quality <= 100:
        raise ConfigError(f"--jpeg-quality must be in 1..100, got {args.jpeg_quality}")
    return Settings(
        name=name,
        actions=int(actions),
        seed=int(args.seed),
        track=args.track,
        eval_track=eval_track,
        vehicle=args.vehicle,
        noise=args.noise,
        jpeg_quality=int(args.jpeg_quality),
        eval_steps=args.eval_steps or EVAL_STEPS[1 if args.quick else 0],
        quick=bool(args.quick),
        out=args.out if args.out is not None else Path("runs/experiments") / name,
        min_count=int(args.min_count),
        alpha=args.alpha,
        gamma=args.gamma,
        epsilon=args.epsilon,
        progress=sys.stderr.isatty(),
    )


def validate(settings: Settings) -> None:
    """Fail fast, before any learning, on a bad track, vehicle or noise preset name."""
    from bridge.noise.config import NoiseConfig
    from simulator_pc.road import resolve_track
    from simulator_pc.vehicle import vehicle_preset

    resolve_track(settings.track)
    resolve_track(settings.eval_track)
    vehicle_preset(settings.vehicle)
    NoiseConfig.preset(settings.noise)
    if settings.out.exists() and not settings.out.is_dir():
        raise ConfigError(f"--out {settings.out} exists and is not a folder")


def _chain(argv: list[str]) -> int:
    """``chain``: forward to `system_pc.learning.chain.main` (default ``--out``, --quick mapped)."""
    from system_pc.learning import chain

    rest = [a for a in argv if a != "--quick"]
    if not any(a == "--out" or a.startswith("--out=") for a in rest):
        rest += ["--out", str(Path("runs/experiments") / "chain")]
    if "--quick" in argv and not any(a == "--actions" or a.startswith("--actions=") for a in rest):
        rest += ["--actions", "20000"]
    return int(chain.main(rest))


def main(argv: list[str] | None = None) -> int:
    """``rlsteer experiment NAME [options]``: 0 reproduced (and targets met), 1 not, 2 errors."""
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv and argv[0] == "chain":
        try:
            return _chain(argv[1:])
        except SystemExit as exc:
            return int(exc.code) if isinstance(exc.code, int) else 2
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:
        return int(exc.code) if isinstance(exc.code, int) else 2
    from bridge.errors import BridgeError
    from simulator_pc.errors import SimulatorError

    try:
        settings = settings_from_args(args)
        validate(settings)
        report = run_experiment(settings)
    except (SystemPcError, SimulatorError, BridgeError, OSError, ValueError) as exc:
        if args.debug:
            traceback.print_exc()
        print(f"rlsteer experiment {args.name}: error: {exc}", file=sys.stderr)
        return 2
    print_summary(report)
    if args.json:
        print(
            json.dumps(
                {
                    "experiment": report.experiment,
                    "reproduced": report.reproduced,
                    "targets_met": report.targets_met,
                    "findings": [f.to_json() for f in report.findings],
                    "files": report.files,
                    "out": str(settings.out),
                }
            )
        )
    return 0 if report.success else 1


if __name__ == "__main__":
    sys.exit(main())
