"""The shared USD geometry (``snowpipe.geometry``): one walk serves the simulation's ingest and
the renderer, and the renderer's shading normals.

Stages are built in tmp_path. Expected values come from the shapes' definitions: a sphere's
normal at p is p / |p|, an ellipsoid's the inverse transpose of its scale applied to that, a
cylinder's cap normal is its axis and its side normal is radial.
"""
from __future__ import annotations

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
    mesh.CreatePointsAttr(Vt.Vec3fArray([Gf.Vec3f(0, 0, 0), Gf.Vec3f(40, 0, 0), Gf.Vec3f(0, 30, 0), Gf.Vec3f(0, 0, 20)]))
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
    instancer.CreateScalesAttr(Vt.Vec3fArray([Gf.Vec3f(1, 1, 1), Gf.Vec3f(1, 1, 1), Gf.Vec3f(-1, 1, 1), Gf.Vec3f(1, 1, 1)]))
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
