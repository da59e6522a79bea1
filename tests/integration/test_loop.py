"""End to end: the three real processes over zenoh and the CAN hub, with small budgets.

Every process is started with the commands `rlsteer loop` and docker compose use
(`system_pc.loop.commands`), and every wait is on a readiness or event line, never a sleep.
"""

from __future__ import annotations

import sys
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import can
import cantools
import pytest

from bridge.can_bus import free_port
from bridge.can_codec import STEERING_CMD_ID
from bridge.runlog.merge import verify
from bridge.runlog.readback import read_back
from system_pc.launcher import LaunchError, ManagedProcess
from system_pc.learning.knowledge import load_knowledge
from system_pc.loop import LoopConfig, commands, run_loop

pytestmark = pytest.mark.integration
DBC = Path(__file__).resolve().parents[2] / "bridge" / "rlsteer.dbc"


class Loop:
    """The three processes of one run, started and stopped by hand for the fault tests."""

    def __init__(self, tmp: Path, **kw: object) -> None:
        self.cfg = LoopConfig(run_dir=tmp, rerun=False, **kw)  # type: ignore[arg-type]
        self.zport, self.cport = free_port(), free_port()
        self.cmds = commands(self.cfg, self.zport, self.cport, "test")
        self.logs = tmp / "logs"
        self.procs: list[ManagedProcess] = []

    def start(
        self, name: str, extra: tuple[str, ...] = (), ready: str | None = None
    ) -> ManagedProcess:
        p = ManagedProcess(name, self.cmds[name] + list(extra), log_dir=self.logs)
        self.procs.append(p)
        p.wait_for_line(ready or f"{name} ready", 60.0)
        return p

    def close(self) -> None:
        for p in reversed(self.procs):
            p.stop()


@pytest.fixture
def loop_factory(tmp_path: Path) -> Iterator[Callable[..., Loop]]:
    made: list[Loop] = []

    def make(**kw: object) -> Loop:
        lp = Loop(tmp_path / f"run{len(made)}", **kw)
        made.append(lp)
        return lp

    yield make
    for lp in made:
        lp.close()


def test_rlsteer_loop_learns_in_lockstep_and_the_knowledge_drives_greedily(tmp_path: Path) -> None:
    run = tmp_path / "run"
    # 10,000 actions = 6.7 min of driving at 25 fps through the three processes
    summary = run_loop(LoopConfig(actions=10_000, run_dir=run, track="gentle", seed=1))
    assert summary["actions"] == 10_000
    sim, system = summary["processes"]["simulator-pc"], summary["processes"]["system-pc"]
    assert sim["frames"] >= 10_000 and sim["eps"]["accepted"] >= 9_990
    # every step of the simulator's frame loop is timed (bench/loop.py prints them)
    stages = {
        "render",
        "noise",
        "encode",
        "state_send",
        "publish",
        "log",
        "command_wait",
        "step",
    }  # lockstep: no pace
    assert set(sim["stage_ms_p50"]) == stages and set(sim["stage_ms_p99"]) == stages
    assert all(0 < sim["stage_ms_p50"][k] <= sim["stage_ms_p99"][k] for k in stages)
    assert sim["eps_rejected_total"] == 0 and system["video_corrupt"] == 0
    assert system["situations"] > 10 and system["q_updates"] > 9_000
    # one merged recording with both PCs' entities, and rerun's own verifier accepts it
    rrd = Path(summary["rerun"])
    verify(rrd)
    logged = read_back(rrd).rows
    for entity in (
        "/camera/noisy",
        "/learning/reward",
        "/learning/action",
        "/map/vehicle",
        "/driving/lateral_error_m",
    ):
        assert logged.get(entity, 0) > 0, entity
    # the converter box's CAN log decodes with cantools
    db = cantools.database.load_file(str(DBC))
    assert isinstance(db, cantools.database.can.Database)
    with can.LogReader(str(run / "can.log")) as reader:
        names = {db.get_message_by_frame_id(m.arbitration_id).name for m in reader}
    assert {"STEERING_CMD", "VEHICLE_STATE"} <= names

    # the learned knowledge base drives greedily through the same processes (epsilon 0, no
    # learning, fixed start) and keeps the road. The two-process loop is not bit-reproducible,
    # so this is a measured property, not an exact one: with the default decaying exploration,
    # 10,000 actions kept the road in every measured run (seeds 1-6, 8, 9 through the loop;
    # seeds 1-12 in-process), where a constant epsilon had left it 29 times in seed 8.
    evaluation = run_loop(
        LoopConfig(
            actions=1000,
            run_dir=tmp_path / "eval",
            knowledge=run / "knowledge.db",
            rerun=False,
            seed=7,
            extra_system_args=("--no-learn",),
            extra_simulator_args=("--fixed-start",),
        )
    )
    esys = evaluation["processes"]["system-pc"]
    assert esys["actions"] == 1000 and esys["learn"] is False
    assert esys["resumed_updates"] == system["q_updates"]  # it drove with what was learned
    assert esys["situations"] == system["situations"]  # and met no situation it did not know
    esim = evaluation["processes"]["simulator-pc"]
    assert esim["frames"] >= 1000 and esim["eps_rejected_total"] == 0
    assert esim["offroad_events"] == 0 and esim["episodes"] == 1, {
        k: esim.get(k) for k in ("offroad_events", "episodes", "mean_abs_lateral_offset_m", "laps")
    }
    assert esim["mean_abs_lateral_offset_m"] < 1.0


