"""The shared USD geometry (``snowpipe.geometry``): one walk serves the simulation's ingest and
the renderer, and the renderer's shading normals.

Stages are built in tmp_path. Expected values come from the shapes' definitions: a sphere's
normal at p is p / |p|, an ellipsoid's the inverse transpose of its scale applied to that, a
cylinder's cap normal is its axis and its side normal is radial.
"""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from pxr import Gf, Sdf, Usd, UsdGeom, Vt

from render import usdscene
from render.errors import RenderInputError
from render.mitsuba_scene import SceneRenderer
from render.settings import RenderSettings
from snowpipe.geometry import tessellate
from snowpipe.geometry.tessellate import RINGS, SEGMENTS
from snowpipe.ingest import load_scene
from snowpipe.units import stage_to_sim

# A float32 coordinate of a few metres is good to about 1e-6 m; anything within 1e-5 m is the
# same corner, and no two corners of the scenes below are that close.
SAME_POINT_M = 1e-5
# Mitsuba stores normals as float32: good to about 1e-7 per component.
SAME_NORMAL = 1e-5
SPHERE_TRIANGLES = 2 * SEGMENTS * (RINGS - 1)  # tessellate.sphere's docstring
CYLINDER_TRIANGLES = 4 * SEGMENTS  # tessellate.frustum's docstring
CUBE_TRIANGLES = 12


def _new_stage(path: Path, up_axis: str = "Y", meters_per_unit: float = 0.01) -> Usd.Stage:
    stage = Usd.Stage.CreateNew(str(path))
    UsdGeom.SetStageUpAxis(stage, up_axis)
    UsdGeom.SetStageMetersPerUnit(stage, meters_per_unit)
    return stage


def _rock(stage: Usd.Stage, path: str) -> None:
    """A tetrahedron with no mirror symmetry, wound outward: a mirrored copy left unflipped
    would show its inside."""
    mesh = UsdGeom.Mesh.Define(stage, path)
    mesh.CreatePointsAttr(Vt.Vec3fArray([Gf.Vec3f(0, 0, 0), Gf.Vec3f(40, 0, 0),
                                         Gf.Vec3f(0, 30, 0), Gf.Vec3f(0, 0, 20)]))
    mesh.CreateFaceVertexCountsAttr([3, 3, 3, 3])
    mesh.CreateFaceVertexIndicesAttr([0, 2, 1, 0, 1, 3, 0, 3, 2, 1, 2, 3])
    mesh.CreateSubdivisionSchemeAttr(UsdGeom.Tokens.none)


