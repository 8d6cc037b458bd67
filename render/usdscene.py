"""Reading the published shot: stage metadata, scene and snow triangles, USD cameras.

Geometry is returned in the stage's own space and units (the renderer renders there). The
scene is walked by ``snowpipe.geometry.walker``, the walk the simulation collided with, so the
same prims are drawn with the same triangles (mirrored copies flipped back outward). Two things
differ, as options of that walk: prims with ``snowpipe:collider = false`` are drawn (they only
do not collide), and the published snow under ``/Snow`` is left to ``gather_snow``.

Curved gprims and meshes with authored normals are smooth-shaded through per-vertex normals
(``snowpipe.geometry.tessellate.shading_normals``); the rest is drawn flat.
"""
from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from pxr import Gf, Usd, UsdGeom, UsdUtils

from render.errors import RenderInputError
from snowpipe.exceptions import MeshError, SceneError
from snowpipe.geometry.tessellate import shading_normals, tessellate_gprim, vertex_normals
from snowpipe.geometry.walker import DEFAULT_GREY, Color, place_copies, place_normals, walk_gprims
from snowpipe.publish.layout import shot_layer_path

log = logging.getLogger(__name__)

SNOW_ROOT = "/Snow"
SNOW_MESH = "/Snow/Mesh"
# Only for scene_is_static's look at time samples; the geometry walk is the shared one.
_PREDICATE = Usd.TraverseInstanceProxies(Usd.PrimDefaultPredicate)


@dataclass
class TriMesh:
    """Triangles in stage space: points (N,3) float32, faces (M,3) uint32, linear RGB albedo,
    and unit vertex normals (N,3) float32 for smooth shading, or None to shade flat."""

    points: np.ndarray
    faces: np.ndarray
    color: Color = DEFAULT_GREY
    normals: np.ndarray | None = None

    @staticmethod
    def empty(color: Color = DEFAULT_GREY) -> TriMesh:
        return TriMesh(np.zeros((0, 3), np.float32), np.zeros((0, 3), np.uint32), color)

    @property
    def is_empty(self) -> bool:
        return len(self.faces) == 0


@dataclass(frozen=True)
class StageInfo:
    up_axis: str  # "Y" or "Z"
    meters_per_unit: float
    fps: float
    first_frame: int
    last_frame: int

    @property
    def sim_frames(self) -> list[int]:
        return list(range(self.first_frame, self.last_frame + 1))


@dataclass(frozen=True)
class CameraPose:
    """A pinhole camera in stage space; ``fov_x_deg`` is the horizontal field of view."""

    origin: np.ndarray
    target: np.ndarray
    up: np.ndarray
    fov_x_deg: float
    near: float
    far: float


def open_published(out_dir: Path) -> Usd.Stage:
    path = shot_layer_path(out_dir)
    if not path.is_file():
        raise RenderInputError(f"{path}: published shot layer not found [hint: run 'snowpipe sim' first]")
    stage = Usd.Stage.Open(str(path))
    if stage is None:
        raise RenderInputError(f"{path}: USD could not open the published shot layer")
    return stage


def composed_layer_files(out_dir: Path) -> list[Path]:
    """Every layer file the published shot composes, wherever it lives: the shot layer, its
    sublayers, references, payloads and value clips, so a scene layer outside OUT counts too.

    Assets (textures, VDBs) are left out: the renderer draws none of them.
    """
    layers, _, _ = UsdUtils.ComputeAllDependencies(str(shot_layer_path(out_dir)))
    return sorted({Path(layer.realPath) for layer in layers if layer.realPath})


def missing_frame_layers(stage: Usd.Stage) -> dict[int, Path]:
    """The frames whose value clip, on /Snow or a prim under it, names a layer that is not on
    disk, with its path (a snow layer without clips has none missing)."""
    root = stage.GetPrimAtPath(SNOW_ROOT)
    missing: dict[int, Path] = {}
    # snowpipe authors the clips on /Snow; a clip set on one of its prims (say /Snow/Mesh) counts too.
    for prim in [root, *root.GetChildren()] if root else []:
        clips = Usd.ClipsAPI(prim)
        assets = list(clips.GetClipAssetPaths() or [])
        if not assets:
            continue
        # Relative clip paths resolve against the layer that authors them (snow.usda).
        authored = next((spec.layer for spec in prim.GetPrimStack() if spec.HasInfo("clips")), None)
        layer_dir = Path(authored.realPath).parent if authored is not None and authored.realPath else Path(".")
        for time, index in clips.GetClipActive() or []:
            asset = assets[int(index)] if 0 <= int(index) < len(assets) else None
            if asset is not None and not asset.resolvedPath:
                missing[int(round(time))] = (layer_dir / asset.path).resolve()
    return missing


