"""Road-mark extraction: edge operators, guided search, the statistical database and its
persistence."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest

from bridge.noise.config import NoiseConfig
from bridge.noise.link import AnalogLink
from simulator_pc.camera import Camera
from simulator_pc.camera_config import CameraConfig
from simulator_pc.road import builtin_track
from system_pc.errors import KnowledgeError, PerceptionConfigError, PerceptionInputError
from system_pc.perception.camera_model import CameraModel
from system_pc.perception.candidates import find_candidates
from system_pc.perception.lane_model import LaneGeometry
from system_pc.perception.marks import MarkConfig, MarkDetector
from system_pc.perception.scan import ScanGeometry, scan_bands
from system_pc.perception.statistics import MarkStatistics

CAM = CameraModel()
CFG = MarkConfig()
GEOM = ScanGeometry.build(CAM, CFG, LaneGeometry())


def stripe_row(
    left: float, right: float, width: int = 320, dark: float = 85.0, bright: float = 235.0
) -> np.ndarray:
    """A row with a bright stripe over the continuous interval [left, right), area-sampled."""
    x0 = np.arange(width)
    cover = np.clip(np.minimum(x0 + 1, right) - np.maximum(x0, left), 0.0, 1.0)
    return (dark + (bright - dark) * cover).astype(np.float32)


def bands_with(rows: dict[int, tuple[float, float]], base: float = 85.0) -> np.ndarray:
    b = np.full((GEOM.n_rows, GEOM.width_px), base, dtype=np.float32)
    for r, (lo, hi) in rows.items():
        b[r] = stripe_row(lo, hi, dark=base)
    return b


def test_stripe_centre_and_edges_to_sub_pixel() -> None:
    r = 6
    w = GEOM.mark_px[r]
    lo = 100.3
    cand = find_candidates(bands_with({r: (lo, lo + w)}), GEOM, CFG)
    c = cand.centre_px[r][cand.present[r]]
    assert len(c) == 1
    assert c[0] == pytest.approx(lo + w / 2, abs=0.15)
    assert cand.left_px[r][cand.present[r]][0] == pytest.approx(lo, abs=0.3)
    assert cand.right_px[r][cand.present[r]][0] == pytest.approx(lo + w, abs=0.3)
    assert cand.count == 1  # nothing on the empty rows


def test_brightness_and_contrast_drift_change_nothing() -> None:
    b = bands_with({3: (50.2, 60.1), 9: (200.7, 205.0)})
    rng = np.random.default_rng(0)
    b = b + rng.normal(0, 2.0, b.shape).astype(np.float32)
    ref = find_candidates(b, GEOM, CFG)
    drifted = find_candidates((0.6 * b + 40.0).astype(np.float32), GEOM, CFG)
    np.testing.assert_array_equal(ref.present, drifted.present)
    np.testing.assert_allclose(
        ref.centre_px[ref.present], drifted.centre_px[drifted.present], atol=1e-6
    )


def test_a_step_edge_is_not_a_mark() -> None:
    b = np.full((GEOM.n_rows, GEOM.width_px), 85.0, dtype=np.float32)
    b[:, 200:] = 140.0  # asphalt to bright verge: one edge only
    assert find_candidates(b, GEOM, CFG).count == 0


def test_a_mark_cut_by_the_border_is_not_a_candidate() -> None:
    r = 2
    w = GEOM.mark_px[r]
    cand = find_candidates(bands_with({r: (320 - w / 2, 330.0)}), GEOM, CFG)
    assert cand.count == 0


def test_noise_alone_gives_few_candidates() -> None:
    rng = np.random.default_rng(1)
    b = (85.0 + rng.normal(0, 9.0, (GEOM.n_rows, GEOM.width_px))).astype(np.float32)
    assert find_candidates(b, GEOM, CFG).count <= 3


def render(
    track: str, s: float, d: float, dpsi: float, color: str = "gray"
) -> tuple[np.ndarray, np.ndarray, float, float]:
    road = builtin_track(track)
    cam = Camera(CameraConfig(color=color))
    x, y = road.to_world(s, d)
    yaw = float(road.heading_at(s)) + dpsi
    img = cam.render(road, float(x), float(y), yaw)
    gt = cam.ground_truth(road, float(x), float(y), yaw).centre_columns()
    return img, gt, d, road.heading_error(s, yaw)


def _assert_marks_match_truth(obs: Any, gt: np.ndarray, det: MarkDetector) -> np.ndarray:
    """At least 10 marks found on the scan rows, median error < 0.4 px, max < 2 px, and a fit;
    returns the truth on the scan rows."""
    truth = gt[:, det.geometry.rows_px]
    ok = obs.valid & np.isfinite(truth)
    assert np.count_nonzero(ok) >= 10
    err = np.abs(obs.columns_px[ok] - truth[ok])
    assert np.median(err) < 0.4 and np.max(err) < 2.0
    assert obs.fit is not None
    return truth


@pytest.mark.parametrize(
    ("track", "s", "d", "dpsi"),
    [("gentle", 20.0, 0.0, 0.0), ("gentle", 150.0, 1.0, -0.05), ("twisty", 300.0, -0.8, 0.04)],
)
def test_full_search_on_a_rendered_frame(track: str, s: float, d: float, dpsi: float) -> None:
    img, gt, d_true, psi_true = render(track, s, d, dpsi)
    det = MarkDetector(CAM, MarkConfig(search="full"))
    obs = det.detect(scan_bands(img, det.geometry))
    assert obs.found and obs.full_search and not obs.guided
    truth = _assert_marks_match_truth(obs, gt, det)
    assert obs.fit is not None
    # one frame from scratch: the road under the vehicle is not in view, so an S-bend's changing
    # curvature trades against heading and offset (tracking over frames does much better)
    assert abs(obs.fit.lateral_offset_m - d_true) < 0.2
    assert abs(obs.fit.heading_error_rad - psi_true) < 0.06
    # nothing found where the truth has no mark (dash gaps, out of view)
    assert not np.any(obs.valid & ~np.isfinite(truth))


def test_colour_and_gray_images_give_the_same_marks() -> None:
    gray, _, _, _ = render("gentle", 40.0, 0.3, 0.0, "gray")
    bgr, _, _, _ = render("gentle", 40.0, 0.3, 0.0, "bgr")
    a = MarkDetector(CAM).detect(scan_bands(gray, GEOM))
    b = MarkDetector(CAM).detect(scan_bands(bgr, GEOM))
    assert a.fit is not None and b.fit is not None
    assert abs(a.fit.lateral_offset_m - b.fit.lateral_offset_m) < 0.02


def drive_frames(
    n: int, preset: str = "clean", track: str = "mixed"
) -> list[tuple[np.ndarray, float]]:
    """n consecutive frames of a vehicle weaving about the centreline (0.48 m a frame), and the
    true offsets.

    The heading follows the weave (d' = dd/ds), so the motion is what a vehicle would drive.
    """
    road = builtin_track(track)
    cam = Camera(CameraConfig(color="bgr"))
    link = AnalogLink(NoiseConfig.preset(preset), np.random.default_rng(3))
    out = []
    for k in range(n):
        s = 30.0 + 0.48 * k
        d = 0.8 * math.sin(k / 15.0)
        x, y = road.to_world(s, d)
        yaw = float(road.heading_at(s)) + math.atan(0.8 / 15.0 / 0.48 * math.cos(k / 15.0))
        img, _ = link.apply(cam.render(road, float(x), float(y), yaw))
        out.append((img, d))
    return out


def test_guided_search_takes_over_and_learns() -> None:
    det = MarkDetector(CAM, MarkConfig(min_count=10))
    frames = drive_frames(80)
    guided = 0
    for img, d in frames:
        obs = det.detect(scan_bands(img, det.geometry), travel_m=0.48)
        assert obs.found and obs.fit is not None
        assert abs(obs.fit.lateral_offset_m - d) < 0.2
        guided += obs.guided
    assert guided >= 70  # after the first frame the window search does the work
    assert det.counters["full_search"] <= 10
    stats = det.statistics
    assert stats.n_frames > 50
    lo, hi, ready, _ = stats.temporal_windows()
    # the learned windows are much narrower than a full row
    assert np.any(ready)
    assert np.all((hi - lo)[ready] < 0.3 * CAM.width_px)


def test_tracking_without_statistics_and_full_mode() -> None:
    frames = drive_frames(20)
    for mode in ("tracking", "full"):
        det = MarkDetector(CAM, MarkConfig(search=mode))
        for img, d in frames:
            obs = det.detect(scan_bands(img, det.geometry))
            assert obs.found and obs.fit is not None and abs(obs.fit.lateral_offset_m - d) < 0.2
        assert det.statistics.n_frames == 0  # no database outside "statistics" mode
        if mode == "full":
            assert det.counters["guided"] == 0


def test_noisy_svideo_frames_are_tracked() -> None:
    det = MarkDetector(CAM)
    for img, d in drive_frames(40, "svideo"):
        obs = det.detect(scan_bands(img, det.geometry), travel_m=0.48)
        assert obs.found and obs.fit is not None
        assert abs(obs.fit.lateral_offset_m - d) < 0.25


def test_reset_forces_a_full_search() -> None:
    det = MarkDetector(CAM)
    frames = drive_frames(3)
    for img, _ in frames:
        det.detect(scan_bands(img, det.geometry))
    det.reset()
    obs = det.detect(scan_bands(frames[0][0], det.geometry))
    assert obs.full_search and obs.found


@pytest.mark.parametrize(
    ("s", "d", "dpsi"), [(60.0, 0.9, -0.04), (140.0, -1.2, 0.05), (90.0, 0.0, 0.0)]
)
def test_an_episode_start_with_a_trained_database_needs_no_full_search(
    s: float, d: float, dpsi: float
) -> None:
    cfg = MarkConfig(seeded_search=True, seed_min_frames=40)
    det = MarkDetector(CAM, cfg)
    for img, _ in drive_frames(60):
        det.detect(scan_bands(img, det.geometry), travel_m=0.48)
    assert det.statistics.n_frames >= 40
    det.reset()  # a new episode at another pose: no previous frame to follow
    img, gt, d_true, psi_true = render("mixed", s, d, dpsi)
    obs = det.detect(scan_bands(img, det.geometry))
    assert obs.found and obs.guided and not obs.full_search, det.last_trigger
    assert det.last_trigger == "seeded:start"
    truth = _assert_marks_match_truth(obs, gt, det)
    assert obs.fit is not None
    assert abs(obs.fit.lateral_offset_m - d_true) < 0.2
    assert abs(obs.fit.heading_error_rad - psi_true) < 0.06
    # no solid line where the truth has none (the guided search, seeded or not, may take the
    # end of a centre dash on the farthest rows where the truth already sees the gap)
    assert not np.any((obs.valid & ~np.isfinite(truth))[[0, 2]])


def test_an_untrained_database_falls_back_to_the_full_search() -> None:
    for cfg in (MarkConfig(seeded_search=True, seed_min_frames=40), MarkConfig(seed_min_frames=1)):
        det = MarkDetector(CAM, cfg)
        frames = drive_frames(5)
        for img, _ in frames:
            det.detect(scan_bands(img, det.geometry), travel_m=0.48)
        det.reset()
        obs = det.detect(scan_bands(frames[0][0], det.geometry))
        assert obs.full_search and obs.found and not obs.guided
        assert det.last_trigger == "start"
        assert det.counters.get("seeded", 0) == 0


def test_lost_road() -> None:
    det = MarkDetector(CAM)
    grass = np.full((240, 320), 93, dtype=np.uint8)
    obs = det.detect(scan_bands(grass, det.geometry))
    assert not obs.found and obs.fit is None and not obs.valid.any()
    assert det.counters["lost"] == 1


def learned_statistics() -> MarkStatistics:
    det = MarkDetector(CAM, MarkConfig(min_count=5))
    for img, _ in drive_frames(30):
        det.detect(scan_bands(img, det.geometry), travel_m=0.48)
    return det.statistics


def test_statistics_round_trip() -> None:
    stats = learned_statistics()
    arrays = stats.to_arrays()
    back = MarkStatistics.from_arrays(arrays, MarkConfig(min_count=5))
    for name in ("prior", "vertical", "temporal"):
        np.testing.assert_array_equal(getattr(back, name), getattr(stats, name))
    assert back.n_frames == stats.n_frames
    stats.refresh()  # derived windows are refreshed in batches: compare them fresh
    back.refresh()
    for a, b in zip(back.temporal_windows(), stats.temporal_windows(), strict=True):
        np.testing.assert_array_equal(a, b)
    # a detector resumes with the learned statistics
    det = MarkDetector(CAM, MarkConfig(min_count=5), statistics=back)
    assert det.statistics is back


@pytest.mark.parametrize(
    "damage",
    [
        lambda a: a.pop("prior"),
        lambda a: a.__setitem__("temporal", a["temporal"][:, :2]),
        lambda a: a.__setitem__("prior", -a["prior"]),
        lambda a: a.__setitem__("meta", np.array([99, 1, 2, 3, 4, 5])),
        lambda a: a.__setitem__("vertical", np.full_like(a["vertical"], np.nan)),
        lambda a: a.__setitem__("meta", "garbage"),
    ],
)
def test_damaged_statistics_are_refused(damage) -> None:  # type: ignore[no-untyped-def]
    arrays = learned_statistics().to_arrays()
    damage(arrays)
    with pytest.raises(KnowledgeError):
        MarkStatistics.from_arrays(arrays, MarkConfig(min_count=5))


def test_statistics_from_another_setup_are_refused() -> None:
    arrays = MarkStatistics(GEOM.n_rows, 320, CFG).to_arrays()
    with pytest.raises(KnowledgeError, match="bins"):
        MarkStatistics.from_arrays(arrays, MarkConfig(statistics_bins=20))
    other = MarkStatistics(GEOM.n_rows + 2, 320, CFG)
    with pytest.raises(PerceptionConfigError, match="scan rows"):
        MarkDetector(CAM, CFG, statistics=other)


def test_forgetting_keeps_counts_bounded() -> None:
    stats = MarkStatistics(GEOM.n_rows, 320, MarkConfig(forget_count=100.0, min_count=5))
    cols = np.tile(np.linspace(60, 260, 3)[:, None], (1, GEOM.n_rows))
    valid = np.ones(cols.shape, dtype=bool)
    for _ in range(400):
        stats.learn(cols, valid, cols)
    stats.refresh()
    assert stats.prior.sum(axis=-1).max() <= 100.0
    assert stats.temporal.sum(axis=-1).max() <= 100.0


def test_bad_images_are_refused() -> None:
    with pytest.raises(PerceptionInputError, match="does not match"):
        scan_bands(np.zeros((480, 640), dtype=np.uint8), GEOM)
    with pytest.raises(PerceptionInputError, match="uint8"):
        scan_bands(np.zeros((240, 320), dtype=np.float32), GEOM)
    with pytest.raises(PerceptionInputError, match="3 channels"):
        scan_bands(np.zeros((240, 320, 4), dtype=np.uint8), GEOM)
    with pytest.raises(PerceptionInputError):
        scan_bands("not an image", GEOM)  # type: ignore[arg-type]


def test_scan_rows_follow_the_field_and_configuration() -> None:
    assert np.all(GEOM.rows_px % 2 == 0)
    odd = ScanGeometry.build(CAM, MarkConfig(field="odd"), LaneGeometry())
    assert np.all(odd.rows_px % 2 == 1)
    explicit = ScanGeometry.build(CAM, MarkConfig(rows_px=(200, 150, 120)), LaneGeometry())
    assert explicit.rows_px.tolist() == [200, 150, 120]
    assert np.all(np.diff(GEOM.rows_px) < 0)  # nearest first


@pytest.mark.parametrize(
    ("changes", "field"),
    [
        ({"search": "magic"}, "search"),
        ({"field": "top"}, "field"),
        ({"n_rows": 1}, "n_rows"),
        ({"near_m": 30.0}, "near_m"),
        ({"band_rows": 2}, "band_rows"),
        ({"rows_px": (5,)}, "rows_px"),
        ({"threshold_sigma": -1.0}, "threshold_sigma"),
        ({"statistics_bins": 2}, "statistics_bins"),
        ({"forget_count": 10.0}, "forget_count"),
    ],
)
def test_bad_mark_config_names_the_field(changes: dict[str, object], field: str) -> None:
    with pytest.raises(PerceptionConfigError, match=field):
        MarkConfig(**changes)  # type: ignore[arg-type]
    with pytest.raises(PerceptionConfigError, match="unknown"):
        MarkConfig.from_mapping({"serach": "full"})


def test_rows_outside_the_image_are_refused() -> None:
    with pytest.raises(PerceptionConfigError, match="rows_px"):
        ScanGeometry.build(CAM, MarkConfig(rows_px=(100, 250)), LaneGeometry())
