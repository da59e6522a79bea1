"""The two-PC loop through the real processes: lockstep throughput, real-time latency, rerun cost.

    python bench/loop.py [--actions N] [--realtime-actions N] [--rt-priority PRIO]

Prints lockstep actions/s with the System-PC's per-stage breakdown (p50), the real-time mode's
frame -> command latency p50/p99 at 25 fps, and the rerun logging overhead per action (the
same lockstep run with the recording on). The real-time run is repeated with both PCs under
SCHED_FIFO (``--rt-priority``, default 10) where the host permits it. Targets (issue #7):
lockstep >= 400 actions/s, real-time p99 <= 5 ms.
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
from pathlib import Path

from system_pc.loop import LoopConfig, run_loop


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--actions", type=int, default=3000)
    ap.add_argument("--realtime-actions", type=int, default=500)
    ap.add_argument(
        "--rt-priority",
        type=int,
        default=10,
        help="also measure real time under SCHED_FIFO (0 = skip)",
    )
    args = ap.parse_args()
    out: dict[str, object] = {"cpus": os.cpu_count(), "load_before": os.getloadavg()[0]}
    with tempfile.TemporaryDirectory() as tmp:
        base = Path(tmp)
        plain = run_loop(LoopConfig(actions=args.actions, run_dir=base / "plain", rerun=False))
        logged = run_loop(LoopConfig(actions=args.actions, run_dir=base / "rerun", rerun=True))
        rt = run_loop(
            LoopConfig(
                actions=args.realtime_actions, run_dir=base / "rt", rerun=False, mode="realtime"
            )
        )
        fifo = None
        if args.rt_priority > 0:
            fifo = run_loop(
                LoopConfig(
                    actions=args.realtime_actions,
                    run_dir=base / "rt_fifo",
                    rerun=False,
                    mode="realtime",
                    rt_priority=args.rt_priority,
                )
            )
            if fifo["processes"]["simulator-pc"].get("scheduling") != f"fifo{args.rt_priority}":
                print(
                    "(SCHED_FIFO not permitted here: "
                    f"{fifo['processes']['simulator-pc'].get('scheduling')})"
                )
                fifo = None
        rrd = Path(logged["rerun"]) if logged.get("rerun") else None
        rrd_mb = rrd.stat().st_size / 1e6 if rrd and rrd.exists() else None
    sysp = plain["processes"]["system-pc"]
    simp = plain["processes"]["simulator-pc"]
    t_plain = args.actions / plain["actions_per_s"]
    t_rerun = args.actions / logged["actions_per_s"]
    print(f"lockstep, 320x240, svideo, {args.actions} actions:")
    print(
        f"  actions/s {plain['actions_per_s']}  (simulator frames/s {simp['frames_per_s']}, "
        f"lockstep timeouts {simp['lockstep_timeouts']})"
    )
    print(
        "  frame->command latency (simulator publish -> EPS accepted) "
        f"p50 {plain['latency_frame_to_command_ms_p50']:.2f} ms  "
        f"p99 {plain['latency_frame_to_command_ms_p99']:.2f} ms"
    )
    print(
        "  Simulator-PC stages p50 [ms]: "
        + ", ".join(f"{k} {v}" for k, v in simp.get("stage_ms_p50", {}).items())
    )
    print(
        "  System-PC stages p50 [ms]: "
        + ", ".join(f"{k} {v}" for k, v in sysp["stage_ms_p50"].items())
    )
    print(
        "  System-PC stages p99 [ms]: "
        + ", ".join(f"{k} {v}" for k, v in sysp["stage_ms_p99"].items())
    )
    print(f"realtime, 25 fps, {args.realtime_actions} actions:")
    print(
        f"  frame->command applied p50 {rt['latency_frame_to_command_ms_p50']:.2f} ms  "
        f"p99 {rt['latency_frame_to_command_ms_p99']:.2f} ms, drops {rt['video_drops']} "
        "(default scheduling)"
    )
    if fifo is not None:
        print(
            f"  frame->command applied p50 {fifo['latency_frame_to_command_ms_p50']:.2f} ms  "
            f"p99 {fifo['latency_frame_to_command_ms_p99']:.2f} ms, "
            f"drops {fifo['video_drops']} (SCHED_FIFO {args.rt_priority})"
        )
    print(
        f"rerun on: actions/s {logged['actions_per_s']}, "
        f"overhead {(t_rerun - t_plain) / args.actions * 1e3:.3f} ms/action, "
        f"recording {rrd_mb:.1f} MB ({rrd_mb / args.actions * 1e4:.1f} MB per 10k actions)"
        if rrd_mb
        else "rerun: no recording"
    )
    out.update(
        {
            "lockstep_actions_per_s": plain["actions_per_s"],
            "lockstep_latency_ms_p50": plain["latency_frame_to_command_ms_p50"],
            "lockstep_latency_ms_p99": plain["latency_frame_to_command_ms_p99"],
            "stage_ms_p50": sysp["stage_ms_p50"],
            "simulator_stage_ms_p50": simp.get("stage_ms_p50"),
            "realtime_latency_ms_p50": rt["latency_frame_to_command_ms_p50"],
            "realtime_latency_ms_p99": rt["latency_frame_to_command_ms_p99"],
            "realtime_fifo_latency_ms_p99": fifo["latency_frame_to_command_ms_p99"]
            if fifo
            else None,
            "rerun_actions_per_s": logged["actions_per_s"],
            "rerun_mb": rrd_mb,
            "load_after": os.getloadavg()[0],
        }
    )
    print(json.dumps(out))


if __name__ == "__main__":
    main()
