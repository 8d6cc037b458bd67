"""The sim, info, run and validate verbs end to end on the demo shot, in-process and as a
subprocess, with exit codes; the published output passes validation and vdb_print reads it."""
from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from pxr import Usd, UsdGeom

from snowpipe.cli import main

from conftest import REPO

SMALL = ["--set", "grid.resolution=48", "--set", "shot.frames=[1,2]", "-q"]


@pytest.fixture(scope="module")
def demo_out(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("demo") / "out"
    assert main(["sim", str(REPO / "shots/demo"), "--out", str(out), *SMALL]) == 0
    return out


def test01_sim_publishes_a_valid_stage(demo_out: Path) -> None:
    for name in ("shot_snow.usda", "snow.usda", "stats.json", "frames/snow.0001.usdc", "vdb/snow.0002.vdb"):
        assert (demo_out / name).is_file(), name
    assert main(["validate", str(demo_out)]) == 0
    stage = Usd.Stage.Open(str(demo_out / "shot_snow.usda"))
    assert UsdGeom.GetStageUpAxis(stage) == "Y" and UsdGeom.GetStageMetersPerUnit(stage) == 1.0
    mesh = UsdGeom.Mesh(stage.GetPrimAtPath("/Snow/Mesh"))
    points = mesh.GetPointsAttr().Get(2)
    assert len(points) > 0
    # Y-up stage: snow lies on the ground (y >= 0) and never deeper than the scene is tall.
    ys = [p[1] for p in points]
    assert min(ys) > -0.1 and max(ys) < 1.5
    assert stage.GetPrimAtPath("/World/bench/seat").IsValid()  # the scene is sublayered in
    from snowpipe.publish.stats import published_metadata

    assert published_metadata(demo_out)["snowpipe:method"] == "packages"  # render headers tell a preview apart


def test02_vdb_print_reads_every_frame(demo_out: Path) -> None:
    if shutil.which("vdb_print") is None:
        pytest.skip("vdb_print (Debian libopenvdb-tools) is not installed")
    for vdb in sorted((demo_out / "vdb").glob("*.vdb")):
        listing = subprocess.run(["vdb_print", "-l", str(vdb)], capture_output=True, text=True, check=True).stdout
        assert "snow" in listing and "surface" in listing


def test03_stats_account_for_every_package(demo_out: Path) -> None:
    stats = json.loads((demo_out / "stats.json").read_text())
    last = stats["frames"][-1]
    v = last["volume_m3"]
    assert v["emitted"] == pytest.approx(v["deposited"] + v["in_flight"] + v["lost"], rel=1e-9)
    assert [f["frame"] for f in stats["frames"]] == [1, 2]
    # The demo's 4 x 4 m ground plane at y = 0 (sim z = 0) is open ground; snow lies on it by frame 2.
    scene = stats["scene"]
    assert (scene["up_axis"], scene["meters_per_unit"]) == ("Y", 1.0)
    assert scene["bounds_m"]["min"][:3] == pytest.approx([-2.0, -2.0, 0.0])
    depth = [f["depth_m"] for f in stats["frames"]]
    assert 0.0 < depth[0]["open_ground_mean"] < depth[1]["open_ground_mean"] <= depth[1]["max"]
    assert (demo_out / "depth" / "depth.0002.exr").is_file() and (demo_out / "depth" / "depth.0002.png").is_file()


def test04_info_prints_the_scene_summary(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["info", str(REPO / "shots/demo"), "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["scene"]["up_axis"] == "Y"
    assert info["estimate"]["packages"] > 0 and info["estimate"]["memory_mib"] > 0
    assert info["angle_of_repose_deg"] == pytest.approx(15.378, abs=1e-3)


def test05_exit_codes_in_process_and_subprocess(tmp_path: Path) -> None:
    assert main(["sim", str(tmp_path / "missing"), "--out", str(tmp_path / "o")]) == 2
    assert main(["nonsense"]) == 2
    bad = subprocess.run([sys.executable, "-m", "snowpipe", "sim", str(REPO / "shots/demo"),
                          "--set", "snow.temperature_c=5", "--out", str(tmp_path / "o")],
                         capture_output=True, text=True)
    assert bad.returncode == 2
    assert "snow.temperature_c" in bad.stderr and bad.stderr.count("\n") == 1
    assert not (tmp_path / "o" / "shot_snow.usda").exists()


def test06_run_without_render_stops_at_the_published_usd(tmp_path: Path) -> None:
    out = tmp_path / "run"
    assert main(["run", str(REPO / "shots/demo"), "--out", str(out), "--no-render", *SMALL]) == 0
    assert (out / "shot_snow.usda").is_file() and not (out / "render").exists()


def test06b_a_refused_run_leaves_no_new_output_folder(tmp_path: Path) -> None:
    """`run` refused by a guard rail, after it made its folder, removes the empty folder, as
    `sim` does (test_bad_inputs test09g)."""
    out = tmp_path / "refused"
    assert main(["run", str(REPO / "shots/demo"), "--out", str(out), "-q",
                 "--set", "snow.package_radius_m=0.0001"]) == 2
    assert not out.exists()


@pytest.mark.parametrize("verb", ["sim", "run", "render", "farm"])
def test07_threads_below_one_is_a_usage_error(verb: str, tmp_path: Path,
                                              capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exit_info:
        main([verb, str(REPO / "shots/demo"), "--out", str(tmp_path / "o"), "--threads", "0"])
    assert exit_info.value.code == 2
    assert "--threads: must be an integer in [1, 65536], got '0'" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()


@pytest.mark.parametrize("verb", ["sim", "info", "validate", "render", "dailies", "run", "farm", "handoff"])
def test08_help_reads_as_plain_text(verb: str, capsys: pytest.CaptureFixture[str]) -> None:
    """`--help` describes the verb in plain words: the module docstrings it comes from quote
    names in RST (``snowpipe sim SHOT``), which a terminal shows as literal backticks."""
    with pytest.raises(SystemExit) as exit_info:
        main([verb, "--help"])
    out = capsys.readouterr().out
    assert exit_info.value.code == 0 and f"usage: snowpipe {verb}" in out
    assert "``" not in out


def test09_a_reader_that_stops_early_is_not_an_error() -> None:
    """`snowpipe info SHOT | head -1` closes the pipe before info has written its report: that is
    the reader's choice, not an internal error (it was exit 1 with a BrokenPipeError)."""
    import os

    read_end, write_end = os.pipe()
    os.close(read_end)  # nobody will read: the first write fails with EPIPE
    run = subprocess.run([sys.executable, "-m", "snowpipe", "info", str(REPO / "shots/demo"), "--json"],
                         stdout=write_end, stderr=subprocess.PIPE, text=True, timeout=120,
                         env={**os.environ, "PYTHONPATH": str(REPO)})
    os.close(write_end)
    assert run.returncode == 0 and "internal error" not in run.stderr, run.stderr


def test10_an_option_value_that_starts_with_a_dash_reaches_its_check(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """`--max-memory -1G` is a wrong size, and the user is told so: argparse alone takes '-1G'
    for an option and says only "expected one argument", which names no reason."""
    with pytest.raises(SystemExit) as exit_info:
        main(["sim", str(REPO / "shots/demo"), "--out", str(tmp_path / "o"), "--max-memory", "-1G"])
    err = capsys.readouterr().err
    assert exit_info.value.code == 2 and "'-1G' is not a size" in err, err
    assert not (tmp_path / "o").exists()


def test11_run_names_a_misspelt_camera_before_it_simulates(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """render.camera is the scene's: a wrong path was found only after the whole simulation, in a
    line that named neither the key nor the shot. Now run refuses at once, and makes no OUT."""
    out = tmp_path / "o"
    assert main(["run", str(REPO / "shots/demo"), "--out", str(out), "-q", "--set", "render.camera=/World/Typo"]) == 2
    err = capsys.readouterr().err
    assert "shots/demo/shot.toml: render.camera = '/World/Typo': no UsdGeom.Camera prim" in err, err
    assert len(err.strip().splitlines()) == 1 and not out.exists()


def test12_the_early_camera_check_finds_a_camera_inside_a_payload(tmp_path: Path) -> None:
    """run's early check opens the scene without its payloads (the sim opens it whole next) and
    loads only the camera's path: a camera that lives in a payload is found, a typo is not."""
    from snowpipe.cli.run import _check_camera_before_the_sim
    from snowpipe.config import load_shot
    from snowpipe.exceptions import ConfigError

    (tmp_path / "cam.usda").write_text('#usda 1.0\ndef Xform "Rig"\n{\n    def Camera "cam"\n    {\n    }\n}\n')
    (tmp_path / "scene.usda").write_text('#usda 1.0\n(\n    defaultPrim = "World"\n)\ndef Xform "World"\n{\n'
                                         '    def "Rig" (\n        prepend payload = @./cam.usda@</Rig>\n    )\n'
                                         '    {\n    }\n}\n')
    (tmp_path / "shot.toml").write_text('[shot]\nname = "cam"\nscene = "scene.usda"\n')
    _check_camera_before_the_sim(load_shot(tmp_path, ["render.camera=/World/Rig/cam"]))
    with pytest.raises(ConfigError, match="render.camera = '/World/Rig/cma': no UsdGeom.Camera prim"):
        _check_camera_before_the_sim(load_shot(tmp_path, ["render.camera=/World/Rig/cma"]))
