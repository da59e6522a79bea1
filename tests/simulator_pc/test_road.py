"""Roads: Frenet conversions, built-in courses, the generator and the track-file format."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from simulator_pc.errors import TrackFileError
from simulator_pc.road import (
    BUILTIN_TRACKS,
    GeneratorConfig,
    Road,
    builtin_track,
    generate_road,
    load_track,
)

TRACKS = {name: builtin_track(name) for name in BUILTIN_TRACKS}


def test_straight_road_frenet_is_the_identity() -> None:
    road = Road.from_curvature(np.zeros(401), closed=False)  # 100 m straight along +x
    s, d = road.to_frenet(np.array([10.0, 55.5]), np.array([1.25, -2.0]))
    np.testing.assert_allclose(s, [10.0, 55.5], atol=1e-9)
    np.testing.assert_allclose(d, [1.25, -2.0], atol=1e-9)  # left of the road is positive
    x, y = road.to_world(20.0, 1.0)
    assert (float(x), float(y)) == pytest.approx((20.0, 1.0))


def test_arc_curvature_and_heading() -> None:
    r = 40.0
    road = Road.from_curvature(np.full(801, 1 / r), closed=False)  # a left-hand arc of 200 m
    assert float(road.curvature_at(100.0)) == pytest.approx(1 / r)
    assert float(road.heading_at(100.0)) == pytest.approx(100.0 / r, abs=1e-9)
    # the centre of the circle is at (0, r): samples lie on the circle; between samples the
    # linear interpolation cuts the chord by at most the sagitta ds^2 / (8 r)
    np.testing.assert_allclose(np.hypot(road.x, road.y - r), r, atol=1e-6)
    x, y = road.to_world(np.linspace(0, 200, 57), 0.0)
    np.testing.assert_allclose(np.hypot(x, y - r), r, atol=0.25**2 / (8 * r) + 1e-9)
    # a point at offset d to the left is r - d from the centre
    x, y = road.to_world(77.0, 2.0)
    assert math.hypot(float(x), float(y) - r) == pytest.approx(r - 2.0, abs=1e-6)  # on a sample


@pytest.mark.parametrize("name", BUILTIN_TRACKS)
def test_builtin_circuits_close_smoothly(name: str) -> None:
    road = TRACKS[name]
    assert road.closed
    assert math.hypot(road.x[-1] - road.x[0], road.y[-1] - road.y[0]) < 1e-6
    assert abs(road.theta[-1] - road.theta[0]) == pytest.approx(2 * math.pi, abs=1e-6)
    # no kinks: heading changes by less than max curvature * spacing between samples
    dth = np.abs(np.diff(road.theta))
    assert dth.max() <= road.max_abs_curvature_1pm * 0.25 * 1.5 + 1e-9


def test_builtin_courses_rise_in_difficulty() -> None:
    k = [TRACKS[n].max_abs_curvature_1pm for n in BUILTIN_TRACKS]
    assert k == sorted(k) and k[0] < k[-1]


@settings(max_examples=200, deadline=None)
@given(
    name=st.sampled_from(BUILTIN_TRACKS),
    s=st.floats(0.0, 1.0),
    d=st.floats(-4.0, 4.0),
)
def test_frenet_round_trip(name: str, s: float, d: float) -> None:
    road = TRACKS[name]
    s_m = s * road.length_m * 0.999
    x, y = road.to_world(s_m, d)
    s2, d2 = road.to_frenet(float(x), float(y))
    assert abs(road.progress(s_m, float(s2))) < 5e-3
    assert float(d2) == pytest.approx(d, abs=5e-3)


def test_heading_error_wraps_and_signs() -> None:
    road = TRACKS["gentle"]
    th = float(road.heading_at(10.0))
    assert road.heading_error(10.0, th + 0.1) == pytest.approx(0.1)
    assert road.heading_error(10.0, th - 0.1 + 2 * math.pi) == pytest.approx(-0.1)


def test_progress_across_the_seam() -> None:
    road = TRACKS["gentle"]
    assert road.progress(road.length_m - 1.0, 0.5) == pytest.approx(1.5)
    assert road.progress(0.5, road.length_m - 1.0) == pytest.approx(-1.5)


@pytest.mark.parametrize("closed", [True, False])
@pytest.mark.parametrize("seed", [1, 2, 3])
def test_generator_honours_limits_and_is_seeded(closed: bool, seed: int) -> None:
    cfg = GeneratorConfig(
        seed=seed,
        length_m=500.0,
        max_curvature_1pm=0.04,
        max_curvature_rate_1pm2=0.005,
        closed=closed,
    )
    a, b = generate_road(cfg), generate_road(cfg)
    np.testing.assert_array_equal(a.x, b.x)
    assert a.max_abs_curvature_1pm <= 0.04 + 1e-9
    assert np.max(np.abs(np.diff(a.kappa))) / 0.25 <= 0.005 + 1e-9
    assert a.length_m == pytest.approx(500.0, rel=0.05)
    c = generate_road(GeneratorConfig(seed=seed + 100, length_m=500.0, closed=closed))
    assert not np.array_equal(a.x[: len(c.x)], c.x[: len(a.x)])


def test_dashes_follow_the_mark_spec() -> None:
    road = TRACKS["gentle"]
    spec = road.mark_spec
    s = np.arange(0, 90, 0.01)
    painted = road.is_dash(s)
    assert painted.mean() == pytest.approx(spec.dash_m / spec.period_m, abs=0.01)


def _write(tmp_path: Path, text: str) -> Path:
    p = tmp_path / "track.toml"
    p.write_text(text, encoding="utf-8")
    return p


def test_track_file_segments_and_points(tmp_path: Path) -> None:
    road = load_track(
        _write(
            tmp_path,
            """