def _fault_after(sim: ManagedProcess, t0: float, can_log: Path) -> str:
    """The simulator's first watchdog-fault line stamped after ``t0`` (CLOCK_MONOTONIC); an
    earlier one (a stall before the kill) does not count. Fails with what the simulator said
    and the last STEERING_CMD frames the hub logged."""
    deadline = time.monotonic() + 10.0
    while time.monotonic() < deadline:
        try:
            line = sim.wait_for_line(
                "simulator-pc eps fault", max(0.01, deadline - time.monotonic())
            )
        except LaunchError:
            break
        if float(line.rsplit("(at ", 1)[1].split(" s)")[0]) >= t0:
            return line
    try:
        steering: object = [
            m.timestamp for m in can.LogReader(str(can_log)) if m.arbitration_id == STEERING_CMD_ID
        ]
    except Exception as exc:  # the hub is still writing it
        steering = [f"unreadable: {exc}"]
    pytest.fail(
        f"no watchdog fault after the kill; simulator said: {list(sim.lines)[-15:]}; "
        f"last STEERING_CMD log stamps: {steering[-3:] if isinstance(steering, list) else steering}"
    )


def test_killed_system_pc_goes_neutral_and_resumes_from_its_checkpoint(
    loop_factory: Callable[..., Loop],
) -> None:
    lp = loop_factory(mode="realtime")
    lp.start("converter-box")
    sim = lp.start("simulator-pc", ("--fps", "50"))
    system = lp.start(
        "system-pc", ("--checkpoint-every", "100", "--progress-every", "50", "--max-actions", "0")
    )
    system.wait_for_line("progress 350", 60.0)  # three checkpoints written by now
    system.kill()  # SIGKILL: no goodbye, no final checkpoint
    t_kill = time.monotonic()  # CLOCK_MONOTONIC, as the simulator's `at` stamps
    fault = _fault_after(sim, t_kill - 0.2, lp.cfg.run_dir / "can.log")
    # it is the watchdog that tripped: not before its 100 ms deadline, and soon after it (the
    # exact 100 ms is held with an injected clock in tests/simulator_pc/test_eps.py; the bound
    # here leaves room for a loaded two-core CI host's scheduling)
    ms = float(fault.split("for ")[1].split(" ms")[0])
    assert 95.0 <= ms <= 300.0, fault
    kb = lp.cfg.run_dir / "knowledge.db"
    before = load_knowledge(kb)
    assert before.counts.sum() >= 200
    again = lp.start("system-pc", ("--max-actions", "150", "--checkpoint-every", "100"))
    sim.wait_for_line("simulator-pc eps recovered", 30.0)
    assert again.wait(60.0) == 0
    summary = again.summary()
    assert summary is not None and summary["resumed_updates"] == int(before.counts.sum())
    after = load_knowledge(kb)
    n = before.n_states
    assert (
        after.counts[:n] >= before.counts
    ).all()  # nothing learned before the checkpoint is lost
    assert after.counts.sum() > before.counts.sum()