def _mixed_scene(tmp_path: Path) -> Path:
    """Y up, centimetres: a ground plane, a sphere, a rock through two native instances (one
    mirrored), a PointInstancer of cubes and cylinders with one instance masked and one mirrored,
    and an invisible cube."""
    stage = _new_stage(tmp_path / "mixed.usda")
    UsdGeom.Xform.Define(stage, "/World")
    ground = UsdGeom.Plane.Define(stage, "/World/Ground")
    ground.CreateWidthAttr(1000.0), ground.CreateLengthAttr(1000.0), ground.CreateAxisAttr("Y")
    ball = UsdGeom.Sphere.Define(stage, "/World/Ball")
    ball.CreateRadiusAttr(50.0)
    ball.AddTranslateOp().Set(Gf.Vec3d(0, 50, 0))
    ball.CreateDisplayColorAttr([Gf.Vec3f(0.8, 0.2, 0.1)])
    stage.CreateClassPrim("/Assets")
    _rock(stage, "/Assets/Rock/Geom")
    for name, scale, x in (("RockA", (1, 1, 1), 200.0), ("RockB", (-1, 1, 1), -200.0)):
        rock = UsdGeom.Xform.Define(stage, f"/World/{name}")
        rock.GetPrim().GetReferences().AddInternalReference("/Assets/Rock")
        rock.GetPrim().SetInstanceable(True)
        rock.AddTranslateOp().Set(Gf.Vec3d(x, 0, 100))
        rock.AddScaleOp().Set(Gf.Vec3f(*scale))
    instancer = UsdGeom.PointInstancer.Define(stage, "/World/Pebbles")
    pebble = UsdGeom.Cube.Define(stage, "/World/Pebbles/Prototypes/Pebble")
    pebble.CreateSizeAttr(20.0)
    post = UsdGeom.Cylinder.Define(stage, "/World/Pebbles/Prototypes/Post")
    post.CreateRadiusAttr(5.0), post.CreateHeightAttr(40.0), post.CreateAxisAttr("Y")
    instancer.CreatePrototypesRel().SetTargets([pebble.GetPath(), post.GetPath()])
    instancer.CreateProtoIndicesAttr([0, 0, 1, 1])
    instancer.CreatePositionsAttr(Vt.Vec3fArray([Gf.Vec3f(300, 10, -300), Gf.Vec3f(-300, 10, -300),
                                                 Gf.Vec3f(300, 20, 300), Gf.Vec3f(-300, 20, 300)]))
    instancer.CreateScalesAttr(Vt.Vec3fArray([Gf.Vec3f(1, 1, 1), Gf.Vec3f(1, 1, 1),
                                              Gf.Vec3f(-1, 1, 1), Gf.Vec3f(1, 1, 1)]))
    instancer.CreateInvisibleIdsAttr([1])
    hidden = UsdGeom.Cube.Define(stage, "/World/Hidden")
    hidden.CreateSizeAttr(30.0)
    hidden.AddTranslateOp().Set(Gf.Vec3d(0, 300, 0))
    hidden.CreateVisibilityAttr(UsdGeom.Tokens.invisible)
    stage.GetRootLayer().Save()
    return tmp_path / "mixed.usda"


def _render_triangles_m(stage: Usd.Stage) -> np.ndarray:
    """The renderer's scene triangles, (T,3,3) corners, converted to sim metres."""
    meshes = usdscene.gather_scene(stage, 1)
    up, mpu = str(UsdGeom.GetStageUpAxis(stage)), float(UsdGeom.GetStageMetersPerUnit(stage))
    return np.concatenate([stage_to_sim(m.points.astype(np.float64), up, mpu)[m.faces] for m in meshes])


def _signed_volume(corners: np.ndarray) -> float:
    return float(np.einsum("ij,ij->i", corners[:, 0], np.cross(corners[:, 1], corners[:, 2])).sum() / 6.0)


def _match_oriented(ours: np.ndarray, theirs: np.ndarray) -> np.ndarray:
    """For each triangle of ``ours`` the index of the same triangle in ``theirs``, corners in the
    same cyclic order (so the same winding); -1 where there is none."""
    centres = theirs.mean(axis=1)
    found = np.full(len(ours), -1)
    for start in range(0, len(ours), 512):  # chunks keep the distance matrix small
        block = ours[start:start + 512]
        distance = np.linalg.norm(block.mean(axis=1)[:, None] - centres[None], axis=2)
        nearest = distance.argmin(axis=1)
        candidates = theirs[nearest]
        same = np.zeros(len(block), bool)
        for shift in range(3):
            same |= (np.abs(np.roll(block, shift, axis=1) - candidates) < SAME_POINT_M).all(axis=(1, 2))
        found[start:start + len(block)] = np.where(same, nearest, -1)
    return found


