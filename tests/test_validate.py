"""Tests for snowpipe.validate and the ``snowpipe validate`` verb.

Each test builds a real output folder with publish_frame/assemble (``build_output`` from
tests/test_publish.py), injects one fault the way it happens in production (a lost frame
layer, a hand-edited mesh, a missing or truncated VDB, a moved scene) and checks that the
report names it. VDB checks need a VDB writer (the native core's test helper, or Debian's
vdb_tool); without one those tests are skipped with the reason. The frame VDBs are written
by publish's own ``write_frame_vdb``, so their metadata is what a sim writes.
"""
from __future__ import annotations

import functools
import logging
import os
import random
import shutil
import struct
import subprocess
import sys
from pathlib import Path
from types import SimpleNamespace
from typing import Any, Callable, Iterator, Sequence

import pytest
from pxr import Sdf, Usd, UsdGeom

from snowpipe.cli import main as snowpipe_main
from snowpipe.exceptions import OutputError
from conftest import sphere_level_set
from snowpipe.publish.layout import frame_layer_path, shot_layer_path, snow_layer_path, vdb_path
from snowpipe.publish.stats import read_stats, write_stats
from snowpipe.publish.usd import StageInfo, assemble
from snowpipe.publish.vdb import write_frame_vdb
from snowpipe.validate import validate_output, vdb_grid_names
from test_publish import CM, FRAMES, write_test_vdb
from test_publish import build_output as build_usd_output

REPO_ROOT = Path(__file__).resolve().parents[1]
VOXEL_M = 0.1  # the test sphere's voxel edge, metres (sim frame)


def write_published_vdb(out: Path, frame: int, shot: str = "shot010", voxel_m: float = VOXEL_M) -> None:
    """vdb/snow.NNNN.vdb as a sim of ``shot`` at ``voxel_m`` publishes it (a level-set sphere of
    r 0.5 m), on the fixture's Z-up centimetre stage."""
    cfg = SimpleNamespace(shot=SimpleNamespace(name=shot),
                          snow=SimpleNamespace(temperature_c=-5.0, package_radius_m=0.1),
                          publish=SimpleNamespace(band_voxels=3, surface_band_voxels=2, half_float=False))
    sphere = _sphere(voxel_m)
    write_frame_vdb(out, frame, cfg, SimpleNamespace(up_axis="Z", meters_per_unit=CM), sphere, sphere, voxel_m)


@functools.lru_cache(maxsize=None)
def _sphere(voxel_m: float) -> Any:
    """Scan-converted once per voxel size: the VDB writer copies it, never changes it."""
    return sphere_level_set(0.5, voxel_m)


def build_output(tmp_path: Path, frames: Sequence[int] = FRAMES, with_vdbs: bool = True) -> tuple[Path, StageInfo]:
    """test_publish's output folder, with frame VDBs carrying publish's metadata and the
    stats.json voxel size they were simulated at."""
    out, info = build_usd_output(tmp_path, frames, with_vdbs=False)
    if with_vdbs:
        for frame in frames:
            write_published_vdb(out, frame)
    write_stats(out, {**read_stats(out), "voxel_size_m": VOXEL_M})
    return out, info


def edit_frame_mesh(out: Path, frame: int, edit: Callable[[UsdGeom.Mesh, Usd.TimeCode], None]) -> None:
    """Hand-edit one frame layer's mesh sample in place (publish_frame would refuse to write it)."""
    layer = Sdf.Layer.FindOrOpen(str(frame_layer_path(out, frame)))
    stage = Usd.Stage.Open(layer)
    edit(UsdGeom.Mesh(stage.GetPrimAtPath("/Snow/Mesh")), Usd.TimeCode(frame))
    assert layer.Save()


@pytest.fixture
def restore_logging() -> Iterator[None]:
    """The verb points the 'snowpipe' logger at capsys's stderr; put it back afterwards."""
    logger = logging.getLogger("snowpipe")
    saved = (list(logger.handlers), logger.level, logger.propagate)
    yield
    logger.handlers[:], logger.level, logger.propagate = saved


def problems_mentioning(report_problems: list[str], *fragments: str) -> list[str]:
    return [p for p in report_problems if all(f in p for f in fragments)]


def run_cli_subprocess(*args: str) -> subprocess.CompletedProcess[str]:
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(REPO_ROOT), os.environ.get("PYTHONPATH", "")]))
    return subprocess.run(
        [sys.executable, "-m", "snowpipe.cli", "validate", *args],
        cwd=REPO_ROOT, env=env, capture_output=True, text=True, timeout=120,
    )


