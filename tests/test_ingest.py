"""Scene ingest against small real USD stages built in tmp_path, plus the shared assets.

Expected values come from the shapes' definitions (a Cube of size 2 spans 2 m, a fan turns an
n-gon into n - 2 triangles, a 32-gon prism has volume h * 16 r^2 sin(2 pi / 32)) or from the
assets' README, never from what the code printed.
"""
from __future__ import annotations

import math
import time
from pathlib import Path
from typing import Callable

import numpy as np
import pytest
from pxr import Gf, Sdf, Usd, UsdGeom, UsdLux, Vt

from snowpipe.exceptions import MeshError, SceneError
from snowpipe.ingest import SceneGeometry, load_scene, open_stage, scene_summary
from snowpipe.geometry.tessellate import RINGS, SEGMENTS

SHARED = Path(__file__).resolve().parents[1].parent / "shared"
ASSETS = SHARED / "assets"
TEAPOT_LAYOUT = ASSETS / "usd_teapot_instanced" / "scenes" / "teapotScene_layout.usd"
MCUSD = ASSETS / "usd_mcusd" / "McUsd.usda"


# ---------------------------------------------------------------------------------------------
# helpers


def new_stage(path: Path, up_axis: str = "Z", meters_per_unit: float = 1.0) -> Usd.Stage:
    stage = Usd.Stage.CreateNew(str(path))
    UsdGeom.SetStageUpAxis(stage, up_axis)
    UsdGeom.SetStageMetersPerUnit(stage, meters_per_unit)
    return stage


def save(stage: Usd.Stage) -> Path:
    stage.GetRootLayer().Save()
    return Path(stage.GetRootLayer().realPath)


def cube(stage: Usd.Stage, path: str, size: float = 1.0, translate: tuple[float, float, float] | None = None) -> UsdGeom.Cube:
    prim = UsdGeom.Cube.Define(stage, path)
    prim.CreateSizeAttr(size)
    if translate is not None:
        prim.AddTranslateOp().Set(Gf.Vec3d(*translate))
    return prim


def mesh(stage: Usd.Stage, path: str, points, counts, indices, holes=None) -> UsdGeom.Mesh:
    prim = UsdGeom.Mesh.Define(stage, path)
    prim.CreatePointsAttr(Vt.Vec3fArray([Gf.Vec3f(*p) for p in points]))
    prim.CreateFaceVertexCountsAttr(Vt.IntArray(list(counts)))
    prim.CreateFaceVertexIndicesAttr(Vt.IntArray(list(indices)))
    prim.CreateSubdivisionSchemeAttr(UsdGeom.Tokens.none)
    if holes is not None:
        prim.CreateHoleIndicesAttr(Vt.IntArray(list(holes)))
    return prim


def set_bool(prim: Usd.Prim, name: str, value: bool) -> None:
    prim.CreateAttribute(name, Sdf.ValueTypeNames.Bool, custom=True).Set(value)


def prim_points(geometry: SceneGeometry, prim_path: str) -> np.ndarray:
    """The points of the triangles collected for one prim_paths entry."""
    index = geometry.prim_paths.index(prim_path)
    triangles = geometry.triangles[geometry.triangle_prim == index]
    return geometry.points[np.unique(triangles)]


def extents(points: np.ndarray) -> np.ndarray:
    return points.max(axis=0) - points.min(axis=0)


def assert_box(points: np.ndarray, centre, size, label: str) -> None:
    np.testing.assert_allclose((points.min(axis=0) + points.max(axis=0)) / 2, centre, atol=1e-6, err_msg=label)
    np.testing.assert_allclose(extents(points), size, atol=1e-6, err_msg=label)


def signed_volume(points: np.ndarray, triangles: np.ndarray) -> float:
    """Divergence theorem: positive for a closed surface wound with outward normals."""
    a, b, c = (points[triangles[:, i]] for i in range(3))
    return float(np.einsum("ij,ij->i", a, np.cross(b, c)).sum() / 6.0)


def add_instancer(stage: Usd.Stage, path: str, prototypes: list[UsdGeom.Xformable], proto_indices: list[int],
                  positions: list[tuple[float, float, float]]) -> UsdGeom.PointInstancer:
    instancer = UsdGeom.PointInstancer.Define(stage, path)
    instancer.CreatePrototypesRel().SetTargets([prototype.GetPath() for prototype in prototypes])
    instancer.CreateProtoIndicesAttr(Vt.IntArray(proto_indices))
    instancer.CreatePositionsAttr(Vt.Vec3fArray([Gf.Vec3f(*p) for p in positions]))
    return instancer


