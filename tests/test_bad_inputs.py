"""Bad input never costs work: one stderr line, exit code 2, nothing published or overwritten.

The corpus is ``tests/bad_inputs/<kind>/`` (shot.toml + scene; ``_good`` is the valid shot whose
earlier output every bad run must leave intact). Kinds that cannot be committed as files (an
output path that is a file or cannot be written, a damaged checkpoint, a truncated .usdc) are
made here. Every case is a real ``python -m snowpipe sim`` subprocess run with ``-q`` (so only
warnings and errors reach stderr) into a copy of the good run's OUT, compared byte for byte
before and after.

The fuzz tests at the end drive random meshes through ``snowpipe.ingest.load_scene`` and, when
ingest accepts them, through the native scan conversion: nothing may crash the process and
every refusal must be a SnowpipeError. (shot.toml parsing is fuzzed in tests/test_config.py.)
"""
from __future__ import annotations

import itertools
import math
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st

REPO = Path(__file__).resolve().parents[1]
CORPUS = REPO / "tests" / "bad_inputs"
GOOD = CORPUS / "_good"

# kind -> fragments the one stderr line must hold: the file, the key / prim, the value and
# what is allowed (or what to do).
COMMITTED: dict[str, tuple[str, ...]] = {
    "missing_scene": ("missing_scene/missing.usda", "not found"),
    "unresolvable_reference": ("unresolvable_reference/scene.usda", "no_such_prop.usda", "</Prop>"),
    "unresolvable_payload": ("unresolvable_payload/scene.usda", "no_such_payload.usdc", "</Heavy>"),
    "empty_stage": ("empty_stage/scene.usda", "nothing to collide with"),
    "only_lights": ("only_lights/scene.usda", "nothing to collide with"),
    "nan_points": ("nan_points/scene.usda", "/Ground", "points[2]", "nan", "finite"),
    "indices_out_of_range": ("indices_out_of_range/scene.usda", "/Ground", "faceVertexIndices[3] = 9", "0..3"),
    "zero_faces": ("zero_faces/scene.usda", "/Ground", "faceVertexCounts is empty", "at least one face"),
    "counts_not_summing": ("counts_not_summing/scene.usda", "/Ground", "sum to 7", "4"),
    "non_numeric_config": ("non_numeric_config/shot.toml", "snow.temperature_c", "'cold'", "[-35, 0]"),
    "out_of_range_config": ("out_of_range_config/shot.toml", "snow.alpha", "7.5", "(0, 1]"),
    "unknown_key": ("unknown_key/shot.toml", "snow.tempreature_c", "snow.temperature_c"),
    "resolution_and_voxel_size": ("resolution_and_voxel_size/shot.toml", "grid.resolution", "grid.voxel_size_m",
                                  "not both"),
    "frames_end_before_start": ("frames_end_before_start/shot.toml", "shot.frames", "[5, 1]", "first <= last"),
    "zero_package_radius": ("zero_package_radius/shot.toml", "snow.package_radius_m", "0.0", "(0, 10]"),
    "negative_package_radius": ("negative_package_radius/shot.toml", "snow.package_radius_m", "-0.1", "(0, 10]"),
    "temperature_too_cold": ("temperature_too_cold/shot.toml", "snow.temperature_c", "-40.0", "[-35, 0]"),
    "temperature_above_zero": ("temperature_above_zero/shot.toml", "snow.temperature_c", "2.5", "[-35, 0]"),
    "truncated_usda": ("truncated_usda/scene.usda", "not a readable USD layer", "scene.usda:13:"),
    "drift_out_of_range": ("drift_out_of_range/shot.toml", "drift.roughness_m", "0.5", "(0, 0.1]"),
    "drift_unknown_mode": ("drift_unknown_mode/shot.toml", "drift.mode", "'hops'", "'saltation'"),
    "log_profile_without_fluid": ("log_profile_without_fluid/shot.toml", "wind.profile", "'constant'", "'fluid'"),
}


def sim(shot: Path, out: Path, *extra: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "snowpipe", "sim", str(shot), "--out", str(out), "-q", *extra],
                          cwd=REPO, capture_output=True, text=True, timeout=300)


