"""``rlsteer experiment NAME``: the paper's experiments (§6), in-process and faster than real time.

Each experiment closes the loop of the two PCs inside one process — the simulator renders the
camera picture (`simulator_pc.env.RoadEnv`), the analog link degrades it (`bridge.noise
.AnalogLink`), it goes through a JPEG round trip like the zenoh video, and the System-PC's
`Learner` turns it into a steering command — with no links, so it runs as fast as the CPU
allows. The learner sees only pictures: the simulator's ground truth (lateral offset, heading
error) is recorded beside every action for the figures and the findings, never given to it.

Experiments (defaults: full budgets; ``--quick`` runs CI-sized ones):

- ``lateral`` — task (a), Figs. 4-6: situations are lateral position classes R1 (left edge) ..
  R11 (right edge), reward = lateral deviation (`TASKS`, `TASK_REWARD`). The paper calls it
  converged when from every edge situation the best action leads to the centre. Also:
  Smoothness rises while major learning happens and falls as the system converges (Fig. 5).
- ``angle`` — task (b): learn the driving angle; the best action depends on the situation, so
  the maximum Q sits at a different action per state.
- ``alpha`` — α = 0.1 vs 0.5 on task (b), ~7,000 actions each (Figs. 7-8): 0.1 learns slower
  but more stable.
- ``epsilon`` — ε = 0.1 vs 1.0 (Fig. 9): with little exploration some actions are almost never
  tried.
- ``situations`` — granularity of the situations vs learning time: more situations, a more
  complex state space, longer tests needed.
- ``chain`` — Fig. 2 / eq. 8, delegated to `system_pc.learning.chain.main`.

``lateral`` and ``angle`` also check the learning targets of issue 6: after <= 20,000 (lateral)
and <= 50,000 (angle) actions the greedy policy (ε = 0) drives ``--eval-steps`` (2,000) steps
on its training track and on an unseen built-in track without leaving the road, with mean
|lateral offset| <= 0.3 m; the pure-pursuit baseline's figures stand beside them.

Training episodes start at a random pose (up to 2 m off the centreline) so the edge situations
are met, end when the vehicle leaves the road (the learner's lost-road penalty, as in the
two-PC loop) or after 1,500 actions (a time limit, no penalty). Evaluation drives start at the
track start with a non-learning learner (ε = 0, no new situations).

Every verdict is computed from numbers by a pure function of this module (`lateral_finding`,
`angle_finding`, `alpha_finding`, `epsilon_finding`, `situations_finding`,
`smoothness_rise_fall_finding`, `target_finding`), so it can be tested on hand-made tables.
Outputs in ``--out`` (default ``runs/experiments/NAME``): PNG figures, ``NAME.json`` and
``NAME.md``. Exit status: 0 when every finding was reproduced and every target met, 1 when not,
2 on bad arguments or errors.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys
import time
import traceback
from collections.abc import Callable, Iterator, Mapping, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from common.config_fields import positive_int_arg
from system_pc.errors import ConfigError, SystemPcError
from system_pc.learning.smoothness import DEFAULT_LAM, smoothness, spline_q

if TYPE_CHECKING:
    from system_pc.learner import Learner, LearnerConfig

EXPERIMENTS = ("lateral", "angle", "alpha", "epsilon", "situations", "chain")

#: Actions per learning run: (full, --quick). The paper's series: ~7,000 / ~30,000 / ~170,000.
BUDGETS: dict[str, tuple[int, int]] = {
    "lateral": (20_000, 500),
    "angle": (50_000, 500),
    "alpha": (7_000, 300),
    "epsilon": (10_000, 300),
    "situations": (10_000, 250),
}
#: Evaluation drive length (steps of 40 ms): (full, --quick).
EVAL_STEPS = (2_000, 120)
#: Learning targets of issue 6.
TARGET_MAX_ACTIONS = {"lateral": 20_000, "angle": 50_000}
TARGET_MEAN_ABS_OFFSET_M = 0.3
#: Unseen built-in track used to evaluate a policy learned on a given track.
UNSEEN_TRACK = {"gentle": "mixed", "mixed": "gentle", "twisty": "mixed"}
#: Granularities (number of situation classes per measured quantity) of ``situations``.
GRANULARITIES = (5, 11, 21)
GRANULARITIES_QUICK = (3, 5, 7)


# --------------------------------------------------------------------------------------------
# Settings


@dataclass(frozen=True)
class Settings:
    """Options shared by every experiment (units in the names; actions are per learning run)."""

    name: str
    actions: int
    seed: int = 0
    track: str = "gentle"
    eval_track: str = "mixed"
    vehicle: str = "compact"
    noise: str = "svideo"
    jpeg_quality: int = 85
    eval_steps: int = EVAL_STEPS[0]
    quick: bool = False
    out: Path = Path("runs/experiments")
    max_episode_actions: int = 1_500
    """Training episodes are truncated after this many actions (a time limit, no penalty)."""
    random_start: bool = True
    """Training episodes start at a random pose, so edge situations are met early."""
    start_offset_max_m: float = 2.0
    start_heading_max_rad: float = 0.1
    min_count: int = 3
    """Q-values updated fewer times are hidden in figures, Smoothness and greedy choices."""
    smoothness_lam: float = DEFAULT_LAM
    alpha: float | None = None
    gamma: float | None = None
    epsilon: float | None = None
    progress: bool = False

    @property
    def snapshot_every(self) -> int:
        """Actions between two recorded Q tables (about 200 per run)."""
        return max(10, self.actions // 200)


def _probability(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not 0.0 <= value <= 1.0:
        raise argparse.ArgumentTypeError(f"must be in [0, 1], got {value}")
    return value


DESCRIPTIONS = {
    "lateral": "task (a), Figs. 4-6: lateral position classes; edges steer to the centre",
    "angle": "task (b): driving angle x position; the best action depends on the situation",
    "alpha": "alpha 0.1 vs 0.5, Figs. 7-8: 0.1 learns slower but more stable",
    "epsilon": "epsilon 0.1 vs 1.0, Fig. 9: little exploration leaves actions untried",
    "situations": "granularity of the situations vs learning time",
    "chain": "Fig. 2 / eq. 8: delayed reward (options: rlsteer experiment chain --help)",
}


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="rlsteer experiment",
        description="Run one of the paper's experiments in-process (simulator + analog noise + "
        "JPEG + learner, no links) and write figures and a summary stating whether the "
        "paper's finding was reproduced.",
        epilog="experiments:\n" + "\n".join(f"  {k:<11} {v}" for k, v in DESCRIPTIONS.items())
        + "\n\nexit status: 0 reproduced (and targets met), 1 not, 2 bad arguments or errors",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("name", choices=EXPERIMENTS, help="which experiment")
    p.add_argument("--actions", type=positive_int_arg, help="actions per learning run (default: "
                   + ", ".join(f"{k} {v[0]}" for k, v in BUDGETS.items()) + ")")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--track", default="gentle", help="training track: built-in name or file")
    p.add_argument("--eval-track", help="unseen track for the evaluation (default: another "
                   "built-in track)")
    p.add_argument("--vehicle", default="compact", help="vehicle preset")
    p.add_argument("--noise", default="svideo", help="analog noise preset")
    p.add_argument("--jpeg-quality", type=int, default=85)
    p.add_argument("--eval-steps", type=positive_int_arg, help="steps of each evaluation drive "
                   f"(default {EVAL_STEPS[0]}, --quick {EVAL_STEPS[1]})")
    p.add_argument("--alpha", type=_probability, help="learning rate (not for 'alpha')")
    p.add_argument("--gamma", type=_probability, help="discount factor")
    p.add_argument("--epsilon", type=_probability, help="exploration (not for 'epsilon')")
    p.add_argument("--min-count", type=positive_int_arg, default=3,
                   help="hide Q-values updated fewer times (default 3)")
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
    from bridge.noise import NoiseConfig
    from simulator_pc.road import resolve_track
    from simulator_pc.vehicle import vehicle_preset

    resolve_track(settings.track)
    resolve_track(settings.eval_track)
    vehicle_preset(settings.vehicle)
    NoiseConfig.preset(settings.noise)
    if settings.out.exists() and not settings.out.is_dir():
        raise ConfigError(f"--out {settings.out} exists and is not a folder")


# --------------------------------------------------------------------------------------------
# Learner configuration per task


def learner_mapping(
    settings: Settings,
    task: str,
    *,
    agent: Mapping[str, Any] | None = None,
    granularity: int | None = None,
) -> dict[str, Any]:
    """The `LearnerConfig.from_mapping` table of one learning run of ``task``.

    ``task`` is ``"lateral"`` (situations = lateral position classes) or ``"angle"``
    (situations = driving angle x lateral position), see `TASKS`; both learn from the
    lateral-deviation reward the learner generates from the image (`TASK_REWARD`).
    Command-line ``--alpha/--gamma/--epsilon`` override the task's agent defaults; ``agent``
    overrides both (the parameter an experiment varies).
    """
    if task not in ("lateral", "angle"):
        raise ConfigError(f"unknown task {task!r}")
    table = _task_table(task, granularity)
    agent_table: dict[str, Any] = dict(table.get("agent", {}))
    for key in ("alpha", "gamma", "epsilon"):
        value = getattr(settings, key)
        if value is not None:
            agent_table[key] = value
    agent_table.update(agent or {})
    table["agent"] = agent_table
    table["seed"] = settings.seed
    return table


#: The reward of both tasks: the paper's lateral deviation from the middle of the road (§4),
#: linear in |d| and -1 from 1.5 m off the centreline (half a lane) outwards, no driving-angle
#: term. Measured on lateral (20,000 actions, gentle): the learner's default quadratic shape
#: over the 3 m half width (r = 0.88 still at 0.74 m) left the greedy policy holding 0.74 m
#: off the centre; with this shape it held 0.04 m (gentle) / 0.09 m (unseen mixed).
TASK_REWARD: dict[str, Any] = {"reward": {"exponent": 1.0, "scale_m": 1.5}, "heading_weight": 0.0}

#: Learner settings per task, on top of the `LearnerConfig` defaults (every ACSD field the
#: task relies on is spelled out: the learner's own default granularity is 7 x 7).
#:
#: lateral (task (a)): 11 lateral position classes R1 .. R11 and nothing else. The position is
#: the road centre's column where the camera sees it on its nearest scan row (3 m ahead of the
#: camera), i.e. the lateral position of the road as the picture shows it. The fitted offset at
#: the rear axle alone would not do: with it even a hand-made policy on the true offset cannot
#: damp the swing and leaves the road (it knows where the vehicle is, not where it goes).
#: angle (task (b)): the driving angle too — 7 lateral offset x 7 heading classes (the
#: learner's measured default), so the best command differs from situation to situation.
TASKS: dict[str, dict[str, Any]] = {
    "lateral": {
        "perception": {"acsd": {"lateral_bins": 1, "heading_bins": 1, "curvature_bins": 1,
                                "position_rows": 1, "position_bins": 11}},
        **TASK_REWARD,
    },
    "angle": {
        "perception": {"acsd": {"lateral_bins": 7, "lateral_range_m": 3.0, "heading_bins": 7,
                                "heading_range_rad": 0.1, "curvature_bins": 1,
                                "position_rows": 0}},
        **TASK_REWARD,
    },
}
#: The ACSD field a ``granularity`` sets, per task.
GRANULARITY_FIELD = {"lateral": "position_bins", "angle": "heading_bins"}


def _task_table(task: str, granularity: int | None) -> dict[str, Any]:
    """A deep copy of the task's learner table, ``granularity`` classes for its finest quantity."""
    table = json.loads(json.dumps(TASKS[task]))
    if granularity is not None:
        if granularity < 2:
            raise ConfigError(f"granularity must be >= 2 classes, got {granularity}")
        table["perception"]["acsd"][GRANULARITY_FIELD[task]] = int(granularity)
    return table


