"""Tests for snowpipe.plumbing.resources and snowpipe.farm (OpenJD template, OpenCue spec, farm verb).

OpenJD templates are checked with openjd-model and run with the real `openjd` CLI; with the
`Snowpipe` job parameter set to `echo`, each task prints the command line it would run.
OpenCue specs are parsed as XML. Expected numbers come from the documented estimate formula.
"""
from __future__ import annotations

import math
import os
import re
import shutil
import subprocess
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest
import yaml
from openjd.model import create_job, decode_job_template, preprocess_job_parameters

from snowpipe.plumbing import resources
from snowpipe.cli import farm as farm_cli
from snowpipe.config import ShotConfig, load_shot
from snowpipe.exceptions import SceneError
from snowpipe.farm import (FarmJob, frame_chunks, is_snowpipe_job, opencue_spec, openjd_template, render_range,
                           write_job)
from snowpipe.plumbing.resources import ResourceEstimate, estimate

REPO = Path(__file__).resolve().parents[1]
VENV_BIN = Path(sys.executable).parent
OPENJD = shutil.which("openjd", path=str(VENV_BIN)) or shutil.which("openjd")


def make_shot(root: Path, frames: tuple[int, int] = (1, 20), extra: str = "") -> ShotConfig:
    """A shot whose scene is a Z-up cube of size 2 (bound +-1 m, area 24 m^2)."""
    from pxr import Usd, UsdGeom

    shot_dir = root / "shots" / "cube"
    shot_dir.mkdir(parents=True)
    stage = Usd.Stage.CreateNew(str(shot_dir / "scene.usda"))
    UsdGeom.SetStageUpAxis(stage, "Z")
    UsdGeom.SetStageMetersPerUnit(stage, 1.0)
    UsdGeom.Cube.Define(stage, "/World/Box").CreateSizeAttr(2.0)
    stage.SetDefaultPrim(stage.GetPrimAtPath("/World"))
    stage.GetRootLayer().Save()
    (shot_dir / "shot.toml").write_text(
        f'[shot]\nname = "cube"\nscene = "scene.usda"\nframes = [{frames[0]}, {frames[1]}]\n{extra}')
    return load_shot(shot_dir)


@pytest.fixture()
def cube(tmp_path: Path) -> ShotConfig:
    return make_shot(tmp_path)


# ---- resources ------------------------------------------------------------------------------


def test01_voxel_size_uses_the_largest_horizontal_extent(cube: ShotConfig) -> None:
    cfg = cube.replace(**{"grid.resolution": 40})
    # 4 m in x, 2 m in y, 10 m tall in z (up): the height does not count.
    assert resources.voxel_size(cfg, (0, 0, 0), (4, 2, 10)) == pytest.approx(0.1)
    given = cube.replace(**{"grid.voxel_size_m": 0.03})
    assert resources.voxel_size(given, (0, 0, 0), (4, 2, 10)) == 0.03


def test02_estimate_follows_the_documented_formula(cube: ShotConfig) -> None:
    """10 x 10 m flat ground, area 100 m^2, resolution 100 -> 0.1 m voxels; r = 0.05 m, 20 frames.
    The package carries V_s = pi r^2 C_alpha h (paper 4.5) with h one voxel, or less where a
    frame's snowfall would be covered by fewer than four deposits (never under a tenth of a voxel);
    C_alpha is the closed form test_deposit checks against a numeric integral."""
    from snowpipe import _native

    cfg = cube.replace(**{"grid.resolution": 100, "snow.package_radius_m": 0.05, "snow.snowfall_depth_m": 0.25})
    result = estimate(cfg, (0, 0, 0), (10, 10, 0), 100.0)
    half_width = 1 + 3  # ceil(0.05 / 0.1) + stencil
    patch = (10 + 2 * 0.5) ** 2  # margin max(2 * 0.05, 5 % of 10 m) = 0.5 m per side
    voxels = math.ceil(2 * (100 + patch) / 0.1**2 * (2 * half_width + 1) * 1.3)
    c_alpha = _native.shape_volume_coefficient(0.8)
    h = max(0.1 * 0.1, min(1.0 * 0.1, (0.25 / 20) / (4 * c_alpha)))
    packages = round(0.25 * patch / (math.pi * 0.05**2 * c_alpha * h))
    assert result == ResourceEstimate(
        voxel_size_m=pytest.approx(0.1), active_voxels=voxels, packages=packages,
        memory_bytes=voxels * 10 + math.ceil(packages / 20) * 128 + 300 * 1024**2, propagations=packages,
        footprint_voxels=pytest.approx(100.0))  # 10 m across at 0.1 m


