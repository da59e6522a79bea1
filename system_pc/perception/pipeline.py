"""The perception pipeline of the System-PC: image -> road marks -> ACSD -> situation (paper §4).

One `Perception` object per camera, used by the System-PC process and the experiments alike:

    perception = Perception(PerceptionConfig.from_toml("system.toml"))
    result = perception.process(image)            # or process_jpeg(jpeg_bytes)
    match = match_state(result.acsd, situations, perception.config.acsd, k=5)
    state = match.state                           # the agent's s

It keeps state across frames (the previous frame's road model guides the mark search) and the
learned statistical database of mark positions (`statistics.MarkStatistics`), which persists
with the knowledge base through `to_arrays()` / `from_arrays()`. Call `reset()` when the picture
jumps (new episode). Every result carries per-stage timings.
"""

from __future__ import annotations

import time
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar

import cv2
import numpy as np
from numpy.typing import NDArray

from common.config import Config, setting
from system_pc.errors import PerceptionConfigError, PerceptionInputError
from system_pc.learning.situations import Match, SituationDatabase
from system_pc.perception.acsd import Acsd, AcsdConfig
from system_pc.perception.camera_model import CameraModel
from system_pc.perception.lane_model import LaneGeometry
from system_pc.perception.marks import MarkConfig, MarkDetector
from system_pc.perception.observation import MarkObservation
from system_pc.perception.scan import scan_bands
from system_pc.perception.statistics import MarkStatistics

STAGES = ("decode", "scan", "marks", "acsd", "total")
"""Keys of `PerceptionResult.timings_s` (decode is 0 for an image passed in decoded)."""


@dataclass(frozen=True)
class PerceptionConfig(Config):
    """Everything perception needs to know: camera, road layout, mark search, ACSD granularity.

    ``travel_per_frame_m``: distance driven between two frames when the caller does not pass it
    (None = unknown; the System-PC passes speed x frame period from the vehicle's CAN state).
    """

    section: ClassVar[str] = "perception"
    error: ClassVar[type[Exception]] = PerceptionConfigError

    camera: CameraModel = setting(factory=CameraModel)
    lane: LaneGeometry = setting(factory=LaneGeometry)
    marks: MarkConfig = setting(factory=MarkConfig)
    acsd: AcsdConfig = setting(factory=AcsdConfig)
    travel_per_frame_m: float | None = setting(None, ge=0.0)

    @classmethod
    def from_toml(cls, path: str | Path, table: str = "perception") -> PerceptionConfig:
        p = Path(path)
        try:
            data = tomllib.loads(p.read_text(encoding="utf-8"))
        except OSError as exc:
            raise PerceptionConfigError(f"{p}: cannot read perception config: {exc}") from exc
        except tomllib.TOMLDecodeError as exc:
            raise PerceptionConfigError(f"{p}: malformed TOML: {exc}") from exc
        try:
            return cls.from_mapping(data.get(table, {}))
        except PerceptionConfigError as exc:
            raise PerceptionConfigError(f"{p}: {exc}") from exc


@dataclass(frozen=True)
class PerceptionResult:
    """One frame through perception."""

    acsd: Acsd
    marks: MarkObservation
    timings_s: dict[str, float]
    """Seconds per stage (`STAGES`)."""


class Perception:
    """Image -> marks -> ACSD, with per-stage timings; stateful across frames."""

    def __init__(
        self, config: PerceptionConfig | None = None, statistics: MarkStatistics | None = None
    ) -> None:
        self.config = config or PerceptionConfig()
        self.detector = MarkDetector(
            self.config.camera, self.config.marks, self.config.lane, statistics
        )
        self.frames = 0
        self.rejected = 0
        """Frames refused as unusable input (wrong size, undecodable), counted, never a crash."""

    @property
    def statistics(self) -> MarkStatistics:
        return self.detector.statistics

    @property
    def counters(self) -> dict[str, int]:
        """Frames, guided searches, full searches, lost frames, rejected inputs."""
        return {**self.detector.counters, "rejected": self.rejected}

    def reset(self) -> None:
        """Forget the previous frame (new episode); the learned statistics stay."""
        self.detector.reset()

    def process(
        self, image: NDArray[Any], travel_m: float | None = None, *, _decode_s: float = 0.0
    ) -> PerceptionResult:
        """One image (uint8, H x W gray or H x W x 3 BGR, the camera model's size) to its ACSD.

        Raises `PerceptionInputError` for an image of the wrong size, dtype or channels.
        """
        t0 = time.perf_counter()
        try:
            bands = scan_bands(image, self.detector.geometry)
        except PerceptionInputError:
            self.rejected += 1
            raise
        t1 = time.perf_counter()
        travel = self.config.travel_per_frame_m if travel_m is None else travel_m
        obs = self.detector.detect(bands, travel)
        t2 = time.perf_counter()
        acsd = Acsd.from_observation(obs, self.config.camera.width_px)
        t3 = time.perf_counter()
        self.frames += 1
        timings = {
            "decode": _decode_s,
            "scan": t1 - t0,
            "marks": t2 - t1,
            "acsd": t3 - t2,
            "total": _decode_s + (t3 - t0),
        }
        return PerceptionResult(acsd, obs, timings)

    def process_jpeg(
        self,
        data: bytes | bytearray | memoryview | NDArray[np.uint8],
        travel_m: float | None = None,
    ) -> PerceptionResult:
        """Decode a JPEG straight to grayscale (all perception needs) and process it."""
        t0 = time.perf_counter()
        buf = (
            np.frombuffer(data, dtype=np.uint8)
            if not isinstance(data, np.ndarray)
            else data.reshape(-1)
        )
        image = cv2.imdecode(buf, cv2.IMREAD_GRAYSCALE) if buf.size else None
        if image is None:
            self.rejected += 1
            raise PerceptionInputError(f"undecodable JPEG ({buf.size} bytes)")
        return self.process(image, travel_m, _decode_s=time.perf_counter() - t0)

    # -- persistence ----------------------------------------------------------------------------
    def to_arrays(self) -> dict[str, np.ndarray]:
        """The learned statistics as named arrays (prefix ``marks.``) for the knowledge base."""
        return {f"marks.{k}": v for k, v in self.statistics.to_arrays().items()}

    def load_arrays(self, arrays: Mapping[str, np.ndarray]) -> None:
        """Restore statistics saved by `to_arrays` (`KnowledgeError` when they do not fit)."""
        sub = {k[len("marks.") :]: v for k, v in arrays.items() if k.startswith("marks.")}
        stats = MarkStatistics.from_arrays(sub, self.config.marks)
        self.detector = MarkDetector(self.config.camera, self.config.marks, self.config.lane, stats)

    @classmethod
    def from_arrays(
        cls, arrays: Mapping[str, np.ndarray], config: PerceptionConfig | None = None
    ) -> Perception:
        p = cls(config)
        p.load_arrays(arrays)
        return p


def match_state(
    acsd: Acsd,
    database: SituationDatabase,
    config: AcsdConfig,
    k: int = 1,
    *,
    grow: bool = True,
) -> Match:
    """The agent's state for an ACSD: its situation in the database (created when new and
    ``grow``)."""
    return database.match(acsd.situation_vector(config), k, grow=grow)
