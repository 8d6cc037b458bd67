"""Scene ingest: every rendered surface of a composed USD stage as world-space triangles.

The result (``SceneGeometry``) is what the level-set scan conversion consumes: sim metres,
right-handed, Z up (``snowpipe.units.stage_to_sim``), one row of ``prim_paths`` per collected
gprim instance.

What is collected is what ``snowpipe.geometry.walker`` walks (Hydra's drawn surface gprims,
instances and PointInstancers expanded, ``class``/invisible/guide/proxy/over-only prims skipped),
less any subtree with ``bool snowpipe:collider = false``; ``bool snowpipe:receive = false``
(inherited) marks triangles that block snow but keep none.

Prototype geometry is tessellated once and placed with one numpy matmul per prototype, so the
1000-teapot layout (2.47 M triangles) ingests in about a second.
"""
from __future__ import annotations

import logging
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from pxr import Pcp, Sdf, Tf, Usd, UsdGeom

from snowpipe.exceptions import SceneError, one_line
from snowpipe.geometry.walker import Walk, place_copies, walk_gprims
from snowpipe.units import sim_to_stage, stage_to_sim

log = logging.getLogger(__name__)

# Composition errors that mean scene content is missing; anything else is only logged.
_FATAL_COMPOSITION_ERRORS = (
    Pcp.ErrorInvalidAssetPathBase,
    Pcp.ErrorInvalidSublayerPath,
    Pcp.ErrorUnresolvedPrimPath,
)


@dataclass(frozen=True, eq=False)
class SceneGeometry:
    """World-space collision triangles of a scene at one time code.

    Arrays are read-only; ``eq=False`` because numpy arrays have no single truth value.
    """

    points: np.ndarray  #: (N,3) float64, metres, sim frame (right-handed, Z up)
    triangles: np.ndarray  #: (M,3) int32 into points, counter-clockwise seen from outside
    receive: np.ndarray  #: (M,) bool, False where snow must not settle
    triangle_prim: np.ndarray  #: (M,) int32 index into prim_paths
    prim_paths: tuple[str, ...]  #: one per gprim instance; PointInstancer ones end in '[i]'
    up_axis: str  #: the stage's upAxis, 'Y' or 'Z'
    meters_per_unit: float  #: the stage's metersPerUnit
    time_code: float  #: time code sampled; NaN for the Default time
    source: Path  #: the scene file

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """(min, max) corners of the points, sim metres."""
        if self.points.shape[0] == 0:
            raise ValueError(f"{self.source}: geometry has no points, so no bound")
        return self.points.min(axis=0), self.points.max(axis=0)

    def area_vectors(self) -> np.ndarray:
        """(M,3) per triangle: its outward normal times twice its area (the edges' cross product)."""
        corners = self.points[self.triangles]
        return np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0])

    def surface_area(self) -> float:
        """Total triangle area, square metres."""
        return float(0.5 * np.linalg.norm(self.area_vectors(), axis=1).sum())


def open_stage(path: Path) -> Usd.Stage:
    """Open a scene file with every payload loaded.

    @throw SceneError naming the file when it is missing, is not a readable USD layer, or has
    a reference, payload or sublayer that does not resolve (naming that asset).
    """
    path = Path(path)
    if not path.is_file():
        raise SceneError(f"{path}: scene file not found" if not path.exists() else f"{path}: is not a file")
    try:
        layer = Sdf.Layer.FindOrOpen(str(path))
    except Tf.ErrorException as exc:
        raise SceneError(f"{path}: not a readable USD layer: {_tf_message(exc)}") from None
    if layer is None:
        raise SceneError(f"{path}: not a readable USD layer")
    try:
        stage = Usd.Stage.Open(layer, Usd.Stage.LoadAll)
    except Tf.ErrorException as exc:
        raise SceneError(f"{path}: cannot compose the stage: {_tf_message(exc)}") from None
    errors = list(stage.GetCompositionErrors())
    fatal = [error for error in errors if isinstance(error, _FATAL_COMPOSITION_ERRORS)]
    for error in errors:
        if error not in fatal:
            log.warning("%s: composition: %s", path, one_line(str(error)))
    if fatal:
        more = f" (and {len(fatal) - 1} more)" if len(fatal) > 1 else ""
        raise SceneError(f"{path}: unresolved asset: {one_line(str(fatal[0]))}{more}")
    for problem in layer_unit_mismatches(stage, path):
        log.warning("%s", problem)
    return stage


