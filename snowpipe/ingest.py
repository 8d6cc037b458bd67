"""Scene ingest: every rendered surface of a composed USD stage as world-space triangles.

The result (``SceneGeometry``) is what the level-set scan conversion consumes: sim metres,
right-handed, Z up (``snowpipe.units.stage_to_sim``), one row of ``prim_paths`` per collected
gprim instance.

What is collected, following what a Hydra render draws:
- Mesh (n-gons fan-triangulated, holeIndices dropped, subdivision cages used as their control
  mesh) and the gprims Cube, Sphere, Cylinder(_1), Cone, Capsule(_1) and Plane
  (``snowpipe.tessellate``, which documents the tessellation error).
- Native instances (instance proxies) and PointInstancer instances (``protoIndices``,
  ``invisibleIds``/``inactiveIds``); prototypes beneath their PointInstancer are drawn only
  through it.
- Skipped: inactive / unloaded / ``over``-only prims, abstract ``class`` prims and their
  subtrees, invisible subtrees, gprims whose computed purpose is guide or proxy, and any
  subtree with ``bool snowpipe:collider = false``.
- ``bool snowpipe:receive = false`` is inherited (a descendant may set it back to true) and
  marks triangles that block snow but keep none.

Prototype geometry is tessellated once and placed with one numpy matmul per prototype, so the
1000-teapot layout (2.47 M triangles) ingests in about a second.
"""
from __future__ import annotations

import logging
import re
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from pxr import Pcp, Sdf, Tf, Usd, UsdGeom

from snowpipe.exceptions import MeshError, SceneError
from snowpipe.tessellate import is_surface_gprim, tessellate_gprim
from snowpipe.units import sim_to_stage, stage_to_sim

log = logging.getLogger(__name__)

COLLIDER_ATTR = "snowpipe:collider"
RECEIVE_ATTR = "snowpipe:receive"

# Composition errors that mean scene content is missing; anything else is only logged.
_FATAL_COMPOSITION_ERRORS = (
    Pcp.ErrorInvalidAssetPathBase,
    Pcp.ErrorInvalidSublayerPath,
    Pcp.ErrorUnresolvedPrimPath,
)
_HIDDEN_PURPOSES = (UsdGeom.Tokens.guide, UsdGeom.Tokens.proxy)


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

    def surface_area(self) -> float:
        """Total triangle area, square metres."""
        corners = self.points[self.triangles]
        cross = np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0])
        return float(0.5 * np.linalg.norm(cross, axis=1).sum())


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
            log.warning("%s: composition: %s", path, _one_line(str(error)))
    if fatal:
        more = f" (and {len(fatal) - 1} more)" if len(fatal) > 1 else ""
        raise SceneError(f"{path}: unresolved asset: {_one_line(str(fatal[0]))}{more}")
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

    ``time_code`` None samples the stage's startTimeCode, or the Default time when the stage
    authors no time range.

    @throw SceneError when the file cannot be opened or nothing in it collides;
    MeshError naming the prim for broken geometry or PointInstancer data.
    """
    path = Path(path)
    stage = open_stage(path)
    return _collect(stage, path, scene_time_code(stage, time_code)).geometry()


def scene_summary(path: Path) -> dict:
    """Facts for ``snowpipe info``, JSON-ready.

    Keys: source, up_axis, meters_per_unit, time_code, prims (collected gprim instances),
    prims_by_type, point_instances, triangles, non_receiving_triangles, points,
    bounds_stage / bounds_m ({'min': [x,y,z], 'max': [...]}; stage units and axes / sim metres),
    size_m, surface_area_m2, skipped ({reason: count of prims where a skip began}).
    """
    path = Path(path)
    stage = open_stage(path)
    collection = _collect(stage, path, scene_time_code(stage, None))
    geometry = collection.geometry()
    low, high = geometry.bounds()
    # The stage<->sim rotation only permutes and negates axes, so corners map to corners.
    stage_corners = sim_to_stage(np.stack([low, high]), geometry.up_axis, geometry.meters_per_unit)
    return {
        "source": str(path),
        "up_axis": geometry.up_axis,
        "meters_per_unit": geometry.meters_per_unit,
        "time_code": geometry.time_code,
        "prims": len(geometry.prim_paths),
        "prims_by_type": dict(sorted(collection.prim_types.items())),
        "point_instances": collection.point_instances,
        "triangles": int(geometry.triangles.shape[0]),
        "non_receiving_triangles": int((~geometry.receive).sum()),
        "points": int(geometry.points.shape[0]),
        "bounds_stage": {"min": stage_corners.min(axis=0).tolist(), "max": stage_corners.max(axis=0).tolist()},
        "bounds_m": {"min": low.tolist(), "max": high.tolist()},
        "size_m": (high - low).tolist(),
        "surface_area_m2": geometry.surface_area(),
        "skipped": dict(sorted(collection.skipped.items())),
    }


# --------------------------------------------------------------------------------------------
# @cond internals


def _one_line(text: str) -> str:
    return " ".join(text.split())


def _tf_message(exc: Tf.ErrorException) -> str:
    """The human part of a Tf error ("... in file x.cpp : 'message'") on one line."""
    text = _one_line(str(exc))
    match = re.search(r" : '(.*)'$", text)
    return match.group(1) if match else text


def _int_array(value: object) -> np.ndarray:
    return np.asarray(value if value is not None else [], dtype=np.int64).ravel()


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


@dataclass(frozen=True)
class _Frame:
    """Where a walk's prims land: ``root`` None walks the stage itself (world matrices);
    otherwise prims are placed relative to ``root`` and then by each of ``to_world``'s copies."""

    root: Usd.Prim | None
    to_world: np.ndarray  # (K,4,4) row-vector matrices (Gf convention), stage units
    suffixes: tuple[str, ...]  # K prim-path suffixes: '' or '[i]' per PointInstancer level