def test01_render_walk_and_ingest_walk_give_the_same_triangles(tmp_path: Path) -> None:
    """Same oriented world triangles after units and up axis: instances, a mirrored instance, a
    masked and a mirrored PointInstancer copy, a sphere; the invisible cube in neither."""
    path = _mixed_scene(tmp_path)
    collided = load_scene(path)
    ingest_corners = collided.points[collided.triangles]
    render_corners = _render_triangles_m(Usd.Stage.Open(str(path)))
    # ground + sphere + two rocks + one visible cube (the other is masked) + two cylinders
    expected = 2 + SPHERE_TRIANGLES + 2 * 4 + CUBE_TRIANGLES + 2 * CYLINDER_TRIANGLES
    assert len(ingest_corners) == len(render_corners) == expected
    assert "/World/Hidden" not in collided.prim_paths
    match = _match_oriented(render_corners, ingest_corners)
    assert (match >= 0).all(), f"{(match < 0).sum()} drawn triangles are not collided with in the same winding"
    assert len(np.unique(match)) == len(match), "one drawn triangle per collided triangle"
    # Every closed shape wound outward, mirrored copies included: the volume is the sum of the
    # shapes' own (the plane passes through the origin and adds none). One copy inside out
    # would subtract its volume twice.
    rock = 0.4 * 0.3 * 0.2 / 6
    ball, post = (_signed_volume(points[triangles]) for points, triangles in
                  (tessellate.sphere(0.5), tessellate.frustum(0.05, 0.05, 0.4, "Z")))
    assert _signed_volume(render_corners) == pytest.approx(ball + 2 * rock + 0.2 ** 3 + 2 * post, rel=1e-6)
    assert _signed_volume(ingest_corners) == pytest.approx(ball + 2 * rock + 0.2 ** 3 + 2 * post, rel=1e-6)


def test02_a_non_colliding_prop_is_drawn_but_not_collided_with(tmp_path: Path) -> None:
    stage = _new_stage(tmp_path / "prop.usda", "Z", 1.0)
    UsdGeom.Cube.Define(stage, "/Ground").CreateSizeAttr(1.0)
    prop = UsdGeom.Cube.Define(stage, "/Prop")
    prop.CreateSizeAttr(1.0)
    prop.AddTranslateOp().Set(Gf.Vec3d(5, 0, 0))
    prop.GetPrim().CreateAttribute("snowpipe:collider", Sdf.ValueTypeNames.Bool).Set(False)
    stage.GetRootLayer().Save()
    collided = load_scene(tmp_path / "prop.usda")
    assert collided.prim_paths == ("/Ground",) and collided.points[:, 0].max() == pytest.approx(0.5)
    drawn = usdscene.gather_scene(Usd.Stage.Open(str(tmp_path / "prop.usda")), 1)
    assert sum(len(m.faces) for m in drawn) == 2 * CUBE_TRIANGLES
    assert usdscene.bound_of(drawn)[1][0] == pytest.approx(5.5)


def test03_render_refuses_what_the_simulation_refuses(tmp_path: Path) -> None:
    """The render walk is as strict as the ingest's, reported as the renderer's input error."""
    stage = _new_stage(tmp_path / "bad.usda")
    UsdGeom.Cube.Define(stage, "/Box").GetPrim().CreateAttribute("snowpipe:receive", Sdf.ValueTypeNames.Int).Set(1)
    with pytest.raises(RenderInputError, match="/Box: snowpipe:receive = 1; allowed a bool"):
        usdscene.gather_scene(stage, 1)
    instancer = UsdGeom.PointInstancer.Define(stage, "/Rocks")
    instancer.CreatePrototypesRel().SetTargets(["/Box"])
    instancer.CreateProtoIndicesAttr([0, 3])
    instancer.CreatePositionsAttr(Vt.Vec3fArray([Gf.Vec3f(0, 0, 0)] * 2))
    stage.GetPrimAtPath("/Box").GetAttribute("snowpipe:receive").Clear()
    with pytest.raises(RenderInputError, match=r"/Rocks: protoIndices\[1\] = 3 is out of range"):
        usdscene.gather_scene(stage, 1)