def make_learner(
    mapping: Mapping[str, Any],
    rng: np.random.Generator,
    *,
    snapshot: Any = None,
    learn: bool = True,
) -> Learner:
    from system_pc.learner import Learner, LearnerConfig

    config: LearnerConfig = LearnerConfig.from_mapping(dict(mapping))
    return Learner(config, rng, snapshot=snapshot, learn=learn)


# --------------------------------------------------------------------------------------------
# The in-process loop


@dataclass
class TrainingRecord:
    """What one learning run recorded: per action, per Q snapshot, per episode.

    Per action t (arrays of length n): the state s_t the learner matched, the action a_t it
    chose, the reward and TDerr it reported (NaN when none), whether perception found the road,
    its lateral offset estimate, and the simulator's ground truth at the moment the picture was
    taken (lateral offset d [m], heading error psi [rad]).
    """

    states: np.ndarray
    actions: np.ndarray
    rewards: np.ndarray
    tderr: np.ndarray
    road_found: np.ndarray
    d_est_m: np.ndarray
    d_true_m: np.ndarray
    psi_true_rad: np.ndarray
    snapshot_steps: np.ndarray
    q_snapshots: list[np.ndarray]
    count_snapshots: list[np.ndarray]
    smoothness_steps: np.ndarray
    smoothness_values: np.ndarray
    episode_lengths: list[int]
    offroad_episodes: int
    truncated_episodes: int
    wall_s: float
    stage_ms: dict[str, float]
    labels: list[str]
    order: np.ndarray
    """Situations in figure order (R1 .. R11, heading classes within; lost road last)."""
    n_actions: int = 11

    @property
    def n(self) -> int:
        return int(self.states.size)

    @property
    def q(self) -> np.ndarray:
        return self.q_snapshots[-1]

    @property
    def counts(self) -> np.ndarray:
        return self.count_snapshots[-1]

    @property
    def actions_per_s(self) -> float:
        return self.n / self.wall_s if self.wall_s > 0 else float("nan")

    @property
    def row_order(self) -> np.ndarray:
        """`order` when it covers the final table, else the identity."""
        n = self.q.shape[0]
        if self.order.shape == (n,) and np.array_equal(np.sort(self.order), np.arange(n)):
            return self.order
        return np.arange(n)

    def ordered(self, table: np.ndarray) -> np.ndarray:
        """Rows of a final-shape table in figure order."""
        return np.asarray(table)[self.row_order]


class ClosedLoop:
    """Simulator -> analog noise -> JPEG -> learner -> steering, in one process, no links.

    The same chain as the two-PC loop: the learner gets the degraded, JPEG-decoded picture and
    a flag on the first picture of an episode, exactly as the System-PC process gets them from
    its frame source and the simulator's VEHICLE_STATE frames.
    """

    def __init__(
        self,
        track: str,
        vehicle: str,
        noise: str,
        seed: int,
        *,
        jpeg_quality: int = 85,
        random_start: bool = False,
        start_offset_max_m: float = 2.0,
        start_heading_max_rad: float = 0.1,
        camera: Mapping[str, Any] | None = None,
    ) -> None:
        from bridge.noise import AnalogLink, NoiseConfig
        from simulator_pc.env import RoadEnv
        from simulator_pc.simulation import SimConfig

        sim = SimConfig(
            random_start=random_start,
            start_offset_max_m=start_offset_max_m,
            start_heading_max_rad=start_heading_max_rad,
        )
        self.env = RoadEnv(track=track, vehicle=vehicle, camera=dict(camera or {}), sim=sim)
        self.link = AnalogLink(NoiseConfig.preset(noise), np.random.default_rng([seed, 1]))
        self.jpeg_quality = int(jpeg_quality)
        self.seed = int(seed)
        self._episodes = 0
        self.obs: np.ndarray | None = None
        self.info: dict[str, Any] = {}

    @property
    def half_width_m(self) -> float:
        return float(self.env.sim.road.half_width_m)

    def reset(self) -> None:
        seed = self.seed * 1_000_003 + self._episodes
        self._episodes += 1
        self.obs, self.info = self.env.reset(seed=seed)
        self.link.reset()

    def picture(self) -> np.ndarray:
        """The current camera picture as the System-PC receives it (noise + JPEG round trip)."""
        from bridge.frame import decode_jpeg, encode_jpeg

        assert self.obs is not None, "reset() first"
        noisy, _record = self.link.apply(self.obs)
        channels = 1 if noisy.ndim == 2 else 3
        return decode_jpeg(encode_jpeg(noisy, self.jpeg_quality), channels)

    def step(self, action: int) -> bool:
        """Apply a steering command for one 40 ms step; True when the episode ended."""
        self.obs, _reward, terminated, truncated, self.info = self.env.step(int(action))
        return bool(terminated or truncated)

    @property
    def offroad(self) -> bool:
        return bool(self.info.get("offroad", False))


ProgressFn = Callable[[int], None]


