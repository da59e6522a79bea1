"""From one camera image to one steering command: the System-PC's learning step (paper §3-§5).

`Learner` glues the parts together exactly as Fig. 1 of the paper draws the enhanced
RL-environment: image -> `Perception` (road marks with the statistical database -> ACSD) ->
`SituationDatabase` (fast kNN: the matched situation is the state s) -> reward from the image
-> `Agent` (SARSA, ε-greedy) -> action a. The System-PC process and the in-process experiments
both drive it, so what the experiments show is what the two-PC loop does.

Episode boundaries: when the simulator restarts an episode (the vehicle left the road), the
last transition ends with the lost-road penalty and no bootstrap (a terminal update).

Persistence: `snapshot()` gives a `KnowledgeSnapshot` holding the Q table and update counts,
the situation prototypes with the action issued, the learned mark statistics, Smoothness(t)
and the configuration; a `Learner` built from it resumes where it stopped.
"""

from __future__ import annotations

import time
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np
from numpy.typing import NDArray

from common.config import Config, setting
from system_pc.errors import ConfigError, KnowledgeError
from system_pc.learning.agent import Agent, AgentConfig
from system_pc.learning.agent_knowledge import agent_snapshot, restore_agent
from system_pc.learning.knowledge import KnowledgeSnapshot
from system_pc.learning.reward import LateralRewardConfig, lateral_reward
from system_pc.learning.situations import SituationConfig, SituationDatabase
from system_pc.learning.smoothness import SmoothnessConfig, SmoothnessTracker, smoothness
from system_pc.perception.acsd import AcsdConfig
from system_pc.perception.observation import MarkObservation
from system_pc.perception.pipeline import Perception, PerceptionConfig

_SITUATIONS_PREFIX = "situations."

DEFAULT_ACSD = AcsdConfig(
    lateral_bins=1, heading_bins=1, curvature_bins=1, position_rows=1, position_bins=11
)
"""The paper's task (a) situations R1 .. R11: the road centre's column where the camera sees it
on its nearest scan row (about 3 m ahead), in 11 classes. It tells where the road goes, not only
where the vehicle is, so it damps the swing a rear-axle offset alone cannot (docs/decisions.md,
"the learner's default situations")."""

DEFAULT_REWARD = LateralRewardConfig(scale_m=1.5, exponent=1.0)
"""Linear in |d|, -1 from 1.5 m (half a lane) outwards: the quadratic shape over the 3 m half
width still pays 0.88 at 0.74 m, too little to pull the policy to the centre (docs/decisions.md,
"the task reward")."""


@dataclass(frozen=True)
class LearnerConfig(Config):
    """Everything one learning System-PC needs, read from a ``[learner]`` table whose sub-tables
    (``agent``, ``perception``, ``reward``, ``smoothness``) go on top of the defaults below."""

    section: ClassVar[str] = "learner"
    error: ClassVar[type[Exception]] = ConfigError

    agent: AgentConfig = setting(
        factory=lambda: AgentConfig(
            alpha=0.3,
            gamma=0.95,
            epsilon=0.1,
            k_share=5,
            epsilon_final=0.02,
            epsilon_decay_actions=8000,
        )
    )
    """gamma 0.95 looks ~20 frames (0.8 s) ahead, enough to see where a heading leads; kNN value
    sharing over 5 neighbours spreads what one situation learns to the adjacent ones; exploration
    falls from 0.1 to 0.02 over the first 8,000 actions, so that what SARSA learns late is the
    value of driving nearly greedily (the measurements: docs/decisions.md)."""
    perception: PerceptionConfig = setting(factory=lambda: PerceptionConfig(acsd=DEFAULT_ACSD))
    reward: LateralRewardConfig = setting(factory=lambda: DEFAULT_REWARD)
    smoothness: SmoothnessConfig = setting(
        factory=lambda: SmoothnessConfig(lam=0.1, min_count=3, every_actions=250)
    )
    heading_weight: float = setting(0.0, ge=0.0)
    """Weight of an optional driving-angle term of the reward: the reward drops by
    ``heading_weight * min(|heading| / heading_scale_rad, 1)^2``. 0 (default) = the paper's pure
    lateral reward; with the situations above it needs no help (docs/decisions.md)."""
    heading_scale_rad: float = setting(0.1, gt=0.0)
    k_neighbours: int = setting(5, ge=1)
    """Neighbours returned by the kNN search (logged; value sharing when agent.k_share > 1)."""
    new_situation_radius: float = setting(0.5, ge=0.0)
    """A situation vector farther than this (in bins) from every stored one is a new situation."""
    situation_capacity: int = setting(100_000, ge=1)
    seed: int = setting(0, ge=0)

    def knowledge_mapping(self) -> dict[str, Any]:
        """What a knowledge base records of the learner that taught it (the situations' shape
        is checked against it when the base is loaded again)."""
        return {
            "agent": self.agent.to_mapping(),
            "k_neighbours": self.k_neighbours,
            "new_situation_radius": self.new_situation_radius,
            "situation_capacity": self.situation_capacity,
            "seed": self.seed,
            "acsd": dict(self.perception.acsd.__dict__),
        }


