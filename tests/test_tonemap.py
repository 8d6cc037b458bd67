"""render.tonemap and the display PNGs: snow that reviewers can read.

The curve and its inverse are checked against their closed forms. The thresholds of the
render tests come from issue 15, on the snow pixels of sunlit turntable frames: at most 1 %
pure white, a median between sRGB 180 and 220, and a local contrast (standard deviation of
the luminance after a 3-pixel high-pass) at least half of the linear EXR's after the same
exposure. The exposure meter is checked against the analytic radiance of a sunlit snow field.
Two controls show the thresholds can fail: the old preview (sRGB of the unexposed EXR, clipped)
and a curve that stops at 254.
"""
from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from render import images, tonemap
from render.pipeline import render_shot
from render.settings import RenderSettings
from published_fixture import publish_fixture

CLOSE_UP = RenderSettings(resolution=(96, 72), spp=16, turntable_frames=4, camera="/CloseUp", seed=3)


def test01_curve_has_a_shoulder_that_reaches_white_only_far_above_the_target() -> None:
    x = np.linspace(0.0, 7.0, 2001)
    y = tonemap.aces_filmic(x)
    assert y[0] == 0.0 and np.all(np.diff(y) > 0) and y[-1] < 1.0
    # y = 1 solves 0.08 x^2 - 0.56 x - 0.14 = 0: x = (0.56 + sqrt(0.56^2 + 4 * 0.08 * 0.14)) / 0.16
    white = (0.56 + math.sqrt(0.56 ** 2 + 4 * 0.08 * 0.14)) / 0.16
    assert tonemap.aces_filmic(white) == pytest.approx(1.0, abs=1e-12)
    target = tonemap.aces_filmic_inverse(float(tonemap.srgb_decode(tonemap.TARGET_SRGB)))
    assert white / target > 7.0, "headroom above the metered snow before display white"
    for y0 in (0.0, 0.1, 0.578, 0.95):
        assert tonemap.aces_filmic(tonemap.aces_filmic_inverse(y0)) == pytest.approx(y0, abs=1e-12)
    assert np.allclose(tonemap.srgb_decode(tonemap.srgb_encode(np.linspace(0, 1, 50))), np.linspace(0, 1, 50))


def test02_exposure_puts_the_metered_luminance_on_srgb_200() -> None:
    for luminance in (0.05, 0.97, 12.0):
        k = tonemap.exposure_for(luminance)
        grey = np.full((2, 2, 3), luminance)
        assert tonemap.to_display(grey, k)[0, 0, 0] == 200
    with pytest.raises(ValueError):
        tonemap.exposure_for(0.0)


def test03_meter_uses_only_fully_covered_sunlit_snow() -> None:
    linear = np.zeros((10, 10, 3))
    linear[:5] = 2.0  # sunlit
    linear[5:] = 0.2  # shadowed
    snow = np.ones((10, 10))
    sunlit = np.zeros((10, 10))
    sunlit[:5] = 1.0
    sunlit[0, :] = 0.5  # penumbra: not counted
    meter = tonemap.meter(linear, snow, sunlit)
    assert meter == {"sunlit_median": pytest.approx(2.0), "sunlit_pixels": 40, "snow_pixels": 100}
    assert tonemap.meter(linear, snow * 0.5, sunlit)["sunlit_median"] is None  # edges only
    fallback = tonemap.shot_exposure(None, "buildup.0003", {"sun_irradiance": 3.0, "sun_elevation_deg": 30.0,
                                                              "sky_radiance": 0.4})
    assert fallback.metered_luminance == pytest.approx(0.9 / math.pi * (3.0 * 0.5 + math.pi * 0.4))


def test04_shared_exposure_is_the_geometric_mean_either_way_round() -> None:
    a = tonemap.Exposure(tonemap.exposure_for(0.5), 0.5, "a")
    b = tonemap.Exposure(tonemap.exposure_for(2.0), 2.0, "b")
    ab, ba = tonemap.shared_exposure([a, b]), tonemap.shared_exposure([b, a])
    assert ab.metered_luminance == pytest.approx(1.0) and ab.factor == pytest.approx(ba.factor)


