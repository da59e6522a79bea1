"""``system-pc run``: the System-PC process.

A frame source (zenoh by default, ``v4l2:///dev/video0`` for a real framegrabber,
``file://...`` or ``replay://...``) -> perception -> situation -> agent -> STEERING_CMD on CAN.
The reward comes from the image (paper §4). Knowledge is checkpointed atomically every N
actions and on SIGINT/SIGTERM; a restarted System-PC resumes from its knowledge base.

While frames stop it keeps sending neutral steering (command 5) so the EPS sees a live but
neutral System-PC; when the Simulator-PC restarts (its frame numbers start again) it carries on.
VEHICLE_STATE frames tell it when the simulator started a new episode.

Prints ``system-pc ready`` once its source and bus are open, ``progress N`` lines while it
learns, and the summary at the end (``--json``: one JSON line, last on stdout).
"""

from __future__ import annotations

import argparse
import threading
import time
import tomllib
from collections import defaultdict, deque
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    from bridge.runlog.log import RunLog

from bridge.errors import FrameError
from common.config_fields import shown
from common.node import request_scheduling, run_node
from common.realtime import priority_arg
from system_pc.episodes import EpisodeTracker
from system_pc.errors import ConfigError, PerceptionInputError

NEUTRAL_COMMAND = 5


class BackgroundCheckpointer:
    """Checkpoints every N actions without stalling the steering loop.

    The snapshot is taken on the control thread (a consistent copy, a few ms), the atomic SQLite
    write (tens to hundreds of ms) runs on one worker thread; a checkpoint that comes due while
    the previous write is still running is deferred, never queued up. A stall of the control
    loop would trip the EPS watchdog (100 ms).
    """

    def __init__(self, path: Path, snapshot_fn: Any, every_actions: int) -> None:
        from system_pc.learning.checkpoint import Checkpointer

        self.snapshot_fn = snapshot_fn
        self.every_actions = max(1, int(every_actions))
        self._pending: Any = None
        self._writer = Checkpointer(path, lambda: self._pending, every_actions=self.every_actions)
        self._thread: threading.Thread | None = None
        self._since = 0
        self.error: BaseException | None = None
        self.saves = 0

    def _write(self) -> None:
        try:
            self._writer.checkpoint()
            self.saves += 1
        except BaseException as exc:  # reported at close; the previous checkpoint stays intact
            self.error = exc

    def step(self) -> None:
        self._since += 1
        if self._since < self.every_actions or (
            self._thread is not None and self._thread.is_alive()
        ):
            return
        self._since = 0
        self._pending = self.snapshot_fn()
        self._thread = threading.Thread(target=self._write, name="checkpoint", daemon=True)
        self._thread.start()

    def close(self) -> None:
        if self._thread is not None:
            self._thread.join()
        self._pending = self.snapshot_fn()
        self._write()
        if self.error is not None:
            raise self.error


STATE_WAIT_S = 0.02
"""Longest wait [s] for the VEHICLE_STATE of a frame that arrived before its state."""


def load_learner_config(
    path: str | Path | None,
    *,
    seed: int | None = None,
    alpha: float | None = None,
    gamma: float | None = None,
    epsilon: float | None = None,
) -> Any:
    """The `LearnerConfig` of a ``[learner]`` table in ``path`` (None: the defaults), with the
    command line's values on top (a ``seed`` given here wins over the file's; neither: 0).
    `ConfigError` naming the file or the command line for anything malformed."""
    from system_pc.learner import LearnerConfig

    table: dict[str, Any] = {}
    if path:
        try:
            learner_table = tomllib.loads(Path(path).read_text(encoding="utf-8")).get("learner", {})
        except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError) as exc:
            raise ConfigError(f"{path}: cannot read config: {exc}") from exc
        if not isinstance(learner_table, Mapping):
            raise ConfigError(f"{path}: learner: expected a table, got {shown(learner_table)}")
        table = dict(learner_table)
    overrides = {
        k: v for k, v in (("alpha", alpha), ("gamma", gamma), ("epsilon", epsilon)) if v is not None
    }
    agent_table = table.get("agent", {})
    if overrides and isinstance(agent_table, Mapping):  # a non-table is reported by from_mapping
        table["agent"] = {**dict(agent_table), **overrides}
    if seed is not None:
        table["seed"] = seed
    try:  # the command line's values alone first, so a bad one is not blamed on the file
        LearnerConfig.from_mapping(
            {"agent": overrides, **({"seed": seed} if seed is not None else {})}
        )
    except ValueError as exc:
        raise ConfigError(f"command line: {exc}") from exc
    try:
        return LearnerConfig.from_mapping(table)
    except ValueError as exc:
        raise ConfigError(f"{path or 'command line'}: {exc}") from exc