[track]
closed = false
lane_width_m = 3.5
[marks]
dash_m = 2.0
gap_m = 4.0
[[segment]]
kind = "straight"
length_m = 30
[[segment]]
kind = "arc"
length_m = 31.4159265
radius_m = -20.0
""",
        )
    )
    assert road.name == "track" and not road.closed
    assert road.length_m == pytest.approx(61.5, abs=0.3)
    assert road.half_width_m == 3.5 and road.mark_spec.period_m == 6.0
    assert float(road.heading_at(road.length_m)) == pytest.approx(-math.pi / 2, abs=0.02)
    pts = load_track(
        _write(
            tmp_path,
            """
[track]
closed = true
[centreline]
points_m = [[0, 0], [100, 0], [100, 80], [0, 80]]
""",
        )
    )
    assert pts.closed and pts.length_m > 300


@pytest.mark.parametrize(
    ("text", "needle"),
    [
        ("[track]\nclosed = true\n", "exactly one way"),
        ("closed = true\n", "'[track]' is missing"),
        (
            "[track]\nclosed = 'yes'\n[[segment]]\nkind='straight'\nlength_m=5\n",
            "'track.closed': expected true or false, got 'yes'",
        ),
        ("[track]\nclosed = false\n[[segment]]\nkind='spiral'\nlength_m=5\n", "'segment[0].kind'"),
        (
            "[track]\nclosed = false\n[[segment]]\nkind='arc'\nlength_m=5\n",
            "'segment[0].radius_m' is missing",
        ),
        (
            "[track]\nclosed = false\n[[segment]]\nkind='straight'\nlength_m=-5\n",
            "'segment[0].length_m' must be > 0",
        ),
        (
            "[track]\nclosed = true\n[[segment]]\nkind='straight'\nlength_m=50\n",
            "must end where it starts",
        ),
        ("[track]\nclosed = true\nlane_width_m = 0.5\n[generator]\nseed=1\n", "lane_width_m"),
        ("[track]\nclosed = true\n[marks]\nwidth_m = 5.0\n[generator]\nseed=1\n", "table 'marks'"),
        ("[track\nclosed = true\n", "not valid TOML"),
        # non-finite and absurd lengths: no OverflowError, no terabyte allocation
        (
            "[track]\nclosed = false\n[[segment]]\nkind='straight'\nlength_m=inf\n",
            "'segment[0].length_m': expected a finite number, got inf",
        ),
        (
            "[track]\nclosed = false\n[[segment]]\nkind='straight'\nlength_m=nan\n",
            "'segment[0].length_m': expected a finite number, got nan",
        ),
        (
            "[track]\nclosed = false\n[[segment]]\nkind='straight'\nlength_m=1e12\n",
            "'segment[0].length_m' must be > 0 and <= 100000 m",
        ),
        (
            "[track]\nclosed = false\n" + "[[segment]]\nkind='straight'\nlength_m=60000\n" * 2,
            "'segment[1].length_m': the segments add up to more than 100000 m",
        ),
        (
            "[track]\nclosed = false\n[[segment]]\nkind='arc'\nlength_m=10\nradius_m=nan\n",
            "'segment[0].radius_m': expected a finite number",
        ),
        (
            "[track]\nclosed = false\n[[segment]]\nkind='clothoid'\nlength_m=10\n"
            "curvature_start_1pm=0\ncurvature_end_1pm=nan\n",
            "'segment[0].curvature_end_1pm'",
        ),
        (
            "[track]\nclosed = false\nx0_m = inf\n[[segment]]\nkind='straight'\nlength_m=10\n",
            "'track.x0_m': expected a finite number",
        ),
        ("segment = [5]\n[track]\nclosed = false\n", "'segment[0]' must be a table"),
        ("centreline = 5\n[track]\nclosed = true\n", "'centreline' must be a table, got 5"),
        (
            "[track]\nclosed = true\n[centreline]\npoints_m = [[0, 0], [100, 'a'], [0, 100]]\n",
            "'centreline.points_m[1][1]': expected a number, got 'a'",
        ),
        (
            "[track]\nclosed = true\n[centreline]\npoints_m = [[0, 0], [100, inf], [0, 100]]\n",
            "'centreline.points_m[1][1]': expected a finite number",
        ),
        (
            "[track]\nclosed = true\n[centreline]\npoints_m = [[0, 0], [1e9, 0], [0, 1e9]]\n",
            "more than 100000 m",
        ),
        (
            "[track]\nclosed = true\n[generator]\nlength_m = inf\n",
            "'generator.length_m': expected a finite number",
        ),
        (
            "[track]\nclosed = true\n[generator]\nlength_m = 1e12\n",
            "generator.length_m: must be in [50, 100000], got 1000000000000.0",
        ),
        (
            "[track]\nclosed = true\nstart_s_m = -3.0\n[generator]\nseed = 1\n",
            "'track.start_s_m' must be in [0,",
        ),
        (
            "[track]\nclosed = true\n[marks]\ndash_m = inf\n[generator]\nseed = 1\n",
            "'marks.dash_m': expected a finite number",
        ),
        # a misspelt key would silently fall back to its default: named instead
        (
            "[track]\nclosed = true\nlane_widht_m = 3.5\n[generator]\nseed = 1\n",
            "unknown field(s) 'track.lane_widht_m'",
        ),
        (
            "[track]\nclosed = false\n[[segment]]\nkind='arc'\nlength_m=10\nradius=40\n",
            "unknown field(s) 'segment[0].radius'",
        ),
        (
            "[track]\nclosed = false\n[[segment]]\nkind='straight'\nlength_m=10\nradius_m=40\n",
            "unknown field(s) 'segment[0].radius_m'",
        ),
        (
            "[track]\nclosed = true\n[marks]\ngap = 6\n[generator]\nseed = 1\n",
            "unknown field(s) 'marks.gap'",
        ),
        ("[track]\nclosed = true\n[generator]\nseeds = 1\n", "unknown field(s) 'generator.seeds'"),
        (
            "[track]\nclosed = true\n[centreline]\npoints = [[0, 0], [1, 0]]\n",
            "unknown field(s) 'centreline.points'",
        ),
        ("[track]\nclosed = true\n[generater]\nseed = 1\n", "unknown field(s) 'generater'"),
    ],
)
def test_malformed_track_files_name_file_field_and_problem(
    tmp_path: Path, text: str, needle: str
) -> None:
    p = _write(tmp_path, text)
    with pytest.raises(TrackFileError) as err:
        load_track(p)
    assert str(p) in str(err.value)
    assert needle in str(err.value)


def test_missing_track_file(tmp_path: Path) -> None:
    with pytest.raises(TrackFileError, match="cannot read"):
        load_track(tmp_path / "nope.toml")
    with pytest.raises(TrackFileError, match="unknown built-in track"):
        builtin_track("monaco")


@settings(max_examples=200, deadline=None)
@given(
    name=st.sampled_from(BUILTIN_TRACKS),
    s=st.floats(0.0, 1.0),
    d=st.floats(-4.0, 4.0),
    off=st.floats(-3.0, 3.0),
)
def test_tracked_frenet_agrees_with_the_global_search(
    name: str, s: float, d: float, off: float
) -> None:
    road = TRACKS[name]
    s_m = s * road.length_m * 0.999
    x, y = road.to_world(s_m, d)
    s_near, d_near = road.to_frenet_near(float(x), float(y), s_m + off)  # a hint a few metres off
    assert abs(road.progress(s_m, s_near)) < 5e-3
    assert d_near == pytest.approx(d, abs=5e-3)
