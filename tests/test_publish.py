"""Tests for snowpipe.publish.usd: per-frame layers, the StitchClips assembly and the shot layer.

Every test writes real USD files into tmp_path and reads them back through a fresh stage.
The synthetic snow is a triangle fan that gains one triangle per frame (so the topology
changes every frame) after an empty first frame. ``build_output`` is shared with
tests/test_validate.py.
"""
from __future__ import annotations

import json
import shutil
from pathlib import Path
from typing import Sequence

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pxr import Sdf, Usd, UsdGeom, UsdVol

from conftest import sphere_level_set
from snowpipe.exceptions import OutputError
from snowpipe.publish.layout import frame_layer_path, shot_layer_path, snow_layer_path, vdb_path
from snowpipe.publish.stats import write_stats
from snowpipe.publish.usd import SnowMesh, StageInfo, assemble, mesh_problems, publish_frame

FRAMES = (1, 2, 3, 4)
CM = 0.01


def fan_mesh(triangles: int, radius: float = 50.0) -> SnowMesh:
    """A flat fan of ``triangles`` triangles around the origin (centimetres), normals +Z.

    ``triangles == 0`` gives the empty mesh of a frame before any snow has landed.
    """
    angles = np.linspace(0.0, np.pi / 2, triangles + 1) if triangles else np.zeros(0)
    rim = np.stack([np.cos(angles), np.sin(angles), np.zeros_like(angles)], axis=1) * radius
    points = np.vstack([np.zeros((1, 3)), rim]).astype(np.float32) if triangles else np.zeros((0, 3), np.float32)
    indices = np.array([[0, i + 1, i + 2] for i in range(triangles)], dtype=np.int32).reshape(-1)
    normals = np.tile(np.array([0.0, 0.0, 1.0], dtype=np.float32), (len(points), 1))
    return SnowMesh(points, np.full(triangles, 3, dtype=np.int32), indices, normals)


def mesh_for_frame(frame: int) -> SnowMesh:
    """Frame 1 is empty, then one more triangle per frame, growing outward."""
    return fan_mesh(frame - 1, radius=10.0 * frame)


def write_scene(path: Path, up_axis: str = "Z", meters_per_unit: float = CM, default_prim: str | None = "World") -> Path:
    """A tiny input scene: a ground quad under /World."""
    stage = Usd.Stage.CreateNew(str(path))
    UsdGeom.SetStageUpAxis(stage, up_axis)
    UsdGeom.SetStageMetersPerUnit(stage, meters_per_unit)
    world = UsdGeom.Xform.Define(stage, "/World")
    ground = UsdGeom.Mesh.Define(stage, "/World/Ground")
    ground.CreatePointsAttr([(-100, -100, 0), (100, -100, 0), (100, 100, 0), (-100, 100, 0)])
    ground.CreateFaceVertexCountsAttr([4])
    ground.CreateFaceVertexIndicesAttr([0, 1, 2, 3])
    ground.CreateExtentAttr([(-100, -100, 0), (100, 100, 0)])
    if default_prim:
        stage.SetDefaultPrim(world.GetPrim())
    stage.GetRootLayer().Save()
    return path


def write_test_vdb(path: Path, grid_names: Sequence[str] = ("snow", "surface")) -> None:
    """A small level-set sphere (r 0.5, voxel 0.1) under each grid name, written by the native core."""
    from snowpipe import _native

    path.parent.mkdir(parents=True, exist_ok=True)
    sphere = sphere_level_set(0.5, 0.1)
    _native.write_vdb(str(path), [sphere] * len(grid_names), list(grid_names), {}, np.eye(4), 1.0)


