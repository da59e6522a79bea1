"""``simulator-pc run``: the Simulator-PC process on the links.

Every frame: send its VEHICLE_STATE on CAN (known before the picture is rendered, so it
reaches the System-PC before the frame); render the camera picture, pass it through the analog
link model, JPEG-encode it with its header and publish it on the zenoh video channel; publish
the ground-truth telemetry; then apply the steering that came back over CAN through the EPS
(checks, clamp, rate limit, watchdog) and step the vehicle. One CAN connection carries both
directions (`bridge.can_bus.opened_bus`).

Modes (the wire contracts they rely on are in `bridge/frame.py`, the video header, and
`bridge/can_codec.py` with `bridge/rlsteer.dbc`, the CAN messages):

* ``lockstep``: frame N+1 is rendered only after the STEERING_CMD answering frame N arrived, or
  after ``lockstep_timeout_s`` (counted). The EPS runs on simulation time, so its watchdog
  trips after 100 ms of *simulated* driving without commands.
* ``realtime``: a fixed frame rate (25 fps PAL by default) on the wall clock; commands apply
  when they arrive; the EPS runs on the wall clock.

It prints ``simulator-pc ready`` once its zenoh listener and CAN bus are open, and a summary
(``--json``: one JSON line, last on stdout) when it stops: after ``--max-frames`` or on
SIGINT/SIGTERM.
"""

from __future__ import annotations

import argparse
import sys
import threading
import time
import tomllib
from collections import deque
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, ClassVar

import numpy as np

if TYPE_CHECKING:
    from bridge.runlog.log import RunLog

from common.config import Config, setting
from common.node import request_scheduling, run_node
from common.realtime import priority_arg
from simulator_pc.errors import ConfigError
from simulator_pc.road import BUILTIN_TRACKS, resolve_track
from simulator_pc.simulation import SimConfig, Simulation
from simulator_pc.vehicle import PRESETS, vehicle_preset

CAN_WAIT_S = 0.005
"""Real-time mode: the CAN thread's longest wait for a frame [s]; the EPS watchdog (100 ms)
is evaluated at least this often when no frame comes."""


def _is_noise_preset(name: str) -> bool:
    from bridge.noise.config import (
        PRESETS as NOISE_PRESETS,
    )  # the noise model only when a run needs it

    return name in NOISE_PRESETS


def _is_vehicle_id(vehicle_id: str) -> bool:
    from bridge.errors import LinkConfigError
    from bridge.keys import check_vehicle_id

    try:
        check_vehicle_id(vehicle_id)
    except LinkConfigError:
        return False
    return True


