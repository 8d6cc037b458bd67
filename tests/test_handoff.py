"""``snowpipe handoff``: the snow as a variant and payload of an asset (issue 14).

Real sims (the demo scene at a coarse grid, three frames) run on three assets that hold the
same demo set: as it is (Y-up, metres), under a default prim that is translated and rotated,
and converted to a Z-up centimetre stage. "Lines up" means: the handoff stage's snow mesh,
in world space, converted to metres Z-up, equals the sim's own published snow (which the sim
stage shows on its scene) converted the same way, point for point, within 1e-5 m: about 20
float32 roundings at the set's 2 m size (points are float32; transforms are double).
"""
from __future__ import annotations

import hashlib
import json
import logging
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from pxr import Sdf, Usd, UsdGeom, UsdUtils, UsdVol

from snowpipe.cli.handoff import main as handoff_main
from snowpipe.config import load_shot
from snowpipe.exceptions import OutputError, SceneError
from snowpipe.handoff import OFF_VARIANT, write_handoff
from snowpipe.plumbing.lock import PUBLISHING_MARK
from snowpipe.publish.layout import STATS_NAME
from snowpipe.simulate import run_simulation
from snowpipe.validate import usd_validation

REPO = Path(__file__).resolve().parents[1]
DEMO = REPO / "shots" / "demo"
FRAMES = (1, 2, 3)
TOLERANCE_M = 1e-5

MOVED = """#usda 1.0
(
    defaultPrim = "World"
    metersPerUnit = 1
    upAxis = "Y"
)

def Xform "World" (kind = "assembly")
{
    double3 xformOp:translate = (1.5, 0.2, -0.7)
    float3 xformOp:rotateXYZ = (10, 35, 0)
    uniform token[] xformOpOrder = ["xformOp:translate", "xformOp:rotateXYZ"]

    def "Set" (references = @./scene.usda@) {}
}
"""

# The demo set (Y-up metres) made Z-up centimetres: rotateX 90 takes (x, y, z) to (x, -z, y).
ZUP_CM = """#usda 1.0
(
    defaultPrim = "World"
    metersPerUnit = 0.01
    upAxis = "Z"
)

def Xform "World" (kind = "assembly")
{
    def "Set" (references = @./scene.usda@)
    {
        float3 xformOp:rotateXYZ = (90, 0, 0)
        float3 xformOp:scale = (100, 100, 100)
        uniform token[] xformOpOrder = ["xformOp:rotateXYZ", "xformOp:scale"]
    }
}
"""


def sim_onto(scene: Path, out: Path) -> Path:
    cfg = load_shot(DEMO, [f"shot.scene='{scene}'", "grid.resolution=24", "shot.frames=[1,3]"])
    run_simulation(cfg, out_dir=out, threads=2)
    return out