STATS_WINDOW = 20_000
"""Stage percentiles are over the last this many frames (memory stays bounded)."""


def _pct(values: Iterable[float], q: float) -> float | None:
    values = list(values)
    return round(float(np.percentile(values, q)), 4) if values else None


class SystemPc:
    def __init__(self, args: argparse.Namespace, can_config: Any, runlog: RunLog | None) -> None:
        self.args = args
        self.can_config = can_config
        self.runlog = runlog
        self.stop_requested = False
        self.actions = 0
        self.neutral_sent = 0
        self.frames_ok = 0
        self.corrupt = 0
        self.episodes = EpisodeTracker()  # episode starts, late states, simulator restarts
        self.unusable = 0
        self.resumed_updates = 0
        self.resumed_situations = 0
        # stage timings of the last STATS_WINDOW frames (bounded memory however long the run)
        self.stage_ms: dict[str, deque[float]] = defaultdict(lambda: deque(maxlen=STATS_WINDOW))
        self._reward_sum = 0.0
        self._reward_n = 0

    def request_stop(self, *_: Any) -> None:
        self.stop_requested = True

    def _open_learner(self) -> tuple[Any, Any]:
        from system_pc.learner import Learner
        from system_pc.learning.knowledge import load_knowledge

        a = self.args
        snapshot = None
        path = Path(a.knowledge) if a.knowledge else None
        if path is not None and path.exists():
            snapshot = load_knowledge(path)  # KnowledgeError for a damaged file: never overwritten
        config = load_learner_config(
            a.config, seed=a.seed, alpha=a.alpha, gamma=a.gamma, epsilon=a.epsilon
        )
        learner = Learner(
            config, np.random.default_rng(config.seed), snapshot=snapshot, learn=not a.no_learn
        )
        self.resumed_updates = int(snapshot.counts.sum()) if snapshot is not None else 0
        self.resumed_situations = snapshot.n_states if snapshot is not None else 0
        checkpointer = None
        if path is not None and not a.no_learn:
            checkpointer = BackgroundCheckpointer(
                path, learner.snapshot, every_actions=a.checkpoint_every
            )
        return learner, checkpointer

    def run(self) -> dict[str, Any]:
        from bridge.can_bus import opened_bus
        from bridge.can_codec import NodeState
        from bridge.sources.open import open_frame_source
        from bridge.steering_link import SteeringSender, VehicleStateReceiver
        from bridge.zenoh_config import ZenohConfig

        a = self.args
        learner, checkpointer = self._open_learner()
        zcfg = None
        if a.video == "zenoh":
            zcfg = ZenohConfig(connect=tuple(a.zenoh_connect), allow_remote=a.zenoh_allow_remote)
        t_start = time.monotonic()
        episodes = self.episodes
        last_status = 0.0
        with (
            open_frame_source(
                a.video, vehicle_id=a.vehicle_id, zenoh=zcfg, record=a.record, gray=True
            ) as source,
            opened_bus(self.can_config) as bus,  # one CAN connection for both directions
            SteeringSender(bus) as sender,
            VehicleStateReceiver(bus) as states,
        ):
            print(f"system-pc ready video={a.video} can={self.can_config.description}", flush=True)
            # from VEHICLE_STATE: the distance driven per frame helps perception
            speed_mps: float | None = None
            last_sim_time: float | None = None
            while not self.stop_requested and (a.max_actions <= 0 or self.actions < a.max_actions):
                try:
                    frame = source.read(timeout_s=a.frame_timeout_s)
                except FrameError:
                    self.corrupt += 1
                    continue
                # VEHICLE_STATE of a frame is sent before the frame, but it travels through the
                # hub and may arrive after it: wait (bounded) for the state of this very frame,
                # not just for any CAN frame, or an episode start would be missed and the
                # transition out of a departure learned as a continuation without its penalty
                t_state = time.perf_counter()
                deadline = t_state + STATE_WAIT_S
                while True:
                    have = frame is None or episodes.has_state_for(frame.header.seq)
                    remaining = deadline - time.perf_counter()
                    for st in states.poll(0.0 if have or remaining <= 0 else remaining):
                        episodes.on_state(st.frame_seq, st.episode_reset)
                        speed_mps = st.speed_mps
                    if have:
                        break
                    if remaining <= 0:
                        episodes.state_late()  # counted; the frame is taken as it is
                        break
                if frame is not None:
                    self.stage_ms["state_wait"].append((time.perf_counter() - t_state) * 1e3)
                episodes.take_frame(None if frame is None else frame.header.seq)

                now = time.monotonic()
                if now - last_status >= 0.5:
                    sender.send_status(NodeState.RUNNING)
                    last_status = now
                if frame is None:
                    # frames stopped: keep the EPS fed with neutral steering
                    last_seq = episodes.last_answered
                    sender.send(NEUTRAL_COMMAND, last_seq if last_seq is not None else 0)
                    self.neutral_sent += 1
                    continue
                seq = frame.header.seq
                if episodes.restarted(seq):  # the simulator restarted its numbering
                    learner.end_episode(None)
                t0 = time.perf_counter()
                try:
                    dt = None if last_sim_time is None else frame.header.sim_time_s - last_sim_time
                    travel = None
                    if speed_mps is not None and dt is not None and 0.0 < dt < 1.0:
                        travel = speed_mps * dt
                    last_sim_time = frame.header.sim_time_s
                    step = learner.step(
                        frame.image, episode_start=episodes.starts_episode, travel_m=travel
                    )
                except PerceptionInputError:
                    self.unusable += 1  # wrong size or channels: counted, steering stays neutral
                    sender.send(NEUTRAL_COMMAND, seq)
                    continue
                t_send = time.perf_counter()
                sender.send(step.action, seq)
                t1 = time.perf_counter()
                self.stage_ms["can_send"].append((t1 - t_send) * 1e3)
                if frame.recv_time_ns:
                    received_ms = (time.time_ns() - frame.recv_time_ns) / 1e6
                    self.stage_ms["received_to_command"].append(received_ms)
                episodes.answered(seq)
                self.actions += 1
                self.frames_ok += 1
                if step.reward is not None:
                    self._reward_sum += step.reward
                    self._reward_n += 1
                for k, v in step.timings_ms.items():
                    self.stage_ms[k].append(v)
                self.stage_ms["frame_to_command"].append((t1 - t0) * 1e3)
                if self.runlog is not None:
                    self._log(frame, step, learner)
                if checkpointer is not None:
                    checkpointer.step()
                if self.actions % a.progress_every == 0:
                    print(f"progress {self.actions}", flush=True)
            sender.send_status(NodeState.STOPPING)
            stats = source.stats
        if checkpointer is not None:
            checkpointer.close()  # waits for a save in flight, then saves the final state
        wall = time.monotonic() - t_start
        return self.summary(learner, wall, stats)

    def _log(self, frame: Any, step: Any, learner: Any) -> None:
        from bridge.runlog.entities import Entities

        rl = self.runlog
        assert rl is not None  # called only with a run log
        rl.set_frame(frame.header.seq, frame.header.sim_time_s)
        if frame.jpeg is not None and rl.jpeg(Entities.CAMERA_NOISY, frame.jpeg):
            marks_xy = step.marks_xy  # formed on request
            if marks_xy is not None:
                rl.marks(Entities.MARKS, marks_xy)
        rl.scalar(Entities.ACTION, float(step.action))
        rl.scalar(Entities.SITUATION, float(step.state))
        if step.reward is not None:
            rl.scalar(Entities.REWARD, step.reward)
        if step.tderr is not None:
            rl.scalar(Entities.TD_ERROR, step.tderr)
        if step.acsd is not None:
            rl.vector(Entities.ACSD, step.acsd)
        if step.neighbours:
            rl.neighbours(
                Entities.NEIGHBOURS,
                [i for i, _ in step.neighbours],
                [d for _, d in step.neighbours],
            )
        rl.scalars(step.timings_ms, prefix=Entities.LATENCY)
        rl.q_table(Entities.Q_TABLE, learner.agent.table.q, learner.agent.table.counts)
        if self.actions % 200 == 0:
            sm = learner.smoothness()
            if sm is not None:
                rl.scalar(Entities.SMOOTHNESS, sm)

    def summary(self, learner: Any, wall_s: float, stats: Any) -> dict[str, Any]:
        return {
            "node": "system-pc",
            "actions": self.actions,
            "wall_s": round(wall_s, 3),
            "actions_per_s": round(self.actions / wall_s, 1) if wall_s > 0 else None,
            "learn": not self.args.no_learn,
            "neutral_commands_sent": self.neutral_sent,
            "vehicle_states_late": self.episodes.states_late,
            "video_received": getattr(stats, "received", None),
            "video_dropped": getattr(stats, "dropped", None),
            "video_gaps": getattr(stats, "gaps", None),
            "video_corrupt": self.corrupt + int(getattr(stats, "corrupt", 0) or 0),
            "simulator_restarts_seen": self.episodes.restarts,
            "unusable_frames": self.unusable,
            "mean_reward": round(self._reward_sum / self._reward_n, 4) if self._reward_n else None,
            "situations": learner.agent.table.n_states,
            "smoothness": learner.smoothness(),
            "stage_ms_p50": {k: _pct(v, 50) for k, v in self.stage_ms.items()},
            "stage_ms_p99": {k: _pct(v, 99) for k, v in self.stage_ms.items()},
            "knowledge": self.args.knowledge,
            "resumed_updates": self.resumed_updates,
            "resumed_situations": self.resumed_situations,
            "q_updates": int(learner.agent.table.counts.sum()),
        }


