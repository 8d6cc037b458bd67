"""Renderer tests on what a render takes as input: the layers it fingerprints, the scene
camera's gate, partial renders beside frames of another size, and the contact sheet's rows.

Tiny images (16 to 48 pixels, 1 spp) on the hand-built shots of ``published_fixture``.
"""
from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import OpenImageIO as oiio
import pytest
from pxr import Gf, Sdf, Usd, UsdGeom

from render import images, usdscene
from render.errors import RenderInputError
from render.pipeline import image_settings, render_shot
from render.settings import RenderSettings
from published_fixture import publish_fixture
from test_render import META, _pixels, _write_shot_toml

TINY = RenderSettings(resolution=(16, 16), spp=1, turntable_frames=1, seed=3)


def _add_camera(layer_path: Path, translate: tuple[float, float, float],
                aperture: tuple[float, float] | None = None) -> None:
    """/World/Cam in ``layer_path``, looking down -Z from ``translate`` (the fixture's box is at
    the origin); ``aperture`` (horizontal, vertical, in mm) when given."""
    stage = Usd.Stage.Open(str(layer_path))
    cam = UsdGeom.Camera.Define(stage, "/World/Cam")
    cam.AddTranslateOp().Set(Gf.Vec3d(*translate))
    if aperture is not None:
        cam.CreateHorizontalApertureAttr(aperture[0])
        cam.CreateVerticalApertureAttr(aperture[1])
    stage.GetRootLayer().Save()


def _move_camera(layer_path: Path, translate: tuple[float, float, float]) -> None:
    stage = Usd.Stage.Open(str(layer_path))
    op = UsdGeom.Xformable(stage.GetPrimAtPath("/World/Cam")).GetOrderedXformOps()[0]
    op.Set(Gf.Vec3d(*translate))
    stage.GetRootLayer().Save()


def _files(render_dir: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in render_dir.iterdir()}


def test01_an_edited_scene_outside_out_re_renders_and_a_copy_of_out_does_not(tmp_path: Path) -> None:
    """The shot layer sublayers a scene that lives outside OUT. Moving its camera changes the
    picture, so the frame re-renders; a plain ``cp -r`` of OUT (new mtimes, same bytes) does not."""
    out = publish_fixture(tmp_path / "shots" / "a")
    scene = tmp_path / "scenes" / "scene.usda"
    scene.parent.mkdir()
    shutil.move(out / "scene.usda", scene)
    shot_layer = Sdf.Layer.FindOrOpen(str(out / "shot_snow.usda"))
    shot_layer.subLayerPaths = ["./snow.usda", "../../scenes/scene.usda"]
    shot_layer.Save()
    _add_camera(scene, (0.0, 2.0, 12.0))
    settings = TINY.replace(camera="/World/Cam")
    first = render_shot(out, settings, META, frames=(3, 3))
    assert [p.name for p in first.rendered] == ["buildup.0003.exr"]
    before = _pixels(out / "render" / "buildup.0003.exr")
    assert render_shot(out, settings, META, frames=(3, 3)).rendered == [], "nothing changed yet"

    _move_camera(scene, (2.5, 2.0, 12.0))
    moved = render_shot(out, settings, META, frames=(3, 3))
    assert [p.name for p in moved.rendered] == ["buildup.0003.exr"], "the moved camera re-renders"
    assert not np.array_equal(before, _pixels(out / "render" / "buildup.0003.exr"))

    copy = tmp_path / "shots" / "b"
    shutil.copytree(out, copy, copy_function=shutil.copy)  # as `cp -r`: every mtime is new
    again = render_shot(copy, settings, META, frames=(3, 3))
    assert again.rendered == [] and [p.name for p in again.skipped] == ["buildup.0003.exr"]


def test02_a_scene_camera_renders_its_film_gate(tmp_path: Path) -> None:
    """A 36x24 mm gate gives a 3:2 image: the width from render.resolution, the height from the
    gate, rounded to an even number (yuv420p); render.json records the size rendered."""
    out = publish_fixture(tmp_path / "gate")
    _add_camera(out / "shot_snow.usda", (0.0, 2.0, 12.0), aperture=(36.0, 24.0))
    settings = TINY.replace(resolution=(48, 48), camera="/World/Cam")
    render_shot(out, settings, META, frames=(3, 3))
    assert images.image_size(out / "render" / "buildup.0003.exr") == (48, 32)
    assert images.read_uint8(out / "render" / "buildup_snowmatte.0003.png").shape[:2] == (32, 48)
    manifest = json.loads((out / "render" / "render.json").read_text())
    assert manifest["settings"]["resolution"] == [48, 32]
    stage = usdscene.open_published(out)
    info = usdscene.stage_info(stage)
    assert image_settings(settings.replace(resolution=(50, 50)), stage, info).resolution == (50, 34)
    assert image_settings(TINY.replace(resolution=(50, 50)), stage, info).resolution == (50, 50), \
        "the automatic camera keeps render.resolution"


def test03_a_partial_render_at_another_size_is_refused(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    """``--frames 2-2 --res 48`` over a 32 px render would leave two sizes side by side (and a
    render.json describing only some): refused with one line naming a frame it would leave, the
    folder untouched. Rendering every frame at the new size is the way through."""
    from snowpipe.cli import render as render_cli

    out = publish_fixture(tmp_path / "sizes")
    settings = TINY.replace(resolution=(32, 32), turntable_frames=2)
    render_shot(out, settings, META)
    before = _files(out / "render")
    with pytest.raises(RenderInputError, match=r"turntable\.0001\.exr: rendered at 32x32, but --frames 2-2 "
                                               r"would render 48x48 beside it; render every frame"):
        render_shot(out, settings.replace(resolution=(48, 48)), META, frames=(2, 2))
    shot = _write_shot_toml(tmp_path)  # [render] resolution 32, turntable_frames 2
    capsys.readouterr()
    assert render_cli.main([str(shot), "--out", str(out), "--frames", "2-2", "--res", "48", "-q"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "turntable.0001.exr" in err[0] and "another --out" in err[0]
    assert _files(out / "render") == before

    whole = render_shot(out, settings.replace(resolution=(48, 48)), META)
    assert len(whole.rendered) == 5 and len(whole.movies) == 2
    assert {images.image_size(p) for p in (out / "render").glob("*.[0-9][0-9][0-9][0-9].exr")} == {(48, 48)}
    assert json.loads((out / "render" / "render.json").read_text())["settings"]["resolution"] == [48, 48]


def test04_each_contact_sheet_row_holds_one_sequence(tmp_path: Path) -> None:
    """Two turntable tiles leave the rest of their row empty rather than putting buildup frames
    there: the turntable row, then the buildup row (three sim frames, so three columns)."""
    out = publish_fixture(tmp_path / "sheet")
    result = render_shot(out, TINY.replace(turntable_frames=2), META)
    sheet = oiio.ImageBuf(str(result.contact_sheet)).get_pixels(oiio.UINT8)
    cell_w = images.TILE_WIDTH
    cell_h = cell_w + images.LABEL_HEIGHT  # square frames
    assert sheet.shape[:2] == (2 * cell_h, 3 * cell_w)
    cells = [[sheet[r * cell_h:(r + 1) * cell_h, c * cell_w:(c + 1) * cell_w] for c in range(3)] for r in range(2)]
    assert [bool(cell.any()) for cell in cells[0]] == [True, True, False], "the turntable row"
    assert [bool(cell.any()) for cell in cells[1]] == [True, True, True], "the buildup row"