def _granularity(acsd: Mapping[str, Any]) -> dict[str, Any]:
    """The ACSD settings that shape the situations: a dimension's range matters only when it has
    more than one bin, the position bins only when position rows are used."""
    out = dict(acsd)
    for bins, span in (
        ("lateral_bins", "lateral_range_m"),
        ("heading_bins", "heading_range_rad"),
        ("curvature_bins", "curvature_range_1pm"),
    ):
        if out.get(bins) == 1:
            out.pop(span, None)
    if out.get("position_rows") == 0:
        out.pop("position_bins", None)
    return out


@dataclass(frozen=True)
class LearnerStep:
    """What one image led to."""

    action: int
    state: int
    reward: float | None
    """Reward of the previous transition, generated from this image (None on the first frame)."""
    tderr: float | None
    road_found: bool
    lateral_offset_est_m: float
    heading_est_rad: float
    created_situation: bool
    neighbours: list[tuple[int, float]]
    acsd: NDArray[np.float32] | None
    marks: MarkObservation | None
    """What the mark search found in this image."""
    timings_ms: dict[str, float]

    @property
    def marks_xy(self) -> NDArray[np.float64] | None:
        """Detected mark centres as (u, v) pixels, for drawing over the frame (None: no marks).

        Formed when asked for (the run log draws them; the learning loop itself does not)."""
        obs = self.marks
        if obs is None:
            return None
        ok = obs.valid
        _, ri = np.nonzero(ok)
        if not len(ri):
            return None
        xy = np.empty((len(ri), 2))
        xy[:, 0] = obs.columns_px[ok]
        xy[:, 1] = obs.rows_px[ri] + 0.5
        return xy


