"""``snowpipe sim`` checkpoints: kill -9 and resume equals an uninterrupted run; refusals; signals.

Every run here is a real ``python -m snowpipe sim`` subprocess on the demo shot at a coarse grid
(grid.resolution = 24, three frames), so each takes about a second.

Determinism: USD frame layers, the value-clip assembly and the shot layer are compared byte for
byte. OpenVDB writes a random UUID into every file header (36 ASCII bytes at offset 21, after
the magic, the file and library versions and the grid-offsets flag), so VDBs are compared byte
for byte with that field masked, which compares every grid, transform, metadata item and voxel.
stats.json is compared with its wall times removed.
"""
from __future__ import annotations

import json
import os
import re
import shutil
import signal
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest
from pxr import Usd, UsdVol

from snowpipe.plumbing import checkpoint, signals
from snowpipe.validate import validate_output, vdb_grid_names

REPO = Path(__file__).resolve().parents[1]
DEMO = REPO / "shots" / "demo"
SETTINGS = ["--set", "grid.resolution=24", "--set", "shot.frames=[1,3]", "--threads", "2"]
FRAMES = (1, 2, 3)
VDB_UUID = slice(21, 57)
UUID_RE = re.compile(rb"[0-9a-f]{8}-[0-9a-f]{4}-[0-9a-f]{4}-[0-9a-f]{4}-[0-9a-f]{12}")


def sim(out: Path, *extra: str, env: dict[str, str] | None = None, shot: Path = DEMO,
        settings: list[str] = SETTINGS) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "snowpipe", "sim", str(shot), "--out", str(out), *settings, *extra],
        cwd=REPO, env={**os.environ, **(env or {})}, capture_output=True, text=True, timeout=300,
    )


def published_files(out: Path) -> dict[str, bytes]:
    """Every published file (checkpoint excluded) by relative path."""
    return {p.relative_to(out).as_posix(): p.read_bytes() for p in sorted(out.rglob("*"))
            if p.is_file() and checkpoint.CHECKPOINT_DIR not in p.relative_to(out).parts}


def temporaries(out: Path) -> list[Path]:
    """Files and folders under a temporary name (snowpipe.plumbing.fsutil.atomic_path, assemble scratch)."""
    return [p for p in out.rglob(".*") if ".tmp" in p.name or p.name.startswith(".assemble.")]


def vdb_comparable(data: bytes) -> bytes:
    assert UUID_RE.fullmatch(data[VDB_UUID]), "OpenVDB header layout changed: no UUID at bytes 21..57"
    return data[:VDB_UUID.start] + b"-" * 36 + data[VDB_UUID.stop:]


def stats_comparable(data: bytes) -> dict[str, Any]:
    stats = json.loads(data)
    stats.pop("setup_time_s")
    stats.pop("sim_time_s")
    for record in stats["frames"]:
        record.pop("wall_time_s")
    return stats


def mesh_values(layer: Path, frame: int) -> dict[str, Any]:
    from pxr import Usd, UsdGeom

    stage = Usd.Stage.Open(str(layer))
    mesh = UsdGeom.Mesh(stage.GetPrimAtPath("/Snow/Mesh"))
    assert mesh, f"{layer}: no /Snow/Mesh"
    return {attr.GetName(): list(attr.Get(frame) or []) if attr.GetTypeName().isArray else attr.Get(frame)
            for attr in mesh.GetPrim().GetAttributes() if attr.HasAuthoredValue()}


def assert_same_outputs(reference: Path, out: Path) -> None:
    want, got = published_files(reference), published_files(out)
    assert sorted(got) == sorted(want)
    for name, data in want.items():
        if name.endswith(".vdb"):
            assert vdb_comparable(got[name]) == vdb_comparable(data), name
        elif name == "stats.json":
            assert stats_comparable(got[name]) == stats_comparable(data)
        else:
            assert got[name] == data, name
    for frame in FRAMES:
        layer = f"frames/snow.{frame:04d}.usdc"
        assert mesh_values(out / layer, frame) == mesh_values(reference / layer, frame)