def test03_halving_the_voxel_size_about_quadruples_the_voxels(cube: ShotConfig) -> None:
    # r = 0.45 m keeps the band at ceil(r / v) + 3 = 6 and 8 voxels: voxels ~ (2 hw + 1) / v^2.
    coarse = estimate(cube.replace(**{"grid.voxel_size_m": 0.2, "snow.package_radius_m": 0.45}), (0, 0, 0), (8, 8, 1), 70.0)
    fine = estimate(cube.replace(**{"grid.voxel_size_m": 0.1, "snow.package_radius_m": 0.45}), (0, 0, 0), (8, 8, 1), 70.0)
    assert fine.active_voxels / coarse.active_voxels == pytest.approx(4.0 * 17 / 13, rel=0.01)
    assert fine.memory_bytes > coarse.memory_bytes


def test04_packages_scale_with_snowfall_depth_and_the_upwind_stretch(cube: ShotConfig) -> None:
    """Packages grow with the snowfall (the deposit height stays one voxel, 0.02 m, for both: a
    frame's 0.5 m / 20 covers it with four deposits, 0.025 / (4 C_alpha) = 0.0215 m >= 0.02 m) and with the emission patch, which a wind
    u stretches upwind by u (H / v_fall) for a bound H tall: 2 m/s over the 2 m cube at 1 m/s fall
    adds 4 m to the 2 + 2 * 0.1 m patch along x (margin max(2 r_wp, 5 % of 2 m) = 0.1 m)."""
    cfg = cube.replace(**{"grid.voxel_size_m": 0.02})
    thin = estimate(cfg.replace(**{"snow.snowfall_depth_m": 0.5}), (-1, -1, -1), (1, 1, 1), 24.0)
    thick = estimate(cfg.replace(**{"snow.snowfall_depth_m": 1.0}), (-1, -1, -1), (1, 1, 1), 24.0)
    assert thick.packages / thin.packages == pytest.approx(2.0, rel=1e-3)
    assert thick.active_voxels == thin.active_voxels
    windy = estimate(cfg.replace(**{"snow.snowfall_depth_m": 1.0, "wind.mode": "constant",
                                   "wind.velocity_mps": [2.0, 0.0, 0.0]}), (-1, -1, -1), (1, 1, 1), 24.0)
    assert windy.packages / thick.packages == pytest.approx((2.2 + 4.0) / 2.2, rel=1e-3)
    assert windy.active_voxels > thick.active_voxels


def test04b_guard_rails_refuse_scale_mistakes_with_what_to_change(cube: ShotConfig) -> None:
    """Issue 13: r_wp under a quarter voxel and more than 1e8 propagations are refused (exit 2) saying
    which key to change; --force (force=True) goes ahead with a warning."""
    from snowpipe.exceptions import ResourceError

    tiny = cube.replace(**{"grid.voxel_size_m": 4.9, "snow.package_radius_m": 0.05})
    est = estimate(tiny, (-10, -10, 0), (10, 10, 5), 400.0)
    with pytest.raises(ResourceError, match=r"snow\.package_radius_m = 0\.05 is 0\.0102 voxels.*--force") as err:
        resources.check_scale(tiny, est)
    assert err.value.exit_code == 2 and "\n" not in str(err.value)
    resources.check_scale(tiny, est, force=True)
    huge = cube.replace(**{"grid.voxel_size_m": 0.005, "snow.package_radius_m": 0.02})
    assert resources.scale_warnings(huge, estimate(huge, (-50, -50, 0), (50, 50, 1), 1e4)) == []  # 4 voxels
    est = estimate(huge, (-50, -50, 0), (50, 50, 1), 1e4)
    assert est.propagations > resources.MAX_PROPAGATIONS
    assert any("propagations" in p and "snow.snowfall_depth_m" in p for p in resources.scale_refusals(huge, est))