def populate_units_scene(stage: Usd.Stage, root: str) -> None:
    """A few rotated, translated shapes whose tessellation does not depend on the stage frame."""
    cube(stage, f"{root}/box", 2.0, (1.0, 0.5, -3.0))
    tilted = UsdGeom.Xform.Define(stage, f"{root}/tilted")
    tilted.AddTranslateOp().Set(Gf.Vec3d(-2.0, 1.0, 0.5))
    tilted.AddRotateXYZOp().Set(Gf.Vec3f(10.0, 35.0, -20.0))
    mesh(stage, f"{root}/tilted/wedge", [(0, 0, 0), (1, 0, 0), (1, 1, 0), (0, 1, 0.5), (0.5, 0.5, 1)],
         [4, 3, 3, 3, 3], [0, 3, 2, 1, 0, 1, 4, 1, 2, 4, 2, 3, 4, 3, 0, 4])
    column = UsdGeom.Cylinder.Define(stage, f"{root}/tilted/column")
    column.CreateRadiusAttr(0.25)
    column.CreateHeightAttr(2.0)
    column.CreateAxisAttr("Y")


# ---------------------------------------------------------------------------------------------
# units and frames


def test01_y_up_metres_equals_z_up_centimetres(tmp_path: Path) -> None:
    y_up = new_stage(tmp_path / "y_up_m.usda", "Y", 1.0)
    populate_units_scene(y_up, "/World")
    z_up = new_stage(tmp_path / "z_up_cm.usda", "Z", 0.01)
    # The same content seen from a Z-up centimetre stage: Y-up is +90 degrees about X, 1 m = 100 cm.
    world = UsdGeom.Xform.Define(z_up, "/World")
    world.AddRotateXOp().Set(90.0)
    world.AddScaleOp().Set(Gf.Vec3f(100.0, 100.0, 100.0))
    populate_units_scene(z_up, "/World/content")
    metres, centimetres = load_scene(save(y_up)), load_scene(save(z_up))

    assert (metres.up_axis, metres.meters_per_unit, centimetres.up_axis, centimetres.meters_per_unit) == ("Y", 1.0, "Z", 0.01)
    np.testing.assert_array_equal(metres.triangles, centimetres.triangles)
    np.testing.assert_array_equal(metres.receive, centimetres.receive)
    np.testing.assert_allclose(metres.points, centimetres.points, rtol=0, atol=1e-9)
    assert metres.surface_area() == pytest.approx(centimetres.surface_area(), rel=1e-12)


def test02_hand_authored_units_give_the_analytic_sim_box(tmp_path: Path) -> None:
    # Y-up (x, y, z) m maps to sim (x, -z, y) m; Z-up cm maps to sim (x, y, z) / 100.
    y_up = new_stage(tmp_path / "y_up_m.usda", "Y", 1.0)
    cube(y_up, "/World/box", 2.0, (1.0, 0.5, -3.0))
    z_up = new_stage(tmp_path / "z_up_cm.usda", "Z", 0.01)
    cube(z_up, "/World/box", 200.0, (100.0, 300.0, 50.0))
    centre = np.array([1.0, 3.0, 0.5])
    for geometry in (load_scene(save(y_up)), load_scene(save(z_up))):
        low, high = geometry.bounds()
        np.testing.assert_allclose(low, centre - 1.0, atol=1e-12)
        np.testing.assert_allclose(high, centre + 1.0, atol=1e-12)
        assert geometry.surface_area() == pytest.approx(24.0, rel=1e-12)
        assert geometry.points.dtype == np.float64 and geometry.triangles.dtype == np.int32


# ---------------------------------------------------------------------------------------------
# instancing and what is skipped


def build_instancing_scene(tmp_path: Path) -> Path:
    prop = new_stage(tmp_path / "prop.usda")
    UsdGeom.Xform.Define(prop, "/Prop")
    prop.SetDefaultPrim(prop.GetPrimAtPath("/Prop"))
    cube(prop, "/Prop/cube", 1.0)
    UsdGeom.Sphere.Define(prop, "/Prop/helper").CreatePurposeAttr(UsdGeom.Tokens.guide)
    save(prop)

    stage = new_stage(tmp_path / "scene.usda")
    for name, z in (("A", 5.0), ("B", -5.0)):
        xform = UsdGeom.Xform.Define(stage, f"/World/{name}")
        xform.AddTranslateOp().Set(Gf.Vec3d(0.0, 0.0, z))
        xform.GetPrim().GetReferences().AddReference("./prop.usda")
        xform.GetPrim().SetInstanceable(True)

    ball = UsdGeom.Sphere.Define(stage, "/World/Inst/Protos/ball")
    ball.CreateRadiusAttr(0.5)
    add_instancer(stage, "/World/Inst", [cube(stage, "/World/Inst/Protos/box", 1.0), ball], [0, 1, 0],
                  [(10, 0, 0), (20, 0, 0), (30, 0, 0)])

    stage.CreateClassPrim("/_class_thing")
    cube(stage, "/_class_thing/cube", 50.0)
    return save(stage)


