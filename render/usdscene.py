"""Reading the published shot: stage metadata, scene and snow triangles, USD cameras.

Geometry is returned in the stage's own space and units (the renderer renders there). The
scene walk mirrors a careful ingest: native instances through instance proxies, PointInstancers
expanded (their prototypes are not drawn where they are defined), invisible prims and guide or
proxy purposes skipped, ``class`` prims and undefined ``over`` prims ignored.
"""
from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from pxr import Gf, Usd, UsdGeom

from render.errors import RenderInputError
from snowpipe.exceptions import MeshError
from snowpipe.publish.layout import shot_layer_path
from snowpipe.tessellate import is_surface_gprim, tessellate_gprim

log = logging.getLogger(__name__)

SNOW_ROOT = "/Snow"
SNOW_MESH = "/Snow/Mesh"
DEFAULT_GREY = (0.5, 0.5, 0.5)
_PREDICATE = Usd.TraverseInstanceProxies(Usd.PrimDefaultPredicate)
_SKIPPED_PURPOSES = (UsdGeom.Tokens.guide, UsdGeom.Tokens.proxy)

Color = tuple[float, float, float]
Triangles = tuple[np.ndarray, np.ndarray]  # points (N,3) float64, faces (M,3) int32


@dataclass
class TriMesh:
    """Triangles in stage space: points (N,3) float32, faces (M,3) uint32, linear RGB albedo."""

    points: np.ndarray
    faces: np.ndarray
    color: Color = DEFAULT_GREY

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
# Per-prim geometry in the prim's local space
# ---------------------------------------------------------------------------------------------


def _gprim_triangles(prim: Usd.Prim, time: Usd.TimeCode) -> Triangles | None:
    """A surface gprim's local triangles, tessellated exactly as the simulation collided with them
    (``snowpipe.tessellate``: the one tessellator, int32 indices, right-handed); None for prim
    types that have no surface to draw."""
    if not is_surface_gprim(prim):
        if prim.IsA(UsdGeom.Gprim):
            log.debug("%s: %s is not drawn (no surface to triangulate)", prim.GetPath(), prim.GetTypeName())
        return None
    try:
        return tessellate_gprim(prim, time, str(prim.GetPath()))
    except MeshError as exc:
        raise RenderInputError(str(exc)) from None


def _display_color(prim: Usd.Prim, time: Usd.TimeCode) -> Color:
    """Authored displayColor (inherited constants included), averaged if it varies per face."""
    primvar = UsdGeom.PrimvarsAPI(prim).FindPrimvarWithInheritance(UsdGeom.Tokens.primvarsDisplayColor)
    if not primvar or not primvar.HasAuthoredValue():
        return DEFAULT_GREY
    values = primvar.ComputeFlattened(time)
    if values is None or len(values) == 0:
        return DEFAULT_GREY
    mean = np.clip(np.asarray(values, dtype=np.float64).reshape(-1, 3).mean(axis=0), 0.0, 1.0)
    # Rounded so prims that share a colour share one Mitsuba mesh.
    return (round(float(mean[0]), 4), round(float(mean[1]), 4), round(float(mean[2]), 4))


def _apply(points: np.ndarray, matrix: np.ndarray) -> np.ndarray:
    """Row-vector points times a USD (row-vector convention) 4x4 matrix."""
    return points @ matrix[:3, :3] + matrix[3, :3]


# ---------------------------------------------------------------------------------------------
# Scene walk
# ---------------------------------------------------------------------------------------------

Piece = tuple[Color, np.ndarray, np.ndarray]  # colour, points (root space), faces


