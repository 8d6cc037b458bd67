"""Top-view snow depth maps (paper Fig. 12): how deep the snow lies over the scene's footprint.

The depth at a point (x, y) of the sim frame (metres, Z up) is the height of the snow-covered
surface (the highest solid crossing of ``phi_dynamic`` along the vertical column) minus that of
the bare scene (``phi_static``): the snow on whatever the column first meets from above.

Array layout: ``depth[row, col]`` is the column at ``(x[col], y[row])`` of :func:`map_axes`; row 0
is the *largest* y, so the array reads as a map seen from above (+x right, +y up) and goes to an
image unchanged. Columns that miss the scene are NaN.

``write_depth_png`` is the OpenImageIO adapter (imported on use, so the core runs without it);
the render/dailies page looks for ``OUT/depth/depth.NNNN.png`` (:func:`depth_png_path`).
"""
from __future__ import annotations

import logging
from pathlib import Path
from typing import Any

import numpy as np

from snowpipe.exceptions import OutputError

log = logging.getLogger(__name__)

DEPTH_DIR = "depth"

#: Colour ramp of the PNG, from no snow to the scale's maximum (linear RGB stops, 0..1):
#: dark earth -> blue -> cyan -> white, so deep snow reads as white.
RAMP = np.array([
    [0.10, 0.08, 0.07],
    [0.12, 0.20, 0.55],
    [0.15, 0.55, 0.85],
    [0.55, 0.85, 0.95],
    [1.00, 1.00, 1.00],
])
NO_DATA_RGB = (0.35, 0.35, 0.35)


def depth_png_path(out_dir: Path | str, frame: int) -> Path:
    """``OUT/depth/depth.NNNN.png``."""
    return Path(out_dir) / DEPTH_DIR / f"depth.{int(frame):04d}.png"


def map_axes(geometry: Any, resolution: int = 256) -> tuple[np.ndarray, np.ndarray]:
    """Cell-centre coordinates (metres, sim frame) of the map over ``geometry``'s footprint.

    ``resolution`` cells span the larger horizontal extent; cells are square. Returns ``(x, y)``:
    x increasing (columns), y *decreasing* (rows, row 0 at the top of the map).
    """
    n = int(resolution)
    if n < 2:
        raise ValueError(f"depth map resolution must be >= 2, got {resolution!r}")
    lo, hi = (np.asarray(b, dtype=np.float64) for b in geometry.bounds())
    ext = np.maximum(hi[:2] - lo[:2], 1e-9)
    cell = float(ext.max()) / n
    nx, ny = (max(1, int(round(e / cell))) for e in ext)
    x = lo[0] + (np.arange(nx) + 0.5) * (ext[0] / nx)
    y = hi[1] - (np.arange(ny) + 0.5) * (ext[1] / ny)
    return x, y


def column_depths(sim: Any, xy: np.ndarray, z_low: float, z_high: float,
                  ground: np.ndarray | None = None) -> np.ndarray:
    """Snow depth (metres) on the columns ``xy`` ((N, 2) metres, sim frame) between ``z_low`` and
    ``z_high``: top of ``sim.phi_dynamic`` minus top of ``sim.phi_static``, clipped at 0 (a
    negative value is renormalization noise of a voxel's fraction). NaN where a column meets
    no solid. ``ground``: the static tops of these columns when already known (they never
    change during a shot)."""
    pts = np.ascontiguousarray(np.asarray(xy, dtype=np.float64).reshape(-1, 2))
    top = np.asarray(sim.phi_dynamic.top_heights(pts, float(z_low), float(z_high)))
    if ground is None:
        ground = np.asarray(sim.phi_static.top_heights(pts, float(z_low), float(z_high)))
    return np.maximum(top - ground, 0.0)  # NaN stays NaN


def _map_columns(geometry: Any, resolution: int) -> tuple[np.ndarray, float, float, tuple[int, int]]:
    """The map's column centres ``(N, 2)``, the z range to search and the map's shape."""
    x, y = map_axes(geometry, resolution)
    lo, hi = (np.asarray(b, dtype=np.float64) for b in geometry.bounds())
    # Above the highest roof: room for any drift (snow can pile up to the scene's height).
    z_high = float(hi[2] + max(1.0, hi[2] - lo[2]))
    z_low = float(lo[2] - 1.0)
    xx, yy = np.meshgrid(x, y)
    return np.stack([xx.ravel(), yy.ravel()], axis=1), z_low, z_high, (len(y), len(x))


def ground_heights(sim: Any, geometry: Any, resolution: int = 256) -> np.ndarray:
    """Top of the bare scene (``sim.phi_static``) on every column of the map, for
    :func:`depth_map`'s ``ground`` (computed once per shot, not once per frame)."""
    xy, z_low, z_high, _ = _map_columns(geometry, resolution)
    return np.asarray(sim.phi_static.top_heights(np.ascontiguousarray(xy), z_low, z_high))


def depth_map(sim: Any, geometry: Any, resolution: int = 256, ground: np.ndarray | None = None) -> np.ndarray:
    """Top-view snow depth in metres, ``(ny, nx)`` float64 over the scene footprint (module doc
    for the layout); ``sim``: a SnowSimulation (its ``phi_dynamic`` and ``phi_static``);
    ``geometry``: the SceneGeometry it was built from; ``ground``: :func:`ground_heights` for
    the same resolution, if the caller keeps it."""
    xy, z_low, z_high, shape = _map_columns(geometry, resolution)
    return column_depths(sim, xy, z_low, z_high, ground).reshape(shape)