def layer_unit_mismatches(stage: Usd.Stage, path: Path) -> list[str]:
    """One line per layer the stage uses whose own ``metersPerUnit`` or ``upAxis`` differs from the
    stage's. USD does not rescale or rotate references, so such a layer's geometry is read in the
    stage's units (a kit authored in inches, referenced into a metre stage, comes out 39x too big)."""
    root = stage.GetRootLayer()
    want = {"metersPerUnit": float(UsdGeom.GetStageMetersPerUnit(stage)), "upAxis": str(UsdGeom.GetStageUpAxis(stage))}
    problems = []
    for layer in stage.GetUsedLayers():
        if layer == root or layer.anonymous:
            continue
        for key, stage_value in want.items():
            if not layer.pseudoRoot.HasInfo(key):
                continue
            value = layer.pseudoRoot.GetInfo(key)
            if (float(value) != stage_value) if key == "metersPerUnit" else (str(value) != stage_value):
                problems.append(
                    f"{layer.realPath or layer.identifier}: {key} = {value} but the stage {path} says {stage_value}; "
                    f"USD does not convert referenced layers, so this layer's geometry is read in the stage's "
                    f"{key}: author the same {key} in both, or scale/rotate the reference")
    return problems


def load_scene(path: Path, time_code: float | None = None) -> SceneGeometry:
    """Collect the scene's collision triangles at ``time_code``.

    The simulation passes the shot's first frame: the time at which its own published stage
    (``shot_snow.usda``, which sublayers the scene) shows the first snow. ``time_code`` None
    samples the stage's startTimeCode, or the Default time when the stage authors no time range.
    Prims that move or change shape are read at that time and logged in one warning.

    @throw SceneError when the file cannot be opened or nothing in it collides;
    MeshError naming the prim for broken geometry or PointInstancer data.
    """
    path = Path(path)
    stage = open_stage(path)
    return _collect(stage, path, scene_time_code(stage, time_code))[1]


def scene_summary(path: Path, time_code: float | None = None) -> dict:
    """Facts for ``snowpipe info``, JSON-ready, with the scene read at ``time_code`` as
    :func:`load_scene` reads it.

    Keys: source, up_axis, meters_per_unit, time_code (None for the Default time), animated
    (paths of the prims that move or change over time), subdivision_cages (Meshes collided as
    their control cages), prims (collected gprim instances),
    prims_by_type, point_instances, triangles, non_receiving_triangles, points,
    bounds_stage / bounds_m ({'min': [x,y,z], 'max': [...]}; stage units and axes / sim metres),
    size_m, surface_area_m2, skipped ({reason: count of prims where a skip began}).
    """
    path = Path(path)
    stage = open_stage(path)
    walk, geometry = _collect(stage, path, scene_time_code(stage, time_code))
    low, high = geometry.bounds()
    # The stage<->sim rotation only permutes and negates axes, so corners map to corners.
    stage_corners = sim_to_stage(np.stack([low, high]), geometry.up_axis, geometry.meters_per_unit)
    return {
        "source": str(path),
        "up_axis": geometry.up_axis,
        "meters_per_unit": geometry.meters_per_unit,
        "time_code": None if np.isnan(geometry.time_code) else geometry.time_code,  # JSON has no NaN
        "animated": walk.animated,
        "subdivision_cages": walk.subdivision_cages,
        "prims": len(geometry.prim_paths),
        "prims_by_type": dict(sorted(walk.prim_types.items())),
        "point_instances": walk.point_instances,
        "triangles": int(geometry.triangles.shape[0]),
        "non_receiving_triangles": int((~geometry.receive).sum()),
        "points": int(geometry.points.shape[0]),
        "bounds_stage": {"min": stage_corners.min(axis=0).tolist(), "max": stage_corners.max(axis=0).tolist()},
        "bounds_m": {"min": low.tolist(), "max": high.tolist()},
        "size_m": (high - low).tolist(),
        "surface_area_m2": geometry.surface_area(),
        "skipped": dict(sorted(walk.skipped.items())),
    }


# --------------------------------------------------------------------------------------------
# @cond internals


def _tf_message(exc: Tf.ErrorException) -> str:
    """The human part of a Tf error ("... in file x.cpp : 'message'") on one line."""
    text = one_line(str(exc))
    match = re.search(r" : '(.*)'$", text)
    return match.group(1) if match else text


