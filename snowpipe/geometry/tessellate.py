"""Triangles for one USD gprim, in the prim's own (local) space and stage units.

Two layers: pure numpy shape builders (``triangulate_polygons``, ``box``, ``plane``,
``surface_of_revolution`` and the quadrics built on it), then ``tessellate_gprim`` which reads a
prim's schema attributes and calls them. ``snowpipe.geometry.walker`` places the results in the
world for the simulation and the renderer alike. ``shading_normals`` and ``vertex_normals`` add
what only the renderer needs: smooth normals for the curved gprims and authored mesh normals.

Every builder returns ``(points, triangles)``: ``points`` (P,3) float64 and ``triangles`` (T,3)
int32, wound counter-clockwise seen from outside (right-handed, outward normals), so a
divergence-theorem volume of a closed shape is positive.
"""
from __future__ import annotations

import logging
import math
from typing import Callable, Sequence

import numpy as np
from pxr import Usd, UsdGeom

from snowpipe.exceptions import MeshError

log = logging.getLogger(__name__)

#: Segments around the axis of spheres, cylinders, cones and capsules, and latitude bands from
#: pole to pole of a sphere (a capsule splits them between its two caps). The renderer draws the
#: same triangles the simulation collides with, so they must be fine enough that no facet shows:
#: a sphere's facets sit inside it by r (1 - cos^2(pi/64)) = 0.24 % of r, under half a voxel for
#: any radius under 208 voxels (fig09's spheres are 64).
SEGMENTS = 64
RINGS = 32

Shape = tuple[np.ndarray, np.ndarray]

# Cyclic permutations are proper rotations, so re-aiming a Z-axis shape keeps its winding.
_FROM_Z_AXIS = {"X": [2, 0, 1], "Y": [1, 2, 0], "Z": [0, 1, 2]}


def distinct_corners(triangles: np.ndarray) -> np.ndarray:
    """(T,) bool: the triangles whose three corners are three different points (a face that
    names a point twice, such as ``[0, 1, 1]``, fans into triangles without area)."""
    t = np.asarray(triangles)
    return (t[:, 0] != t[:, 1]) & (t[:, 1] != t[:, 2]) & (t[:, 0] != t[:, 2])


def triangulate_polygons(
    face_vertex_counts: Sequence[int] | np.ndarray,
    face_vertex_indices: Sequence[int] | np.ndarray,
    point_count: int,
    hole_indices: Sequence[int] | np.ndarray = (),
    where: str = "mesh",
) -> np.ndarray:
    """Fan-triangulate polygons, dropping hole faces; (T,3) int32 indices into the points.

    Face ``f`` with ``n`` corners becomes ``n - 2`` triangles ``(c0, ck, ck+1)``: exact for the
    convex faces DCC tools export (quads of subdivision cages included); a concave n-gon may fold.
    ``where`` names the prim in error messages.

    @throw MeshError for counts < 3, counts that do not sum to the index count, indices outside
    ``[0, point_count)``, hole indices outside the face range, or no faces at all.
    """
    counts = np.asarray(face_vertex_counts, dtype=np.int64).ravel()
    indices = np.asarray(face_vertex_indices, dtype=np.int64).ravel()
    if counts.size == 0:
        raise MeshError(f"{where}: faceVertexCounts is empty; a mesh needs at least one face")
    small = np.flatnonzero(counts < 3)
    if small.size:
        face = int(small[0])
        raise MeshError(f"{where}: face {face} has {int(counts[face])} vertices; faceVertexCounts entries must be >= 3")
    total = int(counts.sum())
    if total != indices.size:
        raise MeshError(
            f"{where}: faceVertexCounts sum to {total} but faceVertexIndices has {indices.size} entries; they must be equal"
        )
    outside = np.flatnonzero((indices < 0) | (indices >= point_count))
    if outside.size:
        at = int(outside[0])
        raise MeshError(
            f"{where}: faceVertexIndices[{at}] = {int(indices[at])} is out of range; allowed 0..{point_count - 1}"
        )
    keep = np.ones(counts.size, dtype=bool)
    holes = np.asarray(hole_indices, dtype=np.int64).ravel()
    if holes.size:
        bad = holes[(holes < 0) | (holes >= counts.size)]
        if bad.size:
            raise MeshError(f"{where}: holeIndices entry {int(bad[0])} is out of range; allowed 0..{counts.size - 1}")
        keep[holes] = False
    starts = (np.cumsum(counts) - counts)[keep]
    per_face = counts[keep] - 2
    face_of_tri = np.repeat(np.arange(per_face.size), per_face)
    first_tri = np.cumsum(per_face) - per_face
    k = np.arange(int(per_face.sum())) - first_tri[face_of_tri] + 1
    base = starts[face_of_tri]
    corners = np.stack([base, base + k, base + k + 1], axis=1)
    return indices[corners].astype(np.int32)