def colorize(depth: np.ndarray, depth_max: float) -> np.ndarray:
    """``(H, W, 3)`` uint8 RGB of ``depth`` on :data:`RAMP` from 0 to ``depth_max`` metres; NaN
    cells get :data:`NO_DATA_RGB`."""
    d = np.asarray(depth, dtype=np.float64)
    t = np.clip(np.nan_to_num(d, nan=0.0) / max(float(depth_max), 1e-12), 0.0, 1.0)
    pos = t * (len(RAMP) - 1)
    i0 = np.minimum(pos.astype(int), len(RAMP) - 2)
    f = (pos - i0)[..., None]
    rgb = RAMP[i0] * (1.0 - f) + RAMP[i0 + 1] * f
    rgb[np.isnan(d)] = NO_DATA_RGB
    return np.round(rgb * 255.0).astype(np.uint8)


def _legend(width: int, depth_max: float) -> np.ndarray:
    """A scale bar under the map: the ramp from 0 (left) to ``depth_max`` (right), with ticks at
    every tenth and a longer tick at each half; labelled with OIIO text when a font is there."""
    bar_h, tick_h, pad = 12, 6, 4
    h = pad + bar_h + tick_h + 14
    img = np.full((h, width, 3), 255, np.uint8)
    ramp = colorize(np.linspace(0.0, depth_max, width)[None, :], depth_max)
    img[pad:pad + bar_h] = ramp
    for q in range(11):
        col = min(width - 1, int(round(q / 10 * (width - 1))))
        length = tick_h if q % 5 == 0 else tick_h // 2
        img[pad + bar_h:pad + bar_h + length, max(0, col - 0):col + 1] = 0
    return img


def _label(buf: Any, text: str, x: int, y: int) -> None:
    try:
        from OpenImageIO import ImageBufAlgo

        ImageBufAlgo.render_text(buf, x, y, text, 12, "", (0.0, 0.0, 0.0))
    except Exception:  # no font on this machine: the ticks alone are the scale
        pass


def write_depth_png(depth: np.ndarray, path: Path | str, depth_max: float | None = None) -> Path:
    """Write ``depth`` (metres, :func:`depth_map` layout) as an 8-bit RGB PNG at ``path``
    atomically: the map on :data:`RAMP`, a scale bar beneath it (0 to ``depth_max`` metres,
    default the map's maximum) and the scale in the PNG's ImageDescription.
    @throw OutputError when OpenImageIO cannot write ``path``."""
    from OpenImageIO import ImageBuf, ImageSpec, ImageOutput, UINT8  # the adapter at the edge

    from snowpipe.fsutil import atomic_path

    d = np.asarray(depth, dtype=np.float64)
    if d.ndim != 2 or d.size == 0:
        raise ValueError(f"depth map must be a non-empty 2D array, got shape {d.shape}")
    finite = d[np.isfinite(d)]
    scale = float(depth_max) if depth_max is not None else (float(finite.max()) if finite.size else 0.0)
    scale = scale if scale > 0.0 else 1.0
    rgb = colorize(d, scale)
    # Small maps are scaled up (nearest) so the legend and its text stay legible.
    rep = max(1, int(np.ceil(256 / max(d.shape[1], 1))))
    if rep > 1:
        rgb = np.repeat(np.repeat(rgb, rep, axis=0), rep, axis=1)
    legend = _legend(rgb.shape[1], scale)
    img = np.ascontiguousarray(np.concatenate([rgb, legend], axis=0))
    spec = ImageSpec(img.shape[1], img.shape[0], 3, UINT8)
    spec.attribute("ImageDescription", f"snow depth, top view (+x right, +y up, sim frame); "
                                       f"scale 0 to {scale:.4g} m")
    spec.attribute("snowpipe:depth_max_m", f"{scale:.6g}")
    buf = ImageBuf(spec)
    buf.set_pixels(buf.roi, img)
    top = rgb.shape[0]
    _label(buf, "0 m", 2, top + 40 - 6)
    _label(buf, f"{scale:.3g} m", max(2, img.shape[1] - 60), top + 40 - 6)
    final = Path(path)
    with atomic_path(final) as tmp:
        out = ImageOutput.create(str(tmp))
        if out is None or not out.open(str(tmp), buf.spec()):
            raise OutputError(f"{final}: OpenImageIO cannot write the depth map")
        ok = out.write_image(buf.get_pixels(UINT8))
        out.close()
        if not ok:
            raise OutputError(f"{final}: OpenImageIO failed writing the depth map ({out.geterror()})")
    return final


def write_frame_depth(out_dir: Path | str, frame: int, sim: Any, geometry: Any,
                      resolution: int = 256, depth_max: float | None = None,
                      ground: np.ndarray | None = None) -> Path:
    """The per-frame call: ``OUT/depth/depth.NNNN.png`` of ``depth_map(sim, geometry)``;
    ``ground``: :func:`ground_heights` at ``resolution``, kept by the caller across frames."""
    depth = depth_map(sim, geometry, resolution, ground)
    path = write_depth_png(depth, depth_png_path(out_dir, frame), depth_max)
    finite = depth[np.isfinite(depth)]
    log.debug("depth map %s: mean %.4g m, max %.4g m", path, float(finite.mean()) if finite.size else 0.0,
              float(finite.max()) if finite.size else 0.0)
    return path