def truncate_episode(learner: Learner) -> None:
    """End an episode on a time limit: forget the pending (s, a) WITHOUT the lost-road penalty.

    `Learner.end_episode` always closes with a terminal reward (the penalty by default), right
    for leaving the road but wrong for a time limit, where the vehicle was still fine: the
    value must keep bootstrapping. So the agent drops the pending transition and perception
    forgets the previous frame (the picture jumps to the new start).
    """
    learner.agent.truncate_episode()
    learner.perception.reset()


def situation_labels(learner: Learner) -> list[str]:
    """Readable, unique labels from the situation prototypes (bin coordinates).

    R1 .. Rn: lateral position, R1 = the paper's left road edge (the vehicle far left of the
    centreline) — from the fitted offset (``lateral``) or, for the look-ahead position
    (``position0``), from the centre mark's column: seen far RIGHT in the image = vehicle left.
    H1 = pointing most to the left, C1 = road bending most to the left, P<i>.<k> = centre mark
    column on further scan rows. ``lost``: the road was not found.
    """
    acsd = learner.config.perception.acsd
    dims = acsd.dims
    labels = []
    for vec in learner.situations.vectors:
        if "lost" in dims and vec[dims.index("lost")] > 0:
            labels.append("lost")
            continue
        parts = []
        for d, v in zip(dims, vec, strict=False):
            b = int(math.floor(v))
            if d == "lost":
                continue
            if d == "lateral":
                parts.append(f"R{b + 1}")
            elif d == "position0":
                parts.append(f"R{acsd.position_bins - b}")
            elif d == "heading":
                parts.append(f"H{b + 1}")
            elif d == "curvature":
                parts.append(f"C{b + 1}")
            else:
                parts.append(f"P{d[len('position'):]}.{b + 1}")
        labels.append(" ".join(parts))
    return labels


def situation_order(learner: Learner) -> np.ndarray:
    """Row order for figures: R1 .. Rn (then heading, curvature, ...), the lost road last."""
    acsd = learner.config.perception.acsd
    dims = acsd.dims
    vecs = np.asarray(learner.situations.vectors, dtype=np.float64)
    if vecs.size == 0:
        return np.zeros(0, np.int64)
    keys = []
    for i, d in enumerate(dims):
        col = np.floor(vecs[:, i])
        keys.append(-col if d == "position0" else col)  # position0: R1 = highest bin
    lost = keys.pop(dims.index("lost")) if "lost" in dims else np.zeros(len(vecs))
    # np.lexsort: the LAST key is the primary one
    return np.lexsort([*keys[::-1], lost]).astype(np.int64)


def train(
    learner: Learner,
    loop: ClosedLoop,
    n_actions: int,
    *,
    snapshot_every: int,
    min_count: int,
    lam: float = DEFAULT_LAM,
    max_episode_actions: int = 1_500,
    progress: ProgressFn | None = None,
) -> TrainingRecord:
    """Let ``learner`` drive ``n_actions`` actions in ``loop``, learning, and record everything.

    An episode ends when the vehicle leaves the road (the simulator resets it; the learner
    sees ``episode_start`` on the next picture, as in the two-PC loop, and ends the last
    transition with its lost-road penalty) or after ``max_episode_actions`` (a time limit,
    `truncate_episode`: no penalty, no update).
    """
    n = int(n_actions)
    states = np.zeros(n, np.int64)
    actions = np.zeros(n, np.int64)
    rewards = np.full(n, np.nan)
    tderr = np.full(n, np.nan)
    found = np.zeros(n, bool)
    d_est = np.full(n, np.nan)
    d_true = np.zeros(n)
    psi_true = np.zeros(n)
    snap_steps: list[int] = []
    q_snaps: list[np.ndarray] = []
    c_snaps: list[np.ndarray] = []
    sm_steps: list[int] = []
    sm_values: list[float] = []
    stage: dict[str, float] = {}
    episode_lengths: list[int] = []
    offroad = truncated = 0

    def snapshot(t: int) -> None:
        q = np.array(learner.agent.table.q, dtype=np.float64)
        c = np.array(learner.agent.table.counts, dtype=np.int64)
        snap_steps.append(t)
        q_snaps.append(q)
        c_snaps.append(c)
        sm_steps.append(t)
        sm_values.append(smoothness(q, c, lam, min_count) if q.size else 0.0)

    loop.reset()
    episode_start = True
    in_episode = 0
    t0 = time.perf_counter()
    for t in range(n):
        image = loop.picture()
        d_true[t] = float(loop.info["lateral_offset_m"])
        psi_true[t] = float(loop.info["heading_error_rad"])
        step = learner.step(image, episode_start=episode_start)
        states[t] = step.state
        actions[t] = step.action
        if step.reward is not None:
            rewards[t] = step.reward
        if step.tderr is not None:
            tderr[t] = step.tderr
        found[t] = step.road_found
        d_est[t] = step.lateral_offset_est_m
        for key, ms in step.timings_ms.items():
            stage[key] = stage.get(key, 0.0) + float(ms)
        done = loop.step(step.action)
        in_episode += 1
        episode_start = False
        if done or in_episode >= max_episode_actions:
            if done and loop.offroad:
                # the next picture comes with episode_start: the learner closes the last
                # transition with its lost-road penalty (a terminal update), as in the loop
                offroad += 1
            else:
                truncated += 1
                truncate_episode(learner)
            episode_lengths.append(in_episode)
            in_episode = 0
            loop.reset()
            episode_start = True
        if (t + 1) % snapshot_every == 0:
            snapshot(t + 1)
        if progress is not None:
            progress(t + 1)
    wall = time.perf_counter() - t0
    if not snap_steps or snap_steps[-1] != n:
        snapshot(n)
    if in_episode:
        episode_lengths.append(in_episode)
    return TrainingRecord(
        states=states,
        actions=actions,
        rewards=rewards,
        tderr=tderr,
        road_found=found,
        d_est_m=d_est,
        d_true_m=d_true,
        psi_true_rad=psi_true,
        snapshot_steps=np.array(snap_steps, np.int64),
        q_snapshots=q_snaps,
        count_snapshots=c_snaps,
        smoothness_steps=np.array(sm_steps, np.int64),
        smoothness_values=np.array(sm_values, np.float64),
        episode_lengths=episode_lengths,
        offroad_episodes=offroad,
        truncated_episodes=truncated,
        wall_s=wall,
        stage_ms={k: v / max(n, 1) for k, v in stage.items()},
        labels=situation_labels(learner),
        order=situation_order(learner),
        n_actions=int(learner.agent.table.n_actions),
    )


# --------------------------------------------------------------------------------------------
# Evaluation drives


