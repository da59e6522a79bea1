"""The Abstract Complete Situation Description (ACSD): what one image says about the situation.

The paper turns every image into an ACSD (§4): a compact description of the situation, stored
with the action issued and matched against the situations met before. Here it is:

- ``positions`` (M, R): each road mark's column on each scan row, normalised to [-1, +1]
  across the image (``(u - W/2) / (W/2)``, -1 = left border), NaN where not found;
- ``valid`` (M, R): which of those were found;
- derived estimates from the fitted road model: ``lateral_offset_m`` (positive = vehicle left of
  the centreline), ``heading_error_rad`` (positive = pointing left of the road),
  ``curvature_1pm`` (positive = road bending left), and ``road_found``.

Marks are (left edge, centre, right edge); rows are the scan rows, nearest first.

`Acsd.vector()` flattens it into one float32 vector (layout in `Acsd.VECTOR_LAYOUT`).
The situation the agent learns over is a *quantised* view of it, whose granularity is
configuration (`AcsdConfig`): "the number of possible situations varies depending on the
settings of the image processing part" (paper §6). `situation_vector` is the point the situation
database indexes: one coordinate per quantised quantity, in units of its bins (so that 1.0 is one
bin), snapped to bin centres unless ``quantise`` is off; `situation_key` numbers the bins.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from typing import ClassVar

import numpy as np
from numpy.typing import NDArray

from common.config import Config, setting
from system_pc.errors import PerceptionConfigError
from system_pc.perception.observation import MarkObservation

FloatArray = NDArray[np.float64]

LOST_COORDINATE = 1.0e3
"""Value of the extra 'road lost' coordinate of a lost situation (far from every found one)."""


@dataclass(frozen=True)
class AcsdConfig(Config):
    """Granularity of the situation description. A quantity with 1 bin is left out.

    - ``lateral_bins`` over ``[-lateral_range_m, +lateral_range_m]``: the paper's situations
      R1 (left edge) ... R11 (right edge) are ``lateral_bins = 11`` over the lane width; bin 0 is
      the LEFTMOST (largest offset), like steering command 0 = sharp left.
    - ``heading_bins`` over ``[-heading_range_rad, +heading_range_rad]`` (bin 0 = pointing most
      to the left): the driving-angle task.
    - ``curvature_bins`` over ``[-curvature_range_1pm, +curvature_range_1pm]`` (bin 0 = left bend).
    - ``position_rows`` / ``position_bins``: optionally the centre mark's model-completed column
      on this many scan rows (spread from near to far), each quantised into ``position_bins``
      across the image: a finer, shape-aware description of the road ahead.
    - ``quantise``: snap the situation vector to bin centres (True: discrete situations, the
      paper's tabular case); False keeps it continuous (the database then tessellates it).
    Values beyond a range fall into the outermost bin.
    """

    section: ClassVar[str] = "acsd"
    error: ClassVar[type[Exception]] = PerceptionConfigError

    lateral_bins: int = setting(11, ge=1, le=1000)
    lateral_range_m: float = setting(3.0, gt=0.0)
    heading_bins: int = setting(1, ge=1, le=1000)
    heading_range_rad: float = setting(0.3, gt=0.0)
    curvature_bins: int = setting(1, ge=1, le=1000)
    curvature_range_1pm: float = setting(0.05, gt=0.0)
    position_rows: int = setting(0, ge=0, le=16)
    position_bins: int = setting(8, ge=1, le=1000)
    quantise: bool = True

    @property
    def dims(self) -> tuple[str, ...]:
        """Names of the situation vector's coordinates, in order."""
        names: list[str] = []
        if self.lateral_bins > 1:
            names.append("lateral")
        if self.heading_bins > 1:
            names.append("heading")
        if self.curvature_bins > 1:
            names.append("curvature")
        if self.position_bins > 1:
            names.extend(f"position{i}" for i in range(self.position_rows))
        names.append("lost")
        return tuple(names)

    @property
    def dim(self) -> int:
        return len(self.dims)

    @property
    def n_situations(self) -> int:
        """Number of distinct quantised situations (plus one: road lost)."""
        n = self.lateral_bins * self.heading_bins * self.curvature_bins
        if self.position_bins > 1:
            n *= self.position_bins**self.position_rows
        return n + 1


@functools.lru_cache(maxsize=64)
def position_row_indices(n_rows: int, position_rows: int) -> tuple[int, ...]:
    """The scan rows whose centre-mark column is a position coordinate: ``position_rows`` rows
    spread evenly from the nearest to the farthest of ``n_rows`` (repeated when there are fewer
    rows than coordinates). Cached: it depends only on the sizes, and the situation vector is
    built for every frame."""
    idx = np.unique(np.linspace(0, n_rows - 1, position_rows).round().astype(int))
    idx = np.pad(idx, (0, position_rows - len(idx)), mode="edge")
    return tuple(int(i) for i in idx)


def _bin(value: float, bins: int, lo: float, hi: float) -> int:
    """Bin index of value over [lo, hi] (clamped), bin 0 at lo."""
    if bins <= 1:
        return 0
    t = (value - lo) / (hi - lo)
    return min(max(int(math.floor(t * bins)), 0), bins - 1)


@dataclass(frozen=True)
class Acsd:
    """The situation description of one image (see the module docstring)."""

    positions: FloatArray
    valid: NDArray[np.bool_]
    lateral_offset_m: float
    heading_error_rad: float
    curvature_1pm: float
    road_found: bool
    confidence: float = 0.0
    completed: FloatArray | None = None
    """The road model's normalised column of every mark on every scan row (NaN out of view)."""

    VECTOR_LAYOUT: ClassVar[str] = (
        "[positions (M*R, row-major: mark, then row; NaN -> 0) | valid (M*R, 0/1) | "
        "lateral_offset_m, heading_error_rad, curvature_1pm, road_found (0/1), confidence]"
    )

    @classmethod
    def from_observation(cls, obs: MarkObservation, width_px: int) -> Acsd:
        half = width_px / 2.0
        pos = (obs.columns_px - half) / half
        comp = (obs.predicted_px - half) / half
        if obs.fit is None or not obs.found:
            return cls(pos, obs.valid.copy(), 0.0, 0.0, 0.0, False, 0.0, comp)
        return cls(
            pos,
            obs.valid.copy(),
            obs.fit.lateral_offset_m,
            obs.fit.heading_error_rad,
            obs.fit.curvature_1pm,
            True,
            float(obs.confidence),
            comp,
        )

    @classmethod
    def lost(cls, n_marks: int, n_rows: int) -> Acsd:
        nan = np.full((n_marks, n_rows), np.nan)
        return cls(
            nan, np.zeros((n_marks, n_rows), dtype=bool), 0.0, 0.0, 0.0, False, 0.0, nan.copy()
        )

    # -- vectors --------------------------------------------------------------------------------
    def vector(self) -> NDArray[np.float32]:
        """The whole description as one float32 vector (`VECTOR_LAYOUT`)."""
        pos = np.nan_to_num(self.positions, nan=0.0).ravel()
        tail = [
            self.lateral_offset_m,
            self.heading_error_rad,
            self.curvature_1pm,
            float(self.road_found),
            self.confidence,
        ]
        return np.concatenate([pos, self.valid.ravel().astype(np.float64), tail]).astype(np.float32)

    def _coordinates(self, cfg: AcsdConfig) -> list[tuple[float, int, float, float]]:
        """(value, bins, lo, hi) per quantity, with bin 0 = left / most positive where signed."""
        out: list[tuple[float, int, float, float]] = []
        if cfg.lateral_bins > 1:
            out.append(
                (
                    -self.lateral_offset_m,
                    cfg.lateral_bins,
                    -cfg.lateral_range_m,
                    cfg.lateral_range_m,
                )
            )
        if cfg.heading_bins > 1:
            out.append(
                (
                    -self.heading_error_rad,
                    cfg.heading_bins,
                    -cfg.heading_range_rad,
                    cfg.heading_range_rad,
                )
            )
        if cfg.curvature_bins > 1:
            out.append(
                (
                    -self.curvature_1pm,
                    cfg.curvature_bins,
                    -cfg.curvature_range_1pm,
                    cfg.curvature_range_1pm,
                )
            )
        if cfg.position_bins > 1 and cfg.position_rows > 0:
            comp = self.completed if self.completed is not None else self.positions
            centre = comp[1] if comp.shape[0] > 1 else comp[0]
            for i in position_row_indices(len(centre), cfg.position_rows):
                c = float(centre[i])
                value = c if math.isfinite(c) else 0.0
                out.append((value, cfg.position_bins, -1.0, 1.0))
        return out

    def situation_vector(self, cfg: AcsdConfig) -> NDArray[np.float32]:
        """Coordinates in bin units (snapped to bin centres when ``cfg.quantise``) + lost flag.

        A lost road is the point (0, ..., 0, LOST_COORDINATE): one situation far from all others.
        """
        if not self.road_found:
            v = np.zeros(cfg.dim, dtype=np.float32)
            v[-1] = LOST_COORDINATE
            return v
        out = []
        for value, bins, lo, hi in self._coordinates(cfg):
            if cfg.quantise:
                out.append(_bin(value, bins, lo, hi) + 0.5)
            else:
                t = (min(max(value, lo), hi) - lo) / (hi - lo)
                out.append(t * bins)
        out.append(0.0)
        return np.asarray(out, dtype=np.float32)

    def situation_key(self, cfg: AcsdConfig) -> int:
        """Number of the quantised situation (mixed radix over the bins); the lost road is the
        last."""
        if not self.road_found:
            return cfg.n_situations - 1
        key = 0
        for value, bins, lo, hi in self._coordinates(cfg):
            key = key * bins + _bin(value, bins, lo, hi)
        return key
