"""Scan conversion (phi_static) on clean and dirty meshes, level set measures and meshing."""
from __future__ import annotations

import math

import numpy as np
import pytest

from snowpipe import _native
from snowpipe.geometry.tessellate import sphere

from conftest import SHARED, box_mesh, make_simulation, sphere_level_set

VOXEL = 0.02
HALF_WIDTH = 4


def _scan_with_turns(points: np.ndarray, triangles: np.ndarray, voxel: float = VOXEL, sheet: float = 1.5 * VOXEL):
    """(phi_static, volume components, sheet components, reoriented triangles)."""
    return _native.scan_convert(np.ascontiguousarray(points, np.float64),
                                np.ascontiguousarray(triangles, np.int32), voxel, HALF_WIDTH, sheet)


def _scan(points: np.ndarray, triangles: np.ndarray, voxel: float = VOXEL, sheet: float = 1.5 * VOXEL):
    return _scan_with_turns(points, triangles, voxel, sheet)[:3]


def _shell_points(rng: np.random.Generator, radius: float, spread: float, n: int = 2000) -> np.ndarray:
    directions = rng.normal(size=(n, 3))
    directions /= np.linalg.norm(directions, axis=1, keepdims=True)
    return directions * (radius + rng.uniform(-spread, spread, size=(n, 1)))


def test01_closed_sphere_is_a_signed_distance(rng: np.random.Generator) -> None:
    radius = 0.5
    points, triangles = sphere(radius, segments=96, rings=48)
    phi, volumes, sheets = _scan(points, triangles)
    assert (volumes, sheets) == (1, 0)
    probes = _shell_points(rng, radius, 2.5 * VOXEL)
    exact = np.linalg.norm(probes, axis=1) - radius
    # Trilinear interpolation of exact voxel distances plus the facets' sag (< 0.1 % of r here).
    assert np.max(np.abs(phi.sample(probes) - exact)) < 0.3 * VOXEL
    assert phi.sample(np.zeros((1, 3)))[0] == pytest.approx(-HALF_WIDTH * VOXEL)  # deep inside
    assert phi.volume() == pytest.approx(4 / 3 * math.pi * radius**3, rel=0.01)


def test02_sphere_with_a_missing_cap_keeps_its_inside(rng: np.random.Generator) -> None:
    """Generalized winding numbers still see the inside through a hole of several voxels."""
    radius = 0.5
    points, triangles = sphere(radius, segments=64, rings=32)
    centroids = points[triangles].mean(axis=1)
    open_triangles = triangles[centroids[:, 2] > -0.8 * radius]  # a hole ~0.6 r across at the bottom
    phi_closed, *_ = _scan(points, triangles)
    phi_open, volumes, sheets = _scan(points, open_triangles)
    assert (volumes, sheets) == (1, 0)
    probes = _shell_points(rng, radius, 3 * VOXEL)
    probes = probes[probes[:, 2] > -0.5 * radius]  # away from the hole's rim
    assert np.array_equal(np.sign(phi_open.sample(probes)), np.sign(phi_closed.sample(probes)))
    assert phi_open.sample(np.array([[0.0, 0.0, 0.0], [0.0, 0.0, 0.3]])).max() < 0


def test03_open_quad_becomes_a_thin_solid() -> None:
    points = np.array([[-0.5, -0.5, 0], [0.5, -0.5, 0], [0.5, 0.5, 0], [-0.5, 0.5, 0]], float)
    triangles = np.array([[0, 1, 2], [0, 2, 3]])
    half = 1.5 * VOXEL
    phi, volumes, sheets = _scan(points, triangles, sheet=half)
    assert (volumes, sheets) == (0, 1)
    z = np.array([-3, -1, 0, 1, 3]) * VOXEL
    probes = np.stack([np.zeros_like(z), np.zeros_like(z), z], axis=1)
    np.testing.assert_allclose(phi.sample(probes), np.abs(z) - half, atol=1e-5)


def test04_inverted_box_is_flipped_not_hollowed() -> None:
    points, triangles = box_mesh([-0.3, -0.3, -0.3], [0.3, 0.3, 0.3])
    phi, volumes, _ = _scan(points, triangles[:, ::-1])
    assert volumes == 1
    assert phi.sample(np.array([[0.0, 0.0, 0.0]]))[0] < 0
    assert phi.sample(np.array([[0.0, 0.0, 0.4]]))[0] > 0