def compact_vertices(points: np.ndarray, triangles: np.ndarray) -> Shape:
    """Drop points no triangle uses (so bounds are those of the surface) and renumber."""
    used, remapped = np.unique(triangles, return_inverse=True)
    return points[used], remapped.reshape(triangles.shape).astype(np.int32)


def box(size: float) -> Shape:
    """Axis-aligned cube of edge ``size`` centred on the origin: 8 points, 12 triangles."""
    bits = np.arange(8)
    corners = np.stack([bits & 1, (bits >> 1) & 1, (bits >> 2) & 1], axis=1)
    points = (corners * 2.0 - 1.0) * (size / 2.0)
    # Quads listed counter-clockwise seen from outside: -X, +X, -Y, +Y, -Z, +Z.
    quads = [(0, 4, 6, 2), (1, 3, 7, 5), (0, 1, 5, 4), (2, 6, 7, 3), (0, 2, 3, 1), (4, 5, 7, 6)]
    return points, triangulate_polygons([4] * 6, np.ravel(quads), 8, where="cube")


def plane(width: float, length: float, axis: str) -> Shape:
    """UsdGeomPlane: one quad (two triangles) through the origin, normal along +``axis``.

    Per the schema, ``width`` runs along X (along Z when axis is X) and ``length`` along Y
    (along Z when axis is Y).
    """
    span = np.zeros(3)
    width_axis, length_axis = {"Z": (0, 1), "Y": (0, 2), "X": (2, 1)}[axis]
    span[width_axis], span[length_axis] = width, length
    # (u, v) with u x v = +axis, so the quad below is counter-clockwise seen from +axis.
    u, v = {"Z": (0, 1), "X": (1, 2), "Y": (2, 0)}[axis]
    points = np.zeros((4, 3))
    for corner, (su, sv) in enumerate([(-1, -1), (1, -1), (1, 1), (-1, 1)]):
        points[corner, u] = su * span[u] / 2.0
        points[corner, v] = sv * span[v] / 2.0
    return points, np.array([[0, 1, 2], [0, 2, 3]], dtype=np.int32)


def surface_of_revolution(radii: Sequence[float], heights: Sequence[float], axis: str = "Z", segments: int = SEGMENTS) -> Shape:
    """Revolve a profile around ``axis``: ``radii[i]`` at ``heights[i]``, listed bottom to top.

    A radius of 0 is a pole (one point, joined to its neighbour ring by a fan); consecutive
    rings are joined by quads. Each ring has ``segments`` points, the first on the +X side of
    the Z-built shape, so angles 0, 90, 180 and 270 degrees are exact when 4 divides
    ``segments``. Points lie on the true surface; flat facets sit inside it by at most
    ``r * (1 - cos(pi / segments))`` (0.12 % of r for 64 segments) across the ring.
    """
    profile = [(float(r), float(h)) for r, h in zip(radii, heights)]
    # Two equal consecutive entries (e.g. a cone tip written twice) would only make slivers.
    profile = [entry for i, entry in enumerate(profile) if i == 0 or entry != profile[i - 1]]
    angles = 2.0 * np.pi * np.arange(segments) / segments
    cos_a, sin_a = np.cos(angles), np.sin(angles)
    blocks: list[np.ndarray] = []
    rings: list[tuple[np.ndarray, bool]] = []
    count = 0
    for radius, height in profile:
        if radius == 0.0:
            blocks.append(np.array([[0.0, 0.0, height]]))
            rings.append((np.full(segments, count), True))
            count += 1
        else:
            blocks.append(np.stack([radius * cos_a, radius * sin_a, np.full(segments, height)], axis=1))
            rings.append((count + np.arange(segments), False))
            count += segments
    triangles: list[np.ndarray] = []
    for (lower, lower_is_pole), (upper, upper_is_pole) in zip(rings, rings[1:]):
        lower_next, upper_next = np.roll(lower, -1), np.roll(upper, -1)
        if not lower_is_pole:
            triangles.append(np.stack([lower, lower_next, upper_next], axis=1))
        if not upper_is_pole:
            triangles.append(np.stack([lower, upper_next, upper], axis=1))
    points = np.concatenate(blocks)[:, _FROM_Z_AXIS[axis]]
    return points, np.concatenate(triangles).astype(np.int32)