def _mitsuba_normals(meshes: dict[str, usdscene.TriMesh], name: str) -> tuple[np.ndarray, np.ndarray]:
    """(positions, normals) of one mesh as Mitsuba holds them after a scene build."""
    pose = usdscene.CameraPose(np.array([0.0, 0.0, 10.0]), np.zeros(3), np.array([0.0, 1.0, 0.0]), 40.0, 0.01, 100.0)
    renderer = SceneRenderer(RenderSettings(resolution=(8, 8), spp=1), "Y")
    renderer.update(meshes, pose)
    # Through the renderer's own mitsuba: importing it here first would load drjit before
    # render.backend has pointed it at a usable libLLVM.
    params = renderer.mi.traverse(renderer._slots[name].mesh)
    return (np.array(params["vertex_positions"]).reshape(-1, 3), np.array(params["vertex_normals"]).reshape(-1, 3))


def test04_curved_gprims_reach_mitsuba_with_their_analytic_normals(tmp_path: Path) -> None:
    """An ellipsoid (a sphere scaled 1 x 2 x 1: normal (x, y / 4, z) normalised) and a cylinder
    (caps along +-Y, a crease at the rims, the side radial) are smooth in Mitsuba, not faceted,
    and their normals are these, not Mitsuba's recomputed ones."""
    stage = _new_stage(tmp_path / "round.usda", "Y", 1.0)
    ball = UsdGeom.Sphere.Define(stage, "/Ball")
    ball.CreateRadiusAttr(1.0)
    ball.AddScaleOp().Set(Gf.Vec3f(1, 2, 1))
    ball.CreateDisplayColorAttr([Gf.Vec3f(0.9, 0.1, 0.1)])
    post = UsdGeom.Cylinder.Define(stage, "/Post")
    post.CreateRadiusAttr(0.5), post.CreateHeightAttr(2.0), post.CreateAxisAttr("Y")
    post.AddTranslateOp().Set(Gf.Vec3d(5, 0, 0))
    post.CreateDisplayColorAttr([Gf.Vec3f(0.1, 0.9, 0.1)])
    meshes = {f"scene_{i}": m for i, m in enumerate(usdscene.gather_scene(stage, 1))}
    by_color = {m.color: name for name, m in meshes.items()}
    points, normals = _mitsuba_normals(meshes, by_color[(0.9, 0.1, 0.1)])
    assert len(points) == SEGMENTS * (RINGS - 1) + 2, "a sphere has no crease: no vertex is split"
    expected = points / np.array([1.0, 4.0, 1.0])
    assert np.abs(normals - expected / np.linalg.norm(expected, axis=1, keepdims=True)).max() < SAME_NORMAL
    points, normals = _mitsuba_normals(meshes, by_color[(0.1, 0.9, 0.1)])
    assert len(meshes[by_color[(0.1, 0.9, 0.1)]].faces) == CYLINDER_TRIANGLES
    # Each rim point is split in two (cap, side); the cap centres stay single.
    assert len(points) == 4 * SEGMENTS + 2
    on_cap = np.abs(np.abs(normals[:, 1]) - 1.0) < SAME_NORMAL
    assert (np.sign(normals[on_cap, 1]) == np.sign(points[on_cap, 1])).all(), "caps face away from the middle"
    radial = points[~on_cap] - np.array([5.0, 0.0, 0.0])
    radial[:, 1] = 0.0
    assert on_cap.sum() == 2 * (SEGMENTS + 1)
    assert np.abs(normals[~on_cap] - radial / np.linalg.norm(radial, axis=1, keepdims=True)).max() < SAME_NORMAL


