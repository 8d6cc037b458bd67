"""Renderer tests on hand-built published shots: real Mitsuba renders, real EXRs, real movies.

Images are tiny (48x48 or 32x32, a few spp) so the file runs in seconds on two cores.
"""
from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import OpenImageIO as oiio
import pytest

from render import backend, camera, display, images, tonemap, usdscene
from render.errors import BackendError, RenderInputError
from render.pipeline import FrameJob, ShotGeometry, camera_for, render_shot
from render.settings import RenderSettings
from snowpipe.geometry import tessellate
from snowpipe.exceptions import MeshError
from published_fixture import BOX_SIZE_M, FIXTURE_TEMPERATURE_C, SNOW_DEPTH_M, publish_fixture

REPO = Path(__file__).resolve().parents[1]
SMALL = RenderSettings(resolution=(48, 48), spp=8, turntable_frames=4, seed=7)
META = {"snowpipe:shot": "unit_box", "snowpipe:temperature_c": -7.5, "snowpipe:package_radius_m": 0.05,
        "snowpipe:version": "0.1.0"}


def _pixels(path: Path) -> np.ndarray:
    buf = oiio.ImageBuf(str(path))
    return buf.get_pixels(oiio.FLOAT)[..., :3]


def _window(image: np.ndarray, col_row: tuple[float, float], half: int = 1) -> float:
    col, row = int(col_row[0]), int(col_row[1])
    return float(image[row - half:row + half + 1, col - half:col + half + 1].mean())


def _to_stage(point_m: tuple[float, float, float], up_axis: str, mpu: float) -> np.ndarray:
    x, y, h = point_m
    p = np.array([x, h, -y]) if up_axis == "Y" else np.array([x, y, h])
    return p / mpu


@pytest.fixture(scope="module")
def rendered(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, object]:
    out = publish_fixture(tmp_path_factory.mktemp("shot") / "unit_box")
    return out, render_shot(out, SMALL, META)


def test01_triangulate_ngons_and_holes_as_the_simulation_does() -> None:
    """The renderer draws through snowpipe.geometry.tessellate, the tessellator the simulation
    collides with: a quad, a triangle (a hole) and a pentagon give 2 + 3 triangles; bad counts
    name the prim."""
    tris = tessellate.triangulate_polygons(np.array([4, 3, 5]), np.arange(12), 12, np.array([1]), "/M")
    assert len(tris) == (4 - 2) + (5 - 2) and tris.dtype == np.int32
    assert not np.isin(np.arange(4, 7), tris).any()
    with pytest.raises(MeshError, match="/M"):
        tessellate.triangulate_polygons(np.array([4]), np.arange(3), 3, where="/M")


@pytest.mark.parametrize("shape,extent", [
    (tessellate.box(2.0), (1, 1, 1)), (tessellate.sphere(1.0), (1, 1, 1)),
    (tessellate.frustum(0.5, 0.5, 3.0, "Y"), (0.5, 1.5, 0.5)), (tessellate.frustum(1.0, 0.0, 2.0, "X"), (1, 1, 1)),
    (tessellate.capsule(0.5, 0.5, 1.0, "Z"), (0.5, 0.5, 1.0))])  # capsule: height/2 + radius
def test02_gprims_are_closed_and_fill_their_extent(shape: tuple[np.ndarray, np.ndarray], extent: tuple) -> None:
    points, faces = shape
    edges = np.sort(np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]]), axis=1)
    _, counts = np.unique(edges, axis=0, return_counts=True)
    assert (counts == 2).all(), "every edge of a closed surface is shared by exactly two triangles"
    assert np.allclose(np.abs(points).max(axis=0), extent)


def test03_instanced_scene_gathers_like_an_ingest(tmp_path: Path) -> None:
    out = publish_fixture(tmp_path / "inst", instanced=True)
    stage = usdscene.open_published(out)
    meshes = usdscene.gather_scene(stage, 1)
    # ground (2) + instanced box (12) + two PointInstancer pebbles (12 each); the class
    # prim, the invisible cube, the guide sphere and the pebble prototype are not drawn.
    assert sum(len(m.faces) for m in meshes) == 2 + 12 + 2 * 12
    lo, hi = usdscene.bound_of(meshes)
    assert np.allclose(lo, [-4, 0, -4]) and np.allclose(hi, [4, BOX_SIZE_M, 4])
    pebble_tops = np.concatenate([m.points for m in meshes])
    assert np.isclose(pebble_tops[:, 0], 3.1).any() and np.isclose(pebble_tops[:, 2], -3.1).any()