def build_output(
    tmp_path: Path, frames: Sequence[int] = FRAMES, with_vdbs: bool = True, scene_default_prim: str | None = "World"
) -> tuple[Path, StageInfo]:
    """A complete output folder: scene, one VDB and one layer per frame, the assembly, and a
    stats.json with the settings and frame records a sim writes (the readers need them)."""
    scene = write_scene(tmp_path / "scene.usda", default_prim=scene_default_prim)
    out = tmp_path / "out" / "shot010"
    info = StageInfo("shot010", scene, "Z", CM, 24.0, frames[0], frames[-1])
    for frame in frames:
        if with_vdbs:
            write_test_vdb(vdb_path(out, frame))
        publish_frame(out, frame, info, mesh_for_frame(frame))
    assemble(out, info, frames)
    write_stats(out, {"shot": "shot010", "settings": {"shot": {"name": "shot010", "frames": [frames[0], frames[-1]]}},
                      "frames": [{"frame": frame} for frame in frames]})
    return out, info


def as_array(value: object, dtype: type) -> np.ndarray:
    return np.asarray(value if value is not None else [], dtype=dtype)


def test01_paths_follow_the_layout(tmp_path: Path) -> None:
    assert frame_layer_path(tmp_path, 7) == tmp_path / "frames" / "snow.0007.usdc"
    assert vdb_path(tmp_path, 12) == tmp_path / "vdb" / "snow.0012.vdb"
    assert snow_layer_path(tmp_path) == tmp_path / "snow.usda"
    assert shot_layer_path(tmp_path) == tmp_path / "shot_snow.usda"


def test02_frame_layer_holds_one_time_sample_per_attribute(tmp_path: Path) -> None:
    scene = write_scene(tmp_path / "scene.usda")
    out = tmp_path / "out"
    info = StageInfo("s", scene, "Z", CM, 24.0, 1, 10)
    mesh = fan_mesh(3)
    path = publish_frame(out, 5, info, mesh)
    assert path == frame_layer_path(out, 5)

    stage = Usd.Stage.Open(str(path))
    layer = stage.GetRootLayer()
    assert (layer.startTimeCode, layer.endTimeCode) == (5.0, 5.0)
    assert stage.GetDefaultPrim().GetPath() == Sdf.Path("/Snow")
    assert stage.GetDefaultPrim().IsA(UsdGeom.Xform)
    usd_mesh = UsdGeom.Mesh(stage.GetPrimAtPath("/Snow/Mesh"))
    for attr in (
        usd_mesh.GetPointsAttr(),
        usd_mesh.GetFaceVertexCountsAttr(),
        usd_mesh.GetFaceVertexIndicesAttr(),
        usd_mesh.GetNormalsAttr(),
        usd_mesh.GetExtentAttr(),
    ):
        assert attr.GetTimeSamples() == [5.0], attr.GetName()
    assert usd_mesh.GetSubdivisionSchemeAttr().Get() == UsdGeom.Tokens.none
    assert usd_mesh.GetOrientationAttr().Get() == UsdGeom.Tokens.rightHanded
    assert usd_mesh.GetNormalsInterpolation() == UsdGeom.Tokens.vertex
    np.testing.assert_array_equal(as_array(usd_mesh.GetPointsAttr().Get(5), np.float32), mesh.points)
    np.testing.assert_array_equal(as_array(usd_mesh.GetFaceVertexIndicesAttr().Get(5), np.int32), mesh.face_vertex_indices)
    extent = as_array(usd_mesh.GetExtentAttr().Get(5), np.float32)
    np.testing.assert_array_equal(extent, [mesh.points.min(axis=0), mesh.points.max(axis=0)])

    volume = UsdVol.Volume(stage.GetPrimAtPath("/Snow/Volume"))
    assert volume.GetFieldPaths() == {"snow": Sdf.Path("/Snow/Volume/snow"), "surface": Sdf.Path("/Snow/Volume/surface")}
    for name in ("snow", "surface"):
        field = UsdVol.OpenVDBAsset(stage.GetPrimAtPath(f"/Snow/Volume/{name}"))
        assert field.GetFieldNameAttr().Get() == name
        assert field.GetFilePathAttr().GetTimeSamples() == [5.0]
        asset = field.GetFilePathAttr().Get(5)
        assert asset.path == "../vdb/snow.0005.vdb"
        # Anchored at the frame layer, the relative path lands on the core's VDB for frame 5.
        assert (path.parent / asset.path).resolve() == vdb_path(out, 5).resolve()


