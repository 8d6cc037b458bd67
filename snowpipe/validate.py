"""Validate a published output folder: USD validators, composition, mesh topology, VDBs, frame coverage.

``validate_output(OUT)`` opens ``shot_snow.usda`` and ``snow.usda`` and checks, at every
frame from the assembly's start to end time code:

* the UsdCore, UsdGeom and UsdUtils validators from ``UsdValidation.ValidationRegistry``;
* the snow composes in the stage lighting opens: ``shot_snow.usda``'s layer stack holds
  ``snow.usda``, and /Snow, the Mesh /Snow/Mesh (with snow.usda's points) and the Volume
  /Snow/Volume are defined and active there;
* every frame has a layer ``frames/snow.NNNN.usdc`` and a clip in ``snow.usda``, and the clips'
  ``active`` and ``times`` send each published frame to its own layer at its own time code;
* ``upAxis`` and ``metersPerUnit`` of ``shot_snow.usda``, ``snow.usda``, ``snow.topology.usda``
  and every frame layer are the input scene's (or, with the scene out of reach, ``stats.json``'s),
  and so are those ``snow.manifest.usda`` authors;
* each snow mesh sample is well formed (``snowpipe.publish.mesh_problems``) and inside its extent,
  and every snow mesh, composed and in each frame layer, is ``rightHanded``;
* every VDB a volume field points at exists, opens with ``vdb_print -l -m``, holds the grids
  ``snow`` and ``surface`` (plus any other fieldName that points at it) with the class the field
  names, and its metadata is that frame's, shot's and units' (``snowpipe.validate_vdb``);
* no sim left the folder half republished (``snowpipe.plumbing.lock.check_published``).

Problems make the folder unusable; warnings are what ``--strict`` also fails on. Text that USD
or a tool supplies is quoted through ``quote_external``: one short printable line.
"""
from __future__ import annotations

import bisect
import logging
import math
import shutil
from collections import defaultdict
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from pxr import Sdf, Tf, Usd, UsdGeom, UsdUtils, UsdValidation, UsdVol

from snowpipe.exceptions import OutputError
from snowpipe.plumbing.lock import check_published
from snowpipe.publish.layout import (FIELD_NAMES, FRAMES_DIR, SNOW_LAYER_NAME, frame_layer_path, frame_ranges,
                                     shot_layer_path, snow_layer_path)
from snowpipe.publish.stats import load_stats
from snowpipe.publish.usd import MESH_PRIM_PATH, SNOW_PRIM_PATH, VOLUME_PRIM_PATH, mesh_problems, reload_layers_under
from snowpipe.validate_vdb import (VDB_PRINT_TIMEOUT_S, VdbExpectation, quote_external, vdb_grid_names, vdb_info,
                                   vdb_problems)

__all__ = ["VDB_PRINT_TIMEOUT_S", "ValidationReport", "VdbUse", "is_output_folder", "usd_validation",
           "validate_output", "vdb_grid_names", "vdb_uses"]

log = logging.getLogger(__name__)

VALIDATOR_KEYWORDS = ("UsdCoreValidators", "UsdGeomValidators", "UsdUtilsValidators")
#: Validator messages embed the asset paths a reader needs, so they get more room than a tool's error.
_VALIDATOR_QUOTE_LIMIT = 400


@dataclass(frozen=True)
class Units:
    """The stage frame every published layer must carry, and where it was read."""

    up_axis: str
    meters_per_unit: float
    source: str  # "the scene /path/scene.usda" or "stats.json's scene"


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
    published, stats = load_stats(out_dir)
    if stats is not None:  # render, dailies and handoff read it
        report._problem(f"{stats}; rerun the same `snowpipe sim` to write it again from the checkpoint")
    reload_layers_under(out_dir)  # judge the files on disk, not copies this process holds
    shot_stage = _open_stage(shot_layer_path(out_dir), report)
    snow_stage = _open_stage(snow_layer_path(out_dir), report)
    frames = _frame_range(snow_stage or shot_stage, report)
    report.time_codes_checked = len(frames)
    time_codes = [Usd.TimeCode(f) for f in frames]
    units = _expected_units(out_dir, shot_stage, published)

    for stage in (shot_stage, snow_stage):
        if stage is not None:
            _run_usd_validators(stage, time_codes, report)
    present = _check_frame_layers(out_dir, frames, snow_stage, report)
    _check_clip_mapping(out_dir, snow_stage, sorted(present), report)
    _check_layer_metadata(out_dir, sorted(present), units, report)
    if snow_stage is not None:
        # A frame without its layer is already a problem; its empty samples would only echo it.
        sampled = [Usd.TimeCode(f) for f in frames if f in present]
        _check_meshes(snow_stage, sampled, report)
        _check_shot_composes(out_dir, shot_stage, snow_stage, sampled, report)
        _check_volumes(out_dir, snow_stage, sampled, _vdb_expectation(published, units), report)
    log.info("validated %s: %d problems, %d warnings", out_dir, len(report.problems), len(report.warnings))
    return report


