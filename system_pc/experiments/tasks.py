"""The learner of each task of the paper: its situations and its reward, as `LearnerConfig` tables.

Task (a), ``lateral``: situations are lateral position classes R1 .. R11; task (b), ``angle``:
driving angle x lateral position. Both learn from the lateral deviation the learner measures in
the picture (`TASK_REWARD`). `learner_mapping` builds one run's table, `make_learner` the
`Learner`.
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from typing import TYPE_CHECKING, Any

import numpy as np

from system_pc.errors import ConfigError
from system_pc.experiments.settings import Settings

if TYPE_CHECKING:
    from system_pc.learner import Learner, LearnerConfig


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
#: term. Linear and steep because the learner's default (quadratic over the 3 m half width) is
#: still close to its best far off the centre, and the greedy policy stayed there
#: (docs/decisions.md).
TASK_REWARD: dict[str, Any] = {"reward": {"exponent": 1.0, "scale_m": 1.5}, "heading_weight": 0.0}

#: Learner settings per task, on top of the `LearnerConfig` defaults (every ACSD field the
#: task relies on is spelled out: the learner's own default granularity is 7 x 7).
#:
#: lateral (task (a)): 11 lateral position classes R1 .. R11 and nothing else. The position is
#: the road centre's column where the camera sees it on its nearest scan row (3 m ahead of the
#: camera), i.e. the lateral position of the road as the picture shows it: the offset at the
#: rear axle tells where the vehicle is, not where it goes, and no policy on it alone damps the
#: swing (docs/decisions.md).
#: angle (task (b)): the driving angle too — 7 lateral offset x 7 heading classes (the
#: learner's default), so the best command differs from situation to situation.
TASKS: dict[str, dict[str, Any]] = {
    "lateral": {
        "perception": {
            "acsd": {
                "lateral_bins": 1,
                "heading_bins": 1,
                "curvature_bins": 1,
                "position_rows": 1,
                "position_bins": 11,
            }
        },
        **TASK_REWARD,
    },
    "angle": {
        "perception": {
            "acsd": {
                "lateral_bins": 7,
                "lateral_range_m": 3.0,
                "heading_bins": 7,
                "heading_range_rad": 0.1,
                "curvature_bins": 1,
                "position_rows": 0,
            }
        },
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
    """A `Learner` from a `LearnerConfig.from_mapping` table; ``learn=False``: it only drives."""
    from system_pc.learner import Learner, LearnerConfig

    config: LearnerConfig = LearnerConfig.from_mapping(dict(mapping))
    return Learner(config, rng, snapshot=snapshot, learn=learn)
