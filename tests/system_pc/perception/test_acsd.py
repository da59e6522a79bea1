"""The ACSD: layout, normalisation, quantised situations and their granularity."""

from __future__ import annotations

import numpy as np
import pytest

from system_pc.errors import PerceptionConfigError
from system_pc.perception.acsd import LOST_COORDINATE, Acsd, AcsdConfig
from system_pc.perception.lane_model import LaneFit
from system_pc.perception.observation import MarkObservation


def observation(
    d: float = 0.5, psi: float = -0.02, kappa: float = 0.01, found: bool = True
) -> MarkObservation:
    rows = np.array([180, 150, 120])
    cols = np.array([[np.nan, 40.0, 100.0], [160.0, np.nan, 158.0], [300.0, 260.0, 220.0]])
    valid = np.isfinite(cols)
    fit = LaneFit(d, psi, kappa, 0.01, int(valid.sum()), 3, (kappa,) * 5) if found else None
    pred = np.where(valid, cols, 80.0)
    return MarkObservation(
        rows,
        cols,
        cols - 1,
        cols + 1,
        valid.astype(float),
        valid,
        pred,
        fit,
        found,
        True,
        False,
        0.9,
        8,
    )


def test_positions_are_normalised_across_the_image() -> None:
    a = Acsd.from_observation(observation(), 320)
    assert a.positions[1, 0] == pytest.approx(0.0)  # column 160 of 320 = centre
    assert a.positions[2, 0] == pytest.approx((300 - 160) / 160)
    assert np.isnan(a.positions[0, 0]) and not a.valid[0, 0]
    assert a.lateral_offset_m == 0.5 and a.heading_error_rad == -0.02 and a.curvature_1pm == 0.01
    assert a.road_found and a.confidence == pytest.approx(0.9)


def test_vector_layout() -> None:
    a = Acsd.from_observation(observation(), 320)
    v = a.vector()
    n = a.positions.size
    assert v.dtype == np.float32 and len(v) == 2 * n + 5
    np.testing.assert_allclose(v[:n], np.nan_to_num(a.positions).ravel(), atol=1e-6)
    np.testing.assert_array_equal(v[n : 2 * n], a.valid.ravel().astype(np.float32))
    np.testing.assert_allclose(v[2 * n :], [0.5, -0.02, 0.01, 1.0, 0.9], atol=1e-6)


def test_lateral_situations_run_from_the_left_edge() -> None:
    """The paper's R1 (left edge) .. R11 (right edge): bin 0 = vehicle far left (d > 0)."""
    cfg = AcsdConfig(lateral_bins=11, lateral_range_m=3.0)
    keys = [
        Acsd.from_observation(observation(d=d), 320).situation_key(cfg) for d in (2.9, 0.0, -2.9)
    ]
    assert keys == [0, 5, 10]
    beyond = Acsd.from_observation(observation(d=-7.0), 320).situation_key(cfg)
    assert beyond == 10  # clamped into the outermost bin
    # the situation vector counts bins, snapped to bin centres
    v = Acsd.from_observation(observation(d=0.1), 320).situation_vector(cfg)
    assert v.tolist() == [5.5, 0.0]
    assert cfg.dims == ("lateral", "lost") and cfg.dim == 2 and cfg.n_situations == 12


def test_granularity_multiplies_situations() -> None:
    cfg = AcsdConfig(lateral_bins=7, heading_bins=5, curvature_bins=3)
    assert cfg.n_situations == 7 * 5 * 3 + 1
    keys = set()
    for d in np.linspace(-2.9, 2.9, 7):
        for psi in np.linspace(-0.25, 0.25, 5):
            for k in (-0.04, 0.0, 0.04):
                keys.add(
                    Acsd.from_observation(observation(d=d, psi=psi, kappa=k), 320).situation_key(
                        cfg
                    )
                )
    assert keys == set(range(7 * 5 * 3))
    # the key numbers the same bins the vector counts
    a = Acsd.from_observation(observation(d=1.0, psi=0.1, kappa=-0.02), 320)
    v = a.situation_vector(cfg)
    i, j, m = (v[:3] - 0.5).astype(int)
    assert a.situation_key(cfg) == (i * 5 + j) * 3 + m


def test_unquantised_vector_is_continuous() -> None:
    cfg = AcsdConfig(lateral_bins=11, quantise=False)
    v1 = Acsd.from_observation(observation(d=0.30), 320).situation_vector(cfg)
    v2 = Acsd.from_observation(observation(d=0.31), 320).situation_vector(cfg)
    assert 0 < abs(v1[0] - v2[0]) < 0.1


def test_position_rows_describe_the_road_ahead() -> None:
    cfg = AcsdConfig(lateral_bins=1, position_rows=3, position_bins=8)
    assert cfg.dims == ("position0", "position1", "position2", "lost")
    v = Acsd.from_observation(observation(), 320).situation_vector(cfg)
    assert len(v) == 4 and np.all((v[:3] >= 0) & (v[:3] <= 8))


def test_lost_road_is_one_distant_situation() -> None:
    cfg = AcsdConfig()
    lost = Acsd.from_observation(observation(found=False), 320)
    assert not lost.road_found
    assert lost.situation_key(cfg) == cfg.n_situations - 1
    v = lost.situation_vector(cfg)
    assert v[-1] == LOST_COORDINATE and np.all(v[:-1] == 0)
    assert Acsd.lost(3, 16).situation_key(cfg) == cfg.n_situations - 1


@pytest.mark.parametrize(
    ("changes", "field"),
    [
        ({"lateral_bins": 0}, "lateral_bins"),
        ({"heading_range_rad": -1.0}, "heading_range_rad"),
        ({"quantise": 1}, "quantise"),
        ({"position_rows": 40}, "position_rows"),
        ({"lateral_bins": 2.5}, "lateral_bins"),
    ],
)
def test_bad_config_names_the_field(changes: dict[str, object], field: str) -> None:
    with pytest.raises(PerceptionConfigError, match=field):
        AcsdConfig(**changes)  # type: ignore[arg-type]
    with pytest.raises(PerceptionConfigError, match="unknown"):
        AcsdConfig.from_mapping({"bins": 3})
