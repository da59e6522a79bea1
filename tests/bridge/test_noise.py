"""The analog noise model: config validation, properties of the chain, and each effect's physics."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from bridge.errors import FrameError, LinkConfigError
from bridge.noise.config import PRESET_ORDER, PRESETS, NoiseConfig
from bridge.noise.line_pass import Frame, Lines, Pixels, Raster
from bridge.noise.link import AnalogLink, psnr_db
from bridge.noise.record import Effect, FieldMode, NoiseRecord
from bridge.video_tool import road_pattern


def _frames(n: int, w: int = 320, h: int = 240, step: float = 0.08) -> list[np.ndarray]:
    return [road_pattern(w, h, i * step) for i in range(n)]


# ------------------------------------------------------------------------------ config
def test_presets_exist_and_default() -> None:
    assert set(PRESET_ORDER) == set(PRESETS) == {"clean", "svideo", "camera-on-monitor", "harsh"}
    assert NoiseConfig.preset("svideo") is PRESETS["svideo"]
    assert AnalogLink(rng=np.random.default_rng(0)).config.name == "svideo"
    assert PRESETS["clean"].is_clean and not PRESETS["svideo"].is_clean


def test_unknown_preset_lists_the_valid_ones() -> None:
    with pytest.raises(LinkConfigError, match="camera-on-monitor"):
        NoiseConfig.preset("vhs")


def test_from_mapping() -> None:
    cfg = NoiseConfig.from_mapping({"preset": "harsh", "noise_sigma_levels": 3.0})
    assert cfg.noise_sigma_levels == 3.0 and cfg.name == "custom"
    assert cfg.tear_prob == PRESETS["harsh"].tear_prob
    assert NoiseConfig.from_mapping({}) == PRESETS["svideo"]
    with pytest.raises(LinkConfigError, match="noise_sigma"):
        NoiseConfig.from_mapping({"noise_sigma": 3.0})
    with pytest.raises(LinkConfigError, match="noise.jitter_rms_px"):
        NoiseConfig.from_mapping({"jitter_rms_px": -1.0})
    with pytest.raises(LinkConfigError, match="noise.dropout_prob"):
        NoiseConfig.from_mapping({"dropout_prob": 1.5})
    with pytest.raises(LinkConfigError, match="noise.interlace"):
        NoiseConfig.from_mapping({"interlace": "paused"})
    with pytest.raises(LinkConfigError, match="noise.drift_gain_rel"):
        NoiseConfig(drift_gain_rel="a lot")  # type: ignore[arg-type]
    with pytest.raises(LinkConfigError):
        NoiseConfig.from_mapping(["svideo"])


def test_bandwidth_formula() -> None:
    # 5 MHz over a 52 us line = 260 cycles = "about 520 samples a line"; at 520 px the -3 dB
    # point of the Gaussian sits at Nyquist (0.5 cycles/px): sigma = sqrt(ln2/4)/(pi*0.5)
    cfg = PRESETS["svideo"]
    assert cfg.luma_bandwidth_mhz * cfg.active_line_us == pytest.approx(260.0)
    sigma = cfg.luma_sigma_px(520)
    assert sigma == pytest.approx(math.sqrt(math.log(2) / 4) / (math.pi * 0.5))
    assert math.exp(-2 * math.pi**2 * sigma**2 * 0.5**2) == pytest.approx(1 / math.sqrt(2))
    assert cfg.chroma_sigma_px(640) / cfg.luma_sigma_px(640) == pytest.approx(5.0 / 1.3)


def test_link_needs_a_generator() -> None:
    with pytest.raises(LinkConfigError):
        AnalogLink(PRESETS["svideo"])


@pytest.mark.parametrize(
    "bad",
    [np.zeros((8, 8), np.float32), np.zeros((8, 8, 4), np.uint8), np.zeros((1, 8), np.uint8)],
)
def test_bad_images_are_rejected(bad: np.ndarray) -> None:
    with pytest.raises(FrameError):
        AnalogLink.from_seed("svideo", 0).apply(bad)


# ------------------------------------------------------------------------------ properties
@settings(max_examples=40, deadline=None)
@given(
    preset=st.sampled_from(PRESET_ORDER),
    seed=st.integers(0, 2**32 - 1),
    w=st.integers(8, 96),
    h=st.integers(8, 72),
    gray=st.booleans(),
)
def test_shape_dtype_bounds_and_record(preset: str, seed: int, w: int, h: int, gray: bool) -> None:
    img = road_pattern(max(w, 16), max(h, 16), seed % 7)[:h, :w]
    if gray:
        img = np.ascontiguousarray(img[:, :, 1])
    link = AnalogLink.from_seed(preset, seed)
    cfg = link.config
    for _ in range(3):
        out, rec = link.apply(img)
        assert out.shape == img.shape and out.dtype == np.uint8
        assert out is not img and not np.shares_memory(out, img)
        assert isinstance(rec, NoiseRecord) and rec.preset == preset
        assert NoiseRecord.unpack(rec.pack()) == NoiseRecord.unpack(rec.pack())
        assert rec.noise_sigma_levels == cfg.noise_sigma_levels
        # drift and flicker stay bounded: 6 sigma of each
        assert abs(rec.gain - 1) <= 6 * (cfg.drift_gain_rel + cfg.flicker_rel) + 1e-6
        assert abs(rec.offset_levels) <= 6 * cfg.drift_offset_levels + 1e-6
        assert 0 <= rec.dropout_lines <= cfg.dropout_max_lines
        assert -1 <= rec.tear_row < h
        assert (rec.tear_row >= 0) == bool(rec.effects & Effect.TEAR)


def test_clean_is_an_exact_copy() -> None:
    img = road_pattern(320, 240, 1.0)
    out, rec = AnalogLink.from_seed("clean", 3).apply(img)
    assert np.array_equal(out, img) and out is not img
    assert rec == NoiseRecord(preset="clean")


@pytest.mark.parametrize("preset", PRESET_ORDER)
def test_same_seed_same_frames(preset: str) -> None:
    frames = _frames(6)
    a = AnalogLink.from_seed(preset, 42)
    b = AnalogLink.from_seed(preset, 42)
    for f in frames:
        (oa, ra), (ob, rb) = a.apply(f), b.apply(f)
        assert np.array_equal(oa, ob) and ra == rb
    if preset != "clean":
        c = AnalogLink.from_seed(preset, 43)
        outs = [c.apply(f)[0] for f in frames]
        d = AnalogLink.from_seed(preset, 42)
        assert any(not np.array_equal(d.apply(f)[0], o) for f, o in zip(frames, outs, strict=True))


@pytest.mark.parametrize("size", [(320, 240), (640, 480)])
def test_harsher_presets_degrade_more(size: tuple[int, int]) -> None:
    frames = _frames(12, *size)
    mean_psnr = {}
    for preset in PRESET_ORDER:
        link = AnalogLink.from_seed(preset, 7)
        values = [psnr_db(f, link.apply(f)[0]) for f in frames]
        mean_psnr[preset] = float(np.mean(values))
    assert mean_psnr["clean"] == math.inf
    ordered = [mean_psnr[p] for p in PRESET_ORDER]
    for milder, harsher in zip(ordered, ordered[1:], strict=False):
        assert milder > harsher + 1.0, mean_psnr


def test_psnr_db() -> None:
    a = np.zeros((4, 4), np.uint8)
    b = a.copy()
    assert psnr_db(a, b) == math.inf
    b[0, 0] = 16  # mse = 256 / 16 = 16
    assert psnr_db(a, b) == pytest.approx(10 * math.log10(255**2 / 16))


# ------------------------------------------------------------------------------ effects
def _only(**params: object) -> AnalogLink:
    return AnalogLink(NoiseConfig(**params), np.random.default_rng(5))  # type: ignore[arg-type]


def test_luma_bandwidth_is_minus_3_db_at_5_mhz() -> None:
    """A 5 MHz sinusoid (260 cycles over the active line) comes out at 1/sqrt(2) amplitude."""
    w = 640
    x = np.arange(w)
    f_c = 260.0 / w  # cycles per pixel
    row = 128 + 100 * np.cos(2 * np.pi * f_c * x)
    img = np.tile(np.rint(row).astype(np.uint8), (16, 1))
    out, rec = _only(luma_bandwidth_mhz=5.0).apply(img)
    assert rec.effects == Effect.LUMA_BANDLIMIT
    amp_in = np.abs(np.fft.rfft(img[8].astype(float) - 128))[260]
    amp_out = np.abs(np.fft.rfft(out[8].astype(float) - 128))[260]
    assert amp_out / amp_in == pytest.approx(1 / math.sqrt(2), abs=0.02)
    # far below the bandwidth nothing happens
    slow = np.tile(np.rint(128 + 100 * np.cos(2 * np.pi * 8 * x / w)).astype(np.uint8), (16, 1))
    out_slow, _ = _only(luma_bandwidth_mhz=5.0).apply(slow)
    assert np.abs(out_slow.astype(int) - slow).max() <= 2


def test_luma_bandwidth_at_320_is_the_response_at_nyquist() -> None:
    """At 320 px the capture's Nyquist (3.1 MHz) lies inside the 5 MHz band: only the mild
    attenuation of the Gaussian there remains, exp(-sigma^2 pi^2 / 2)."""
    stripes = np.zeros((16, 320), np.uint8)
    stripes[:, ::2] = 200
    out, rec = _only(luma_bandwidth_mhz=5.0).apply(stripes)
    assert rec.effects == Effect.LUMA_BANDLIMIT
    sigma = PRESETS["svideo"].luma_sigma_px(320)
    expected = math.exp(-0.5 * (sigma * math.pi) ** 2)
    ratio = float(np.abs(np.diff(out[8].astype(float))).mean()) / 200.0
    assert ratio == pytest.approx(expected, abs=0.02)
    assert 0.8 < ratio < 0.95


def test_chroma_bleeds_but_luma_edges_stay_sharp() -> None:
    img = np.zeros((32, 320, 3), np.uint8)
    img[:, :160] = (0, 0, 200)  # red
    img[:, 160:] = (0, 120, 0)  # green of similar luma
    out, rec = _only(chroma_bandwidth_mhz=1.3).apply(img)
    assert rec.effects == Effect.CHROMA_BLEED
    ycc_in = cv2.cvtColor(img, cv2.COLOR_BGR2YCrCb).astype(int)
    ycc_out = cv2.cvtColor(out, cv2.COLOR_BGR2YCrCb).astype(int)

    def width(channel: np.ndarray) -> int:
        row = channel[16]
        lo, hi = row.min(), row.max()
        return int(np.sum((row > lo + 0.1 * (hi - lo)) & (row < hi - 0.1 * (hi - lo))))

    assert width(ycc_in[:, :, 1]) == 0
    assert width(ycc_out[:, :, 1]) >= 2  # Cr transition spread over several pixels
    assert np.abs(ycc_out[:, :, 0] - ycc_in[:, :, 0]).max() <= 3  # luma kept (rounding only)


def test_additive_noise_has_the_configured_sigma() -> None:
    flat = np.full((240, 320), 128, np.uint8)
    out, rec = _only(noise_sigma_levels=4.0).apply(flat)
    assert rec.effects == Effect.NOISE
    assert float(out.astype(float).std()) == pytest.approx(4.0, rel=0.1)
    assert abs(float(out.mean()) - 128) < 0.5


def test_combing_shows_the_previous_odd_field() -> None:
    link = _only(interlace="combing")
    f1 = road_pattern(320, 240, 0.0)[:, :, 1].copy()
    f2 = road_pattern(320, 240, 0.5)[:, :, 1].copy()
    o1, r1 = link.apply(f1)
    o2, r2 = link.apply(f2)
    assert r2.field_mode == FieldMode.COMBING and r2.effects == Effect.INTERLACE
    assert np.array_equal(o1, f1)  # first frame: no previous field yet
    assert np.array_equal(o2[0::2], f2[0::2])
    assert np.array_equal(o2[1::2], f1[1::2])  # motion combs
    o3, _ = link.apply(f2)
    assert np.array_equal(o3, f2)  # a still scene does not
    link.reset()
    assert np.array_equal(link.apply(f1)[0], f1)


def test_single_field_line_doubles() -> None:
    img = road_pattern(320, 241, 0.2)
    out, rec = _only(interlace="single-field").apply(img)
    assert rec.field_mode == FieldMode.SINGLE_FIELD
    assert np.array_equal(out[1::2], out[0:240:2])


def test_dropouts_and_tears_are_recorded() -> None:
    flat = np.full((120, 160), 150, np.uint8)
    link = _only(dropout_prob=1.0, dropout_max_lines=3)
    for _ in range(10):
        out, rec = link.apply(flat)
        assert 1 <= rec.dropout_lines <= 3
        black_rows = int(np.sum(np.all(out == 16, axis=1)))
        assert black_rows == rec.dropout_lines
    ramp = np.tile(np.arange(160, dtype=np.uint8), (120, 1))
    out, rec = _only(tear_prob=1.0, tear_shift_frac=0.05).apply(ramp)
    assert rec.effects & Effect.TEAR and rec.tear_row >= 15
    assert np.array_equal(out[: rec.tear_row], ramp[: rec.tear_row])
    shifted = np.abs(out[rec.tear_row :, 40:120].astype(int) - ramp[rec.tear_row :, 40:120])
    assert shifted.mean() >= 3.5  # rows below the tear moved sideways by >= 4 px


def test_line_jitter_moves_edges_sub_pixel() -> None:
    edge = np.zeros((240, 320), np.uint8)
    edge[:, 160:] = 200
    link = _only(jitter_rms_px=0.3)
    out, rec = link.apply(edge)
    assert rec.effects == Effect.LINE_JITTER
    assert 0.15 < rec.jitter_rms_px < 0.5
    # each row's edge position (sub-pixel centroid of the gradient) moved by its own shift
    grad = np.abs(np.diff(out.astype(float), axis=1))
    pos = (grad * np.arange(grad.shape[1])).sum(axis=1) / grad.sum(axis=1)
    assert 0.1 < float(np.std(pos)) < 0.6


def test_drift_is_slow_and_bounded() -> None:
    link = _only(drift_gain_rel=0.05, drift_time_const_frames=50.0)
    flat = np.full((16, 16), 100, np.uint8)
    gains = np.array([link.apply(flat)[1].gain for _ in range(600)])
    assert 0.02 < float(gains.std()) < 0.1
    lag1 = float(np.corrcoef(gains[:-1], gains[1:])[0, 1])
    assert lag1 > 0.9  # a walk, not per-frame noise


def test_camera_on_monitor_path_effects() -> None:
    img = road_pattern(320, 240, 0.4)
    out, rec = AnalogLink.from_seed("camera-on-monitor", 1).apply(img)
    for eff in (Effect.PERSPECTIVE, Effect.OPTICAL_BLUR, Effect.VIGNETTE, Effect.MOIRE):
        assert rec.effects & eff
    gray_in = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY).astype(float)
    gray_out = cv2.cvtColor(out, cv2.COLOR_BGR2GRAY).astype(float)

    # vignetting darkens the corners relative to the centre
    def corner_ratio(g: np.ndarray) -> float:
        return float(g[200:240, 0:40].mean() / g[100:140, 140:180].mean())

    assert corner_ratio(gray_out) < corner_ratio(gray_in) - 0.03


def test_line_jitter_is_what_resampling_gives(monkeypatch: pytest.MonkeyPatch) -> None:
    """Every line of a gray frame comes out moved by its drawn time-base error as cv2.remap
    (linear, replicated border) moves it, within remap's fixed-point rounding (1 level); the
    shifts are read off the line pass's arguments."""
    import bridge.noise.link as link_module

    shifts: list[np.ndarray] = []
    line_pass = link_module.analog_pass

    def spy(
        raster: Raster, frame: Frame, lines: Lines, pixels: Pixels, scratch: np.ndarray
    ) -> None:
        shifts.append(np.array(lines.shift, copy=True))
        line_pass(raster, frame, lines, pixels, scratch)

    monkeypatch.setattr(link_module, "analog_pass", spy)
    cfg = NoiseConfig(jitter_rms_px=0.8, jitter_wander_px=1.5)  # lines up to several px
    link = AnalogLink(cfg, np.random.default_rng(11))
    h, w = 240, 320
    xs, ys = np.meshgrid(np.arange(w, dtype=np.float32), np.arange(h, dtype=np.float32))
    for f in [np.ascontiguousarray(f[:, :, 1]) for f in _frames(12)]:
        out = link.apply(f)[0]
        ref = cv2.remap(
            f, xs + shifts[-1][:, None], ys, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE
        )
        assert np.abs(out.astype(int) - ref.astype(int)).max() <= 1
        assert np.abs(out.astype(int) - f.astype(int)).max() >= 10  # the lines really moved
    assert max(float(np.abs(s).max()) for s in shifts) > 2.0