def _latitudes(first: int, last: int, rings: int) -> np.ndarray:
    """Polar angles from the bottom pole (0) towards the top pole (pi), bands first..last."""
    return np.pi * np.arange(first, last + 1) / rings


def sphere(radius: float, segments: int = SEGMENTS, rings: int = RINGS) -> Shape:
    """UV sphere: ``2 * segments * (rings - 1)`` triangles (3968 for 64 x 32).

    Poles at +-radius on Z and the equator are exact, so the bound is exact; facet centres sit
    inside the sphere by at most ``r * (1 - cos(pi/segments) * cos(pi/(2*rings)))``, 0.24 % of r
    for 64 x 32, which is below half a voxel for any radius under 208 voxels.
    """
    theta = _latitudes(0, rings, rings)
    radii = radius * np.sin(theta)
    radii[[0, -1]] = 0.0  # sin(pi) is 1e-16, not a pole
    return surface_of_revolution(radii, -radius * np.cos(theta), "Z", segments)


def frustum(radius_bottom: float, radius_top: float, height: float, axis: str, segments: int = SEGMENTS) -> Shape:
    """Capped cylinder/cone from -height/2 (radius_bottom) to +height/2 (radius_top) on ``axis``.

    A cylinder is ``4 * segments`` triangles (256), a cone ``2 * segments`` (128). Side facets
    sit inside the true surface by at most ``r * (1 - cos(pi/segments))`` (0.12 % of r).
    """
    half = height / 2.0
    return surface_of_revolution([0.0, radius_bottom, radius_top, 0.0], [-half, -half, half, half], axis, segments)