def _open_stage(path: Path, report: ValidationReport) -> Usd.Stage | None:
    if not path.is_file():
        report._problem(f"{path}: missing")
        return None
    try:
        stage = Usd.Stage.Open(str(path), Usd.Stage.LoadAll)
    except Tf.ErrorException as exc:
        lines = str(exc).strip().splitlines() or [type(exc).__name__]
        report._problem(f"{path}: does not open: {quote_external(lines[-1])}")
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
        message = quote_external(error.GetMessage(), _VALIDATOR_QUOTE_LIMIT)
        text = f"{name}: {error.GetName()}: {message}" + (f" [{quote_external(sites)}]" if sites else "")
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
        report._problem(f"{stage.GetRootLayer().realPath}: USD cannot read the stage: {quote_external(str(exc))}")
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
            report._problem(f"frame {frame}: {path} is not a readable USD layer ({quote_external(str(exc))})")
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


def _check_clip_mapping(out_dir: Path, snow_stage: Usd.Stage | None, frames: list[int],
                        report: ValidationReport) -> None:
    """At each published frame, the clip ``active`` picks that frame's own layer and ``times``
    reads it at its own time code: a wrong entry shows another frame's snow, and no validator
    looks at what the clips say."""
    prim = snow_stage.GetPrimAtPath(SNOW_PRIM_PATH) if snow_stage is not None else None
    if not prim:
        return
    clips = Usd.ClipsAPI(prim)
    assets = list(clips.GetClipAssetPaths())
    active = sorted((float(time), int(index)) for time, index in clips.GetClipActive())
    times = [(float(stage_time), float(clip_time)) for stage_time, clip_time in clips.GetClipTimes()]
    if not assets or not active:
        return  # _check_frame_layers reports a prim without clips
    layer = snow_layer_path(out_dir)
    starts = [time for time, _ in active]
    for frame in frames:
        if float(frame) not in starts:
            continue  # _check_frame_layers reports a frame without a clip
        # USD's rule: the entry with the latest stage time at or before the frame is active.
        index = active[bisect.bisect_right(starts, float(frame)) - 1][1]
        own = frame_layer_path(out_dir, frame)
        if not 0 <= index < len(assets):
            report._problem(f"{layer}: clip active ({frame}, {index}) at frame {frame} names no clip "
                            f"(there are {len(assets)})")
        elif (out_dir / assets[index].path).resolve() != own.resolve():
            report._problem(f"{layer}: clip active ({frame}, {index}) shows @{assets[index].path}@ at frame {frame}, "
                            f"not its own layer {own.relative_to(out_dir)}")
        clip_time = _clip_time(times, float(frame))
        if clip_time != float(frame):
            report._problem(f"{layer}: clip times map frame {frame} to time {clip_time:g} of its clip, "
                            f"not {frame} (the frame layer's own time code)")


def _clip_time(times: list[tuple[float, float]], stage_time: float) -> float:
    """The clip time ``times`` gives ``stage_time``, as USD reads it: none authored is the stage
    time, linear between entries, held past the ends, and the later of two entries at one time."""
    if not times:
        return stage_time
    at = [clip for stage, clip in times if stage == stage_time]
    if at:
        return at[-1]
    before = [(s, c) for s, c in times if s < stage_time]
    after = [(s, c) for s, c in times if s > stage_time]
    if not before:
        return after[0][1]
    if not after:
        return before[-1][1]
    (s0, c0), (s1, c1) = before[-1], after[0]
    return c0 + (c1 - c0) * (stage_time - s0) / (s1 - s0)


