"""The road model behind the marks: three concentric mark curves around the vehicle, fitted on the ground.

The System-PC knows the layout of the road it drives on (configuration, `LaneGeometry`: two solid
edge lines painted inside the road and a dashed centre line) and estimates from the detected
marks the vehicle's pose relative to it: lateral offset ``d`` [m] (positive = vehicle LEFT of the
centreline), heading error ``psi`` [rad] (vehicle minus road heading, positive = pointing left)
and the road's curvature ``kappa`` [1/m] (positive = bending left).

Locally the road is an arc of constant curvature. In the vehicle frame (x forward, y left, origin
at the reference point) its centre of curvature is ``C = (R - d) (sin psi, cos psi)`` with
``R = 1/kappa``, and the mark at offset ``o`` from the centreline is the circle of radius ``R - o``
around C. Dividing ``|P - C|^2 - (R - o)^2 = 0`` by ``2R`` gives an equation that stays regular
for a straight road (kappa -> 0)::

    f(P) = kappa |P|^2 / 2 - (1 - kappa d) (x sin psi + y cos psi) - d + kappa d^2 / 2 + o - kappa o^2 / 2

``f`` is the signed distance of P from the mark to first order (its gradient has length
``(R - o) / R``, 1 for a straight road), so a least-squares fit of ``f`` over the detected mark
points is a fit of ground distances in metres. For ``kappa = 0`` it is the straight line
``y cos psi + x sin psi = o - d``.

Under one image row the ground is a line ``P(u) = g0 + u g1`` (`CameraModel.row_line`), so ``f``
becomes quadratic in the column u: `predict_columns` gives every mark's column on every scan row
in closed form, and `hough_hypotheses` finds (d, psi, kappa) from scratch when nothing is known.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Mapping
from dataclasses import dataclass, fields
from typing import Any

import numpy as np
from numpy.typing import NDArray

from system_pc.errors import PerceptionConfigError
from system_pc.perception import kernels

FloatArray = NDArray[np.float64]

MARK_NAMES = ("left", "centre", "right")
"""Mark indices used everywhere in perception: 0 = left edge line, 1 = centre, 2 = right edge."""


@dataclass(frozen=True)
class LaneGeometry:
    """The painted marks of the road the System-PC expects. Lengths in metres.

    ``lane_width_m`` is the distance from the centreline to the road edge (one lane); the solid
    edge lines are painted inside the road, their centres ``mark_width_m / 2`` inside the edge.
    """

    lane_width_m: float = 3.0
    mark_width_m: float = 0.15

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
                raise PerceptionConfigError(f"lane field '{f.name}': must be a finite number (got {value!r})")
            object.__setattr__(self, f.name, float(value))
        if not (1.0 <= self.lane_width_m <= 10.0):
            raise PerceptionConfigError(f"lane field 'lane_width_m': must be in [1, 10] (got {self.lane_width_m})")
        if not (0.02 <= self.mark_width_m <= min(1.0, self.lane_width_m / 4)):
            raise PerceptionConfigError(
                f"lane field 'mark_width_m': must be in [0.02, min(1, lane_width_m/4)] (got {self.mark_width_m})"
            )

    @property
    def spacing_m(self) -> float:
        """Distance between neighbouring mark centres (edge line to centre line) [m]."""
        return self.lane_width_m - self.mark_width_m / 2.0

    @property
    def offsets_m(self) -> FloatArray:
        """Lateral offset of each mark's centre from the centreline [m] (left, centre, right)."""
        s = self.spacing_m
        return np.array([s, 0.0, -s])

    @property
    def solid(self) -> NDArray[np.bool_]:
        """Which marks are solid lines (a solid line must be seen wherever it is in view)."""
        return np.array([True, False, True])

    @classmethod
    def from_mapping(cls, data: Mapping[str, Any]) -> LaneGeometry:
        if not isinstance(data, Mapping):
            raise PerceptionConfigError(f"lane config must be a table, got {type(data).__name__}")
        known = {f.name for f in fields(cls)}
        unknown = sorted(str(k) for k in data if k not in known)
        if unknown:
            raise PerceptionConfigError(f"lane config: unknown field(s) {', '.join(unknown)}")
        return cls(**dict(data))


