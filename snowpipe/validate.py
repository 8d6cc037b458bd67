"""Validate a published output folder: USD validators, mesh topology, VDBs, frame coverage.

``validate_output(OUT)`` opens ``shot_snow.usda`` and ``snow.usda`` and checks, at every
frame from the assembly's start to end time code:

* the UsdCore, UsdGeom and UsdUtils validators from ``UsdValidation.ValidationRegistry``;
* every frame has a layer ``frames/snow.NNNN.usdc`` and a clip in ``snow.usda``;
* each snow mesh sample is well formed (``snowpipe.publish.mesh_problems``) and inside its extent;
* every VDB a volume field points at exists, opens with ``vdb_print -l`` and holds the grids
  ``snow`` and ``surface`` (plus any other fieldName that points at it);
* no sim left the folder half republished (``snowpipe.plumbing.lock.check_published``).

Problems make the folder unusable; warnings are what ``--strict`` also fails on.
"""
from __future__ import annotations

import logging
import re
import shutil
import subprocess
from collections import defaultdict
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from pxr import Sdf, Tf, Usd, UsdGeom, UsdValidation, UsdVol

from snowpipe.exceptions import OutputError, one_line
from snowpipe.plumbing.lock import check_published
from snowpipe.publish.layout import (FIELD_NAMES, FRAMES_DIR, frame_layer_path, frame_ranges, shot_layer_path,
                                     snow_layer_path)
from snowpipe.publish.stats import stats_problem
from snowpipe.publish.usd import SNOW_PRIM_PATH, mesh_problems, reload_layers_under

log = logging.getLogger(__name__)

VALIDATOR_KEYWORDS = ("UsdCoreValidators", "UsdGeomValidators", "UsdUtilsValidators")
VDB_PRINT_TIMEOUT_S = 120
_ANSI_ESCAPE = re.compile(r"\x1b\[[0-9;]*m")


@dataclass
class ValidationReport:
    """What ``validate_output`` found; ``ok`` means no problems (warnings allowed)."""

    out_dir: Path
    problems: list[str] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)
    time_codes_checked: int = 0
    meshes_checked: int = 0  # mesh samples: one per mesh prim per time code
    vdbs_checked: int = 0  # distinct VDB files opened with vdb_print
    frame_layers_checked: int = 0

    @property
    def ok(self) -> bool:
        return not self.problems

    def format(self, max_listed: int | None = 20) -> str:
        """A short human report: a summary line, then up to ``max_listed`` problems and warnings.

        ``max_listed=None`` lists everything (a broken 1000-frame shot repeats itself).
        """
        verdict = "OK" if self.ok else f"{len(self.problems)} problem(s)"
        lines = [
            f"{self.out_dir}: {verdict}, {len(self.warnings)} warning(s); checked "
            f"{self.time_codes_checked} time codes, {self.frame_layers_checked} frame layers, "
            f"{self.meshes_checked} mesh samples, {self.vdbs_checked} VDB files"
        ]
        for kind, items in (("problem", self.problems), ("warning", self.warnings)):
            shown = items if max_listed is None else items[:max_listed]
            lines += [f"  {kind}: {text}" for text in shown]
            if len(shown) < len(items):
                lines.append(f"  ... and {len(items) - len(shown)} more {kind}s (-v lists all)")
        return "\n".join(lines)

    def _problem(self, text: str) -> None:
        if text not in self.problems:
            self.problems.append(text)

    def _warning(self, text: str) -> None:
        if text not in self.warnings:
            self.warnings.append(text)


def is_output_folder(out_dir: Path) -> bool:
    """A folder snowpipe published into: it has an assembly or a frames/ folder."""
    out_dir = Path(out_dir)
    return out_dir.is_dir() and any(
        p.exists() for p in (shot_layer_path(out_dir), snow_layer_path(out_dir), out_dir / FRAMES_DIR)
    )