@pytest.fixture(scope="module")
def close_up(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The fixture's snow slab (albedo 0.9, in the default 45-degree sun) filling a USD camera."""
    from pxr import Gf, Usd, UsdGeom

    out = publish_fixture(tmp_path_factory.mktemp("tone") / "close_up")
    stage = Usd.Stage.Open(str(out / "shot_snow.usda"))
    cam = UsdGeom.Camera.Define(stage, "/CloseUp")
    cam.AddTranslateOp().Set(Gf.Vec3d(0.0, 2.2 + 3.54, 3.54))  # 5 m from the slab, 45 degrees up
    cam.AddRotateXOp().Set(-45.0)
    stage.GetRootLayer().Save()
    render_shot(out, CLOSE_UP, {"snowpipe:shot": "close_up"})
    return out


def _high_pass_std(luma: np.ndarray, inside: np.ndarray) -> float:
    """Std of ``luma`` minus its 3x3 box mean, over pixels whose 3x3 neighbourhood is ``inside``."""
    padded = np.pad(luma, 1, mode="edge")
    box = sum(padded[dy:dy + luma.shape[0], dx:dx + luma.shape[1]] for dy in range(3) for dx in range(3)) / 9.0
    core = inside.copy()
    pad = np.pad(inside, 1, constant_values=False)
    for dy in range(3):
        for dx in range(3):
            core &= pad[dy:dy + inside.shape[0], dx:dx + inside.shape[1]]
    assert core.sum() > 200, "enough interior snow pixels for a statistic"
    return float(np.std((luma - box)[core]))


def _turntable_frames(out: Path) -> list[str]:
    return [f"turntable.{n:04d}" for n in range(1, CLOSE_UP.turntable_frames + 1)]


def test05_the_meter_reads_the_sunlit_snow_field_analytically(close_up: Path) -> None:
    """The slab's top is a horizontal snow field that sees the whole sky and the sun at 45
    degrees: albedo / pi * (E sin 45 + pi L). Monte Carlo noise at 16 spp moves the median of
    thousands of pixels by far less than the 3 % allowed."""
    sidecar = json.loads((close_up / "render" / "buildup.0003.json").read_text())
    expected = tonemap.field_luminance(CLOSE_UP.sun_irradiance, CLOSE_UP.sun_elevation_deg, CLOSE_UP.sky_radiance)
    assert sidecar["meter"]["sunlit_pixels"] > 1000
    assert sidecar["meter"]["sunlit_median"] == pytest.approx(expected, rel=0.03)
    png = close_up / "render" / "buildup.0003.png"
    assert images.read_metadata(png)["snowpipe:tone_curve"] == tonemap.CURVE_NAME


@pytest.mark.parametrize("stem", _turntable_frames(Path()))
def test06_sunlit_snow_is_not_clipped_sits_mid_band_and_keeps_its_contrast(close_up: Path, stem: str) -> None:
    render_dir = close_up / "render"
    linear, matte = images.read_exr(render_dir / f"{stem}.exr")
    png = images.read_uint8(render_dir / f"{stem}.png")[..., :3]
    exposure = float(images.read_metadata(render_dir / f"{stem}.png")["snowpipe:exposure"])
    snow = matte >= 0.99
    assert snow.sum() > 1000
    white = (png == 255).all(axis=2)
    assert white[snow].mean() <= 0.01
    code_luma = png.astype(np.float64) @ tonemap.REC709
    assert 180 <= np.median(code_luma[snow]) <= 220
    shown = _high_pass_std(tonemap.luminance(tonemap.srgb_decode(png / 255.0)), snow)
    held = _high_pass_std(tonemap.luminance(linear) * exposure, snow)
    assert shown >= 0.5 * held
    # The same in sRGB code values, the reference being the exposed EXR through the plain
    # sRGB transfer function extended above 1 (nothing clipped, nothing compressed).
    plain = 1.055 * np.power(np.maximum(tonemap.luminance(linear) * exposure, 0.0), 1 / 2.4) - 0.055
    assert _high_pass_std(code_luma / 255.0, snow) >= 0.5 * _high_pass_std(plain, snow)


def test07_the_controls_fail_the_same_thresholds(close_up: Path) -> None:
    """What the issue's tests are there to catch: the old plain preview clips the sunlit snow,
    and a curve that stops at 254 keeps no contrast."""
    linear, matte = images.read_exr(close_up / "render" / "turntable.0002.exr")
    snow = matte >= 0.99
    old = np.round(tonemap.srgb_encode(linear) * 255.0).astype(np.uint8)  # the preview before issue 15
    assert (old == 255).all(axis=2)[snow].mean() > 0.01 or np.median(old[snow]) > 220
    flat = np.full(linear.shape, 254, np.uint8)
    assert _high_pass_std(flat.astype(float) @ tonemap.REC709, snow) < 0.5 * _high_pass_std(
        tonemap.luminance(linear), snow)
