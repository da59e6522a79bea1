"""The perception pipeline object: image or JPEG -> marks -> ACSD -> state, timings, bad input,
persistence."""

from __future__ import annotations

import numpy as np
import pytest

from bridge.frame import decode_frame, encode_frame
from simulator_pc.camera_config import CameraConfig
from simulator_pc.road import builtin_track
from simulator_pc.simulation import Simulation
from simulator_pc.vehicle import PRESETS
from system_pc.errors import KnowledgeError, PerceptionConfigError, PerceptionInputError
from system_pc.learning.situations import SituationConfig, SituationDatabase
from system_pc.perception.acsd import AcsdConfig
from system_pc.perception.pipeline import STAGES, Perception, PerceptionConfig, match_state


def frames(n: int, d0: float = 0.0) -> list[tuple[np.ndarray, float]]:
    sim = Simulation(builtin_track("gentle"), PRESETS["compact"], CameraConfig())
    sim.reset(np.random.default_rng(0))
    out = []
    for _ in range(n):
        out.append((sim.render(), sim.telemetry().lateral_offset_m))
        sim.step(0.002)
    return out


def test_process_gives_an_acsd_with_timings() -> None:
    p = Perception()
    for img, d in frames(10):
        res = p.process(img, travel_m=0.48)
        assert res.acsd.road_found
        assert abs(res.acsd.lateral_offset_m - d) < 0.1
        assert set(res.timings_s) == set(STAGES)
        assert all(t >= 0 for t in res.timings_s.values())
        assert res.timings_s["total"] >= res.timings_s["marks"]
    assert p.frames == 10 and p.counters["guided"] >= 8


def test_process_jpeg_through_the_video_codec() -> None:
    p = Perception()
    for seq, (img, d) in enumerate(frames(5)):
        jpeg, header = encode_frame(img, seq=seq, sim_time_s=0.04 * seq)
        frame = decode_frame(jpeg, header)  # what the System-PC receives
        res = p.process(frame.image)
        assert res.acsd.road_found and abs(res.acsd.lateral_offset_m - d) < 0.1
        res2 = p.process_jpeg(jpeg)  # or straight from the bytes, decoded to gray
        assert res2.timings_s["decode"] > 0 and res2.acsd.road_found


def test_bad_input_is_a_counted_clear_error() -> None:
    p = Perception()
    with pytest.raises(PerceptionInputError, match="does not match"):
        p.process(np.zeros((100, 100), dtype=np.uint8))
    with pytest.raises(PerceptionInputError, match="undecodable"):
        p.process_jpeg(b"\xff\xd8 not really a jpeg")
    with pytest.raises(PerceptionInputError):
        p.process_jpeg(b"")
    assert p.counters["rejected"] == 3
    img, _ = frames(1)[0]
    assert p.process(img).acsd.road_found  # and carries on


def test_match_state_grows_the_situation_database() -> None:
    acfg = AcsdConfig(lateral_bins=11)
    db = SituationDatabase(SituationConfig(dim=acfg.dim, new_radius=0.5))
    p = Perception(PerceptionConfig(acsd=acfg))
    states = []
    for img, _ in frames(20):
        res = p.process(img)
        m = match_state(res.acsd, db, acfg, k=3)
        states.append(m.state)
        assert m.neighbours[0][0] == m.state
    assert len(db) == len(set(states))
    assert len(db) <= 3  # the vehicle stays near the centre: one or two lateral bins
    before = len(db)
    m = match_state(p.process(np.full((240, 320, 3), 93, np.uint8)).acsd, db, acfg)  # road lost
    assert m.created and len(db) == before + 1
    assert (
        match_state(p.process(np.full((240, 320, 3), 93, np.uint8)).acsd, db, acfg).state == m.state
    )


def test_statistics_persist_through_arrays() -> None:
    p = Perception()
    for img, _ in frames(30):
        p.process(img, travel_m=0.48)
    arrays = p.to_arrays()
    assert all(k.startswith("marks.") for k in arrays)
    q = Perception.from_arrays(arrays)
    np.testing.assert_array_equal(q.statistics.prior, p.statistics.prior)
    bad = dict(arrays)
    bad["marks.prior"] = bad["marks.prior"][:1]
    with pytest.raises(KnowledgeError):
        Perception.from_arrays(bad)


def test_config_from_mapping_and_toml(tmp_path) -> None:  # type: ignore[no-untyped-def]
    cfg = PerceptionConfig.from_mapping(
        {
            "camera": {"height_m": 1.3},
            "marks": {"n_rows": 12},
            "acsd": {"lateral_bins": 5},
            "travel_per_frame_m": 0.48,
        }
    )
    assert cfg.marks.n_rows == 12 and cfg.acsd.lateral_bins == 5 and cfg.travel_per_frame_m == 0.48
    with pytest.raises(PerceptionConfigError, match="unknown"):
        PerceptionConfig.from_mapping({"camra": {}})
    with pytest.raises(PerceptionConfigError, match="travel_per_frame_m"):
        PerceptionConfig.from_mapping({"travel_per_frame_m": -1})
    path = tmp_path / "system.toml"
    path.write_text(
        "[perception.marks]\nsearch = 'tracking'\n[perception.camera]\npitch_deg = 8.5\n"
    )
    cfg = PerceptionConfig.from_toml(path)
    assert cfg.marks.search == "tracking" and cfg.camera.pitch_deg == 8.5
    path.write_text("[perception.marks]\nsearch = 'nonsense'\n")
    with pytest.raises(PerceptionConfigError, match=str(path)):
        PerceptionConfig.from_toml(path)


def test_640x480_camera() -> None:
    sim = Simulation(
        builtin_track("gentle"), PRESETS["van"], CameraConfig(width_px=640, height_px=480)
    )
    p = Perception(PerceptionConfig().__class__(camera=PerceptionConfig().camera.scaled(640, 480)))
    for _ in range(5):
        res = p.process(sim.render())
        assert res.acsd.road_found
        assert abs(res.acsd.lateral_offset_m - sim.telemetry().lateral_offset_m) < 0.1
        sim.step(0.0)