def test04b2_the_advice_stays_inside_the_schema(cube: ShotConfig) -> None:
    """A voxel of 100 m (a scene read in the wrong units) would need r_wp of 25 m, past the
    schema's 10 m: the refusal must not advise a value the schema refuses in turn."""
    wrong_units = cube.replace(**{"grid.voxel_size_m": 100.0, "snow.package_radius_m": 0.1})
    problems = resources.scale_refusals(wrong_units, estimate(wrong_units, (-500, -500, 0), (500, 500, 10), 1e6))
    assert any("under 0.25; make the grid finer" in p for p in problems), problems
    assert not any("raise it" in p for p in problems)
    fixable = cube.replace(**{"grid.voxel_size_m": 1.0, "snow.package_radius_m": 0.1})
    problems = resources.scale_refusals(fixable, estimate(fixable, (-5, -5, 0), (5, 5, 1), 100.0))
    assert any("raise it to at least 0.25 m or make the grid finer" in p for p in problems), problems


def test04b3_a_voxel_as_wide_as_the_scene_is_refused(cube: ShotConfig) -> None:
    """A 5 m voxel over a 2 m scene (a voxel size meant for another scene, or other units) holds
    nothing of it: refused below the 8 voxels across that grid.resolution itself allows at least,
    naming the voxel that would give 8. At 8 voxels it runs."""
    coarse = cube.replace(**{"grid.voxel_size_m": 5.0, "snow.package_radius_m": 10.0})
    problems = resources.scale_refusals(coarse, estimate(coarse, (-1, -1, 0), (1, 1, 0.5), 12.0))
    assert any("grid.voxel_size_m = 5 puts 0.4 voxels across the scene's 2 m, under the 8" in p
               and "at most 0.25 m" in p for p in problems), problems
    eight = cube.replace(**{"grid.voxel_size_m": 0.25, "snow.package_radius_m": 1.0})
    assert not any("voxels across" in p for p in
                   resources.scale_refusals(eight, estimate(eight, (-1, -1, 0), (1, 1, 0.5), 12.0)))



def test04b4_the_fluid_wind_is_in_the_memory_estimate(cube: ShotConfig) -> None:
    """wind.mode = "fluid" keeps BYTES_PER_FLUID_CELL (measured, resources.py) per cell of the
    fluid grid that wind.fluid_domain and fluid_cell_count give, the same cells the solver makes;
    when the fluid is most of the memory, the refusal says to lower wind.fluid_resolution."""
    from snowpipe.wind import fluid_cell_count, fluid_domain

    calm = cube.replace(**{"grid.voxel_size_m": 0.1})
    windy = calm.replace(**{"wind.mode": "fluid", "wind.velocity_mps": [2.0, 0.0, 0.0], "wind.fluid_resolution": 512})
    lo, hi = (-1, -1, 0), (1, 1, 1)
    still, fluid = estimate(calm.replace(**{"wind.mode": "constant", "wind.velocity_mps": [2.0, 0.0, 0.0]}), lo, hi, 8.0), \
        estimate(windy, lo, hi, 8.0)
    cells = fluid_cell_count(*fluid_domain(lo, hi), 512)
    assert cells > 512 * 512  # the domain is wider than the scene and has height
    assert fluid.fluid_bytes == cells * resources.BYTES_PER_FLUID_CELL
    assert fluid.memory_bytes - still.memory_bytes == fluid.fluid_bytes
    problems = resources.scale_refusals(windy, fluid, max_memory_bytes=fluid.memory_bytes - 1)
    assert any("lower wind.fluid_resolution (now 512)" in p for p in problems), problems


def test04b5_a_wind_that_lifts_the_snow_is_refused_in_the_stage_axes(cube: ShotConfig) -> None:
    """An upward wind at least the fall speed keeps every package aloft (a shot of no snow, exit 0,
    before): refused naming wind.velocity_mps and the stage's up axis. [0, 5, 0] is up on a Y-up
    stage and horizontal on a Z-up one."""
    from snowpipe.exceptions import ConfigError

    cfg = cube.replace(**{"grid.voxel_size_m": 0.1, "wind.mode": "constant", "wind.velocity_mps": [0.0, 5.0, 0.0]})
    with pytest.raises(ConfigError, match=r"wind\.velocity_mps = \[0\.0, 5\.0, 0\.0\] blows 5 m/s up the stage's Y axis, "
                                          r"at least snow\.fall_speed_mps = 1"):
        estimate(cfg, (-1, -1, 0), (1, 1, 1), 8.0, up_axis="Y")
    assert estimate(cfg, (-1, -1, 0), (1, 1, 1), 8.0, up_axis="Z").packages > 0