def test03_native_instances_point_instancer_and_class(tmp_path: Path) -> None:
    scene = build_instancing_scene(tmp_path)
    geometry = load_scene(scene)

    assert sorted(geometry.prim_paths) == [
        "/World/A/cube",
        "/World/B/cube",
        "/World/Inst/Protos/ball[1]",
        "/World/Inst/Protos/box[0]",
        "/World/Inst/Protos/box[2]",
    ]
    assert geometry.triangles.shape == (4 * 12 + 2 * SEGMENTS * (RINGS - 1), 3)
    centres = {"/World/A/cube": (0, 0, 5), "/World/B/cube": (0, 0, -5), "/World/Inst/Protos/box[0]": (10, 0, 0),
               "/World/Inst/Protos/ball[1]": (20, 0, 0), "/World/Inst/Protos/box[2]": (30, 0, 0)}
    for path, centre in centres.items():
        assert_box(prim_points(geometry, path), centre, (1.0, 1.0, 1.0), path)
    # Neither the prototypes at the origin nor the 50 m class cube are drawn.
    assert np.linalg.norm(geometry.points, axis=1).min() > 4.0
    assert np.abs(geometry.points).max() <= 30.5 + 1e-6

    summary = scene_summary(scene)
    assert summary["skipped"] == {"class": 1, "pointinstancer_prototype": 2, "purpose_guide": 2}
    assert summary["prims_by_type"] == {"Cube": 4, "Sphere": 1}
    assert summary["point_instances"] == 3

    again = load_scene(scene)
    np.testing.assert_array_equal(again.points, geometry.points)
    np.testing.assert_array_equal(again.triangles, geometry.triangles)


def point_instancer_stage(tmp_path: Path, name: str, proto_indices: list[int], **attributes) -> Path:
    stage = new_stage(tmp_path / f"{name}.usda")
    instancer = add_instancer(stage, "/World/Inst", [cube(stage, "/World/Inst/Protos/box", 1.0)], proto_indices,
                              [(2.0 * i, 0, 0) for i in range(len(proto_indices))])
    for attribute, value in attributes.items():
        instancer.GetPrim().GetAttribute(attribute).Set(value)
    return save(stage)


def test04_point_instancer_masks_scales_and_bad_indices(tmp_path: Path) -> None:
    hidden_by_index = load_scene(point_instancer_stage(tmp_path, "by_index", [0, 0, 0, 0], invisibleIds=Vt.Int64Array([1])))
    assert hidden_by_index.prim_paths == tuple(f"/World/Inst/Protos/box[{i}]" for i in (0, 2, 3))

    hidden_by_id = load_scene(point_instancer_stage(
        tmp_path, "by_id", [0, 0, 0, 0], ids=Vt.Int64Array([10, 11, 12, 13]), invisibleIds=Vt.Int64Array([12])))
    assert hidden_by_id.prim_paths == tuple(f"/World/Inst/Protos/box[{i}]" for i in (0, 1, 3))

    scaled = load_scene(point_instancer_stage(
        tmp_path, "scaled", [0, 0], scales=Vt.Vec3fArray([Gf.Vec3f(1, 1, 1), Gf.Vec3f(2, 3, 4)])))
    np.testing.assert_allclose(extents(prim_points(scaled, "/World/Inst/Protos/box[1]")), [2, 3, 4], atol=1e-6)

    with pytest.raises(MeshError, match="/World/Inst") as error:
        load_scene(point_instancer_stage(tmp_path, "too_large", [0, 3]))
    assert "protoIndices" in str(error.value) and "too_large.usda" in str(error.value)
    with pytest.raises(MeshError, match="/World/Inst"):
        load_scene(point_instancer_stage(tmp_path, "negative", [0, -1]))


def test05_invisible_guide_and_proxy_are_skipped(tmp_path: Path) -> None:
    stage = new_stage(tmp_path / "purposes.usda")
    cube(stage, "/World/plain")
    cube(stage, "/World/render").CreatePurposeAttr(UsdGeom.Tokens.render)
    cube(stage, "/World/default").CreatePurposeAttr(UsdGeom.Tokens.default_)
    cube(stage, "/World/guide").CreatePurposeAttr(UsdGeom.Tokens.guide)
    cube(stage, "/World/proxy").CreatePurposeAttr(UsdGeom.Tokens.proxy)
    cube(stage, "/World/hidden").CreateVisibilityAttr(UsdGeom.Tokens.invisible)
    UsdGeom.Xform.Define(stage, "/World/hiddenGroup").CreateVisibilityAttr(UsdGeom.Tokens.invisible)
    cube(stage, "/World/hiddenGroup/child").CreateVisibilityAttr(UsdGeom.Tokens.inherited)
    UsdGeom.Xform.Define(stage, "/World/guideGroup").CreatePurposeAttr(UsdGeom.Tokens.guide)
    cube(stage, "/World/guideGroup/inheritsGuide")
    # An authored purpose on a descendant wins over the inherited one (UsdGeomImageable rules).
    cube(stage, "/World/guideGroup/backToRender").CreatePurposeAttr(UsdGeom.Tokens.render)
    cube(stage, "/World/inactive").GetPrim().SetActive(False)
    # A def under an over-only parent is not drawn (the parent only adds opinions).
    child = Sdf.CreatePrimInLayer(stage.GetRootLayer(), "/World/overOnly/child")
    child.specifier, child.typeName = Sdf.SpecifierDef, "Cube"
    scene = save(stage)

    geometry = load_scene(scene)
    assert geometry.prim_paths == ("/World/plain", "/World/render", "/World/default", "/World/guideGroup/backToRender")
    # Every prim that is not drawn says why, the inactive and the over-only ones too (info shows it).
    assert scene_summary(scene)["skipped"] == {"inactive": 1, "invisible": 2, "over_only": 1, "purpose_guide": 2,
                                               "purpose_proxy": 1}