def _expected_units(out_dir: Path, shot_stage: Usd.Stage | None, published: dict[str, Any]) -> Units | None:
    """The input scene's upAxis and metersPerUnit, which publish copies into every layer it
    writes; stats.json's record of them when the scene cannot be read; None when neither is known."""
    if shot_stage is not None:
        root = shot_stage.GetRootLayer()
        for sub in root.subLayerPaths:
            path = Path(root.ComputeAbsolutePath(sub))
            if path.resolve() == snow_layer_path(out_dir).resolve():
                continue
            try:
                # Metadata only: a production scene can be gigabytes.
                scene = Sdf.Layer.OpenAsAnonymous(str(path), True)
            except Tf.ErrorException:
                scene = None
            if scene is not None:
                up_axis, meters_per_unit = _layer_units(scene)
                return Units(up_axis or UsdGeom.GetFallbackUpAxis(),
                             meters_per_unit or UsdGeom.LinearUnits.centimeters, f"the scene {path}")
    scene_record = published.get("scene")
    if isinstance(scene_record, dict):
        up_axis, meters_per_unit = scene_record.get("up_axis"), scene_record.get("meters_per_unit")
        if isinstance(up_axis, str) and isinstance(meters_per_unit, (int, float)):
            return Units(up_axis, float(meters_per_unit), "stats.json's scene")
    return None


def _layer_units(layer: Sdf.Layer) -> tuple[str | None, float | None]:
    """A layer's own authored (upAxis, metersPerUnit); None where it authors none."""
    root = layer.pseudoRoot
    up_axis = root.GetInfo(UsdGeom.Tokens.upAxis) if root.HasInfo(UsdGeom.Tokens.upAxis) else None
    mpu = root.GetInfo(UsdGeom.Tokens.metersPerUnit) if root.HasInfo(UsdGeom.Tokens.metersPerUnit) else None
    return (str(up_axis) if up_axis is not None else None), (float(mpu) if mpu is not None else None)


def _check_layer_metadata(out_dir: Path, frames: list[int], units: Units | None, report: ValidationReport) -> None:
    """Every layer publish wrote carries the scene's upAxis and metersPerUnit (USD takes a stage's
    units from its root layer only and never converts a sublayer or clip, so one that differs is
    silently read wrong), and each frame layer's mesh is rightHanded. Frame layers that share a
    fault are one line."""
    faults: dict[str, list[int]] = defaultdict(list)
    for frame in frames:
        layer = _find_layer(frame_layer_path(out_dir, frame))
        if layer is None:
            continue
        faults_of = _unit_faults(layer, units)
        orientation = layer.GetAttributeAtPath(MESH_PRIM_PATH.AppendProperty(UsdGeom.Tokens.orientation))
        if orientation is not None and orientation.default not in (None, UsdGeom.Tokens.rightHanded):
            faults_of.append(f"{MESH_PRIM_PATH} orientation is {quote_external(str(orientation.default))}, "
                             f"expected rightHanded (normals point out of the snow)")
        for fault in faults_of:
            faults[fault].append(frame)
    for fault, bad in faults.items():
        where = frame_layer_path(out_dir, bad[0]) if len(bad) == 1 else \
            f"{out_dir / FRAMES_DIR}/snow.NNNN.usdc of frames {frame_ranges(bad)}"
        report._problem(f"{where}: {fault}")
    if units is None:
        return
    topology = out_dir / UsdUtils.GenerateClipTopologyName(SNOW_LAYER_NAME)
    manifest = out_dir / UsdUtils.GenerateClipManifestName(SNOW_LAYER_NAME)
    for path in (shot_layer_path(out_dir), snow_layer_path(out_dir), topology, manifest):
        layer = _find_layer(path)
        # The manifest holds no geometry, and older publishes wrote it without units.
        faults = _unit_faults(layer, units, required=path != manifest) if layer is not None else []
        for fault in faults:
            report._problem(f"{path}: {fault}")