class _Walker:
    """Collects triangles below a root, in the root's space, expanding PointInstancers."""

    def __init__(self, stage: Usd.Stage, time: Usd.TimeCode) -> None:
        self.time = time
        self.xforms = UsdGeom.XformCache(time)
        self.prototype_roots = _prototype_roots(stage)
        self._prototype_cache: dict[str, list[Piece]] = {}

    def _skipped(self, prim: Usd.Prim) -> bool:
        imageable = UsdGeom.Imageable(prim)
        if not imageable:
            return False
        if imageable.GetVisibilityAttr().Get(self.time) == UsdGeom.Tokens.invisible:
            return True
        return imageable.GetPurposeAttr().Get(self.time) in _SKIPPED_PURPOSES

    def _to_root(self, prim: Usd.Prim, root: Usd.Prim | None) -> np.ndarray:
        if root is None:
            return np.array(self.xforms.GetLocalToWorldTransform(prim))
        matrix, _ = self.xforms.ComputeRelativeTransform(prim, root)
        return np.array(matrix)

    def walk(self, root: Usd.Prim | None, start: Usd.Prim, skip_paths: tuple[str, ...]) -> list[Piece]:
        """Pieces below ``start``; transforms are relative to ``root`` (None = world)."""
        pieces: list[Piece] = []
        iterator = iter(Usd.PrimRange(start, _PREDICATE))
        for prim in iterator:
            path = str(prim.GetPath())
            if prim.IsPseudoRoot():
                continue
            if path in skip_paths or (root is None and path in self.prototype_roots) or self._skipped(prim):
                iterator.PruneChildren()
                continue
            if prim.IsA(UsdGeom.PointInstancer):
                iterator.PruneChildren()
                pieces += self._expand_instancer(prim, self._to_root(prim, root))
                continue
            tris = _gprim_triangles(prim, self.time)
            if tris is None:
                continue
            points, faces = tris
            if len(faces):
                pieces.append((_display_color(prim, self.time), _apply(points, self._to_root(prim, root)), faces))
        return pieces

    def _prototype(self, proto: Usd.Prim) -> list[Piece]:
        key = str(proto.GetPath())
        if key not in self._prototype_cache:
            # IncludeProtoXform (the default) puts the prototype root's own transform into the
            # instance matrices, so the prototype's geometry is expressed relative to that root.
            self._prototype_cache[key] = self.walk(proto, proto, ())
        return self._prototype_cache[key]

    def _expand_instancer(self, prim: Usd.Prim, instancer_to_root: np.ndarray) -> list[Piece]:
        instancer = UsdGeom.PointInstancer(prim)
        matrices = instancer.ComputeInstanceTransformsAtTime(self.time, self.time)
        proto_indices = instancer.GetProtoIndicesAttr().Get(self.time)
        targets = instancer.GetPrototypesRel().GetTargets()
        if matrices is None or proto_indices is None or len(matrices) == 0:
            return []
        # The mask (invisibleIds, inactiveIds) is applied by dropping those rows; recompute
        # the kept protoIndices the same way so rows and prototypes stay aligned.
        mask = instancer.ComputeMaskAtTime(self.time)
        proto_idx = np.asarray(proto_indices, dtype=np.int64)
        if mask:
            proto_idx = proto_idx[np.asarray(mask, dtype=bool)]
        inst = np.asarray(matrices, dtype=np.float64).reshape(-1, 4, 4) @ instancer_to_root  # (K,4,4)
        pieces: list[Piece] = []
        for index, target in enumerate(targets):
            chosen = inst[proto_idx == index]
            proto = prim.GetStage().GetPrimAtPath(target)
            if len(chosen) == 0 or not proto:
                continue
            for color, points, faces in self._prototype(proto):
                placed = np.einsum("nj,kji->kni", points, chosen[:, :3, :3]) + chosen[:, None, 3, :3]
                offsets = (np.arange(len(chosen)) * len(points))[:, None, None]
                pieces.append((color, placed.reshape(-1, 3), (faces[None] + offsets).reshape(-1, 3)))
        return pieces


def _prototype_roots(stage: Usd.Stage) -> set[str]:
    roots: set[str] = set()
    for prim in Usd.PrimRange(stage.GetPseudoRoot(), _PREDICATE):
        if prim.IsA(UsdGeom.PointInstancer):
            roots.update(str(t) for t in UsdGeom.PointInstancer(prim).GetPrototypesRel().GetTargets())
    return roots


def _merge(pieces: list[Piece]) -> dict[Color, TriMesh]:
    """One TriMesh per colour: fewer, larger Mitsuba shapes render and update faster."""
    grouped: dict[Color, list[Piece]] = {}
    for piece in pieces:
        grouped.setdefault(piece[0], []).append(piece)
    merged: dict[Color, TriMesh] = {}
    for color in sorted(grouped):
        points, faces, offset = [], [], 0
        for _, pts, fcs in grouped[color]:
            points.append(pts)
            faces.append(fcs + offset)
            offset += len(pts)
        merged[color] = TriMesh(np.concatenate(points).astype(np.float32),
                                np.concatenate(faces).astype(np.uint32), color)
    return merged


def gather_scene(stage: Usd.Stage, frame: float) -> dict[Color, TriMesh]:
    """Every renderable surface except the snow, at ``frame``, merged per display colour."""
    walker = _Walker(stage, Usd.TimeCode(frame))
    return _merge(walker.walk(None, stage.GetPseudoRoot(), (SNOW_ROOT,)))


def gather_snow(stage: Usd.Stage, frame: float, albedo: float) -> TriMesh:
    """The snow surface at ``frame`` (possibly empty: no snow has landed yet)."""
    color = (albedo, albedo, albedo)
    prim = stage.GetPrimAtPath(SNOW_MESH)
    if not prim or not prim.IsA(UsdGeom.Mesh):
        raise RenderInputError(f"{stage.GetRootLayer().identifier}: no UsdGeom.Mesh at {SNOW_MESH}")
    time = Usd.TimeCode(frame)
    if not UsdGeom.Mesh(prim).GetPointsAttr().Get(time):  # no snow has landed yet
        return TriMesh.empty(color)
    tris = _gprim_triangles(prim, time)
    if tris is None or len(tris[1]) == 0:
        return TriMesh.empty(color)
    to_world = np.array(UsdGeom.XformCache(time).GetLocalToWorldTransform(prim))
    return TriMesh(_apply(tris[0], to_world).astype(np.float32), tris[1].astype(np.uint32), color)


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


def usd_camera(stage: Usd.Stage, path: str, frame: float) -> CameraPose:
    prim = stage.GetPrimAtPath(path)
    if not prim or not prim.IsA(UsdGeom.Camera):
        raise RenderInputError(f"{path}: no UsdGeom.Camera prim at this path")
    camera: Gf.Camera = UsdGeom.Camera(prim).GetCamera(Usd.TimeCode(frame))
    matrix = np.array(camera.transform)  # camera-to-world, row-vector convention
    origin = matrix[3, :3]
    forward = -matrix[2, :3]  # USD cameras look down their local -Z, with +Y up
    up = matrix[1, :3]
    clip = camera.clippingRange
    return CameraPose(origin, origin + forward / np.linalg.norm(forward), up / np.linalg.norm(up),
                      float(camera.GetFieldOfView(Gf.Camera.FOVHorizontal)), float(clip.min), float(clip.max))