def test04b_a_flipped_face_does_not_open_a_closed_box() -> None:
    """One quad of a closed box wound the wrong way (a common DCC export fault) made the winding
    number read it as open, so it collided as a hollow sheet. Its edges still pair up, so the
    winding its neighbours agree on is unambiguous: the two triangles are turned, the box is one
    signed volume, and phi matches the clean box's to float precision. An open mesh with a
    flipped face is left as it is (no edge pairing implies a winding there)."""
    points, triangles = box_mesh([-0.3, -0.3, -0.3], [0.3, 0.3, 0.3])
    top = np.flatnonzero(points[triangles][:, :, 2].min(axis=1) > 0.29)
    assert top.size == 2
    flipped = triangles.copy()
    flipped[top] = flipped[top][:, ::-1]
    clean_phi, *_ = _scan(points, triangles)
    phi, volumes, sheets, turned = _scan_with_turns(points, flipped)
    assert (volumes, sheets) == (1, 0) and sorted(turned) == sorted(top.tolist())
    probes = np.random.default_rng(4).uniform(-0.4, 0.4, size=(500, 3))
    np.testing.assert_allclose(phi.sample(probes), clean_phi.sample(probes), atol=1e-6)
    *_, untouched = _scan_with_turns(points, triangles)
    assert untouched == []
    open_box = np.delete(flipped, np.flatnonzero(points[flipped][:, :, 2].max(axis=1) < -0.29), axis=0)
    assert _scan_with_turns(points, open_box)[3] == []


def test04c_welding_keeps_mirrored_corners_apart() -> None:
    """Welding by a hash of the quantized position alone made (x, y, z) and (x, -y, -z) one
    point, so a box and its mirror image through the x axis were one component (and every box
    centred on the origin lost its closedness). Two separate boxes are two volumes."""
    a_points, a_tris = box_mesh([0.3, 0.2, 0.2], [0.5, 0.4, 0.4])
    b_points, b_tris = box_mesh([0.3, -0.4, -0.4], [0.5, -0.2, -0.2])
    points = np.vstack([a_points, b_points])
    triangles = np.vstack([a_tris, b_tris + len(a_points)])
    phi, volumes, sheets = _scan(points, triangles)
    assert (volumes, sheets) == (2, 0)
    assert phi.sample(np.array([[0.4, 0.3, 0.3], [0.4, -0.3, -0.3]])).max() < 0


def _usd_mesh(path) -> tuple[np.ndarray, np.ndarray]:
    from snowpipe.ingest import load_scene

    geometry = load_scene(path)
    return np.array(geometry.points), np.array(geometry.triangles)


@pytest.mark.skipif(not (SHARED / "assets/bunny/bunny.usdc").exists(), reason="needs ../shared/assets (bunny)")
def test05_bunny_with_holes_in_its_base(rng: np.random.Generator) -> None:
    points, triangles = _usd_mesh(SHARED / "assets/bunny/bunny.usdc")
    lo, hi = points.min(axis=0), points.max(axis=0)
    centroids = points[triangles].mean(axis=1)
    base = lo[2] + 0.04 * (hi[2] - lo[2])
    holed = triangles[centroids[:, 2] > base]  # the scanned bunny's open base
    assert len(holed) < len(triangles)
    phi_closed, *_ = _scan(points, triangles, voxel=0.01)
    phi_holed, volumes, _ = _scan(points, holed, voxel=0.01)
    probes = lo + rng.uniform(size=(4000, 3)) * (hi - lo)
    probes = probes[probes[:, 2] > base + 0.05]
    closed, holed_values = phi_closed.sample(probes), phi_holed.sample(probes)
    near = np.abs(closed) < 0.03  # inside the band, where sign errors would show
    assert near.sum() > 200
    agree = np.mean(np.sign(closed[near]) == np.sign(holed_values[near]))
    assert agree > 0.995


