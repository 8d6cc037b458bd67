"""Seconds per turntable frame: the snowpipe render pipeline against a bare Mitsuba script.

    .venv/bin/python bench/render.py [OUT_DIR] [--frames N] [--res 512] [--spp 64] [--repeat R]

OUT_DIR is a published shot (default out/fig10_bunny; ``--fixture`` uses a small built-in
one). For each variant (llvm_ad_rgb and scalar_rgb) it renders N turntable frames through
``render.pipeline.render_shot`` (into a scratch copy, so nothing is skipped or overwritten):
beauty, snow matte pass, EXR with the matte, matte PNG and tone-mapped PNG; and the same
meshes through a minimal Mitsuba script that writes one EXR per frame. Frame 1
of each run holds JIT compilation and scene loading, so the table reports the steady-state
fastest of frames 2..N (other jobs on a
shared machine only ever add time) and the pipeline-over-bare overhead ratio (target <= 1.3x).
"""
from __future__ import annotations

import argparse
import atexit
import json
import shutil
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from render import backend, camera, display, tonemap, usdscene  # noqa: E402
from render.pipeline import SNOW_ALBEDO, ShotGeometry, camera_for, FrameJob, render_shot  # noqa: E402
from render.settings import RenderSettings  # noqa: E402
from snowpipe.publish.layout import shot_layer_path  # noqa: E402

TARGET_RATIO = 1.3


def _scratch_copy(out_dir: Path, dest: Path) -> Path:
    """The published USD only: no renders (they would be skipped), no VDBs (not needed).

    The copy goes beside ``out_dir``, at the same depth, because shot_snow.usda sublayers the
    input scene by a relative path; ``dest`` only names it.
    """
    sibling = Path(tempfile.mkdtemp(prefix=f".{out_dir.name}-bench-{dest.name}-", dir=out_dir.parent))
    shutil.rmtree(sibling)
    shutil.copytree(out_dir, sibling, ignore=shutil.ignore_patterns("render", "*.vdb", "depth"))
    atexit.register(shutil.rmtree, sibling, True)
    return sibling


def pipeline_seconds(out_dir: Path, settings: RenderSettings, frames: int, threads: int | None) -> list[float]:
    """Per turntable frame: render, snow matte, EXR and matte PNG (the sidecar's seconds), plus
    the tone-mapped PNG. A call whose range misses the shot's last frame (the exposure meter)
    leaves the PNGs to later, so they are timed here with the analytic exposure."""
    info = usdscene.stage_info(usdscene.open_published(out_dir))
    render_shot(out_dir, settings, {}, frames=(info.first_frame, info.first_frame + frames - 1),
                turntable=frames, threads=threads)
    render_dir = out_dir / "render"
    stems = [f"turntable.{info.first_frame + i:04d}" for i in range(frames)]
    exposure = tonemap.shot_exposure(None, "bench", settings.pixel_fields())
    seconds = []
    for stem in stems:
        started = time.perf_counter()
        display.write_display_png(render_dir / f"{stem}.exr", render_dir / f"{stem}.png", exposure)
        png_s = time.perf_counter() - started
        seconds.append(json.loads((render_dir / f"{stem}.json").read_text())["seconds"] + png_s)
    return seconds


