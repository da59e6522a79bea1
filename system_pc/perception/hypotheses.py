"""Road hypotheses from scratch: Hough votes of the candidates, scored and refined on them.

When nothing is known about the road (an episode start, a lost road, a failed guided search)
every candidate votes in a Hough space of the road model (`hough_hypotheses`: heading,
curvature, offset). The strongest cells and their label-shifted twins (one line could be any of
the three marks) become hypotheses, refined by alternating labelling and robust fitting
(`Hypotheses.refine`) and scored on positive and negative evidence (`Hypotheses.score`: a solid
edge line the model puts in view must be seen, the dashed centre need not). The votes, labels and
evidence are compiled (`hypotheses_kernels`).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from system_pc.perception import hypotheses_kernels
from system_pc.perception.candidates import Candidates
from system_pc.perception.fit import fit_lane, predict_columns
from system_pc.perception.kernel_args import kernel_array
from system_pc.perception.lane_model import DEFAULT_PROFILE, CurvatureProfile
from system_pc.perception.scan import ScanGeometry

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]
BoolArray = NDArray[np.bool_]


@dataclass(frozen=True)
class HoughGrid:
    """The accumulator of `hough_hypotheses`: heading, curvature and offset cells."""

    heading_max_rad: float = 0.4
    heading_cells: int = 25
    curvature_max_1pm: float = 0.05
    curvature_cells: int = 9
    offset_max_m: float = 5.0
    offset_cell_m: float = 0.1

    @functools.cached_property
    def headings(self) -> FloatArray:
        """The heading cells [rad] (formed once per grid; read, never written)."""
        return np.linspace(-self.heading_max_rad, self.heading_max_rad, self.heading_cells)

    @functools.cached_property
    def curvatures(self) -> FloatArray:
        """The curvature cells [1/m] (formed once per grid; read, never written)."""
        return np.linspace(-self.curvature_max_1pm, self.curvature_max_1pm, self.curvature_cells)

    @property
    def offset_cells(self) -> int:
        return int(round(2 * self.offset_max_m / self.offset_cell_m)) + 1


def hough_hypotheses(
    x: FloatArray,
    y: FloatArray,
    weight: FloatArray,
    offsets: FloatArray,
    grid: HoughGrid,
    n_peaks: int = 3,
    profile: CurvatureProfile = DEFAULT_PROFILE,
) -> FloatArray:
    """Candidate (d, psi, kappa) from votes of every mark point for every label, heading, curvature.

    Each point votes, for every (kappa, psi) cell and every mark it might be, for the offset d that
    puts it on that mark (the curvature rate is left to the refinement). The strongest cells
    (after a [1 2 1] smoothing along d, one peak per (kappa, psi) neighbourhood) are returned as
    parameter vectors (n, P) with the same curvature at every knot, strongest first. A single line
    votes equally for three labels; the scoring decides between them.
    """
    if len(x) == 0:
        return np.zeros((0, profile.n_params))
    psis = grid.headings
    ks = grid.curvatures
    P, K, D = len(psis), len(ks), grid.offset_cells
    # far points vote with less weight: a coarse heading or curvature cell moves them the most
    near = weight * np.minimum(1.0, (10.0 / np.maximum(x, 1.0)) ** 2)
    acc = np.zeros((K, P, D))
    f64 = kernel_array
    hypotheses_kernels.hough_votes(
        (f64(x), f64(y), f64(near)),
        f64(offsets),
        (psis, ks, float(grid.offset_max_m), float(grid.offset_cell_m)),
        acc,
    )
    # [1/2 1 1/2] along d
    work = acc.copy()
    work[:, :, 1:] += 0.5 * acc[:, :, :-1]
    work[:, :, :-1] += 0.5 * acc[:, :, 1:]
    out = []
    for _ in range(n_peaks):
        i = int(np.argmax(work))
        if work.flat[i] <= 0:
            break
        ki, pi, di = np.unravel_index(i, work.shape)
        out.append(
            (di * grid.offset_cell_m - grid.offset_max_m, psis[pi]) + (ks[ki],) * profile.n_knots
        )
        # suppress this peak's neighbourhood, and its label-shifted twins (same line, other label)
        spacing = abs(offsets[0] - offsets[1]) / grid.offset_cell_m
        for shift in (-2, -1, 0, 1, 2):
            c = int(round(di + shift * spacing))
            lo, hi = max(c - 4, 0), min(c + 5, D)
            if lo < hi:
                work[max(ki - 2, 0) : ki + 3, max(pi - 3, 0) : pi + 4, lo:hi] = 0.0
    return np.asarray(out, dtype=np.float64).reshape(-1, profile.n_params)


@dataclass(frozen=True)
class CandidatePoints:
    """The candidates as the labelling, scoring and fits read them (flat, NaN read as 0), formed
    once a search: ground x, y [m], the curvature basis at x (N, K), presence, the lateral sigma
    [m] and twice the gate [m] of every point's row."""

    x: FloatArray
    y: FloatArray
    basis: FloatArray
    present: BoolArray
    sigma_m: FloatArray
    gate2_m: FloatArray