def test04_zup_centimetre_stage_with_value_clips(tmp_path: Path) -> None:
    out = publish_fixture(tmp_path / "cm", up_axis="Z", meters_per_unit=0.01, clips=True)
    stage = usdscene.open_published(out)
    info = usdscene.stage_info(stage)
    assert (info.up_axis, info.meters_per_unit, info.first_frame, info.last_frame) == ("Z", 0.01, 1, 3)
    assert usdscene.gather_snow(stage, 1, 0.9).is_empty, "no snow has landed on the first frame"
    top = usdscene.gather_snow(stage, 3, 0.9).points[:, 2].max()
    assert top == pytest.approx((BOX_SIZE_M + SNOW_DEPTH_M) / 0.01)


def test05_auto_variant_falls_back_without_a_gpu() -> None:
    mi, variant = backend.activate("auto", threads=2)
    import drjit as dr

    if not dr.has_backend(dr.JitBackend.CUDA):
        assert variant != "cuda_ad_rgb"
        with pytest.raises(BackendError):
            backend.activate("cuda_ad_rgb")
    if backend.find_libllvm() is not None and variant != "cuda_ad_rgb":
        assert variant == "llvm_ad_rgb"
    assert dr.thread_count() == 2


def test06_outputs_exist_and_are_not_black(rendered: tuple[Path, object]) -> None:
    out, result = rendered
    render_dir = out / "render"
    names = [f"turntable.{n:04d}" for n in range(1, 5)] + [f"buildup.{n:04d}" for n in range(1, 4)]
    for name in names:
        for ext in ("exr", "png", "json"):
            assert (render_dir / f"{name}.{ext}").is_file(), f"{name}.{ext}"
        assert _pixels(render_dir / f"{name}.exr").mean() > 0.05
    assert result.contact_sheet == render_dir / "contact_sheet.png"
    sheet = oiio.ImageBuf(str(result.contact_sheet)).spec()
    assert sheet.width >= 4 * 48 and sheet.height > 2 * 48


def test07_snow_is_brighter_than_ground_where_it_lies(rendered: tuple[Path, object]) -> None:
    out, _ = rendered
    stage = usdscene.open_published(out)
    info = usdscene.stage_info(stage)
    geometry = ShotGeometry(stage, info)
    pose = camera_for(FrameJob("buildup", 3, 3), SMALL, geometry, geometry.bound())
    snow_top = _to_stage((0.0, 0.0, BOX_SIZE_M + SNOW_DEPTH_M), "Y", 1.0)
    # Sun-side ground on the camera's right: lit and clear of the box.
    ground = _to_stage((3.0, -0.5, 0.0), "Y", 1.0)
    last = _pixels(out / "render" / "buildup.0003.exr")
    first = _pixels(out / "render" / "buildup.0001.exr")
    snow_px = camera.project(pose, snow_top, *SMALL.resolution)
    ground_px = camera.project(pose, ground, *SMALL.resolution)
    # albedo 0.9 against 0.5 under the same sun and sky
    assert _window(last, snow_px) > 1.3 * _window(last, ground_px)
    # Frame 1 has no snow: the same pixels show the grey box top instead.
    assert _window(last, snow_px) > 1.3 * _window(first, snow_px)


def test08_same_seed_same_bytes(rendered: tuple[Path, object], tmp_path: Path) -> None:
    """Rendering the same published frame again writes the same files, so a farm's re-run or a
    cache keyed on file hashes sees no change: no capture date stamped into the EXR header."""
    out, _ = rendered
    again = tmp_path / "again"
    shutil.copytree(out, again, ignore=shutil.ignore_patterns("render"))
    render_shot(again, SMALL, META, frames=(3, 3))
    for name in ("turntable.0003.exr", "buildup.0003.exr", "turntable.0003.png"):
        first, second = out / "render" / name, again / "render" / name
        assert first.read_bytes() == second.read_bytes(), name
    image = oiio.ImageInput.open(str(again / "render" / "turntable.0003.exr"))
    assert image.spec().getattribute("DateTime") is None
    image.close()