@pytest.mark.parametrize("up_axis, meters_per_unit", [("Z", CM), ("Y", 1.0)])
def test03_stage_metadata_round_trips(tmp_path: Path, up_axis: str, meters_per_unit: float) -> None:
    scene = write_scene(tmp_path / "scene.usda", up_axis, meters_per_unit)
    out = tmp_path / "out"
    info = StageInfo("s", scene, up_axis, meters_per_unit, 25.0, 3, 4)
    for frame in (3, 4):
        publish_frame(out, frame, info, mesh_for_frame(frame))
    shot_path = assemble(out, info, [3, 4])
    assert shot_path == shot_layer_path(out)

    for path, start, end in (
        (frame_layer_path(out, 3), 3, 3),
        (frame_layer_path(out, 4), 4, 4),
        (snow_layer_path(out), 3, 4),
        (out / "snow.manifest.usda", 3, 4),
        (out / "snow.topology.usda", 3, 4),
        (shot_layer_path(out), 3, 4),
    ):
        stage = Usd.Stage.Open(str(path))
        assert UsdGeom.GetStageUpAxis(stage) == up_axis, path
        assert UsdGeom.GetStageMetersPerUnit(stage) == pytest.approx(meters_per_unit), path
        assert stage.GetTimeCodesPerSecond() == 25.0, path
        assert stage.GetFramesPerSecond() == 25.0, path
        assert (stage.GetStartTimeCode(), stage.GetEndTimeCode()) == (start, end), path
    assert Usd.Stage.Open(str(snow_layer_path(out))).GetDefaultPrim().GetName() == "Snow"
    assert Usd.Stage.Open(str(shot_path)).GetDefaultPrim().GetName() == "World"


def test03b_an_absolute_scene_path_stays_absolute(tmp_path: Path) -> None:
    """A shot that names its scene by an absolute path (a show path such as /show/...) keeps it
    absolute in the shot layer, so a copy of OUT at any depth still finds the scene; a relative
    path climbed out of OUT and broke when OUT was copied deeper."""
    (tmp_path / "set").mkdir()
    scene = write_scene(tmp_path / "set" / "scene.usda", "Z", CM)
    out = tmp_path / "out"
    info = StageInfo("s", scene, "Z", CM, 24.0, 1, 1, scene_given_absolute=True)
    publish_frame(out, 1, info, mesh_for_frame(1))
    assemble(out, info, [1])
    layer = Sdf.Layer.FindOrOpen(str(shot_layer_path(out)))
    assert list(layer.subLayerPaths)[1] == scene.absolute().as_posix()
    deeper = tmp_path / "a" / "b" / "c" / "out"
    shutil.copytree(out, deeper)
    stage = Usd.Stage.Open(str(shot_layer_path(deeper)))
    assert stage.GetDefaultPrim() and stage.GetPrimAtPath("/Snow/Mesh")


def test04_shot_layer_sublayers_snow_then_scene(tmp_path: Path) -> None:
    out, info = build_output(tmp_path, with_vdbs=False, scene_default_prim=None)
    layer = Sdf.Layer.FindOrOpen(str(shot_layer_path(out)))
    assert list(layer.subLayerPaths) == ["./snow.usda", "../../scene.usda"]
    stage = Usd.Stage.Open(str(shot_layer_path(out)))
    # The scene has no defaultPrim, so the snow's is used.
    assert stage.GetDefaultPrim().GetName() == "Snow"
    assert stage.GetPrimAtPath("/World/Ground").IsA(UsdGeom.Mesh)
    assert stage.GetPrimAtPath("/Snow/Mesh").IsA(UsdGeom.Mesh)


