"""The one walk over a composed USD stage: every drawn surface gprim, tessellated once per
prototype prim, with the (K,4,4) matrices that place each of its K copies in the world.

The simulation (``snowpipe.ingest``) and the renderer (``render.usdscene``) both walk the stage
here, so what collides is what is drawn. What is walked, following what a Hydra render draws:

- Mesh (n-gons fan-triangulated, holeIndices dropped, subdivision cages used as their control
  mesh) and the gprims Cube, Sphere, Cylinder(_1), Cone, Capsule(_1) and Plane
  (``snowpipe.geometry.tessellate``, which documents the tessellation error).
- Native instances (instance proxies) and PointInstancer instances (``protoIndices``,
  ``invisibleIds``/``inactiveIds``); prototypes beneath their PointInstancer are drawn only
  through it.
- Skipped: inactive / unloaded / ``over``-only prims, abstract ``class`` prims and their
  subtrees, invisible subtrees, gprims whose computed purpose is guide or proxy.
- ``bool snowpipe:receive = false`` is inherited (a descendant may set it back to true) and
  marks copies that block snow but keep none.

The two callers differ only in options: the ingest prunes every subtree with
``bool snowpipe:collider = false`` (``prune_non_colliders``), which the renderer still draws (a
prop that does not collide is still in the picture); the renderer skips the published snow
(``skip_paths``) and asks for shading normals (``shading``). Both get the same strict checks:
bad PointInstancer data or a non-bool art-direction attribute raises, naming the prim.
"""
from __future__ import annotations

import logging
from collections import Counter
from dataclasses import dataclass, field

import numpy as np
from pxr import Sdf, Usd, UsdGeom

from snowpipe.exceptions import MeshError, SceneError
from snowpipe.geometry.tessellate import is_surface_gprim, shading_normals, tessellate_gprim

log = logging.getLogger(__name__)

COLLIDER_ATTR = "snowpipe:collider"
RECEIVE_ATTR = "snowpipe:receive"
#: What a prim without an authored displayColor is drawn in (Hydra's default is a mid grey too).
DEFAULT_GREY = (0.5, 0.5, 0.5)
#: Fresh snow's albedo in the visible, about 0.9 (Warren 1982): the published mesh's displayColor
#: and the turntables' Lambertian snow, so that what lighting sees first is what dailies showed.
SNOW_ALBEDO = 0.9

Color = tuple[float, float, float]

_HIDDEN_PURPOSES = (UsdGeom.Tokens.guide, UsdGeom.Tokens.proxy)


@dataclass
class Placement:
    """All copies of one tessellated prim (one prototype prim, or one ordinary gprim).

    Copies are recorded in blocks, one per visit of the prim (an instance proxy, or one
    PointInstancer expansion): each block has its own matrices, prim rows, receive flags and colour.
    """

    points: np.ndarray  #: (P,3) float64, the prim's local space, stage units
    triangles: np.ndarray  #: (T,3) int32, counter-clockwise seen from outside
    #: (T,3,3) unit shading normals per triangle corner, local space; None where the surface is
    #: drawn flat or the walk was not asked for normals (``shading``)
    corner_normals: np.ndarray | None
    matrices: list[np.ndarray] = field(default_factory=list)  #: (k,4,4) local-to-world, row vectors (Gf), stage units
    prim_indices: list[np.ndarray] = field(default_factory=list)  #: (k,) int32 rows of ``Walk.prim_paths``
    receive: list[np.ndarray] = field(default_factory=list)  #: (k,) bool
    colors: list[Color] = field(default_factory=list)  #: one per block (``display_color``)

    def copies(self, walk: Walk) -> tuple[np.ndarray, np.ndarray, np.ndarray, list[Color]]:
        """Every copy, in walk order: matrices (K,4,4), prim rows (K,), receive (K,), colour per copy.

        @throw MeshError naming the first copy whose world transform is not finite.
        """
        matrices = np.concatenate(self.matrices)
        prim_indices = np.concatenate(self.prim_indices)
        if not np.isfinite(matrices).all():
            bad = int(np.flatnonzero(~np.isfinite(matrices).all(axis=(1, 2)))[0])
            raise MeshError(f"{walk.label}: {walk.prim_paths[prim_indices[bad]]}: world transform is not finite")
        colors = [color for block, color in zip(self.matrices, self.colors) for _ in range(block.shape[0])]
        return matrices, prim_indices, np.concatenate(self.receive), colors