# ---------------------------------------------------------------------------------------------
# meshes and gprims


def test06_hole_indices_drop_faces(tmp_path: Path) -> None:
    stage = new_stage(tmp_path / "holes.usda")
    # A 3 x 1 strip of unit quads; the middle one is a hole.
    points = [(x, y, 0) for y in (0, 1) for x in range(4)]
    quads = [[i, i + 1, i + 5, i + 4] for i in range(3)]
    mesh(stage, "/World/strip", points, [4, 4, 4], np.ravel(quads).tolist(), holes=[1])
    geometry = load_scene(save(stage))
    assert geometry.triangles.shape == (4, 3)
    assert geometry.surface_area() == pytest.approx(2.0, abs=1e-12)
    centroids = geometry.points[geometry.triangles].mean(axis=1)
    assert not ((centroids[:, 0] > 1.0) & (centroids[:, 0] < 2.0)).any()


def test07_ngons_fan_into_n_minus_2_triangles(tmp_path: Path) -> None:
    stage = new_stage(tmp_path / "ngons.usda")
    hexagon = [(math.cos(a), math.sin(a), 0.0) for a in np.arange(6) * math.pi / 3]
    pentagon = [(math.cos(a), math.sin(a) , 2.0) for a in np.arange(5) * 2 * math.pi / 5]
    triangle = [(0, 0, 5), (1, 0, 5), (0, 1, 5)]
    mesh(stage, "/World/ngons", hexagon + pentagon + triangle, [6, 5, 3], list(range(14)))
    geometry = load_scene(save(stage))
    assert geometry.triangles.shape == (4 + 3 + 1, 3)
    hexagon_area = 3 * math.sqrt(3) / 2
    pentagon_area = 5 / 2 * math.sin(2 * math.pi / 5)
    assert geometry.surface_area() == pytest.approx(hexagon_area + pentagon_area + 0.5, rel=1e-6)


def define_gprim(stage: Usd.Stage, type_name: str, **attributes) -> None:
    prim = stage.DefinePrim("/World/shape", type_name)
    for name, value in attributes.items():
        prim.GetAttribute(name).Set(value)


GPRIM_CASES: list[tuple[str, dict, tuple[float, float, float], int]] = [
    ("Cube", {"size": 2.0}, (2, 2, 2), 12),
    ("Sphere", {"radius": 0.5}, (1, 1, 1), 2 * SEGMENTS * (RINGS - 1)),
    ("Cylinder", {"radius": 0.5, "height": 3.0, "axis": "X"}, (3, 1, 1), 4 * SEGMENTS),
    ("Cylinder", {"radius": 0.5, "height": 3.0, "axis": "Y"}, (1, 3, 1), 4 * SEGMENTS),
    ("Cylinder", {"radius": 0.5, "height": 3.0, "axis": "Z"}, (1, 1, 3), 4 * SEGMENTS),
    ("Cone", {"radius": 1.0, "height": 2.0, "axis": "Y"}, (2, 2, 2), 2 * SEGMENTS),
    ("Capsule", {"radius": 0.5, "height": 2.0, "axis": "Z"}, (1, 1, 3), 2 * SEGMENTS * RINGS),
    ("Capsule", {"radius": 0.5, "height": 2.0, "axis": "X"}, (3, 1, 1), 2 * SEGMENTS * RINGS),
    ("Cylinder_1", {"radiusBottom": 1.0, "radiusTop": 0.5, "height": 2.0, "axis": "Z"}, (2, 2, 2), 4 * SEGMENTS),
    ("Plane", {"width": 4.0, "length": 2.0, "axis": "Z"}, (4, 2, 0), 2),
    ("Plane", {"width": 4.0, "length": 2.0, "axis": "Y"}, (4, 0, 2), 2),
    ("Plane", {"width": 4.0, "length": 2.0, "axis": "X"}, (0, 2, 4), 2),
]


@pytest.mark.parametrize(("type_name", "attributes", "size", "triangle_count"), GPRIM_CASES,
                         ids=[f"{c[0]}-{c[1].get('axis', '')}" for c in GPRIM_CASES])
def test08_gprim_dimensions_and_axes(tmp_path: Path, type_name: str, attributes: dict,
                                     size: tuple[float, float, float], triangle_count: int) -> None:
    stage = new_stage(tmp_path / "gprim.usda")
    define_gprim(stage, type_name, **attributes)
    geometry = load_scene(save(stage))
    low, high = geometry.bounds()
    np.testing.assert_allclose(high - low, size, atol=1e-12)
    np.testing.assert_allclose((low + high) / 2, 0.0, atol=1e-12)  # every gprim is centred on its origin
    assert geometry.triangles.shape == (triangle_count, 3)
    assert geometry.prim_paths == ("/World/shape",)