@dataclass(frozen=True)
class LaneFit:
    """The fitted road model of one frame."""

    lateral_offset_m: float
    heading_error_rad: float
    curvature_1pm: float
    rms_m: float
    """Weighted RMS of the inliers' distances from their mark curves [m]."""
    n_points: int
    """Number of inlier mark points."""
    n_rows: int
    """Number of scan rows with at least one inlier."""

    curvature_knots_1pm: tuple[float, ...] = ()
    """The curvature profile ahead [1/m] at the knots of the `CurvatureProfile` (first = here)."""

    @property
    def params(self) -> FloatArray:
        knots = self.curvature_knots_1pm or (self.curvature_1pm,)
        return np.array([self.lateral_offset_m, self.heading_error_rad, *knots])


# -------------------------------------------------------------------------------------------
# The curvature profile
#
# A real road is not one arc over the 20-odd metres in view: clothoids join straights and bends,
# and a bend may begin half-way up the picture. The curvature is therefore modelled as a
# piecewise-linear function of the distance ahead, kappa(t) = sum_j kappa_j h_j(t), with hat
# functions h_j on knots t_j = j * spacing (the last one continues flat). For small angles the
# road's lateral displacement after x metres is y(x) = int_0^x (x - t) kappa(t) dt, which is
# the displacement of an arc of curvature k_eff(x) = 2 y(x) / x^2. Every point is tested against
# the arc of its own effective curvature: exact for an arc, a close approximation otherwise, and
# still one closed-form equation per point. A hat is a second difference of ramps
# R(t) = max(t, 0), and int_0^x (x - t) R(t - a) dt = R(x - a)^3 / 6, so k_eff is a cheap cubic
# spline in x, linear in the knot curvatures.


@dataclass(frozen=True)
class CurvatureProfile:
    """Knots of the piecewise-linear curvature model: ``n_knots`` values ``knot_spacing_m`` apart."""

    knot_spacing_m: float = 6.0
    n_knots: int = 5

    def __post_init__(self) -> None:
        if not (1.0 <= self.knot_spacing_m <= 50.0):
            raise PerceptionConfigError(f"curvature knot_spacing_m must be in [1, 50], got {self.knot_spacing_m}")
        if not (1 <= self.n_knots <= 12):
            raise PerceptionConfigError(f"curvature n_knots must be in [1, 12], got {self.n_knots}")

    @property
    def n_params(self) -> int:
        """Length of a parameter vector: d, psi and one curvature per knot."""
        return 2 + self.n_knots

    def basis(self, x: FloatArray) -> FloatArray:
        """Weights of the knot curvatures in the effective curvature at distance x: (..., K).

        2/x^2 times the double integral of each knot's hat function (the first a half hat from
        0, the last a ramp up then flat); compiled (`system_pc.perception.kernels.curvature_basis`)."""
        K = self.n_knots
        xa = np.asarray(x, dtype=np.float64)
        if K == 1:
            return np.ones(xa.shape + (1,))
        out = np.empty((xa.size, K))
        kernels.curvature_basis(_kernel_array(xa.reshape(-1)), float(self.knot_spacing_m), out)
        return out.reshape(xa.shape + (K,))

    def effective(self, params: FloatArray, x: FloatArray, basis: FloatArray | None = None) -> FloatArray:
        """Effective curvature k_eff(x) for parameter vectors (..., P) and distances x."""
        bs = self.basis(x) if basis is None else basis
        return np.sum(bs * params[..., 2:], axis=-1)

    def prior(
        self,
        mean: FloatArray | float,
        level_std: float,
        slope_std: float,
        bend_std: float,
    ) -> tuple[FloatArray, FloatArray]:
        """(mean, precision) of the Gaussian prior over a parameter vector.

        Each knot curvature ~ N(mean_j, level_std^2) (weak from scratch, the previous frame's
        value when tracking); neighbouring knots differ by ~ N(0, slope_std^2) (a curvature
        rate times the spacing) and the second difference is ~ N(0, bend_std^2) (the profile
        is smooth). d and psi have no prior.
        """
        K, P = self.n_knots, self.n_params
        mu = np.zeros(P)
        mu[2:] = mean
        lam = np.zeros((P, P))
        lam[2:, 2:] += np.eye(K) / level_std**2
        if K >= 2:
            D1 = np.diff(np.eye(K), axis=0)
            lam[2:, 2:] += D1.T @ D1 / slope_std**2
        if K >= 3:
            D2 = np.diff(np.eye(K), n=2, axis=0)
            lam[2:, 2:] += D2.T @ D2 / bend_std**2
        return mu, lam


