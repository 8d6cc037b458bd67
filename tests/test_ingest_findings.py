"""What ingest reports about a scene beyond its triangles: prims that move, a PointInstancer
that would instance itself, faces without area, subdivision cages. Small real stages built in
tmp_path; expected values come from the shapes' definitions."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from pxr import Gf, Sdf, Usd, UsdGeom, Vt

from snowpipe.exceptions import MeshError
from snowpipe.ingest import load_scene, open_stage, scene_summary

from test_ingest import add_instancer, cube, mesh, new_stage, save


def test26_animation_without_a_time_range_is_read_at_the_shot_frame_and_named(
        tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    """A box animated by time samples on a stage with no time range: the shot's own stage
    (shot_snow.usda, which has the shot's range) shows it at frame 1's sample, so the sim must
    collide with it there, not at the Default time (where it has no translate at all), and say
    that it moves. A static box is not reported."""
    stage = new_stage(tmp_path / "norange.usda")
    translate = cube(stage, "/World/box").AddTranslateOp()
    translate.Set(Gf.Vec3d(4, 0, 0), 1.0)
    translate.Set(Gf.Vec3d(9, 0, 0), 10.0)
    cube(stage, "/World/still", 1.0, (0.0, 5.0, 0.0))
    scene = save(stage)
    with caplog.at_level("WARNING", logger="snowpipe.ingest"):
        geometry = load_scene(scene, time_code=1)
    np.testing.assert_allclose(geometry.bounds()[0], [-0.5, -0.5, -0.5], atol=1e-12)
    np.testing.assert_allclose(geometry.bounds()[1], [4.5, 5.5, 0.5], atol=1e-12)
    moving = [r.getMessage() for r in caplog.records if "move or change over time" in r.getMessage()]
    assert len(moving) == 1 and "1 colliding prims" in moving[0] and "/World/box" in moving[0]
    summary = scene_summary(scene, 1)
    assert summary["time_code"] == 1.0 and summary["animated"] == ["/World/box"]
    assert scene_summary(scene)["time_code"] is None, "the Default time is JSON null, not NaN"


def test27_a_point_instancer_inside_its_own_prototype_is_refused(tmp_path: Path) -> None:
    """A prototype that holds its instancer would instance itself without end: one line naming
    the instancer, not a RecursionError. A prototype given as a property path is named so."""
    stage = new_stage(tmp_path / "recursive.usda")
    cube(stage, "/World/box")
    add_instancer(stage, "/World/pi", [stage.GetPrimAtPath("/World")], [0, 0], [(0, 0, 0), (2, 0, 0)])
    with pytest.raises(MeshError, match=r"/World/pi: prototype /World contains the PointInstancer /World/pi"):
        load_scene(save(stage))
    stage = new_stage(tmp_path / "property.usda")
    box = cube(stage, "/box")
    add_instancer(stage, "/pi", [box], [0], [(0, 0, 0)]).GetPrototypesRel().SetTargets([Sdf.Path("/box.size")])
    with pytest.raises(MeshError, match=r"/pi: prototypes target /box.size is a property, not a prim"):
        load_scene(save(stage))


def test28_faces_that_repeat_a_point_collide_as_nothing(tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    """A face naming a point twice has no area and Hydra draws nothing for it; kept, the level
    set would grow solid round the segment it spans, and snow on it. A quad [0, 1, 1, 2] is the
    triangle (0, 1, 2). The renderer's walk (with shading normals) keeps the same triangles."""
    from snowpipe.geometry.walker import walk_gprims

    stage = new_stage(tmp_path / "degenerate.usda")
    mesh(stage, "/ground", [(-1, -1, 0), (1, -1, 0), (1, 1, 0), (-1, 1, 0)], [4], [0, 1, 2, 3])
    mesh(stage, "/sliver", [(0, 0, 0), (0.3, 0, 0.6)], [3], [0, 1, 1])
    quad = mesh(stage, "/quad", [(0, 0, 1), (1, 0, 1), (1, 1, 1)], [4], [0, 1, 1, 2])
    quad.CreateNormalsAttr(Vt.Vec3fArray([Gf.Vec3f(0, 0, 1)] * 4))
    quad.SetNormalsInterpolation(UsdGeom.Tokens.faceVarying)
    scene = save(stage)
    with caplog.at_level("WARNING", logger="snowpipe.geometry.tessellate"):
        geometry = load_scene(scene)
    assert geometry.prim_paths == ("/ground", "/quad") and geometry.triangles.shape[0] == 3
    np.testing.assert_allclose(geometry.bounds()[1], [1, 1, 1], atol=1e-12)  # nothing up to the sliver's 0.6
    warned = [r.getMessage() for r in caplog.records]
    assert any("/sliver: 1 of 1 triangles repeat a corner point" in m for m in warned), warned
    assert any("/quad: 1 of 2 triangles repeat a corner point" in m for m in warned), warned
    assert scene_summary(scene)["skipped"] == {"no_area": 1}
    walk = walk_gprims(open_stage(scene), Usd.TimeCode.Default(), "t", prune_non_colliders=False, shading=True)
    quad_placement = next(p for p in walk.placements if p.triangles.shape[0] == 1)
    assert quad_placement.corner_normals.shape[0] == 1


def test29_a_subdivision_cage_is_named(tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    """The sim collides with a catmullClark Mesh's control cage while renderers draw its limit
    surface (a unit cube's top sinks to 0.42 of its half-size 0.5): one warning names it, and a
    Mesh with subdivisionScheme none is not named."""
    stage = new_stage(tmp_path / "cage.usda")
    quads = [0, 1, 3, 2, 4, 6, 7, 5, 0, 4, 5, 1, 2, 3, 7, 6, 0, 2, 6, 4, 1, 5, 7, 3]
    corners = [(x, y, z) for z in (0, 1) for y in (0, 1) for x in (0, 1)]
    mesh(stage, "/World/cage", corners, [4] * 6, quads).CreateSubdivisionSchemeAttr(UsdGeom.Tokens.catmullClark)
    mesh(stage, "/World/plain", [(p[0] + 3, p[1], p[2]) for p in corners], [4] * 6, quads)
    scene = save(stage)
    with caplog.at_level("WARNING", logger="snowpipe.ingest"):
        load_scene(scene)
    named = [r.getMessage() for r in caplog.records if "subdivision surfaces" in r.getMessage()]
    assert len(named) == 1 and "1 colliding Mesh prims" in named[0] and "/World/cage" in named[0]
    assert scene_summary(scene)["subdivision_cages"] == ["/World/cage"]