def test09_cone_apex_and_plane_normal_point_along_axis(tmp_path: Path) -> None:
    stage = new_stage(tmp_path / "cone.usda")
    define_gprim(stage, "Cone", radius=1.0, height=2.0, axis="Y")
    geometry = load_scene(save(stage))
    top = geometry.points[np.isclose(geometry.points[:, 1], 1.0)]
    np.testing.assert_allclose(top, [[0.0, 1.0, 0.0]], atol=1e-12)  # the apex is at +height/2

    for axis, normal in (("X", [1, 0, 0]), ("Y", [0, 1, 0]), ("Z", [0, 0, 1])):
        stage = new_stage(tmp_path / f"plane_{axis}.usda")
        define_gprim(stage, "Plane", width=1.0, length=1.0, axis=axis)
        geometry = load_scene(save(stage))
        a, b, c = (geometry.points[geometry.triangles[:, i]] for i in range(3))
        normals = np.cross(b - a, c - a)
        np.testing.assert_allclose(normals / np.linalg.norm(normals, axis=1)[:, None], [normal, normal], atol=1e-12)


def test10_closed_shapes_wind_outward_even_when_mirrored(tmp_path: Path) -> None:
    cases: list[tuple[str, dict, Callable[[], float]]] = [
        ("Cube", {"size": 2.0}, lambda: 8.0),
        # Inscribed 32-gon prism: area of the polygon times the height.
        ("Cylinder", {"radius": 1.0, "height": 2.0}, lambda: 2.0 * SEGMENTS / 2 * math.sin(2 * math.pi / SEGMENTS)),
    ]
    for type_name, attributes, volume in cases:
        for mirror in (False, True):
            stage = new_stage(tmp_path / f"{type_name}_{mirror}.usda")
            define_gprim(stage, type_name, **attributes)
            if mirror:
                UsdGeom.Xformable(stage.GetPrimAtPath("/World/shape")).AddScaleOp().Set(Gf.Vec3f(-1.0, 1.0, 1.0))
            geometry = load_scene(save(stage))
            assert signed_volume(geometry.points, geometry.triangles) == pytest.approx(volume(), rel=1e-9), mirror

    # A leftHanded mesh lists its faces clockwise seen from outside; ingest makes them right-handed.
    stage = new_stage(tmp_path / "left_handed.usda")
    corners = [(x, y, z) for z in (-1, 1) for y in (-1, 1) for x in (-1, 1)]
    clockwise = [(0, 2, 6, 4), (1, 5, 7, 3), (0, 4, 5, 1), (2, 3, 7, 6), (0, 1, 3, 2), (4, 6, 7, 5)]
    box = mesh(stage, "/World/box", corners, [4] * 6, np.ravel(clockwise).tolist())
    box.CreateOrientationAttr(UsdGeom.Tokens.leftHanded)
    geometry = load_scene(save(stage))
    assert signed_volume(geometry.points, geometry.triangles) == pytest.approx(8.0, rel=1e-12)

    stage = new_stage(tmp_path / "sphere.usda")
    define_gprim(stage, "Sphere", radius=1.0)
    geometry = load_scene(save(stage))
    # The tessellation is inscribed and under 1 % inside in radius, so under 3 % in volume.
    assert 0.97 * 4 / 3 * math.pi < signed_volume(geometry.points, geometry.triangles) < 4 / 3 * math.pi


# ---------------------------------------------------------------------------------------------
# art direction


def test11_collider_off_and_receive_inheritance(tmp_path: Path) -> None:
    stage = new_stage(tmp_path / "art.usda")
    cube(stage, "/World/ground")
    roof = UsdGeom.Xform.Define(stage, "/World/roof").GetPrim()
    set_bool(roof, "snowpipe:receive", False)
    cube(stage, "/World/roof/tiles")
    set_bool(cube(stage, "/World/roof/chimney").GetPrim(), "snowpipe:receive", True)
    cube(stage, "/World/roof/chimney/cap")  # inherits the chimney's true
    ignored = UsdGeom.Xform.Define(stage, "/World/ignored").GetPrim()
    set_bool(ignored, "snowpipe:collider", False)
    cube(stage, "/World/ignored/child")
    set_bool(cube(stage, "/World/ignored/stillIgnored").GetPrim(), "snowpipe:collider", True)
    set_bool(cube(stage, "/World/explicitCollider").GetPrim(), "snowpipe:collider", True)
    scene = save(stage)

    geometry = load_scene(scene)
    expected = {"/World/ground": True, "/World/roof/tiles": False, "/World/roof/chimney": True,
                "/World/roof/chimney/cap": True, "/World/explicitCollider": True}
    assert set(geometry.prim_paths) == set(expected)
    for path, receives in expected.items():
        per_triangle = geometry.receive[geometry.triangle_prim == geometry.prim_paths.index(path)]
        assert per_triangle.shape == (12,) and (per_triangle == receives).all(), path
    summary = scene_summary(scene)
    assert summary["skipped"] == {"collider_off": 1}
    assert summary["non_receiving_triangles"] == 12