DEFAULT_PROFILE = CurvatureProfile()


# -------------------------------------------------------------------------------------------
# The mark equation and its derivatives


def _distance(k: FloatArray, d: FloatArray, psi: FloatArray, x: FloatArray, y: FloatArray, offset: FloatArray) -> FloatArray:
    lat = x * np.sin(psi) + y * np.cos(psi)
    return k * (x * x + y * y) / 2.0 - (1.0 - k * d) * lat - d + k * d * d / 2.0 + offset - k * offset * offset / 2.0


def mark_distance(
    params: FloatArray,
    x: FloatArray,
    y: FloatArray,
    offset: FloatArray,
    profile: CurvatureProfile = DEFAULT_PROFILE,
    basis: FloatArray | None = None,
) -> FloatArray:
    """Signed distance (first order) of ground points from the mark curves; broadcasts.

    ``params`` has shape (..., P) = (d, psi, kappa_0 .. kappa_K-1); the result broadcasts over
    ``params[..., 0]`` and x, y, offset. ``basis`` = ``profile.basis(x)`` when precomputed.
    """
    bs = profile.basis(x) if basis is None else basis
    k = np.sum(bs * params[..., 2:], axis=-1)
    return _distance(k, params[..., 0], params[..., 1], x, y, offset)


PARAM_LIMITS_DPSI = np.array([8.0, 0.8])
CURVATURE_LIMIT_1PM = 0.1
"""|d| [m], |psi| [rad] and |kappa| [1/m] a fit may take (beyond them the model is not credible)."""