@pytest.mark.parametrize("preset", ["svideo", "camera-on-monitor"])
def test_any_memory_layout_gives_the_same_frame(preset: str) -> None:
    """Views, strided, Fortran-ordered and read-only frames are noised like a plain copy of them
    (the compiled pass needs C-contiguous writable input: the link copies when they are not)."""
    img = road_pattern(320, 240, 0.3)
    locked = img.copy()
    locked.flags.writeable = False
    for frame in (img[:, :, 1], img[::2, ::2], np.asfortranarray(img), locked):
        want = AnalogLink.from_seed(preset, 4).apply(np.ascontiguousarray(frame).copy())[0]
        got = AnalogLink.from_seed(preset, 4).apply(frame)[0]
        assert np.array_equal(got, want)


def test_defocus_blurs_colour_as_well_as_luma() -> None:
    """The camera-on-monitor defocus is optics: it spreads a colour edge in chroma too."""
    img = np.zeros((16, 320, 3), np.uint8)
    img[:, :160] = (0, 0, 200)  # red
    img[:, 160:] = (200, 0, 0)  # blue
    out, rec = _only(optical_blur_frac=0.004).apply(img)
    assert rec.effects == Effect.OPTICAL_BLUR
    ycc_out = cv2.cvtColor(out, cv2.COLOR_BGR2YCrCb).astype(int)
    for ch in (0, 1, 2):
        steps = np.abs(np.diff(ycc_out[8, :, ch]))
        assert int(np.sum(steps > 1)) >= 3, ch  # each channel changes over several pixels