@pytest.mark.skipif(not (SHARED / "assets/teapot_open/teapot.usdc").exists(), reason="needs ../shared/assets (teapot)")
def test06_dirty_open_teapot_has_an_inside() -> None:
    points, triangles = _usd_mesh(SHARED / "assets/teapot_open/teapot.usdc")
    lo, hi = points.min(axis=0), points.max(axis=0)
    phi, volumes, sheets = _scan(points, triangles, voxel=0.01)
    assert volumes >= 1
    centre = np.array([[(lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2, lo[2] + 0.4 * (hi[2] - lo[2])]])
    assert phi.sample(centre)[0] < 0  # inside the body
    outside = np.array([[hi[0] + 0.1, hi[1] + 0.1, hi[2] + 0.1], [(lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2, hi[2] + 0.05]])
    assert np.all(phi.sample(outside) > 0)


def test07_meshing_winds_faces_outward() -> None:
    sphere_ls = sphere_level_set(0.4, VOXEL)
    points, normals, triangles, quads = sphere_ls.mesh()
    assert len(points) > 100 and len(quads) + len(triangles) > 100
    assert np.all(np.einsum("ij,ij->i", normals, points) > 0)  # vertex normals point away from the centre
    faces = np.concatenate([quads[:, :3], triangles]) if len(triangles) else quads[:, :3]
    a, b, c = (points[faces[:, k]] for k in range(3))
    face_normals = np.cross(b - a, c - a)
    assert np.mean(np.einsum("ij,ij->i", face_normals, (a + b + c) / 3) > 0) > 0.99
    np.testing.assert_allclose(np.linalg.norm(points, axis=1), 0.4, atol=0.1 * VOXEL)


def _corner_agreement(points: np.ndarray, normals: np.ndarray, triangles: np.ndarray,
                      quads: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per face corner: the vertex normal's dot with its face's normal, and whether every face
    around that vertex lies within 90 degrees of this face (the vertex does not fold back)."""
    p = points.astype(np.float64)
    faces = [(quads, np.cross(p[quads[:, 2]] - p[quads[:, 0]], p[quads[:, 3]] - p[quads[:, 1]]))]
    if len(triangles):
        faces.append((triangles, np.cross(p[triangles[:, 1]] - p[triangles[:, 0]], p[triangles[:, 2]] - p[triangles[:, 0]])))
    corner_vertex = np.concatenate([f.reshape(-1) for f, _ in faces])
    corner_face_n = np.concatenate([np.repeat(n, f.shape[1], axis=0) for f, n in faces])
    unit = corner_face_n / np.linalg.norm(corner_face_n, axis=1, keepdims=True)
    dot = np.einsum("ij,ij->i", normals[corner_vertex].astype(np.float64), unit)
    # The least dot of this face with any face that shares the corner's vertex.
    order = np.argsort(corner_vertex, kind="stable")
    starts = np.r_[0, np.flatnonzero(np.diff(corner_vertex[order])) + 1]
    flat = np.ones(len(corner_vertex), bool)
    for a, b in zip(starts, np.r_[starts[1:], len(order)]):
        ring = order[a:b]
        flat[ring] = (unit[ring] @ unit[ring].T > 0.0).all(axis=1)
    return dot, flat


def test07b_mesh_normals_agree_with_the_winding_on_thin_snow() -> None:
    """A renderer shades a face whose vertex normals face away from it black. The mesh's normals
    are the area-weighted sums of the face normals around each vertex, and a sum of vectors that
    all lie within 90 degrees of a face does too: at every corner whose faces do not fold back,
    the normal lies on the face's outer side, with no tolerance. The case is a first frame's
    dusting, snow thinner than a voxel meshed with one voxel of cover (publish), where phi's
    gradient reads the layer's far side (at fig12_drift's frame 1, 13 % of corners faced away)."""
    points = np.array([[-0.5, -0.5, 0.0], [0.5, -0.5, 0.0], [0.5, 0.5, 0.0], [-0.5, 0.5, 0.0]])
    sim = make_simulation(points, np.array([[0, 1, 2], [0, 2, 3]], np.int32), voxel_size=0.025,
                          radius=0.02, depth=0.01, frames=1)
    sim.simulate_frame()
    mesh_points, normals, triangles, quads = sim.phi_snow(1.0).mesh()
    assert len(quads) > 1000
    dot, flat = _corner_agreement(mesh_points, normals, triangles, quads)
    assert flat.mean() > 0.9  # the check covers nearly every corner
    assert (dot[flat] > 0.0).all(), np.count_nonzero(dot[flat] <= 0.0)
    np.testing.assert_allclose(np.linalg.norm(normals, axis=1), 1.0, atol=1e-6)


def test08_level_set_volume_and_band() -> None:
    radius = 0.3
    s = sphere_level_set(radius, 0.01)
    assert s.volume() == pytest.approx(4 / 3 * math.pi * radius**3, rel=0.005)
    assert _native.narrow_band_half_width(0.05, 0.01) == 8  # ceil(r/dx) + 3 (paper 4.3: gamma >= r_wp)


def _mesh_offsets(grid, adaptivity: float) -> np.ndarray:
    """|phi| (trilinear) at every vertex and face centroid of ``grid``'s mesh, in voxels."""
    points, _, triangles, quads = grid.mesh(adaptivity)
    faces = [points[quads].mean(axis=1)] + ([points[triangles].mean(axis=1)] if len(triangles) else [])
    probes = np.concatenate([points, *faces]).astype(np.float64)
    return np.abs(grid.sample(probes)) / grid.voxel_size


@pytest.mark.parametrize("radius_voxels", [8, 32, 64])
@pytest.mark.parametrize("adaptivity", [0.0, 0.01, 0.02])
def test09_published_mesh_lies_within_half_a_voxel_of_the_level_set(adaptivity: float, radius_voxels: int) -> None:
    """Issue 13: the published mesh, at any allowed publish.mesh_adaptivity (OpenVDB
    volumeToMesh; config caps it at 0.02), stays within half a voxel of the zero crossing it
    meshes, at its vertices and its face centres. Spheres span the curvatures a merged face cuts:
    small ones curve within a leaf, large ones let faces grow to a leaf's 8 voxels."""
    grid = sphere_level_set(radius_voxels * VOXEL, VOXEL)
    assert _mesh_offsets(grid, adaptivity).max() <= 0.5
    if adaptivity:
        assert len(grid.mesh(adaptivity)[0]) < len(grid.mesh(0.0)[0])  # it does merge


def test10_a_narrowed_band_keeps_the_surface_inside_and_outside() -> None:
    """restrict_band (the published grids): only |phi| < band stays active, inactive values keep
    their side, and the mesh, its normals and the enclosed volume are those of the full band."""
    full = sphere_level_set(0.4, VOXEL, 6)
    narrow = full.narrowed(3)
    assert narrow.background == pytest.approx(3 * VOXEL)
    assert narrow.active_voxel_count < 0.6 * full.active_voxel_count
    centre_and_far = np.array([[0.0, 0.0, 0.0], [0.25, 0.0, 0.0], [0.0, 0.0, 0.6]])
    assert np.sign(narrow.sample(centre_and_far)).tolist() == [-1.0, -1.0, 1.0]
    for a, b in zip(full.mesh(), narrow.mesh()):
        np.testing.assert_array_equal(a, b)
    assert narrow.inside_volume() == pytest.approx(full.inside_volume(), rel=1e-12)
    assert full.narrowed(50).active_voxel_count == full.active_voxel_count  # never wider than its own


def test11_half_floats_shrink_the_file_within_their_precision(tmp_path) -> None:
    """publish.half_float: 2 bytes a voxel instead of 4 (Blosc compresses both, so the file
    shrinks by less than half), and IEEE halves carry an 11-bit significand, so a value keeps its
    first 2^-11 (relative); over a 3-voxel band that is under 0.0015 voxel. Full floats (what
    checkpoints write) come back exactly."""
    grid = sphere_level_set(0.4, VOXEL)
    paths = {half: tmp_path / f"half{int(half)}.vdb" for half in (False, True)}
    for half, path in paths.items():
        _native.write_vdb(str(path), [grid], ["surface"], {}, np.eye(4), 1.0, None, half)
    assert paths[True].stat().st_size < paths[False].stat().st_size
    rng = np.random.default_rng(7)
    probes = rng.uniform(-0.45, 0.45, (4000, 3))
    full, half = (_native.read_vdb_grid(str(paths[h]), "surface", VOXEL, 1.0).sample(probes) for h in (False, True))
    np.testing.assert_allclose(full, grid.sample(probes), rtol=0, atol=1e-5 * VOXEL)  # float rounding
    # Each of the 8 voxels interpolated is off by at most 2^-11 of itself (|phi| <= 3 voxels).
    np.testing.assert_allclose(half, full, rtol=0, atol=2.0**-11 * 3 * VOXEL)
    assert np.any(half != full)