def test09_exr_metadata_round_trips(rendered: tuple[Path, object]) -> None:
    out, result = rendered
    image = oiio.ImageInput.open(str(out / "render" / "turntable.0002.exr"))
    spec = image.spec()
    image.close()
    assert spec.format == oiio.TypeDesc("half") and spec.getattribute("compression") == "zip"
    assert spec.getattribute("snowpipe:shot") == "unit_box"
    assert spec.getattribute("snowpipe:temperature_c") == pytest.approx(-7.5)
    assert spec.getattribute("snowpipe:package_radius_m") == pytest.approx(0.05)
    assert spec.getattribute("snowpipe:version") == "0.1.0"
    assert spec.getattribute("snowpipe:sim_frame") == 3, "the turntable shows the last sim frame"
    assert spec.getattribute("snowpipe:turntable_angle_deg") == pytest.approx(90.0)
    assert spec.getattribute("snowpipe:render_variant") == result.variant
    assert spec.getattribute("snowpipe:spp") == SMALL.spp


def test10_up_to_date_frames_are_skipped(rendered: tuple[Path, object]) -> None:
    out, _ = rendered
    again = render_shot(out, SMALL, META)
    assert again.rendered == [] and len(again.skipped) == 7
    changed = render_shot(out, SMALL.replace(spp=4), META, frames=(2, 2))
    assert len(changed.rendered) == 2, "a new spp invalidates turntable.0002 and buildup.0002"
    render_shot(out, SMALL, META, frames=(2, 2))  # restore for the tests that follow


def test11_movies_hold_the_buildup_for_4_seconds_at_the_shot_fps(rendered: tuple[Path, object]) -> None:
    """Issue 15: a buildup plays for at least 4 s; 3 sim frames at 24 fps are held 32 frames each."""
    out, result = rendered
    assert sorted(p.name for p in result.movies) == ["buildup.mp4", "turntable.mp4"]
    for name, frames in (("turntable.mp4", 4), ("buildup.mp4", 3 * 32)):
        probe = subprocess.run(
            ["ffprobe", "-v", "error", "-select_streams", "v:0", "-count_frames", "-show_entries",
             "stream=codec_name,pix_fmt,r_frame_rate,nb_read_frames,width,height", "-of", "json",
             str(out / "render" / name)], capture_output=True, text=True, check=True)
        stream = json.loads(probe.stdout)["streams"][0]
        assert stream["codec_name"] == "h264" and stream["pix_fmt"] == "yuv420p"
        assert int(stream["nb_read_frames"]) == frames
        assert stream["r_frame_rate"] == "24/1"
        assert (stream["width"], stream["height"]) == SMALL.resolution
    assert display.buildup_hold(12, 24.0) == 8 and display.buildup_hold(200, 24.0) == 1


def test12_farm_chunks_compose(tmp_path: Path) -> None:
    out = publish_fixture(tmp_path / "chunks")
    render_dir = out / "render"
    settings = RenderSettings(resolution=(32, 32), spp=2, turntable_frames=4)
    first = render_shot(out, settings, META, frames=(1, 2))
    assert len(first.rendered) == 4 and first.movies == [], "a partial chunk makes no movie"
    assert (render_dir / "turntable.0001.exr").is_file() and (render_dir / "turntable_snowmatte.0001.png").is_file()
    assert not (render_dir / "turntable.0001.png").exists(), "no PNG before the exposure is metered"
    second = render_shot(out, settings, META, frames=(3, 4))
    assert len(second.rendered) == 3  # turntable 3, 4 and buildup 3 (the meter, rendered first)
    assert (render_dir / "turntable.0003.png").is_file() and (render_dir / "buildup.0003.png").is_file()
    assert not (render_dir / "turntable.0001.png").exists()
    assert len(second.movies) == 0, "only a call covering every frame (or dailies) makes movies"
    whole = render_shot(out, settings, META)
    assert whole.rendered == [] and len(whole.movies) == 2
    exposures = {images.read_metadata(p)["snowpipe:exposure"] for p in render_dir.glob("*.[0-9][0-9][0-9][0-9].png")
                 if "_snowmatte" not in p.name}
    assert len(exposures) == 1, "one exposure for every frame of the shot"