def bare_seconds(out_dir: Path, settings: RenderSettings, frames: int, threads: int | None,
                 scratch: Path) -> list[float]:
    """What a TD would write by hand: meshes in, a sun and sky, orbit, mi.render, write EXR."""
    mi, _ = backend.activate(settings.variant, threads)
    stage = usdscene.open_published(out_dir)
    info = usdscene.stage_info(stage)
    geometry = ShotGeometry(stage, info)
    bound = geometry.bound()
    meshes = usdscene.gather_scene(stage, info.last_frame)
    snow = usdscene.gather_snow(stage, info.last_frame, SNOW_ALBEDO)
    scene: dict = {"type": "scene", "integrator": {"type": "path", "max_depth": 6},
                   "sun": {"type": "directional", "irradiance": settings.sun_irradiance, "direction": [
                       float(-v) for v in camera.direction(info.up_axis, settings.sun_elevation_deg,
                                                           settings.sun_azimuth_deg)]},
                   "sky": {"type": "constant", "radiance": settings.sky_radiance}}
    for i, mesh in enumerate(meshes + ([] if snow.is_empty else [snow])):
        props = mi.Properties()
        props["bsdf"] = mi.load_dict({"type": "twosided", "material": {
            "type": "diffuse", "reflectance": {"type": "rgb", "value": list(mesh.color)}}})
        smooth = mesh is snow or mesh.normals is not None
        shape = mi.Mesh(f"m{i}", len(mesh.points), len(mesh.faces), props, smooth, False)
        params = mi.traverse(shape)
        params["vertex_positions"] = type(params["vertex_positions"])(mesh.points.reshape(-1))
        params["faces"] = type(params["faces"])(mesh.faces.reshape(-1))
        if mesh.normals is not None:
            params["vertex_normals"] = type(params["vertex_normals"])(mesh.normals.reshape(-1))
        params.update()
        scene[f"m{i}"] = shape
    w, h = settings.resolution
    seconds = []
    for index in range(frames):
        started = time.perf_counter()
        pose = camera_for(FrameJob("turntable", index, info.last_frame, camera.turntable_angle(index, frames)),
                          settings, geometry, bound)
        scene["sensor"] = {"type": "perspective", "fov": pose.fov_x_deg, "fov_axis": "x",
                           "near_clip": pose.near, "far_clip": pose.far,
                           "to_world": mi.ScalarTransform4f().look_at(
                               origin=pose.origin.tolist(), target=pose.target.tolist(), up=pose.up.tolist()),
                           "film": {"type": "hdrfilm", "width": w, "height": h},
                           "sampler": {"type": "independent", "sample_count": settings.spp}}
        if index == 0:
            loaded = mi.load_dict(scene)
        else:
            params = mi.traverse(loaded)
            params["sensor.to_world"] = scene["sensor"]["to_world"]
            params.update()
        image = mi.render(loaded, spp=settings.spp, seed=index)
        mi.util.write_bitmap(str(scratch / f"bare.{index:04d}.exr"), image, write_async=False)
        seconds.append(time.perf_counter() - started)
    return seconds


def _steady(seconds: list[float]) -> float:
    # The fastest steady-state frame (frame 1 of each run is already dropped): on a shared
    # machine, other jobs only ever add time.
    return min(seconds)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("out_dir", nargs="?", type=Path, default=REPO / "out" / "fig10_bunny")
    parser.add_argument("--fixture", action="store_true", help="bench the small built-in shot instead")
    parser.add_argument("--frames", type=int, default=3, help="turntable frames per run (>= 2)")
    parser.add_argument("--res", type=int, default=512)
    parser.add_argument("--spp", type=int, default=64)
    parser.add_argument("--threads", type=int, default=None)
    parser.add_argument("--variants", nargs="+", default=["llvm_ad_rgb", "scalar_rgb"])
    parser.add_argument("--repeat", type=int, default=1,
                        help="alternate pipeline and bare runs this many times (a shared machine's load "
                             "then falls on both alike); the fastest steady frame of all counts")
    args = parser.parse_args(argv)
    if args.frames < 2:
        parser.error("--frames must be >= 2: frame 1 of a run holds JIT compilation and scene loading")
    with tempfile.TemporaryDirectory(prefix="snowpipe-bench-") as tmp:
        scratch = Path(tmp)
        if args.fixture:
            sys.path.insert(0, str(REPO / "tests"))  # a test helper, not part of the product
            from published_fixture import publish_fixture

            source = publish_fixture(scratch / "fixture")
        else:
            source = args.out_dir
        if not shot_layer_path(source).is_file():
            print(f"bench/render.py: error: {shot_layer_path(source)} not found "
                  "[hint: run 'snowpipe sim' for that shot, or pass --fixture]", file=sys.stderr)
            return 2
        rows = []
        for variant in args.variants:
            settings = RenderSettings(resolution=(args.res, args.res), spp=args.spp, variant=variant)
            ours, bare = [], []
            try:
                for run in range(max(1, args.repeat)):
                    ours += pipeline_seconds(_scratch_copy(source, scratch / f"run_{variant}_{run}"), settings,
                                             args.frames, args.threads)[1:]
                    bare += bare_seconds(source, settings, args.frames, args.threads, scratch)[1:]
            except backend.BackendError as exc:
                rows.append((variant, float("nan"), float("nan"), float("nan"), f"skipped: {exc}"))
                continue
            ratio = _steady(ours) / _steady(bare)
            verdict = "ok" if ratio <= TARGET_RATIO else f"over {TARGET_RATIO}x"
            rows.append((variant, _steady(ours), _steady(bare), ratio, verdict))
    print(f"turntable frames at {args.res}x{args.res}, {args.spp} spp, {args.frames} frames per run, "
          f"{max(1, args.repeat)} runs each (fastest of frames 2..N), shot {source if not args.fixture else 'fixture'}")
    print(f"{'variant':<14}{'pipeline s/frame':>18}{'bare s/frame':>14}{'overhead':>10}  note")
    for variant, ours_s, bare_s, ratio, note in rows:
        print(f"{variant:<14}{ours_s:>18.3f}{bare_s:>14.3f}{ratio:>9.2f}x  {note}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