def test12_art_direction_must_be_bool(tmp_path: Path) -> None:
    stage = new_stage(tmp_path / "badflag.usda")
    prim = cube(stage, "/World/box").GetPrim()
    prim.CreateAttribute("snowpipe:receive", Sdf.ValueTypeNames.String, custom=True).Set("no")
    with pytest.raises(SceneError, match="/World/box.*snowpipe:receive"):
        load_scene(save(stage))


# ---------------------------------------------------------------------------------------------
# errors

QUAD = [(0, 0, 0), (1, 0, 0), (1, 1, 0), (0, 1, 0)]
BROKEN_MESHES = {
    "nan point": ([(0, 0, 0), (1, 0, 0), (1, float("nan"), 0), (0, 1, 0)], [4], [0, 1, 2, 3], "not finite"),
    "inf point": ([(0, 0, 0), (1, 0, 0), (1, 1, float("inf")), (0, 1, 0)], [4], [0, 1, 2, 3], "not finite"),
    "index too large": (QUAD, [4], [0, 1, 2, 4], "out of range"),
    "negative index": (QUAD, [4], [0, -1, 2, 3], "out of range"),
    "counts do not sum": (QUAD, [4, 3], [0, 1, 2, 3], "sum to 7"),
    "count below 3": (QUAD, [2, 2], [0, 1, 2, 3], ">= 3"),
    "no points": ([], [3], [0, 1, 2], "no points"),
    "no faces": (QUAD, [], [], "faceVertexCounts is empty"),
}


@pytest.mark.parametrize("case", list(BROKEN_MESHES))
def test13_broken_meshes_name_the_prim(tmp_path: Path, case: str) -> None:
    points, counts, indices, reason = BROKEN_MESHES[case]
    stage = new_stage(tmp_path / "broken.usda")
    cube(stage, "/World/fine")
    mesh(stage, "/World/group/broken", points, counts, indices)
    with pytest.raises(MeshError) as error:
        load_scene(save(stage))
    message = str(error.value)
    assert "/World/group/broken" in message and "broken.usda" in message and reason in message
    assert "\n" not in message


def test14_bad_gprim_parameters_and_hole_indices(tmp_path: Path) -> None:
    for type_name, attributes, fragment in (
        ("Sphere", {"radius": 0.0}, "radius"),
        ("Cube", {"size": -1.0}, "size"),
        ("Cylinder", {"height": float("nan")}, "height"),
    ):
        stage = new_stage(tmp_path / f"bad_{type_name}.usda")
        define_gprim(stage, type_name, **attributes)
        with pytest.raises(MeshError, match=f"/World/shape: {fragment}"):
            load_scene(save(stage))
    stage = new_stage(tmp_path / "bad_holes.usda")
    mesh(stage, "/World/holes", QUAD, [4], [0, 1, 2, 3], holes=[1])
    with pytest.raises(MeshError, match="/World/holes: holeIndices"):
        load_scene(save(stage))


def lights_only(stage: Usd.Stage) -> None:
    UsdLux.SphereLight.Define(stage, "/World/key")
    UsdLux.DistantLight.Define(stage, "/World/sun")


def colliders_off(stage: Usd.Stage) -> None:
    set_bool(cube(stage, "/World/a").GetPrim(), "snowpipe:collider", False)
    set_bool(cube(stage, "/World/b").GetPrim(), "snowpipe:collider", False)


@pytest.mark.parametrize("fill", [lambda stage: None, lights_only, colliders_off], ids=["empty", "lights", "colliders-off"])
def test15_nothing_to_collide(tmp_path: Path, fill: Callable[[Usd.Stage], None]) -> None:
    stage = new_stage(tmp_path / "nothing.usda")
    UsdGeom.Xform.Define(stage, "/World")
    fill(stage)
    with pytest.raises(SceneError, match="nothing.usda: nothing to collide with") as error:
        load_scene(save(stage))
    assert not isinstance(error.value, MeshError)


def test16_missing_file(tmp_path: Path) -> None:
    with pytest.raises(SceneError, match="absent.usda: scene file not found"):
        load_scene(tmp_path / "absent.usda")
    with pytest.raises(SceneError, match="is not a file"):
        open_stage(tmp_path)


@pytest.mark.parametrize("arc", ["reference", "payload", "sublayer"])
def test17_unresolvable_arcs_name_the_asset(tmp_path: Path, arc: str) -> None:
    stage = new_stage(tmp_path / "arcs.usda")
    cube(stage, "/World/fine")
    prim = UsdGeom.Xform.Define(stage, "/World/set").GetPrim()
    if arc == "reference":
        prim.GetReferences().AddReference("./gone_ref.usda")
    elif arc == "payload":
        prim.GetPayloads().AddPayload("./gone_ref.usda")
    else:
        stage.GetRootLayer().subLayerPaths.append("./gone_ref.usda")
    scene = save(stage)
    with pytest.raises(SceneError) as error:
        load_scene(scene)
    message = str(error.value)
    assert "arcs.usda" in message and "gone_ref.usda" in message and "\n" not in message