def snapshot(root: Path) -> dict[str, bytes]:
    return {p.relative_to(root).as_posix(): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


def one_error_line(run: subprocess.CompletedProcess[str], *fragments: str) -> str:
    assert run.returncode == 2, (run.returncode, run.stderr)
    lines = run.stderr.splitlines()
    assert len(lines) == 1, run.stderr
    line = lines[0]
    assert line.startswith("snowpipe: error: "), line
    for fragment in fragments:
        assert fragment in line, (fragment, line)
    assert run.stdout == ""
    return line


@pytest.fixture(scope="module")
def good_out(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("good") / "out"
    run = sim(GOOD, out)
    assert run.returncode == 0, run.stderr
    assert (out / "shot_snow.usda").is_file() and (out / "checkpoint" / "manifest.json").is_file()
    return out


@pytest.fixture
def out(good_out: Path, tmp_path: Path) -> Path:
    """A copy of the good run's OUT for one bad run to (not) touch."""
    copy = tmp_path / "out"
    shutil.copytree(good_out, copy)
    return copy


def test01_corpus_has_at_least_20_kinds() -> None:
    committed = sorted(p.name for p in CORPUS.iterdir() if p.is_dir() and not p.name.startswith("_"))
    assert committed == sorted(COMMITTED)
    assert len(committed) + len(GENERATED_KINDS) >= 20


@pytest.mark.parametrize("kind", sorted(COMMITTED))
def test02_committed_bad_input_is_one_line_exit_2_and_leaves_the_output(kind: str, out: Path) -> None:
    before = snapshot(out)
    one_error_line(sim(CORPUS / kind, out), *COMMITTED[kind])
    assert snapshot(out) == before


GENERATED_KINDS = ("output_is_a_file", "output_under_a_file", "output_in_proc", "output_read_only",
                   "truncated_checkpoint_vdb", "corrupt_checkpoint_manifest", "missing_checkpoint_file",
                   "truncated_usdc", "output_holds_the_scene", "output_holds_user_files",
                   "frames_without_checkpoint", "refused_restart", "values_out_of_any_range",
                   "refused_run_in_a_new_folder")


def test03_generated_output_is_a_file(tmp_path: Path) -> None:
    target = tmp_path / "out"
    target.write_bytes(b"not a folder")
    one_error_line(sim(GOOD, target), str(target), "is a file, not a folder")
    assert target.read_bytes() == b"not a folder"


def test04_generated_output_cannot_be_written(tmp_path: Path) -> None:
    """Unwritable for real even as root (CI): a path below a plain file, and one below /proc."""
    blocker = tmp_path / "blocker"
    blocker.write_bytes(b"x")
    one_error_line(sim(GOOD, blocker / "out"), str(blocker / "out"), "cannot be written")
    one_error_line(sim(GOOD, Path("/proc/snowpipe-test-out")), "/proc/snowpipe-test-out", "cannot be written")
    assert blocker.read_bytes() == b"x"


@pytest.mark.skipif(hasattr(os, "geteuid") and os.geteuid() == 0, reason="root ignores directory permissions")
def test05_generated_output_read_only(out: Path) -> None:
    before = snapshot(out)
    for folder in [out, *[p for p in out.rglob("*") if p.is_dir()]]:
        folder.chmod(0o555)
    try:
        one_error_line(sim(GOOD, out), str(out), "cannot be written")
    finally:
        for folder in [out, *[p for p in out.rglob("*") if p.is_dir()]]:
            folder.chmod(0o755)
    assert snapshot(out) == before


def test06_generated_truncated_checkpoint_vdb(out: Path) -> None:
    vdb = out / "checkpoint" / "phi_dynamic.0002.vdb"
    vdb.write_bytes(vdb.read_bytes()[: vdb.stat().st_size // 2])
    before = snapshot(out)
    one_error_line(sim(GOOD, out), str(vdb), "corrupt or truncated", "--restart")
    assert snapshot(out) == before
    # --restart discards it and simulates again.
    run = sim(GOOD, out, "--restart")
    assert run.returncode == 0, run.stderr


def test07_generated_corrupt_checkpoint_manifest(out: Path) -> None:
    manifest = out / "checkpoint" / "manifest.json"
    for damage in (manifest.read_bytes()[:40], b"\xff\xfe not json", b"[1, 2, 3]", b'{"format": 1, "frames": 7}'):
        manifest.write_bytes(damage)
        before = snapshot(out)
        one_error_line(sim(GOOD, out), str(manifest), "--restart")
        assert snapshot(out) == before


def test08_generated_missing_checkpoint_file(out: Path) -> None:
    packages = out / "checkpoint" / "packages.0002.npz"
    packages.unlink()
    before = snapshot(out)
    one_error_line(sim(GOOD, out), str(packages), "missing", "--restart")
    assert snapshot(out) == before


def test09_generated_truncated_usdc(out: Path, tmp_path: Path) -> None:
    from pxr import Sdf

    shot = tmp_path / "truncated_usdc"
    shot.mkdir()
    Sdf.Layer.FindOrOpen(str(GOOD / "scene.usda")).Export(str(shot / "scene.usdc"))
    data = (shot / "scene.usdc").read_bytes()
    (shot / "scene.usdc").write_bytes(data[: len(data) // 2])
    (shot / "shot.toml").write_text((GOOD / "shot.toml").read_text().replace("scene.usda", "scene.usdc"))
    before = snapshot(out)
    one_error_line(sim(shot, out), str(shot / "scene.usdc"), "not a readable USD layer")
    assert snapshot(out) == before


def test09b_generated_output_holds_the_scene(tmp_path: Path) -> None:
    """--out the shot's own folder, whose scene is named like a published layer (snow.usda, then
    shot_snow.usda): publishing would overwrite the scene, so the run is refused."""
    for name in ("snow.usda", "shot_snow.usda"):
        shot = tmp_path / name.replace(".", "_")
        shot.mkdir()
        (shot / name).write_bytes((GOOD / "scene.usda").read_bytes())
        (shot / "shot.toml").write_text((GOOD / "shot.toml").read_text().replace("scene.usda", name))
        before = snapshot(shot)
        one_error_line(sim(shot, shot), str(shot / name), "a layer of the scene", "another --out")
        assert snapshot(shot) == before


def test09c_generated_output_holds_files_snowpipe_did_not_write(tmp_path: Path) -> None:
    """A folder of the user's own with a stats.json (or frames/) in it is not overwritten."""
    target = tmp_path / "mine"
    (target / "frames").mkdir(parents=True)
    (target / "stats.json").write_text('{"mine": 1}')
    (target / "frames" / "notes.txt").write_text("keep")
    before = snapshot(target)
    one_error_line(sim(GOOD, target), str(target), "stats.json, frames", "snowpipe did not write")
    assert snapshot(target) == before


def test09d_generated_published_frames_without_a_checkpoint(out: Path) -> None:
    """Frames published, then the checkpoint deleted (to save disk): other settings must not
    replace the frames silently; --restart does."""
    shutil.rmtree(out / "checkpoint")
    before = snapshot(out)
    one_error_line(sim(GOOD, out, "--set", "snow.temperature_c=-8"), str(out), "no checkpoint", "--restart")
    assert snapshot(out) == before
    run = sim(GOOD, out, "--set", "snow.temperature_c=-8", "--restart")
    assert run.returncode == 0, run.stderr


def test09e_generated_refused_restart_keeps_the_checkpoint(out: Path) -> None:
    """--restart discards the checkpoint only once the run is accepted: a typo in the scene
    path, or a guard rail, leaves the folder as it was."""
    before = snapshot(out)
    one_error_line(sim(GOOD, out, "--restart", "--set", "shot.scene=typo.usda"), "typo.usda", "not found")
    one_error_line(sim(GOOD, out, "--restart", "--set", "snow.package_radius_m=0.0001"), "snow.package_radius_m")
    assert snapshot(out) == before


@pytest.mark.parametrize("extra, fragments", [
    (("--set", "shot.name=.."), ("shot.name", "'..'", "not only dots")),
    (("--set", "shot.name=."), ("shot.name", "'.'", "not only dots")),
    (("--set", "snow.seed=18446744073709551616"), ("snow.seed", "18446744073709551616")),
    (("--set", "shot.frames=[0,2147483647]"), ("shot.frames", "2147483647", "1000000")),
    (("--set", "grid.voxel_size_m=1e-160"), ("grid.voxel_size_m", "1e-160")),
    (("--set", "grid.voxel_size_m=1e300"), ("grid.voxel_size_m", "1e+300")),
    (("--threads", "99999999999999999999"), ("--threads", "99999999999999999999")),
    (("--out", ""), ("--out", "empty")),
])
def test09f_generated_values_out_of_any_range(extra: tuple[str, ...], fragments: tuple[str, ...], tmp_path: Path) -> None:
    """Values the schema and the flags take in principle but the core cannot hold (64-bit seed,
    32-bit frame counts, voxel counts that overflow), a name of dots that would put the output
    in the working folder, and an empty --out: each is bad input (one line, exit 2), not an
    internal error, and writes nothing."""
    args = [sys.executable, "-m", "snowpipe", "sim", str(GOOD), "-q", *extra]
    if "--out" not in extra:
        args += ["--out", str(tmp_path / "out")]
    run = subprocess.run(args, cwd=tmp_path, capture_output=True, text=True, timeout=300)
    one_error_line(run, *fragments)
    assert list(tmp_path.iterdir()) == []


def test09g_a_refused_run_leaves_no_new_output_folder(tmp_path: Path) -> None:
    """A run refused after the folder was made (the scene is missing; a guard rail) removes the
    empty folder it made, and leaves a folder that was there before."""
    fresh = tmp_path / "fresh" / "out"
    one_error_line(sim(CORPUS / "missing_scene", fresh), "missing.usda", "not found")
    one_error_line(sim(GOOD, fresh, "--set", "snow.package_radius_m=0.0001"), "snow.package_radius_m")
    assert not fresh.exists()
    kept = tmp_path / "kept"
    kept.mkdir()
    one_error_line(sim(CORPUS / "missing_scene", kept), "missing.usda")
    assert kept.is_dir()


# --- fuzz: mesh ingest and scan conversion -------------------------------------------------

_finite = st.floats(-10.0, 10.0, allow_nan=False, width=32)
_special = st.sampled_from([math.nan, math.inf, -math.inf])
_counter = itertools.count()


@st.composite
def meshes(draw: st.DrawFn) -> tuple[str, list[tuple[float, float, float]], list[int], list[int]]:
    """A third each, with its kind: well-formed ("valid": finite points, faces of 3-5 valid
    indices, so scan conversion runs), non-finite points in a well-formed mesh ("nonfinite"), and
    arbitrary counts / indices ("topology")."""
    kind = draw(st.sampled_from(["valid", "nonfinite", "topology"]))
    n = draw(st.integers(3, 8) if kind != "topology" else st.integers(0, 8))
    points = [tuple(draw(_finite) for _ in range(3)) for _ in range(n)]
    if kind == "nonfinite":
        i, axis = draw(st.integers(0, n - 1)), draw(st.integers(0, 2))
        points[i] = tuple(draw(_special) if k == axis else points[i][k] for k in range(3))
    if kind == "topology":
        counts = draw(st.lists(st.integers(-1, 6), max_size=5))
        indices = draw(st.lists(st.integers(-2, 10), max_size=16))
    else:
        counts = draw(st.lists(st.integers(3, 5), min_size=1, max_size=4))
        indices = [draw(st.integers(0, n - 1)) for _ in range(sum(counts))]
    return kind, points, counts, indices


def _write_mesh(folder: Path, points: list, counts: list[int], indices: list[int], up: str) -> Path:
    from pxr import Gf, Sdf, Usd, UsdGeom, Vt

    path = folder / f"mesh{next(_counter)}.usda"  # a new name each time: no layer-registry reuse
    stage = Usd.Stage.CreateNew(str(path))
    UsdGeom.SetStageUpAxis(stage, up)
    UsdGeom.SetStageMetersPerUnit(stage, 1.0)
    mesh = UsdGeom.Mesh.Define(stage, Sdf.Path("/M"))
    mesh.CreatePointsAttr(Vt.Vec3fArray([Gf.Vec3f(*p) for p in points]))
    mesh.CreateFaceVertexCountsAttr(Vt.IntArray(counts))
    mesh.CreateFaceVertexIndicesAttr(Vt.IntArray(indices))
    stage.GetRootLayer().Save()
    return path


def test10_fuzz_mesh_ingest_and_scan_conversion(tmp_path: Path) -> None:
    """Ingest either refuses a mesh with a one-line SnowpipeError naming the file, or gives finite
    points and in-range triangles that the native scan conversion takes. A well-formed mesh with
    a face of three different points must take the second way (faces that repeat a point have no
    area and are dropped, so a mesh of only those has nothing to collide with), and a non-finite
    point the first (the strategy's own definitions), so neither branch can go unexercised."""
    from snowpipe import _native
    from snowpipe.exceptions import SnowpipeError
    from snowpipe.ingest import load_scene

    seen: dict[str, set[str]] = {"refused": set(), "scan-converted": set()}

    @settings(max_examples=150, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.too_slow])
    @given(mesh=meshes(), up=st.sampled_from(["Y", "Z"]))
    def case(mesh: tuple, up: str) -> None:
        kind, points, counts, indices = mesh
        path = _write_mesh(tmp_path, points, counts, indices, up)
        starts = np.cumsum([0, *counts])[:-1]
        has_area = kind == "valid" and any(  # the fan (c0, ck, ck+1) of each face
            len({indices[start], indices[start + k], indices[start + k + 1]}) == 3
            for start, count in zip(starts, counts) for k in range(1, count - 1))
        try:
            geometry = load_scene(path)
        except SnowpipeError as exc:
            assert str(path) in str(exc) and "\n" not in str(exc)
            assert not has_area, f"a well-formed mesh was refused: {exc}"
            seen["refused"].add(kind)
            return
        assert kind != "nonfinite", "a mesh with a non-finite point was accepted"
        assert np.all(np.isfinite(geometry.points))
        assert geometry.triangles.size and geometry.triangles.min() >= 0
        assert geometry.triangles.max() < len(geometry.points)
        lo, hi = geometry.bounds()
        voxel = max(float(np.max(hi - lo)) / 8.0, 0.05)
        phi, *_ = _native.scan_convert(
            np.ascontiguousarray(geometry.points, dtype=np.float64),
            np.ascontiguousarray(geometry.triangles, dtype=np.int32), voxel, 3, 0.5 * voxel)
        event("scan-converted")
        assert phi.voxel_size == pytest.approx(voxel)
        seen["scan-converted"].add(kind)

    case()
    assert "valid" in seen["scan-converted"] and "nonfinite" in seen["refused"], seen