def stage_info(stage: Usd.Stage) -> StageInfo:
    up = str(UsdGeom.GetStageUpAxis(stage))
    fps = stage.GetFramesPerSecond() if stage.HasAuthoredMetadata("framesPerSecond") \
        else stage.GetTimeCodesPerSecond()
    first, last = stage.GetStartTimeCode(), stage.GetEndTimeCode()
    if last < first:
        raise RenderInputError(f"{stage.GetRootLayer().identifier}: endTimeCode {last} < startTimeCode {first}")
    return StageInfo(up, float(UsdGeom.GetStageMetersPerUnit(stage)), float(fps),
                     int(round(first)), int(round(last)))


def up_vector(up_axis: str) -> np.ndarray:
    return np.array([0.0, 1.0, 0.0]) if up_axis == "Y" else np.array([0.0, 0.0, 1.0])


# ---------------------------------------------------------------------------------------------
# Scene and snow geometry
# ---------------------------------------------------------------------------------------------

Piece = tuple[np.ndarray, np.ndarray, np.ndarray | None]  # points (stage space), faces, normals or None
MeshKey = tuple[Color, bool]  # colour, smooth-shaded


def _placed_pieces(points: np.ndarray, faces: np.ndarray, normals: np.ndarray | None,
                   matrices: np.ndarray) -> Piece:
    placed, triangles = place_copies(points, faces, matrices)
    return placed, triangles, None if normals is None else place_normals(normals, matrices)


def _merge(grouped: dict[MeshKey, list[Piece]]) -> list[TriMesh]:
    """One TriMesh per colour and shading: fewer, larger Mitsuba shapes render and update
    faster, and a Mitsuba mesh has vertex normals for all its vertices or none."""
    merged = []
    for color, smooth in sorted(grouped):
        points, faces, normals, offset = [], [], [], 0
        for pts, fcs, nrm in grouped[color, smooth]:
            points.append(pts)
            faces.append(fcs + offset)
            normals.append(nrm)
            offset += len(pts)
        merged.append(TriMesh(np.concatenate(points).astype(np.float32), np.concatenate(faces).astype(np.uint32),
                              color, np.concatenate(normals).astype(np.float32) if smooth else None))
    return merged


def gather_scene(stage: Usd.Stage, frame: float) -> list[TriMesh]:
    """Every renderable surface except the snow, at ``frame``, merged per display colour and
    shading (smooth or flat), in a stable order.

    @throw RenderInputError naming the prim for geometry or art direction the simulation would refuse.
    """
    time = Usd.TimeCode(frame)
    try:
        walk = walk_gprims(stage, time, stage.GetRootLayer().identifier, prune_non_colliders=False,
                           skip_paths=(SNOW_ROOT,), shading=True)
        grouped: dict[MeshKey, list[Piece]] = {}
        for placement in walk.placements:
            matrices, _, _, colors = placement.copies(walk)
            local: Piece = (placement.points, placement.triangles, None)
            if placement.corner_normals is not None:
                local = vertex_normals(placement.points, placement.triangles, placement.corner_normals)
            for color in sorted(set(colors)):
                chosen = np.array([c == color for c in colors])
                grouped.setdefault((color, local[2] is not None), []).append(_placed_pieces(*local, matrices[chosen]))
    except (MeshError, SceneError) as exc:
        raise RenderInputError(str(exc)) from None
    return _merge(grouped)


