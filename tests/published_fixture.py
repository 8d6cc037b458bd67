"""Small published-looking shot folders, built by hand, for the render tests and bench/render.py.

Each looks like what ``snowpipe sim`` publishes: ``shot_snow.usda`` sublayering a snow layer
and a scene layer, ``/Snow/Mesh`` animated (empty on the first frame) by time samples or by
value clips, ``stats.json`` and top-view depth maps (PNG and EXR). Sizes are given in metres
and converted to the stage's units, so one layout serves Y-up metre stages and Z-up centimetre
stages. The snow lies on the box top only, so the open ground stays bare.
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
from pxr import Gf, Sdf, Usd, UsdGeom, Vt

from snowpipe.publish.layout import (DEPTH_DIR, SHOT_LAYER_NAME, SNOW_LAYER_NAME, depth_exr_path, depth_png_path,
                                     stats_path)

GROUND_HALF_M = 4.0  # the ground plane spans +-4 m
BOX_SIZE_M = 2.0  # a cube sitting on the ground, centred on the origin
SNOW_HALF_M = 0.9  # the snow slab covers the box top out to +-0.9 m
SNOW_DEPTH_M = 0.2  # final depth; it grows linearly from nothing on the first frame
FIXTURE_TEMPERATURE_C = -7.5  # the simulated snow.temperature_c its stats.json records


def _to_stage(points_m: np.ndarray, up_axis: str, meters_per_unit: float) -> np.ndarray:
    """(x, y, height) metres -> stage axes and units."""
    p = np.asarray(points_m, dtype=np.float64)
    if up_axis == "Y":
        p = np.stack([p[:, 0], p[:, 2], -p[:, 1]], axis=1)
    return p / meters_per_unit


def _new_stage(path: Path, up_axis: str, meters_per_unit: float) -> Usd.Stage:
    existing = Sdf.Layer.Find(str(path))  # USD keeps layers it has seen; start from empty
    if existing:
        existing.Clear()
        stage = Usd.Stage.Open(existing)
    else:
        stage = Usd.Stage.CreateNew(str(path))
    UsdGeom.SetStageUpAxis(stage, up_axis)
    UsdGeom.SetStageMetersPerUnit(stage, meters_per_unit)
    return stage


def _slab(depth_m: float, height_m: float) -> tuple[np.ndarray, list[int], list[int]]:
    """A closed box of snow on top of the cube: 6 quads with their own corners.

    Unshared corners keep the renderer's smooth snow normals flat here, as they should be on
    a box (a real sim mesh is smooth, so sharing is right there).
    """
    h = SNOW_HALF_M
    corners = np.array([[x, y, z] for z in (height_m, height_m + depth_m) for y in (-h, h) for x in (-h, h)])
    quads = [[0, 2, 3, 1], [4, 5, 7, 6], [0, 1, 5, 4], [2, 6, 7, 3], [0, 4, 6, 2], [1, 3, 7, 5]]
    return corners[np.array(quads).reshape(-1)], [4] * 6, list(range(24))


def _write_scene(path: Path, up_axis: str, mpu: float, instanced: bool) -> None:
    stage = _new_stage(path, up_axis, mpu)
    world = UsdGeom.Xform.Define(stage, "/World")
    stage.SetDefaultPrim(world.GetPrim())
    g = GROUND_HALF_M
    ground = UsdGeom.Mesh.Define(stage, "/World/Ground")
    ground.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(_to_stage(
        np.array([[-g, -g, 0], [g, -g, 0], [g, g, 0], [-g, g, 0]]), up_axis, mpu).astype(np.float32)))
    ground.CreateFaceVertexCountsAttr([4])
    ground.CreateFaceVertexIndicesAttr([0, 1, 2, 3])
    box_center = _to_stage(np.array([[0.0, 0.0, BOX_SIZE_M / 2]]), up_axis, mpu)[0]
    if not instanced:
        box = UsdGeom.Cube.Define(stage, "/World/Box")
        box.CreateSizeAttr(BOX_SIZE_M / mpu)
        box.AddTranslateOp().Set(Gf.Vec3d(*box_center))
        box.CreateDisplayColorAttr([(0.5, 0.5, 0.5)])
        stage.GetRootLayer().Save()
        return
    # The same box through a native instance, plus decoys a careful walk must skip.
    proto = stage.CreateClassPrim("/_proto_box")
    UsdGeom.Cube.Define(stage, "/_proto_box/Geom").CreateSizeAttr(BOX_SIZE_M / mpu)
    box = UsdGeom.Xform.Define(stage, "/World/Box")
    box.AddTranslateOp().Set(Gf.Vec3d(*box_center))
    box.GetPrim().GetInherits().AddInherit(proto.GetPath())
    box.GetPrim().SetInstanceable(True)
    hidden = UsdGeom.Cube.Define(stage, "/World/Hidden")
    hidden.CreateVisibilityAttr(UsdGeom.Tokens.invisible)
    guide = UsdGeom.Sphere.Define(stage, "/World/Guide")
    guide.CreatePurposeAttr(UsdGeom.Tokens.guide)
    # A PointInstancer with small cubes at two ground corners; its prototype is not drawn.
    instancer = UsdGeom.PointInstancer.Define(stage, "/World/Pebbles")
    pebble = UsdGeom.Cube.Define(stage, "/World/Pebbles/Prototypes/Pebble")
    pebble.CreateSizeAttr(0.2 / mpu)
    instancer.CreatePrototypesRel().SetTargets([pebble.GetPath()])
    corners = _to_stage(np.array([[-3.0, -3.0, 0.1], [3.0, 3.0, 0.1]]), up_axis, mpu)
    instancer.CreatePositionsAttr(Vt.Vec3fArray.FromNumpy(corners.astype(np.float32)))
    instancer.CreateProtoIndicesAttr([0, 0])
    stage.GetRootLayer().Save()


def _snow_depth(frame: int, frames: tuple[int, int], final_m: float) -> float:
    first, last = frames
    return final_m * (frame - first) / max(1, last - first)


def _snow_frames(frames: tuple[int, int], final_m: float) -> dict[int, tuple[np.ndarray, list[int], list[int]]]:
    out = {}
    for f in range(frames[0], frames[1] + 1):
        depth = _snow_depth(f, frames, final_m)
        out[f] = _slab(depth, BOX_SIZE_M) if depth > 0 else (np.zeros((0, 3)), [], [])
    return out


def _author_snow(mesh: UsdGeom.Mesh, frame: float, shape: tuple, up_axis: str, mpu: float) -> None:
    points, counts, indices = shape
    time = Usd.TimeCode(frame)
    mesh.GetPointsAttr().Set(Vt.Vec3fArray.FromNumpy(_to_stage(points, up_axis, mpu).astype(np.float32))
                             if len(points) else Vt.Vec3fArray(), time)
    mesh.GetFaceVertexCountsAttr().Set(Vt.IntArray(counts), time)
    mesh.GetFaceVertexIndicesAttr().Set(Vt.IntArray(indices), time)


def _write_snow(out_dir: Path, up_axis: str, mpu: float, frames: tuple[int, int], clips: bool,
                final_m: float) -> None:
    stage = _new_stage(out_dir / SNOW_LAYER_NAME, up_axis, mpu)
    UsdGeom.Xform.Define(stage, "/Snow")
    mesh = UsdGeom.Mesh.Define(stage, "/Snow/Mesh")
    stage.DefinePrim("/Snow/Volume", "Volume")  # published beside the mesh; the renderer ignores it
    shapes = _snow_frames(frames, final_m)
    if not clips:
        for f, shape in shapes.items():
            _author_snow(mesh, f, shape, up_axis, mpu)
        stage.GetRootLayer().Save()
        return
    # Value clips: one layer per frame, as a sim publishing changing topology does.
    (out_dir / "clips").mkdir(exist_ok=True)
    assets = []
    for f, shape in shapes.items():
        clip_path = out_dir / "clips" / f"snow.{f:04d}.usda"
        clip = _new_stage(clip_path, up_axis, mpu)
        _author_snow(UsdGeom.Mesh.Define(clip, "/Snow/Mesh"), f, shape, up_axis, mpu)
        clip.GetRootLayer().Save()
        assets.append(Sdf.AssetPath(f"./clips/{clip_path.name}"))
    clips_api = Usd.ClipsAPI(mesh.GetPrim())
    clips_api.SetClipAssetPaths(assets)
    clips_api.SetClipPrimPath("/Snow/Mesh")
    clips_api.SetClipActive([(f, i) for i, f in enumerate(shapes)])
    clips_api.SetClipTimes([(f, f) for f in shapes])
    stage.GetRootLayer().Save()


DEPTH_MAP_CELLS = 64  # the fixture's top-view maps: 64 x 64 cells over the ground


def _depth_map(depth_m: float) -> np.ndarray:
    """The top view of the fixture (sim frame, metres): ``depth_m`` on the box top, 0 elsewhere."""
    g = GROUND_HALF_M
    centres = -g + (np.arange(DEPTH_MAP_CELLS) + 0.5) * (2 * g / DEPTH_MAP_CELLS)
    x, y = np.meshgrid(centres, centres[::-1])
    return np.where((np.abs(x) <= SNOW_HALF_M) & (np.abs(y) <= SNOW_HALF_M), depth_m, 0.0)


def _write_stats(out_dir: Path, frames: tuple[int, int], up_axis: str, mpu: float, final_m: float) -> None:
    rows = []
    for f, (points, _, _) in _snow_frames(frames, final_m).items():
        volume = 0.0 if not len(points) else float(np.ptp(points[:, 0]) * np.ptp(points[:, 1]) * np.ptp(points[:, 2]))
        depth = _depth_map(_snow_depth(f, frames, final_m))
        rows.append({"frame": f, "volume_m3": {"deposited": volume, "measured": volume * 0.98},
                     "packages": {"emitted": 100 * f, "deposited": 90 * f},
                     "depth_m": {"mean": float(depth.mean()), "max": float(depth.max()), "open_ground_mean": 0.0},
                     "wall_time_s": {"total": 0.5}})
    g = GROUND_HALF_M
    scene = {"up_axis": up_axis, "meters_per_unit": mpu,
             "bounds_m": {"min": [-g, -g, 0.0], "max": [g, g, BOX_SIZE_M]}}
    # What a sim records of its settings (``cfg.to_dict()``), the part the renderer's headers read.
    settings = {"shot": {"name": out_dir.name}, "grid": {"resolution": 64},
                "snow": {"temperature_c": FIXTURE_TEMPERATURE_C, "package_radius_m": 0.05}}
    stats_path(out_dir).write_text(json.dumps({"scene": scene, "settings": settings, "frames": rows}, indent=2))


def _write_depth(out_dir: Path, frames: tuple[int, int], final_m: float) -> None:
    import OpenImageIO as oiio

    from render.colormap import write_depth_png

    (out_dir / DEPTH_DIR).mkdir(exist_ok=True)
    g = GROUND_HALF_M
    for f in range(frames[0], frames[1] + 1):
        depth = _depth_map(_snow_depth(f, frames, final_m))
        write_depth_png(depth, depth_png_path(out_dir, f), final_m)
        spec = oiio.ImageSpec(DEPTH_MAP_CELLS, DEPTH_MAP_CELLS, 1, "float")
        spec.channelnames = ("depth",)
        spec.attribute("snowpipe:footprint_m", f"{-g:.9g} {-g:.9g} {g:.9g} {g:.9g}")
        buf = oiio.ImageBuf(spec)
        buf.set_pixels(buf.roi, depth.astype(np.float32)[..., None])
        buf.write(str(depth_exr_path(out_dir, f)))


def publish_fixture(out_dir: Path, up_axis: str = "Y", meters_per_unit: float = 1.0,
                    frames: tuple[int, int] = (1, 3), clips: bool = False, instanced: bool = False,
                    fps: float = 24.0, depth: bool = True, snow_depth_m: float = SNOW_DEPTH_M) -> Path:
    """Write a small published shot into ``out_dir`` and return it; ``snow_depth_m`` is the
    slab's depth on the last frame."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    _write_scene(out_dir / "scene.usda", up_axis, meters_per_unit, instanced)
    _write_snow(out_dir, up_axis, meters_per_unit, frames, clips, snow_depth_m)
    shot = _new_stage(out_dir / SHOT_LAYER_NAME, up_axis, meters_per_unit)
    shot.GetRootLayer().subLayerPaths = [f"./{SNOW_LAYER_NAME}", "./scene.usda"]
    shot.SetTimeCodesPerSecond(fps)
    shot.SetFramesPerSecond(fps)
    shot.SetStartTimeCode(frames[0])
    shot.SetEndTimeCode(frames[1])
    shot.GetRootLayer().Save()
    _write_stats(out_dir, frames, up_axis, meters_per_unit, snow_depth_m)
    if depth:
        _write_depth(out_dir, frames, snow_depth_m)
    return out_dir
