"""Top-view snow depth maps (paper Fig. 12): how deep the snow lies over the scene's footprint.

The depth at a point (x, y) of the sim frame (metres, Z up) is the thickness of the snow on
the bare scene's top along the vertical column (the highest crossing of ``phi_static``): from
there up to where ``phi_dynamic`` first turns to air. Snow that hangs in the column higher up,
a cornice or a roof's snow bulging past its wall over the ground beside it, is not on that top
and does not count (measured down from the highest crossing of ``phi_dynamic`` instead, such
columns read the wall's whole height as snow).

Array layout: ``depth[row, col]`` is the column at ``(x[col], y[row])`` of :func:`map_axes`; row 0
is the *largest* y, so the array reads as a map seen from above (+x right, +y up) and goes to an
image unchanged. Columns that miss the scene are NaN.

``write_depth_png`` and ``write_depth_exr`` are the OpenImageIO adapters (imported on use, so
the core runs without them); the dailies page shows ``OUT/depth/depth.NNNN.png``
(:func:`depth_png_path`) and compare mode subtracts two ``depth.NNNN.exr`` (:func:`depth_exr_path`).
"Open ground" (:func:`open_ground`) is the flat ground plane, where ``stats.json`` reports the
mean depth per frame (:func:`depth_stats`).
"""
from __future__ import annotations

import logging
from pathlib import Path
from typing import Any

import numpy as np

from render import colormap as _colormap
from snowpipe.exceptions import OutputError
from snowpipe.publish.layout import depth_exr_path, depth_png_path

log = logging.getLogger(__name__)

#: The PNG's colours and scale bar come from render.colormap, the helper shared with the
#: render side (dailies, compare) and the drift maps.
NO_DATA_RGB = _colormap.NO_DATA_RGB
#: The share of the map's columns that must be open ground for ``open_ground_mean`` to exist.
MIN_OPEN_GROUND_FRACTION = 0.01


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
    if ground is None:
        ground = np.asarray(sim.phi_static.top_heights(pts, float(z_low), float(z_high)))
    top = snow_tops(sim.phi_dynamic, pts, np.asarray(ground, dtype=np.float64), float(z_high))
    return np.maximum(top - ground, 0.0)  # NaN stays NaN


#: Sphere-tracing steps of snow_tops: the band is at least a few voxels, so the deepest snow a
#: shot can pile (its scene's height) takes far fewer.
_MAX_TRACE_STEPS = 512


def snow_tops(phi_dynamic: Any, xy: np.ndarray, floor_z: np.ndarray, z_high: float) -> np.ndarray:
    """Where ``phi_dynamic`` first turns from inside to outside going up each column ``xy`` from
    ``floor_z`` (the bare scene's top, where phi_dynamic <= phi_static = 0), metres; NaN where the
    floor is. Steps up by -phi (a lower bound of the distance to the surface inside) but at least
    a quarter voxel, and solves the last step's line for the crossing."""
    dx = float(phi_dynamic.voxel_size)
    top = np.full(len(floor_z), np.nan)
    live = np.flatnonzero(np.isfinite(floor_z))
    z, z_prev = floor_z[live].copy(), floor_z[live].copy()
    phi_prev = np.full(len(live), -0.0)
    for _ in range(_MAX_TRACE_STEPS):
        if not live.size:
            break
        phi = np.asarray(phi_dynamic.sample(np.column_stack([xy[live], z])))
        out = (phi >= 0.0) | (z >= z_high)
        if out.any():
            span = phi[out] - phi_prev[out]
            weight = np.divide(-phi_prev[out], span, out=np.zeros_like(span), where=span > 0)
            top[live[out]] = z_prev[out] + np.clip(weight, 0.0, 1.0) * (z[out] - z_prev[out])
            keep = ~out
            live, z, phi, z_prev, phi_prev = live[keep], z[keep], phi[keep], z_prev[keep], phi_prev[keep]
        z_prev, phi_prev = z, phi
        z = z + np.maximum(-phi, 0.25 * dx)
    top[live] = z  # past the step cap: as deep as traced
    return top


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


def open_ground(ground: np.ndarray, cell_m: float) -> np.ndarray:
    """Columns of open ground, ``(ny, nx)`` bool, from the bare scene's top heights ``ground``
    (metres, :func:`depth_map` layout): within a quarter cell of the lowest top and level with
    its four neighbours, i.e. the flat ground plane, not a roof, a slope or an object's flank.
    All False when that is under :data:`MIN_OPEN_GROUND_FRACTION` of the map (a scene with no
    ground, such as a lone sphere)."""
    g = np.asarray(ground, dtype=np.float64)
    finite = np.isfinite(g)
    if not finite.any():
        return np.zeros(g.shape, bool)
    tol = 0.25 * float(cell_m)
    mask = finite & (g <= np.nanmin(g) + tol)
    padded = np.pad(g, 1, mode="edge")
    for dy, dx in ((0, 1), (2, 1), (1, 0), (1, 2)):
        neighbour = padded[dy:dy + g.shape[0], dx:dx + g.shape[1]]
        mask &= np.abs(neighbour - g) <= tol  # NaN neighbours (no solid) are not level
    return mask if mask.mean() >= MIN_OPEN_GROUND_FRACTION else np.zeros(g.shape, bool)