def test05_mirrored_copies_keep_outward_normals(tmp_path: Path) -> None:
    """Normals go through the inverse transpose, so a mirrored sphere's still point out, and
    agree with its (flipped back) winding."""
    stage = _new_stage(tmp_path / "mirror.usda", "Y", 1.0)
    ball = UsdGeom.Sphere.Define(stage, "/Ball")
    ball.AddTranslateOp().Set(Gf.Vec3d(3, 0, 0))
    ball.AddScaleOp().Set(Gf.Vec3f(-1, 1, 1))
    (mesh,) = usdscene.gather_scene(stage, 1)
    outward = mesh.points - np.array([3.0, 0.0, 0.0], np.float32)
    assert (np.einsum("ij,ij->i", mesh.normals, outward) > 0.99).all()
    corners = mesh.points[mesh.faces]
    facing = np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0])
    assert (np.einsum("ij,ij->i", facing, mesh.normals[mesh.faces].mean(axis=1)) > 0).all()
    # A sphere scaled flat (a common way to hide a prop) has no inverse transform: still drawn,
    # as a disc whose normals face up and down (zero on the rim, where the sphere's own normal
    # had no Y part to keep).
    flat = UsdGeom.Sphere.Define(stage, "/Flat")
    flat.AddScaleOp().Set(Gf.Vec3f(1, 0, 1))
    flat.CreateDisplayColorAttr([Gf.Vec3f(0.1, 0.1, 0.1)])
    disc = next(m for m in usdscene.gather_scene(stage, 1) if m.color == (0.1, 0.1, 0.1))
    on_rim = tessellate.sphere(1.0)[0][:, 1] == 0.0  # a sphere's points, in the order drawn
    assert (disc.points[:, 1] == 0.0).all() and 0 < on_rim.sum() < len(on_rim) / 2
    assert np.allclose(np.abs(disc.normals[~on_rim, 1]), 1.0) and (disc.normals[on_rim] == 0.0).all()


def _cube_mesh(stage: Usd.Stage, path: str) -> UsdGeom.Mesh:
    points, _ = tessellate.box(2.0)
    mesh = UsdGeom.Mesh.Define(stage, path)
    mesh.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(points.astype(np.float32)))
    quads = [(0, 4, 6, 2), (1, 3, 7, 5), (0, 1, 5, 4), (2, 6, 7, 3), (0, 2, 3, 1), (4, 5, 7, 6)]  # -X +X -Y +Y -Z +Z
    mesh.CreateFaceVertexCountsAttr([4] * 6)
    mesh.CreateFaceVertexIndicesAttr(np.ravel(quads).tolist())
    mesh.CreateSubdivisionSchemeAttr(UsdGeom.Tokens.none)
    return mesh


def test06_mesh_normals_as_authored_else_flat(tmp_path: Path) -> None:
    """faceVarying normals per face of a cube keep its edges hard (each corner split per face);
    a mesh without normals is drawn flat (no normals, as Hydra draws a polygonal mesh)."""
    stage = _new_stage(tmp_path / "meshes.usda", "Y", 1.0)
    shaded = _cube_mesh(stage, "/Shaded")
    face_normals = np.repeat(np.array([[-1, 0, 0], [1, 0, 0], [0, -1, 0], [0, 1, 0], [0, 0, -1], [0, 0, 1]]), 4, axis=0)
    shaded.CreateNormalsAttr(Vt.Vec3fArray.FromNumpy(face_normals.astype(np.float32)))
    shaded.SetNormalsInterpolation(UsdGeom.Tokens.faceVarying)
    shaded.CreateDisplayColorAttr([Gf.Vec3f(0.2, 0.2, 0.9)])
    _cube_mesh(stage, "/Plain").AddTranslateOp().Set(Gf.Vec3d(5, 0, 0))
    meshes = {m.color: m for m in usdscene.gather_scene(stage, 1)}
    smooth, flat = meshes[(0.2, 0.2, 0.9)], meshes[(0.5, 0.5, 0.5)]
    assert flat.normals is None and len(flat.faces) == CUBE_TRIANGLES
    assert len(smooth.points) == 24, "8 corners, each split into its 3 faces"
    corners = smooth.points[smooth.faces]
    facing = np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0])
    facing /= np.linalg.norm(facing, axis=1, keepdims=True)
    assert np.abs(smooth.normals[smooth.faces] - facing[:, None]).max() < SAME_NORMAL