def scene_time_code(stage: Usd.Stage, time_code: float | None = None) -> Usd.TimeCode:
    """The time the scene is read at: ``time_code``, else startTimeCode, else Default
    (``snowpipe handoff`` poses the asset at the same time)."""
    if time_code is not None:
        return Usd.TimeCode(float(time_code))
    if stage.HasAuthoredTimeCodeRange():
        return Usd.TimeCode(stage.GetStartTimeCode())
    return Usd.TimeCode.Default()


def _stage_frame(stage: Usd.Stage, path: Path) -> tuple[str, float]:
    """(upAxis, metersPerUnit), with USD's fallbacks (Y, 0.01) when not authored."""
    if not UsdGeom.StageHasAuthoredMetersPerUnit(stage):
        log.warning("%s: metersPerUnit not authored; using the USD fallback 0.01 (centimetres)", path)
    meters_per_unit = float(UsdGeom.GetStageMetersPerUnit(stage))
    if not np.isfinite(meters_per_unit) or meters_per_unit <= 0.0:
        raise SceneError(f"{path}: metersPerUnit = {meters_per_unit}; allowed a finite number > 0")
    up_axis = str(UsdGeom.GetStageUpAxis(stage))
    if up_axis not in ("Y", "Z"):
        raise SceneError(f"{path}: upAxis = {up_axis!r}; allowed 'Y' or 'Z'")
    return up_axis, meters_per_unit


def _collect(stage: Usd.Stage, path: Path, time: Usd.TimeCode) -> tuple[Walk, SceneGeometry]:
    """The walk (with what it counted) and the collision triangles it gives."""
    # Checked before the walk: a stage in unknown units is refused before any prim is read.
    up_axis, meters_per_unit = _stage_frame(stage, path)
    walk = walk_gprims(stage, time, str(path), prune_non_colliders=True)
    return walk, _geometry(walk, path, up_axis, meters_per_unit, time)


def _geometry(walk: Walk, path: Path, up_axis: str, meters_per_unit: float, time: Usd.TimeCode) -> SceneGeometry:
    """The walk's placements, placed and concatenated in first-visit order, in sim metres."""
    point_blocks, triangle_blocks, receive_blocks, prim_blocks = [], [], [], []
    offset = 0
    for placement in walk.placements:
        matrices, prim_indices, receive, _ = placement.copies(walk)
        points, triangles = place_copies(placement.points, placement.triangles, matrices, offset)
        point_blocks.append(points)
        triangle_blocks.append(triangles)
        tri_count = placement.triangles.shape[0]
        receive_blocks.append(np.repeat(receive, tri_count))
        prim_blocks.append(np.repeat(prim_indices, tri_count))
        offset += points.shape[0]
    if offset == 0 or sum(block.shape[0] for block in triangle_blocks) == 0:
        skipped = ", ".join(f"{reason}: {count}" for reason, count in sorted(walk.skipped.items())) or "none"
        raise SceneError(f"{path}: nothing to collide with: no visible surface gprims (skipped {skipped})")
    if offset > np.iinfo(np.int32).max:
        raise SceneError(f"{path}: {offset} points exceed the int32 triangle index range")
    points = stage_to_sim(np.concatenate(point_blocks), up_axis, meters_per_unit)
    geometry = SceneGeometry(
        points=points,
        triangles=np.concatenate(triangle_blocks).astype(np.int32),
        receive=np.concatenate(receive_blocks).astype(bool),
        triangle_prim=np.concatenate(prim_blocks).astype(np.int32),
        prim_paths=tuple(walk.prim_paths),
        up_axis=up_axis,
        meters_per_unit=meters_per_unit,
        time_code=float(time.GetValue()),
        source=path,
    )
    for array in (geometry.points, geometry.triangles, geometry.receive, geometry.triangle_prim):
        array.flags.writeable = False
    if walk.subdivision_cages:
        log.warning("%s: %d colliding Mesh prims are subdivision surfaces (first %s); the snow lies on their control "
                    "cages, which renderers smooth, so it may float off a coarse cage's drawn surface", path,
                    len(walk.subdivision_cages), walk.subdivision_cages[0])
    if walk.animated:
        when = "the default time" if time.IsDefault() else f"time {time.GetValue():g}"
        log.warning("%s: %d colliding prims move or change over time (first %s); the snow builds on the scene "
                    "as it is at %s and does not follow them", path, len(walk.animated), walk.animated[0], when)
    log.info(
        "%s: %d prims, %d triangles, %d points (skipped: %s)", path, len(walk.prim_paths),
        geometry.triangles.shape[0], points.shape[0], dict(walk.skipped),
    )
    return geometry


# @endcond