def open_ground_mask(ground: np.ndarray, geometry: Any, resolution: int = 256) -> np.ndarray:
    """:func:`open_ground` of :func:`ground_heights` ``(N,)`` for the map of ``geometry``."""
    x, y = map_axes(geometry, resolution)
    return open_ground(np.asarray(ground).reshape(len(y), len(x)), map_cell(geometry, resolution))


def depth_stats(depth: np.ndarray, open_mask: np.ndarray) -> dict[str, float | None]:
    """``stats.json``'s per-frame ``depth_m``: ``mean`` and ``max`` over every column that meets
    the scene, ``open_ground_mean`` over :func:`open_ground` (None without open ground)."""
    d = np.asarray(depth, dtype=np.float64)
    finite = d[np.isfinite(d)]
    on_ground = d[open_mask & np.isfinite(d)]
    return {"mean": float(finite.mean()) if finite.size else None,
            "max": float(finite.max()) if finite.size else None,
            "open_ground_mean": float(on_ground.mean()) if on_ground.size else None}


def map_cell(geometry: Any, resolution: int = 256) -> float:
    """The map's cell size in metres (cells are square)."""
    lo, hi = (np.asarray(b, dtype=np.float64) for b in geometry.bounds())
    return float(np.maximum(hi[:2] - lo[:2], 1e-9).max()) / int(resolution)


def write_depth_png(depth: np.ndarray, path: Path | str, depth_max: float | None = None) -> Path:
    """Write ``depth`` (metres, :func:`depth_map` layout) as an 8-bit RGB PNG at ``path``
    atomically: the map from no snow to ``depth_max`` metres (default the map's maximum), a
    labelled scale bar beneath it and the scale in the PNG's ImageDescription
    (``render.colormap.write_depth_png``).
    @throw OutputError when OpenImageIO cannot write ``path``."""
    from render.errors import RenderError

    try:
        return _colormap.write_depth_png(depth, path, depth_max)
    except RenderError as exc:
        raise OutputError(f"{path}: cannot write the depth map ({exc})") from None


def write_depth_exr(depth: np.ndarray, path: Path | str, geometry: Any, frame: int) -> Path:
    """``depth`` as a one-channel float EXR (channel ``depth``, metres, NaN = no solid), with
    the map's footprint in its header: ``snowpipe:footprint_m`` = "x0 y0 x1 y1" (sim frame,
    metres) and ``snowpipe:frame``. @throw OutputError when OpenImageIO cannot write ``path``."""
    from OpenImageIO import FLOAT, ImageSpec  # the adapter at the edge

    from render.errors import RenderError
    from render.images import write_pixels

    d = np.ascontiguousarray(np.asarray(depth, dtype=np.float32)[..., None])
    lo, hi = (np.asarray(b, dtype=np.float64) for b in geometry.bounds())
    spec = ImageSpec(d.shape[1], d.shape[0], 1, FLOAT)
    spec.channelnames = ("depth",)
    spec.attribute("compression", "zip")
    spec.attribute("snowpipe:footprint_m", f"{lo[0]:.9g} {lo[1]:.9g} {hi[0]:.9g} {hi[1]:.9g}")
    spec.attribute("snowpipe:frame", int(frame))
    spec.attribute("snowpipe:units", "m")
    final = Path(path)
    try:
        write_pixels(final, d, spec)
    except RenderError as exc:
        raise OutputError(f"{final}: cannot write the depth map ({exc})") from None
    return final


def write_frame_depth(out_dir: Path | str, frame: int, sim: Any, geometry: Any,
                      resolution: int = 256, depth_max: float | None = None,
                      ground: np.ndarray | None = None) -> np.ndarray:
    """The per-frame call: ``OUT/depth/depth.NNNN.png`` and ``.exr`` of ``depth_map(sim,
    geometry)``, which it returns; ``ground``: :func:`ground_heights` at ``resolution``, kept
    by the caller across frames."""
    depth = depth_map(sim, geometry, resolution, ground)
    path = write_depth_png(depth, depth_png_path(out_dir, frame), depth_max)
    write_depth_exr(depth, depth_exr_path(out_dir, frame), geometry, frame)
    finite = depth[np.isfinite(depth)]
    log.debug("depth map %s: mean %.4g m, max %.4g m", path, float(finite.mean()) if finite.size else 0.0,
              float(finite.max()) if finite.size else 0.0)
    return depth