def test_system_pc_carries_on_when_the_simulator_restarts(
    loop_factory: Callable[..., Loop],
) -> None:
    lp = loop_factory()
    lp.start("converter-box")
    sim = lp.start("simulator-pc", ("--max-frames", "300"))
    system = lp.start("system-pc", ("--max-actions", "700", "--progress-every", "100"))
    assert sim.wait(60.0) == 0  # the first simulator ends after its 300 frames
    second = lp.start("simulator-pc")
    assert system.wait(90.0) == 0
    second.stop()
    summary = system.summary()
    assert summary is not None and summary["actions"] == 700
    assert summary["simulator_restarts_seen"] >= 1
    assert summary["neutral_commands_sent"] >= 1  # while no frames came


GARBAGE = """
import sys, can, numpy as np
rng = np.random.default_rng(3)
bus = can.Bus(interface="remote", channel=sys.argv[1])
print("garbage ready", flush=True)
for i in range(int(sys.argv[2])):
    ident = int(rng.choice([0x100, 0x100, 0x200, 0x7FF, int(rng.integers(0, 0x7FF))]))
    data = bytes(rng.integers(0, 256, int(rng.integers(0, 9))).tolist())
    bus.send(can.Message(arbitration_id=ident, data=data, is_extended_id=False))
bus.shutdown()
print("garbage done", flush=True)
"""


def test_corrupt_frames_and_garbage_can_are_counted_and_learning_continues(
    loop_factory: Callable[..., Loop],
) -> None:
    lp = loop_factory(corrupt_fraction=0.05)
    lp.start("converter-box")
    sim = lp.start("simulator-pc")
    system = lp.start("system-pc", ("--max-actions", "800"))
    hub = f"ws://127.0.0.1:{lp.cport}/"
    junk = ManagedProcess("garbage", [sys.executable, "-c", GARBAGE, hub, "2000"], log_dir=lp.logs)
    lp.procs.append(junk)
    junk.wait_for_line("garbage done", 60.0)
    assert system.wait(90.0) == 0
    sim.stop()
    s, m = system.summary(), sim.summary()
    assert s is not None and m is not None
    assert s["actions"] == 800  # learning went on
    assert s["video_corrupt"] > 0 and m["corrupted_frames_sent"] > 0
    assert m["eps_rejected_total"] > 0  # garbage STEERING_CMD frames rejected by the EPS checks
    assert sim.proc.returncode == 0


def test_recorded_wire_traffic_replays_deterministically(tmp_path: Path) -> None:
    rec = tmp_path / "wire.rlrec"
    summary = run_loop(
        LoopConfig(
            actions=300,
            run_dir=tmp_path / "run",
            rerun=False,
            extra_system_args=("--record", str(rec)),
        )
    )
    assert summary["actions"] == 300
    from system_pc.replay import replay

    a = replay(rec, seed=3)
    b = replay(rec, seed=3)
    c = replay(rec, seed=4)
    assert a["frames"] >= 300 and a["unusable_frames"] == 0 and a["truncated"] is False
    cut = tmp_path / "cut.rlrec"  # a recorder killed mid-record leaves a torn tail: reported
    cut.write_bytes(rec.read_bytes()[:-7])
    assert replay(cut, seed=3)["truncated"] is True
    assert a["actions_sha256"] == b["actions_sha256"]  # same seed, same knowledge: same actions
    assert a["actions_sha256"] != c["actions_sha256"]  # exploration draws differ with the seed
    # a replay never silently replaces a learned knowledge base
    kb = tmp_path / "run" / "knowledge.db"
    before = kb.read_bytes()
    from system_pc.rlsteer import main as rlsteer_main

    assert rlsteer_main(["replay", str(rec), "--save", str(kb), "--max-frames", "20"]) == 2
    assert kb.read_bytes() == before
    fresh = tmp_path / "replayed.db"
    assert rlsteer_main(["replay", str(rec), "--save", str(fresh), "--max-frames", "20"]) == 0
    assert load_knowledge(fresh).counts.sum() > 0
    assert (
        rlsteer_main(
            ["replay", str(rec), "--save", str(fresh), "--max-frames", "20", "--overwrite"]
        )
        == 0
    )
    # learning on from a base and saving it back is resuming it
    assert (
        rlsteer_main(
            ["replay", str(rec), "--knowledge", str(kb), "--save", str(kb), "--max-frames", "20"]
        )
        == 0
    )
    assert load_knowledge(kb).counts.sum() > 0
