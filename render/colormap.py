"""Top-view maps as PNGs with a labelled scale bar: snow depth, and the change in snow depth.

One helper for both sides of the project. render/ owns it and imports nothing from the
simulation; snowpipe/ may import it (``snowpipe.publish.depthmap`` draws its depth maps with it, and
the drift maps draw their depth change with :func:`write_depth_change_png`). It needs numpy,
and OpenImageIO only when it writes a file.

Arrays are maps seen from above: ``values[row, col]``, row 0 at the top (the largest y), as
``snowpipe.publish.depthmap.depth_map`` lays them out. NaN marks columns with no data.

Usage, from either side::

    from render.colormap import write_depth_change_png
    write_depth_change_png(windy_m - calm_m, "OUT/drift/drift.0012.png", limit_m=0.05,
                           title="drift: windy - calm, frame 12")

Colour maps:

* :data:`DEPTH_RAMP` (sequential, no snow to deep): dark earth, blue, cyan, white.
* :data:`DIVERGING_RAMP`: ColorBrewer RdBu, 11 classes (Brewer, Harrower & Hijmans,
  colorbrewer2.org), from red (less snow) through near-white (no change) to blue (more snow),
  the convention of geomorphic change maps (erosion red, deposition blue). It is symmetric
  about 0, so the same colour means the same amount of change either way.
"""
from __future__ import annotations

import math
from pathlib import Path
from typing import Mapping, Sequence

import numpy as np

#: Sequential depth ramp, evenly spaced stops from 0 to the scale's maximum (RGB, 0..1).
DEPTH_RAMP = np.array([
    [0.10, 0.08, 0.07],
    [0.12, 0.20, 0.55],
    [0.15, 0.55, 0.85],
    [0.55, 0.85, 0.95],
    [1.00, 1.00, 1.00],
])
#: ColorBrewer RdBu (11 classes), from -limit (red) to +limit (blue).
DIVERGING_RAMP = np.array([[int(h[i:i + 2], 16) / 255.0 for i in (0, 2, 4)] for h in (
    "67001f", "b2182b", "d6604d", "f4a582", "fddbc7", "f7f7f7", "d1e5f0", "92c5de", "4393c3", "2166ac", "053061")])
NO_DATA_RGB = (0.35, 0.35, 0.35)
MIN_WIDTH = 256  # narrower maps are scaled up (nearest) so the scale bar's labels fit
BAR_PAD, BAR_HEIGHT, TICK_HEIGHT, LABEL_BAND, TITLE_BAND = 4, 12, 6, 14, 20
FONT_SIZE = 12


def apply_ramp(values: np.ndarray, lo: float, hi: float, ramp: np.ndarray = DEPTH_RAMP) -> np.ndarray:
    """``(H, W, 3)`` uint8 RGB of ``values`` on ``ramp`` from ``lo`` to ``hi``, clipped at the
    ends; NaN gets :data:`NO_DATA_RGB`."""
    v = np.asarray(values, dtype=np.float64)
    t = np.clip((np.nan_to_num(v, nan=lo) - lo) / max(float(hi) - float(lo), 1e-12), 0.0, 1.0)
    pos = t * (len(ramp) - 1)
    i0 = np.minimum(pos.astype(int), len(ramp) - 2)
    f = (pos - i0)[..., None]
    rgb = ramp[i0] * (1.0 - f) + ramp[i0 + 1] * f
    rgb[np.isnan(v)] = NO_DATA_RGB
    return np.round(rgb * 255.0).astype(np.uint8)


NICE_STEPS = (1.0, 1.5, 2.0, 2.5, 3.0, 4.0, 5.0, 6.0, 8.0, 10.0)


def nice_limit(value: float, floor: float = 1e-3) -> float:
    """``value`` rounded up to one of :data:`NICE_STEPS` times a power of ten (at least
    ``floor``), so a scale bar reads in round numbers and wastes at most a third of its range."""
    value = max(float(value), float(floor))
    power = 10.0 ** math.floor(math.log10(value))
    # 1e-6: float32 maps (the depth EXRs) carry values a hair above a round step.
    return next(m * power for m in NICE_STEPS if m * power >= value * (1 - 1e-6))


def format_metres(value: float, signed: bool = False) -> str:
    """A scale label: ``0.4 m``, ``+2.5 cm``, ``-0.05 m`` (centimetres below 0.1 m)."""
    if value == 0.0:
        return "0"
    sign = ("+" if value > 0 else "-") if signed else ("-" if value < 0 else "")
    magnitude = abs(value)
    if magnitude < 0.1:
        return f"{sign}{magnitude * 100:.3g} cm"
    return f"{sign}{magnitude:.3g} m"


def _upscaled(rgb: np.ndarray) -> np.ndarray:
    rep = max(1, int(np.ceil(MIN_WIDTH / max(rgb.shape[1], 1))))
    return np.repeat(np.repeat(rgb, rep, axis=0), rep, axis=1) if rep > 1 else rgb