def test12b_a_missing_frame_layer_or_an_empty_selection_is_refused(tmp_path: Path) -> None:
    """A frame whose layer was deleted would render as bare ground (the buildup would flicker),
    and --frames outside the shot would render nothing yet rewrite render.json: both are bad
    input naming the frame or range, and leave the render folder as it was."""
    out = publish_fixture(tmp_path / "holes", clips=True)
    settings = RenderSettings(resolution=(32, 32), spp=1, turntable_frames=2)
    render_shot(out, settings, META, frames=(1, 1))
    before = {p.name: p.read_bytes() for p in (out / "render").iterdir()}
    with pytest.raises(RenderInputError, match=r"--frames 50-60 selects no frame; this shot renders frames 1-"):
        render_shot(out, settings.replace(resolution=(16, 16)), META, frames=(50, 60))
    (out / "clips" / "snow.0002.usda").unlink()
    with pytest.raises(RenderInputError, match=r"frame 2: missing layer .*snow\.0002\.usda"):
        render_shot(out, settings, META)
    assert {p.name: p.read_bytes() for p in (out / "render").iterdir()} == before
    render_shot(out, settings, META, frames=(1, 1))  # frames whose layers are there still render


def test13_zup_centimetre_instanced_clips_render(tmp_path: Path) -> None:
    mpu = 0.01
    out = publish_fixture(tmp_path / "cm", up_axis="Z", meters_per_unit=mpu, clips=True, instanced=True)
    settings = SMALL.replace(turntable_frames=1)
    render_shot(out, settings, META, frames=(3, 3))
    stage = usdscene.open_published(out)
    geometry = ShotGeometry(stage, usdscene.stage_info(stage))
    pose = camera_for(FrameJob("buildup", 3, 3), settings, geometry, geometry.bound())
    image = _pixels(out / "render" / "buildup.0003.exr")
    snow = _window(image, camera.project(pose, _to_stage((0, 0, BOX_SIZE_M + SNOW_DEPTH_M), "Z", mpu), 48, 48))
    ground = _window(image, camera.project(pose, _to_stage((3.0, -0.5, 0.0), "Z", mpu), 48, 48))
    assert snow > 1.3 * ground > 0.0


def test14_llvm_updates_the_scene_in_place(tmp_path: Path) -> None:
    if backend.find_libllvm() is None:
        pytest.skip("no libLLVM >= 16 on this machine: llvm_ad_rgb unavailable")
    from render.mitsuba_scene import SceneRenderer

    out = publish_fixture(tmp_path / "reuse")
    stage = usdscene.open_published(out)
    info = usdscene.stage_info(stage)
    settings = RenderSettings(resolution=(16, 16), spp=1, variant="llvm_ad_rgb")
    renderer = SceneRenderer(settings, info.up_axis)
    geometry = ShotGeometry(stage, info)
    bound = geometry.bound()
    for frame in info.sim_frames:  # the snow goes from empty to 12 triangles
        renderer.update(geometry.meshes(frame), camera_for(FrameJob("buildup", frame, frame), settings, geometry, bound))
        renderer.render(0)
    assert renderer.rebuilds == 1


def test15_scalar_variant_renders_changing_topology(tmp_path: Path) -> None:
    out = publish_fixture(tmp_path / "scalar")
    settings = RenderSettings(resolution=(24, 24), spp=2, turntable_frames=1, variant="scalar_rgb")
    result = render_shot(out, settings, META)
    assert result.variant == "scalar_rgb"
    assert all(_pixels(p).mean() > 0.05 for p in result.rendered)
    backend.activate("auto")  # leave the process on the default variant for other tests


def test16_usd_camera_prim(rendered: tuple[Path, object], tmp_path: Path) -> None:
    from pxr import Gf, Usd, UsdGeom

    out = tmp_path / "cam"
    shutil.copytree(rendered[0], out, ignore=shutil.ignore_patterns("render"))
    stage = Usd.Stage.Open(str(out / "shot_snow.usda"))
    cam = UsdGeom.Camera.Define(stage, "/Cam")
    cam.AddTranslateOp().Set(Gf.Vec3d(0, 2, 12))  # looking down -Z at the box
    stage.GetRootLayer().Save()
    result = render_shot(out, SMALL.replace(camera="/Cam"), META, frames=(3, 3))
    assert _pixels(out / "render" / "buildup.0003.exr").mean() > 0.05 and result.rendered
    center = _pixels(out / "render" / "buildup.0003.exr")[20:28, 20:28].mean()
    sky = _pixels(out / "render" / "buildup.0003.exr")[0:4, 0:4].mean()
    assert center != pytest.approx(sky, abs=0.02), "the box sits in the middle of the frame"


def _write_shot_toml(tmp_path: Path) -> Path:
    shot = tmp_path / "cli_shot"
    shot.mkdir()
    (shot / "scene.usda").write_text("#usda 1.0\n")
    (shot / "shot.toml").write_text(
        '[shot]\nname = "cli_shot"\nscene = "scene.usda"\nframes = [1, 3]\n\n'
        "[render]\nresolution = [32, 32]\nspp = 2\nturntable_frames = 2\n")
    return shot