def capsule(radius_bottom: float, radius_top: float, height: float, axis: str,
            segments: int = SEGMENTS, rings: int = RINGS) -> Shape:
    """Cylinder of length ``height`` capped by hemispheres; total length ``height + rb + rt``.

    ``2 * segments * rings`` triangles (4096 for 64 x 32). Unequal radii (UsdGeomCapsule_1): a
    cone frustum from ``rb`` at ``-height/2`` to ``rt`` at ``+height/2``, capped by the spheres
    tangent to it there (the schema's C1 caps), as :func:`capsule_caps` places them; with
    ``height`` 0 the hemispheres. Facet error as for ``sphere``.
    """
    (bottom_centre, bottom_radius), (top_centre, top_radius), tangent = capsule_caps(radius_bottom, radius_top, height)
    bottom, top = _latitudes(0, rings // 2, rings), _latitudes(rings // 2, rings, rings)
    if tangent:  # the caps meet the frustum at latitude `tangent`, not at their equators
        bottom = bottom * (np.pi / 2.0 + tangent) / (np.pi / 2.0)
        top = np.pi - (np.pi - top) * (np.pi / 2.0 - tangent) / (np.pi / 2.0)
    radii = np.concatenate([bottom_radius * np.sin(bottom), top_radius * np.sin(top)])
    heights = np.concatenate([bottom_centre - bottom_radius * np.cos(bottom), top_centre - top_radius * np.cos(top)])
    radii[[0, -1]] = 0.0
    return surface_of_revolution(radii, heights, axis, segments)


def capsule_caps(radius_bottom: float, radius_top: float,
                 height: float) -> tuple[tuple[float, float], tuple[float, float], float]:
    """((bottom centre, radius), (top centre, radius), tangent latitude) of a capsule's caps,
    centres on the axis. The frustum's side leans by a = atan((rb - rt) / height); a sphere
    tangent to it along the rim of radius r has radius r / cos a and its centre r tan a further
    down the axis, so the rim is at latitude a on both caps (0 for equal radii: hemispheres).
    USD's extent for Capsule_1 agrees (tests/test_geometry). With ``height`` 0 the side has no
    lean to follow: hemispheres."""
    half = height / 2.0
    if radius_bottom == radius_top or height <= 0.0:
        return (-half, radius_bottom), (half, radius_top), 0.0
    lean = math.atan((radius_bottom - radius_top) / height)
    stretch = 1.0 / math.cos(lean)
    return ((-half - radius_bottom * math.tan(lean), radius_bottom * stretch),
            (half - radius_top * math.tan(lean), radius_top * stretch), lean)


# --------------------------------------------------------------------------------------------
# USD gprims -> local triangles


def _read(prim: Usd.Prim, name: str, time: Usd.TimeCode) -> object:
    return prim.GetAttribute(name).Get(time)


def _positive(prim: Usd.Prim, name: str, time: Usd.TimeCode, where: str, allow_zero: bool = False) -> float:
    value = _read(prim, name, time)
    number = float(value) if value is not None else float("nan")
    if not np.isfinite(number) or number < 0.0 or (number == 0.0 and not allow_zero):
        allowed = "a finite number >= 0" if allow_zero else "a finite number > 0"
        raise MeshError(f"{where}: {name} = {value!r}; allowed {allowed}")
    return number


def _axis(prim: Usd.Prim, time: Usd.TimeCode, where: str) -> str:
    axis = str(_read(prim, "axis", time))
    if axis not in _FROM_Z_AXIS:
        raise MeshError(f"{where}: axis = {axis!r}; allowed 'X', 'Y' or 'Z'")
    return axis


def _mesh(prim: Usd.Prim, time: Usd.TimeCode, where: str) -> Shape:
    mesh = UsdGeom.Mesh(prim)
    raw_points = mesh.GetPointsAttr().Get(time)
    points = np.asarray(raw_points if raw_points is not None else [], dtype=np.float64).reshape(-1, 3)
    if points.shape[0] == 0:
        raise MeshError(f"{where}: mesh has no points; a collider needs at least 3")
    finite = np.isfinite(points).all(axis=1)
    if not finite.all():
        at = int(np.flatnonzero(~finite)[0])
        shown = "(" + ", ".join(f"{c:g}" for c in points[at].tolist()) + ")"
        raise MeshError(f"{where}: points[{at}] = {shown} is not finite; allowed finite coordinates")
    counts = mesh.GetFaceVertexCountsAttr().Get(time)
    indices = mesh.GetFaceVertexIndicesAttr().Get(time)
    holes = mesh.GetHoleIndicesAttr().Get(time)
    triangles = triangulate_polygons(
        counts if counts is not None else [], indices if indices is not None else [], points.shape[0],
        holes if holes is not None else [], where,
    )
    distinct = distinct_corners(triangles)
    if not distinct.all():
        # No area and nothing drawn (Hydra skips them), but the level set would grow a sliver
        # of solid round each, which gathers snow where nothing shows.
        log.warning("%s: %d of %d triangles repeat a corner point and are dropped", where,
                    int((~distinct).sum()), triangles.shape[0])
        triangles = triangles[distinct]
    # A subdivision surface is taken as its control cage (the walk lists them; ingest warns).
    return compact_vertices(points, triangles)


def _cube(prim: Usd.Prim, time: Usd.TimeCode, where: str) -> Shape:
    return box(_positive(prim, "size", time, where))


def _sphere(prim: Usd.Prim, time: Usd.TimeCode, where: str) -> Shape:
    return sphere(_positive(prim, "radius", time, where))


# (radius_bottom, radius_top, height, axis) of the capped frustums and of the capsules, read and
# checked once, for the triangles and for their shading normals alike.
Params = tuple[float, float, float, str]


def _cylinder_params(prim: Usd.Prim, time: Usd.TimeCode, where: str) -> Params:
    radius = _positive(prim, "radius", time, where)
    return radius, radius, _positive(prim, "height", time, where), _axis(prim, time, where)


def _cylinder_1_params(prim: Usd.Prim, time: Usd.TimeCode, where: str) -> Params:
    bottom = _positive(prim, "radiusBottom", time, where, allow_zero=True)
    top = _positive(prim, "radiusTop", time, where, allow_zero=True)
    if bottom == top == 0.0:
        raise MeshError(f"{where}: radiusBottom and radiusTop are both 0; at least one must be > 0")
    return bottom, top, _positive(prim, "height", time, where), _axis(prim, time, where)


def _cone_params(prim: Usd.Prim, time: Usd.TimeCode, where: str) -> Params:
    radius = _positive(prim, "radius", time, where)
    return radius, 0.0, _positive(prim, "height", time, where), _axis(prim, time, where)


def _capsule_params(prim: Usd.Prim, time: Usd.TimeCode, where: str) -> Params:
    radius = _positive(prim, "radius", time, where)
    height = _positive(prim, "height", time, where, allow_zero=True)
    return radius, radius, height, _axis(prim, time, where)


def _capsule_1_params(prim: Usd.Prim, time: Usd.TimeCode, where: str) -> Params:
    bottom = _positive(prim, "radiusBottom", time, where)
    top = _positive(prim, "radiusTop", time, where)
    height = _positive(prim, "height", time, where, allow_zero=True)
    return bottom, top, height, _axis(prim, time, where)


_FRUSTUM_PARAMS: dict[type, Callable[[Usd.Prim, Usd.TimeCode, str], Params]] = {
    UsdGeom.Cylinder: _cylinder_params, UsdGeom.Cylinder_1: _cylinder_1_params, UsdGeom.Cone: _cone_params,
}
_CAPSULE_PARAMS: dict[type, Callable[[Usd.Prim, Usd.TimeCode, str], Params]] = {
    UsdGeom.Capsule: _capsule_params, UsdGeom.Capsule_1: _capsule_1_params,
}


def _plane(prim: Usd.Prim, time: Usd.TimeCode, where: str) -> Shape:
    width = _positive(prim, "width", time, where)
    return plane(width, _positive(prim, "length", time, where), _axis(prim, time, where))


# Most derived first: Cylinder_1 and Capsule_1 are separate schemas, not subclasses.
_READERS: list[tuple[type, Callable[[Usd.Prim, Usd.TimeCode, str], Shape]]] = [
    (UsdGeom.Mesh, _mesh),
    (UsdGeom.Cube, _cube),
    (UsdGeom.Sphere, _sphere),
    *((schema, lambda prim, time, where, read=read: frustum(*read(prim, time, where)))
      for schema, read in _FRUSTUM_PARAMS.items()),
    *((schema, lambda prim, time, where, read=read: capsule(*read(prim, time, where)))
      for schema, read in _CAPSULE_PARAMS.items()),
    (UsdGeom.Plane, _plane),
]


def is_surface_gprim(prim: Usd.Prim) -> bool:
    """True for the gprim types ``tessellate_gprim`` can turn into triangles."""
    return any(prim.IsA(schema) for schema, _ in _READERS)


def tessellate_gprim(prim: Usd.Prim, time: Usd.TimeCode, where: str) -> Shape:
    """Local-space triangles of a surface gprim at ``time``, in stage units.

    A Mesh whose ``orientation`` is leftHanded is flipped so every result is right-handed; the
    other gprims are always built outward (their inside is defined by the shape). ``where``
    names the prim (file and path) in errors.

    @throw MeshError for broken or degenerate geometry; ValueError for an unsupported type.
    """
    for schema, reader in _READERS:
        if prim.IsA(schema):
            points, triangles = reader(prim, time, where)
            if schema is UsdGeom.Mesh and UsdGeom.Mesh(prim).GetOrientationAttr().Get(time) == UsdGeom.Tokens.leftHanded:
                triangles = triangles[:, ::-1].copy()
            return points, triangles
    raise ValueError(f"{where}: type {prim.GetTypeName()!r} is not a supported surface gprim")


# --------------------------------------------------------------------------------------------
# Shading normals (render only: the simulation collides with the triangles alone)
#
# Normals are given per triangle corner, against ``tessellate_gprim``'s own points and triangles,
# so the collision geometry stays exactly what it was: a quadric's builders share a ring of
# points between a cap and the side, and the crease there is kept by giving the two faces'
# corners different normals. ``vertex_normals`` then splits those points for a renderer.


def _unit(vectors: np.ndarray) -> np.ndarray:
    length = np.linalg.norm(vectors, axis=-1, keepdims=True)
    return vectors / np.where(length > 0.0, length, 1.0)


def _frustum_side_normals(corners: np.ndarray, axis: str, radius_bottom: float, radius_top: float,
                          height: float) -> np.ndarray:
    """Analytic normals of a frustum's side at triangle ``corners`` (T,3,3).

    The side's profile runs from (radius_bottom, -height/2) to (radius_top, height/2) in
    (radial, axial), so its outward normal is (height, radius_bottom - radius_top). A corner on
    the axis (a cone's apex) has no radial direction of its own; it takes its triangle's.
    """
    along = "XYZ".index(axis)
    radial = corners.copy()
    radial[..., along] = 0.0
    on_axis = np.linalg.norm(radial, axis=-1, keepdims=True) == 0.0
    radial = np.where(on_axis, radial.mean(axis=1, keepdims=True), radial)
    normals = _unit(radial) * height
    normals[..., along] = radius_bottom - radius_top
    return _unit(normals)


def frustum_normals(points: np.ndarray, triangles: np.ndarray, radius_bottom: float, radius_top: float,
                    height: float, axis: str) -> np.ndarray:
    """Corner normals (T,3,3) of ``frustum``'s triangles: smooth around the side, flat caps, and
    a crease where they meet. A cap triangle is one whose three corners lie in one cap plane."""
    corners = points[triangles]
    heights = corners[..., "XYZ".index(axis)]
    on_cap = (heights == heights[:, :1]).all(axis=1)
    cap_normals = np.zeros_like(corners)
    cap_normals[..., "XYZ".index(axis)] = np.sign(heights)
    side_normals = _frustum_side_normals(corners, axis, radius_bottom, radius_top, height)
    return np.where(on_cap[:, None, None], cap_normals, side_normals)


def capsule_normals(points: np.ndarray, triangles: np.ndarray, radius_bottom: float, radius_top: float,
                    height: float, axis: str) -> np.ndarray:
    """Corner normals (T,3,3) of ``capsule``'s triangles: each cap's from its centre
    (:func:`capsule_caps`), the band between the two rims a frustum's side. A triangle
    belongs to the part its centroid lies in, so the rim rings, shared by a cap and the band,
    keep both normals (equal, since the caps are tangent to the band; a crease only for unequal
    radii at height 0)."""
    along = "XYZ".index(axis)
    corners = points[triangles]
    centroid_height = corners[..., along].mean(axis=1)
    (bottom_centre, _), (top_centre, _), _ = capsule_caps(radius_bottom, radius_top, height)
    centres = np.zeros((2, 3))
    centres[:, along] = (bottom_centre, top_centre)
    bottom, top = _unit(corners - centres[0]), _unit(corners - centres[1])
    band = _frustum_side_normals(corners, axis, radius_bottom, radius_top, height)
    # The rim rings' heights carry about 1e-16 of rounding; a cap's triangles lie at least
    # r (1 - cos(pi / RINGS)) / 3 beyond them, far more than this slack.
    slack = 1e-9 * (radius_bottom + radius_top)
    part = np.where(centroid_height < -height / 2.0 - slack, 0, np.where(centroid_height > height / 2.0 + slack, 2, 1))
    return np.choose(part[:, None, None], [bottom, band, top])


def _authored_mesh_normals(prim: Usd.Prim, time: Usd.TimeCode, where: str) -> np.ndarray | None:
    """A Mesh's authored normals (``primvars:normals`` over ``normals``) at its triangle corners.

    constant, uniform, varying, vertex and faceVarying interpolation are honoured; normals of the
    wrong count or with a zero/non-finite entry are ignored (drawn flat) with a warning, as Hydra
    ignores them, since they cannot change what is drawn, only how it is shaded.
    """
    mesh = UsdGeom.Mesh(prim)
    primvar = UsdGeom.PrimvarsAPI(prim).GetPrimvar("normals")
    if primvar and primvar.HasAuthoredValue():
        values, interpolation = primvar.ComputeFlattened(time), primvar.GetInterpolation()
    elif mesh.GetNormalsAttr().HasAuthoredValue():
        values, interpolation = mesh.GetNormalsAttr().Get(time), mesh.GetNormalsInterpolation()
    else:
        return None
    normals = np.asarray(values if values is not None else [], dtype=np.float64).reshape(-1, 3)
    counts = np.asarray(mesh.GetFaceVertexCountsAttr().Get(time), dtype=np.int64)
    indices = np.asarray(mesh.GetFaceVertexIndicesAttr().Get(time), dtype=np.int64)
    holes = mesh.GetHoleIndicesAttr().Get(time)
    # The same fan as _mesh's, over face-vertex slots instead of points: corner c of triangle t
    # is slot slots[t, c], which names its point, its face and its faceVarying value.
    slots = triangulate_polygons(counts, np.arange(indices.size), indices.size,
                                 holes if holes is not None else [], where)
    slots = slots[distinct_corners(indices[slots])]  # the triangles _mesh keeps
    if mesh.GetOrientationAttr().Get(time) == UsdGeom.Tokens.leftHanded:
        slots = slots[:, ::-1]
    lookup = {
        UsdGeom.Tokens.constant: (1, np.zeros_like(slots)),
        UsdGeom.Tokens.uniform: (counts.size, np.repeat(np.arange(counts.size), counts)[slots]),
        UsdGeom.Tokens.faceVarying: (indices.size, slots),
    }
    point_count = int(indices.max()) + 1 if indices.size else 0
    expected, rows = lookup.get(interpolation, (None, indices[slots]))  # vertex, varying
    # Per-point normals cover every point, used or not (compact_vertices drops unused ones later).
    too_few = normals.shape[0] < point_count if expected is None else normals.shape[0] != expected
    if too_few or not np.isfinite(normals).all() or (np.linalg.norm(normals, axis=1) == 0.0).any():
        log.warning("%s: %d %s normals do not fit the mesh or are not all finite and non-zero; drawn flat",
                    where, normals.shape[0], interpolation)
        return None
    return _unit(normals[rows])


def shading_normals(prim: Usd.Prim, time: Usd.TimeCode, points: np.ndarray, triangles: np.ndarray,
                    where: str) -> np.ndarray | None:
    """Unit normals (T,3,3) at each corner of ``tessellate_gprim``'s triangles, in its local
    space; None where the surface is drawn flat.

    Quadrics get their analytic normal at each corner (flat caps on cylinders and cones, the
    crease kept). A Mesh gets its authored normals; without them it is drawn flat, as Hydra
    draws a polygonal mesh. A subdivision cage stays flat too: it is drawn (and collided with)
    as its control mesh, and smoothing a cage's normals would shade a cube like a ball whose
    silhouette stays a cube. Cubes and planes are flat.
    """
    if prim.IsA(UsdGeom.Sphere):
        return _unit(points[triangles])
    for schema, read in _FRUSTUM_PARAMS.items():
        if prim.IsA(schema):
            return frustum_normals(points, triangles, *read(prim, time, where))
    for schema, read in _CAPSULE_PARAMS.items():
        if prim.IsA(schema):
            return capsule_normals(points, triangles, *read(prim, time, where))
    if prim.IsA(UsdGeom.Mesh):
        return _authored_mesh_normals(prim, time, where)
    return None


def vertex_normals(points: np.ndarray, triangles: np.ndarray,
                   corner_normals: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One normal per point, as a renderer wants them: (points, triangles, normals).

    Where every corner at a point has the same normal (a sphere, or a mesh with vertex normals)
    the points and triangles are returned as they are. Otherwise a point is split into one copy
    per distinct corner normal (a cylinder's rim: one for the cap, one for the side), so the
    triangles keep their order and their corners' positions.
    """
    flat_corners = corner_normals.reshape(-1, 3)
    normals = np.zeros_like(points, dtype=np.float64)
    normals[triangles.ravel()] = flat_corners
    # 1e-6 is far below any shading difference (a 64-segment facet turns by 5.6 degrees).
    if np.allclose(normals[triangles], corner_normals, rtol=0.0, atol=1e-6):
        return points, triangles, normals
    keys = np.concatenate([triangles.reshape(-1, 1).astype(np.float64), np.round(flat_corners, 6)], axis=1)
    _, first, inverse = np.unique(keys, axis=0, return_index=True, return_inverse=True)
    split = triangles.ravel()[first]
    return points[split], inverse.reshape(triangles.shape).astype(np.int32), flat_corners[first]
