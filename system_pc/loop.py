"""``rlsteer loop``: the two-PC loop on one machine, the README's main command.

Starts the converter box (CAN hub), the Simulator-PC and the System-PC as three processes, with
exactly the commands docker compose runs (see `commands()`), waits for each readiness line,
lets the System-PC take N actions, stops the others cleanly and prints one summary. The rerun
parts of both PCs are merged into one ``.rrd`` per run.
"""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar

from bridge.can_bus import free_port
from common.config import Config, setting
from system_pc.errors import ConfigError
from system_pc.launcher import LaunchError, ManagedProcess


@dataclass(frozen=True)
class LoopConfig(Config):
    """What `rlsteer loop` runs: the budget, the course, the links' ports (0 = any free one)
    and where the run's files go."""

    section: ClassVar[str] = "loop"
    error: ClassVar[type[Exception]] = ConfigError

    actions: int = setting(3000, ge=1)
    track: str = "gentle"
    vehicle: str = "compact"
    noise: str = "svideo"
    mode: str = setting("lockstep", choices=("lockstep", "realtime"))
    seed: int = setting(0, ge=0)
    run_dir: Path = Path("runs/latest")
    knowledge: Path | None = None
    rerun: bool = True
    rerun_connect: str | None = None
    zenoh_port: int = setting(0, ge=0, le=65535)
    can_port: int = setting(0, ge=0, le=65535)
    corrupt_fraction: float = setting(0.0, ge=0.0, le=1.0)
    rt_priority: int = setting(0, ge=0, le=99)
    """> 0: both PCs run under SCHED_FIFO at this priority (`common.realtime`)."""
    extra_system_args: tuple[str, ...] = ()
    extra_simulator_args: tuple[str, ...] = ()
    ready_timeout_s: float = setting(60.0, gt=0.0)


def _bin(name: str) -> list[str]:
    """The console script next to this interpreter, else ``python -m`` of its module."""
    exe = Path(sys.executable).parent / name
    if exe.exists():
        return [str(exe)]
    found = shutil.which(name)
    if found:
        return [found]
    module = {
        "converter-box": "bridge.converter_box",
        "simulator-pc": "simulator_pc.cli",
        "system-pc": "system_pc.cli",
    }[name]
    return [sys.executable, "-m", module]


def commands(
    cfg: LoopConfig, zenoh_port: int, can_port: int, recording_id: str
) -> dict[str, list[str]]:
    """The three command lines (the same as docker-compose.yml's, with loopback endpoints)."""
    run = cfg.run_dir
    zenoh = f"tcp/127.0.0.1:{zenoh_port}"
    can = ["--can-interface", "remote", "--can-channel", f"ws://127.0.0.1:{can_port}/"]
    rr_sim: list[str] = []
    rr_sys: list[str] = []
    if cfg.rerun:
        rr_sim = [
            "--rerun-save",
            str(run / "run.simulator.rrd"),
            "--rerun-recording-id",
            recording_id,
        ]
        rr_sys = ["--rerun-save", str(run / "run.system.rrd"), "--rerun-recording-id", recording_id]
    if cfg.rerun_connect:
        rr_sim += ["--rerun-connect", cfg.rerun_connect, "--rerun-recording-id", recording_id]
        rr_sys += ["--rerun-connect", cfg.rerun_connect, "--rerun-recording-id", recording_id]
    knowledge = cfg.knowledge or (run / "knowledge.db")
    rt = [f"--rt-priority={cfg.rt_priority}"] if cfg.rt_priority else []
    return {
        "converter-box": _bin("converter-box")
        + [
            "--host",
            "127.0.0.1",
            "--port",
            str(can_port),
            "--log",
            str(run / "can.log"),
            "--json",
            *rt,
        ],
        "simulator-pc": _bin("simulator-pc")
        + [
            "run",
            f"--mode={cfg.mode}",
            f"--track={cfg.track}",
            f"--vehicle={cfg.vehicle}",
            f"--noise={cfg.noise}",
            f"--seed={cfg.seed}",
            f"--zenoh-listen={zenoh}",
            f"--corrupt-fraction={cfg.corrupt_fraction}",
            "--json",
            *can,
            *rr_sim,
            *rt,
            *cfg.extra_simulator_args,
        ],
        "system-pc": _bin("system-pc")
        + [
            "run",
            "--video=zenoh",
            f"--zenoh-connect={zenoh}",
            f"--knowledge={knowledge}",
            f"--max-actions={cfg.actions}",
            f"--seed={cfg.seed}",
            "--json",
            *can,
            *rr_sys,
            *rt,
            *cfg.extra_system_args,
        ],
    }