def test17_cli_in_process_and_subprocess(tmp_path: Path) -> None:
    from snowpipe.cli import render as render_cli

    shot = _write_shot_toml(tmp_path)
    out = publish_fixture(tmp_path / "published")
    assert render_cli.main([str(shot), "--out", str(out), "--frames", "1-1", "--threads", "2", "-q"]) == 0
    assert (out / "render" / "buildup.0001.exr").is_file() and (out / "render" / "turntable.0001.exr").is_file()
    # The headers carry the settings the folder was simulated with (its stats.json), not those of
    # the shot.toml read now (name cli_shot, temperature_c the default -5).
    meta = oiio.ImageInput.open(str(out / "render" / "buildup.0001.exr"))
    assert meta.spec().getattribute("snowpipe:shot") == "published"
    assert meta.spec().getattribute("snowpipe:temperature_c") == pytest.approx(FIXTURE_TEMPERATURE_C)
    meta.close()
    assert render_cli.main([str(shot), "--out", str(tmp_path / "nothing_here"), "-q"]) == 2
    proc = subprocess.run([sys.executable, "-m", "snowpipe.cli", "render", str(shot), "--out", str(out),
                           "--res", "24", "--spp", "1", "--turntable", "1", "-q"],
                          cwd=REPO, capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    assert (out / "render" / "buildup.mp4").is_file()
    bad = subprocess.run([sys.executable, "-m", "snowpipe.cli", "render", str(shot), "--frames", "5-2"],
                         cwd=REPO, capture_output=True, text=True)
    assert bad.returncode == 2 and "--frames" in bad.stderr


def test18_each_frame_writes_a_snow_matte(rendered: tuple[Path, object]) -> None:
    """The matte is the snow's coverage of each pixel: 1 on the slab, 0 on the bare ground and
    everywhere before snow lands, fractional along edges; the PNG holds the same values."""
    out, _ = rendered
    render_dir = out / "render"
    stage = usdscene.open_published(out)
    geometry = ShotGeometry(stage, usdscene.stage_info(stage))
    pose = camera_for(FrameJob("buildup", 3, 3), SMALL, geometry, geometry.bound())
    beauty, matte = images.read_exr(render_dir / "buildup.0003.exr")
    assert matte is not None and matte.shape == beauty.shape[:2]
    assert images.MATTE_CHANNEL in oiio.ImageBuf(str(render_dir / "buildup.0003.exr")).spec().channelnames
    snow_px = camera.project(pose, _to_stage((0.0, 0.0, BOX_SIZE_M + SNOW_DEPTH_M), "Y", 1.0), *SMALL.resolution)
    ground_px = camera.project(pose, _to_stage((3.0, -0.5, 0.0), "Y", 1.0), *SMALL.resolution)
    col, row = int(snow_px[0]), int(snow_px[1])
    assert matte[row - 1:row + 2, col - 1:col + 2].max() > 0.99  # a small slab at 48 px: near its edge
    assert matte[int(ground_px[1]), int(ground_px[0])] == 0.0
    assert 0.0 <= matte.min() and matte.max() <= 1.0
    assert ((matte > 0.02) & (matte < 0.98)).any(), "antialiased along the outline"
    png = images.read_uint8(render_dir / "buildup_snowmatte.0003.png")[..., 0]
    assert np.abs(png.astype(float) - matte * 255.0).max() <= 1.0
    assert images.read_exr(render_dir / "buildup.0001.exr")[1].max() == 0.0, "no snow on the first frame"


def test19_movies_carry_a_burn_in_with_shot_and_frame(rendered: tuple[Path, object]) -> None:
    out, _ = rendered
    movie = out / "render" / "buildup.mp4"
    w, h = SMALL.resolution
    raw = subprocess.run(["ffmpeg", "-v", "error", "-i", str(movie), "-f", "rawvideo", "-pix_fmt", "rgb24", "-"],
                         capture_output=True, check=True).stdout
    frames = np.frombuffer(raw, np.uint8).reshape(-1, h, w, 3).astype(int)
    clean = tonemap.to_display(images.read_exr(out / "render" / "buildup.0001.exr")[0],
                               float(images.read_metadata(out / "render" / "buildup.0001.png")["snowpipe:exposure"]))
    band = slice(0, 14)  # size 10 text in an 18-pixel band along the top
    assert frames[0][band].mean() < 0.8 * clean[band].mean(), "the burn-in band darkens the picture"
    assert (frames[0][band].max(axis=2) > 200).any(), "white text in the band"
    # Sim frame 1 is held 32 movie frames, then frame 2: the frame number changes, the image above not much.
    right = (band, slice(w // 2, w))
    assert np.abs(frames[0][right] - frames[31][right]).mean() < np.abs(frames[0][right] - frames[32][right]).mean()


def test20_a_new_exposure_makes_the_pngs_stale(rendered: tuple[Path, object]) -> None:
    out, _ = rendered
    render_dir = out / "render"
    exposure = display.exposure_of(render_dir, json.loads((render_dir / "render.json").read_text()))
    assert exposure is not None
    exr, png = render_dir / "turntable.0001.exr", render_dir / "turntable.0001.png"
    assert not display.display_png_stale(exr, png, exposure)
    other = tonemap.Exposure(exposure.factor * 1.5, exposure.metered_luminance / 1.5, "test")
    assert display.display_png_stale(exr, png, other)


def test21_frames_of_two_resolutions_make_no_movie(tmp_path: Path) -> None:
    """A render folder whose frames were rendered at two --res values cannot be one movie: that
    is bad input (dailies exits 2 on it), named by the odd frame's file and both sizes (not by a
    0-based place in the movie), and no half-written movie is left."""
    from render.movie import make_movie

    images.write_exr(tmp_path / "buildup.0001.exr", np.full((32, 32, 3), 0.2, np.float32), {})
    images.write_exr(tmp_path / "buildup.0002.exr", np.full((16, 16, 3), 0.2, np.float32), {})
    exposure = tonemap.Exposure(factor=1.0, metered_luminance=0.2, source="test")
    with pytest.raises(RenderInputError, match=r"buildup\.0002\.exr: 16x16, but buildup\.mp4 is 32x32 "
                                               r"\(the size of buildup\.0001\.exr\); render every frame"):
        display.write_movie(tmp_path, "buildup", [1, 2], exposure, "shot", 24.0, tmp_path / "buildup.mp4")
    frames = [np.zeros((32, 32, 3), np.uint8), np.zeros((16, 16, 3), np.uint8)]
    with pytest.raises(RenderInputError, match=r"frame 2 of the movie \(counting from 1\) is 16x16"):
        make_movie(frames, 24.0, tmp_path / "mixed.mp4")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["buildup.0001.exr", "buildup.0002.exr"]


def test22_a_shorter_turntable_leaves_no_frames_of_the_longer_one(rendered: tuple[Path, object],
                                                                    tmp_path: Path) -> None:
    """turntable.0003/0004 of a 4-frame turntable show angles a 2-frame one does not have; left in
    the folder, a reader listing it (a compositor's read node, rsync to review) takes them for this
    render. The buildup frames and the user's own files stay."""
    out, _ = rendered
    again = tmp_path / "again"
    shutil.copytree(out, again)
    (again / "render" / "notes.txt").write_text("mine\n")
    shorter = render_shot(again, SMALL, META, turntable=2)
    names = {p.name for p in (again / "render").iterdir()}
    for n in (3, 4):
        for name in (f"turntable.{n:04d}.exr", f"turntable.{n:04d}.png", f"turntable.{n:04d}.json",
                     f"turntable_snowmatte.{n:04d}.png"):
            assert name not in names, name
    assert {f"turntable.{n:04d}.exr" for n in (1, 2)} | {f"buildup.{n:04d}.exr" for n in (1, 2, 3)} <= names
    assert "notes.txt" in names and len(shorter.movies) == 2


def test23_a_png_from_memory_equals_one_from_its_exr(tmp_path: Path) -> None:
    """A chunked or resumed render tone-maps some PNGs from the EXR on disk (half floats) and
    others from the frame in memory (float32); they differed by one 8-bit level. The same frame
    gives the same PNG bytes either way."""
    linear = np.random.default_rng(3).gamma(2.0, 0.2, size=(32, 48, 3)).astype(np.float32)
    exr = tmp_path / "frame.exr"
    images.write_exr(exr, linear, {})
    exposure = tonemap.Exposure(factor=1.7, metered_luminance=0.3, source="test")
    display.write_display_png(exr, tmp_path / "memory.png", exposure, linear)
    display.write_display_png(exr, tmp_path / "disk.png", exposure)
    assert (tmp_path / "memory.png").read_bytes() == (tmp_path / "disk.png").read_bytes()