def test04b6_a_deposit_wider_than_the_scene_or_no_package_is_refused(cube: ShotConfig) -> None:
    """r_wp over half the scene makes one deposit wider than the scene (3.3x the snowfall on open
    ground, before); a snowfall under one package's snow makes no package (an empty shot, exit 0)."""
    wide = cube.replace(**{"grid.voxel_size_m": 0.25, "snow.package_radius_m": 2.5})
    problems = resources.scale_refusals(wide, estimate(wide, (-2, -2, 0), (2, 2, 1), 16.0))
    assert any("snow.package_radius_m = 2.5 is more than half the scene's 4 m across" in p for p in problems), problems
    fits = cube.replace(**{"grid.voxel_size_m": 0.25, "snow.package_radius_m": 1.0})
    assert resources.scale_refusals(fits, estimate(fits, (-2, -2, 0), (2, 2, 1), 16.0)) == []
    dust = cube.replace(**{"grid.voxel_size_m": 0.25, "snow.package_radius_m": 1.0, "snow.snowfall_depth_m": 1e-7})
    problems = resources.scale_refusals(dust, estimate(dust, (-2, -2, 0), (2, 2, 1), 16.0))
    assert any("snow.snowfall_depth_m = 1e-07 over the shot is less than one package's snow" in p for p in problems)


def test04c_guard_rails_warn_under_two_voxels(cube: ShotConfig) -> None:
    """Issue 13's two-voxel threshold for r_wp: fig12_buildings' paper settings (r_wp 0.1 m on a
    128 grid over 10 m, 1.28 voxels) pass the checks, which return one warning naming the key and
    the finer voxel that resolves it (the caller logs it once its other checks pass); at two
    voxels and above there is none."""
    coarse = cube.replace(**{"grid.voxel_size_m": 0.078125, "snow.package_radius_m": 0.1})
    est = estimate(coarse, (-5, -5, 0), (5, 5, 2), 100.0)
    assert resources.scale_refusals(coarse, est) == []
    warnings = resources.check_scale(coarse, est)
    assert len(warnings) == 1 and "snow.package_radius_m = 0.1 is 1.28 voxels" in warnings[0]
    assert "0.05 m" in warnings[0]  # 0.1 m / 2 voxels
    fine = coarse.replace(**{"grid.voxel_size_m": 0.05})
    assert resources.scale_warnings(fine, estimate(fine, (-5, -5, 0), (5, 5, 2), 100.0)) == []


def test04d_a_snowfall_thinner_than_a_voxel_is_named(cube: ShotConfig) -> None:
    """The mesh gives every layer at least MESH_COVER_VOXELS (1) voxel of thickness, so 0.25 m of
    snowfall on 0.5 m voxels publishes snow twice as deep as fell: warned, naming the key and the
    voxel that resolves it. At one voxel there is no warning."""
    thin = cube.replace(**{"grid.voxel_size_m": 0.5, "snow.package_radius_m": 2.0, "snow.snowfall_depth_m": 0.25})
    warnings = resources.scale_warnings(thin, estimate(thin, (-5, -5, 0), (5, 5, 2), 100.0))
    assert len(warnings) == 1 and "snow.snowfall_depth_m = 0.25 is thinner than a voxel of 0.5 m" in warnings[0]
    assert "at most 0.25 m" in warnings[0]
    even = thin.replace(**{"grid.voxel_size_m": 0.25, "snow.package_radius_m": 1.0})
    assert resources.scale_warnings(even, estimate(even, (-5, -5, 0), (5, 5, 2), 100.0)) == []


def test05_a_bound_with_no_footprint_is_a_scene_error(cube: ShotConfig) -> None:
    """The one line names the scene file and its size, in the stage's terms (across the ground,
    tall), not the sim frame's x/y/z, which a Y-up stage does not have."""
    with pytest.raises(SceneError, match=re.escape(f"{cube.scene_path}: the colliding geometry is 0 x 0 m "
                                                   "across the ground and 5 m tall")):
        estimate(cube, (0, 0, 0), (0, 0, 5), 1.0)


