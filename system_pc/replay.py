"""``rlsteer replay FILE``: re-run the System-PC offline on recorded wire traffic.

`system-pc run --record FILE` writes every arriving frame (JPEG bytes + header + receive time).
Replaying hands those frames to the same `Learner` the live System-PC uses, without links,
as fast as it can: the same seed and the same starting knowledge give the same actions, frame
for frame (``actions_sha256`` in the summary). A live run can differ from its replay where the
simulator signalled episode restarts over CAN, which the video recording does not carry;
a restart of the simulator's frame numbering is seen in the video and handled alike.
"""

from __future__ import annotations

import hashlib
import time
from pathlib import Path
from typing import Any

import numpy as np

from bridge.sources.replay import RecordingFrameSource
from system_pc.errors import KnowledgeError, PerceptionInputError
from system_pc.learner import Learner
from system_pc.learning.knowledge import load_knowledge, save_knowledge


def replay(
    recording: Path,
    *,
    knowledge: Path | None = None,
    seed: int = 0,
    learn: bool = True,
    save_to: Path | None = None,
    max_frames: int = 0,
    overwrite: bool = False,
    config: Path | None = None,
) -> dict[str, Any]:
    if save_to is not None and learn and save_to.exists() and not overwrite:
        same = (
            knowledge is not None
            and knowledge.exists()
            and save_to.resolve() == knowledge.resolve()
        )
        if not same:  # learning on from a base and saving it back is resuming it
            raise KnowledgeError(
                f"{save_to}: exists; a replay does not replace a knowledge base "
                "unless --overwrite is given"
            )
    snapshot = load_knowledge(knowledge) if knowledge is not None else None
    from system_pc.process import load_learner_config

    # the same [learner] table the recorded System-PC ran with (`system-pc run --config`)
    learner = Learner(
        load_learner_config(config, seed=seed),
        np.random.default_rng(seed),
        snapshot=snapshot,
        learn=learn,
    )
    digest = hashlib.sha256()
    actions: list[int] = []
    unusable = 0
    last_seq: int | None = None
    t0 = time.perf_counter()
    with RecordingFrameSource(recording, gray=True) as source:  # as the System-PC decodes
        while not source.at_end and (max_frames <= 0 or len(actions) < max_frames):
            frame = source.read(timeout_s=0.0)
            if frame is None:
                continue
            restart = last_seq is not None and frame.header.seq < last_seq
            last_seq = frame.header.seq
            try:
                step = learner.step(frame.image, episode_start=restart or not actions)
            except PerceptionInputError:
                unusable += 1
                continue
            actions.append(step.action)
            digest.update(bytes([step.action]))
        stats = source.stats
        truncated = bool(getattr(source, "truncated", False))  # RecordingFrameSource.truncated
    wall = time.perf_counter() - t0
    if save_to is not None and learn:
        save_knowledge(save_to, learner.snapshot({"replayed_from": str(recording)}))
    return {
        "recording": str(recording),
        "frames": len(actions),
        "actions_sha256": digest.hexdigest(),
        "action_histogram": np.bincount(np.asarray(actions, dtype=np.int64), minlength=11).tolist()
        if actions
        else [0] * 11,
        "unusable_frames": unusable,
        "corrupt_records": getattr(stats, "corrupt", 0),
        "truncated": truncated,  # the recording ended inside a record (a writer that was killed)
        "situations": len(learner.situations),
        "smoothness": learner.smoothness(),
        "frames_per_s": round(len(actions) / wall, 1) if wall > 0 else None,
        "seed": seed,
        "learn": learn,
    }