def run_loop(cfg: LoopConfig, *, progress: bool = False) -> dict[str, Any]:
    """Run the loop to completion and return the combined summary."""
    cfg.run_dir.mkdir(parents=True, exist_ok=True)
    zport = cfg.zenoh_port or free_port()
    cport = cfg.can_port or free_port()
    from bridge.runlog.config import new_recording_id

    recording_id = new_recording_id()
    cmds = commands(cfg, zport, cport, recording_id)
    logs = cfg.run_dir / "logs"
    procs: dict[str, ManagedProcess] = {}
    t0 = time.monotonic()
    try:
        procs["converter-box"] = ManagedProcess(
            "converter-box", cmds["converter-box"], log_dir=logs
        )
        procs["converter-box"].wait_for_line("converter-box ready", cfg.ready_timeout_s)
        procs["simulator-pc"] = ManagedProcess("simulator-pc", cmds["simulator-pc"], log_dir=logs)
        procs["simulator-pc"].wait_for_line("simulator-pc ready", cfg.ready_timeout_s)
        procs["system-pc"] = ManagedProcess("system-pc", cmds["system-pc"], log_dir=logs)
        procs["system-pc"].wait_for_line("system-pc ready", cfg.ready_timeout_s)
        t_ready = time.monotonic()
        code = _wait_with_progress(procs["system-pc"], cfg.actions, progress)
        if code != 0:
            raise LaunchError(
                f"system-pc exited with code {code}{procs['system-pc']._stderr_tail()}"
            )
    finally:
        for name in ("simulator-pc", "converter-box", "system-pc"):
            if name in procs:
                procs[name].stop()
    summaries = {name: p.summary() for name, p in procs.items()}
    system = summaries.get("system-pc") or {}
    sim = summaries.get("simulator-pc") or {}
    can = summaries.get("converter-box") or {}
    out: dict[str, Any] = {
        "actions": system.get("actions"),
        "actions_per_s": system.get("actions_per_s"),
        "startup_s": round(t_ready - t0, 2),
        "wall_s": round(time.monotonic() - t0, 2),
        "latency_frame_to_command_ms_p50": sim.get("latency_frame_to_command_ms_p50"),
        "latency_frame_to_command_ms_p99": sim.get("latency_frame_to_command_ms_p99"),
        "frames_sent": sim.get("frames"),
        "video_drops": system.get("video_dropped"),
        "video_corrupt_rejected": system.get("video_corrupt"),
        "can_rejected_by_eps": sim.get("eps_rejected_total"),
        "lockstep_timeouts": sim.get("lockstep_timeouts"),
        "episodes": sim.get("episodes"),
        "laps": sim.get("laps"),
        "mean_abs_lateral_offset_m": sim.get("mean_abs_lateral_offset_m"),
        "smoothness": system.get("smoothness"),
        "situations": system.get("situations"),
        "knowledge": system.get("knowledge"),
        "can_log": str(cfg.run_dir / "can.log"),
        "can_frames_logged": can.get("frames_logged", can.get("frames")),
        "run_dir": str(cfg.run_dir),
    }
    if cfg.rerun:
        out["rerun"] = _merge_rerun(cfg.run_dir)
    out["processes"] = summaries
    return out


def _wait_with_progress(proc: ManagedProcess, actions: int, progress: bool) -> int:
    from rich.progress import Progress

    with Progress(disable=not progress, transient=True) as bar:
        task = bar.add_task("learning (actions)", total=actions)
        while True:
            try:
                return proc.proc.wait(timeout=0.25)
            except subprocess.TimeoutExpired:
                pass  # still learning: refresh the bar from its latest "progress N" line
            for line in reversed(list(proc.lines)[-5:]):
                parts = line.split()
                if len(parts) == 2 and parts[0] == "progress" and parts[1].isdigit():
                    bar.update(task, completed=int(parts[1]))
                    break


def _merge_rerun(run_dir: Path) -> str | None:
    parts = [p for p in (run_dir / "run.simulator.rrd", run_dir / "run.system.rrd") if p.exists()]
    if not parts:
        return None
    from bridge.runlog.merge import merge_parts

    out = run_dir / "run.rrd"
    merge_parts(parts, out)
    return str(out)


def _fmt(value: Any, digits: int = 2) -> str:
    if value is None:
        return "n/a"
    if isinstance(value, float):
        return f"{value:.{digits}f}"
    return str(value)


def print_summary(summary: dict[str, Any], as_json: bool) -> None:
    s = summary
    print(
        f"rlsteer loop: {s['actions']} actions in {_fmt(s['wall_s'], 1)} s "
        f"({_fmt(s['actions_per_s'], 1)} actions/s), "
        f"latency frame->command p50/p99 {_fmt(s['latency_frame_to_command_ms_p50'])}/"
        f"{_fmt(s['latency_frame_to_command_ms_p99'])} ms, "
        f"video drops {_fmt(s['video_drops'])}, "
        f"corrupt frames {_fmt(s['video_corrupt_rejected'])}, "
        f"CAN rejects {_fmt(s['can_rejected_by_eps'])}, Smoothness {_fmt(s['smoothness'], 3)}, "
        f"mean |lateral| {_fmt(s['mean_abs_lateral_offset_m'])} m, laps {_fmt(s['laps'])}, "
        f"episodes {_fmt(s['episodes'])}, "
        f"situations {_fmt(s['situations'])}"
    )
    if s.get("rerun"):
        print(f"rerun recording: {s['rerun']}  (view: rerun {s['rerun']})")
    if as_json:
        print(json.dumps(s))
