"""Scene-linear to display: one exposure per shot, then a filmic curve with a shoulder.

The EXRs stay scene-linear; only the PNGs, the contact sheet and the movies go through here.

* **Curve:** the ACES filmic tone curve as fitted by Krzysztof Narkowicz ("ACES Filmic Tone
  Mapping Curve", 2015): ``y = x (2.51 x + 0.03) / (x (2.43 x + 0.59) + 0.14)``, applied per
  channel to the exposed linear value, then the sRGB transfer function (IEC 61966-2-1). Its
  shoulder reaches display white only at 7.2 times the input that lands on sRGB 200, so sunlit
  snow keeps its shading instead of clipping to flat white.
* **Exposure:** a single factor per shot, metered from the shot's last frame (the last buildup
  frame): the median luminance of the *sunlit snow* there is placed on sRGB 200
  (:data:`TARGET_SRGB`, the middle of the 180-220 band that issue 15 asks for snow). Sunlit snow
  is snow whose pixel is fully covered by snow and fully lit by the sun, at an incidence within
  60 degrees of the normal (the matte pass in :mod:`render.mitsuba_scene`), so shadowed flanks
  do not drag the exposure up and into the shoulder. One exposure for every frame means a
  buildup does not flicker. A last frame without sunlit snow falls back to the analytic
  luminance of a horizontal snow field (albedo 0.9) under the shot's sun and sky.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Mapping

import numpy as np

from snowpipe.geometry.walker import SNOW_ALBEDO

CURVE_NAME = "ACES filmic (Narkowicz 2015)"
TARGET_SRGB = 200.0 / 255.0
# A pixel counts as snow (or sunlit) when this much of it is: edges and penumbrae mix.
FULL_COVERAGE = 0.99
MIN_METER_PIXELS = 16  # fewer sunlit snow pixels than this: meter analytically instead
REC709 = np.array([0.2126, 0.7152, 0.0722])

_A, _B, _C, _D, _E = 2.51, 0.03, 2.43, 0.59, 0.14


def aces_filmic(x: np.ndarray | float) -> np.ndarray:
    """Narkowicz's ACES fit: exposed scene-linear -> display-linear [0, 1]."""
    x = np.maximum(np.asarray(x, dtype=np.float64), 0.0)
    return np.clip(x * (_A * x + _B) / (x * (_C * x + _D) + _E), 0.0, 1.0)


def aces_filmic_inverse(y: float) -> float:
    """The exposed linear value that :func:`aces_filmic` maps to ``y`` (0 <= y < 1)."""
    if not 0.0 <= y < 1.0:
        raise ValueError(f"display value must lie in [0, 1), got {y}")
    # y (C x^2 + D x + E) = A x^2 + B x  ->  (A - C y) x^2 + (B - D y) x - E y = 0
    a, b, c = _A - _C * y, _B - _D * y, -_E * y
    return float((-b + math.sqrt(b * b - 4.0 * a * c)) / (2.0 * a))


def srgb_encode(display: np.ndarray) -> np.ndarray:
    """IEC 61966-2-1 transfer function on display-linear [0, 1] values."""
    x = np.clip(np.nan_to_num(np.asarray(display, dtype=np.float64), nan=0.0), 0.0, 1.0)
    return np.where(x <= 0.0031308, 12.92 * x, 1.055 * np.power(x, 1.0 / 2.4) - 0.055)


def srgb_decode(encoded: np.ndarray) -> np.ndarray:
    """Inverse of :func:`srgb_encode`."""
    v = np.clip(np.asarray(encoded, dtype=np.float64), 0.0, 1.0)
    return np.where(v <= 0.04045, v / 12.92, np.power((v + 0.055) / 1.055, 2.4))


def luminance(rgb: np.ndarray) -> np.ndarray:
    """Rec. 709 luminance of linear RGB ``(..., 3)``."""
    return np.asarray(rgb, dtype=np.float64)[..., :3] @ REC709