def test18_truncated_or_foreign_files(tmp_path: Path) -> None:
    stage = new_stage(tmp_path / "whole.usda")
    cube(stage, "/World/box")
    text = save(stage).read_text()
    (tmp_path / "cut.usda").write_text(text[: len(text) // 2])
    crate = tmp_path / "whole.usdc"
    stage.Export(str(crate))
    (tmp_path / "cut.usdc").write_bytes(crate.read_bytes()[: crate.stat().st_size // 2])
    (tmp_path / "notes.usda").write_text("these are not the layers you are looking for\n")
    (tmp_path / "image.png").write_bytes(b"\x89PNG\r\n\x1a\n")
    assert load_scene(crate).triangles.shape == (12, 3)  # the untruncated crate file is fine
    for name in ("cut.usda", "cut.usdc", "notes.usda", "image.png"):
        with pytest.raises(SceneError, match=f"{name}: not a readable USD layer") as error:
            load_scene(tmp_path / name)
        assert "\n" not in str(error.value)


def test19_unreadable_reference_content_is_a_scene_error(tmp_path: Path) -> None:
    (tmp_path / "broken_prop.usda").write_text('#usda 1.0\ndef Xform "Prop" {\n')
    stage = new_stage(tmp_path / "uses_broken.usda")
    UsdGeom.Xform.Define(stage, "/World/prop").GetPrim().GetReferences().AddReference("./broken_prop.usda")
    cube(stage, "/World/fine")
    with pytest.raises(SceneError, match="uses_broken.usda.*broken_prop.usda"):
        load_scene(save(stage))


# ---------------------------------------------------------------------------------------------
# time and summary


def test20_time_code_selects_samples(tmp_path: Path) -> None:
    stage = new_stage(tmp_path / "animated.usda")
    stage.SetStartTimeCode(1)
    stage.SetEndTimeCode(10)
    translate = cube(stage, "/World/box").AddTranslateOp()
    translate.Set(Gf.Vec3d(0, 0, 0), 1.0)
    translate.Set(Gf.Vec3d(9, 0, 0), 10.0)
    scene = save(stage)
    first = load_scene(scene)
    assert first.time_code == 1.0
    np.testing.assert_allclose(first.bounds()[0], [-0.5, -0.5, -0.5], atol=1e-12)
    last = load_scene(scene, time_code=10)
    assert last.time_code == 10.0
    np.testing.assert_allclose(last.bounds()[0], [8.5, -0.5, -0.5], atol=1e-12)

    static = new_stage(tmp_path / "static.usda")
    cube(static, "/World/box", 1.0, (0.0, 0.0, 2.0))
    geometry = load_scene(save(static))
    assert math.isnan(geometry.time_code)  # no time range: the Default time
    np.testing.assert_allclose(geometry.bounds()[1], [0.5, 0.5, 2.5], atol=1e-12)


def test21_scene_summary_reports_stage_and_metre_bounds(tmp_path: Path) -> None:
    stage = new_stage(tmp_path / "summary.usda", "Z", 0.01)
    cube(stage, "/World/box", 200.0, (0.0, 0.0, 100.0))
    UsdGeom.Sphere.Define(stage, "/World/guide").CreatePurposeAttr(UsdGeom.Tokens.guide)
    summary = scene_summary(save(stage))
    assert summary["prims"] == 1 and summary["prims_by_type"] == {"Cube": 1}
    assert summary["triangles"] == 12 and summary["points"] == 8
    assert (summary["up_axis"], summary["meters_per_unit"]) == ("Z", 0.01)
    np.testing.assert_allclose(summary["bounds_stage"]["min"], [-100, -100, 0], atol=1e-9)
    np.testing.assert_allclose(summary["bounds_stage"]["max"], [100, 100, 200], atol=1e-9)
    np.testing.assert_allclose(summary["bounds_m"]["min"], [-1, -1, 0], atol=1e-12)
    np.testing.assert_allclose(summary["bounds_m"]["max"], [1, 1, 2], atol=1e-12)
    assert summary["surface_area_m2"] == pytest.approx(24.0, rel=1e-12)
    assert summary["skipped"] == {"purpose_guide": 1}


def test22_nested_instancing_places_each_level_once(tmp_path: Path) -> None:
    # A native instance whose prototype holds a PointInstancer ...
    prop = new_stage(tmp_path / "scatter_prop.usda")
    prop.SetDefaultPrim(UsdGeom.Xform.Define(prop, "/Prop").GetPrim())
    add_instancer(prop, "/Prop/scatter", [cube(prop, "/Prop/scatter/Protos/pebble", 0.5)], [0, 0], [(1, 0, 0), (2, 0, 0)])
    save(prop)
    stage = new_stage(tmp_path / "nested.usda")
    for name, y in (("A", 10.0), ("B", 20.0)):
        holder = UsdGeom.Xform.Define(stage, f"/World/{name}")
        holder.AddTranslateOp().Set(Gf.Vec3d(0, y, 0))
        holder.GetPrim().GetReferences().AddReference("./scatter_prop.usda")
        holder.GetPrim().SetInstanceable(True)
    # ... and a PointInstancer whose prototype (moved up 3 by its own xform) holds another one.
    cluster = UsdGeom.Xform.Define(stage, "/World/Outer/Protos/cluster")
    cluster.AddTranslateOp().Set(Gf.Vec3d(0, 0, 3))
    add_instancer(stage, "/World/Outer/Protos/cluster/inner", [cube(stage, "/World/Outer/Protos/cluster/inner/Protos/leaf", 0.5)],
                  [0, 0], [(0, 0, 0), (1, 0, 0)])
    add_instancer(stage, "/World/Outer", [cluster], [0, 0], [(0, 100, 0), (0, 200, 0)])
    geometry = load_scene(save(stage))

    leaf = "/World/Outer/Protos/cluster/inner/Protos/leaf"
    expected = {
        "/World/A/scatter/Protos/pebble[0]": (1, 10, 0), "/World/A/scatter/Protos/pebble[1]": (2, 10, 0),
        "/World/B/scatter/Protos/pebble[0]": (1, 20, 0), "/World/B/scatter/Protos/pebble[1]": (2, 20, 0),
        f"{leaf}[0][0]": (0, 100, 3), f"{leaf}[0][1]": (1, 100, 3),
        f"{leaf}[1][0]": (0, 200, 3), f"{leaf}[1][1]": (1, 200, 3),
    }
    assert sorted(geometry.prim_paths) == sorted(expected)
    assert geometry.triangles.shape == (12 * len(expected), 3)
    for path, centre in expected.items():
        assert_box(prim_points(geometry, path), centre, (0.5, 0.5, 0.5), path)


# ---------------------------------------------------------------------------------------------
# shared assets (numbers from /work/shared/assets/README.md)


@pytest.mark.skipif(not TEAPOT_LAYOUT.is_file(), reason=f"shared assets not found at {ASSETS}")
def test23_teapot_layout_draws_1000_teapots() -> None:
    started = time.perf_counter()
    geometry = load_scene(TEAPOT_LAYOUT)
    elapsed = time.perf_counter() - started
    assert len(geometry.prim_paths) == 1000
    assert geometry.triangles.shape == (1000 * 1236 * 2, 3)
    point_instances = [path for path in geometry.prim_paths if path.endswith("]")]
    assert len(point_instances) == 529
    # Prototypes under an instancer are drawn only as its instances; class prims never.
    assert all(path.endswith("]") for path in geometry.prim_paths if "/Prototypes/" in path)
    assert not any(path.startswith("/_class_") for path in geometry.prim_paths)
    low, high = geometry.bounds()
    np.testing.assert_allclose(high - low, [36.6, 36.5, 0.30], atol=0.06)  # Y-up x, z, y
    assert abs(low[2]) < 1e-6  # the teapots stand on y = 0
    assert elapsed < 10.0, f"teapot layout took {elapsed:.1f} s; prototypes should be tessellated once"


@pytest.mark.skipif(not MCUSD.is_file(), reason=f"shared assets not found at {ASSETS}")
def test24_mcusd_is_13_by_3_by_13_metres() -> None:
    geometry = load_scene(MCUSD)
    assert (geometry.up_axis, geometry.meters_per_unit) == ("Y", 0.01)
    assert len(geometry.prim_paths) == 23
    assert geometry.triangles.shape == (880, 3)
    low, high = geometry.bounds()
    np.testing.assert_allclose(high - low, [13.0, 13.0, 3.0], atol=0.05)  # Y-up 13 x 3 x 13 m
    assert abs(low[2]) < 1e-6



def test25_layers_that_disagree_on_units_or_up_axis_are_named(tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    """Issue 13's asset kit: the root says metersPerUnit 1, referenced layers say 0.0254 and
    upAxis Y. USD does not rescale references, so each such layer is named in a warning with what
    to change; a layer that agrees is not."""
    from snowpipe.ingest import layer_unit_mismatches

    inches = new_stage(tmp_path / "inches.usda", "Z", 0.0254)
    cube(inches, "/Part", 10.0)
    inches.SetDefaultPrim(inches.GetPrimAtPath("/Part"))
    save(inches)
    y_up = new_stage(tmp_path / "y_up.usda", "Y", 1.0)
    cube(y_up, "/Part")
    y_up.SetDefaultPrim(y_up.GetPrimAtPath("/Part"))
    save(y_up)
    same = new_stage(tmp_path / "same.usda", "Z", 1.0)
    cube(same, "/Part")
    same.SetDefaultPrim(same.GetPrimAtPath("/Part"))
    save(same)
    root = new_stage(tmp_path / "kit.usda", "Z", 1.0)
    for name in ("inches", "y_up", "same"):
        root.DefinePrim(f"/Kit/{name}").GetReferences().AddReference(f"./{name}.usda")
    path = save(root)
    with caplog.at_level("WARNING", logger="snowpipe.ingest"):
        stage = open_stage(path)
    problems = layer_unit_mismatches(stage, path)
    assert len(problems) == 2
    assert any("inches.usda: metersPerUnit = 0.0254" in p and "says 1.0" in p for p in problems)
    assert any("y_up.usda: upAxis = Y" in p and "says Z" in p for p in problems)
    assert not any("same.usda" in p for p in problems)
    assert sum("USD does not convert referenced layers" in r.getMessage() for r in caplog.records) == 2