def scale_bar(width: int, lo: float, hi: float, ramp: np.ndarray,
              ticks: Sequence[tuple[float, str]]) -> np.ndarray:
    """The bar under a map: ``ramp`` from ``lo`` (left) to ``hi`` (right) on white, a tick at
    every tenth (longer at each labelled value) and ``ticks`` (value, label) written beneath."""
    from render.images import draw_text

    height = BAR_PAD + BAR_HEIGHT + TICK_HEIGHT + LABEL_BAND + BAR_PAD
    img = np.full((height, width, 3), 255, np.uint8)
    img[BAR_PAD:BAR_PAD + BAR_HEIGHT] = apply_ramp(np.linspace(lo, hi, width)[None, :], lo, hi, ramp)
    top = BAR_PAD + BAR_HEIGHT

    def column(value: float) -> int:
        return min(width - 1, max(0, int(round((value - lo) / (hi - lo) * (width - 1)))))

    for q in range(11):
        img[top:top + TICK_HEIGHT // 2, column(lo + q / 10 * (hi - lo))] = 0
    baseline = top + TICK_HEIGHT + LABEL_BAND - 2
    for value, label in ticks:
        col = column(value)
        img[top:top + TICK_HEIGHT, col] = 0
        align = "left" if col < 20 else "right" if col > width - 20 else "center"
        img = draw_text(img, col + (2 if align == "left" else -2 if align == "right" else 0), baseline,
                        label, FONT_SIZE, (0.0, 0.0, 0.0), align=align)
    return img


def map_png(rgb: np.ndarray, bar: np.ndarray, title: str = "") -> np.ndarray:
    """``[title band] + map + scale bar`` stacked into one ``(H, W, 3)`` uint8 image."""
    from render.images import draw_text

    parts = [rgb, bar]
    if title:
        band = np.full((TITLE_BAND, rgb.shape[1], 3), 255, np.uint8)
        parts.insert(0, draw_text(band, 4, TITLE_BAND - 6, title, FONT_SIZE + 1, (0.0, 0.0, 0.0)))
    return np.ascontiguousarray(np.concatenate(parts, axis=0))


def _write(path: Path | str, pixels: np.ndarray, description: str,
           attributes: Mapping[str, str]) -> Path:
    from render.images import write_uint8  # OpenImageIO, only when writing

    final = Path(path)
    write_uint8(final, pixels, {"ImageDescription": description, **attributes})
    return final


def _check_map(values: np.ndarray) -> np.ndarray:
    v = np.asarray(values, dtype=np.float64)
    if v.ndim != 2 or v.size == 0:
        raise ValueError(f"a top-view map must be a non-empty 2D array, got shape {v.shape}")
    return v


def write_depth_png(depth_m: np.ndarray, path: Path | str, depth_max_m: float | None = None,
                    title: str = "") -> Path:
    """Snow depth (metres, top view) on :data:`DEPTH_RAMP` from 0 to ``depth_max_m`` (default:
    the map's maximum), with the scale bar beneath; written atomically as an RGB PNG whose
    ImageDescription and ``snowpipe:depth_max_m`` give the scale."""
    d = _check_map(depth_m)
    finite = d[np.isfinite(d)]
    scale = float(depth_max_m) if depth_max_m is not None else (float(finite.max()) if finite.size else 0.0)
    scale = scale if scale > 0.0 else 1.0
    rgb = _upscaled(apply_ramp(d, 0.0, scale, DEPTH_RAMP))
    bar = scale_bar(rgb.shape[1], 0.0, scale, DEPTH_RAMP,
                    [(0.0, "0 m"), (scale / 2, format_metres(scale / 2)), (scale, format_metres(scale))])
    return _write(path, map_png(rgb, bar, title),
                  f"snow depth, top view (+x right, +y up, sim frame); scale 0 to {scale:.4g} m",
                  {"snowpipe:depth_max_m": f"{scale:.6g}"})


def write_depth_change_png(change_m: np.ndarray, path: Path | str, limit_m: float | None = None,
                           title: str = "") -> Path:
    """The change in snow depth (metres, top view; positive = more snow) on
    :data:`DIVERGING_RAMP` over the symmetric range ``-limit_m .. +limit_m``, with a labelled
    scale bar beneath and an optional ``title`` above; written atomically as an RGB PNG.

    ``limit_m`` defaults to the largest ``|change|`` rounded up by :func:`nice_limit`; pass one
    limit for a whole sequence (drift per frame) so colours mean the same in every frame.
    Values beyond the limit take the end colours; NaN (no data) is grey. The limit is stored in
    the PNG as ``snowpipe:limit_m`` and in its ImageDescription.
    """
    d = _check_map(change_m)
    finite = np.abs(d[np.isfinite(d)])
    limit = float(limit_m) if limit_m is not None else nice_limit(float(finite.max()) if finite.size else 0.0)
    if not limit > 0.0:
        raise ValueError(f"limit_m must be positive, got {limit_m!r}")
    rgb = _upscaled(apply_ramp(d, -limit, limit, DIVERGING_RAMP))
    ticks = [(-limit, format_metres(-limit, True)), (0.0, "0"), (limit, format_metres(limit, True))]
    bar = scale_bar(rgb.shape[1], -limit, limit, DIVERGING_RAMP, ticks)
    return _write(path, map_png(rgb, bar, title),
                  f"snow depth change, top view (+x right, +y up, sim frame); red = less, blue = more; "
                  f"scale -{limit:.4g} to +{limit:.4g} m", {"snowpipe:limit_m": f"{limit:.6g}"})
