"""Triangles for one USD gprim, in the prim's own (local) space and stage units.

Two layers: pure numpy shape builders (``triangulate_polygons``, ``box``, ``plane``,
``surface_of_revolution`` and the quadrics built on it), then ``tessellate_gprim`` which reads a
prim's schema attributes and calls them. ``snowpipe.ingest`` places the results in the world.

Every builder returns ``(points, triangles)``: ``points`` (P,3) float64 and ``triangles`` (T,3)
int32, wound counter-clockwise seen from outside (right-handed, outward normals), so a
divergence-theorem volume of a closed shape is positive.
"""
from __future__ import annotations

import logging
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

    ``2 * segments * rings`` triangles (4096 for 64 x 32). Unequal radii (UsdGeomCapsule_1)
    are approximated by two hemispheres joined by a cone frustum. Facet error as for ``sphere``.
    """
    half = height / 2.0
    bottom, top = _latitudes(0, rings // 2, rings), _latitudes(rings // 2, rings, rings)
    radii = np.concatenate([radius_bottom * np.sin(bottom), radius_top * np.sin(top)])
    heights = np.concatenate([-half - radius_bottom * np.cos(bottom), half - radius_top * np.cos(top)])
    radii[[0, -1]] = 0.0
    return surface_of_revolution(radii, heights, axis, segments)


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
    scheme = mesh.GetSubdivisionSchemeAttr().Get(time)
    if scheme and scheme != UsdGeom.Tokens.none:
        # The limit surface stays within the cage's hull; at snow voxel sizes the cage is close.
        log.debug("%s: subdivisionScheme %s: using the control cage", where, scheme)
    return compact_vertices(points, triangles)


def _cube(prim: Usd.Prim, time: Usd.TimeCode, where: str) -> Shape:
    return box(_positive(prim, "size", time, where))


def _sphere(prim: Usd.Prim, time: Usd.TimeCode, where: str) -> Shape:
    return sphere(_positive(prim, "radius", time, where))


def _cylinder(prim: Usd.Prim, time: Usd.TimeCode, where: str) -> Shape:
    radius = _positive(prim, "radius", time, where)
    return frustum(radius, radius, _positive(prim, "height", time, where), _axis(prim, time, where))


def _cylinder_1(prim: Usd.Prim, time: Usd.TimeCode, where: str) -> Shape:
    bottom = _positive(prim, "radiusBottom", time, where, allow_zero=True)
    top = _positive(prim, "radiusTop", time, where, allow_zero=True)
    if bottom == top == 0.0:
        raise MeshError(f"{where}: radiusBottom and radiusTop are both 0; at least one must be > 0")
    return frustum(bottom, top, _positive(prim, "height", time, where), _axis(prim, time, where))


def _cone(prim: Usd.Prim, time: Usd.TimeCode, where: str) -> Shape:
    radius = _positive(prim, "radius", time, where)
    return frustum(radius, 0.0, _positive(prim, "height", time, where), _axis(prim, time, where))


def _capsule(prim: Usd.Prim, time: Usd.TimeCode, where: str) -> Shape:
    radius = _positive(prim, "radius", time, where)
    height = _positive(prim, "height", time, where, allow_zero=True)
    return capsule(radius, radius, height, _axis(prim, time, where))


def _capsule_1(prim: Usd.Prim, time: Usd.TimeCode, where: str) -> Shape:
    bottom = _positive(prim, "radiusBottom", time, where)
    top = _positive(prim, "radiusTop", time, where)
    height = _positive(prim, "height", time, where, allow_zero=True)
    return capsule(bottom, top, height, _axis(prim, time, where))


def _plane(prim: Usd.Prim, time: Usd.TimeCode, where: str) -> Shape:
    width = _positive(prim, "width", time, where)
    return plane(width, _positive(prim, "length", time, where), _axis(prim, time, where))


# Most derived first: Cylinder_1 and Capsule_1 are separate schemas, not subclasses.
_READERS: list[tuple[type, Callable[[Usd.Prim, Usd.TimeCode, str], Shape]]] = [
    (UsdGeom.Mesh, _mesh),
    (UsdGeom.Cube, _cube),
    (UsdGeom.Sphere, _sphere),
    (UsdGeom.Cylinder, _cylinder),
    (UsdGeom.Cylinder_1, _cylinder_1),
    (UsdGeom.Cone, _cone),
    (UsdGeom.Capsule, _capsule),
    (UsdGeom.Capsule_1, _capsule_1),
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
