"""Mark candidates: bright stripes between a rising and a falling edge on every scan row.

The edge operators of the paper's System-PC. A mark is a bright stripe between a rising and a
falling edge: two box-mean edge operators one mark-width apart, taking the smaller of the two
contrasts (a step from asphalt to grass has only one edge), thresholded against the row's own
robust noise level and brightness (so gain/offset drift, vignetting and flicker cancel). Each
stripe's edges are then located to sub-pixel precision with a box derivative and a parabola
through its peak; the mark's position is the middle of its edges. A mark cut by the image border
is not measured. The full search starts here; the guided search (`track`) evaluates the same
operators inside its windows only.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

from system_pc.perception import candidates_kernels
from system_pc.perception.scan import ScanGeometry

if TYPE_CHECKING:
    from system_pc.perception.marks import MarkConfig

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]


@dataclass(frozen=True)
class Candidates:
    """Edge pairs (mark candidates) found on the scan rows, in a padded per-row layout (R, C)."""

    centre_px: FloatArray
    left_px: FloatArray
    right_px: FloatArray
    strength: FloatArray
    """Edge strength in units of the row's threshold (>= 1); 0 in padding."""
    present: BoolArray

    @property
    def count(self) -> int:
        return int(np.count_nonzero(self.present))

    def ground(self, geometry: ScanGeometry) -> tuple[FloatArray, FloatArray]:
        """The candidates' centres on the ground (x ahead, y left) [m], (R, C) each (NaN in
        padding)."""
        g = geometry
        den = 1.0 + g.gc[:, None] * self.centre_px
        x = (g.g0[:, None, 0] + self.centre_px * g.g1[:, None, 0]) / den
        y = (g.g0[:, None, 1] + self.centre_px * g.g1[:, None, 1]) / den
        return x, y


def empty_candidates(n_rows: int) -> Candidates:
    """No candidate on any of ``n_rows`` rows (one padding column)."""
    z = np.zeros((n_rows, 1))
    return Candidates(z.copy(), z.copy(), z.copy(), z.copy(), np.zeros((n_rows, 1), dtype=bool))


def stripe_responses(
    bands: NDArray[np.float32], geometry: ScanGeometry, config: MarkConfig
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """`find_candidates`' first half: the stripe response (R, W + 1), the detection threshold
    per row (R,) and the rows' flat cumulative sums (R * (W + 1),) the edge operator reads."""
    R, W = bands.shape
    cs2 = np.zeros((R, W + 1), dtype=np.float64)
    np.cumsum(bands, axis=1, out=cs2[:, 1:])
    cs = cs2.ravel()
    ix = geometry.index
    w = geometry.stripe_px[:, None]
    f = geometry.flank_px[:, None]
    inner = (cs[ix["in_b"]] - cs[ix["in_a"]]) / w
    c_left = inner - (cs[ix["l_b"]] - cs[ix["l_a"]]) / f
    c_right = inner - (cs[ix["r_b"]] - cs[ix["r_a"]]) / f
    fits = geometry.fits
    stripe = np.where(fits, np.minimum(c_left, c_right), 0.0)
    # robust row statistics from every 4th column (a median of 80 values is plenty, and cheap)
    cl = np.sort(np.where(fits, c_left, 0.0)[:, ::4], axis=1)
    mid = cl.shape[1] // 2
    sigma = 1.4826 * np.sort(np.abs(cl - cl[:, mid : mid + 1]), axis=1)[:, mid]
    level = np.sort(bands[:, ::4], axis=1)[:, bands[:, ::4].shape[1] // 2]
    thr = np.maximum(
        np.maximum(config.threshold_sigma * sigma, config.min_contrast_rel * level), 3.0
    )
    return stripe, thr, cs


def find_candidates(
    bands: NDArray[np.float32], geometry: ScanGeometry, config: MarkConfig, low_ratio: float = 1.0
) -> Candidates:
    """Mark candidates on every scan row: bright stripes between a rising and a falling edge.

    Detection: two edge operators a mark's width apart — the stripe response
    ``S(x) = min(inner - left flank, inner - right flank)`` of an inner box [x, x+w) and flanks
    of f px on both sides (box means), w the expected mark width on the row. Taking the smaller
    of the two contrasts demands both edges (a step from asphalt to grass is no mark), and box
    means average the noise over the whole mark. The threshold is ``threshold_sigma`` robust
    sigmas of the row's own one-sided contrast (median absolute deviation) and at least
    ``min_contrast_rel`` of the row's median level, so gain and offset drift cancel.

    Localisation: around each stripe, the strongest rising and falling edge of a box derivative
    ``D(x) = mean(I[x:x+k]) - mean(I[x-k:x])`` (k about half the mark width; an ideal step at
    pixel boundary e peaks at e), to sub-pixel precision by a parabola; the centre is the mean
    of the two edges (a slanted mark is wider in the row than w; its edges still bound it).

    Candidates down to ``low_ratio`` times the threshold are returned (for the window search);
    `Candidates.strength` is relative to the full threshold.
    """
    R = bands.shape[0]
    g = geometry
    stripe, thr, cs = stripe_responses(bands, g, config)
    ix = g.index
    # the peaks, their suppression, centres, edges and the padded layout: one compiled pass
    cap = config.max_candidates_per_row
    out = (np.empty((R, cap)), np.empty((R, cap)), np.empty((R, cap)))
    C = candidates_kernels.stripe_candidates(
        stripe,
        thr,
        float(low_ratio),
        cs,
        (ix["d_m"], ix["d_p"], ix["in_a"], g.dfits),
        (g.operator_px, g.stripe_px, g.max_width_px),
        out,
    )
    if C < 0:
        raise RuntimeError("mark search: the bands do not fit the scan geometry's tables")
    if C == 0:
        return empty_candidates(R)
    left, right, st = (a[:, :C].copy() for a in out)
    return Candidates((left + right) / 2.0, left, right, st, st > 0)


__all__ = ["Candidates", "empty_candidates", "find_candidates", "stripe_responses"]
