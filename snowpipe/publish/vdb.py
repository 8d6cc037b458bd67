"""Publish a frame's level sets and snow surface: ``vdb/snow.NNNN.vdb`` and the mesh /Snow/Mesh takes.

Both leave the sim frame here: points and the VDB transform go to the input stage's units and
axes (``snowpipe.units``), so every published file reads in the scene's own space.
"""
from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from snowpipe import __version__, units
from snowpipe.core import native
from snowpipe.plumbing.fsutil import atomic_path
from snowpipe.publish.layout import vdb_path
from snowpipe.publish.usd import SnowMesh

#: /Snow/Mesh gives snow thinner than this many voxels this thickness, reaching into the solid under it
#: (its top stays put): the first frames of a buildup then mesh as the dusting they hold, not as flecks.
#: The VDB's ``snow`` grid keeps the true layer, so that its volume is the snow's.
MESH_COVER_VOXELS = 1.0


def snow_mesh(snow_level_set: Any, geometry: Any, adaptivity: float = 0.0) -> SnowMesh:
    """The snow surface (phi_snow = 0) as a mesh in the stage's units and axes.
    ``snow_level_set``: a native FloatGrid (sim frame); ``geometry``: the ingested SceneGeometry;
    ``adaptivity``: ``publish.mesh_adaptivity`` (volumeToMesh's, 0 = one vertex per surface voxel)."""
    points, normals, triangles, quads = snow_level_set.mesh(adaptivity)
    counts = np.concatenate([np.full(len(quads), 4, np.int32), np.full(len(triangles), 3, np.int32)])
    indices = np.concatenate([quads.reshape(-1), triangles.reshape(-1)]).astype(np.int32)
    stage_points = units.sim_to_stage(points, geometry.up_axis, geometry.meters_per_unit)
    stage_normals = units.sim_to_stage_vectors(normals, geometry.up_axis)
    return SnowMesh(
        points=stage_points.astype(np.float32),
        face_vertex_counts=counts,
        face_vertex_indices=indices,
        normals=stage_normals.astype(np.float32),
    )


def stage_extent(grids: Any, geometry: Any) -> np.ndarray:
    """The stage-space corners (2, 3) of the box holding every native FloatGrid in ``grids``'
    active voxels (sim frame): /Snow/Volume's extent. Empty grids add nothing; all empty: zeros."""
    corners = []
    for grid in grids:
        if grid.active_voxel_count:
            lo, hi = (np.asarray(c, np.float64) for c in grid.world_bounds())
            corners.append(np.array(np.meshgrid(*zip(lo, hi), indexing="ij")).reshape(3, -1).T)
    if not corners:
        return np.zeros((2, 3))
    points = units.sim_to_stage(np.concatenate(corners), geometry.up_axis, geometry.meters_per_unit)
    return np.array([points.min(axis=0), points.max(axis=0)])


def stage_wind_grid(fluid: Any, geometry: Any) -> Any:
    """A ``fluid`` wind's (``_native.FluidWind``) cell-centred velocity now, as the VDB's Vec3f
    grid ``wind`` (stage units per second, stage axes, solid cells inactive): a copy, so the
    solver can move on to the next frame while this one is written."""
    sim_to_stage = units.sim_to_stage_matrix(geometry.up_axis, geometry.meters_per_unit)
    return native().stage_wind_grid(fluid, np.ascontiguousarray(sim_to_stage))


def write_frame_vdb(out_dir: Path, frame: int, cfg: Any, geometry: Any, snow: Any, surface: Any,
                    voxel_size_m: float, fluid: Any = None, wind_grid: Any = None) -> tuple[Path, np.ndarray]:
    """vdb/snow.NNNN.vdb with grids ``snow`` (phi_snow) and ``surface`` (phi_dynamic), in stage
    space, narrowed to ``publish.band_voxels`` (``snow``) and ``publish.surface_band_voxels``
    (``surface``), and stored as halves with ``publish.half_float``.
    With a ``fluid`` wind (``_native.FluidWind``) also the Vec3f grid ``wind``: ``wind_grid``
    (``stage_wind_grid`` taken when the frame ended), or else the wind's velocity now.
    ``cfg``: the ShotConfig; ``voxel_size_m``: the sim's voxel edge, metres. Returns the file and
    the published grids' ``stage_extent`` (/Snow/Volume's extent)."""
    final = vdb_path(out_dir, frame)
    sim_to_stage = units.sim_to_stage_matrix(geometry.up_axis, geometry.meters_per_unit)
    metadata = {
        "snowpipe:shot": cfg.shot.name,
        "snowpipe:frame": str(int(frame)),
        "snowpipe:version": __version__,
        "snowpipe:up_axis": geometry.up_axis,
        "snowpipe:meters_per_unit": repr(geometry.meters_per_unit),
        "snowpipe:temperature_c": repr(cfg.snow.temperature_c),
        "snowpipe:package_radius_m": repr(cfg.snow.package_radius_m),
        "snowpipe:voxel_size_m": repr(voxel_size_m),
    }
    if fluid is not None:
        metadata["snowpipe:fluid_cell_size_m"] = repr(float(fluid.cell_size))
        if wind_grid is None:
            wind_grid = stage_wind_grid(fluid, geometry)
    grids = [snow.narrowed(cfg.publish.band_voxels), surface.narrowed(cfg.publish.surface_band_voxels)]
    with atomic_path(final) as tmp:
        native().write_vdb(str(tmp), grids, ["snow", "surface"], metadata,
                           np.ascontiguousarray(sim_to_stage), 1.0 / geometry.meters_per_unit, wind_grid,
                           cfg.publish.half_float)
    return final, stage_extent(grids, geometry)