@dataclass
class Walk:
    """What one walk found: placements in first-visit order, and what it counted on the way."""

    label: str  #: names the stage in errors (the scene file)
    placements: list[Placement]
    prim_paths: list[str]  #: one per copy, in visit order; PointInstancer copies end in '[i]'
    prim_types: Counter[str]  #: copies per gprim type name
    skipped: Counter[str]  #: prims where a skip began, by reason
    point_instances: int  #: PointInstancer copies walked (nested levels multiply)
    #: Placed prims (paths, first visit) whose shape, pose or instancing may change over time.
    animated: list[str] = field(default_factory=list)
    #: Placed Meshes (paths, first visit) with an authored subdivisionScheme other than none:
    #: they are walked as their control cages, which renderers smooth.
    subdivision_cages: list[str] = field(default_factory=list)


def walk_gprims(stage: Usd.Stage, time: Usd.TimeCode, label: str, *, prune_non_colliders: bool,
                skip_paths: tuple[str, ...] = (), shading: bool = False) -> Walk:
    """Walk ``stage`` at ``time`` for every drawn surface gprim (see the module docstring).

    ``label`` names the stage in errors. ``prune_non_colliders`` skips subtrees with
    ``snowpipe:collider = false``; ``skip_paths`` are prim paths whose subtrees are skipped;
    ``shading`` also computes each prim's shading normals (``Placement.corner_normals``).

    @throw SceneError for a non-bool ``snowpipe:collider``/``snowpipe:receive``; MeshError naming
    the prim for broken geometry or PointInstancer data.
    """
    walker = _Walker(stage, time, label, prune_non_colliders, frozenset(skip_paths), shading)
    walker.walk_children(stage.GetPseudoRoot(), _Frame(None, np.eye(4)[None], ("",)), _Inherited())
    placed = [placement for placement in walker.placements.values() if placement.matrices]
    return Walk(label, placed, walker.prim_paths, walker.prim_types,
                walker.skipped, walker.point_instances, list(walker.animated), list(walker.cages))