def validate_output(out_dir: Path) -> ValidationReport:
    """Check a published output folder; see the module docstring for what is checked.

    @throw OutputError  ``out_dir`` is not a snowpipe output folder (names the path).
    """
    out_dir = Path(out_dir)
    if not is_output_folder(out_dir):
        raise OutputError(
            f"{out_dir}: not a snowpipe output folder (no shot_snow.usda, snow.usda or frames/)"
        )
    report = ValidationReport(out_dir)
    try:
        check_published(out_dir)
    except OutputError as exc:
        report._problem(str(exc))
    stats = stats_problem(out_dir)
    if stats is not None:  # render, dailies and handoff read it
        report._problem(f"{stats}; rerun the same `snowpipe sim` to write it again from the checkpoint")
    reload_layers_under(out_dir)  # judge the files on disk, not copies this process holds
    shot_stage = _open_stage(shot_layer_path(out_dir), report)
    snow_stage = _open_stage(snow_layer_path(out_dir), report)
    frames = _frame_range(snow_stage or shot_stage, report)
    report.time_codes_checked = len(frames)
    time_codes = [Usd.TimeCode(f) for f in frames]

    for stage in (shot_stage, snow_stage):
        if stage is not None:
            _run_usd_validators(stage, time_codes, report)
    present = _check_frame_layers(out_dir, frames, snow_stage, report)
    if snow_stage is not None:
        # A frame without its layer is already a problem; its empty samples would only echo it.
        sampled = [Usd.TimeCode(f) for f in frames if f in present]
        _check_meshes(snow_stage, sampled, report)
        _check_volumes(out_dir, snow_stage, sampled, report)
    log.info("validated %s: %d problems, %d warnings", out_dir, len(report.problems), len(report.warnings))
    return report


def vdb_grid_names(path: Path) -> list[str]:
    """Grid names in a VDB file, read with ``vdb_print -l``.

    vdb_print exits 0 even on an unreadable file and prints its error on stdout, so any
    "ERROR" line counts as a failure.

    @throw OutputError  the file does not open as a VDB, or vdb_print is missing or hangs.
    """
    tool = shutil.which("vdb_print")
    if tool is None:
        raise OutputError(f"{path}: cannot check: vdb_print is not on PATH")
    try:
        result = subprocess.run(
            [tool, "-l", str(path)], capture_output=True, text=True, timeout=VDB_PRINT_TIMEOUT_S
        )
    except subprocess.TimeoutExpired:
        raise OutputError(f"{path}: vdb_print took over {VDB_PRINT_TIMEOUT_S} s") from None
    output = _ANSI_ESCAPE.sub("", result.stdout + "\n" + result.stderr)
    errors = [line.strip() for line in output.splitlines() if "ERROR" in line]
    if result.returncode != 0 or errors:
        reason = errors[0] if errors else f"vdb_print exited {result.returncode}"
        raise OutputError(f"{path}: not a readable VDB: {reason}")
    return [m.group(1).strip() for m in re.finditer(r"^Name: (.+)$", output, re.MULTILINE)]


def _open_stage(path: Path, report: ValidationReport) -> Usd.Stage | None:
    if not path.is_file():
        report._problem(f"{path}: missing")
        return None
    try:
        stage = Usd.Stage.Open(str(path), Usd.Stage.LoadAll)
    except Tf.ErrorException as exc:
        report._problem(f"{path}: does not open: {str(exc).strip().splitlines()[-1]}")
        return None
    if stage is None:
        report._problem(f"{path}: does not open")
    return stage


def _frame_range(stage: Usd.Stage | None, report: ValidationReport) -> list[int]:
    if stage is None:
        return []
    if not stage.HasAuthoredTimeCodeRange():
        report._problem(f"{stage.GetRootLayer().realPath}: no startTimeCode/endTimeCode")
        return []
    start, end = stage.GetStartTimeCode(), stage.GetEndTimeCode()
    if start != int(start) or end != int(end) or end < start:
        report._problem(f"{stage.GetRootLayer().realPath}: time codes {start}-{end} are not a frame range")
        return []
    return list(range(int(start), int(end) + 1))