@pytest.fixture(scope="module")
def project(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """project/assets/{scene,moved,zup_cm}.usda and project/out/{demo,moved,zup_cm}."""
    root = tmp_path_factory.mktemp("project")
    assets = root / "assets"
    assets.mkdir()
    shutil.copy(DEMO / "scene.usda", assets / "scene.usda")
    (assets / "moved.usda").write_text(MOVED)
    (assets / "zup_cm.usda").write_text(ZUP_CM)
    for name in ("scene", "moved", "zup_cm"):
        sim_onto(assets / f"{name}.usda", root / "out" / name)
    return root


def to_metres_z_up(points: np.ndarray, up_axis: str, meters_per_unit: float) -> np.ndarray:
    p = np.asarray(points, dtype=np.float64) * meters_per_unit
    return np.stack([p[:, 0], -p[:, 2], p[:, 1]], axis=1) if up_axis == "Y" else p


def world_points_m(stage: Usd.Stage, mesh_path: str, frame: float) -> np.ndarray:
    mesh = UsdGeom.Mesh(stage.GetPrimAtPath(mesh_path))
    assert mesh, f"no mesh at {mesh_path}"
    time = Usd.TimeCode(frame)
    local = np.asarray(mesh.GetPointsAttr().Get(time), dtype=np.float64).reshape(-1, 3)
    matrix = np.asarray(mesh.ComputeLocalToWorldTransform(time), dtype=np.float64)
    world = local @ matrix[:3, :3] + matrix[3, :3]  # USD matrices act on row vectors
    return to_metres_z_up(world, str(UsdGeom.GetStageUpAxis(stage)), UsdGeom.GetStageMetersPerUnit(stage))


def published_snow_m(out: Path, frame: float) -> np.ndarray:
    """The sim's snow where the sim's own stage shows it on its scene."""
    return world_points_m(Usd.Stage.Open(str(out / "shot_snow.usda")), "/Snow/Mesh", frame)


def assert_lines_up(layer: Path, out: Path, frames: tuple[int, ...] = (3,)) -> None:
    stage = Usd.Stage.Open(str(layer))
    for frame in frames:
        want = published_snow_m(out, frame)
        got = world_points_m(stage, "/World/Snow/Mesh", frame)
        assert got.shape == want.shape and len(want) > 0, frame
        assert np.abs(got - want).max() < TOLERANCE_M, f"frame {frame}: off by {np.abs(got - want).max():.3g} m"


def sha(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def test01_the_variant_switches_the_snow_on_and_off(project: Path, tmp_path: Path) -> None:
    asset = project / "assets" / "scene.usda"
    before = sha(asset)
    result = write_handoff(project / "out" / "scene", asset, tmp_path / "demo_snow.usda")
    assert sha(asset) == before, "handoff never edits the asset"
    assert (result.variant, result.frame, result.snow_prim) == ("demo", 3, Sdf.Path("/World/Snow"))
    stage = Usd.Stage.Open(str(result.layer))
    variants = stage.GetPrimAtPath("/World").GetVariantSet("snow")
    assert sorted(variants.GetVariantNames()) == ["demo", OFF_VARIANT]
    assert variants.GetVariantSelection() == "demo"
    assert len(UsdGeom.Mesh(stage.GetPrimAtPath("/World/Snow/Mesh")).GetPointsAttr().Get(3)) > 0
    assert (stage.GetStartTimeCode(), stage.GetEndTimeCode()) == (1, 12), "the asset's own range stays"
    assert stage.GetPrimAtPath("/World/bench"), "the asset is composed too"
    variants.SetVariantSelection(OFF_VARIANT)
    assert not stage.GetPrimAtPath("/World/Snow")
    assert stage.GetPrimAtPath("/World/bench")
    variants.SetVariantSelection("demo")
    assert stage.GetPrimAtPath("/World/Snow/Mesh")


def test02_the_payload_loads_only_on_request(project: Path, tmp_path: Path) -> None:
    layer = write_handoff(project / "out" / "scene", project / "assets" / "scene.usda", tmp_path / "s.usda").layer
    stage = Usd.Stage.Open(str(layer), Usd.Stage.LoadNone)
    snow = stage.GetPrimAtPath("/World/Snow")
    assert snow and snow.HasPayload() and not snow.IsLoaded()
    assert not stage.GetPrimAtPath("/World/Snow/Mesh") and not stage.GetPrimAtPath("/World/Snow/Volume")
    stage.Load("/World/Snow")
    assert snow.IsLoaded()
    assert len(UsdGeom.Mesh(stage.GetPrimAtPath("/World/Snow/Mesh")).GetPointsAttr().Get(3)) > 0
    fields = UsdVol.Volume(stage.GetPrimAtPath("/World/Snow/Volume")).GetFieldPaths()
    assert set(fields) == {"snow", "surface"}
    vdb = UsdVol.OpenVDBAsset(stage.GetPrimAtPath(fields["snow"])).GetFilePathAttr().Get(3)
    assert Path(vdb.resolvedPath) == (project / "out" / "scene" / "vdb" / "snow.0003.vdb").resolve()


def test03_a_translated_and_rotated_default_prim_still_lines_up(project: Path, tmp_path: Path) -> None:
    asset = project / "assets" / "moved.usda"
    result = write_handoff(project / "out" / "moved", asset, tmp_path / "moved_snow.usda")
    assert not np.allclose(np.asarray(result.transform), np.eye(4)), "the variant must compensate"
    assert_lines_up(result.layer, project / "out" / "moved")


def test04_moving_out_and_the_layer_together_keeps_every_path_resolving(project: Path, tmp_path: Path) -> None:
    root = tmp_path / "show"
    shutil.copytree(project, root)
    layers = [write_handoff(root / "out" / "scene", root / "assets" / "scene.usda",
                            root / "lighting" / "static.usda").layer,
              write_handoff(root / "out" / "scene", root / "assets" / "scene.usda",
                            root / "lighting" / "animated.usda", animated=True).layer]
    moved = tmp_path / "elsewhere" / "show"
    moved.parent.mkdir()
    shutil.move(root, moved)
    for layer in (moved / "lighting" / "static.usda", moved / "lighting" / "animated.usda"):
        assert str(tmp_path) not in layer.read_text(), "no absolute path"
        _layers, assets, unresolved = UsdUtils.ComputeAllDependencies(str(layer))
        assert unresolved == [], unresolved
        assert any(a.endswith("snow.0003.vdb") for a in assets)
        assert_lines_up(layer, moved / "out" / "scene")
    assert [p.name for p in layers] == ["static.usda", "animated.usda"]


def test05_a_zup_centimetre_asset_lines_up(project: Path, tmp_path: Path) -> None:
    asset = project / "assets" / "zup_cm.usda"
    own = write_handoff(project / "out" / "zup_cm", asset, tmp_path / "own.usda")
    stage = Usd.Stage.Open(str(own.layer))
    assert (UsdGeom.GetStageUpAxis(stage), UsdGeom.GetStageMetersPerUnit(stage)) == ("Z", 0.01)
    # The frame's values are time samples, unseen at the default time: an asset without a time
    # range gets the frame's, so a viewer opens where the snow is.
    assert stage.HasAuthoredTimeCodeRange() and (stage.GetStartTimeCode(), stage.GetEndTimeCode()) == (3, 3)
    assert_lines_up(own.layer, project / "out" / "zup_cm")
    # Snow simulated on the Y-up metre set, handed onto the same set converted to Z-up cm.
    converted = write_handoff(project / "out" / "scene", asset, tmp_path / "converted.usda")
    assert_lines_up(converted.layer, project / "out" / "scene")


def test06_animated_handoff_plays_the_buildup(project: Path, tmp_path: Path) -> None:
    result = write_handoff(project / "out" / "moved", project / "assets" / "moved.usda", tmp_path / "a.usda",
                           animated=True, variant="buildup")
    assert result.frame is None and result.payload.endswith("snow.usda")
    stage = Usd.Stage.Open(str(result.layer))
    assert (stage.GetStartTimeCode(), stage.GetEndTimeCode()) == (1, 3)
    assert_lines_up(result.layer, project / "out" / "moved", FRAMES)


def test06b_a_time_offset_puts_the_buildup_on_the_shots_frames(project: Path, tmp_path: Path) -> None:
    """A buildup simulated over frames 1-3 handed to a shot that starts at 1001 (time_offset
    1000, the payload's layer offset): asset frame 1000 + f shows snow frame f, lined up as the
    sim's own stage shows it, and the layer's range and provenance say so. Without --animated
    an offset is refused (one frame's snow holds at every time) and nothing is written."""
    out = project / "out" / "moved"
    result = write_handoff(out, project / "assets" / "moved.usda", tmp_path / "a.usda", animated=True,
                           time_offset=1000.0)
    stage = Usd.Stage.Open(str(result.layer))
    assert (stage.GetStartTimeCode(), stage.GetEndTimeCode()) == (1001, 1003)
    assert stage.GetRootLayer().customLayerData["snowpipe"]["timeOffset"] == 1000.0
    for frame in FRAMES:
        want = published_snow_m(out, frame)
        got = world_points_m(stage, "/World/Snow/Mesh", frame + 1000)
        assert got.shape == want.shape and np.abs(got - want).max() < TOLERANCE_M, frame
    with pytest.raises(OutputError, match=r"--time-offset 1000 needs --animated"):
        write_handoff(out, project / "assets" / "moved.usda", tmp_path / "b.usda", time_offset=1000.0)
    assert not (tmp_path / "b.usda").exists()


@pytest.mark.parametrize("animated", [False, True])
def test07_the_layer_passes_usd_validation(project: Path, tmp_path: Path, animated: bool) -> None:
    layer = write_handoff(project / "out" / "zup_cm", project / "assets" / "zup_cm.usda", tmp_path / "v.usda",
                          animated=animated).layer
    errors, warnings = usd_validation(Usd.Stage.Open(str(layer)), [Usd.TimeCode(f) for f in FRAMES])
    assert errors == [] and warnings == []


def test08_refusals_name_the_problem_and_write_nothing(project: Path, tmp_path: Path) -> None:
    out, asset = project / "out" / "scene", project / "assets" / "scene.usda"
    with pytest.raises(OutputError, match=r"frame 9 is not published .*published: 1-3"):
        write_handoff(out, asset, tmp_path / "a.usda", frame=9)
    before = sha(asset)
    with pytest.raises(OutputError, match="is a layer of the asset"):
        write_handoff(out, asset, asset)
    assert sha(asset) == before
    foreign = tmp_path / "notes.usda"
    foreign.write_text("#usda 1.0\n")
    with pytest.raises(OutputError, match="is not a snowpipe handoff layer"):
        write_handoff(out, asset, foreign)
    assert foreign.read_text() == "#usda 1.0\n"
    no_default = tmp_path / "bare.usda"
    no_default.write_text('#usda 1.0\ndef Xform "World" {}\n')
    with pytest.raises(SceneError, match="has no defaultPrim"):
        write_handoff(out, no_default, tmp_path / "b.usda")
    with pytest.raises(OutputError, match="variant without snow"):
        write_handoff(out, asset, tmp_path / "c.usda", variant=OFF_VARIANT)
    half = tmp_path / "half"
    shutil.copytree(out, half)
    (half / PUBLISHING_MARK).write_text((tmp_path / "missing").as_posix())
    with pytest.raises(OutputError, match="half published"):
        write_handoff(half, asset, tmp_path / "d.usda")
    assert not any((tmp_path / f"{c}.usda").exists() for c in "abcd")
    first = write_handoff(out, asset, tmp_path / "again.usda", frame=2)
    assert write_handoff(out, asset, first.layer).frame == 3, "a handoff layer may be rewritten"


DRESSED = """#usda 1.0
(
    defaultPrim = "World"
    metersPerUnit = 1
    upAxis = "Y"
)

def Xform "World" (kind = "assembly")
{
    def "Set" (references = @./scene.usda@) {}
    def Cube "Crate"
    {
        double size = 0.5
        double3 xformOp:translate = (4, 0.25, 3)
        uniform token[] xformOpOrder = ["xformOp:translate"]
    }
}
"""


def test08c_an_asset_that_misses_the_simulated_scene_is_refused(project: Path, tmp_path: Path,
                                                                 capsys: pytest.CaptureFixture) -> None:
    """Snow simulated on the set as it stands, handed onto the set moved and turned (moved.usda):
    it would float where the set used to be. Refused, naming both bounds, and nothing written;
    --no-placement-check hands it off anyway. The set dressed with one more prim still spans the
    simulated scene and is handed off, and so is the same set in Z-up centimetres (test05)."""
    out = project / "out" / "scene"
    layer = tmp_path / "moved_snow.usda"
    with pytest.raises(SceneError, match=r"moved\.usda: its geometry spans .* which misses the scene .* was "
                                         r"simulated on, .* by [0-9.]+ m; the snow would not lie on it"):
        write_handoff(out, project / "assets" / "moved.usda", layer)
    assert not layer.exists()
    argv = [str(out), "--asset", str(project / "assets" / "moved.usda"), "--out", str(layer)]
    assert handoff_main(argv) == 2
    assert capsys.readouterr().err.count("\n") == 1 and not layer.exists()
    assert handoff_main([*argv, "--no-placement-check"]) == 0 and layer.is_file()
    (project / "assets" / "dressed.usda").write_text(DRESSED)
    dressed = write_handoff(out, project / "assets" / "dressed.usda", tmp_path / "dressed_snow.usda")
    assert_lines_up(dressed.layer, out)


@pytest.mark.parametrize(("shot", "variant"), [("none", "none_snow"), ("-x", "_-x"), ("fig 10", "fig_10")])
def test08b_a_shot_name_that_is_no_variant_name_still_gets_a_variant(project: Path, tmp_path: Path,
                                                                    shot: str, variant: str) -> None:
    """With no --variant, the variant is the shot's name; a shot called ``none`` (the snow-off
    variant) or ``-x`` (no USD variant name) must not be refused as a bad --variant the user
    never gave."""
    out = tmp_path / "out"
    shutil.copytree(project / "out" / "scene", out)
    stats = json.loads((out / STATS_NAME).read_text())
    (out / STATS_NAME).write_text(json.dumps({**stats, "shot": shot}))
    result = write_handoff(out, project / "assets" / "scene.usda", tmp_path / "snow.usda")
    assert result.variant == variant
    stage = Usd.Stage.Open(str(result.layer))
    names = stage.GetPrimAtPath("/World").GetVariantSet("snow").GetVariantNames()
    assert sorted(names) == sorted([variant, OFF_VARIANT])


def test09_cli_in_process_and_subprocess(project: Path, tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    out, asset = project / "out" / "scene", project / "assets" / "scene.usda"
    layer = tmp_path / "cli.usda"
    argv = [str(out), "--asset", str(asset), "--out", str(layer), "--frame", "2", "--variant", "light",
            "--variant-set", "weather"]
    assert handoff_main(argv) == 0
    assert capsys.readouterr().out.strip() == str(layer)
    stage = Usd.Stage.Open(str(layer))
    assert stage.GetPrimAtPath("/World").GetVariantSet("weather").GetVariantSelection() == "light"
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    run = subprocess.run([sys.executable, "-m", "snowpipe", "handoff", *argv[:5], "--frame", "7"],
                         capture_output=True, text=True, env=env, timeout=120)
    assert run.returncode == 2 and run.stderr.count("\n") == 1 and "frame 7" in run.stderr, run.stderr
    both = subprocess.run([sys.executable, "-m", "snowpipe", "handoff", *argv[:5], "--frame", "2", "--animated"],
                          capture_output=True, text=True, env=env, timeout=120)
    assert both.returncode == 2 and "not allowed with argument" in both.stderr, both.stderr


def test10_an_asset_with_its_own_missing_textures_is_handed_off(project: Path, tmp_path: Path) -> None:
    """A real asset kit often ships without some textures. Those are the asset's, not this
    layer's: the handoff still writes (the snow's own files are what it checks), and the
    asset's many USD warnings reach the log as a few lines and a count, not one line each."""
    from pxr import Sdf, UsdShade

    from snowpipe.plumbing.log import USD_DIAGNOSTICS_SHOWN

    out, original = project / "out" / "scene", project / "assets" / "scene.usda"
    asset = tmp_path / "kit" / "scene.usda"
    asset.parent.mkdir()
    stage = Usd.Stage.Open(str(original))
    stage.GetRootLayer().Export(str(asset))
    stage = Usd.Stage.Open(str(asset))
    for i in range(12):
        shader = UsdShade.Shader.Define(stage, f"/World/Looks/Tex{i}")
        shader.CreateIdAttr("UsdUVTexture")
        shader.CreateInput("file", Sdf.ValueTypeNames.Asset).Set(Sdf.AssetPath(f"./tex/missing_{i}.png"))
    stage.GetRootLayer().Save()
    layer = tmp_path / "handoff.usda"
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    run = subprocess.run([sys.executable, "-m", "snowpipe", "handoff", str(out), "--asset", str(asset), "--out",
                          str(layer), "--frame", "2"], capture_output=True, text=True, env=env, timeout=120)
    assert run.returncode == 0, run.stderr
    assert layer.is_file() and run.stdout.strip() == str(layer)
    usd_lines = [line for line in run.stderr.splitlines() if "USD:" in line]
    assert len(usd_lines) <= USD_DIAGNOSTICS_SHOWN + 1, run.stderr


@pytest.mark.parametrize("verbose", [False, True])
def test10b_the_count_of_usd_warnings_points_to_them(verbose: bool, caplog: pytest.LogCaptureFixture) -> None:
    """Past the first few, USD warnings are counted: the count says -v shows them all, but under
    -v they follow it, and the hint would send the user to the flag already given."""
    from pxr import Tf

    from snowpipe.plumbing.log import USD_DIAGNOSTICS_SHOWN, usd_diagnostics_as_log

    logger = logging.getLogger("snowpipe.test10b")
    with caplog.at_level(logging.DEBUG if verbose else logging.WARNING, logger=logger.name):
        with usd_diagnostics_as_log(logger):
            for i in range(USD_DIAGNOSTICS_SHOWN + 3):
                Tf.Warn(f"texture {i} is missing")
    lines = [r.getMessage() for r in caplog.records]
    count = next(line for line in lines if "3 more warnings like these" in line)
    assert ("with -v" in count) != verbose, count
    assert len(lines) == (USD_DIAGNOSTICS_SHOWN + 4 if verbose else USD_DIAGNOSTICS_SHOWN + 1), lines


def copied_out(project: Path, tmp_path: Path) -> Path:
    """A copy of the demo set's OUT that a test may damage."""
    out = tmp_path / "out"
    shutil.copytree(project / "out" / "scene", out)
    return out


def light_the_bench(layer: Path) -> None:
    """A lighter's edit: an over with a custom attribute, saved into the handoff layer."""
    edit = Sdf.Layer.FindOrOpen(str(layer))
    edit.Reload(True)
    over = Sdf.CreatePrimInLayer(edit, "/World/bench")
    Sdf.AttributeSpec(over, "lighting:exposure", Sdf.ValueTypeNames.Float, declaresCustom=True).default = 2.0
    assert edit.Save()


@pytest.mark.parametrize("suffix", [".usda", ".usdc"])
def test11_a_rerun_keeps_a_lighters_edit_unless_forced(project: Path, tmp_path: Path, suffix: str,
                                                      capsys: pytest.CaptureFixture) -> None:
    out, asset = project / "out" / "moved", project / "assets" / "moved.usda"  # a transform to round-trip
    layer = write_handoff(out, asset, tmp_path / f"h{suffix}", frame=2).layer
    Sdf.Layer.FindOrOpen(str(layer)).Export(str(layer))  # re-saved unchanged: still as snowpipe wrote it
    assert write_handoff(out, asset, layer).frame == 3, "an unedited handoff layer is replaced"
    light_the_bench(layer)
    edited = sha(layer)
    with pytest.raises(OutputError, match=f"{layer.name}: was edited since snowpipe wrote it.*--force"):
        write_handoff(out, asset, layer, frame=2)
    assert sha(layer) == edited
    argv = [str(out), "--asset", str(asset), "--out", str(layer), "--frame", "2"]
    assert handoff_main(argv) == 2 and sha(layer) == edited
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and str(layer) in err and "edited since" in err, err
    assert handoff_main([*argv, "--force"]) == 0
    stage = Usd.Stage.Open(str(layer))
    assert not stage.GetAttributeAtPath("/World/bench.lighting:exposure"), "forced: replaced"
    assert write_handoff(out, asset, layer).frame == 3, "the forced layer is snowpipe's again"


def test11b_a_handoff_layer_without_a_digest_counts_as_edited(project: Path, tmp_path: Path) -> None:
    """An older snowpipe recorded no digest: an edit cannot be ruled out, so only --force replaces it."""
    out, asset = project / "out" / "scene", project / "assets" / "scene.usda"
    layer = write_handoff(out, asset, tmp_path / "old.usda").layer
    old = Sdf.Layer.FindOrOpen(str(layer))
    info = dict(old.customLayerData["snowpipe"])
    del info["digest"]
    old.customLayerData = {"snowpipe": info}
    assert old.Save()
    before = sha(layer)
    with pytest.raises(OutputError, match=r"old.usda: a handoff layer from an older snowpipe.*--force"):
        write_handoff(out, asset, layer)
    assert sha(layer) == before
    assert write_handoff(out, asset, layer, force=True).layer == layer
    assert "digest" in Sdf.Layer.OpenAsAnonymous(str(layer)).customLayerData["snowpipe"]


@pytest.mark.parametrize(("damage", "animated", "vdb_print"), [
    ("empty", False, True), ("garbage", True, True), ("garbage", False, False), ("no snow grid", False, True)])
def test12_a_vdb_that_does_not_read_is_refused(project: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                              damage: str, animated: bool, vdb_print: bool) -> None:
    out = copied_out(project, tmp_path)
    vdb = out / "vdb" / "snow.0002.vdb"
    if damage == "empty":
        vdb.write_bytes(b"")
    elif damage == "garbage":
        vdb.write_bytes(bytes(range(256)) * 16)
    else:
        shutil.copy(next((out / "checkpoint").glob("phi_dynamic.*.vdb")), vdb)  # a "surface" grid only
    if not vdb_print:  # the native core's reader stands in
        monkeypatch.setattr(shutil, "which", lambda _name: None)
    layer = tmp_path / "h.usda"
    expect = "VDB has no grid snow" if damage == "no snow grid" else "not a readable VDB"
    with pytest.raises(OutputError, match=f"{vdb.name}: {expect}"):
        write_handoff(out, project / "assets" / "scene.usda", layer, frame=None if animated else 2,
                      animated=animated)
    assert not layer.exists() and not list(tmp_path.glob("*.usda"))
    assert write_handoff(out, project / "assets" / "scene.usda", layer, frame=3).frame == 3, "frame 3 is fine"


def test13_an_asset_that_already_carries_the_snow_is_refused(project: Path, tmp_path: Path) -> None:
    out = project / "out" / "scene"
    earlier = write_handoff(out, project / "assets" / "scene.usda", tmp_path / "earlier.usda").layer
    for asset in (out / "shot_snow.usda", out / "snow.usda", earlier):
        with pytest.raises(SceneError, match=f"{asset.name}: .*already carries the snow of {out}"):
            write_handoff(out, asset, tmp_path / "twice.usda", variant_set="again", prim_name="Again")
    assert not (tmp_path / "twice.usda").exists()
    # Another OUT's handoff layer is an asset like any other: handoffs stack.
    other = write_handoff(project / "out" / "zup_cm", project / "assets" / "zup_cm.usda", tmp_path / "zup.usda")
    stacked = write_handoff(out, other.layer, tmp_path / "stacked.usda", variant_set="heavy", prim_name="Heavy")
    assert Usd.Stage.Open(str(stacked.layer)).GetPrimAtPath("/World/Heavy/Mesh")