@pytest.fixture(scope="module")
def reference(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("reference") / "out"
    run = sim(out)
    assert run.returncode == 0, run.stderr
    assert all((out / f"vdb/snow.{f:04d}.vdb").is_file() for f in FRAMES)
    return out


def copy_of(reference: Path, tmp_path: Path) -> Path:
    out = tmp_path / "out"
    shutil.copytree(reference, out)
    return out


@pytest.mark.parametrize("kill_at", ["trace:1", "trace:2", "publish:2", "checkpoint:2", "checkpoint:3", "assemble:3"])
def test01_sigkill_then_resume_equals_an_uninterrupted_run(reference: Path, tmp_path: Path, kill_at: str) -> None:
    out = tmp_path / "out"
    killed = sim(out, env={"SNOWPIPE_TEST_KILL_AT": kill_at})
    assert killed.returncode == -signal.SIGKILL, killed.stderr
    assert not (out / "snow.usda").exists(), "assembled before the end"
    ckpt = checkpoint.load(out)  # a consistent checkpoint (or none): verifies every sha256
    point, frame = kill_at.split(":")
    expect_done = {"trace": int(frame) - 1, "publish": int(frame) - 1, "checkpoint": int(frame) - 1,
                   "assemble": 3}[point]
    assert (ckpt.frames_done if ckpt else 0) == expect_done
    resumed = sim(out)
    assert resumed.returncode == 0, resumed.stderr
    if expect_done:
        assert f"resuming after frame {expect_done}" in resumed.stderr
    assert not temporaries(out), "the resumed run leaves no temporary left by the killed one"
    assert_same_outputs(reference, out)
    # The resumed run's checkpoint is the uninterrupted run's: a farm's retry of the same command
    # finds nothing to do (a resume that only assembled once wrote a manifest of 0 frames done).
    assert checkpoint.load(out).frames_done == 3
    assert sorted(p.name for p in (out / "checkpoint").iterdir()) == \
        sorted(p.name for p in (reference / "checkpoint").iterdir())
    again = sim(out)
    assert again.returncode == 0 and "nothing to do" in again.stderr, again.stderr


def test02_sigkill_from_outside_mid_run_then_resume(reference: Path, tmp_path: Path) -> None:
    """A real external kill -9 once frame 2's log line shows (during frame 3's tracing)."""
    out = tmp_path / "out"
    proc = subprocess.Popen(
        [sys.executable, "-m", "snowpipe", "sim", str(DEMO), "--out", str(out), *SETTINGS, "--log-json"],
        cwd=REPO, stderr=subprocess.PIPE, stdout=subprocess.DEVNULL, text=True,
    )
    seen = []
    assert proc.stderr is not None
    for line in proc.stderr:
        record = json.loads(line)
        seen.append(record)
        if record["phase"] == "simulate" and record["frame"] == 2:
            proc.send_signal(signal.SIGKILL)
            break
    proc.wait(timeout=60)
    assert proc.returncode == -signal.SIGKILL
    # Per-frame log lines carry their frame and phase tags.
    tags = {(r["frame"], r["phase"]) for r in seen}
    assert {(1, "simulate"), (2, "simulate")} <= tags and ("-", "ingest") in tags
    resumed = sim(out)
    assert resumed.returncode == 0, resumed.stderr
    assert not temporaries(out)
    assert_same_outputs(reference, out)


def test03_changed_setting_is_refused_naming_it_and_the_fix(reference: Path, tmp_path: Path) -> None:
    out = copy_of(reference, tmp_path)
    before = published_files(out)
    run = sim(out, "--set", "snow.seed=2")
    assert run.returncode == 2
    lines = run.stderr.strip().splitlines()
    assert len(lines) == 1, run.stderr
    assert "snow.seed" in lines[0] and "--restart" in lines[0] and str(out / "checkpoint") in lines[0]
    assert published_files(out) == before
    # The end frame changes the per-frame snowfall, so it is a changed setting too.
    run = sim(out, settings=["--set", "grid.resolution=24", "--set", "shot.frames=[1,4]"])
    assert run.returncode == 2 and "shot.frames" in run.stderr


def test04_restart_discards_the_checkpoint_and_simulates_again(reference: Path, tmp_path: Path) -> None:
    out = copy_of(reference, tmp_path)
    run = sim(out, "--set", "snow.seed=2", "--restart")
    assert run.returncode == 0, run.stderr
    ckpt = checkpoint.load(out)
    assert ckpt is not None and ckpt.frames_done == 3 and ckpt.settings["snow"]["seed"] == 2
    assert published_files(out)["frames/snow.0003.usdc"] != published_files(reference)["frames/snow.0003.usdc"]
    # --restart with the original settings reproduces the reference exactly.
    run = sim(out, "--restart")
    assert run.returncode == 0, run.stderr
    assert_same_outputs(reference, out)


def test04b_restart_leaves_no_frame_of_the_discarded_run(reference: Path, tmp_path: Path) -> None:
    """--restart on a shorter shot, or with --frames, must not leave the discarded run's frames
    beside the new ones: a File SOP on vdb/snow.$F4.vdb, the assembly and the dailies' last depth
    map would show frames simulated with other settings."""
    from snowpipe.publish.layout import published_frame_files

    out = copy_of(reference, tmp_path)
    run = sim(out, "--restart", settings=["--set", "grid.resolution=24", "--set", "shot.frames=[1,2]"])
    assert run.returncode == 0, run.stderr
    names = {p.relative_to(out).as_posix() for p in published_frame_files(out)}
    assert not any(".0003." in name for name in names), names
    assert {"frames/snow.0002.usdc", "vdb/snow.0002.vdb", "depth/depth.0002.png"} <= names
    run = sim(out, "--restart", "--frames", "2", "--set", "snow.seed=5",
              settings=["--set", "grid.resolution=24", "--set", "shot.frames=[1,2]"])
    assert run.returncode == 0, run.stderr
    assert not (out / "frames/snow.0001.usdc").exists() and not (out / "vdb/snow.0001.vdb").exists()
    stage = Usd.Stage.Open(str(out / "snow.usda"))
    active = stage.GetPrimAtPath("/Snow").GetMetadata("clips")["default"]["active"]
    assert [tuple(pair) for pair in active] == [(2.0, 0.0)], "the assembly holds only the new run's frame"


def test05_rerun_of_a_finished_sim_does_nothing(reference: Path, tmp_path: Path) -> None:
    out = copy_of(reference, tmp_path)
    before = {p: (p.read_bytes(), p.stat().st_mtime_ns) for p in out.rglob("*") if p.is_file()}
    for extra in ([], ["--frames", "2-3"], ["--frames", "1"]):
        run = sim(out, *extra)
        assert run.returncode == 0, run.stderr
        assert "nothing to do" in run.stderr
        assert "resuming" not in run.stderr and "frame 1:" not in run.stderr
    after = {p: (p.read_bytes(), p.stat().st_mtime_ns) for p in out.rglob("*") if p.is_file()}
    assert after == before


def test06_frames_range_publishes_only_it_and_a_later_range_resumes(reference: Path, tmp_path: Path) -> None:
    out = tmp_path / "out"
    run = sim(out, "--frames", "2-2")
    assert run.returncode == 0, run.stderr
    assert not (out / "frames/snow.0001.usdc").exists() and (out / "frames/snow.0002.usdc").exists()
    run = sim(out, "--frames", "3-3")
    assert run.returncode == 0, run.stderr
    assert "resuming after frame 2" in run.stderr
    ref = published_files(reference)
    got = published_files(out)
    for name in ("frames/snow.0002.usdc", "frames/snow.0003.usdc"):
        assert got[name] == ref[name]
    assert vdb_comparable(got["vdb/snow.0003.vdb"]) == vdb_comparable(ref["vdb/snow.0003.vdb"])
    # Frame 1 lies before the checkpoint: it is simulated again from the first frame.
    run = sim(out, "--frames", "1-1")
    assert run.returncode == 0, run.stderr
    assert "simulating from frame 1" in run.stderr
    assert published_files(out)["frames/snow.0001.usdc"] == ref["frames/snow.0001.usdc"]


@pytest.mark.parametrize("signum", [signal.SIGTERM, signal.SIGINT])
def test07_signal_stops_after_the_frame_with_exit_3_and_a_consistent_checkpoint(
        tmp_path: Path, signum: signal.Signals) -> None:
    out = tmp_path / "out"
    settings = ["--set", "grid.resolution=24", "--set", "shot.frames=[1,8]", "--threads", "2"]
    proc = subprocess.Popen(
        [sys.executable, "-m", "snowpipe", "sim", str(DEMO), "--out", str(out), *settings, "--log-json"],
        cwd=REPO, stderr=subprocess.PIPE, stdout=subprocess.DEVNULL, text=True,
    )
    assert proc.stderr is not None
    lines = []
    for line in proc.stderr:
        lines.append(line)
        if line.startswith("{") and json.loads(line)["phase"] == "simulate" and json.loads(line)["frame"] == 1:
            proc.send_signal(signum)
            break
    lines += proc.stderr.readlines()
    assert proc.wait(timeout=60) == 3, "".join(lines)
    error = lines[-1]
    match = re.fullmatch(rf"snowpipe: error: {signum.name}: stopped after frame (\d+); .*resume\n", error)
    assert match, error
    stopped = int(match.group(1))
    assert 1 <= stopped < 8
    ckpt = checkpoint.load(out)
    assert ckpt is not None and ckpt.frames_done == stopped and ckpt.published == list(range(1, stopped + 1))
    assert not (out / "snow.usda").exists()
    resumed = sim(out, settings=settings)
    assert resumed.returncode == 0, resumed.stderr
    assert f"resuming after frame {stopped}" in resumed.stderr
    assert checkpoint.load(out).frames_done == 8


def test08_memory_guard_refuses_before_any_work(tmp_path: Path) -> None:
    out = tmp_path / "out"
    run = sim(out, "--max-memory", "64M", "-q")
    assert run.returncode == 2
    lines = run.stderr.strip().splitlines()
    assert len(lines) == 1, run.stderr
    assert "estimated memory" in lines[0] and "--max-memory 64.0 MiB" in lines[0]
    assert "lower grid.resolution (now 24)" in lines[0] and "snow.package_radius_m (now 0.1)" in lines[0]
    assert not out.exists()  # the folder the refused run made is gone again
    run = sim(out, "--max-memory", "lots")
    assert run.returncode == 2 and "--max-memory 'lots' is not a size" in run.stderr
    run = sim(out, "--max-memory", "16G", "--frames", "1")
    assert run.returncode == 0, run.stderr


def test09_parse_memory_size_units() -> None:
    from snowpipe.plumbing.resources import parse_memory_size

    assert parse_memory_size("8G") == 8 * 1024**3
    assert parse_memory_size("512M") == 512 * 1024**2
    assert parse_memory_size("1.5GiB") == int(1.5 * 1024**3)
    assert parse_memory_size("100000") == 100000
    assert parse_memory_size("4k") == 4096
    for bad in ("", "G", "-1G", "8X", "0"):
        with pytest.raises(ValueError):
            parse_memory_size(bad)


def test09b_a_small_limit_is_not_printed_as_zero() -> None:
    """`--max-memory 1K` was reported as "0.0 MiB", which reads as a limit of nothing."""
    from snowpipe.plumbing.resources import format_bytes

    assert format_bytes(1024) == "1.0 KiB" and format_bytes(512) == "512 B"
    assert format_bytes(512 * 1024**2) == "512.0 MiB" and format_bytes(3 * 1024**3 // 2) == "1.50 GiB"


def test10_checkpoint_phi_round_trips_exactly(tmp_path: Path) -> None:
    """The checkpoint VDB (identity matrix, scale 1) gives back phi_dynamic voxel for voxel."""
    from snowpipe import _native
    from snowpipe.config import load_shot
    from snowpipe.simulate import run_simulation

    cfg = load_shot(DEMO, ["grid.resolution=24", "shot.frames=[1,2]"])
    result = run_simulation(cfg, out_dir=tmp_path / "out", frames=(1, 1), threads=1)
    ckpt = checkpoint.load(tmp_path / "out")
    assert ckpt is not None and ckpt.frames_done == 1
    phi = _native.read_vdb_grid(str(checkpoint.checkpoint_dir(tmp_path / "out") / "phi_dynamic.0001.vdb"),
                                "surface", ckpt.voxel_size_m, 1.0)
    original = result.simulation.phi_dynamic
    assert phi.active_voxel_count == original.active_voxel_count
    import numpy as np

    probe = np.random.default_rng(3).uniform(*original.world_bounds(), size=(2000, 3))
    assert np.array_equal(phi.sample(probe), original.sample(probe))


def test11_edited_scene_is_refused_until_restart(tmp_path: Path) -> None:
    shot = tmp_path / "shot"
    shutil.copytree(REPO / "tests" / "bad_inputs" / "_good", shot)
    out = tmp_path / "out"
    settings = ["--threads", "2"]
    assert sim(out, shot=shot, settings=settings).returncode == 0
    scene = shot / "scene.usda"
    # The edit also gives ingest a finding to report (a subdivision cage): a refused run still
    # prints its one line, and the finding waits for a run that goes ahead.
    scene.write_text(scene.read_text().replace("(0.5, 0.5, 1)", "(0.5, 0.5, 1.5)").replace(
        'def Mesh "Ground"\n{', 'def Mesh "Ground"\n{\n    uniform token subdivisionScheme = "catmullClark"'))
    before = published_files(out)
    run = sim(out, "-q", shot=shot, settings=settings)
    assert run.returncode == 2
    assert run.stderr.count("\n") == 1 and "--restart" in run.stderr
    assert f"{scene.as_posix()} changed since the checkpoint was written" in run.stderr, "names the edited layer"
    assert published_files(out) == before
    run = sim(out, "--restart", shot=shot, settings=settings)
    assert run.returncode == 0, run.stderr
    assert "subdivision surfaces (first /World/Ground)" in run.stderr
    assert published_files(out)["frames/snow.0002.usdc"] != before["frames/snow.0002.usdc"]


def test11b_checkpoint_of_another_native_build_is_refused(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """A rebuilt core may simulate differently (stop 19's free-slip fluid walls did), so a
    checkpoint keyed to another build of the compiled core must not resume: frames from two
    builds in one shot would match neither's uninterrupted run. The build is identified by the
    sha256 of the loaded extension's file; here another build is stood in for by another digest."""
    import hashlib

    from snowpipe import core
    from snowpipe.config import load_shot
    from snowpipe.exceptions import CheckpointError
    from snowpipe.simulate import run_simulation

    assert core.build_id() == hashlib.sha256(Path(core.native().__file__).read_bytes()).hexdigest()
    cfg = load_shot(DEMO, ["grid.resolution=24", "shot.frames=[1,2]"])
    out = tmp_path / "out"
    run_simulation(cfg, out_dir=out, frames=(1, 1), threads=1)
    before = published_files(out)
    monkeypatch.setattr(checkpoint, "build_id", lambda: "0" * 64)
    rebuilt = "the native core was rebuilt since the checkpoint was written.*--restart"
    with pytest.raises(CheckpointError, match=rebuilt):
        run_simulation(cfg, out_dir=out, frames=(2, 2), threads=1)
    assert published_files(out) == before


FLUID_SHOT = REPO / "shots" / "fig12_buildings"
FLUID_SETTINGS = ["--set", "grid.resolution=48", "--set", "wind.fluid_resolution=24",
                  "--set", "snow.snowfall_depth_m=1.2",  # deep enough to turn fluid cells solid
                  "--set", "shot.frames=[1,3]", "--threads", "2"]


def test12_fluid_shot_resumes_exactly(tmp_path: Path) -> None:
    """The fluid wind's state (velocity, solid cells, pressure warm start, re-solve counters)
    is part of the checkpoint, so a fluid shot killed after frame 2 and resumed publishes the
    same bytes as an uninterrupted run, the wind grids and stats.json's re-solves included."""
    reference = tmp_path / "reference"
    run = sim(reference, shot=FLUID_SHOT, settings=FLUID_SETTINGS)
    assert run.returncode == 0, run.stderr
    # Each frame's VDB holds the wind grid, and /Snow/Volume has a wind field pointing at it.
    assert vdb_grid_names(reference / "vdb" / "snow.0003.vdb") == ["snow", "surface", "wind"]
    stage = Usd.Stage.Open(str(reference / "shot_snow.usda"))
    wind_field = UsdVol.OpenVDBAsset(stage.GetPrimAtPath("/Snow/Volume/wind"))
    assert wind_field.GetFieldNameAttr().Get() == "wind"
    assert wind_field.GetFilePathAttr().Get(3).path == "../vdb/snow.0003.vdb"
    assert validate_output(reference).problems == []
    out = tmp_path / "out"
    killed = sim(out, shot=FLUID_SHOT, settings=FLUID_SETTINGS, env={"SNOWPIPE_TEST_KILL_AT": "trace:3"})
    assert killed.returncode == -signal.SIGKILL, killed.stderr
    resumed = sim(out, shot=FLUID_SHOT, settings=FLUID_SETTINGS)
    assert resumed.returncode == 0, resumed.stderr
    assert "resuming after frame 2" in resumed.stderr
    assert "holds no fluid state" not in resumed.stderr
    assert_same_outputs(reference, out)


def _signal_twice_when(out: Path, shot: Path, settings: list[str], ready: Any,
                       signum: signal.Signals) -> tuple[int, float, str]:
    """Run ``sim``; when a --log-json line satisfies ``ready``, send ``signum``, then again once
    the process has logged that it handled the first one (two signals that arrive before Python
    runs its handler count as one, which a loaded machine makes likely). Returns the exit code,
    the seconds from the second signal to the exit, and stderr."""
    import threading
    import time

    proc = subprocess.Popen(
        [sys.executable, "-m", "snowpipe", "sim", str(shot), "--out", str(out), *settings, "--log-json"],
        cwd=REPO, stderr=subprocess.PIPE, stdout=subprocess.DEVNULL, text=True,
    )
    assert proc.stderr is not None
    lines: list[str] = []
    for line in proc.stderr:
        lines.append(line)
        if line.startswith("{") and ready(json.loads(line)):
            break
    proc.send_signal(signum)
    for line in proc.stderr:
        lines.append(line)
        if "stopping after the current frame" in line:
            break
    reader = threading.Thread(target=lambda: lines.extend(proc.stderr.readlines()))
    reader.start()
    second = time.monotonic()
    proc.send_signal(signum)
    code = proc.wait(timeout=60)
    waited = time.monotonic() - second
    reader.join()
    return code, waited, "".join(lines)


@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM])
def test13_second_signal_abandons_a_frame_within_a_second(tmp_path: Path, signum: signal.Signals) -> None:
    """Issue 13: the second SIGINT/SIGTERM ends the process within 1 s in the middle of a native
    frame (the core polls Python's signal handlers between flushes and every 256 propagations),
    and the checkpoint of the last complete frame stays as it was."""
    out = tmp_path / "out"
    settings = ["--set", "shot.frames=[1,3]", "--set", "snow.snowfall_depth_m=0.6", "--threads", "2"]
    first = sim(out, "--frames", "1-1", settings=settings)
    assert first.returncode == 0, first.stderr
    before = {p.relative_to(out): p.read_bytes() for p in (out / "checkpoint").rglob("*") if p.is_file()}
    code, waited, stderr = _signal_twice_when(
        out, DEMO, settings, lambda r: r.get("phase") == "resume", signum)
    assert code == 3, stderr
    assert waited < 1.0, stderr
    # The last line is the abandonment: the process ends there, without the interpreter's
    # teardown, which aborted now and then after a frame stopped midway (exit 134, "terminate
    # called without an active exception") or reported leaked native objects.
    assert "abandoned the current frame" in stderr.splitlines()[-1]
    after = {p.relative_to(out): p.read_bytes() for p in (out / "checkpoint").rglob("*") if p.is_file()}
    assert after == before
    assert checkpoint.load(out).frames_done == 1


def test14_second_signal_stops_a_fluid_solve_within_a_second(tmp_path: Path) -> None:
    """The fluid's initial steady solve (about 20 s on fig12 at full size) polls the same
    handlers between its steps: a second SIGTERM ends it within 1 s, before anything is written."""
    out = tmp_path / "out"
    shot = REPO / "shots" / "fig12_buildings"
    settings = ["--set", "grid.resolution=48", "--set", "wind.fluid_resolution=48", "--threads", "2"]
    code, waited, stderr = _signal_twice_when(
        out, shot, settings, lambda r: r.get("phase") == "ingest" and "triangles" in r.get("message", ""),
        signal.SIGTERM)
    assert code == 3, stderr
    assert waited < 1.0, stderr
    assert not (out / "checkpoint" / checkpoint.MANIFEST_NAME).exists()
    assert not list(out.glob("frames/*"))


def test14b_second_signal_does_not_wait_for_a_long_publish_step(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """Issue 13: the second signal ends the process within 1 s even while the previous frame is
    still publishing on the publish thread (a test hook stalls frame 1's publish for a minute,
    between its VDB and its USD layer): the run does not wait for that step. Frame 1 never got
    its checkpoint, so there is none; the same command then reruns from the start, sweeps the
    temporaries and publishes every frame."""
    out = tmp_path / "out"
    settings = ["--set", "shot.frames=[1,2]", "--threads", "2"]
    monkeypatch.setenv(signals.STALL_ENV, "publish:1")
    code, waited, stderr = _signal_twice_when(
        out, DEMO, settings, lambda r: "stalling this thread" in r.get("message", ""), signal.SIGTERM)
    monkeypatch.delenv(signals.STALL_ENV)
    assert code == 3, stderr
    assert waited < 1.0, stderr
    assert "abandoned the current frame" in stderr
    assert not (out / "checkpoint" / checkpoint.MANIFEST_NAME).exists()
    rerun = sim(out, settings=settings)
    assert rerun.returncode == 0, rerun.stderr
    assert checkpoint.load(out).frames_done == 2
    assert [p for p in out.rglob(".*.tmp*")] == []


#: A tmpfs this small holds the demo's first frames at 24 voxels but not the whole shot (its
#: published files and checkpoint come to 2.0 MB, frame 1 to 0.75 MB), so it fills during frame 2.
SMALL_DISK = "1200k"


def test15_a_full_disk_says_so_and_resume_after_freeing_space_is_identical(reference: Path, tmp_path: Path) -> None:
    """A real small file system (tmpfs, mounted over OUT) fills up during publishing: the run
    exits 2 with one line naming the file and "no space left on device" (not USD's "corrupt
    asset"); after the file system is grown, the same command resumes and publishes the same
    bytes as an uninterrupted run."""
    out = tmp_path / "out"  # the reference's depth, so the relative scene paths match
    out.mkdir()
    mounted = subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={SMALL_DISK},mode=0755", "tmpfs", str(out)],
                             capture_output=True, text=True)
    if mounted.returncode != 0:
        pytest.skip(f"cannot mount a small tmpfs here (needs root): {mounted.stderr.strip()}")
    try:
        full = sim(out, "-q")
        assert full.returncode == 2, full.stderr
        errors = [line for line in full.stderr.splitlines() if line.startswith("snowpipe: error:")]
        assert len(errors) == 1 and "no space left on device" in errors[0], full.stderr
        assert f"{out}/" in errors[0] and "orrupt" not in full.stderr
        subprocess.run(["mount", "-o", "remount,size=256m", str(out)], check=True)
        resumed = sim(out, "-q")
        assert resumed.returncode == 0, resumed.stderr
        assert not temporaries(out)
        assert_same_outputs(reference, out)
    finally:
        subprocess.run(["umount", "-l", str(out)], check=False)


def test26_a_box_with_a_flipped_face_is_named_and_collides_closed(tmp_path: Path) -> None:
    """The scan conversion turns a closed box's wrongly wound quad to match the rest (the native
    core's own test checks phi); the sim names the prim, so the asset can be fixed at its source,
    and the snow on the box equals the clean box's."""
    box = ("def Mesh \"box\" {\n  int[] faceVertexCounts = [4, 4, 4, 4, 4, 4]\n"
           "  int[] faceVertexIndices = [0, 3, 2, 1, {top}, 0, 1, 5, 4, 1, 2, 6, 5, 2, 3, 7, 6, 3, 0, 4, 7]\n"
           "  point3f[] points = [(-0.25,-0.25,0), (0.25,-0.25,0), (0.25,0.25,0), (-0.25,0.25,0),\n"
           "                      (-0.25,-0.25,0.5), (0.25,-0.25,0.5), (0.25,0.25,0.5), (-0.25,0.25,0.5)]\n}\n")
    ground = ("def Mesh \"ground\" {\n  int[] faceVertexCounts = [4]\n  int[] faceVertexIndices = [0, 1, 2, 3]\n"
              "  point3f[] points = [(-1, -1, 0), (1, -1, 0), (1, 1, 0), (-1, 1, 0)]\n}\n")
    outputs = {}
    for name, top in (("clean", "4, 5, 6, 7"), ("flipped", "7, 6, 5, 4")):
        scene = tmp_path / f"{name}.usda"
        scene.write_text('#usda 1.0\n(\n  metersPerUnit = 1\n  upAxis = "Z"\n)\n' + ground + box.replace("{top}", top))
        run = sim(tmp_path / name, shot=DEMO, settings=[*SETTINGS, "--set", f"shot.scene='{scene}'"])
        assert run.returncode == 0, run.stderr
        outputs[name] = json.loads((tmp_path / name / "stats.json").read_text())["frames"][-1]["volume_m3"]
        turned = [line for line in run.stderr.splitlines() if "wound against the rest" in line]
        assert len(turned) == (name == "flipped"), run.stderr
    assert "2 triangles of 1 prims (first /box)" in turned[0]
    assert outputs["flipped"]["measured"] == pytest.approx(outputs["clean"]["measured"], rel=1e-9)


@pytest.mark.parametrize("damage", ["missing", "not json", "no settings"])
def test27_a_damaged_stats_json_is_reported_and_rewritten_by_the_same_sim(reference: Path, tmp_path: Path,
                                                                        damage: str) -> None:
    """render, dailies and handoff read stats.json: validate names it when it is gone or broken,
    render says what to do in plain words, and rerunning the same sim (which had "nothing to do")
    writes it again from the checkpoint's records, as the uninterrupted run wrote it."""
    from snowpipe.publish.stats import published_metadata
    from snowpipe.exceptions import SceneError

    out = copy_of(reference, tmp_path)
    stats = out / "stats.json"
    if damage == "missing":
        stats.unlink()
    else:
        stats.write_text("{broken" if damage == "not json" else '{"frames": "x"}')
    assert any("stats.json" in p for p in validate_output(out).problems)
    with pytest.raises(SceneError, match="rerun the same `snowpipe sim` to write it again") as err:
        published_metadata(out)
    assert "NoneType" not in str(err.value)
    run = sim(out)
    assert run.returncode == 0, run.stderr
    assert stats_comparable(stats.read_bytes()) == stats_comparable((reference / "stats.json").read_bytes())
    assert validate_output(out).problems == []


def test28_a_renamed_shot_does_not_resume_under_the_new_name(reference: Path, tmp_path: Path) -> None:
    """shot.name is written into every frame's VDB and layer: resuming after a rename would
    publish the rest of the shot under another name in the same folder. Refused, naming both
    names and the fix; --restart publishes it all under the new name."""
    out = tmp_path / "out"
    killed = sim(out, env={"SNOWPIPE_TEST_KILL_AT": "trace:3"})
    assert killed.returncode == -signal.SIGKILL
    renamed = [*SETTINGS, "--set", "shot.name=renamed"]
    run = sim(out, settings=renamed)
    assert run.returncode == 2 and "shot.name is 'renamed', but frames 1-2 were published as 'demo'" in run.stderr
    # One error line (beside the warning that the killed run's lease is taken over).
    assert [line for line in run.stderr.splitlines() if "error" in line] == run.stderr.splitlines()[-1:]
    assert sim(out, "--restart", settings=renamed).returncode == 0
    assert json.loads((out / "stats.json").read_text())["shot"] == "renamed"