def place_copies(points: np.ndarray, triangles: np.ndarray, matrices: np.ndarray,
                 first_index: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """K placed copies of one local shape: points (K*P,3) and triangles (K*T,3) int64, the
    copies' points numbered from ``first_index`` on.

    A mirroring matrix (negative determinant) turns the winding inside out; those copies'
    triangles are flipped back, so every copy stays counter-clockwise seen from outside.
    """
    copies, point_count = matrices.shape[0], points.shape[0]
    placed = points @ matrices[:, :3, :3] + matrices[:, None, 3, :3]  # (K,P,3)
    mirrored = np.linalg.det(matrices[:, :3, :3]) < 0.0
    wound = np.where(mirrored[:, None, None], triangles[None, :, ::-1], triangles[None])
    starts = first_index + point_count * np.arange(copies, dtype=np.int64)
    return placed.reshape(-1, 3), (wound + starts[:, None, None]).reshape(-1, 3)


def place_normals(normals: np.ndarray, matrices: np.ndarray) -> np.ndarray:
    """Per-point normals (P,3) carried by K matrices: (K*P,3), unit length.

    Normals go by the inverse transpose, which keeps them outward under mirroring and non-uniform
    scale. It is taken as the cofactor matrix times the determinant's sign (the inverse transpose
    times |det|, the same once normalised), so a prim scaled flat, which has no inverse, gets
    its flattened shape's normals instead of an error.
    """
    linear = matrices[:, :3, :3]
    rows = [linear[:, i] for i in range(3)]
    cofactor = np.stack([np.cross(rows[1], rows[2]), np.cross(rows[2], rows[0]), np.cross(rows[0], rows[1])], axis=1)
    sign = np.where(np.linalg.det(linear) < 0.0, -1.0, 1.0)
    placed = (normals @ (cofactor * sign[:, None, None])).reshape(-1, 3)
    length = np.linalg.norm(placed, axis=1, keepdims=True)
    return placed / np.where(length > 0.0, length, 1.0)


def display_color(prim: Usd.Prim, time: Usd.TimeCode) -> Color:
    """Authored displayColor (inherited constants included), averaged if it varies per face;
    ``DEFAULT_GREY`` when none is authored."""
    primvar = UsdGeom.PrimvarsAPI(prim).FindPrimvarWithInheritance(UsdGeom.Tokens.primvarsDisplayColor)
    if not primvar or not primvar.HasAuthoredValue():
        return DEFAULT_GREY
    values = primvar.ComputeFlattened(time)
    if values is None or len(values) == 0:
        return DEFAULT_GREY
    mean = np.clip(np.asarray(values, dtype=np.float64).reshape(-1, 3).mean(axis=0), 0.0, 1.0)
    # Rounded so prims that share a colour share one Mitsuba mesh.
    return (round(float(mean[0]), 4), round(float(mean[1]), 4), round(float(mean[2]), 4))


# --------------------------------------------------------------------------------------------
# @cond internals

#: Attributes that shape a surface gprim (Mesh and the implicit gprims).
_SHAPE_ATTRS = ("points", "faceVertexCounts", "faceVertexIndices", "holeIndices", "orientation", "size",
                "radius", "radiusTop", "radiusBottom", "height", "axis", "width", "length")
_INSTANCING_ATTRS = ("positions", "orientations", "orientationsf", "scales", "protoIndices", "invisibleIds")


def _varies(prim: Usd.Prim, names: tuple[str, ...]) -> bool:
    """Whether any of ``prim``'s attributes ``names`` has more than one time sample (or clips)."""
    for name in names:
        attr = prim.GetAttribute(name)
        if attr and attr.ValueMightBeTimeVarying():
            return True
    return False


def _int_array(value: object) -> np.ndarray:
    return np.asarray(value if value is not None else [], dtype=np.int64).ravel()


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


class _Walker:
    """One pass over a stage: tessellates each distinct prim once, records where it goes."""

    def __init__(self, stage: Usd.Stage, time: Usd.TimeCode, label: str, prune_non_colliders: bool,
                 skip_paths: frozenset[str], shading: bool) -> None:
        self.stage, self.time, self.label = stage, time, label
        self.prune_non_colliders, self.skip_paths, self.shading = prune_non_colliders, skip_paths, shading
        self.xforms = UsdGeom.XformCache(time)
        self.placements: dict[str, Placement] = {}
        self.prim_paths: list[str] = []
        self.prim_types: Counter[str] = Counter()
        self.skipped: Counter[str] = Counter()
        self.point_instances = 0
        self.animated: dict[str, None] = {}  # ordered set
        self.cages: dict[str, None] = {}
        self._moving: dict[Sdf.Path, bool] = {}  # prim -> whether its pose may change over time
        self._expanding: list[Sdf.Path] = []  # the PointInstancers being expanded, outermost first
        # Every child is looked at, so that the inactive, unloaded and over-only ones (none of
        # them drawn) are counted as skipped; the per-prim specifier test (not PrimIsDefined)
        # lets a PointInstancer prototype authored as `over` still be walked from its root.
        self.predicate = Usd.TraverseInstanceProxies(Usd.PrimAllPrimsPredicate)

    def where(self, prim: Usd.Prim) -> str:
        return f"{self.label}: {prim.GetPath()}"

    # -- the walk -------------------------------------------------------------------------

    def walk_children(self, prim: Usd.Prim, frame: _Frame, state: _Inherited) -> None:
        for child in prim.GetFilteredChildren(self.predicate):
            reason = ("inactive" if not child.IsActive() else "unloaded" if not child.IsLoaded()
                      else "over_only" if not child.HasDefiningSpecifier() else None)
            if reason is None:
                self.visit(child, frame, state)
            else:
                self.skipped[reason] += len(frame.suffixes)

    def visit(self, prim: Usd.Prim, frame: _Frame, state: _Inherited) -> None:
        copies = len(frame.suffixes)
        if prim.IsAbstract():
            self.skipped["class"] += copies
            return
        if str(prim.GetPath()) in self.skip_paths:
            self.skipped["skip_path"] += copies
            return
        # Checked in both modes, so a scene the renderer accepts is one the simulation accepts.
        if self.flag(prim, COLLIDER_ATTR) is False and self.prune_non_colliders:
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

    def moves(self, prim: Usd.Prim) -> bool:
        """Whether ``prim``'s world pose may change over time: a time-varying transform or
        visibility on it or on any ancestor (cached per prim)."""
        path = prim.GetPath()
        if path not in self._moving:
            parent = prim.GetParent()
            xformable = UsdGeom.Xformable(prim)
            self._moving[path] = bool(
                (xformable and xformable.TransformMightBeTimeVarying())
                or _varies(prim, (UsdGeom.Tokens.visibility,))
                or (parent and not parent.IsPseudoRoot() and self.moves(parent)))
        return self._moving[path]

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
            where = self.where(prim)
            points, triangles = tessellate_gprim(prim, self.time, where)
            normals = shading_normals(prim, self.time, points, triangles, where) \
                if self.shading and triangles.shape[0] else None
            placement = self.placements[key] = Placement(points, triangles, normals)
        if placement.triangles.shape[0] == 0:  # every face without area: nothing to collide or draw
            self.skipped["no_area"] += len(frame.suffixes)
            return
        matrices = self.relative_matrix(prim, frame) @ frame.to_world
        first = len(self.prim_paths)
        path = str(prim.GetPath())
        if path not in self.animated and (self.moves(prim) or _varies(prim, _SHAPE_ATTRS)):
            self.animated[path] = None
        if prim.IsA(UsdGeom.Mesh):
            # Only an authored scheme: USD's fallback is catmullClark, which exporters that mean
            # polygons often leave unwritten, and usdview draws those as their cages.
            scheme = UsdGeom.Mesh(prim).GetSubdivisionSchemeAttr()
            if scheme.HasAuthoredValue() and scheme.Get(self.time) != UsdGeom.Tokens.none:
                self.cages[path] = None
        self.prim_paths.extend(path + suffix for suffix in frame.suffixes)
        self.prim_types[prim.GetTypeName()] += len(frame.suffixes)
        placement.matrices.append(matrices)
        placement.prim_indices.append(np.arange(first, len(self.prim_paths), dtype=np.int32))
        placement.receive.append(np.full(len(frame.suffixes), state.receive))
        # Per visit, not per placement: a proxy may inherit its colour from outside the prototype.
        placement.colors.append(display_color(prim, self.time))

    # -- point instancers -----------------------------------------------------------------

    def expand_instancer(self, prim: Usd.Prim, frame: _Frame, state: _Inherited) -> None:
        """Walk each prototype once, with one copy per (instance, outer copy) pair."""
        instancer = UsdGeom.PointInstancer(prim)
        where = self.where(prim)
        targets = instancer.GetPrototypesRel().GetForwardedTargets()
        prototypes = [self.stage.GetPrimAtPath(target) for target in targets]
        prim_path = prim.GetPath()
        for target, proto in zip(targets, prototypes):
            if target.IsPropertyPath():
                raise MeshError(f"{where}: prototypes target {target} is a property, not a prim; target the prim "
                                f"{target.GetPrimPath()}")
            if not proto:
                raise MeshError(f"{where}: prototypes target {target} does not exist; targets must be prims")
            # A prototype holding an instancer being expanded would instance itself without end.
            inside = next((p for p in (*self._expanding, prim_path) if p.HasPrefix(target)), None)
            if inside is not None:
                raise MeshError(f"{where}: prototype {target} contains the PointInstancer {inside}, so it would "
                                f"instance itself; move the prototypes out from under it")
        proto_indices = _int_array(instancer.GetProtoIndicesAttr().Get(self.time))
        bad = np.flatnonzero((proto_indices < 0) | (proto_indices >= len(prototypes)))
        if bad.size:
            raise MeshError(
                f"{where}: protoIndices[{int(bad[0])}] = {int(proto_indices[bad[0]])} is out of range; "
                f"allowed 0..{len(prototypes) - 1} ({len(prototypes)} prototypes)"
            )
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
        if str(prim_path) not in self.animated and (self.moves(prim) or _varies(prim, _INSTANCING_ATTRS)):
            self.animated[str(prim_path)] = None
        self._expanding.append(prim_path)
        try:
            self.expand_prototypes(prototypes, proto_indices, mask, instance_matrices, instancer_to_world,
                                   frame, state)
        finally:
            self._expanding.pop()

    def expand_prototypes(self, prototypes: list[Usd.Prim], proto_indices: np.ndarray, mask: np.ndarray,
                          instance_matrices: np.ndarray, instancer_to_world: np.ndarray, frame: _Frame,
                          state: _Inherited) -> None:
        for proto_index, proto in enumerate(prototypes):
            chosen = np.flatnonzero((proto_indices == proto_index) & mask)
            if chosen.size == 0:
                continue
            to_world = np.einsum("iab,kbc->kiac", instance_matrices[chosen], instancer_to_world).reshape(-1, 4, 4)
            suffixes = tuple(outer + f"[{i}]" for outer in frame.suffixes for i in chosen)
            self.point_instances += len(suffixes)
            self.visit(proto, _Frame(proto, to_world, suffixes), state)


# @endcond