class Learner:
    """Perception + situations + reward + agent, stepping once per image."""

    def __init__(
        self,
        config: LearnerConfig | None = None,
        rng: np.random.Generator | None = None,
        snapshot: KnowledgeSnapshot | None = None,
        learn: bool = True,
    ) -> None:
        self.config = config or LearnerConfig()
        cfg = self.config
        self.learn = learn
        self.perception = Perception(cfg.perception)
        dim = cfg.perception.acsd.dim
        self.situations = SituationDatabase(
            SituationConfig(
                dim=dim,
                capacity=cfg.situation_capacity,
                new_radius=cfg.new_situation_radius,
                n_actions=cfg.agent.n_actions,
            )
        )
        self.tracker = SmoothnessTracker(cfg.smoothness)
        rng = rng if rng is not None else np.random.default_rng(cfg.seed)
        if snapshot is None:
            self.agent = Agent(cfg.agent, rng, learn=learn)
        else:
            self._restore(snapshot, rng)
        self.agent.learn = learn
        self.steps = 0

    # -- persistence ----------------------------------------------------------------------------
    def _restore(self, snapshot: KnowledgeSnapshot, rng: np.random.Generator) -> None:
        stored_acsd = snapshot.config.get("learner", {}).get("acsd")
        if stored_acsd is not None and _granularity(stored_acsd) != _granularity(
            self.config.perception.acsd.__dict__
        ):
            raise KnowledgeError(
                "the knowledge base was learned with another situation granularity "
                f"({stored_acsd}); use the same perception.acsd settings"
            )
        self.agent = restore_agent(snapshot, rng, config=self.config.agent, learn=self.learn)
        sit = {
            k[len(_SITUATIONS_PREFIX) :]: v
            for k, v in snapshot.arrays.items()
            if k.startswith(_SITUATIONS_PREFIX)
        }
        if sit:
            self.situations = SituationDatabase.from_arrays(sit, self.situations.config)
        if any(k.startswith("marks.") for k in snapshot.arrays):
            self.perception.load_arrays(snapshot.arrays)
        hist = snapshot.history.get("smoothness")
        if hist is not None and len(hist):
            self.tracker = SmoothnessTracker.from_history(hist, self.config.smoothness)

    def snapshot(self, metadata: Mapping[str, Any] | None = None) -> KnowledgeSnapshot:
        """Everything learned so far, for `system_pc.learning.knowledge.save_knowledge`."""
        arrays = dict(self.perception.to_arrays())
        arrays.update({_SITUATIONS_PREFIX + k: v for k, v in self.situations.to_arrays().items()})
        n = len(self.situations)
        self.agent.table.ensure_states(n)
        return agent_snapshot(
            self.agent,
            seed=self.config.seed,
            config={"learner": self.config.knowledge_mapping()},
            metadata=dict(metadata or {}),
            situations=self.situations.vectors.astype(np.float32) if n else None,
            situation_actions=self.situations.last_action.astype(np.int16) if n else None,
            visits=self.situations.visits if n else None,
            arrays=arrays,
            smoothness=self.tracker,
        )

    # -- stepping -------------------------------------------------------------------------------
    def end_episode(self, final_reward: float | None = None) -> None:
        """The simulator restarted: close the pending transition (terminal) and forget the frame."""
        self.agent.end_episode(
            self.config.reward.lost_penalty if final_reward is None else final_reward
        )
        self.perception.reset()

    def truncate_episode(self) -> None:
        """A time limit ended the episode: drop the pending transition without any penalty."""
        self.agent.truncate_episode()
        self.perception.reset()

    def step(
        self, image: NDArray[Any], *, episode_start: bool = False, travel_m: float | None = None
    ) -> LearnerStep:
        """One image in, one of the 11 steering commands out (and learning on the way)."""
        t0 = time.perf_counter()
        if episode_start and self.agent.pending is not None:
            self.end_episode()
        res = self.perception.process(image, travel_m)
        acsd = res.acsd
        t1 = time.perf_counter()
        vector = acsd.situation_vector(self.config.perception.acsd)
        match = self.situations.match(
            vector, self.config.k_neighbours, grow=self.learn or len(self.situations) == 0
        )
        t2 = time.perf_counter()
        reward = self.reward(acsd) if self.agent.pending is not None else None
        neighbours = match.neighbours if self.config.agent.k_share > 1 else None
        action = self.agent.act(match.state, reward, neighbours=neighbours)
        self.situations.record_action(match.state, action)
        self.steps += 1
        if self.learn:
            self.tracker.observe(self.steps, self.agent.table.q, self.agent.table.counts)
        t3 = time.perf_counter()
        timings = {f"perception_{k}": v * 1e3 for k, v in res.timings_s.items() if k != "total"}
        timings.update(
            {"perception": (t1 - t0) * 1e3, "knn": (t2 - t1) * 1e3, "agent": (t3 - t2) * 1e3}
        )
        return LearnerStep(
            action=int(action),
            state=int(match.state),
            reward=reward,
            tderr=self.agent.last_tderr if reward is not None else None,
            road_found=bool(acsd.road_found),
            lateral_offset_est_m=float(acsd.lateral_offset_m),
            heading_est_rad=float(acsd.heading_error_rad),
            created_situation=bool(match.created),
            neighbours=match.neighbours,
            acsd=vector,
            marks=res.marks,
            timings_ms=timings,
        )

    def reward(self, acsd: Any) -> float:
        """The reward generated from one image: lateral deviation (and optionally the angle)."""
        r = lateral_reward(acsd, self.config.reward)
        w = self.config.heading_weight
        if w > 0 and acsd.road_found:
            r -= w * min(abs(acsd.heading_error_rad) / self.config.heading_scale_rad, 1.0) ** 2
        return r

    # -- analysis -------------------------------------------------------------------------------
    def smoothness(self) -> float | None:
        """Smoothness of the current Q state space (§6.2), hiding rarely updated values."""
        q, counts = self.agent.table.q, self.agent.table.counts
        if q.shape[0] == 0:
            return None
        c = self.config.smoothness
        return float(smoothness(q, counts, c.lam, c.min_count))

    def situation_labels(self) -> list[str]:
        """A readable label per situation from its prototype (bin coordinates)."""
        dims = self.config.perception.acsd.dims
        labels = []
        for vec in self.situations.vectors:
            labels.append(", ".join(f"{d}={v:g}" for d, v in zip(dims, vec, strict=False)))
        return labels