def _unit_faults(layer: Sdf.Layer, units: Units | None, required: bool = True) -> list[str]:
    """How ``layer``'s own upAxis and metersPerUnit differ from ``units``; with ``required``
    False an unauthored value is no fault."""
    if units is None:
        return []
    up_axis, meters_per_unit = _layer_units(layer)
    faults = []
    if up_axis != units.up_axis and (up_axis is not None or required):
        found = "not authored" if up_axis is None else f"is {quote_external(up_axis)}"
        faults.append(f"upAxis {found}, expected {units.up_axis} ({units.source})")
    if (meters_per_unit is None and required) or (
            meters_per_unit is not None and not math.isclose(meters_per_unit, units.meters_per_unit, rel_tol=1e-9)):
        found = "not authored" if meters_per_unit is None else f"is {meters_per_unit:g}"
        faults.append(f"metersPerUnit {found}, expected {units.meters_per_unit:g} ({units.source})")
    return faults


def _find_layer(path: Path) -> Sdf.Layer | None:
    """The layer at ``path`` if it opens; a missing or unreadable one is reported elsewhere."""
    if not path.is_file():
        return None
    try:
        return Sdf.Layer.FindOrOpen(str(path))
    except Tf.ErrorException:
        return None


def _check_shot_composes(out_dir: Path, shot_stage: Usd.Stage | None, snow_stage: Usd.Stage,
                         time_codes: list[Usd.TimeCode], report: ValidationReport) -> None:
    """The snow is in the stage lighting opens: ``shot_snow.usda`` without its snow sublayer is a
    valid, empty-of-snow stage that no validator objects to."""
    if shot_stage is None:
        return
    shot = shot_layer_path(out_dir)
    snow_file = snow_layer_path(out_dir).resolve()
    stack = {Path(layer.realPath).resolve() for layer in shot_stage.GetLayerStack(False) if layer.realPath}
    if snow_file not in stack:
        report._problem(f"{shot}: {SNOW_LAYER_NAME} is not in its layer stack (no @./{SNOW_LAYER_NAME}@ "
                        f"sublayer): the shot stage holds no snow")
        return
    for path, schema in ((SNOW_PRIM_PATH, UsdGeom.Xformable), (MESH_PRIM_PATH, UsdGeom.Mesh),
                         (VOLUME_PRIM_PATH, UsdVol.Volume)):
        prim = shot_stage.GetPrimAtPath(path)
        if not prim or not prim.IsDefined():
            report._problem(f"{shot}: {path} does not compose on the shot stage (no prim defines it)")
            return
        if not prim.IsActive():
            report._problem(f"{shot}: {path} is deactivated on the shot stage")
            return
        if not prim.IsA(schema):
            report._problem(f"{shot}: {path} is a {prim.GetTypeName() or 'typeless prim'} on the shot stage, "
                            f"not a {schema.__name__}")
            return
    if time_codes:
        # One frame is enough to see a stronger opinion hiding snow.usda's mesh.
        time = time_codes[-1]
        shot_points = UsdGeom.Mesh(shot_stage.GetPrimAtPath(MESH_PRIM_PATH)).GetPointsAttr().Get(time)
        snow_points = UsdGeom.Mesh(snow_stage.GetPrimAtPath(MESH_PRIM_PATH)).GetPointsAttr().Get(time)
        shot_count, snow_count = len(shot_points or []), len(snow_points or [])
        if shot_count != snow_count:
            report._problem(f"{shot}: {MESH_PRIM_PATH} has {shot_count} points at frame {int(time.GetValue())} on "
                            f"the shot stage but {snow_count} in {SNOW_LAYER_NAME}: another layer overrides the snow")


def _check_meshes(stage: Usd.Stage, time_codes: list[Usd.TimeCode], report: ValidationReport) -> None:
    snow = stage.GetPrimAtPath(SNOW_PRIM_PATH)
    if not snow:
        report._problem(f"{stage.GetRootLayer().realPath}: no {SNOW_PRIM_PATH} prim")
        return
    for prim in Usd.PrimRange(snow):
        if not prim.IsA(UsdGeom.Mesh):
            continue
        mesh = UsdGeom.Mesh(prim)
        orientation = mesh.GetOrientationAttr().Get()
        if orientation != UsdGeom.Tokens.rightHanded:
            report._problem(f"{stage.GetRootLayer().realPath}: {prim.GetPath()} orientation is "
                            f"{quote_external(str(orientation))}, expected rightHanded (normals point out of the snow)")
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


@dataclass
class VdbUse:
    """How the published layers use one VDB file."""

    classes: dict[str, str | None] = field(default_factory=dict)  # grid -> the fieldClass its field authors
    frames: set[int] = field(default_factory=set)  # the frames whose fields point at it


