"""The road model behind the marks: three concentric mark curves around the vehicle, on the ground.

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

    f(P) = kappa |P|^2 / 2 - (1 - kappa d) (x sin psi + y cos psi) - d + kappa d^2 / 2
           + o - kappa o^2 / 2

``f`` is the signed distance of P from the mark to first order (its gradient has length
``(R - o) / R``, 1 for a straight road), so a least-squares fit of ``f`` over the detected mark
points is a fit of ground distances in metres. For ``kappa = 0`` it is the straight line
``y cos psi + x sin psi = o - d``.

Under one image row the ground is a line ``P(u) = g0 + u g1`` (`CameraModel.row_line`), so ``f``
becomes quadratic in the column u: `fit.predict_columns` gives every mark's column on every scan
row in closed form, and `hypotheses.hough_hypotheses` finds (d, psi, kappa) from scratch when
nothing is known (`solve_offset`). The fit itself is `fit.fit_lane`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

import numpy as np
from numpy.typing import NDArray

from common.config import Config, setting
from system_pc.errors import PerceptionConfigError
from system_pc.perception import lane_model_kernels
from system_pc.perception.kernel_args import kernel_array

FloatArray = NDArray[np.float64]

MARK_NAMES = ("left", "centre", "right")
"""Mark indices used everywhere in perception: 0 = left edge line, 1 = centre, 2 = right edge."""


@dataclass(frozen=True)
class LaneGeometry(Config):
    """The painted marks of the road the System-PC expects. Lengths in metres.

    ``lane_width_m`` is the distance from the centreline to the road edge (one lane); the solid
    edge lines are painted inside the road, their centres ``mark_width_m / 2`` inside the edge.
    """

    section: ClassVar[str] = "lane"
    error: ClassVar[type[Exception]] = PerceptionConfigError

    lane_width_m: float = setting(3.0, ge=1.0, le=10.0)
    mark_width_m: float = setting(0.15, ge=0.02, le=1.0)

    def check(self) -> None:
        if self.mark_width_m > self.lane_width_m / 4:
            raise self.invalid("mark_width_m", "must be <= lane_width_m / 4")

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
    """Knots of the piecewise-linear curvature model: ``n_knots`` values ``knot_spacing_m``
    apart."""

    knot_spacing_m: float = 6.0
    n_knots: int = 5

    def __post_init__(self) -> None:
        if not (1.0 <= self.knot_spacing_m <= 50.0):
            raise PerceptionConfigError(
                f"curvature knot_spacing_m must be in [1, 50], got {self.knot_spacing_m}"
            )
        if not (1 <= self.n_knots <= 12):
            raise PerceptionConfigError(f"curvature n_knots must be in [1, 12], got {self.n_knots}")

    @property
    def n_params(self) -> int:
        """Length of a parameter vector: d, psi and one curvature per knot."""
        return 2 + self.n_knots

    def basis(self, x: FloatArray) -> FloatArray:
        """Weights of the knot curvatures in the effective curvature at distance x: (..., K).

        2/x^2 times the double integral of each knot's hat function (the first a half hat from
        0, the last a ramp up then flat); compiled (`lane_model_kernels.curvature_basis`)."""
        K = self.n_knots
        xa = np.asarray(x, dtype=np.float64)
        if K == 1:
            return np.ones(xa.shape + (1,))
        out = np.empty((xa.size, K))
        lane_model_kernels.curvature_basis(
            kernel_array(xa.reshape(-1)), float(self.knot_spacing_m), out
        )
        return out.reshape(xa.shape + (K,))

    def effective(
        self, params: FloatArray, x: FloatArray, basis: FloatArray | None = None
    ) -> FloatArray:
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


def _distance(
    k: FloatArray, d: FloatArray, psi: FloatArray, x: FloatArray, y: FloatArray, offset: FloatArray
) -> FloatArray:
    lat = x * np.sin(psi) + y * np.cos(psi)
    return (
        k * (x * x + y * y) / 2.0
        - (1.0 - k * d) * lat
        - d
        + k * d * d / 2.0
        + offset
        - k * offset * offset / 2.0
    )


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
    return stable_root(a, b, c)


def stable_root(a: FloatArray, b: FloatArray, c: FloatArray) -> FloatArray:
    """Root of a t^2 + b t + c = 0 continuous with -c/b at a = 0; NaN when none is real."""
    disc = b * b - 4.0 * a * c
    with np.errstate(invalid="ignore", divide="ignore"):
        sq = np.sqrt(np.where(disc >= 0, disc, np.nan))
        q = -(b + np.where(b >= 0, 1.0, -1.0) * sq) / 2.0
        return np.where(np.abs(q) > 1e-12, c / q, np.nan)