@dataclass(frozen=True)
class DriveResult:
    """One evaluation drive from the track start: who drove, where, and how well."""

    driver: str
    track: str
    steps_requested: int
    steps_driven: int
    left_road: bool
    mean_abs_offset_m: float
    max_abs_offset_m: float
    rms_offset_m: float
    offsets_m: list[float] = field(repr=False, default_factory=list)

    @property
    def passed(self) -> bool:
        return (
            not self.left_road
            and self.steps_driven >= self.steps_requested
            and self.mean_abs_offset_m <= TARGET_MEAN_ABS_OFFSET_M
        )

    def to_json(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        d.pop("offsets_m")
        d["passed"] = self.passed
        return d


def _drive_result(driver: str, track: str, steps: int, offsets: list[float], left: bool) -> DriveResult:
    a = np.abs(np.asarray(offsets, dtype=np.float64))
    return DriveResult(
        driver=driver,
        track=track,
        steps_requested=int(steps),
        steps_driven=len(offsets),
        left_road=bool(left),
        mean_abs_offset_m=float(a.mean()) if a.size else float("nan"),
        max_abs_offset_m=float(a.max()) if a.size else float("nan"),
        rms_offset_m=float(np.sqrt(np.mean(a * a))) if a.size else float("nan"),
        offsets_m=[float(x) for x in offsets],
    )


def drive_greedy(
    learner: Learner, loop: ClosedLoop, steps: int, *, driver: str = "learned (greedy)"
) -> DriveResult:
    """Drive ``steps`` steps from the track start with a non-learning (ε = 0) learner.

    The drive stops when the vehicle leaves the road; offsets are the ground truth after each
    step.
    """
    loop.reset()
    offsets: list[float] = []
    episode_start = True
    left = False
    for _ in range(int(steps)):
        step = learner.step(loop.picture(), episode_start=episode_start)
        episode_start = False
        done = loop.step(step.action)
        offsets.append(float(loop.info["lateral_offset_m"]))
        if done:
            left = loop.offroad
            break
    return _drive_result(driver, _track_name(loop), steps, offsets, left)


def drive_baseline(loop: ClosedLoop, steps: int, *, discrete: bool = True) -> DriveResult:
    """The model-based reference: pure pursuit on the ground truth, with the same 11 commands."""
    from simulator_pc.baseline import PurePursuit

    pp = PurePursuit()
    sim = loop.env.sim
    loop.reset()
    offsets: list[float] = []
    left = False
    for _ in range(int(steps)):
        params = sim.vehicle.params
        if discrete:
            done = loop.step(pp.command(sim.road, params, sim.vehicle.state, sim.s_m))
        else:
            sim.step(pp.steer_rad(sim.road, params, sim.vehicle.state, sim.s_m))
            loop.info = sim.telemetry().as_dict()
            done = sim.done
        offsets.append(float(loop.info["lateral_offset_m"]))
        if done:
            left = loop.offroad
            break
    name = "pure pursuit (11 commands)" if discrete else "pure pursuit (continuous)"
    return _drive_result(name, _track_name(loop), steps, offsets, left)


def _track_name(loop: ClosedLoop) -> str:
    return str(getattr(loop.env.sim.road, "name", "") or "track")


# --------------------------------------------------------------------------------------------
# Findings: pure functions of numbers


@dataclass(frozen=True)
class Finding:
    """One claim of the paper, the numbers measured for it, and whether they reproduce it."""

    key: str
    claim: str
    criterion: str
    reproduced: bool
    numbers: dict[str, Any]
    kind: str = "paper"
    """``"paper"``: a finding of the paper; ``"target"``: a learning target of issue 6."""

    def to_json(self) -> dict[str, Any]:
        return {
            "key": self.key,
            "kind": self.kind,
            "claim": self.claim,
            "criterion": self.criterion,
            "reproduced": bool(self.reproduced),
            "numbers": _jsonable(self.numbers),
        }


def _jsonable(obj: Any) -> Any:
    if isinstance(obj, Mapping):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return _jsonable(obj.tolist())
    if isinstance(obj, np.integer | np.bool_):
        return obj.item()
    if isinstance(obj, float | np.floating):
        f = float(obj)
        return round(f, 6) if math.isfinite(f) else None
    return obj


def steering_u(actions: np.ndarray | int, n_actions: int = 11) -> np.ndarray:
    """Normalised steering request of a command: ``u = 1 - 2 a / (n - 1)`` (+1 = full left)."""
    return 1.0 - 2.0 * np.asarray(actions, dtype=np.float64) / (n_actions - 1)


def greedy_actions(q: np.ndarray, counts: np.ndarray, min_count: int) -> np.ndarray:
    """Best action per situation among values updated >= ``min_count`` times; -1 if none."""
    q = np.asarray(q, dtype=np.float64)
    vis = np.asarray(counts) >= min_count
    masked = np.where(vis, q, -np.inf)
    best = np.argmax(masked, axis=1) if q.size else np.zeros(0, np.int64)
    return np.where(vis.any(axis=1), best, -1).astype(np.int64)


def situation_truth(
    states: np.ndarray, d_m: np.ndarray, psi_rad: np.ndarray, n_states: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per situation: visits, mean ground-truth lateral offset [m], mean heading error [rad].

    The learner never sees these; they tell the analysis where each situation really is.
    """
    s = np.asarray(states, dtype=np.int64)
    visits = np.bincount(s, minlength=n_states)[:n_states].astype(np.int64)
    with np.errstate(invalid="ignore", divide="ignore"):
        mean_d = np.bincount(s, weights=d_m, minlength=n_states)[:n_states] / visits
        mean_psi = np.bincount(s, weights=psi_rad, minlength=n_states)[:n_states] / visits
    return visits, mean_d, mean_psi


def lateral_finding(
    q: np.ndarray,
    counts: np.ndarray,
    mean_d_m: np.ndarray,
    visits: np.ndarray,
    half_width_m: float,
    *,
    min_count: int = 3,
    min_visits: int = 20,
    edge_fraction: float = 0.4,
    labels: Sequence[str] | None = None,
    eligible: np.ndarray | None = None,
) -> Finding:
    """Task (a): from every edge situation the best action leads to the centre (Figs. 4-5).

    Edge situations: position classes (``eligible``, default all; the lost-road situation is
    none) visited >= ``min_visits`` times, mean |d| >= ``edge_fraction`` of the half width. "Leads to the centre": the greedy command steers towards the centreline, i.e. right
    (u < 0) when the vehicle is left of it (d > 0) and left when it is right. Reproduced when
    there is at least one edge situation on each side and all of them steer to the centre.
    """
    n_actions = np.asarray(q).shape[1] if np.ndim(q) == 2 else 11
    best = greedy_actions(q, counts, min_count)
    mean_d = np.asarray(mean_d_m, dtype=np.float64)
    v = np.asarray(visits)
    ok = np.ones(v.shape, bool) if eligible is None else np.asarray(eligible, bool)
    edge = ok & (v >= min_visits) & np.isfinite(mean_d) & (np.abs(mean_d) >= edge_fraction * half_width_m)
    rows: list[dict[str, Any]] = []
    ok_all = True
    n_ok = 0
    for s in (int(i) for i in np.flatnonzero(edge)):
        a = int(best[s])
        u = float(steering_u(a, n_actions)) if a >= 0 else float("nan")
        to_centre = a >= 0 and u * float(mean_d[s]) < 0
        ok_all &= bool(to_centre)
        n_ok += int(to_centre)
        name = labels[s] if labels is not None and s < len(labels) else str(s)
        rows.append({"situation": name, "mean_d_m": float(mean_d[s]), "visits": int(v[s]),
                     "greedy_action": a, "steers_to_centre": bool(to_centre)})
    left = int(np.sum(edge & (mean_d > 0)))
    right = int(np.sum(edge & (mean_d < 0)))
    return Finding(
        key="edges_steer_to_centre",
        claim="converged: from every edge situation the best action leads to the centre",
        criterion=f"edge situations (>= {min_visits} visits, |mean d| >= {edge_fraction:g} x "
        f"half width) on both sides, and every greedy action steers towards the centreline",
        reproduced=bool(left >= 1 and right >= 1 and ok_all),
        numbers={"edge_situations_left": left, "edge_situations_right": right,
                 "edge_situations_steering_to_centre": n_ok, "edge_situations": len(rows),
                 "per_situation": rows},
    )


def smoothness_rise_fall_finding(
    steps: np.ndarray, values: np.ndarray, *, min_drop: float = 0.2, tail_fraction: float = 0.2
) -> Finding:
    """Fig. 5: Smoothness rises while major learning happens and falls as the system converges.

    Reproduced when the peak lies before the final ``tail_fraction`` of the run and the final
    value is at least ``min_drop`` (relative) below the peak.
    """
    x = np.asarray(steps, dtype=np.float64)
    y = np.asarray(values, dtype=np.float64)
    ok = np.isfinite(y)
    x, y = x[ok], y[ok]
    if y.size < 3 or not np.any(y > 0):
        return Finding("smoothness_rise_fall", "Smoothness rises, then falls as Q converges",
                       "not enough Smoothness samples", False, {"samples": int(y.size)})
    i = int(np.argmax(y))
    peak, final = float(y[i]), float(y[-1])
    drop = (peak - final) / peak if peak > 0 else 0.0
    cut = x[0] + (1.0 - tail_fraction) * (x[-1] - x[0])
    rose = peak > float(y[0])
    reproduced = bool(rose and x[i] <= cut and drop >= min_drop)
    return Finding(
        key="smoothness_rise_fall",
        claim="Smoothness rises while major learning happens and falls as the system converges",
        criterion=f"peak before the last {tail_fraction:.0%} of the run and final value >= "
        f"{min_drop:.0%} below the peak",
        reproduced=reproduced,
        numbers={"peak": peak, "peak_at_action": int(x[i]), "final": final,
                 "first": float(y[0]), "relative_drop": drop, "run_actions": int(x[-1])},
    )


def _spearman(a: np.ndarray, b: np.ndarray) -> float:
    from scipy.stats import spearmanr

    if a.size < 3 or np.all(a == a[0]) or np.all(b == b[0]):
        return float("nan")
    return float(spearmanr(a, b).statistic)


#: Distance ahead [m] at which `angle_finding` judges where a situation's vehicle is heading.
RESTORING_LOOKAHEAD_M = 10.0


def angle_finding(
    q: np.ndarray,
    counts: np.ndarray,
    mean_psi_rad: np.ndarray,
    mean_d_m: np.ndarray,
    visits: np.ndarray,
    *,
    min_count: int = 3,
    min_visits: int = 20,
    min_distinct: int = 3,
    min_rho: float = 0.3,
    lookahead_m: float = RESTORING_LOOKAHEAD_M,
    eligible: np.ndarray | None = None,
) -> Finding:
    """Task (b): the best action depends on the situation (max Q at a different action per state).

    Over situations (``eligible``, default all; the lost road is none) visited >= ``min_visits``
    times: the greedy actions take at least
    ``min_distinct`` different values, and they are no arbitrary pattern but steer back: the
    Spearman correlation of the greedy steering request u with the restoring direction
    ``-(psi + d / lookahead_m)`` (where the vehicle would be ``lookahead_m`` ahead, negated) is
    >= ``min_rho``. The correlations with heading and offset alone are reported beside it.
    """
    n_actions = np.asarray(q).shape[1] if np.ndim(q) == 2 else 11
    best = greedy_actions(q, counts, min_count)
    v = np.asarray(visits)
    psi_all = np.asarray(mean_psi_rad, dtype=np.float64)
    d_all = np.asarray(mean_d_m, dtype=np.float64)
    ok = np.ones(v.shape, bool) if eligible is None else np.asarray(eligible, bool)
    use = ok & (v >= min_visits) & (best >= 0) & np.isfinite(psi_all) & np.isfinite(d_all)
    a = best[use]
    u = steering_u(a, n_actions)
    psi, d = psi_all[use], d_all[use]
    restoring = -(psi + d / lookahead_m)
    distinct = int(np.unique(a).size)
    rho = _spearman(u, restoring)
    reproduced = bool(distinct >= min_distinct and math.isfinite(rho) and rho >= min_rho)
    return Finding(
        key="best_action_depends_on_situation",
        claim="the best action depends on the situation: the maximum Q sits at a different "
        "action per state",
        criterion=f">= {min_distinct} distinct greedy actions over situations with >= "
        f"{min_visits} visits, and Spearman(u_greedy, -(heading error + offset / "
        f"{lookahead_m:g} m)) >= {min_rho}",
        reproduced=reproduced,
        numbers={"situations_used": int(use.sum()), "distinct_greedy_actions": distinct,
                 "greedy_action_histogram": np.bincount(a, minlength=n_actions).tolist()
                 if a.size else [0] * n_actions,
                 "spearman_u_vs_restoring_direction": rho,
                 "spearman_u_vs_heading_error": _spearman(u, psi),
                 "spearman_u_vs_lateral_offset": _spearman(u, d)},
    )


def q_magnitude(q_snapshots: Sequence[np.ndarray], n_states: int, initial_q: float = 0.0) -> np.ndarray:
    """Mean |Q - initial| over a fixed (final) table shape; rows not yet created count as 0."""
    out = []
    for q in q_snapshots:
        n = min(q.shape[0], n_states)
        total = float(np.abs(q[:n] - initial_q).sum()) if n else 0.0
        out.append(total / max(n_states * (q.shape[1] if q.ndim == 2 else 1), 1))
    return np.array(out, dtype=np.float64)


def half_time(steps: np.ndarray, magnitude: np.ndarray, fraction: float = 0.5) -> int | None:
    """First step at which ``magnitude`` reaches ``fraction`` of its final value (learning speed)."""
    m = np.asarray(magnitude, dtype=np.float64)
    if m.size == 0 or not math.isfinite(m[-1]) or m[-1] <= 0:
        return None
    idx = np.flatnonzero(m >= fraction * m[-1])
    return int(np.asarray(steps)[idx[0]]) if idx.size else None


def q_change_rms(
    q_snapshots: Sequence[np.ndarray], last_fraction: float = 0.3
) -> float:
    """RMS change of the Q-values between consecutive snapshots over the last part of a run.

    Only rows present in both snapshots are compared. Low = stable learning.
    """
    n = len(q_snapshots)
    start = max(1, int(math.floor(n * (1.0 - last_fraction))))
    sq, cnt = 0.0, 0
    for i in range(start, n):
        a, b = q_snapshots[i - 1], q_snapshots[i]
        rows = min(a.shape[0], b.shape[0])
        if rows == 0:
            continue
        diff = b[:rows] - a[:rows]
        sq += float(np.sum(diff * diff))
        cnt += diff.size
    return math.sqrt(sq / cnt) if cnt else float("nan")


def policy_flip_rate(
    q_snapshots: Sequence[np.ndarray],
    count_snapshots: Sequence[np.ndarray],
    min_count: int,
    last_fraction: float = 0.3,
) -> float:
    """Mean fraction of situations whose greedy action changes between consecutive snapshots."""
    n = len(q_snapshots)
    start = max(1, int(math.floor(n * (1.0 - last_fraction))))
    rates = []
    for i in range(start, n):
        a = greedy_actions(q_snapshots[i - 1], count_snapshots[i - 1], min_count)
        b = greedy_actions(q_snapshots[i], count_snapshots[i], min_count)
        rows = min(a.size, b.size)
        both = (a[:rows] >= 0) & (b[:rows] >= 0)
        if both.any():
            rates.append(float(np.mean(a[:rows][both] != b[:rows][both])))
    return float(np.mean(rates)) if rates else float("nan")


def tail_cv(values: np.ndarray, last_fraction: float = 0.3) -> float:
    """Coefficient of variation (std / mean) of the last part of a series (e.g. Smoothness)."""
    y = np.asarray(values, dtype=np.float64)
    y = y[np.isfinite(y)]
    tail = y[int(math.floor(y.size * (1.0 - last_fraction))):]
    if tail.size < 2 or tail.mean() == 0:
        return float("nan")
    return float(tail.std() / abs(tail.mean()))


@dataclass(frozen=True)
class RunCurves:
    """The learning curves of one run that `alpha_finding` compares."""

    label: str
    snapshot_steps: np.ndarray
    q_snapshots: list[np.ndarray]
    count_snapshots: list[np.ndarray]
    smoothness_values: np.ndarray


def alpha_metrics(run: RunCurves, min_count: int, last_fraction: float = 0.3) -> dict[str, Any]:
    n_states = run.q_snapshots[-1].shape[0] if run.q_snapshots else 0
    mag = q_magnitude(run.q_snapshots, n_states)
    return {
        "half_time_actions": half_time(run.snapshot_steps, mag),
        "final_mean_abs_q": float(mag[-1]) if mag.size else float("nan"),
        "q_change_rms_last": q_change_rms(run.q_snapshots, last_fraction),
        "policy_flip_rate_last": policy_flip_rate(run.q_snapshots, run.count_snapshots,
                                                  min_count, last_fraction),
        "smoothness_cv_last": tail_cv(run.smoothness_values, last_fraction),
    }


def alpha_finding(small: RunCurves, large: RunCurves, *, min_count: int = 3,
                  last_fraction: float = 0.3) -> Finding:
    """Figs. 7-8: a small α learns slower but more stable than a large one.

    Slower: the mean |Q| reaches half its final value later (half time). More stable: smaller
    RMS change of the Q-values between consecutive snapshots over the last ``last_fraction``.
    Policy flip rate and the Smoothness coefficient of variation are reported beside them.
    """
    ms = alpha_metrics(small, min_count, last_fraction)
    ml = alpha_metrics(large, min_count, last_fraction)
    hs, hl = ms["half_time_actions"], ml["half_time_actions"]
    slower = hs is not None and hl is not None and hs > hl
    stable = (math.isfinite(ms["q_change_rms_last"]) and math.isfinite(ml["q_change_rms_last"])
              and ms["q_change_rms_last"] < ml["q_change_rms_last"])
    return Finding(
        key="small_alpha_slower_but_stabler",
        claim=f"{small.label} learns slower but more stable than {large.label}",
        criterion="slower: later half time of mean |Q|; more stable: smaller RMS change of Q "
        f"between snapshots over the last {last_fraction:.0%} of the run",
        reproduced=bool(slower and stable),
        numbers={small.label: ms, large.label: ml, "slower": bool(slower),
                 "more_stable": bool(stable)},
    )


def rare_fraction(counts: np.ndarray, min_count: int, min_row_updates: int = 0) -> tuple[float, float, int]:
    """(never-updated fraction, rarely-updated fraction (< ``min_count``), rows used).

    Over situations whose row has >= ``min_row_updates`` updates in total (well-visited ones).
    """
    c = np.asarray(counts)
    if c.ndim != 2 or c.size == 0:
        return float("nan"), float("nan"), 0
    rows = c.sum(axis=1) >= max(min_row_updates, 1)
    if not rows.any():
        return float("nan"), float("nan"), 0
    used = c[rows]
    return float(np.mean(used == 0)), float(np.mean(used < min_count)), int(rows.sum())


def epsilon_finding(
    counts_low: np.ndarray,
    counts_high: np.ndarray,
    *,
    eps_low: float = 0.1,
    eps_high: float = 1.0,
    min_count: int = 3,
    min_row_updates: int = 50,
    min_gap: float = 0.1,
) -> Finding:
    """Fig. 9: with little exploration some actions are (almost) never tried; with ε = 1 all are.

    Over well-visited situations (>= ``min_row_updates`` updates), the fraction of Q-values
    updated fewer than ``min_count`` times must be at least ``min_gap`` higher with
    ``eps_low`` than with ``eps_high``. The share of updates on the 5 middle actions is reported.
    """
    never_l, rare_l, rows_l = rare_fraction(counts_low, min_count, min_row_updates)
    never_h, rare_h, rows_h = rare_fraction(counts_high, min_count, min_row_updates)

    def middle_share(c: np.ndarray) -> float:
        c = np.asarray(c, dtype=np.float64)
        if c.size == 0 or c.sum() == 0:
            return float("nan")
        mid = c.shape[1] // 2
        return float(c[:, max(mid - 2, 0) : mid + 3].sum() / c.sum())

    reproduced = bool(
        math.isfinite(rare_l) and math.isfinite(rare_h) and rare_l - rare_h >= min_gap
    )
    lo, hi = f"epsilon={eps_low:g}", f"epsilon={eps_high:g}"
    return Finding(
        key="low_epsilon_leaves_actions_untried",
        claim=f"{lo} leaves actions almost never tried (local convergence); {hi} explores all",
        criterion=f"over situations with >= {min_row_updates} updates: fraction of Q-values "
        f"updated < {min_count} times is >= {min_gap:g} higher with {lo} than with {hi}",
        reproduced=reproduced,
        numbers={
            lo: {"never_updated_fraction": never_l, "rarely_updated_fraction": rare_l,
                 "situations_used": rows_l, "middle_actions_update_share": middle_share(counts_low),
                 "situations": int(np.shape(counts_low)[0])},
            hi: {"never_updated_fraction": never_h, "rarely_updated_fraction": rare_h,
                 "situations_used": rows_h, "middle_actions_update_share": middle_share(counts_high),
                 "situations": int(np.shape(counts_high)[0])},
        },
    )


def exploration_time(
    steps: np.ndarray,
    count_snapshots: Sequence[np.ndarray],
    *,
    min_count: int,
    coverage: float = 0.9,
    weighted: bool = True,
) -> int | None:
    """First step at which ``coverage`` of the Q-values were updated >= ``min_count`` times.

    ``weighted``: each situation's share of explored values counts with its share of all
    updates at the end of the run — how much of the driving the agent has explored, so that a
    situation met a handful of times (the lost road, a far edge) cannot hold the measure back
    alone. Unweighted: the plain fraction of the final table's values. None if never reached.
    """
    if not count_snapshots:
        return None
    final = np.asarray(count_snapshots[-1])
    if final.size == 0 or final.sum() == 0:
        return None
    n_rows, n_actions = final.shape
    w = final.sum(axis=1).astype(np.float64) if weighted else np.ones(n_rows)
    w /= w.sum()
    for step, c in zip(steps, count_snapshots, strict=True):
        c = np.asarray(c)
        explored = np.zeros(n_rows)
        rows = min(c.shape[0], n_rows)
        explored[:rows] = np.mean(c[:rows] >= min_count, axis=1)
        if float(w @ explored) >= coverage - 1e-12:
            return int(step)
    return None


def situations_finding(
    n_situations: Sequence[int], times: Sequence[int | None], budget: int, *, measure: str
) -> Finding:
    """More situations -> a more complex state space -> longer learning (§6.3, Fig. 9).

    Reproduced when the learning time strictly increases with the number of situations; a run
    that never got there within ``budget`` counts as longer than the budget, but two such runs
    cannot be ordered, so that is not reproduced.
    """
    order = np.argsort(np.asarray(n_situations))
    ns = [int(n_situations[i]) for i in order]
    ts = [times[i] for i in order]
    increasing = True
    for a, b in zip(ts, ts[1:], strict=False):
        # the smaller state space never converged, or the larger one was not slower
        if a is None or (b is not None and b <= a):
            increasing = False
    if len(ts) < 2 or all(t is None for t in ts):
        increasing = False
    return Finding(
        key="more_situations_longer_learning",
        claim="more situations make the state space more complex and learning take longer",
        criterion=f"{measure} strictly increases with the number of situations "
        f"(not reached within {budget} actions = longer than the budget)",
        reproduced=bool(increasing),
        numbers={"n_situations": ns, "learning_time_actions": ts, "budget_actions": int(budget)},
    )


def target_finding(
    task: str, actions: int, drives: Sequence[DriveResult], baseline: Sequence[DriveResult],
    *, max_actions: int, max_mean_abs_offset_m: float = TARGET_MEAN_ABS_OFFSET_M,
) -> Finding:
    """Issue 6's learning target: after <= ``max_actions`` actions the greedy policy drives the
    full evaluation on every track without leaving the road, mean |d| <= 0.3 m."""
    ok = actions <= max_actions and bool(drives) and all(d.passed for d in drives)
    return Finding(
        key="learning_target",
        claim=f"after <= {max_actions} actions the greedy policy drives on its training track "
        f"and an unseen track without leaving the road, mean |lateral offset| <= "
        f"{max_mean_abs_offset_m} m",
        criterion=f"{task}: learned with {actions} actions (<= {max_actions}); every drive "
        "completes all steps on the road with the mean |d| bound",
        reproduced=bool(ok),
        kind="target",
        numbers={"actions": int(actions),
                 "learned": [d.to_json() for d in drives],
                 "baseline": [d.to_json() for d in baseline]},
    )


# --------------------------------------------------------------------------------------------
# Reports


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
        return self.reproduced and self.targets_met is not False

    def to_json(self) -> dict[str, Any]:
        s = dataclasses.asdict(self.settings)
        s["out"] = str(self.settings.out)
        return _jsonable({
            "experiment": self.experiment,
            "reproduced": self.reproduced,
            "targets_met": self.targets_met,
            "findings": [f.to_json() for f in self.findings],
            "runs": self.runs,
            "settings": s,
            "files": self.files,
            "notes": self.notes,
        })


def _fmt(v: Any) -> str:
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
                lines.append(f"{indent}  | " + " | ".join(_fmt(row.get(c)) for c in keys) + " |")
        else:
            lines.append(f"{indent}- {k}: {_fmt(v) if not isinstance(v, list) else v}")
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
    verdict = "paper's finding REPRODUCED" if report.reproduced else "paper's finding NOT reproduced"
    if report.targets_met is not None:
        verdict += "; learning target " + ("MET" if report.targets_met else "MISSED")
    lines = [
        f"# Experiment `{report.experiment}`: {verdict}",
        "",
        f"Track {s.track} (unseen: {s.eval_track}), vehicle {s.vehicle}, noise {s.noise}, "
        f"JPEG q{s.jpeg_quality}, seed {s.seed}, {s.actions} actions per run"
        + (" (--quick)" if s.quick else "") + ".",
        "",
    ]
    for i, f in enumerate(report.findings):
        what = "learning target" if f.kind == "target" else "paper's finding"
        word = ("met" if f.reproduced else "MISSED") if f.kind == "target" else (
            "reproduced" if f.reproduced else "NOT reproduced")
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


# --------------------------------------------------------------------------------------------
# Progress


@contextmanager
def progress_bar(enabled: bool, total: int, description: str) -> Iterator[ProgressFn]:
    """A rich progress bar on stderr (off when stderr is not a terminal); yields an update fn."""
    if not enabled:
        yield lambda _done: None
        return
    from rich.console import Console
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TimeRemainingColumn

    with Progress(
        "[progress.description]{task.description}", BarColumn(), MofNCompleteColumn(),
        TimeRemainingColumn(), console=Console(stderr=True), transient=True,
    ) as prog:
        task = prog.add_task(description, total=total)

        def update(done: int) -> None:
            if done % 50 == 0 or done == total:
                prog.update(task, completed=done)

        yield update


# --------------------------------------------------------------------------------------------
# Running one learning run


@dataclass
class Run:
    """One learning run: its label, learner table, record and half width of its road."""

    label: str
    mapping: dict[str, Any]
    learner: Learner
    record: TrainingRecord
    half_width_m: float

    def truth(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        n_states = self.record.q.shape[0]
        return situation_truth(self.record.states, self.record.d_true_m,
                               self.record.psi_true_rad, n_states)

    def summary(self) -> dict[str, Any]:
        r = self.record
        visits, _, _ = self.truth()
        tail = r.d_true_m[int(0.8 * r.n):]
        return {
            "actions": r.n,
            "wall_s": r.wall_s,
            "actions_per_s": r.actions_per_s,
            "situations": int(r.q.shape[0]),
            "situations_visited": int(np.sum(visits > 0)),
            "episodes": len(r.episode_lengths),
            "offroad_episodes": r.offroad_episodes,
            "truncated_episodes": r.truncated_episodes,
            "mean_episode_actions": float(np.mean(r.episode_lengths)) if r.episode_lengths else None,
            "road_found_fraction": float(np.mean(r.road_found)) if r.n else None,
            "mean_reward": float(np.nanmean(r.rewards)) if np.isfinite(r.rewards).any() else None,
            "mean_abs_offset_last_20pct_m": float(np.mean(np.abs(tail))) if tail.size else None,
            "offset_estimate_rmse_m": _rmse(r.d_est_m, r.d_true_m, r.road_found),
            "final_smoothness": float(r.smoothness_values[-1]) if r.smoothness_values.size else None,
            # Fig. 4's point: TDerr(t) hardly shows convergence (RMS per quarter of the run)
            "tderr_rms_by_quarter": [
                float(np.sqrt(np.nanmean(q * q))) if np.isfinite(q).any() else None
                for q in np.array_split(r.tderr, 4)
            ] if r.n >= 4 else [],
            "stage_ms_mean": r.stage_ms,
            "agent": self.learner.config.agent.to_mapping(),
            "situation_granularity": dict(self.learner.config.perception.acsd.__dict__),
            "reward": dict(self.learner.config.reward.__dict__)
            | {"heading_weight": self.learner.config.heading_weight},
        }


def _rmse(est: np.ndarray, true: np.ndarray, mask: np.ndarray) -> float | None:
    ok = mask & np.isfinite(est)
    if not ok.any():
        return None
    return float(np.sqrt(np.mean((est[ok] - true[ok]) ** 2)))


def learning_run(
    settings: Settings,
    label: str,
    mapping: dict[str, Any],
    *,
    seed_offset: int = 0,
) -> Run:
    """Train a fresh learner with ``mapping`` for ``settings.actions`` actions."""
    seed = settings.seed + seed_offset
    learner = make_learner(mapping, np.random.default_rng([seed, 0]))
    loop = ClosedLoop(
        settings.track, settings.vehicle, settings.noise, seed,
        jpeg_quality=settings.jpeg_quality, random_start=settings.random_start,
        start_offset_max_m=settings.start_offset_max_m,
        start_heading_max_rad=settings.start_heading_max_rad,
    )
    with progress_bar(settings.progress, settings.actions, f"{settings.name}: {label}") as upd:
        record = train(
            learner, loop, settings.actions, snapshot_every=settings.snapshot_every,
            min_count=settings.min_count, lam=settings.smoothness_lam,
            max_episode_actions=settings.max_episode_actions, progress=upd,
        )
    return Run(label, mapping, learner, record, loop.half_width_m)


def evaluate(settings: Settings, run: Run) -> tuple[list[DriveResult], list[DriveResult]]:
    """Greedy drives of the learned policy and baseline drives, on the training and unseen track."""
    snap = run.learner.snapshot({"experiment": settings.name, "run": run.label})
    learned, baseline = [], []
    for i, track in enumerate((settings.track, settings.eval_track)):
        loop = ClosedLoop(track, settings.vehicle, settings.noise, settings.seed + 7_000 + i,
                          jpeg_quality=settings.jpeg_quality, random_start=False)
        greedy = make_learner(run.mapping, np.random.default_rng([settings.seed, 9, i]),
                              snapshot=snap, learn=False)
        learned.append(drive_greedy(greedy, loop, settings.eval_steps))
        baseline.append(drive_baseline(loop, settings.eval_steps))
    return learned, baseline


# --------------------------------------------------------------------------------------------
# Figures of one run


def _run_figures(settings: Settings, run: Run, prefix: str, title: str) -> list[str]:
    from system_pc.experiments import figures as figs

    out = settings.out
    r = run.record
    files = []
    q, counts = r.ordered(r.q), r.ordered(r.counts)
    splined = spline_q(q, counts, settings.smoothness_lam, settings.min_count)
    labels = [r.labels[i] for i in r.row_order] if len(r.labels) == r.q.shape[0] else None
    files.append(figs.plot_q_space(out / f"{prefix}qspace.png", q, splined, counts,
                                   settings.min_count, title=f"{title}: Q state space after "
                                   f"{r.n} actions", labels=labels))
    ok = np.isfinite(r.tderr)
    steps = np.arange(1, r.n + 1)
    files.append(figs.plot_series(out / f"{prefix}tderr.png", {"TDerr": (steps[ok], r.tderr[ok])},
                                  title=f"{title}: TDerr(t) (eq. 3)", ylabel="TDerr",
                                  smooth_window=max(1, min(500, r.n // 20))))
    files.append(figs.plot_series(out / f"{prefix}smoothness.png",
                                  {"Smoothness": (r.smoothness_steps, r.smoothness_values)},
                                  title=f"{title}: Smoothness(t) (§6.2)", ylabel="Smoothness"))
    files.append(figs.plot_counts(out / f"{prefix}counts.png", {title: counts},
                                  title="updates per Q-value", min_count=settings.min_count,
                                  labels={title: labels} if labels else None))
    return [str(f) for f in files]


def _drive_figure(settings: Settings, learned: Sequence[DriveResult],
                  baseline: Sequence[DriveResult], half_width_m: float) -> str:
    from system_pc.experiments import figures as figs

    drives = {f"{d.driver} on {d.track}": np.array(d.offsets_m) for d in [*learned, *baseline]}
    return str(figs.plot_drives(settings.out / "evaluation.png", drives,
                                title="evaluation drives: lateral offset (ground truth)",
                                half_width_m=half_width_m, limit_m=TARGET_MEAN_ABS_OFFSET_M))


# --------------------------------------------------------------------------------------------
# The experiments


def experiment_task(settings: Settings, task: str) -> Report:
    """``lateral`` / ``angle``: learn the task, check the paper's finding and the targets."""
    report = Report(task, settings)
    run = learning_run(settings, task, learner_mapping(settings, task))
    visits, mean_d, mean_psi = run.truth()
    r = run.record
    found = np.array([label != "lost" for label in r.labels], bool)
    eligible = found if found.shape == visits.shape else None
    if task == "lateral":
        report.findings.append(lateral_finding(r.q, r.counts, mean_d, visits, run.half_width_m,
                                               min_count=settings.min_count,
                                               min_visits=_min_visits(settings),
                                               labels=r.labels, eligible=eligible))
    else:
        # judged on the situations met in >= 0.5 % of the actions: the ones whose values had
        # time to converge (rarely met ones still carry their first, noisy estimates)
        report.findings.append(angle_finding(r.q, r.counts, mean_psi, mean_d, visits,
                                             min_count=settings.min_count,
                                             min_visits=max(3, settings.actions // 200),
                                             eligible=eligible))
    report.findings.append(smoothness_rise_fall_finding(r.smoothness_steps, r.smoothness_values))
    learned, baseline = evaluate(settings, run)
    report.findings.append(target_finding(task, r.n, learned, baseline,
                                          max_actions=TARGET_MAX_ACTIONS[task]))
    report.runs[task] = run.summary()
    report.runs[task]["situation_table"] = _situation_table(run, visits, mean_d, mean_psi,
                                                            settings.min_count)
    report.files += _run_figures(settings, run, "", task)
    report.files.append(_drive_figure(settings, learned, baseline, run.half_width_m))
    return report


def _min_visits(settings: Settings) -> int:
    return max(3, min(20, settings.actions // 200))


def _situation_table(run: Run, visits: np.ndarray, mean_d: np.ndarray, mean_psi: np.ndarray,
                     min_count: int) -> list[dict[str, Any]]:
    r = run.record
    best = greedy_actions(r.q, r.counts, min_count)
    rows = []
    for s in r.row_order:
        rows.append({
            "situation": r.labels[s] if s < len(r.labels) else str(s),
            "visits": int(visits[s]),
            "mean_d_m": float(mean_d[s]) if visits[s] else None,
            "mean_heading_error_rad": float(mean_psi[s]) if visits[s] else None,
            "greedy_action": int(best[s]),
            "updates": int(r.counts[s].sum()),
        })
    return rows


def experiment_alpha(settings: Settings) -> Report:
    from system_pc.experiments import figures as figs

    report = Report("alpha", settings)
    runs = []
    for alpha in (0.1, 0.5):
        label = f"alpha={alpha:g}"
        # same seed for both: the same starts, noise and exploration draws, only alpha differs
        runs.append(learning_run(settings, label, learner_mapping(settings, "angle",
                                 agent={"alpha": alpha})))
    curves = [RunCurves(r.label, r.record.snapshot_steps, r.record.q_snapshots,
                        r.record.count_snapshots, r.record.smoothness_values) for r in runs]
    report.findings.append(alpha_finding(curves[0], curves[1], min_count=settings.min_count))
    for run in runs:
        report.runs[run.label] = run.summary()
        report.files += _run_figures(settings, run, run.label.replace("=", "") + "_", run.label)
    report.files.append(str(figs.plot_series(
        settings.out / "smoothness_alpha.png",
        {r.label: (r.record.smoothness_steps, r.record.smoothness_values) for r in runs},
        title="Smoothness(t), α = 0.1 vs 0.5 (Figs. 7-8)", ylabel="Smoothness")))
    mags = {r.label: (r.record.snapshot_steps,
                      q_magnitude(r.record.q_snapshots, r.record.q.shape[0])) for r in runs}
    report.files.append(str(figs.plot_series(settings.out / "q_magnitude_alpha.png", mags,
                                             title="learning progress: mean |Q|",
                                             ylabel="mean |Q|")))
    return report


def experiment_epsilon(settings: Settings) -> Report:
    from system_pc.experiments import figures as figs

    report = Report("epsilon", settings)
    runs = []
    for eps in (0.1, 1.0):
        label = f"epsilon={eps:g}"
        runs.append(learning_run(settings, label, learner_mapping(
            settings, "angle", agent={"epsilon": eps, "epsilon_final": None})))
    min_row = max(2 * runs[0].record.n_actions, min(50, settings.actions // 50))
    report.findings.append(epsilon_finding(runs[0].record.counts, runs[1].record.counts,
                                           min_count=settings.min_count, min_row_updates=min_row))
    for run in runs:
        report.runs[run.label] = run.summary()
        report.files += _run_figures(settings, run, run.label.replace("=", "") + "_", run.label)
    report.files.append(str(figs.plot_counts(
        settings.out / "counts_epsilon.png", {r.label: r.record.ordered(r.record.counts) for r in runs},
        title="updates per Q-value: ε = 0.1 vs 1.0 (Fig. 9)", min_count=settings.min_count)))
    return report


def experiment_situations(settings: Settings) -> Report:
    from system_pc.experiments import figures as figs

    report = Report("situations", settings)
    grans = GRANULARITIES_QUICK if settings.quick else GRANULARITIES
    runs, n_sit, times, settle = [], [], [], []
    for g in grans:
        run = learning_run(settings, f"granularity={g}",
                           learner_mapping(settings, "lateral", granularity=g))
        r = run.record
        runs.append(run)
        n_sit.append(int(r.q.shape[0]))
        times.append(exploration_time(r.snapshot_steps, r.count_snapshots,
                                      min_count=settings.min_count, coverage=0.9))
        settle.append(policy_settle_time(r.snapshot_steps, r.q_snapshots, r.count_snapshots,
                                         settings.min_count))
    measure = (f"exploration time (actions until 90 % of the Q-values, weighted by how often "
               f"their situation was met, were updated >= {settings.min_count} times)")
    report.findings.append(situations_finding(n_sit, times, settings.actions, measure=measure))
    for run, t, st in zip(runs, times, settle, strict=True):
        report.runs[run.label] = run.summary() | {"exploration_time_actions": t,
                                                  "policy_settle_time_actions": st}
    report.files.append(str(figs.plot_xy(
        settings.out / "learning_time.png", n_sit,
        {"exploration time": [t if t is not None else float("nan") for t in times],
         "policy settle time": [t if t is not None else float("nan") for t in settle]},
        title="learning time vs number of situations", xlabel="situations",
        ylabel="actions")))
    report.files.append(str(figs.plot_series(
        settings.out / "smoothness_situations.png",
        {r.label: (r.record.smoothness_steps, r.record.smoothness_values) for r in runs},
        title="Smoothness(t) per granularity", ylabel="Smoothness")))
    report.files.append(str(figs.plot_counts(
        settings.out / "counts_situations.png", {r.label: r.record.ordered(r.record.counts) for r in runs},
        title="updates per Q-value per granularity", min_count=settings.min_count)))
    return report


def policy_settle_time(
    steps: np.ndarray,
    q_snapshots: Sequence[np.ndarray],
    count_snapshots: Sequence[np.ndarray],
    min_count: int,
    agreement: float = 0.9,
) -> int | None:
    """First step after which the greedy policy agrees with the final one on >= ``agreement``
    of the final policy's situations, for good."""
    if not q_snapshots:
        return None
    final = greedy_actions(q_snapshots[-1], count_snapshots[-1], min_count)
    rows = np.flatnonzero(final >= 0)
    if rows.size == 0:
        return None
    ok = []
    for q, c in zip(q_snapshots, count_snapshots, strict=True):
        g = greedy_actions(q, c, min_count)
        have = rows[rows < g.size]
        agree = int(np.sum(g[have] == final[have]))
        ok.append(agree >= agreement * rows.size)
    # last index where it did not agree
    bad = [i for i, v in enumerate(ok) if not v]
    if not bad:
        return int(steps[0])
    if bad[-1] + 1 >= len(ok):
        return None
    return int(steps[bad[-1] + 1])


def run_experiment(settings: Settings) -> Report:
    if settings.name in ("lateral", "angle"):
        report = experiment_task(settings, settings.name)
    elif settings.name == "alpha":
        report = experiment_alpha(settings)
    elif settings.name == "epsilon":
        report = experiment_epsilon(settings)
    elif settings.name == "situations":
        report = experiment_situations(settings)
    else:  # pragma: no cover - argparse restricts the names
        raise ConfigError(f"unknown experiment {settings.name!r}")
    if settings.quick:
        report.notes.append("--quick: CI-sized budgets that exercise the code; the verdicts "
                            "are not expected to hold at this size.")
    write_report(report)
    return report


# --------------------------------------------------------------------------------------------
# CLI


def _chain(argv: list[str]) -> int:
    """``chain``: forward to `system_pc.learning.chain.main`, defaulting ``--out`` and mapping --quick."""
    from system_pc.learning import chain

    rest = [a for a in argv if a != "--quick"]
    if not any(a == "--out" or a.startswith("--out=") for a in rest):
        rest += ["--out", str(Path("runs/experiments") / "chain")]
    if "--quick" in argv and not any(a == "--actions" or a.startswith("--actions=") for a in rest):
        rest += ["--actions", "20000"]
    return int(chain.main(rest))


def _print_summary(report: Report) -> None:
    for f in report.findings:
        if f.kind == "target":
            word = "target met" if f.reproduced else "target MISSED"
        else:
            word = "reproduced" if f.reproduced else "NOT reproduced"
        print(f"{report.experiment}: {word}: {f.claim}")
    for label, run in report.runs.items():
        print(f"  run {label}: {run.get('actions')} actions in {_fmt(run.get('wall_s'))} s "
              f"({_fmt(run.get('actions_per_s'))} actions/s), {run.get('situations')} situations")
    print(f"{report.experiment}: wrote {len(report.files)} files to {report.settings.out}")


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
    _print_summary(report)
    if args.json:
        print(json.dumps({"experiment": report.experiment, "reproduced": report.reproduced,
                          "targets_met": report.targets_met,
                          "findings": [f.to_json() for f in report.findings],
                          "files": report.files, "out": str(settings.out)}))
    return 0 if report.success else 1


if __name__ == "__main__":
    sys.exit(main())