# ---- frame chunks ---------------------------------------------------------------------------


@pytest.mark.parametrize(("first", "last", "chunk", "expected"), [
    (1, 24, 8, [(1, 8), (9, 16), (17, 24)]),
    (1, 20, 8, [(1, 8), (9, 16), (17, 20)]),
    (5, 5, 8, [(5, 5)]),
    (0, 3, 1, [(0, 0), (1, 1), (2, 2), (3, 3)]),
    (1, 4, 100, [(1, 4)]),
])
def test06_frame_chunks_cover_every_frame_once(first: int, last: int, chunk: int, expected: list) -> None:
    assert frame_chunks(first, last, chunk) == expected
    with pytest.raises(ValueError):
        frame_chunks(first, last, 0)


# ---- OpenJD ---------------------------------------------------------------------------------


def _job(cfg: ShotConfig, **kwargs) -> FarmJob:
    est = estimate(cfg, (-1, -1, -1), (1, 1, 1), 24.0)
    return FarmJob(cfg=cfg, out_dir=cfg.shot_dir.parent.parent / "out" / cfg.shot.name, estimate=est, **kwargs)


def test07_openjd_template_validates_and_instantiates(cube: ShotConfig, tmp_path: Path) -> None:
    job = _job(cube, threads=3, overrides=("grid.resolution=32",))
    path = write_job(job, "openjd", tmp_path / "job.yaml")
    template = decode_job_template(template=yaml.safe_load(path.read_text()))
    values = preprocess_job_parameters(job_template=template, job_parameter_values={},
                                       job_template_dir=tmp_path, current_working_dir=tmp_path)
    # PATH defaults are written relative and resolve against the template's folder.
    assert values["ShotDir"].value == str(cube.shot_dir)
    assert values["OutDir"].value == str(tmp_path / "out" / "cube")
    # The --set overrides sit in both commands (render reads shot.toml too), so that arguments
    # given at submission add to them.
    assert values["SimArgs"].value == values["RenderArgs"].value == ""
    for step in yaml.safe_load(path.read_text())["steps"][:2]:
        assert step["script"]["actions"]["onRun"]["args"][-2:] == ["--set", "grid.resolution=32"]
    created = create_job(job_template=template, job_parameter_values=values)
    assert [s.name for s in created.steps] == ["Sim", "Render", "Dailies"]
    deps = {s.name: [d.dependsOn for d in (s.dependencies or [])] for s in created.steps}
    assert deps == {"Sim": [], "Render": ["Sim"], "Dailies": ["Render"]}
    render = created.steps[1]
    frames = render.parameterSpace.taskParameterDefinitions["Frames"].range
    # The shot's 20 frames and its 48 turntable frames (render.turntable_frames' default), which
    # are numbered from frame 1 and run past the shot's last.
    assert list(frames) == ["1-8", "9-16", "17-24", "25-32", "33-40", "41-48"]
    sim = created.steps[0]
    amounts = {a.name: a.min for a in sim.hostRequirements.amounts}
    assert amounts == {"amount.worker.memory": job.estimate.memory_mib, "amount.worker.vcpu": 3}


def test08_openjd_job_runs_each_step_in_order(cube: ShotConfig, tmp_path: Path) -> None:
    assert OPENJD, "openjd CLI not found next to the test interpreter"
    path = write_job(_job(cube, threads=2, overrides=("snow.temperature_c=-8",)), "openjd", tmp_path / "job.yaml")
    run = subprocess.run([OPENJD, "run", str(path), "--step", "Dailies", "--run-dependencies",
                          "-p", "Snowpipe=echo"], capture_output=True, text=True, timeout=120)
    assert run.returncode == 0, run.stdout + run.stderr
    shot, out = str(cube.shot_dir), str(tmp_path / "out" / "cube")
    printed = [line.split("\t", 1)[-1] for line in run.stdout.splitlines()]
    expected = [f"sim {shot} --frames 1-20 --out {out} --wait 120 --threads 2 --set snow.temperature_c=-8"]
    expected += [f"render {shot} --frames {f} --out {out} --threads 2 --set snow.temperature_c=-8"
                 for f in ("1-8", "9-16", "17-24", "25-32", "33-40", "41-48")]
    expected += [f"dailies {out} --out {out}/dailies"]
    assert [line for line in printed if line in expected] == expected