def build_parser() -> argparse.ArgumentParser:
    from bridge.can_bus import add_can_arguments
    from bridge.runlog.config import RunLogConfig

    p = argparse.ArgumentParser(
        prog="system-pc", description="The System-PC: learns to steer from the camera picture."
    )
    p.add_argument("--debug", action="store_true", help="show tracebacks")
    sub = p.add_subparsers(dest="command", required=True)
    r = sub.add_parser("run", help="perception -> situation -> agent -> CAN, on a frame source")
    r.add_argument(
        "--config", help="TOML file with a [learner] table (agent, perception, reward, ...)"
    )
    r.add_argument(
        "--video",
        default="zenoh",
        help="zenoh (default), v4l2:///dev/videoN?width=..&fps=.., file://PATH, replay://PATH",
    )
    r.add_argument(
        "--zenoh-connect",
        action="append",
        default=None,
        help="zenoh endpoint of the Simulator-PC (repeatable), default tcp/127.0.0.1:7447",
    )
    r.add_argument(
        "--zenoh-allow-remote",
        action="store_true",
        help="allow non-loopback zenoh endpoints (two hosts)",
    )
    r.add_argument("--vehicle-id", default="ego")
    r.add_argument("--knowledge", help="knowledge base (SQLite) to resume from and checkpoint to")
    r.add_argument("--checkpoint-every", type=int, default=5000, help="checkpoint every N actions")
    r.add_argument(
        "--max-actions", type=int, default=0, help="stop after N actions (0 = until signalled)"
    )
    r.add_argument(
        "--no-learn", action="store_true", help="evaluate a learned knowledge base greedily"
    )
    r.add_argument("--alpha", type=float)
    r.add_argument("--gamma", type=float)
    r.add_argument("--epsilon", type=float)
    r.add_argument(
        "--seed", type=int, default=None, help="learner seed (default: the config file's, else 0)"
    )
    r.add_argument(
        "--progress-every", type=int, default=250, help="print 'progress N' every N actions"
    )
    r.add_argument(
        "--frame-timeout-s",
        type=float,
        default=0.04,
        help="wait this long for a frame before sending neutral",
    )
    r.add_argument(
        "--record",
        type=Path,
        help="record the arriving video (JPEG + headers) for `rlsteer replay`",
    )
    r.add_argument(
        "--rt-priority",
        type=priority_arg,
        default=0,
        metavar="PRIO",
        help="run under SCHED_FIFO at this priority (1..99; needs root or CAP_SYS_NICE), "
        "for real-time mode on a loaded host; 0 = default policy",
    )
    r.add_argument("--json", action="store_true", help="print a JSON summary as the last line")
    add_can_arguments(r)
    RunLogConfig.add_arguments(r)
    return p


def run_command(args: argparse.Namespace) -> int:
    from bridge.can_bus import config_from_args

    if args.zenoh_connect is None:
        args.zenoh_connect = ["tcp/127.0.0.1:7447"]
    can_config = config_from_args(args)
    request_scheduling(
        "system-pc", args.rt_priority
    )  # before any link opens: their threads inherit it
    from bridge.runlog.config import RunLogConfig
    from bridge.runlog.log import RunLog

    rcfg = RunLogConfig.from_args(args, role="system")
    runlog = RunLog(rcfg) if rcfg.active else None
    if runlog is not None:
        runlog.send_blueprint()
    return run_node(
        SystemPc(args, can_config, runlog),
        runlog,
        json_out=args.json,
        line=lambda s: (
            f"system-pc: {s['actions']} actions in {s['wall_s']} s "
            f"({s['actions_per_s']} actions/s), {s['situations']} situations, "
            f"{s['video_corrupt']} corrupt frames, Smoothness {s['smoothness']}"
        ),
    )