def usd_validation(stage: Usd.Stage, time_codes: list[Usd.TimeCode]) -> tuple[list[str], list[str]]:
    """(errors, warnings) of the UsdCore, UsdGeom and UsdUtils validators over ``stage``.

    Each is ``<root layer name>: <validator>: <message> [<prim paths>]``.
    """
    name = Path(stage.GetRootLayer().realPath).name
    # The keywords= form: a bare list of strings would be taken for TfType names.
    context = UsdValidation.ValidationContext(keywords=list(VALIDATOR_KEYWORDS))
    errors: list[str] = []
    warnings: list[str] = []
    for error in context.Validate(stage, time_codes):
        sites = ", ".join(str(s.GetPrim().GetPath()) for s in error.GetSites() if s.IsPrim())
        text = f"{name}: {error.GetName()}: {error.GetMessage()}" + (f" [{sites}]" if sites else "")
        if error.GetType() == UsdValidation.ValidationErrorType.Error:
            errors.append(text)
        elif error.GetType() == UsdValidation.ValidationErrorType.Warn:
            warnings.append(text)
        else:
            log.info("%s", text)
    return errors, warnings


def _run_usd_validators(stage: Usd.Stage, time_codes: list[Usd.TimeCode], report: ValidationReport) -> None:
    try:
        errors, warnings = usd_validation(stage, time_codes)
    except Tf.ErrorException as exc:  # a layer it reaches is corrupt: a finding, not a crash
        report._problem(f"{stage.GetRootLayer().realPath}: USD cannot read the stage: {one_line(str(exc))}")
        return
    for text in errors:
        report._problem(text)
    for text in warnings:
        report._warning(text)


def _check_frame_layers(
    out_dir: Path, frames: list[int], snow_stage: Usd.Stage | None, report: ValidationReport
) -> set[int]:
    """Each frame has its layer on disk and a clip in snow.usda, and every clip resolves. A frame
    with neither (a ``--frames`` run publishes only its range) is a warning, not a problem.

    Returns the frames whose layer exists.
    """
    prim = snow_stage.GetPrimAtPath(SNOW_PRIM_PATH) if snow_stage is not None else None
    clips = Usd.ClipsAPI(prim) if prim else None
    has_clips = clips is not None and bool(clips.GetClipAssetPaths())
    clip_times = {float(time) for time, _ in clips.GetClipActive()} if has_clips else set()
    present: set[int] = set()
    unpublished: list[int] = []
    for frame in frames:
        path = frame_layer_path(out_dir, frame)
        report.frame_layers_checked += 1
        if not path.is_file():
            if has_clips and float(frame) not in clip_times:
                unpublished.append(frame)
            else:
                report._problem(f"frame {frame}: missing layer {path}")
            continue
        try:
            Sdf.Layer.FindOrOpen(str(path))
        except Tf.ErrorException as exc:
            report._problem(f"frame {frame}: {path} is not a readable USD layer ({one_line(str(exc))})")
            continue
        present.add(frame)
        if has_clips and float(frame) not in clip_times:
            report._problem(f"frame {frame}: no clip in {snow_layer_path(out_dir)} (rerun `snowpipe sim` to "
                            f"reassemble snow.usda)")
    if unpublished:
        report._warning(f"frames {frame_ranges(unpublished)} of the shot's {frames[0]}-{frames[-1]} are not published "
                        f"(a `sim --frames` run; the stage holds no snow there)")
    if snow_stage is None:
        return present
    if not has_clips:
        report._problem(f"{snow_layer_path(out_dir)}: {SNOW_PRIM_PATH} has no value clips")
        return present
    for asset in clips.GetClipAssetPaths():
        path = (out_dir / asset.path).resolve()
        if not path.is_file():
            report._problem(f"{snow_layer_path(out_dir)}: clip @{asset.path}@ does not resolve: missing layer {path}")
    return present