def test01_good_folder_is_clean_and_everything_was_checked(tmp_path: Path) -> None:
    out, _ = build_output(tmp_path)
    report = validate_output(out)
    assert report.problems == []
    assert report.warnings == []
    assert report.ok
    assert report.time_codes_checked == len(FRAMES)
    assert report.frame_layers_checked == len(FRAMES)
    assert report.meshes_checked == len(FRAMES)  # one snow mesh, one sample per frame
    assert report.vdbs_checked == len(FRAMES)  # one VDB per frame holds both fields


def test02_deleted_frame_layer_is_reported(tmp_path: Path) -> None:
    out, _ = build_output(tmp_path, with_vdbs=False)
    frame_layer_path(out, 3).unlink()
    report = validate_output(out)
    assert not report.ok
    assert problems_mentioning(report.problems, "frame 3", "missing layer", "snow.0003.usdc")


def test02b_truncated_frame_layer_is_reported_not_a_crash(tmp_path: Path) -> None:
    """A frame layer cut short (a full disk, a killed copy) is a finding of the report: USD's
    validators raise on it, and so does opening the layer, and neither may end the check."""
    out, _ = build_output(tmp_path, with_vdbs=False)
    layer = frame_layer_path(out, 2)
    layer.write_bytes(layer.read_bytes()[: layer.stat().st_size // 2])
    report = validate_output(out)
    assert not report.ok
    assert problems_mentioning(report.problems, "frame 2", "snow.0002.usdc", "not a readable USD layer")
    assert not problems_mentioning(report.problems, "frame 1", "not a readable")


def _bad_index(mesh: UsdGeom.Mesh, time: Usd.TimeCode) -> None:
    indices = list(mesh.GetFaceVertexIndicesAttr().Get(time))
    indices[-1] = len(mesh.GetPointsAttr().Get(time))  # one past the last point
    mesh.GetFaceVertexIndicesAttr().Set(indices, time)


def _two_vertex_face(mesh: UsdGeom.Mesh, time: Usd.TimeCode) -> None:
    counts = list(mesh.GetFaceVertexCountsAttr().Get(time))
    mesh.GetFaceVertexCountsAttr().Set([2, 4] + counts[2:], time)  # same sum, one degenerate face


def _missing_normal(mesh: UsdGeom.Mesh, time: Usd.TimeCode) -> None:
    mesh.GetNormalsAttr().Set(list(mesh.GetNormalsAttr().Get(time))[:-1], time)


def _shrunk_extent(mesh: UsdGeom.Mesh, time: Usd.TimeCode) -> None:
    lo, hi = mesh.GetExtentAttr().Get(time)
    mesh.GetExtentAttr().Set([lo, (hi[0] * 0.5, hi[1] * 0.5, hi[2])], time)


def _short_indices(mesh: UsdGeom.Mesh, time: Usd.TimeCode) -> None:
    mesh.GetFaceVertexIndicesAttr().Set(list(mesh.GetFaceVertexIndicesAttr().Get(time))[:-1], time)


@pytest.mark.parametrize(
    "edit, expected",
    [
        (_bad_index, "faceVertexIndices range"),
        (_two_vertex_face, "2 vertices"),
        (_missing_normal, "normals for"),
        (_shrunk_extent, "extent"),
        (_short_indices, "sum to"),
    ],
    ids=["bad-index", "two-vertex-face", "missing-normal", "shrunk-extent", "short-indices"],
)
def test03_broken_mesh_sample_is_reported_at_its_frame(
    tmp_path: Path, edit: Callable[[UsdGeom.Mesh, Usd.TimeCode], None], expected: str
) -> None:
    out, _ = build_output(tmp_path, with_vdbs=False)
    edit_frame_mesh(out, 3, edit)
    report = validate_output(out)
    hits = problems_mentioning(report.problems, "/Snow/Mesh", expected)
    assert hits, report.problems
    # Only the edited frame is at fault: the composed stage gives every other frame its own mesh.
    assert all(hit.startswith("frame 3:") for hit in hits), hits


def test04_missing_vdb_is_reported(tmp_path: Path) -> None:
    out, _ = build_output(tmp_path)
    vdb_path(out, 2).unlink()
    report = validate_output(out)
    assert not report.ok
    assert problems_mentioning(report.problems, "frame 2", "missing VDB", "snow.0002.vdb")
    assert report.vdbs_checked == len(FRAMES) - 1


def test05_truncated_vdb_and_missing_grid_are_reported(tmp_path: Path) -> None:
    out, _ = build_output(tmp_path)
    truncated = vdb_path(out, 2)
    truncated.write_bytes(truncated.read_bytes()[:200])
    write_test_vdb(vdb_path(out, 4), grid_names=["snow"])
    report = validate_output(out)
    assert problems_mentioning(report.problems, "snow.0002.vdb", "not a readable VDB")
    assert problems_mentioning(report.problems, "snow.0004.vdb", "no grid(s) surface")
    with pytest.raises(OutputError, match=r"snow\.0002\.vdb"):
        vdb_grid_names(truncated)
    assert vdb_grid_names(vdb_path(out, 1)) == ["snow", "surface"]


def test06_frame_outside_the_stitched_clips_is_reported(tmp_path: Path) -> None:
    out, info = build_output(tmp_path, with_vdbs=False)
    # Re-assemble without the last frame: its layer exists but snow.usda no longer uses it.
    assemble(out, info, FRAMES[:-1])
    report = validate_output(out)
    assert problems_mentioning(report.problems, f"frame {FRAMES[-1]}", "no clip")


def test07_moved_scene_is_caught_by_the_usd_validators(tmp_path: Path) -> None:
    out, info = build_output(tmp_path, with_vdbs=False)
    Path(info.scene_path).rename(tmp_path / "scene_moved.usda")
    report = validate_output(out)
    assert problems_mentioning(report.problems, "shot_snow.usda", "UnresolvableDependency", "scene.usda")


def test08_not_an_output_folder_raises(tmp_path: Path) -> None:
    with pytest.raises(OutputError, match="not a snowpipe output folder"):
        validate_output(tmp_path)
    with pytest.raises(OutputError, match="does_not_exist"):
        validate_output(tmp_path / "does_not_exist")


def test09_cli_exit_codes_in_process(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch, restore_logging: None
) -> None:
    out, _ = build_output(tmp_path)
    assert snowpipe_main(["validate", str(out)]) == 0
    assert capsys.readouterr().out.startswith(f"{out}: OK")

    assert snowpipe_main(["validate", str(tmp_path)]) == 2
    captured = capsys.readouterr()
    assert captured.err.strip().count("\n") == 0 and str(tmp_path) in captured.err

    # No vdb_print on this host: the VDBs are only checked to exist, which is a warning.
    monkeypatch.setenv("PATH", str(tmp_path / "empty_bin"))
    assert snowpipe_main(["validate", str(out)]) == 0
    assert snowpipe_main(["validate", "--strict", str(out)]) == 1
    assert "vdb_print is not on PATH" in capsys.readouterr().out
    monkeypatch.undo()

    frame_layer_path(out, 2).unlink()
    assert snowpipe_main(["validate", str(out)]) == 1
    assert "frame 2: missing layer" in capsys.readouterr().out


def test10_cli_exit_codes_in_a_subprocess(tmp_path: Path) -> None:
    out, _ = build_output(tmp_path)
    good = run_cli_subprocess(str(out))
    assert good.returncode == 0, good.stdout + good.stderr
    assert good.stdout.startswith(f"{out}: OK")

    not_output = run_cli_subprocess(str(tmp_path))
    assert not_output.returncode == 2
    assert "not a snowpipe output folder" in not_output.stderr

    edit_frame_mesh(out, 3, _bad_index)
    bad = run_cli_subprocess("--strict", str(out))
    assert bad.returncode == 1
    assert "frame 3: /Snow/Mesh: faceVertexIndices range" in bad.stdout


def test11_cli_usage_error_is_exit_2(capsys: pytest.CaptureFixture[str], restore_logging: None) -> None:
    # argparse ends a usage error with SystemExit(2) before any work starts.
    with pytest.raises(SystemExit) as exit_info:
        snowpipe_main(["validate"])
    assert exit_info.value.code == 2
    assert "OUT_DIR" in capsys.readouterr().err


def test12_report_lists_a_bounded_number_of_problems(tmp_path: Path) -> None:
    out, _ = build_output(tmp_path, with_vdbs=False)
    for frame in FRAMES:
        frame_layer_path(out, frame).unlink()
    report = validate_output(out)
    missing = problems_mentioning(report.problems, "missing layer")
    assert len(missing) >= len(FRAMES)
    short = report.format(max_listed=2)
    assert short.count("  problem: ") == 2
    assert f"and {len(report.problems) - 2} more problems" in short
    assert report.format(max_listed=None).count("  problem: ") == len(report.problems)


def test13_a_half_republished_folder_is_reported(tmp_path: Path) -> None:
    """A sim killed between publishing frames and assembling them leaves the publishing mark."""
    from snowpipe.plumbing import lock

    out, _ = build_output(tmp_path, with_vdbs=False)
    holder = lock.new_holder(lock.EXCLUSIVE, "sim")
    lock.write_lease(out / lock.PUBLISHING_MARK, holder)
    report = validate_output(out)
    assert problems_mentioning(report.problems, "half published", f"pid {holder.pid}", "stopped before assembling")


def test13_frames_a_frames_run_left_out_are_a_warning_not_a_problem(tmp_path: Path) -> None:
    """`sim --frames 2-3` publishes and assembles only those frames of a 1-4 shot: validate must
    not call the folder broken for frames never meant to be there, but say which are absent. A
    frame the assembly holds and whose layer is gone stays a problem."""
    out, info = build_output(tmp_path, frames=(2, 3))
    stage = Usd.Stage.Open(str(out / "shot_snow.usda"))
    stage.GetRootLayer().startTimeCode, stage.GetRootLayer().endTimeCode = 1, 4
    stage.GetRootLayer().Save()
    layer = Sdf.Layer.FindOrOpen(str(out / "snow.usda"))
    layer.startTimeCode, layer.endTimeCode = 1, 4
    layer.Save()
    report = validate_output(out)
    assert report.problems == [], report.problems
    assert any("frames 1, 4 of the shot's 1-4 are not published" in w for w in report.warnings), report.warnings
    frame_layer_path(out, 3).unlink()
    assert problems_mentioning(validate_output(out).problems, "frame 3", "missing layer")


def test14_a_vdb_with_garbage_inside_gives_one_short_printable_line(tmp_path: Path) -> None:
    """Random bytes over a grid's type string make vdb_print quote them all (345 MB in the
    field): the problem quotes a capped, printable excerpt, on one line, naming the file."""
    out, _ = build_output(tmp_path)
    path = vdb_path(out, 2)
    data = bytearray(path.read_bytes())
    at = data.find(b"Tree_float_5_4_3")
    length = 5000
    rng = random.Random(14)
    # Control characters, invalid UTF-8 and text, but no line break: one endless error line.
    alphabet = [b for b in range(1, 256) if b not in (9, 10, 11, 12, 13, 0x1c, 0x1d, 0x1e)]
    garbage = bytes(rng.choice(alphabet) for _ in range(length))
    data[at - 4:at + length] = struct.pack("<I", length) + garbage
    path.write_bytes(bytes(data))
    report = validate_output(out)
    hits = problems_mentioning(report.problems, str(path), "not a readable VDB")
    assert len(hits) == 1, report.problems
    assert len(hits[0]) < len(str(path)) + 300, len(hits[0])
    assert hits[0].isprintable() and hits[0].endswith("…"), hits[0]


@pytest.mark.parametrize("damage", ["drop-sublayer", "deactivate-snow"])
def test15_snow_that_does_not_compose_in_the_shot_stage_is_reported(tmp_path: Path, damage: str) -> None:
    """shot_snow.usda without its snow (sublayer line deleted, /Snow deactivated) is a valid
    stage to every USD validator, and lighting sees no snow in it."""
    out, _ = build_output(tmp_path, with_vdbs=False)
    layer = Sdf.Layer.FindOrOpen(str(shot_layer_path(out)))
    if damage == "drop-sublayer":
        layer.subLayerPaths.remove("./snow.usda")
        expected = "snow.usda is not in its layer stack"
    else:
        Sdf.CreatePrimInLayer(layer, "/Snow").SetInfo("active", False)
        expected = "/Snow is deactivated on the shot stage"
    assert layer.Save()
    report = validate_output(out)
    assert problems_mentioning(report.problems, "shot_snow.usda", expected), report.problems


@pytest.mark.parametrize("damage, expected", [
    ("other-frame", ["snowpipe:frame is '3', expected '2'"]),
    ("other-shot", ["snowpipe:shot is 'shot020', expected 'shot010' (stats.json)"]),
    ("other-voxel", ["snowpipe:voxel_size_m is '0.2', expected '0.1'", "grid snow voxel size is 20, expected 10"]),
    ("field-class", ["grid snow class is 'level set', expected 'fog volume'"]),
    ("no-metadata", ["no snowpipe:* metadata"]),
], ids=lambda v: v if isinstance(v, str) else "")
def test16_a_frame_vdb_that_is_not_that_frames_is_reported(tmp_path: Path, damage: str, expected: list[str]) -> None:
    """Another frame's, another shot's or another resolution's VDB under frame 2's name, or a grid
    of another class than its field says, each names the file, the key, found and expected."""
    out, _ = build_output(tmp_path)
    path = vdb_path(out, 2)
    if damage == "other-frame":
        shutil.copyfile(vdb_path(out, 3), path)
    elif damage == "other-shot":
        write_published_vdb(out, 2, shot="shot020")
    elif damage == "other-voxel":
        write_published_vdb(out, 2, voxel_m=0.2)
    elif damage == "field-class":  # uniform values compose from the clips' topology layer
        layer = Sdf.Layer.FindOrOpen(str(out / "snow.topology.usda"))
        layer.GetAttributeAtPath("/Snow/Volume/snow.fieldClass").default = "fogVolume"
        assert layer.Save()
    else:
        write_test_vdb(path)
    report = validate_output(out)
    for text in expected:
        assert problems_mentioning(report.problems, str(path), text), report.problems
    if damage != "field-class":  # that field is every frame's
        assert not problems_mentioning(report.problems, "snow.0001.vdb"), report.problems


@pytest.mark.parametrize("clip_key, entries, expected", [
    ("active", [(1, 0), (2, 1), (3, 0), (4, 3)], "clip active (3, 0) shows @./frames/snow.0001.usdc@ at frame 3"),
    ("times", [(1, 1), (2, 2), (3, 2), (4, 4)], "clip times map frame 3 to time 2 of its clip"),
])
def test17_clips_that_show_another_frame_are_reported(
    tmp_path: Path, clip_key: str, entries: list[tuple[int, int]], expected: str
) -> None:
    out, _ = build_output(tmp_path, with_vdbs=False)
    stage = Usd.Stage.Open(str(snow_layer_path(out)))
    clips = Usd.ClipsAPI(stage.GetPrimAtPath("/Snow"))
    (clips.SetClipActive if clip_key == "active" else clips.SetClipTimes)(entries)
    assert stage.GetRootLayer().Save()
    report = validate_output(out)
    hits = problems_mentioning(report.problems, "snow.usda", expected)
    assert len(hits) == 1, report.problems


@pytest.mark.parametrize("layer_name, key, value, expected", [
    ("shot_snow.usda", "metersPerUnit", 1.0, "shot_snow.usda: metersPerUnit is 1, expected 0.01 (the scene "),
    ("snow.usda", "upAxis", "Y", "snow.usda: upAxis is Y, expected Z (the scene "),
    ("snow.topology.usda", "metersPerUnit", 0.1, "snow.topology.usda: metersPerUnit is 0.1, expected 0.01"),
    ("frames/snow.0003.usdc", "upAxis", "Y", "snow.0003.usdc: upAxis is Y, expected Z"),
    ("snow.manifest.usda", "upAxis", "Y", "snow.manifest.usda: upAxis is Y, expected Z"),
])
def test18_a_layer_in_other_units_or_axes_is_reported(
    tmp_path: Path, layer_name: str, key: str, value: object, expected: str
) -> None:
    """USD takes the stage's units from its root layer and never converts a sublayer or clip."""
    out, _ = build_output(tmp_path, with_vdbs=False)
    layer = Sdf.Layer.FindOrOpen(str(out / layer_name))
    layer.pseudoRoot.SetInfo(key, value)
    assert layer.Save()
    report = validate_output(out)
    assert len(problems_mentioning(report.problems, expected)) == 1, report.problems


@pytest.mark.parametrize("layer_name, expected", [
    ("frames/snow.0003.usdc", "snow.0003.usdc: /Snow/Mesh orientation is leftHanded, expected rightHanded"),
    ("snow.topology.usda", "snow.usda: /Snow/Mesh orientation is leftHanded, expected rightHanded"),
])
def test19_a_left_handed_snow_mesh_is_reported(tmp_path: Path, layer_name: str, expected: str) -> None:
    """A frame layer's own orientation is not what the clips compose (uniform values come from
    the topology layer), so both are read."""
    out, _ = build_output(tmp_path, with_vdbs=False)
    layer = Sdf.Layer.FindOrOpen(str(out / layer_name))
    layer.GetAttributeAtPath("/Snow/Mesh.orientation").default = "leftHanded"
    assert layer.Save()
    report = validate_output(out)
    assert problems_mentioning(report.problems, expected), report.problems