@dataclass(frozen=True)
class Hypotheses:
    """Road hypotheses tested against a frame's candidates: the scan rows, the curvature
    profile, the marks (``offsets_m`` (M,), ``solid`` (M,)), the association gate and the
    lateral uncertainty of a detection per row [m] (R,), and the fit's prior from scratch."""

    geometry: ScanGeometry
    profile: CurvatureProfile
    offsets_m: FloatArray
    solid: BoolArray
    gate_m: FloatArray
    sigma_m: FloatArray
    cold_prior: tuple[FloatArray, FloatArray]

    def vote(
        self, cand: Candidates, x: FloatArray, y: FloatArray, grid: HoughGrid, spacing_m: float
    ) -> FloatArray:
        """The three strongest Hough peaks of the strongest candidates, each with its two
        label-shifted twins (offset +- ``spacing_m``): (3 n, P), possibly empty."""
        pres = cand.present
        w = np.minimum(cand.strength[pres], 3.0)
        xv, yv = x[pres], y[pres]
        if len(w) > 48:  # the strongest candidates are enough to vote (noise makes many weak ones)
            top = np.argsort(-w)[:48]
            xv, yv, w = xv[top], yv[top], w[top]
        hyp = hough_hypotheses(xv, yv, w, self.offsets_m, grid, n_peaks=3, profile=self.profile)
        shift = np.zeros((3, self.profile.n_params))
        shift[:, 0] = [0.0, -spacing_m, spacing_m]
        return (hyp[:, None, :] + shift[None]).reshape(-1, self.profile.n_params)

    def points(self, cand: Candidates, x: FloatArray, y: FloatArray) -> CandidatePoints:
        xs = np.nan_to_num(x.reshape(-1))
        return CandidatePoints(
            xs,
            np.nan_to_num(y.reshape(-1)),
            self.profile.basis(xs),
            kernel_array(cand.present.reshape(-1), bool),
            np.broadcast_to(self.sigma_m[:, None], x.shape).reshape(-1),
            kernel_array(2.0 * np.broadcast_to(self.gate_m[:, None], x.shape).reshape(-1)),
        )

    def predict(self, params: FloatArray) -> FloatArray:
        """Every mark's column on every scan row for hypotheses (..., P): (..., M, R)."""
        g = self.geometry
        return predict_columns(params, self.offsets_m, g.g0, g.g1, self.profile, g.gc)

    def score(
        self,
        params: FloatArray,
        cand: Candidates,
        x: FloatArray,
        y: FloatArray,
        pts: CandidatePoints | None = None,
    ) -> tuple[FloatArray, FloatArray, IntArray, BoolArray, FloatArray]:
        """Score hypotheses (H, P) against the candidates: (score, support, label, inlier, pred).

        Every candidate takes the label of its nearest mark curve; it supports it when within
        the gate. A (mark, row) cell's support is its strongest supporter's strength (capped);
        a solid mark in view on a row without support costs a penalty.
        """
        H = len(params)
        R, C = x.shape
        pts = self.points(cand, x, y) if pts is None else pts
        pred = self.predict(params)  # (H, M, R)
        out = (
            np.empty((H, R, C), dtype=np.int64),
            np.empty((H, R, C), dtype=bool),
            np.empty((H, len(self.offsets_m), R)),
            np.empty(H, dtype=np.int64),
        )
        k = kernel_array
        cells = (k(x), k(y), k(cand.present, bool), k(cand.strength), pts.basis.reshape(R, C, -1))
        marks = (k(self.offsets_m), k(self.solid, bool))
        width = float(self.geometry.width_px)
        if not hypotheses_kernels.score_cells(
            k(params), cells, marks, k(self.gate_m), k(pred), width, out
        ):
            raise RuntimeError(
                "mark search: the hypotheses or candidates do not fit the scan geometry"
            )
        label, inlier, support, missing = out
        score = support.sum(axis=(1, 2)) - 1.0 * missing
        return score, support, label, inlier, pred

    def refine(
        self,
        params: FloatArray,
        cand: Candidates,
        x: FloatArray,
        y: FloatArray,
        rounds: int = 2,
        pts: CandidatePoints | None = None,
    ) -> FloatArray:
        """Alternate labelling (nearest mark within twice the gate) and robust fitting, batched
        (H, P)."""
        p = self.points(cand, x, y) if pts is None else pts
        offsets = kernel_array(self.offsets_m)
        labelled = (p.x, p.y, p.present, p.basis, p.gate2_m)
        for _ in range(rounds):
            params = kernel_array(params)
            label = np.empty((len(params), len(p.x)), dtype=np.int64)
            act = np.empty(label.shape, dtype=bool)
            if not hypotheses_kernels.label_points(params, labelled, offsets, label, act):
                raise RuntimeError(
                    "mark search: the hypotheses or candidates do not fit the scan geometry"
                )
            params, _, _ = fit_lane(
                p.x[None],
                p.y[None],
                self.offsets_m[label],
                p.sigma_m[None],
                params,
                self.cold_prior,
                profile=self.profile,
                iterations=3,
                active=act,
                basis=p.basis[None],
            )
        return params


__all__ = ["CandidatePoints", "HoughGrid", "Hypotheses", "hough_hypotheses"]