def test07_snow_is_shaded_by_its_published_normals(tmp_path: Path) -> None:
    """/Snow/Mesh's vertex normals reach Mitsuba as published. They are tilted on purpose, so
    Mitsuba's own (recomputed from the flat quad: straight up) would differ."""
    stage = _new_stage(tmp_path / "snow.usda", "Y", 1.0)
    snow = UsdGeom.Mesh.Define(stage, "/Snow/Mesh")
    snow.CreatePointsAttr(Vt.Vec3fArray([Gf.Vec3f(-1, 0, -1), Gf.Vec3f(-1, 0, 1),
                                         Gf.Vec3f(1, 0, 1), Gf.Vec3f(1, 0, -1)]))
    snow.CreateFaceVertexCountsAttr([4])
    snow.CreateFaceVertexIndicesAttr([0, 1, 2, 3])
    tilted = np.array([[-0.6, 0.8, 0.0], [-0.6, 0.8, 0.0], [0.6, 0.8, 0.0], [0.6, 0.8, 0.0]], np.float32)
    snow.CreateNormalsAttr(Vt.Vec3fArray.FromNumpy(tilted))
    snow.SetNormalsInterpolation(UsdGeom.Tokens.vertex)
    mesh = usdscene.gather_snow(stage, 1, 0.9)
    assert np.allclose(mesh.normals, tilted)
    points, normals = _mitsuba_normals({"snow": mesh}, "snow")
    assert np.abs(normals - tilted).max() < SAME_NORMAL


@pytest.mark.parametrize("bottom,top,height", [(0.5, 0.5, 1.0), (0.3, 0.6, 2.0), (0.4, 0.6, 0.0), (0.2, 0.1, 0.3)])
def test08_capsule_normals_point_from_each_cap_centre(bottom: float, top: float, height: float) -> None:
    """Cap corners lie on their cap's sphere and their normals point from its centre; the band
    between the rims is a frustum side, radial when the radii are equal. USD's own extent for
    a Capsule_1 (UsdGeom's ComputeExtent, the schema's tangent caps) bounds the tessellation
    exactly at the poles and to the facets' sag around the axis."""
    points, triangles = tessellate.capsule(bottom, top, height, "Z")
    normals = tessellate.capsule_normals(points, triangles, bottom, top, height, "Z")
    corners = points[triangles]
    assert np.allclose(np.linalg.norm(normals, axis=2), 1.0)
    # The band's corners all lie on the two rims, |z| = height/2 (up to rounding); each cap
    # triangle has a corner beyond them.
    band = (np.abs(np.abs(corners[..., 2]) - height / 2) < 1e-12).all(axis=1)
    (bottom_centre, bottom_radius), (top_centre, top_radius), _ = tessellate.capsule_caps(bottom, top, height)
    for part, centre, radius in ((~band & (corners[..., 2].mean(axis=1) < 0), bottom_centre, bottom_radius),
                                 (~band & (corners[..., 2].mean(axis=1) > 0), top_centre, top_radius)):
        offset = corners[part] - np.array([0.0, 0.0, centre])
        assert np.allclose(np.linalg.norm(offset, axis=2), radius, atol=1e-12)
        assert np.allclose(normals[part], offset / radius, atol=1e-12)
    stage = Usd.Stage.CreateInMemory()
    prim = UsdGeom.Capsule_1.Define(stage, "/capsule")
    for name, value in (("radiusBottom", bottom), ("radiusTop", top), ("height", height), ("axis", "Z")):
        prim.GetPrim().GetAttribute(name).Set(value)
    low, high = (np.array(v, float) for v in UsdGeom.Boundable.ComputeExtentFromPlugins(prim, Usd.TimeCode.Default()))
    assert points[:, 2].min() == pytest.approx(low[2], abs=1e-6) and points[:, 2].max() == pytest.approx(high[2], abs=1e-6)
    sag = 1.0 - math.cos(math.pi / tessellate.SEGMENTS)
    assert high[0] * (1 - sag) - 1e-6 <= np.abs(points[:, :2]).max() <= high[0] + 1e-6
    side = np.array([height, bottom - top]) / np.hypot(height, bottom - top)
    assert np.allclose(np.hypot(normals[band][..., 0], normals[band][..., 1]), side[0])
    assert np.allclose(normals[band][..., 2], side[1])