def test05_composed_stage_gives_each_frames_mesh(tmp_path: Path) -> None:
    out, _ = build_output(tmp_path, with_vdbs=False)
    stage = Usd.Stage.Open(str(shot_layer_path(out)))
    usd_mesh = UsdGeom.Mesh(stage.GetPrimAtPath("/Snow/Mesh"))
    for frame in FRAMES:
        expected = mesh_for_frame(frame)
        points = as_array(usd_mesh.GetPointsAttr().Get(frame), np.float32).reshape(-1, 3)
        np.testing.assert_array_equal(points, expected.points)
        np.testing.assert_array_equal(as_array(usd_mesh.GetFaceVertexCountsAttr().Get(frame), np.int32), expected.face_vertex_counts)
        np.testing.assert_array_equal(as_array(usd_mesh.GetFaceVertexIndicesAttr().Get(frame), np.int32), expected.face_vertex_indices)
        np.testing.assert_array_equal(as_array(usd_mesh.GetNormalsAttr().Get(frame), np.float32).reshape(-1, 3), expected.normals)
        field = UsdVol.OpenVDBAsset(stage.GetPrimAtPath("/Snow/Volume/surface"))
        asset_path = field.GetFilePathAttr().Get(frame).path
        assert asset_path == f"../vdb/snow.{frame:04d}.vdb"


def test05b_composed_stage_carries_display_color_and_volume_extents(tmp_path: Path) -> None:
    """What usdview or a lighting scene shows before a material is bound: /Snow/Mesh is drawn in
    snow's albedo (displayColor, constant, through the clips' topology), and /Snow/Volume, a
    boundable Gprim, has each frame's extent (bounding-box queries and culling need one): the
    given box of the fields' voxels, or else the mesh's."""
    scene = write_scene(tmp_path / "scene.usda")
    out = tmp_path / "out" / "shot010"
    info = StageInfo("shot010", scene, "Z", CM, 24.0, 1, 3)
    boxes = {2: np.array([[-30.0, -20.0, -5.0], [40.0, 50.0, 15.0]])}
    for frame in (1, 2, 3):
        publish_frame(out, frame, info, mesh_for_frame(frame), volume_extent=boxes.get(frame))
    assemble(out, info, (1, 2, 3))
    stage = Usd.Stage.Open(str(shot_layer_path(out)))
    color = UsdGeom.Mesh(stage.GetPrimAtPath("/Snow/Mesh")).GetDisplayColorPrimvar()
    assert color.GetInterpolation() == UsdGeom.Tokens.constant
    np.testing.assert_allclose(np.asarray(color.Get(2)), [[0.9, 0.9, 0.9]], rtol=1e-6)
    volume = UsdVol.Volume(stage.GetPrimAtPath("/Snow/Volume"))
    np.testing.assert_allclose(np.asarray(volume.GetExtentAttr().Get(2)), boxes[2])
    mesh = mesh_for_frame(3)
    np.testing.assert_allclose(np.asarray(volume.GetExtentAttr().Get(3)),
                               [mesh.points.min(axis=0), mesh.points.max(axis=0)])


def test05c_stage_extent_bounds_the_grids_in_stage_space() -> None:
    """stage_extent, /Snow/Volume's extent from the published grids: a sphere of radius 0.5 m
    (sim frame) in a Y-up centimetre stage spans +-50 cm on every axis, plus the band's voxels."""
    from types import SimpleNamespace

    from snowpipe.publish.vdb import stage_extent

    sphere = sphere_level_set(0.5, 0.05)
    lo, hi = stage_extent([sphere], SimpleNamespace(up_axis="Y", meters_per_unit=CM))
    band_cm = sphere.background / CM
    assert np.all(lo <= -50.0) and np.all(hi >= 50.0)
    assert np.all(lo >= -50.0 - band_cm - 5.0) and np.all(hi <= 50.0 + band_cm + 5.0)  # + a voxel