def to_display(linear: np.ndarray, exposure: float) -> np.ndarray:
    """``(H, W, 3)`` scene-linear -> uint8 sRGB through ``exposure`` and the filmic curve."""
    exposed = np.nan_to_num(np.asarray(linear, dtype=np.float64)[..., :3], nan=0.0) * float(exposure)
    return np.round(srgb_encode(aces_filmic(exposed)) * 255.0).astype(np.uint8)


def exposure_for(luminance_value: float) -> float:
    """The factor that puts ``luminance_value`` (scene-linear) on :data:`TARGET_SRGB`."""
    if not luminance_value > 0.0:
        raise ValueError(f"cannot meter on luminance {luminance_value}")
    return aces_filmic_inverse(float(srgb_decode(TARGET_SRGB))) / float(luminance_value)


def meter(linear: np.ndarray, snow: np.ndarray, sunlit: np.ndarray) -> dict[str, Any]:
    """What a frame says about exposure: the sunlit snow's median luminance and pixel counts.

    ``snow`` and ``sunlit`` are the matte pass's coverage fractions ``(H, W)`` in [0, 1].
    ``sunlit_median`` is None when fewer than :data:`MIN_METER_PIXELS` pixels qualify.
    """
    full_snow = np.asarray(snow) >= FULL_COVERAGE
    lit = full_snow & (np.asarray(sunlit) >= FULL_COVERAGE)
    values = luminance(linear)[lit]
    values = values[np.isfinite(values)]
    median = float(np.median(values)) if values.size >= MIN_METER_PIXELS else None
    return {"sunlit_median": median, "sunlit_pixels": int(values.size), "snow_pixels": int(full_snow.sum())}


def field_luminance(sun_irradiance: float, sun_elevation_deg: float, sky_radiance: float,
                    albedo: float = SNOW_ALBEDO) -> float:
    """Radiance leaving a horizontal Lambertian snow field under a sun and a uniform sky:
    ``albedo / pi * (E_sun sin(elevation) + pi L_sky)`` (relative units, as the renderer's)."""
    sun = float(sun_irradiance) * max(0.0, math.sin(math.radians(float(sun_elevation_deg))))
    return float(albedo) / math.pi * (sun + math.pi * float(sky_radiance))


@dataclass(frozen=True)
class Exposure:
    """One shot's display exposure and where it came from (for logs, PNG headers, the page)."""

    factor: float
    metered_luminance: float  # the scene-linear luminance placed on TARGET_SRGB
    source: str  # e.g. "buildup.0012 sunlit snow (2315 px)" or "analytic snow field"

    def attributes(self) -> dict[str, str | float]:
        """PNG header attributes: a PNG made with another exposure is stale."""
        return {"snowpipe:exposure": round(self.factor, 6), "snowpipe:tone_curve": CURVE_NAME,
                "snowpipe:exposure_source": self.source}


def shot_exposure(frame_meter: Mapping[str, Any] | None, frame_name: str,
                  settings: Mapping[str, Any]) -> Exposure:
    """The exposure from the last frame's :func:`meter` (``None`` if it has none), falling back
    to :func:`field_luminance` of the render ``settings`` (``sun_irradiance``, ...)."""
    median = (frame_meter or {}).get("sunlit_median")
    if median is not None and median > 0.0:
        return Exposure(exposure_for(median), float(median),
                        f"{frame_name} sunlit snow ({frame_meter['sunlit_pixels']} px)")  # type: ignore[index]
    field = field_luminance(settings.get("sun_irradiance", 3.0), settings.get("sun_elevation_deg", 45.0),
                            settings.get("sky_radiance", 0.4))
    return Exposure(exposure_for(field), field, "analytic snow field (no sunlit snow in the last frame)")


def shared_exposure(exposures: list[Exposure]) -> Exposure:
    """One exposure for several shots (compare mode): the geometric mean of their metered
    luminances, so neither shot is favoured and a wipe shows the snow, not the exposure."""
    if not exposures:
        raise ValueError("no exposures to share")
    mean = math.exp(sum(math.log(e.metered_luminance) for e in exposures) / len(exposures))
    return Exposure(exposure_for(mean), mean, "shared: " + "; ".join(e.source for e in exposures))