@dataclass(frozen=True)
class _Inherited:
    """State that flows down the namespace during the walk."""

    receive: bool = True
    purpose: str = UsdGeom.Tokens.default_


@dataclass
class _Placement:
    """All instances of one tessellated prim (one prototype mesh, or one ordinary gprim)."""

    points: np.ndarray  # (P,3) local, stage units
    triangles: np.ndarray  # (T,3) int32
    matrices: list[np.ndarray] = field(default_factory=list)  # (k,4,4) blocks
    prim_indices: list[np.ndarray] = field(default_factory=list)
    receive: list[np.ndarray] = field(default_factory=list)


class _Collector:
    """One pass over a stage: tessellates each distinct prim once, records where it goes."""

    def __init__(self, stage: Usd.Stage, path: Path, time: Usd.TimeCode) -> None:
        self.stage, self.path, self.time = stage, path, time
        self.up_axis, self.meters_per_unit = _stage_frame(stage, path)
        self.xforms = UsdGeom.XformCache(time)
        self.placements: dict[str, _Placement] = {}
        self.prim_paths: list[str] = []
        self.prim_types: Counter[str] = Counter()
        self.skipped: Counter[str] = Counter()
        self.point_instances = 0
        # Over-only prims are not drawn; the per-prim specifier test (not PrimIsDefined) lets a
        # PointInstancer prototype authored as `over` still be walked from its root.
        self.predicate = Usd.TraverseInstanceProxies(
            Usd.PrimIsActive & Usd.PrimIsLoaded & Usd.PrimHasDefiningSpecifier
        )

    def where(self, prim: Usd.Prim) -> str:
        return f"{self.path}: {prim.GetPath()}"

    # -- the walk -------------------------------------------------------------------------

    def walk_children(self, prim: Usd.Prim, frame: _Frame, state: _Inherited) -> None:
        for child in prim.GetFilteredChildren(self.predicate):
            self.visit(child, frame, state)

    def visit(self, prim: Usd.Prim, frame: _Frame, state: _Inherited) -> None:
        copies = len(frame.suffixes)
        if prim.IsAbstract():
            self.skipped["class"] += copies
            return
        if self.flag(prim, COLLIDER_ATTR) is False:
            self.skipped["collider_off"] += copies
            return
        if prim.IsA(UsdGeom.Imageable):
            imageable = UsdGeom.Imageable(prim)
            if imageable.GetVisibilityAttr().Get(self.time) == UsdGeom.Tokens.invisible:
                self.skipped["invisible"] += copies
                return
            purpose_attr = imageable.GetPurposeAttr()
            if purpose_attr.HasAuthoredValue():
                state = _Inherited(state.receive, str(purpose_attr.Get()))
        receive = self.flag(prim, RECEIVE_ATTR)
        if receive is not None:
            state = _Inherited(receive, state.purpose)
        if prim.IsA(UsdGeom.PointInstancer):
            self.expand_instancer(prim, frame, state)
            return
        if prim.IsA(UsdGeom.Gprim):
            if state.purpose in _HIDDEN_PURPOSES:
                self.skipped[f"purpose_{state.purpose}"] += copies
            elif is_surface_gprim(prim):
                self.place(prim, frame, state)
            else:
                self.skipped[f"unsupported_{prim.GetTypeName()}"] += copies
        self.walk_children(prim, frame, state)

    def flag(self, prim: Usd.Prim, name: str) -> bool | None:
        """An authored art-direction bool, or None when not authored here."""
        attr = prim.GetAttribute(name)
        if not attr or not attr.HasAuthoredValue():
            return None
        value = attr.Get(self.time)
        if not isinstance(value, (bool, np.bool_)):
            raise SceneError(f"{self.where(prim)}: {name} = {value!r}; allowed a bool (true or false)")
        return bool(value)

    def relative_matrix(self, prim: Usd.Prim, frame: _Frame) -> np.ndarray:
        if frame.root is None:
            return np.array(self.xforms.GetLocalToWorldTransform(prim))
        matrix, resets = self.xforms.ComputeRelativeTransform(prim, frame.root)
        if resets:
            log.warning("%s: resetXformStack inside a prototype; placing it relative to the prototype", self.where(prim))
        return np.array(matrix)

    # -- gprims ---------------------------------------------------------------------------

    def place(self, prim: Usd.Prim, frame: _Frame, state: _Inherited) -> None:
        # Every proxy of one prototype prim shares its geometry: tessellate it once.
        source = prim.GetPrimInPrototype() if prim.IsInstanceProxy() else prim
        key = str(source.GetPath())
        placement = self.placements.get(key)
        if placement is None:
            points, triangles = tessellate_gprim(prim, self.time, self.where(prim))
            placement = self.placements[key] = _Placement(points, triangles)
        matrices = self.relative_matrix(prim, frame) @ frame.to_world
        first = len(self.prim_paths)
        path = str(prim.GetPath())
        self.prim_paths.extend(path + suffix for suffix in frame.suffixes)
        self.prim_types[prim.GetTypeName()] += len(frame.suffixes)
        placement.matrices.append(matrices)
        placement.prim_indices.append(np.arange(first, len(self.prim_paths), dtype=np.int32))
        placement.receive.append(np.full(len(frame.suffixes), state.receive))

    # -- point instancers -----------------------------------------------------------------

    def expand_instancer(self, prim: Usd.Prim, frame: _Frame, state: _Inherited) -> None:
        """Walk each prototype once, with one copy per (instance, outer copy) pair."""
        instancer = UsdGeom.PointInstancer(prim)
        where = self.where(prim)
        targets = instancer.GetPrototypesRel().GetForwardedTargets()
        prototypes = [self.stage.GetPrimAtPath(target) for target in targets]
        for target, proto in zip(targets, prototypes):
            if not proto:
                raise MeshError(f"{where}: prototypes target {target} does not exist; targets must be prims")
        proto_indices = _int_array(instancer.GetProtoIndicesAttr().Get(self.time))
        bad = np.flatnonzero((proto_indices < 0) | (proto_indices >= len(prototypes)))
        if bad.size:
            raise MeshError(
                f"{where}: protoIndices[{int(bad[0])}] = {int(proto_indices[bad[0]])} is out of range; "
                f"allowed 0..{len(prototypes) - 1} ({len(prototypes)} prototypes)"
            )
        prim_path = prim.GetPath()
        beneath = sum(proto.GetPath().HasPrefix(prim_path) for proto in prototypes)
        if beneath:
            self.skipped["pointinstancer_prototype"] += beneath * len(frame.suffixes)
        if proto_indices.size == 0:
            return
        positions = instancer.GetPositionsAttr().Get(self.time)
        if positions is None or len(positions) != proto_indices.size:
            count = 0 if positions is None else len(positions)
            raise MeshError(f"{where}: positions has {count} entries but protoIndices has {proto_indices.size}; they must match")
        instance_matrices = instancer.ComputeInstanceTransformsAtTime(
            self.time, self.time, UsdGeom.PointInstancer.IncludeProtoXform, UsdGeom.PointInstancer.IgnoreMask
        )
        if len(instance_matrices) != proto_indices.size:
            raise MeshError(f"{where}: instance transforms could not be computed (inconsistent orientations/scales?)")
        instance_matrices = np.array(instance_matrices, dtype=np.float64).reshape(-1, 4, 4)
        # An empty mask means every instance is visible and active.
        mask = np.asarray(instancer.ComputeMaskAtTime(self.time), dtype=bool)
        if mask.size == 0:
            mask = np.ones(proto_indices.size, dtype=bool)
        elif not mask.all():
            self.skipped["pointinstancer_masked"] += int((~mask).sum()) * len(frame.suffixes)
        # Instances live in the instancer's space, which sits in the walk's frame.
        instancer_to_world = self.relative_matrix(prim, frame) @ frame.to_world  # (K,4,4)
        for proto_index, proto in enumerate(prototypes):
            chosen = np.flatnonzero((proto_indices == proto_index) & mask)
            if chosen.size == 0:
                continue
            to_world = np.einsum("iab,kbc->kiac", instance_matrices[chosen], instancer_to_world).reshape(-1, 4, 4)
            suffixes = tuple(outer + f"[{i}]" for outer in frame.suffixes for i in chosen)
            self.point_instances += len(suffixes)
            self.visit(proto, _Frame(proto, to_world, suffixes), state)

    # -- result ---------------------------------------------------------------------------

    def geometry(self) -> SceneGeometry:
        point_blocks, triangle_blocks, receive_blocks, prim_blocks = [], [], [], []
        offset = 0
        for placement in self.placements.values():
            matrices = np.concatenate(placement.matrices)
            prim_indices = np.concatenate(placement.prim_indices)
            if not np.isfinite(matrices).all():
                bad = int(np.flatnonzero(~np.isfinite(matrices).all(axis=(1, 2)))[0])
                raise MeshError(f"{self.path}: {self.prim_paths[prim_indices[bad]]}: world transform is not finite")
            copies, point_count = matrices.shape[0], placement.points.shape[0]
            placed = placement.points @ matrices[:, :3, :3] + matrices[:, None, 3, :3]  # (K,P,3)
            point_blocks.append(placed.reshape(-1, 3))
            # A mirroring transform turns the winding inside out; flip those copies back.
            mirrored = np.linalg.det(matrices[:, :3, :3]) < 0.0
            triangles = np.where(mirrored[:, None, None], placement.triangles[None, :, ::-1], placement.triangles[None])
            starts = offset + point_count * np.arange(copies, dtype=np.int64)
            triangle_blocks.append((triangles + starts[:, None, None]).reshape(-1, 3))
            tri_count = placement.triangles.shape[0]
            receive_blocks.append(np.repeat(np.concatenate(placement.receive), tri_count))
            prim_blocks.append(np.repeat(prim_indices, tri_count))
            offset += copies * point_count
        if offset == 0 or sum(block.shape[0] for block in triangle_blocks) == 0:
            skipped = ", ".join(f"{reason}: {count}" for reason, count in sorted(self.skipped.items())) or "none"
            raise SceneError(f"{self.path}: nothing to collide with: no visible surface gprims (skipped {skipped})")
        if offset > np.iinfo(np.int32).max:
            raise SceneError(f"{self.path}: {offset} points exceed the int32 triangle index range")
        points = stage_to_sim(np.concatenate(point_blocks), self.up_axis, self.meters_per_unit)
        geometry = SceneGeometry(
            points=points,
            triangles=np.concatenate(triangle_blocks).astype(np.int32),
            receive=np.concatenate(receive_blocks).astype(bool),
            triangle_prim=np.concatenate(prim_blocks).astype(np.int32),
            prim_paths=tuple(self.prim_paths),
            up_axis=self.up_axis,
            meters_per_unit=self.meters_per_unit,
            time_code=float(self.time.GetValue()),
            source=self.path,
        )
        for array in (geometry.points, geometry.triangles, geometry.receive, geometry.triangle_prim):
            array.flags.writeable = False
        log.info(
            "%s: %d prims, %d triangles, %d points (skipped: %s)", self.path, len(self.prim_paths),
            geometry.triangles.shape[0], points.shape[0], dict(self.skipped),
        )
        return geometry


def _collect(stage: Usd.Stage, path: Path, time: Usd.TimeCode) -> _Collector:
    collector = _Collector(stage, path, time)
    collector.walk_children(stage.GetPseudoRoot(), _Frame(None, np.eye(4)[None], ("",)), _Inherited())
    return collector


# @endcond