def _check_meshes(stage: Usd.Stage, time_codes: list[Usd.TimeCode], report: ValidationReport) -> None:
    snow = stage.GetPrimAtPath(SNOW_PRIM_PATH)
    if not snow:
        report._problem(f"{stage.GetRootLayer().realPath}: no {SNOW_PRIM_PATH} prim")
        return
    for prim in Usd.PrimRange(snow):
        if not prim.IsA(UsdGeom.Mesh):
            continue
        mesh = UsdGeom.Mesh(prim)
        for time in time_codes:
            report.meshes_checked += 1
            frame = int(time.GetValue())
            points = mesh.GetPointsAttr().Get(time)
            if points is None:
                report._problem(f"frame {frame}: {prim.GetPath()} has no points")
                continue
            found = mesh_problems(
                _array(points, np.float32),
                _array(mesh.GetFaceVertexCountsAttr().Get(time), np.int64),
                _array(mesh.GetFaceVertexIndicesAttr().Get(time), np.int64),
                _array(mesh.GetNormalsAttr().Get(time), np.float32),
                _extent(mesh, time, len(points), frame, report),
            )
            for text in found:
                report._problem(f"frame {frame}: {prim.GetPath()}: {text}")


def _extent(
    mesh: UsdGeom.Mesh, time: Usd.TimeCode, point_count: int, frame: int, report: ValidationReport
) -> np.ndarray | None:
    extent = mesh.GetExtentAttr().Get(time)
    if extent is None:
        if point_count:
            report._problem(f"frame {frame}: {mesh.GetPath()} has points but no extent")
        return None
    return np.asarray(extent, dtype=np.float64)


def _array(value: object, dtype: type) -> np.ndarray:
    """A Vt array (or an unauthored None) as numpy; int64 so bad indices cannot wrap."""
    return np.asarray(value if value is not None else [], dtype=dtype)


def _check_volumes(
    out_dir: Path, stage: Usd.Stage, time_codes: list[Usd.TimeCode], report: ValidationReport
) -> None:
    """Every field file exists for every frame and holds the grids that point at it."""
    wanted_grids: dict[Path, set[str]] = defaultdict(lambda: set(FIELD_NAMES))
    for prim in Usd.PrimRange(stage.GetPrimAtPath(SNOW_PRIM_PATH)):
        if not prim.IsA(UsdVol.Volume):
            continue
        fields = UsdVol.Volume(prim).GetFieldPaths()
        for name in FIELD_NAMES:
            if name not in fields:
                report._problem(f"{prim.GetPath()}: no field relationship {name!r}")
        for field_path in fields.values():
            asset = UsdVol.OpenVDBAsset(stage.GetPrimAtPath(field_path))
            if not asset:
                report._problem(f"{prim.GetPath()}: field {field_path} is not an OpenVDBAsset")
                continue
            grid = asset.GetFieldNameAttr().Get() or field_path.name
            for time in time_codes:
                file_path = asset.GetFilePathAttr().Get(time)
                frame = int(time.GetValue())
                if file_path is None or not file_path.path:
                    report._problem(f"frame {frame}: {field_path} has no filePath")
                elif not file_path.resolvedPath:
                    # Unresolved, USD drops the anchor; frame layers anchor it at frames/.
                    expected = (frame_layer_path(out_dir, frame).parent / file_path.path).resolve()
                    report._problem(f"frame {frame}: {field_path}: missing VDB @{file_path.path}@ ({expected})")
                else:
                    wanted_grids[Path(file_path.resolvedPath)].add(grid)
    if wanted_grids and shutil.which("vdb_print") is None:
        report._warning("vdb_print is not on PATH: VDB contents were not checked, only that they exist")
        return
    for path in sorted(wanted_grids):
        report.vdbs_checked += 1
        try:
            grids = set(vdb_grid_names(path))
        except OutputError as exc:
            report._problem(str(exc))
            continue
        missing = sorted(wanted_grids[path] - grids)
        if missing:
            report._problem(f"{path}: no grid(s) {', '.join(missing)} (has {', '.join(sorted(grids)) or 'none'})")