def test09_paths_outside_the_job_folder_become_required_parameters(cube: ShotConfig, tmp_path: Path) -> None:
    elsewhere = tmp_path / "jobs" / "deep"
    path = write_job(_job(cube), "openjd", elsewhere / "job.json")
    template = decode_job_template(template=yaml.safe_load(path.read_text()))  # JSON is YAML
    params = {p.name: p for p in template.parameterDefinitions}
    assert params["ShotDir"].default is None and params["OutDir"].default is None
    with pytest.raises(ValueError, match="ShotDir"):
        preprocess_job_parameters(job_template=template, job_parameter_values={},
                                  job_template_dir=elsewhere, current_working_dir=tmp_path)
    values = preprocess_job_parameters(
        job_template=template, job_parameter_values={"ShotDir": "shots/cube", "OutDir": "out"},
        job_template_dir=elsewhere, current_working_dir=tmp_path)
    assert values["ShotDir"].value == str(cube.shot_dir)  # values are relative to the cwd


def test10_template_without_threads_or_estimate_has_no_host_requirements(cube: ShotConfig) -> None:
    template = openjd_template(FarmJob(cfg=cube, out_dir=cube.shot_dir / "out"), cube.shot_dir)
    assert "hostRequirements" not in template["steps"][0]
    assert "--threads" not in template["steps"][0]["script"]["actions"]["onRun"]["args"]
    decode_job_template(template=template)


def test10b_arguments_given_at_submission_add_to_the_overrides(cube: ShotConfig, tmp_path: Path) -> None:
    """The README's advice, -p "SimArgs=--max-memory 16G", must not drop the farm verb's --set
    overrides: the Sim would run at shot.toml's settings but with the overridden frame range."""
    assert OPENJD, "openjd CLI not found next to the test interpreter"
    path = write_job(_job(cube, overrides=("grid.resolution=32",)), "openjd", tmp_path / "job.yaml")
    run = subprocess.run([OPENJD, "run", str(path), "--step", "Sim", "-p", "Snowpipe=echo",
                          "-p", "SimArgs=--max-memory 16G"], capture_output=True, text=True, timeout=120)
    assert run.returncode == 0, run.stdout + run.stderr
    printed = [line.split("\t", 1)[-1] for line in run.stdout.splitlines() if "\tsim " in line or line.startswith("sim ")]
    assert any(line.endswith("--set grid.resolution=32 --max-memory 16G") for line in printed), run.stdout


def test10c_render_chunks_cover_a_turntable_longer_than_the_shot(tmp_path: Path) -> None:
    """render.turntable_frames frames are numbered from the first frame (render.pipeline's
    full_frame_range), so a 3-frame shot with a 5-frame turntable renders frames 1-5."""
    cfg = make_shot(tmp_path, frames=(1, 3), extra="[render]\nturntable_frames = 5\n")
    template = openjd_template(FarmJob(cfg=cfg, out_dir=cfg.shot_dir / "out", chunk=2), cfg.shot_dir)
    assert template["steps"][1]["parameterSpace"]["taskParameterDefinitions"][0]["range"] == ["1-2", "3-4", "5-5"]
    root = ET.fromstring(opencue_spec(FarmJob(cfg=cfg, out_dir=cfg.shot_dir / "out", chunk=2)))
    render = next(layer for layer in root.iter("layer") if layer.get("name") == "Render")
    assert render.findtext("range") == "1-5"
    longer = make_shot(tmp_path / "long", frames=(10, 30), extra="[render]\nturntable_frames = 5\n")
    assert render_range(longer) == (10, 30)  # a short turntable lies inside the shot


