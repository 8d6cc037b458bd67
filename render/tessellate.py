"""Triangles from USD topology and from the implicit gprims (Cube, Sphere, Cylinder, ...).

Everything here is plain numpy in the prim's local space (stage units); transforms and
materials are applied by :mod:`render.usdscene`. Shapes follow the UsdGeom schema: centred
at the origin, ``axis`` names the long axis (Cylinder, Cone, Capsule) or the normal (Plane).
"""
from __future__ import annotations

import numpy as np

Triangles = tuple[np.ndarray, np.ndarray]  # points (N,3) float64, faces (M,3) int64

# Segments around the axis / from pole to pole: smooth enough for a 512^2 frame.
RING_SEGMENTS = 32
SPHERE_STACKS = 16


def triangulate(counts: np.ndarray, indices: np.ndarray, holes: np.ndarray | None = None,
                left_handed: bool = False) -> np.ndarray:
    """Fan-triangulate polygons; returns (M,3) int64 vertex indices.

    ``counts``/``indices`` are faceVertexCounts/faceVertexIndices; faces listed in ``holes``
    (holeIndices) and faces with fewer than 3 vertices are dropped. A fan is exact for the
    convex n-gons that USD assets carry. ``left_handed`` flips the winding to right-handed.
    """
    counts = np.asarray(counts, dtype=np.int64).reshape(-1)
    indices = np.asarray(indices, dtype=np.int64).reshape(-1)
    if counts.size == 0 or indices.size == 0:
        return np.zeros((0, 3), dtype=np.int64)
    if counts.sum() != indices.size:
        raise ValueError(f"faceVertexCounts sum to {counts.sum()} but there are {indices.size} indices")
    starts = np.concatenate(([0], np.cumsum(counts)[:-1]))
    keep = counts >= 3
    if holes is not None and len(holes):
        hole_ids = np.asarray(holes, dtype=np.int64)
        keep[hole_ids[(hole_ids >= 0) & (hole_ids < counts.size)]] = False
    tri_counts = np.where(keep, counts - 2, 0)
    total = int(tri_counts.sum())
    face_of_tri = np.repeat(np.arange(counts.size), tri_counts)
    # k = 1 .. count-2 within each face: position of the triangle inside its fan.
    first_tri = np.concatenate(([0], np.cumsum(tri_counts)[:-1]))
    k = np.arange(total) - np.repeat(first_tri, tri_counts) + 1
    base = starts[face_of_tri]
    tris = np.stack([indices[base], indices[base + k], indices[base + k + 1]], axis=1)
    if left_handed:
        tris = tris[:, [0, 2, 1]]
    return tris


def _axis_frame(axis: str) -> np.ndarray:
    """Rows map a canonical Z-axis shape to ``axis`` (a cyclic permutation keeps handedness)."""
    if axis == "X":
        return np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [1.0, 0.0, 0.0]])
    if axis == "Y":
        return np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
    return np.eye(3)


def _revolve(profile_r: np.ndarray, profile_z: np.ndarray, axis: str) -> Triangles:
    """Surface of revolution about the canonical Z axis through (r, z) profile points.

    Profile points with r == 0 become single pole vertices so caps and apexes close.
    """
    angles = np.linspace(0.0, 2.0 * np.pi, RING_SEGMENTS, endpoint=False)
    cos, sin = np.cos(angles), np.sin(angles)
    points: list[np.ndarray] = []
    ring_start: list[int] = []  # first vertex of each profile ring; poles have one vertex
    for r, z in zip(profile_r, profile_z):
        ring_start.append(sum(len(p) for p in points))
        if r == 0.0:
            points.append(np.array([[0.0, 0.0, z]]))
        else:
            points.append(np.stack([r * cos, r * sin, np.full_like(cos, z)], axis=1))
    faces: list[np.ndarray] = []
    seg = np.arange(RING_SEGMENTS)
    nxt = (seg + 1) % RING_SEGMENTS
    for i in range(len(profile_r) - 1):
        a, b = ring_start[i], ring_start[i + 1]
        a_pole, b_pole = profile_r[i] == 0.0, profile_r[i + 1] == 0.0
        if a_pole and b_pole:
            continue
        if a_pole:
            faces.append(np.stack([np.full_like(seg, a), b + nxt, b + seg], axis=1))
        elif b_pole:
            faces.append(np.stack([a + seg, a + nxt, np.full_like(seg, b)], axis=1))
        else:
            faces.append(np.stack([a + seg, a + nxt, b + nxt], axis=1))
            faces.append(np.stack([a + seg, b + nxt, b + seg], axis=1))
    pts = np.concatenate(points) @ _axis_frame(axis)
    return pts, np.concatenate(faces).astype(np.int64)


def cube(size: float) -> Triangles:
    h = 0.5 * size
    corners = np.array([[x, y, z] for x in (-h, h) for y in (-h, h) for z in (-h, h)])
    quads = np.array([[0, 1, 3, 2], [4, 6, 7, 5], [0, 4, 5, 1], [2, 3, 7, 6], [0, 2, 6, 4], [1, 5, 7, 3]])
    return corners, triangulate(np.full(6, 4), quads.reshape(-1))


def sphere(radius: float) -> Triangles:
    theta = np.linspace(0.0, np.pi, SPHERE_STACKS + 1)
    r = radius * np.sin(theta)
    r[0] = r[-1] = 0.0
    return _revolve(r, -radius * np.cos(theta), "Z")


def cylinder(radius: float, height: float, axis: str) -> Triangles:
    h = 0.5 * height
    return _revolve(np.array([0.0, radius, radius, 0.0]), np.array([-h, -h, h, h]), axis)


def cone(radius: float, height: float, axis: str) -> Triangles:
    h = 0.5 * height
    return _revolve(np.array([0.0, radius, 0.0]), np.array([-h, -h, h]), axis)


def capsule(radius: float, height: float, axis: str) -> Triangles:
    """``height`` is the cylinder part; hemispherical caps of ``radius`` sit on each end."""
    half = SPHERE_STACKS // 2
    theta = np.linspace(0.0, 0.5 * np.pi, half + 1)
    low_r, low_z = radius * np.sin(theta), -0.5 * height - radius * np.cos(theta)
    r = np.concatenate([low_r, low_r[::-1]])
    z = np.concatenate([low_z, -low_z[::-1]])
    r[0] = r[-1] = 0.0
    return _revolve(r, z, axis)


def plane(width: float, length: float, axis: str) -> Triangles:
    """UsdGeomPlane: ``axis`` is the normal; width runs along x (z when the normal is X)."""
    w, l = 0.5 * width, 0.5 * length
    if axis == "X":
        pts = np.array([[0, -l, -w], [0, l, -w], [0, l, w], [0, -l, w]], dtype=np.float64)
    elif axis == "Y":
        pts = np.array([[-w, 0, -l], [-w, 0, l], [w, 0, l], [w, 0, -l]], dtype=np.float64)
    else:
        pts = np.array([[-w, -l, 0], [w, -l, 0], [w, l, 0], [-w, l, 0]], dtype=np.float64)
    return pts, np.array([[0, 1, 2], [0, 2, 3]], dtype=np.int64)
