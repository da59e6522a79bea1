"""Shared test inputs of the mark search: synthetic scan rows with marks."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import pytest

from system_pc.perception.scan import ScanGeometry

SyntheticBands = Callable[[ScanGeometry, int, int, float, bool], np.ndarray]


def _synthetic_bands(
    g: ScanGeometry, seed: int, n_marks: int, noise: float, quantised: bool
) -> np.ndarray:
    """Rows of asphalt with marks of random width, contrast and slant, some cut by a border."""
    rng = np.random.default_rng(seed)
    R, W = g.n_rows, g.width_px
    x = np.arange(W)[None, :] + 0.5
    bands = np.full((R, W), rng.uniform(40.0, 160.0)) + rng.uniform(-10.0, 10.0, (R, 1))
    for _ in range(n_marks):
        centre = rng.uniform(-10.0, W + 10.0) + rng.uniform(-3.0, 3.0) * np.arange(R)[:, None]
        width = g.mark_px[:, None] * rng.uniform(0.3, 5.0)
        bands = bands + rng.uniform(5.0, 90.0) * (np.abs(x - centre) < width / 2.0)
    bands = bands + noise * rng.standard_normal((R, W))
    if quantised:  # plateaus: equal responses side by side, equal peaks in a row
        bands = np.round(bands / 16.0) * 16.0
    return np.clip(bands, 0.0, 255.0).astype(np.float32)


@pytest.fixture(scope="session")
def synthetic_bands() -> SyntheticBands:
    """``synthetic_bands(geometry, seed, n_marks, noise, quantised)``: (R, W) float32 bands."""
    return _synthetic_bands
