"""One learning run in-process: the closed loop of the two PCs without links, and the training loop.

`ClosedLoop` is the chain of the two PCs without links (simulator -> analog noise -> JPEG ->
learner -> steering), `train` lets a learner drive it for a number of actions and records what
the figures and findings need (`TrainingRecord`), and `learning_run` does both for one run of an
experiment's `Settings`. The learner sees only pictures: the simulator's ground truth (lateral
offset, heading error) is recorded beside every action, never given to it.

Training episodes start at a random pose (up to 2 m off the centreline) so the edge situations
are met, end when the vehicle leaves the road (the learner's lost-road penalty, as in the
two-PC loop) or after 1,500 actions (a time limit, no penalty).
"""

from __future__ import annotations

import math
import time
from collections.abc import Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from system_pc.experiments.measures import situation_truth
from system_pc.experiments.progress import ProgressFn, progress_bar
from system_pc.experiments.settings import Settings
from system_pc.experiments.tasks import make_learner
from system_pc.learning.smoothness import DEFAULT_LAM, smoothness

if TYPE_CHECKING:
    from system_pc.learner import Learner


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
        from bridge.noise.config import NoiseConfig
        from bridge.noise.link import AnalogLink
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
                parts.append(f"P{d[len('position') :]}.{b + 1}")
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
# One learning run of an experiment


@dataclass
class Run:
    """One learning run: its label, learner table, record and half width of its road."""

    label: str
    mapping: dict[str, Any]
    learner: Learner
    record: TrainingRecord
    half_width_m: float

    def truth(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Per situation: visits, mean true lateral offset [m], mean true heading error [rad]."""
        n_states = self.record.q.shape[0]
        return situation_truth(
            self.record.states, self.record.d_true_m, self.record.psi_true_rad, n_states
        )

    def summary(self) -> dict[str, Any]:
        """The run's figures for the report: budget, speed, episodes, rewards, learner settings."""
        r = self.record
        visits, _, _ = self.truth()
        tail = r.d_true_m[int(0.8 * r.n) :]
        return {
            "actions": r.n,
            "wall_s": r.wall_s,
            "actions_per_s": r.actions_per_s,
            "situations": int(r.q.shape[0]),
            "situations_visited": int(np.sum(visits > 0)),
            "episodes": len(r.episode_lengths),
            "offroad_episodes": r.offroad_episodes,
            "truncated_episodes": r.truncated_episodes,
            "mean_episode_actions": float(np.mean(r.episode_lengths))
            if r.episode_lengths
            else None,
            "road_found_fraction": float(np.mean(r.road_found)) if r.n else None,
            "mean_reward": float(np.nanmean(r.rewards)) if np.isfinite(r.rewards).any() else None,
            "mean_abs_offset_last_20pct_m": float(np.mean(np.abs(tail))) if tail.size else None,
            "offset_estimate_rmse_m": _rmse(r.d_est_m, r.d_true_m, r.road_found),
            "final_smoothness": float(r.smoothness_values[-1])
            if r.smoothness_values.size
            else None,
            # Fig. 4's point: TDerr(t) hardly shows convergence (RMS per quarter of the run)
            "tderr_rms_by_quarter": [
                float(np.sqrt(np.nanmean(q * q))) if np.isfinite(q).any() else None
                for q in np.array_split(r.tderr, 4)
            ]
            if r.n >= 4
            else [],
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
        settings.track,
        settings.vehicle,
        settings.noise,
        seed,
        jpeg_quality=settings.jpeg_quality,
        random_start=settings.random_start,
        start_offset_max_m=settings.start_offset_max_m,
        start_heading_max_rad=settings.start_heading_max_rad,
    )
    with progress_bar(settings.progress, settings.actions, f"{settings.name}: {label}") as upd:
        record = train(
            learner,
            loop,
            settings.actions,
            snapshot_every=settings.snapshot_every,
            min_count=settings.min_count,
            lam=settings.smoothness_lam,
            max_episode_actions=settings.max_episode_actions,
            progress=upd,
        )
    return Run(label, mapping, learner, record, loop.half_width_m)