def test06_subframe_samples_never_mix_two_frames_topology(tmp_path: Path) -> None:
    out, _ = build_output(tmp_path, with_vdbs=False)
    stage = Usd.Stage.Open(str(shot_layer_path(out)))
    usd_mesh = UsdGeom.Mesh(stage.GetPrimAtPath("/Snow/Mesh"))
    for time in (2.25, 2.5, 3.75):
        points = as_array(usd_mesh.GetPointsAttr().Get(time), np.float32).reshape(-1, 3)
        counts = as_array(usd_mesh.GetFaceVertexCountsAttr().Get(time), np.int32)
        indices = as_array(usd_mesh.GetFaceVertexIndicesAttr().Get(time), np.int32)
        normals = as_array(usd_mesh.GetNormalsAttr().Get(time), np.float32)
        assert mesh_problems(points, counts, indices, normals) == [], time
        # Between frames a clip holds its own frame's mesh (no cross-topology interpolation).
        np.testing.assert_array_equal(points, mesh_for_frame(int(time)).points)


def test07_assemble_twice_gives_identical_bytes_and_no_leftovers(tmp_path: Path) -> None:
    out, info = build_output(tmp_path, with_vdbs=False)
    names = ["snow.usda", "snow.topology.usda", "snow.manifest.usda", "shot_snow.usda"]
    first = {name: (out / name).read_bytes() for name in names}
    assemble(out, info, FRAMES)
    assert {name: (out / name).read_bytes() for name in names} == first
    # No scratch folder or temporary file survives a successful assemble.
    assert sorted(p.name for p in out.iterdir()) == sorted(names + ["frames", "stats.json"])
    assert sorted(p.name for p in (out / "frames").iterdir()) == [frame_layer_path(out, f).name for f in FRAMES]


def test08_reassemble_picks_up_new_and_republished_frames(tmp_path: Path) -> None:
    out, info = build_output(tmp_path, frames=(1, 2), with_vdbs=False)
    # Warm the layer cache with the old assembly, as a long-running process would.
    old_stage = Usd.Stage.Open(str(snow_layer_path(out)))
    assert old_stage.GetPrimAtPath("/Snow/Mesh").GetAttribute("points").Get(2) is not None
    publish_frame(out, 2, info, fan_mesh(5))
    publish_frame(out, 3, info, fan_mesh(6))
    assemble(out, info, [1, 2, 3])

    # Opened while old_stage still holds the previous snow.usda and frame layers.
    stage = Usd.Stage.Open(str(snow_layer_path(out)))
    clips = Usd.ClipsAPI(stage.GetPrimAtPath("/Snow"))
    assert [a.path for a in clips.GetClipAssetPaths()] == [f"./frames/snow.000{f}.usdc" for f in (1, 2, 3)]
    points = stage.GetPrimAtPath("/Snow/Mesh").GetAttribute("points")
    assert len(points.Get(2)) == len(fan_mesh(5).points)
    assert len(points.Get(3)) == len(fan_mesh(6).points)
    del old_stage


def test09_broken_mesh_is_refused_and_nothing_is_written(tmp_path: Path) -> None:
    scene = write_scene(tmp_path / "scene.usda")
    info = StageInfo("s", scene, "Z", CM, 24.0, 1, 1)
    good = fan_mesh(2)
    bad = SnowMesh(good.points, good.face_vertex_counts, np.array([0, 1, 2, 0, 2, 9], np.int32), good.normals)
    with pytest.raises(OutputError, match=r"snow\.0001\.usdc.*faceVertexIndices"):
        publish_frame(tmp_path / "out", 1, info, bad)
    assert not frame_layer_path(tmp_path / "out", 1).exists()
    assert not any((tmp_path / "out" / "frames").glob("*"))


def test10_assemble_without_a_frame_layer_names_it(tmp_path: Path) -> None:
    out, info = build_output(tmp_path, frames=(1, 2), with_vdbs=False)
    before = snow_layer_path(out).read_bytes()
    with pytest.raises(OutputError, match=r"snow\.0003\.usdc"):
        assemble(out, info, [1, 2, 3])
    assert snow_layer_path(out).read_bytes() == before
    with pytest.raises(OutputError, match="no frames"):
        assemble(out, info, [])