def test10d_farm_out_replaces_only_its_own_job_files(cube: ShotConfig, tmp_path: Path) -> None:
    """Nothing the user had is overwritten: --out naming the shot's own shot.toml, its scene or
    any other file refuses (exit 2, one line, the file unchanged); an earlier job is replaced."""
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    notes = tmp_path / "notes.yaml"
    notes.write_text("todo: light the snow\n")
    for engine, target in (("opencue", cube.path), ("openjd", cube.scene_path), ("openjd", notes)):
        before = target.read_bytes()
        run = subprocess.run([sys.executable, "-m", "snowpipe.cli", "farm", str(cube.shot_dir), "--engine", engine,
                              "--out", str(target)], capture_output=True, text=True, env=env, timeout=120)
        assert run.returncode == 2, run.stderr
        assert len(run.stderr.strip().splitlines()) == 1 and str(target) in run.stderr
        assert target.read_bytes() == before
    for engine, name in (("openjd", "job.yaml"), ("opencue", "job.xml")):
        first = write_job(_job(cube), engine, tmp_path / name)
        again = write_job(_job(cube, chunk=3), engine, tmp_path / name)
        assert again == first and is_snowpipe_job(again)


# ---- OpenCue --------------------------------------------------------------------------------


def test11_opencue_spec_layers_ranges_chunks_and_depends(cube: ShotConfig) -> None:
    job = _job(cube, chunk=6, threads=4, overrides=("grid.resolution=32",))
    root = ET.fromstring(opencue_spec(job))
    layers = {layer.get("name"): layer for layer in root.iter("layer")}
    assert list(layers) == ["Sim", "Render", "Dailies"]
    text = {name: {child.tag: child.text for child in layer} for name, layer in layers.items()}
    assert (text["Sim"]["range"], text["Sim"]["chunk"]) == ("1-20", "20")  # one task for the shot
    assert (text["Render"]["range"], text["Render"]["chunk"]) == ("1-48", "6")  # and the turntable's
    assert (text["Dailies"]["range"], text["Dailies"]["chunk"]) == ("1-1", "1")
    assert text["Sim"]["memory"] == f"{job.estimate.memory_mib}m"
    assert text["Sim"]["cores"] == text["Render"]["cores"] == "4.0"
    out = str(job.out_dir)
    assert text["Sim"]["cmd"] == (f"snowpipe sim {cube.shot_dir} --frames '#FRAME_START#-#FRAME_END#' "
                                  f"--out {out} --wait 120 --threads 4 --set grid.resolution=32")
    assert text["Render"]["cmd"] == (f"snowpipe render {cube.shot_dir} --frames '#FRAME_START#-#FRAME_END#' "
                                     f"--out {out} --threads 4 --set grid.resolution=32")
    assert text["Dailies"]["cmd"] == f"snowpipe dailies {out} --out {out}/dailies"
    depends = [(d.get("type"), d.findtext("deplayer"), d.findtext("onlayer")) for d in root.iter("depend")]
    assert depends == [("LAYER_ON_LAYER", "Render", "Sim"), ("LAYER_ON_LAYER", "Dailies", "Render")]


# ---- the farm verb --------------------------------------------------------------------------