def vdb_uses(out_dir: Path, stage: Usd.Stage, volume: Usd.Prim, time_codes: list[Usd.TimeCode],
             problems: list[str]) -> dict[Path, VdbUse]:
    """The VDB files the fields of ``volume`` (a UsdVol.Volume) point at over ``time_codes``:
    the grids, with their fieldClass, and the frames that read each. A field that is no
    OpenVDBAsset, or a frame whose filePath is unauthored or does not resolve, is a line in
    ``problems`` (frame layers anchor filePaths at ``OUT/frames``)."""
    uses: dict[Path, VdbUse] = defaultdict(VdbUse)
    for field_path in UsdVol.Volume(volume).GetFieldPaths().values():
        asset = UsdVol.OpenVDBAsset(stage.GetPrimAtPath(field_path))
        if not asset:
            problems.append(f"{volume.GetPath()}: field {field_path} is not an OpenVDBAsset")
            continue
        grid = asset.GetFieldNameAttr().Get() or field_path.name
        field_class = asset.GetFieldClassAttr().Get() or None
        for time in time_codes:
            file_path = asset.GetFilePathAttr().Get(time)
            frame = int(time.GetValue())
            if file_path is None or not file_path.path:
                problems.append(f"frame {frame}: {field_path} has no filePath")
            elif not file_path.resolvedPath:
                # Unresolved, USD drops the anchor; frame layers anchor it at frames/.
                expected = (frame_layer_path(out_dir, frame).parent / file_path.path).resolve()
                problems.append(f"frame {frame}: {field_path}: missing VDB @{file_path.path}@ ({expected})")
            else:
                use = uses[Path(file_path.resolvedPath)]
                use.classes[grid] = field_class or use.classes.get(grid)
                use.frames.add(frame)
    return dict(uses)


def _check_volumes(out_dir: Path, stage: Usd.Stage, time_codes: list[Usd.TimeCode], expect: VdbExpectation,
                   report: ValidationReport) -> None:
    """Every field file exists for every frame, holds the grids that point at it with their
    class, and its metadata is the frame's, the shot's and the scene's (``vdb_problems``)."""
    field_classes: dict[Path, dict[str, str | None]] = defaultdict(lambda: dict.fromkeys(FIELD_NAMES))
    frames_of: dict[Path, set[int]] = defaultdict(set)
    for prim in Usd.PrimRange(stage.GetPrimAtPath(SNOW_PRIM_PATH)):
        if not prim.IsA(UsdVol.Volume):
            continue
        fields = UsdVol.Volume(prim).GetFieldPaths()
        for name in FIELD_NAMES:
            if name not in fields:
                report._problem(f"{prim.GetPath()}: no field relationship {name!r}")
        problems: list[str] = []
        for path, use in vdb_uses(out_dir, stage, prim, time_codes, problems).items():
            classes = field_classes[path]
            for grid, field_class in use.classes.items():
                classes[grid] = field_class or classes.get(grid)
            frames_of[path] |= use.frames
        for text in problems:
            report._problem(text)
    if field_classes and shutil.which("vdb_print") is None:
        report._warning("vdb_print is not on PATH: VDB contents were not checked, only that they exist")
        return
    for path in sorted(field_classes):
        report.vdbs_checked += 1
        try:
            info = vdb_info(path)
        except OutputError as exc:
            report._problem(str(exc))
            continue
        for text in vdb_problems(path, info, frames_of[path], field_classes[path], expect):
            report._problem(text)


def _vdb_expectation(published: dict[str, Any], units: Units | None) -> VdbExpectation:
    """What stats.json and the scene say every frame VDB records; an absent value is not compared."""
    settings = published.get("settings")
    shot = published.get("shot")
    if not isinstance(shot, str) and isinstance(settings, dict) and isinstance(settings.get("shot"), dict):
        shot = settings["shot"].get("name")
    voxel = published.get("voxel_size_m")
    return VdbExpectation(
        shot=shot if isinstance(shot, str) else None,
        up_axis=units.up_axis if units else None,
        meters_per_unit=units.meters_per_unit if units else None,
        voxel_size_m=float(voxel) if isinstance(voxel, (int, float)) and voxel > 0 else None,
        units_source=units.source if units else "",
    )