def test11_write_stats_is_sorted_pretty_json(tmp_path: Path) -> None:
    stats = {"voxels": np.int64(1234), "frames": [1, 2], "area_m2": np.float32(0.5), "bound": np.zeros(3)}
    path = write_stats(tmp_path, stats)
    assert path == tmp_path / "stats.json"
    text = path.read_text()
    assert json.loads(text) == {"area_m2": 0.5, "bound": [0.0, 0.0, 0.0], "frames": [1, 2], "voxels": 1234}
    keys = [line.split(":")[0].strip().strip('"') for line in text.splitlines() if line.startswith('  "')]
    assert keys == sorted(keys)
    with pytest.raises(OutputError, match=r"stats\.json"):
        write_stats(tmp_path, {"bad": object()})


@settings(max_examples=40, deadline=None)
@given(
    point_count=st.integers(min_value=3, max_value=30),
    faces=st.lists(st.integers(min_value=3, max_value=6), min_size=1, max_size=10),
    seed=st.integers(min_value=0, max_value=2**31 - 1),
)
def test12_mesh_problems_flags_exactly_the_out_of_range_index(point_count: int, faces: list[int], seed: int) -> None:
    rng = np.random.default_rng(seed)
    points = rng.normal(size=(point_count, 3)).astype(np.float32)
    normals = np.tile(np.float32([0, 0, 1]), (point_count, 1))
    counts = np.array(faces, np.int32)
    indices = rng.integers(0, point_count, size=int(counts.sum())).astype(np.int32)
    extent = np.array([points.min(axis=0), points.max(axis=0)])
    assert mesh_problems(points, counts, indices, normals, extent) == []
    indices[rng.integers(0, len(indices))] = point_count
    problems = mesh_problems(points, counts, indices, normals, extent)
    assert len(problems) == 1 and "faceVertexIndices" in problems[0]


@pytest.mark.parametrize("surface_band", [None, 3])
def test13_published_grids_carry_their_own_bands(tmp_path: Path, surface_band: int | None) -> None:
    """vdb/snow.NNNN.vdb narrows `snow` to publish.band_voxels (3, OpenVDB's usual half-width)
    and `surface` to publish.surface_band_voxels (2 by default: a collider reads the sign and the
    distance near the surface). Inactive values are the band's width with their side's sign, and
    the surface lies where it did: the narrowing moves no zero crossing."""
    from types import SimpleNamespace

    from snowpipe import _native
    from snowpipe.config import PublishSection
    from snowpipe.publish.vdb import write_frame_vdb

    voxel = 0.05
    publish = PublishSection() if surface_band is None else PublishSection(surface_band_voxels=surface_band)
    cfg = SimpleNamespace(shot=SimpleNamespace(name="bands"), publish=publish,
                          snow=SimpleNamespace(temperature_c=-5.0, package_radius_m=0.1))
    sphere = sphere_level_set(0.5, voxel, 6)
    path, extent = write_frame_vdb(tmp_path, 1, cfg, SimpleNamespace(up_axis="Z", meters_per_unit=1.0), sphere,
                                   sphere, voxel)
    probes = np.array([[0.0, 0.0, 0.0], [0.5, 0.0, 0.0], [0.0, 0.0, 0.5], [0.0, 0.0, 1.2]])
    expected = {"snow": 3, "surface": 2 if surface_band is None else surface_band}
    for name, band in expected.items():
        grid = _native.read_vdb_grid(str(path), name, voxel, 1.0)
        assert grid.background == pytest.approx(band * voxel, rel=1e-3), name  # halves: 11-bit significand
        values = grid.sample(probes)
        assert values[0] == pytest.approx(-band * voxel, rel=1e-3) and values[3] == pytest.approx(band * voxel, rel=1e-3)
        np.testing.assert_allclose(values[1:3], sphere.sample(probes[1:3]), atol=2.0**-11 * band * voxel + 1e-6)
    # /Snow/Volume's extent is the box of the grids as published: it holds the sphere and reaches
    # no further than the widest published band and a voxel (the sim's 6-voxel band would: 0.8 m).
    widest = max(expected.values()) * voxel
    assert np.all(extent[0] <= -0.5) and np.all(extent[1] >= 0.5)
    assert np.all(extent[0] >= -0.5 - widest - voxel) and np.all(extent[1] <= 0.5 + widest + voxel)