@dataclass(frozen=True)
class SimulatorPcConfig(Config):
    """Settings of the Simulator-PC process. Precedence: defaults < TOML [simulator] < CLI."""

    section: ClassVar[str] = "simulator"
    error: ClassVar[type[Exception]] = ConfigError

    track: str = setting(
        "gentle", test=bool, test_says="must name a built-in track or a track file"
    )
    vehicle: str = setting("compact", choices=tuple(PRESETS))
    mode: str = setting("lockstep", choices=("lockstep", "realtime"))
    fps: float = setting(25.0, ge=1.0, le=1000.0)
    """Frame rate in real-time mode [frames/s]; also sets the simulation step 1/fps [s]."""
    lockstep_timeout_s: float = setting(0.5, gt=0.0)
    noise: str = setting("svideo", test=_is_noise_preset, test_says="must name a noise preset")
    jpeg_quality: int = setting(85, ge=1, le=100)
    seed: int = setting(0, ge=0)
    random_start: bool = True
    width_px: int = setting(320, ge=32, le=768)
    height_px: int = setting(240, ge=24, le=576)
    color: str = setting("bgr", choices=("bgr", "gray"))
    max_frames: int = setting(0, ge=0)
    """Stop after this many frames (0 = run until signalled)."""
    vehicle_id: str = setting(
        "ego", test=_is_vehicle_id, test_says="must be 1-64 letters, digits, '_', '-' or '.'"
    )
    zenoh_listen: str = "tcp/127.0.0.1:7447"
    zenoh_allow_remote: bool = False
    watchdog_s: float = setting(0.1, gt=0.0)
    corrupt_fraction: float = setting(0.0, ge=0.0, le=1.0)
    """Fault injection: this fraction of frames is published with corrupted JPEG bytes."""
    status_period_s: float = setting(0.5, gt=0.0)

    def check(self) -> None:
        if 1.0 / self.fps >= self.watchdog_s:
            # one command per frame cannot keep a watchdog shorter than a frame fed (on
            # simulation time in lockstep, on the wall clock in real time): every frame would
            # trip it
            raise ConfigError(
                f"simulator.fps: at {self.fps:g} frames/s a frame lasts {1e3 / self.fps:.0f} ms,"
                f" not less than the EPS watchdog's {self.watchdog_s * 1e3:.0f} ms"
                " (simulator.watchdog_s): raise fps or watchdog_s"
            )

    @classmethod
    def load(cls, toml_path: str | None, overrides: dict[str, Any]) -> SimulatorPcConfig:
        """Defaults < the file's [simulator] table < command-line values (None = not given).

        A bad value is a `ConfigError` naming where it came from, the field and the problem.
        """
        layers: list[tuple[str, Mapping[str, Any] | None]] = []
        if toml_path:
            try:
                data = tomllib.loads(Path(toml_path).read_text(encoding="utf-8"))
            except (OSError, tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
                raise ConfigError(f"{toml_path}: cannot read config: {exc}") from exc
            layers.append((toml_path, data.get("simulator", {})))
        known = set(cls.known_fields())
        layers.append(("command line", {k: v for k, v in overrides.items() if k in known}))
        return cls.layered(layers)


_STAGES = (
    "state_send",
    "render",
    "noise",
    "encode",
    "publish",
    "log",
    "command_wait",
    "pace",
    "step",
)
"""The frame loop's steps, timed per frame: VEHICLE_STATE out on CAN, render, analog noise,
JPEG + header, video + telemetry publish, the rerun log, waiting for the command
(lockstep) or for the next tick (real time), and the EPS + vehicle step."""

STATS_WINDOW = 20_000
"""Latency and stage percentiles are over the last this many frames (memory stays bounded)."""


def _percentile(values: Iterable[float], q: float) -> float | None:
    values = list(values)
    return float(np.percentile(values, q)) if values else None


def _round4(value: float | None) -> float | None:
    return None if value is None else round(value, 4)


class SimulatorPc:
    """The process's state; `run()` is the frame loop."""

    def __init__(
        self, config: SimulatorPcConfig, can_config: Any, runlog: RunLog | None = None
    ) -> None:
        from bridge.noise.config import NoiseConfig
        from bridge.noise.link import AnalogLink
        from simulator_pc.camera_config import CameraConfig
        from simulator_pc.eps import Eps

        self.config = config
        self.can_config = can_config
        self.road = resolve_track(config.track)
        self.params = vehicle_preset(config.vehicle)
        cam = CameraConfig(width_px=config.width_px, height_px=config.height_px, color=config.color)
        self.sim = Simulation(
            self.road,
            self.params,
            cam,
            SimConfig(dt_s=1.0 / config.fps, random_start=config.random_start),
        )
        self.rng = np.random.default_rng(config.seed)
        self.sim.reset(np.random.default_rng(config.seed))
        self.link = AnalogLink(
            NoiseConfig.preset(config.noise), np.random.default_rng(config.seed + 1)
        )
        self._lockstep = config.mode == "lockstep"
        self._episode_time_base = 0.0
        clock = (
            (lambda: self.sim.sim_time_s + self._episode_time_base)
            if self._lockstep
            else time.monotonic
        )
        self.eps = Eps(
            self.params.max_steer_rad,
            self.params.steer_rate_limit_radps,
            config.watchdog_s,
            clock=clock,
        )
        self.runlog = runlog
        self.stop_requested = False
        self.frames = 0
        self.lockstep_timeouts = 0
        self.corrupted = 0
        self.episodes = 1
        self.laps = 0
        self.offroad_events = 0
        # timings of the last STATS_WINDOW frames: bounded memory however long the run
        self.latency_ms: deque[float] = deque(maxlen=STATS_WINDOW)
        self.stage_ms: dict[str, deque[float]] = {
            name: deque(maxlen=STATS_WINDOW) for name in _STAGES
        }
        """Per frame, the wall time [ms] of each step of the frame loop (`_STAGES`)."""
        self._abs_offset_sum = 0.0  # the mean |lateral offset| over every frame, kept as a sum
        self._abs_offset_n = 0
        self._episode_reset_flag = True
        self._map_logged = False
        self._eps_lock = threading.Lock()
        self._stop_event = threading.Event()
        self._published: tuple[int, float] = (-1, 0.0)
        self._last_command_wall: float | None = None
        self._faulted_seen = False
        self.watchdog_events: list[dict[str, Any]] = []
        self._rejects_logged = 0
        self._fault_logged = False

    def request_stop(self, *_: Any) -> None:
        self.stop_requested = True

    def run(self) -> dict[str, Any]:
        from bridge.can_bus import opened_bus
        from bridge.can_codec import NodeState, VehicleState
        from bridge.frame import encode_frame
        from bridge.steering_link import SteeringReceiver, VehicleStateSender
        from bridge.video import TelemetryPublisher, VideoPublisher
        from bridge.zenoh_config import ZenohConfig, open_session

        cfg = self.config
        zcfg = ZenohConfig(listen=(cfg.zenoh_listen,), allow_remote=cfg.zenoh_allow_remote)
        t_start = time.monotonic()
        with (
            open_session(zcfg) as session,
            opened_bus(self.can_config) as bus,  # one CAN connection for both directions
            SteeringReceiver(bus, self.eps) as receiver,
            VehicleStateSender(bus) as state_tx,
            VideoPublisher(session, cfg.vehicle_id) as video,
            TelemetryPublisher(session, cfg.vehicle_id) as telemetry,
        ):
            state_tx.send_status(NodeState.RUNNING, self.eps.stats)
            print(
                f"simulator-pc ready video=zenoh:{cfg.zenoh_listen} "
                f"can={self.can_config.description}",
                flush=True,
            )
            if self._lockstep:
                # lockstep starts with the System-PC listening: no frames wasted on nobody
                while not self.stop_requested and not video.wait_for_subscriber(0.2):
                    pass
            period = 1.0 / cfg.fps
            can_thread = None
            if not self._lockstep:
                # Like a real EPS, the watchdog runs on its own, whatever the video path does
                # (a zenoh publish may stall while a dead peer's link times out).
                can_thread = threading.Thread(
                    target=self._can_loop, args=(receiver,), name="can-eps", daemon=True
                )
                can_thread.start()
            next_tick = time.monotonic()
            last_status = time.monotonic()
            try:
                while not self.stop_requested and (
                    cfg.max_frames <= 0 or self.frames < cfg.max_frames
                ):
                    seq = self.frames
                    tel = self.sim.telemetry()
                    # VEHICLE_STATE for frame N goes out before frame N is even rendered (the state
                    # is already known): it crosses the hub while the picture is rendered, noised
                    # and encoded, so it is at the System-PC before the frame, which must know
                    # whether N starts a new episode when N arrives
                    ts = time.perf_counter()
                    with self._eps_lock:
                        eps_fault = self.eps.faulted
                    state_tx.send(
                        VehicleState(
                            speed_mps=tel.speed_mps,
                            steer_angle_rad=tel.steer_rad,
                            frame_seq=seq,
                            episode_reset=self._episode_reset_flag,
                            episode_done=False,
                            eps_fault=eps_fault,
                        )
                    )
                    self._episode_reset_flag = False
                    t0 = time.perf_counter()
                    image = self.sim.render()
                    t1 = time.perf_counter()
                    noisy, record = self.link.apply(image)
                    t2 = time.perf_counter()
                    jpeg, header = encode_frame(
                        noisy,
                        seq=seq,
                        sim_time_s=tel.sim_time_s,
                        noise=record,
                        quality=cfg.jpeg_quality,
                    )
                    if cfg.corrupt_fraction > 0 and self.rng.random() < cfg.corrupt_fraction:
                        jpeg = self._corrupt(jpeg)
                        self.corrupted += 1
                    t3 = time.perf_counter()
                    t_pub = time.monotonic()
                    video.publish(jpeg, header)
                    telemetry.publish({"seq": seq, **tel.as_dict()})
                    t4 = time.perf_counter()
                    if self.runlog is not None:
                        self._log(seq, jpeg, tel)
                    t5 = time.perf_counter()
                    if self._lockstep:
                        if receiver.wait_for_command(seq, cfg.lockstep_timeout_s):
                            self.latency_ms.append((time.monotonic() - t_pub) * 1e3)
                            self._last_command_wall = time.monotonic()
                        else:
                            self.lockstep_timeouts += 1
                        self._watch_fault()
                    else:
                        # the CAN thread feeds the EPS and its watchdog; this loop only keeps
                        # the rate
                        with self._eps_lock:
                            self._published = (seq, t_pub)
                        next_tick += period
                        remaining = next_tick - time.monotonic()
                        if remaining > 0:
                            self._stop_event.wait(remaining)
                        if (
                            time.monotonic() - next_tick > period
                        ):  # fell behind: do not try to catch up
                            next_tick = time.monotonic()
                    t6 = time.perf_counter()
                    lap_before = self.sim.lap
                    with self._eps_lock:
                        target = self.eps.target_steer_rad()
                    self.sim.step(target)
                    t7 = time.perf_counter()
                    st = self.stage_ms
                    st["state_send"].append((t0 - ts) * 1e3)
                    st["render"].append((t1 - t0) * 1e3)
                    st["noise"].append((t2 - t1) * 1e3)
                    st["encode"].append((t3 - t2) * 1e3)
                    st["publish"].append((t4 - t3) * 1e3)
                    st["log"].append((t5 - t4) * 1e3)
                    st["command_wait" if self._lockstep else "pace"].append((t6 - t5) * 1e3)
                    st["step"].append((t7 - t6) * 1e3)
                    self.frames += 1
                    self._abs_offset_sum += abs(self.sim.d_m)
                    self._abs_offset_n += 1
                    self.laps += self.sim.lap - lap_before
                    if self.sim.done:
                        self._new_episode()
                    if time.monotonic() - last_status >= cfg.status_period_s:
                        with self._eps_lock:
                            faulted, stats = self.eps.faulted, self.eps.stats
                        state_tx.send_status(
                            NodeState.DEGRADED if faulted else NodeState.RUNNING, stats
                        )
                        last_status = time.monotonic()
            finally:
                # the CAN thread stops before the bus it reads is shut down, however the loop ended
                self._stop_event.set()
                if can_thread is not None:
                    can_thread.join(timeout=2.0)
            state_tx.send_status(NodeState.STOPPING, self.eps.stats)
        wall = time.monotonic() - t_start
        return self.summary(wall)

    def _can_loop(self, receiver: Any) -> None:
        """Real-time mode: wait for STEERING_CMD, feed the EPS, watch its watchdog.

        The wait blocks on the bus (outside the EPS lock) and wakes the moment a frame
        arrives, so a command is applied without a polling delay; it returns at the latest
        after `CAN_WAIT_S`, so the watchdog is evaluated at least that often without traffic.
        """
        while not self._stop_event.is_set() and not self.stop_requested:
            try:
                frames = receiver.receive(CAN_WAIT_S)
                with self._eps_lock:
                    before = self.eps.last_frame_seq
                    accepted = receiver.feed(frames)
                    if accepted:
                        self._last_command_wall = time.monotonic()
                    seq, t_pub = self._published
                    if self.eps.last_frame_seq == seq and before != seq:
                        self.latency_ms.append((time.monotonic() - t_pub) * 1e3)
                    self._watch_fault()
            except Exception as exc:  # a lost bus: reported, the watchdog then steers neutral
                print(f"simulator-pc can error: {exc}", file=sys.stderr, flush=True)
                self._stop_event.wait(0.1)

    def _watch_fault(self) -> None:
        """Report watchdog trips and recoveries as they happen (stdout line + summary)."""
        faulted = self.eps.faulted
        if faulted and not self._faulted_seen:
            age_ms = (
                (time.monotonic() - self._last_command_wall) * 1e3
                if self._last_command_wall
                else None
            )
            self.watchdog_events.append(
                {
                    "frame": self.frames,
                    "since_last_command_ms": None if age_ms is None else round(age_ms, 1),
                }
            )
            what = (
                f"no valid steering command for {age_ms:.0f} ms, steering to neutral"
                if age_ms is not None
                else "steering to neutral"
            )
            # `at` is CLOCK_MONOTONIC, the same clock in every process of the host
            print(f"simulator-pc eps fault: {what} (at {time.monotonic():.3f} s)", flush=True)
        elif not faulted and self._faulted_seen:
            print("simulator-pc eps recovered: valid steering commands again", flush=True)
        self._faulted_seen = faulted

    def _corrupt(self, jpeg: bytes) -> bytes:
        buf = bytearray(jpeg)
        kind = int(self.rng.integers(3))
        if kind == 0:
            return bytes(buf[: max(4, len(buf) // 3)])  # truncated
        n = max(1, len(buf) // 50)
        idx = self.rng.integers(2, len(buf), n)
        for i in idx:
            buf[int(i)] = int(self.rng.integers(256))
        if kind == 2:
            buf[0:2] = b"\x00\x00"  # broken SOI marker
        return bytes(buf)

    def _new_episode(self) -> None:
        self.offroad_events += int(self.sim.offroad)
        self._episode_time_base += self.sim.sim_time_s
        self.sim.reset(self.rng)
        with self._eps_lock:
            # the new episode starts with the wheels straight; the watchdog keeps counting from
            # the last command, so a System-PC that died just before the reset is still reported
            self.eps.reset(keep_watchdog=True)
        self.episodes += 1
        self._episode_reset_flag = True

    def _log(self, seq: int, jpeg: bytes, tel: Any) -> None:
        from bridge.runlog.entities import Entities

        rl = self.runlog
        assert rl is not None  # called only with a run log
        if not self._map_logged:
            rl.road_map(
                Entities.ROAD, np.column_stack([self.road.x, self.road.y]), self.road.half_width_m
            )
            self._map_logged = True
        rl.set_frame(seq, tel.sim_time_s)
        rl.jpeg(Entities.CAMERA_NOISY, jpeg)
        rl.vehicle_pose(Entities.VEHICLE, tel.x_m, tel.y_m, tel.yaw_rad)
        rl.scalar(Entities.LATERAL_ERROR, tel.lateral_offset_m)
        rl.scalar(Entities.STEER, tel.steer_rad)
        with self._eps_lock:
            stats, faulted = self.eps.stats, self.eps.faulted
        rejected = stats.rejected_total
        if rejected != self._rejects_logged:
            rl.text(
                Entities.CAN_LOG,
                f"EPS rejected {rejected - self._rejects_logged} CAN frame(s): {stats.as_dict()}",
                "WARN",
            )
            self._rejects_logged = rejected
        if faulted != self._fault_logged:
            self._fault_logged = faulted
            rl.text(
                Entities.FAULTS,
                "EPS watchdog tripped: neutral steering" if self._fault_logged else "EPS recovered",
                "WARN",
            )

    def summary(self, wall_s: float) -> dict[str, Any]:
        eps = self.eps.stats
        return {
            "node": "simulator-pc",
            "mode": self.config.mode,
            "frames": self.frames,
            "wall_s": round(wall_s, 3),
            "frames_per_s": round(self.frames / wall_s, 1) if wall_s > 0 else None,
            "lockstep_timeouts": self.lockstep_timeouts,
            "corrupted_frames_sent": self.corrupted,
            "episodes": self.episodes,
            "offroad_events": self.offroad_events,
            "laps": self.laps,
            "mean_abs_lateral_offset_m": self._abs_offset_sum / self._abs_offset_n
            if self._abs_offset_n
            else None,
            "latency_frame_to_command_ms_p50": _percentile(self.latency_ms, 50),
            "latency_frame_to_command_ms_p99": _percentile(self.latency_ms, 99),
            "stage_ms_p50": {k: _round4(_percentile(v, 50)) for k, v in self.stage_ms.items() if v},
            "stage_ms_p99": {k: _round4(_percentile(v, 99)) for k, v in self.stage_ms.items() if v},
            "eps": eps.as_dict(),
            "eps_rejected_total": eps.rejected_total,
            "eps_faulted_at_end": self.eps.faulted,
            "watchdog_events": self.watchdog_events,
        }


def add_subparser(sub: Any) -> None:
    from bridge.can_bus import add_can_arguments
    from bridge.runlog.config import RunLogConfig

    p = sub.add_parser(
        "run", help="run the Simulator-PC on the links (zenoh video out, CAN steering in)"
    )
    p.add_argument("--config", help="TOML file with a [simulator] table (and [can])")
    p.add_argument("--track", help=f"built-in ({', '.join(BUILTIN_TRACKS)}) or a track file")
    p.add_argument("--vehicle", choices=sorted(PRESETS))
    p.add_argument("--mode", choices=["lockstep", "realtime"])
    p.add_argument("--fps", type=float)
    p.add_argument("--lockstep-timeout-s", type=float)
    p.add_argument("--noise", help="clean, svideo (default), camera-on-monitor, harsh")
    p.add_argument("--jpeg-quality", type=int)
    p.add_argument("--seed", type=int)
    p.add_argument(
        "--fixed-start",
        dest="random_start",
        action="store_false",
        default=None,
        help="start every episode at the track start (default: seeded random pose)",
    )
    p.add_argument("--width", dest="width_px", type=int)
    p.add_argument("--height", dest="height_px", type=int)
    p.add_argument("--max-frames", type=int)
    p.add_argument("--vehicle-id")
    p.add_argument("--zenoh-listen", help="zenoh endpoint to listen on, default tcp/127.0.0.1:7447")
    p.add_argument(
        "--zenoh-allow-remote",
        action="store_true",
        default=None,
        help="allow a non-loopback listen endpoint (two hosts)",
    )
    p.add_argument("--watchdog-s", type=float)
    p.add_argument(
        "--corrupt-fraction", type=float, help="fault injection: fraction of corrupted frames"
    )
    p.add_argument(
        "--rt-priority",
        type=priority_arg,
        default=0,
        metavar="PRIO",
        help="run under SCHED_FIFO at this priority (1..99; needs root or CAP_SYS_NICE), "
        "for real-time mode on a loaded host; 0 = default policy",
    )
    p.add_argument("--json", action="store_true", help="print a JSON summary as the last line")
    add_can_arguments(p)
    RunLogConfig.add_arguments(p)
    p.set_defaults(run=run_command)


def run_command(args: argparse.Namespace) -> int:
    from bridge.can_bus import config_from_args

    overrides = {k: v for k, v in vars(args).items()}
    config = SimulatorPcConfig.load(args.config, overrides)
    can_config = config_from_args(args)
    request_scheduling(
        "simulator-pc", args.rt_priority
    )  # before any link opens: their threads inherit it
    runlog = _open_runlog(args)
    return run_node(
        SimulatorPc(config, can_config, runlog),
        runlog,
        json_out=args.json,
        line=lambda s: (
            f"simulator-pc: {s['frames']} frames in {s['wall_s']} s ({s['mode']}), "
            f"{s['episodes']} episodes, {s['lockstep_timeouts']} lockstep timeouts, "
            f"{s['eps_rejected_total']} CAN frames rejected"
        ),
    )


def _open_runlog(args: argparse.Namespace) -> Any | None:
    from bridge.runlog.config import RunLogConfig
    from bridge.runlog.log import RunLog

    cfg = RunLogConfig.from_args(args, role="simulator")
    return RunLog(cfg) if cfg.active else None