def test12_farm_verb_in_process(cube: ShotConfig, tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    out = tmp_path / "cue.xml"
    assert farm_cli.main([str(cube.shot_dir), "--engine", "opencue", "--out", str(out), "--chunk", "5"]) == 0
    assert capsys.readouterr().out.strip() == str(out)
    root = ET.fromstring(out.read_text())
    render = next(layer for layer in root.iter("layer") if layer.get("name") == "Render")
    assert render.findtext("chunk") == "5"
    # The memory hint is the estimate for the cube's analytic bound (+-1 m) and area (24 m^2).
    sim = next(layer for layer in root.iter("layer") if layer.get("name") == "Sim")
    assert sim.findtext("memory") == f"{estimate(cube, (-1, -1, -1), (1, 1, 1), 24.0).memory_mib}m"
    assert farm_cli.main([str(tmp_path / "nope"), "--engine", "openjd", "--out", str(out)]) == 2


@pytest.mark.parametrize(("engine", "name"), [("openjd", "job.xml"), ("opencue", "job.yaml"), ("opencue", "job.json"),
                                              ("openjd", "job")])
def test12b_a_job_file_named_for_the_other_format_is_refused(cube: ShotConfig, tmp_path: Path, engine: str,
                                                            name: str, capsys: pytest.CaptureFixture[str]) -> None:
    """A YAML template in job.xml (or a Cue spec in job.yaml) goes to the wrong submitter and
    fails there: exit 2 naming the suffixes the engine writes, before the scene is read."""
    assert farm_cli.main([str(cube.shot_dir), "--engine", engine, "--out", str(tmp_path / name)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and f"--engine {engine} writes" in err, err
    assert not (tmp_path / name).exists()


def test13_farm_verb_subprocess_exit_codes(cube: ShotConfig, tmp_path: Path) -> None:
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    base = [sys.executable, "-m", "snowpipe.cli", "farm", str(cube.shot_dir), "--engine", "openjd"]
    ok = subprocess.run([*base, "--out", str(tmp_path / "job.yaml"), "--set", "snow.seed=3"],
                        capture_output=True, text=True, env=env, timeout=120)
    assert ok.returncode == 0, ok.stderr
    sim_args = yaml.safe_load((tmp_path / "job.yaml").read_text())["steps"][0]["script"]["actions"]["onRun"]["args"]
    assert sim_args[-2:] == ["--set", "snow.seed=3"]
    bad_set = subprocess.run([*base, "--out", str(tmp_path / "j2.yaml"), "--set", "snow.sed=3"],
                             capture_output=True, text=True, env=env, timeout=120)
    assert bad_set.returncode == 2 and "did you mean snow.seed" in bad_set.stderr
    assert len(bad_set.stderr.strip().splitlines()) == 1
    bad_chunk = subprocess.run([*base, "--out", str(tmp_path / "j3.yaml"), "--chunk", "0"],
                               capture_output=True, text=True, env=env, timeout=120)
    assert bad_chunk.returncode == 2 and "--chunk" in bad_chunk.stderr
    assert not (tmp_path / "j2.yaml").exists() and not (tmp_path / "j3.yaml").exists()


# ---- end to end -----------------------------------------------------------------------------


def _snowpipe_launcher(tmp_path: Path) -> str:
    installed = VENV_BIN / "snowpipe"
    if installed.exists():
        return str(installed)
    launcher = tmp_path / "snowpipe"
    launcher.write_text(f'#!/bin/sh\nPYTHONPATH="{REPO}" exec "{sys.executable}" -m snowpipe.cli "$@"\n')
    launcher.chmod(0o755)
    return str(launcher)


def test14_end_to_end_openjd_run_publishes_the_shot(tmp_path: Path) -> None:
    """Runs the real sim, render and dailies verbs through `openjd run` on a tiny copy of shots/demo.

    Needs `snowpipe sim` and `snowpipe render`; skipped only while snowpipe.simulate is missing.
    """
    try:
        import snowpipe.simulate  # noqa: F401
    except ImportError as exc:
        pytest.skip(f"snowpipe.simulate is not importable yet ({exc}); `snowpipe sim` cannot run")
    demo = load_shot(REPO / "shots" / "demo")
    shot_dir = tmp_path / "shots" / "demo"
    shot_dir.mkdir(parents=True)
    tiny = demo.replace(**{"shot.scene": str(demo.scene_path), "shot.frames": (1, 2),
                           "render.resolution": (32, 32), "render.spp": 1, "render.turntable_frames": 2})
    (shot_dir / "shot.toml").write_text(tiny.to_toml())
    job_file = tmp_path / "job.yaml"
    farm = subprocess.run(
        [sys.executable, "-m", "snowpipe.cli", "farm", str(shot_dir), "--engine", "openjd",
         "--out", str(job_file), "--sim-out", str(tmp_path / "out" / "demo"), "--chunk", "1",
         "--threads", "2"], capture_output=True, text=True, env={**os.environ, "PYTHONPATH": str(REPO)},
        timeout=300)
    assert farm.returncode == 0, farm.stderr
    run = subprocess.run([OPENJD, "run", str(job_file), "--step", "Dailies", "--run-dependencies",
                          "-p", f"Snowpipe={_snowpipe_launcher(tmp_path)}",
                          "-p", "SimArgs=--set grid.resolution=32"],
                         capture_output=True, text=True, timeout=900)
    assert run.returncode == 0, run.stdout[-4000:] + run.stderr[-2000:]
    assert (tmp_path / "out" / "demo" / "shot_snow.usda").is_file()
    assert (tmp_path / "out" / "demo" / "dailies").is_dir()