def gather_snow(stage: Usd.Stage, frame: float, albedo: float) -> TriMesh:
    """The snow surface at ``frame`` (possibly empty: no snow has landed yet), smooth-shaded
    by the vertex normals it is published with."""
    color = (albedo, albedo, albedo)
    prim = stage.GetPrimAtPath(SNOW_MESH)
    if not prim or not prim.IsA(UsdGeom.Mesh):
        raise RenderInputError(f"{stage.GetRootLayer().identifier}: no UsdGeom.Mesh at {SNOW_MESH}")
    time = Usd.TimeCode(frame)
    if not UsdGeom.Mesh(prim).GetPointsAttr().Get(time):  # no snow has landed yet
        return TriMesh.empty(color)
    where = f"{stage.GetRootLayer().identifier}: {SNOW_MESH}"
    try:
        points, faces = tessellate_gprim(prim, time, where)
        corner_normals = shading_normals(prim, time, points, faces, where)
    except MeshError as exc:
        raise RenderInputError(str(exc)) from None
    local: Piece = (points, faces, None)
    if corner_normals is not None:
        local = vertex_normals(points, faces, corner_normals)
    to_world = np.array(UsdGeom.XformCache(time).GetLocalToWorldTransform(prim))[None]
    placed, triangles, normals = _placed_pieces(*local, to_world)
    return TriMesh(placed.astype(np.float32), triangles.astype(np.uint32), color,
                   None if normals is None else normals.astype(np.float32))


def scene_is_static(stage: Usd.Stage) -> bool:
    """True when no scene attribute (outside /Snow) has more than one time sample."""
    snow = stage.GetPrimAtPath(SNOW_ROOT)
    iterator = iter(Usd.PrimRange(stage.GetPseudoRoot(), _PREDICATE))
    for prim in iterator:
        if snow and prim.GetPath() == snow.GetPath():
            iterator.PruneChildren()
            continue
        if any(attr.GetNumTimeSamples() > 1 for attr in prim.GetAttributes()):
            return False
    return True


def bound_of(meshes: list[TriMesh]) -> tuple[np.ndarray, np.ndarray] | None:
    """(min, max) corners over every non-empty mesh, or None when there is nothing."""
    boxes = [(m.points.min(axis=0), m.points.max(axis=0)) for m in meshes if not m.is_empty]
    if not boxes:
        return None
    return np.min([b[0] for b in boxes], axis=0).astype(np.float64), \
        np.max([b[1] for b in boxes], axis=0).astype(np.float64)


def check_camera(stage: Usd.Stage, path: str) -> Usd.Prim:
    """The camera prim at ``path`` (``render.camera``).

    @throw RenderInputError naming the key and the path when no UsdGeom.Camera is there.
    """
    prim = stage.GetPrimAtPath(path)
    if not prim or not prim.IsA(UsdGeom.Camera):
        raise RenderInputError(f"render.camera = {path!r}: no UsdGeom.Camera prim at this path in "
                               f"{stage.GetRootLayer().identifier}")
    return prim


def _gf_camera(stage: Usd.Stage, path: str, frame: float) -> Gf.Camera:
    prim = check_camera(stage, path)
    return UsdGeom.Camera(prim).GetCamera(Usd.TimeCode(frame))


def camera_aspect(stage: Usd.Stage, path: str, frame: float) -> float:
    """Height over width of the camera's film gate (verticalAperture / horizontalAperture).

    @throw RenderInputError naming the prim when it is no camera or an aperture is not positive.
    """
    camera = _gf_camera(stage, path, frame)
    width, height = camera.horizontalAperture, camera.verticalAperture
    if not (width > 0 and height > 0):
        raise RenderInputError(f"{path}: horizontalAperture {width:g} and verticalAperture {height:g} "
                               "must both be positive")
    return float(height / width)


def usd_camera(stage: Usd.Stage, path: str, frame: float) -> CameraPose:
    camera = _gf_camera(stage, path, frame)
    matrix = np.array(camera.transform)  # camera-to-world, row-vector convention
    origin = matrix[3, :3]
    forward = -matrix[2, :3]  # USD cameras look down their local -Z, with +Y up
    up = matrix[1, :3]
    clip = camera.clippingRange
    return CameraPose(origin, origin + forward / np.linalg.norm(forward), up / np.linalg.norm(up),
                      float(camera.GetFieldOfView(Gf.Camera.FOVHorizontal)), float(clip.min), float(clip.max))