def fit_lane(
    x: FloatArray,
    y: FloatArray,
    offset: FloatArray,
    sigma_m: FloatArray,
    init: FloatArray,
    prior: tuple[FloatArray, FloatArray],
    *,
    profile: CurvatureProfile = DEFAULT_PROFILE,
    iterations: int = 4,
    huber: float = 2.0,
    tukey: float = 4.5,
    active: NDArray[np.bool_] | None = None,
    basis: FloatArray | None = None,
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Robust Gauss-Newton (MAP) fit of the road parameters, batched over hypotheses.

    Points have shape (H, N) or (N,) (x, y, offset of the mark each point is assigned to,
    sigma = its lateral uncertainty [m]); ``init`` (H, P) or (P,); ``prior`` = (mean, precision)
    from `CurvatureProfile.prior`. ``active`` masks the points taking part. The first half of
    the iterations uses Huber weights (threshold ``huber`` sigmas), which converge from a rough
    start; the rest Tukey's biweight (zero weight beyond ``tukey`` sigmas), which ignores gross
    outliers completely — a far scan row has such leverage on the curvature that even a bounded
    pull bends the fit.

    Returns (params, distance f of every point, normalised residual f / sigma). All hypotheses
    are fitted in one compiled call (`system_pc.perception.kernels.fit_batch`).
    """
    single = np.ndim(init) == 1
    p0 = np.atleast_2d(np.asarray(init, dtype=np.float64))
    X = np.atleast_2d(np.asarray(x, dtype=np.float64))
    Y = np.atleast_2d(np.asarray(y, dtype=np.float64))
    Off = np.atleast_2d(np.asarray(offset, dtype=np.float64))
    S = np.atleast_2d(np.asarray(sigma_m, dtype=np.float64))
    H, N = np.broadcast_shapes(p0.shape[:1] + (1,), X.shape, Y.shape, Off.shape, S.shape)
    bs = profile.basis(X) if basis is None else np.asarray(basis, dtype=np.float64).reshape(X.shape + (profile.n_knots,))
    act = np.ones((1, N), dtype=bool) if active is None else np.atleast_2d(np.asarray(active, dtype=bool))
    H = max(H, act.shape[0])
    mu, lam = prior
    lim = _limits(profile.n_params)
    p = np.empty((H, profile.n_params))
    f = np.empty((H, N))

    def rows(a: np.ndarray, *tail: int) -> np.ndarray:
        """``a`` (H or 1, N, ...) as the kernel takes it (copied only where it broadcasts along N)."""
        if a.shape[1] != N:
            a = np.broadcast_to(a, (a.shape[0], N, *tail))
        return _kernel_array(a, a.dtype)

    kernels.fit_batch(
        rows(X), rows(Y), rows(Off), rows(S), rows(act), rows(bs, profile.n_knots), _kernel_array(p0),
        _kernel_array(mu), _kernel_array(lam), lim, int(iterations), float(huber), float(tukey), p, f,
    )
    z = f / S
    if single:
        return p[0], f[0], z[0]
    return p, f, z


def solve_offset(
    psi: FloatArray, kappa: FloatArray, x: FloatArray, y: FloatArray, offset: FloatArray
) -> FloatArray:
    """The lateral offset d that puts point (x, y) on the mark at ``offset``, for given psi, kappa.

    f is quadratic in d: ``kappa/2 d^2 + (kappa L - 1) d + (kappa r^2/2 - L + o - kappa o^2/2)``
    with ``L = x sin psi + y cos psi``; the root that tends to ``o - L`` for a straight road.
    """
    lat = x * np.sin(psi) + y * np.cos(psi)
    a = kappa / 2.0
    b = kappa * lat - 1.0
    c = kappa * (x * x + y * y) / 2.0 - lat + offset - kappa * offset * offset / 2.0
    return _stable_root(a, b, c)


def _stable_root(a: FloatArray, b: FloatArray, c: FloatArray) -> FloatArray:
    """Root of a t^2 + b t + c = 0 continuous with -c/b at a = 0; NaN when none is real."""
    disc = b * b - 4.0 * a * c
    with np.errstate(invalid="ignore", divide="ignore"):
        sq = np.sqrt(np.where(disc >= 0, disc, np.nan))
        q = -(b + np.where(b >= 0, 1.0, -1.0) * sq) / 2.0
        return np.where(np.abs(q) > 1e-12, c / q, np.nan)


def predict_columns(
    params: FloatArray,
    offsets: FloatArray,
    g0: FloatArray,
    g1: FloatArray,
    profile: CurvatureProfile = DEFAULT_PROFILE,
    gc: FloatArray | None = None,
) -> FloatArray:
    """Image column of every mark on every scan row: shape (..., M, R) for params (..., P).

    ``g0``, ``g1`` (R, 2) are the scan rows' ground lines (`CameraModel.row_line`); offsets (M,).
    With the row's effective curvature fixed, f is quadratic in u along the row; the curvature
    is taken at the distance where the mark crosses the row (one refinement from the row's
    centre: exact for a camera without yaw, whose rows are lines of constant distance).
    NaN where the mark curve does not cross the row's ground line. Compiled
    (`system_pc.perception.kernels.predict_columns`).
    """
    p = np.asarray(params, dtype=np.float64)
    flat = _kernel_array(p.reshape(-1, p.shape[-1]))
    offs = _kernel_array(offsets)
    out = np.empty((flat.shape[0], len(offs), len(g0)))
    c = np.zeros(len(g0)) if gc is None else _kernel_array(gc)
    kernels.predict_columns(flat, offs, _kernel_array(g0), _kernel_array(g1), c, float(profile.knot_spacing_m), out)
    u = out.reshape(p.shape[:-1] + out.shape[1:])
    return u


# -------------------------------------------------------------------------------------------
# Search from scratch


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
    parameter vectors (n, P) with the same curvature at every knot, strongest first. A single line votes
    equally for three labels; `score` decides between them.
    """
    if len(x) == 0:
        return np.zeros((0, profile.n_params))
    psis = grid.headings
    ks = grid.curvatures
    P, K, D = len(psis), len(ks), grid.offset_cells
    # far points vote with less weight: a coarse heading or curvature cell moves them the most
    near = weight * np.minimum(1.0, (10.0 / np.maximum(x, 1.0)) ** 2)
    acc = np.zeros((K, P, D))
    f64 = _kernel_array
    kernels.hough_votes(
        f64(x), f64(y), f64(near), f64(offsets), f64(psis), f64(ks), float(grid.offset_max_m), float(grid.offset_cell_m), acc
    )
    work = np.empty_like(acc)
    if not kernels.smooth_offsets(acc, work):  # [1/2 1 1/2] along d
        raise RuntimeError("hough: the smoothed accumulator does not fit the votes")
    out = []
    for _ in range(n_peaks):
        i = int(np.argmax(work))
        if work.flat[i] <= 0:
            break
        ki, pi, di = np.unravel_index(i, work.shape)
        out.append((di * grid.offset_cell_m - grid.offset_max_m, psis[pi]) + (ks[ki],) * profile.n_knots)
        # suppress this peak's neighbourhood, and its label-shifted twins (same line, other label)
        spacing = abs(offsets[0] - offsets[1]) / grid.offset_cell_m
        for shift in (-2, -1, 0, 1, 2):
            c = int(round(di + shift * spacing))
            lo, hi = max(c - 4, 0), min(c + 5, D)
            if lo < hi:
                work[max(ki - 2, 0) : ki + 3, max(pi - 3, 0) : pi + 4, lo:hi] = 0.0
    return np.asarray(out, dtype=np.float64).reshape(-1, profile.n_params)


# -------------------------------------------------------------------------------------------
# Lean single-hypothesis versions for the tracking path (compiled: tens of microseconds a frame)


def _kernel_array(a: Any, dtype: Any = np.float64) -> np.ndarray:
    """``a`` as the compiled kernels take it: C-contiguous, writeable (a copy only if needed).

    The usual case, an array that already is, returns at once (``np.require`` took ~3 us a
    call, nine calls a road fit)."""
    if type(a) is np.ndarray and a.dtype == dtype:
        flags = a.flags
        if flags.c_contiguous and flags.writeable:
            return a
    return np.require(a, dtype=dtype, requirements=("C", "W"))


_LIMITS: dict[int, FloatArray] = {}


def _limits(n_params: int) -> FloatArray:
    """|d|, |psi| and |kappa_j| limits of a parameter vector of length ``n_params`` (cached)."""
    lim = _LIMITS.get(n_params)
    if lim is None:
        lim = _LIMITS[n_params] = np.concatenate([PARAM_LIMITS_DPSI, np.full(n_params - 2, CURVATURE_LIMIT_1PM)])
    return lim


def fit_single(
    x: FloatArray,
    y: FloatArray,
    offset: FloatArray,
    sigma_m: FloatArray,
    basis: FloatArray,
    init: FloatArray,
    prior: tuple[FloatArray, FloatArray],
    *,
    iterations: int = 3,
    huber: float = 2.0,
    tukey: float = 4.5,
) -> tuple[FloatArray, FloatArray]:
    """`fit_lane` for one hypothesis over the active points only (1-D arrays): (params, f).

    Compiled (`system_pc.perception.kernels.fit_single`). The guided search calls it through `fit_gated`
    (fit, gate, refit in one kernel); this form is the plain fit, and the tests' reference."""
    p = np.empty(len(init))
    f = np.empty(len(x))
    mu, lam = prior
    k = _kernel_array
    kernels.fit_single(
        k(x), k(y), k(offset), k(sigma_m), np.ones(len(x), dtype=bool), k(basis), k(init), k(mu), k(lam),
        _limits(len(p)), int(iterations), float(huber), float(tukey), p, f,
    )
    return p, f


def fit_gated(
    x: FloatArray,
    y: FloatArray,
    offset: FloatArray,
    sigma_m: FloatArray,
    basis: FloatArray,
    init: FloatArray,
    prior: tuple[FloatArray, FloatArray],
    gate_m: FloatArray,
    mark: NDArray[np.int64],
    row: NDArray[np.int64],
    inliers: NDArray[np.bool_],
    *,
    min_points: int,
    huber: float = 2.0,
    tukey: float = 4.5,
) -> tuple[FloatArray, FloatArray, NDArray[np.bool_], int, int, float]:
    """The guided search's gated fit (`kernels.gated_fit`): `fit_single` over all points (2
    iterations), the gate ``gate_m[row]``, a 1-iteration refit on the inliers when any fell out.

    ``inliers`` (M, R) is filled with the inlier picks. Returns (params, residuals of every
    point, inlier flag per point, inliers, rows with an inlier, weighted residual RMS of the
    inliers [m]); with fewer than ``min_points`` inliers the fit stops after the gate.
    `ValueError` when the arrays do not fit together (the kernel checks, then indexes unchecked).
    """
    p = np.empty(len(init))
    f = np.empty(len(x))
    flags = np.empty(len(x), dtype=bool)
    mu, lam = prior
    k = _kernel_array
    n_inl, n_rows, rms = kernels.gated_fit(
        k(x), k(y), k(offset), k(sigma_m), k(basis), k(init), k(mu), k(lam), _limits(len(p)), k(gate_m),
        mark, row, int(min_points), float(huber), float(tukey), p, f, flags, inliers,
    )  # fmt: skip
    if n_inl < 0:
        raise ValueError(
            "fit_gated: point arrays of different lengths, a basis / prior that does not fit init, "
            f"or a mark / row index outside inliers {inliers.shape} or gate_m ({len(gate_m)})"
        )
    return p, f, flags, int(n_inl), int(n_rows), float(rms)


def predict_rows(
    params: FloatArray, offsets: FloatArray, g0: FloatArray, g1: FloatArray, row_basis: FloatArray
) -> FloatArray:
    """`predict_columns` for one hypothesis when every row lies at one distance (camera without
    yaw or homography): the effective curvature is one number per row, ``row_basis @ knots``.
    Shape (M, R)."""
    return RowPredictor(offsets, g0, g1, row_basis).predict(params)


class RowPredictor:
    """`predict_rows` for fixed scan rows and marks, with the rows' constant terms computed once
    (the guided search predicts every frame). Rows without a homography (``gc = 0``): the
    row quadratic of `predict_columns` then reduces to ``a = k |g1|^2 / 2``,
    ``b = k g0.g1 - (1 - k d) n.g1`` and ``c0 = k |g0|^2 / 2 - (1 - k d) n.g0 + cc``."""

    def __init__(self, offsets: FloatArray, g0: FloatArray, g1: FloatArray, row_basis: FloatArray) -> None:
        self.o = np.ascontiguousarray(offsets, dtype=np.float64)
        self.gx0, self.gy0 = g0[:, 0].copy(), g0[:, 1].copy()
        self.gx1, self.gy1 = g1[:, 0].copy(), g1[:, 1].copy()
        self.g11 = self.gx1 * self.gx1 + self.gy1 * self.gy1
        self.g01 = self.gx0 * self.gx1 + self.gy0 * self.gy1
        self.g00 = self.gx0 * self.gx0 + self.gy0 * self.gy0
        self.row_basis = np.ascontiguousarray(row_basis, dtype=np.float64)
        self.shape = (len(self.o), len(self.gx0))

    def predict(self, params: FloatArray) -> FloatArray:
        """Column of every mark on every row, (M, R); NaN where the mark does not cross the row.

        Compiled (`system_pc.perception.kernels.predict_rows`)."""
        out = np.empty(self.shape)
        kernels.predict_rows(
            _kernel_array(params), self.o, self.gx0, self.gy0, self.gx1, self.gy1,
            self.g11, self.g01, self.g00, self.row_basis, out,
        )
        return out
