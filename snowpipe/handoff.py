"""Hand the snow to lighting as part of an asset: a variant set holding the snow as a payload.

:func:`write_handoff` writes a new layer and never edits the asset::

    #usda 1.0
    (
        defaultPrim = "World"                  # the asset's default prim
        metersPerUnit = 1, upAxis = "Y"        # the asset's
        subLayers = [@../assets/set.usda@]     # the asset, by relative path
        customLayerData = {dictionary snowpipe = {...}}   # where the snow came from
    )
    over "World" (variants = {string snow = "demo"}  prepend variantSets = "snow")
    {
        variantSet "snow" = {
            "none" {}
            "demo" {
                def Xform "Snow" (prepend payload = @../out/demo/frames/snow.0012.usdc@</Snow>)
                {
                    matrix4d xformOp:transform = ...   # only when it is not the identity
                    uniform token[] xformOpOrder = ["xformOp:transform"]
                }
            }
        }
    }

A payload cannot pick a time, so a static handoff points at one frame's layer (by default
the last published frame); ``animated`` points at ``snow.usda`` and its value clips, shifted on
the asset's timeline by the payload's layer offset (``time_offset``). The snow
is published in the sim scene's world space, in its units and up axis. Under the asset's
default prim it would pick up that prim's transform, so the variant's ``xformOp:transform``
undoes the default prim's pose (at the time the sim read its scene, from stats.json)
and converts the snow's units and axes to the asset's. The snow then follows the asset
wherever it is placed. The layer is validated (UsdCore, UsdGeom, UsdUtils), and every VDB it
points at is checked to open with its grids, before it is renamed into place. Its
customLayerData records a digest of its content, so a rerun replaces it only while nobody has
edited it (or with ``force``). The sim scene's world space is taken to be the asset's: hand
off onto the asset the shot was simulated on, or onto one that places it the same way. An
asset whose geometry does not span the simulated scene is refused (``check_placement``).
"""
from __future__ import annotations

import hashlib
import logging
import math
import re
import shutil
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from pxr import Gf, Sdf, Tf, Usd, UsdGeom, UsdVol, Vt

from snowpipe import __version__, units
from snowpipe.core import native
from snowpipe.exceptions import OutputError, SceneError
from snowpipe.plumbing.fsutil import atomic_path
from snowpipe.ingest import load_scene, scene_time_code
from snowpipe.plumbing.lock import check_published
from snowpipe.plumbing.log import held_warnings
from snowpipe.publish.layout import frame_layer_path, frame_ranges, snow_layer_path
from snowpipe.publish.stats import read_stats
from snowpipe.publish.usd import SNOW_PRIM_PATH, VOLUME_PRIM_PATH, relative_asset_path, reload_layers_under
from snowpipe.validate import usd_validation, vdb_grid_names, vdb_uses

log = logging.getLogger(__name__)

OFF_VARIANT = "none"
DEFAULT_VARIANT_SET = "snow"
DEFAULT_PRIM_NAME = "Snow"
_VARIANT_NAME = re.compile(r"[A-Za-z0-9_][A-Za-z0-9_-]*")
#: customLayerData key that marks a layer as written by this module (it may be rewritten).
PROVENANCE_KEY = "snowpipe"
#: Key in the provenance dictionary: sha256 of the layer as written, the digest itself left out
#: (:func:`layer_digest`). A rerun compares it to tell an untouched layer from an edited one.
DIGEST_KEY = "digest"


@dataclass(frozen=True)
class HandoffResult:
    """What :func:`write_handoff` wrote."""

    layer: Path
    snow_prim: Sdf.Path  # e.g. /World/Snow, inside the variant
    variant_set: str
    variant: str
    payload: str  # the payload's asset path, relative to the layer
    frame: int | None  # None for an animated handoff
    transform: Gf.Matrix4d  # the variant's xformOp:transform (row vectors, USD convention)


def published_frames(out_dir: Path) -> list[int]:
    """The frames ``OUT/snow.usda`` assembles, ascending.

    @throw OutputError when OUT holds no assembly (the sim has not finished).
    """
    path = snow_layer_path(out_dir)
    if not path.is_file():
        raise OutputError(f"{path}: missing; OUT is not a finished snowpipe sim [hint: run 'snowpipe sim']")
    stage = Usd.Stage.Open(str(path), Usd.Stage.LoadNone)
    prim = stage.GetPrimAtPath(SNOW_PRIM_PATH) if stage else None
    active = Usd.ClipsAPI(prim).GetClipActive() if prim else None
    if not active:
        raise OutputError(f"{path}: {SNOW_PRIM_PATH} assembles no frame layers (value clips)")
    return sorted(int(round(time)) for time, _index in active)


def snow_to_asset_matrix(snow_up: str, snow_mpu: float, asset_up: str, asset_mpu: float) -> Gf.Matrix4d:
    """Snow stage units and axes -> asset units and axes, as a USD (row-vector) matrix."""
    column = units.sim_to_stage_matrix(asset_up, asset_mpu) @ units.stage_to_sim_matrix(snow_up, snow_mpu)
    return Gf.Matrix4d(column.T.tolist())


def write_handoff(out_dir: Path | str, asset: Path | str, layer: Path | str, frame: int | None = None,
                  variant_set: str = DEFAULT_VARIANT_SET, variant: str | None = None, animated: bool = False,
                  prim_name: str = DEFAULT_PRIM_NAME, force: bool = False,
                  time_offset: float = 0.0, check_placement: bool = True) -> HandoffResult:
    """Write ``layer``: ``asset`` plus a variant set with OUT's snow as a payload (module doc).

    ``frame`` (static handoff) defaults to the last published frame; ``animated`` hands off
    the whole buildup instead. ``variant`` defaults to the shot's name. ``layer`` may replace
    an earlier handoff layer that is as snowpipe wrote it (its digest matches), or, with
    ``force``, one edited since (or written before digests were recorded); never any other file.
    ``time_offset`` (animated only, in the snow's time codes) shifts the buildup on the asset's
    timeline through the payload's layer offset: snow frame f plays at f + time_offset, so a
    buildup simulated over frames 1-24 lands on a shot that starts at 1001 with 1000.
    ``check_placement`` refuses an asset whose geometry, read as the sim read its scene, does not
    span the scene the shot was simulated on (:func:`_check_placement`).

    @throw OutputError for an unfinished or half-published OUT, an unpublished ``frame``, a VDB
    the layer would point at that is not a readable VDB with its grids, or a ``layer`` that
    exists and is not a handoff layer, is one of the asset's layers, or (without ``force``) was
    edited since snowpipe wrote it.
    @throw SceneError when the asset cannot be opened, has no usable default prim, already
    carries OUT's snow (OUT's own layers, or a handoff layer of OUT), already has the
    variant set or the snow prim, or (``check_placement``) misses the scene the snow lies on.
    @throw OutputError for a bad variant set, variant or prim name (naming the flag).
    """
    out_dir, asset, layer = Path(out_dir), Path(asset), Path(layer)
    check_published(out_dir)
    reload_layers_under(out_dir)
    frames = published_frames(out_dir)
    if animated and frame is not None:
        raise OutputError("--frame and --animated exclude each other: an animated handoff has every frame")
    if not math.isfinite(time_offset):
        raise OutputError(f"--time-offset {time_offset}: expected a finite number of frames")
    if time_offset and not animated:
        raise OutputError(f"--time-offset {time_offset:g} needs --animated: a single frame's snow holds "
                          "at every time")
    if not animated:
        frame = frames[-1] if frame is None else int(frame)
        if frame not in frames or not frame_layer_path(out_dir, frame).is_file():
            raise OutputError(f"{frame_layer_path(out_dir, frame)}: frame {frame} is not published in {out_dir} "
                              f"(published: {frame_ranges(frames)})")
    variant = variant if variant is not None else _default_variant(out_dir)
    _check_names(variant_set, variant, prim_name)

    asset_stage = _open_asset(asset)
    default_prim = _default_prim(asset_stage, asset)
    _check_not_own_snow(asset, asset_stage, out_dir)
    snow_path = default_prim.GetPath().AppendChild(prim_name)
    if default_prim.GetVariantSets().HasVariantSet(variant_set):
        raise SceneError(f"{asset}: {default_prim.GetPath()} already has a variant set {variant_set!r}; "
                         f"choose another --variant-set")
    if asset_stage.GetPrimAtPath(snow_path):
        raise SceneError(f"{asset}: {snow_path} already exists; choose another --prim")
    _check_target(layer, asset_stage, force)
    if check_placement:
        _check_placement(asset, out_dir)

    snow_stage = Usd.Stage.Open(str(snow_layer_path(out_dir)), Usd.Stage.LoadNone)
    snow_up, snow_mpu = str(UsdGeom.GetStageUpAxis(snow_stage)), float(UsdGeom.GetStageMetersPerUnit(snow_stage))
    asset_up, asset_mpu = str(UsdGeom.GetStageUpAxis(asset_stage)), float(UsdGeom.GetStageMetersPerUnit(asset_stage))
    if asset_up not in ("Y", "Z"):
        raise SceneError(f"{asset}: upAxis = {asset_up!r}; allowed 'Y' or 'Z'")
    if (snow_up, snow_mpu) != (asset_up, asset_mpu):
        log.info("%s is %s-up in %g m units, the snow %s-up in %g m: the variant converts the snow",
                 asset, asset_up, asset_mpu, snow_up, snow_mpu)
    pose = UsdGeom.Xformable(default_prim).ComputeLocalToWorldTransform(_sim_time_code(out_dir, asset_stage)) \
        if default_prim.IsA(UsdGeom.Xformable) else Gf.Matrix4d(1.0)
    transform = snow_to_asset_matrix(snow_up, snow_mpu, asset_up, asset_mpu) * pose.GetInverse()

    target = snow_layer_path(out_dir) if animated else frame_layer_path(out_dir, frame)
    payload = relative_asset_path(target, layer.parent)
    spec = _handoff_layer(asset_stage, default_prim.GetName())
    _set_provenance(spec, out_dir, layer, frame, variant_set, variant, animated, snow_stage, time_offset)
    if animated:
        _copy_time_range(spec, asset_stage, snow_stage, time_offset)
    elif not spec.pseudoRoot.HasInfo("startTimeCode"):
        # The frame layer holds its values as time samples, which a read at the default time
        # (usdview on a layer with no time range) does not see: open this layer at that frame.
        spec.startTimeCode = spec.endTimeCode = float(frame)
    _author_variants(spec, default_prim.GetPath(), variant_set, variant, prim_name, payload, transform,
                     time_offset)
    # Last: a stage on the anonymous layer could not resolve the relative path (and would warn).
    spec.subLayerPaths.append(relative_asset_path(asset, layer.parent))
    _set_digest(spec)  # last: it covers everything above
    times = [Usd.TimeCode(f + time_offset) for f in frames] if animated else [Usd.TimeCode(frame)]
    try:
        with atomic_path(layer) as tmp:
            if not spec.Export(str(tmp)):
                raise OutputError(f"{layer}: USD could not write the layer")
            _validate(tmp, layer, snow_path, times, out_dir)
    except Tf.ErrorException as exc:
        raise OutputError(f"{layer}: cannot write: {_last_line(exc)}") from None
    except OSError as exc:
        raise OutputError(f"{layer}: cannot write: {exc.strerror or exc}") from None
    held = Sdf.Layer.Find(str(layer))
    if held is not None and not held.dirty:
        held.Reload(True)  # a stage this process holds on an earlier handoff sees this one
    log.info("handoff %s: %s {%s = %s | %s} payload @%s@", layer, snow_path, variant_set, variant,
             OFF_VARIANT, payload)
    return HandoffResult(layer, snow_path, variant_set, variant, payload, frame, transform)


# --------------------------------------------------------------------------------------------
# @cond internals


def _default_variant(out_dir: Path) -> str:
    """The shot's name (from stats.json, else the folder's), made a valid variant name that is
    not the snow-off variant's: a shot may be called ``none`` or ``-x``, and the user gave no
    --variant to blame."""
    name = str(read_stats(out_dir).get("shot") or "")
    name = re.sub(r"[^A-Za-z0-9_-]", "_", name or out_dir.name) or "snow"
    if not _VARIANT_NAME.fullmatch(name):
        name = f"_{name}"
    return f"{name}_snow" if name == OFF_VARIANT else name


def _sim_time_code(out_dir: Path, asset_stage: Usd.Stage) -> Usd.TimeCode:
    """The time the sim read its scene at (stats.json's ``scene.time_code``, None for the
    Default time); for output from before it was recorded, the rule the sim then used."""
    scene = read_stats(out_dir).get("scene") or {}
    if not isinstance(scene, dict) or "time_code" not in scene:
        return scene_time_code(asset_stage)
    value = scene["time_code"]
    return Usd.TimeCode.Default() if value is None else Usd.TimeCode(float(value))


def _check_placement(asset: Path, out_dir: Path) -> None:
    """The snow lies on the scene the shot was simulated on, where the sim read it: refuse an
    asset whose collision geometry, read the same way (the same walker, at the sim's time code),
    does not span that scene's bound (stats.json's ``scene.bounds_m``) to within a voxel. A
    different asset, or the same one placed elsewhere, would get snow floating beside it; an
    asset that adds to the scene (a set dressed around it) still spans it. Output from before
    the bound was recorded is not checked."""
    stats = read_stats(out_dir)
    scene = stats.get("scene") if isinstance(stats.get("scene"), dict) else {}
    bound, voxel = scene.get("bounds_m"), stats.get("voxel_size_m")
    try:
        sim_lo, sim_hi = np.asarray(bound["min"], float), np.asarray(bound["max"], float)
        voxel = float(voxel)
    except (TypeError, KeyError, ValueError):
        log.info("%s: stats.json records no scene bound; the asset's placement is not checked", out_dir)
        return
    with held_warnings("snowpipe.ingest", "snowpipe.geometry") as findings:
        lo, hi = load_scene(asset, scene.get("time_code")).bounds()
    miss = float(max(np.max(lo - sim_lo), np.max(sim_hi - hi), 0.0))
    if miss > voxel:
        def box(a: np.ndarray, b: np.ndarray) -> str:
            return f"[{', '.join(f'{v:.3g}' for v in a)}]-[{', '.join(f'{v:.3g}' for v in b)}]"
        raise SceneError(f"{asset}: its geometry spans {box(lo, hi)} m (metres, Z up), which misses the scene "
                         f"{out_dir} was simulated on, {box(sim_lo, sim_hi)} m, by {miss:.3g} m; the snow would "
                         f"not lie on it [hint: hand off onto the asset the shot was simulated on, or one that "
                         f"places it the same way; --no-placement-check hands off anyway]")
    findings.emit_held()


def _check_names(variant_set: str, variant: str, prim_name: str) -> None:
    if not Sdf.Path.IsValidIdentifier(variant_set):
        raise OutputError(f"--variant-set {variant_set!r} is not a USD identifier (letters, digits, _)")
    if not _VARIANT_NAME.fullmatch(variant):
        raise OutputError(f"--variant {variant!r} is not a USD variant name (letters, digits, _ and -)")
    if variant == OFF_VARIANT:
        raise OutputError(f"--variant {variant!r} is the variant without snow; name the snow variant otherwise")
    if not Sdf.Path.IsValidIdentifier(prim_name):
        raise OutputError(f"--prim {prim_name!r} is not a USD prim name (letters, digits, _)")


def _open_asset(asset: Path) -> Usd.Stage:
    if not asset.is_file():
        raise SceneError(f"{asset}: asset not found")
    try:
        # Payloads stay unloaded: only the default prim's pose and the stage metadata matter.
        stage = Usd.Stage.Open(str(asset), Usd.Stage.LoadNone)
    except Tf.ErrorException as exc:
        raise SceneError(f"{asset}: cannot open the asset: {_last_line(exc)}") from None
    if stage is None:
        raise SceneError(f"{asset}: cannot open the asset")
    return stage


def _default_prim(stage: Usd.Stage, asset: Path) -> Usd.Prim:
    prim = stage.GetDefaultPrim()
    if not prim:
        name = stage.GetRootLayer().defaultPrim
        why = f"its defaultPrim {name!r} does not exist" if name else "it has no defaultPrim"
        raise SceneError(f"{asset}: {why}; the snow variant set goes on the default prim, so set one")
    # Its own payload may carry its transform; load the prim alone, not its descendants.
    stage.Load(prim.GetPath(), Usd.LoadWithoutDescendants)
    if prim.IsA(UsdGeom.Gprim):
        raise SceneError(f"{asset}: default prim {prim.GetPath()} is a {prim.GetTypeName()}; a gprim cannot "
                         f"hold the snow (UsdGeom encapsulation): make it an Xform or Scope")
    return prim


def _check_not_own_snow(asset: Path, asset_stage: Usd.Stage, out_dir: Path) -> None:
    """Refuse an asset that already composes OUT's snow: OUT's shot layer (or any layer of
    OUT's), or a handoff layer of OUT, given as the asset would add the snow a second time.
    A handoff layer of another OUT is fine: stacking handoffs is how two snows share an asset."""
    own, root = out_dir.resolve(), asset.resolve()
    # The asset's own file first, then by path: the line names the same layer on every run.
    reals = [(Path(used.realPath).resolve(), used) for used in asset_stage.GetUsedLayers() if used.realPath]
    for real, used in sorted(reals, key=lambda pair: (pair[0] != root, str(pair[0]))):
        info = dict(used.customLayerData).get(PROVENANCE_KEY)
        source = info.get("out") if isinstance(info, dict) else None
        if real.is_relative_to(own) or (isinstance(source, str) and (real.parent / source).resolve() == own):
            how = "is a snowpipe layer that" if real == root else f"composes {real}, which"
            raise SceneError(f"{asset}: {how} already carries the snow of {out_dir}; hand off onto the "
                             f"asset the sim ran on instead")


def layer_digest(layer: Sdf.Layer) -> str:
    """sha256 of ``layer`` as USD writes it in usda, with the provenance digest left out.

    The text comes from USD, not from the file: the same content in usdc, or re-saved by
    another tool, has the same digest."""
    copy = Sdf.Layer.CreateAnonymous(".usda")
    copy.TransferContent(layer)
    data = dict(copy.customLayerData)
    info = data.get(PROVENANCE_KEY)
    if isinstance(info, dict) and DIGEST_KEY in info:
        data[PROVENANCE_KEY] = {k: v for k, v in info.items() if k != DIGEST_KEY}
        copy.customLayerData = data
    return hashlib.sha256(copy.ExportToString().encode("utf-8")).hexdigest()


def _set_digest(spec: Sdf.Layer) -> None:
    data = dict(spec.customLayerData)
    data[PROVENANCE_KEY] = {**data[PROVENANCE_KEY], DIGEST_KEY: layer_digest(spec)}
    spec.customLayerData = data


def _check_target(layer: Path, asset_stage: Usd.Stage, force: bool) -> None:
    """Refuse to write over one of the asset's layers or a file that is not a handoff, and,
    unless ``force``, over a handoff layer that may have been edited since it was written."""
    target = layer.resolve()
    for used in asset_stage.GetUsedLayers():
        if used.realPath and Path(used.realPath).resolve() == target:
            raise OutputError(f"{layer}: is a layer of the asset; handoff never edits the asset, "
                              f"choose another --out")
    if not layer.exists():
        return
    try:
        existing = Sdf.Layer.OpenAsAnonymous(str(layer))  # all of it: the digest covers it all
    except Tf.ErrorException:
        existing = None
    info = dict(existing.customLayerData).get(PROVENANCE_KEY) if existing is not None else None
    if not isinstance(info, dict):
        raise OutputError(f"{layer}: exists and is not a snowpipe handoff layer; not overwriting it, "
                          f"choose another --out or remove it")
    if force:
        return
    recorded = info.get(DIGEST_KEY)
    # Without a digest (an older snowpipe wrote it) an edit cannot be ruled out: a lighter's
    # work is worth more than skipping one --force.
    if recorded is None:
        raise OutputError(f"{layer}: a handoff layer from an older snowpipe, which recorded no digest, so "
                          f"it may have been edited since; not replacing it, pass --force to replace it")
    if recorded != layer_digest(existing):
        raise OutputError(f"{layer}: was edited since snowpipe wrote it; not replacing it, pass --force to "
                          f"replace it or choose another --out")


def _handoff_layer(asset_stage: Usd.Stage, default_prim: str) -> Sdf.Layer:
    spec = Sdf.Layer.CreateAnonymous(".usda")
    root = asset_stage.GetRootLayer()
    spec.defaultPrim = default_prim
    # The asset's effective metrics, authored explicitly (its own may rely on the fallbacks).
    spec.pseudoRoot.SetInfo(UsdGeom.Tokens.upAxis, str(UsdGeom.GetStageUpAxis(asset_stage)))
    spec.pseudoRoot.SetInfo(UsdGeom.Tokens.metersPerUnit, float(UsdGeom.GetStageMetersPerUnit(asset_stage)))
    # A sublayer's time metadata counts only in the root layer: carry the asset's over.
    for key in ("timeCodesPerSecond", "framesPerSecond", "startTimeCode", "endTimeCode"):
        if root.pseudoRoot.HasInfo(key):
            spec.pseudoRoot.SetInfo(key, root.pseudoRoot.GetInfo(key))
    return spec


def _copy_time_range(spec: Sdf.Layer, asset_stage: Usd.Stage, snow_stage: Usd.Stage, time_offset: float) -> None:
    """An animated handoff plays the buildup: give the layer the shot's range, shifted by
    ``time_offset``, if the asset has none."""
    if not spec.pseudoRoot.HasInfo("startTimeCode"):
        spec.startTimeCode = snow_stage.GetStartTimeCode() + time_offset
        spec.endTimeCode = snow_stage.GetEndTimeCode() + time_offset
    ours, theirs = asset_stage.GetTimeCodesPerSecond(), snow_stage.GetTimeCodesPerSecond()
    if ours != theirs:
        log.warning("the asset runs at %g time codes per second and the snow at %g: USD rescales the "
                    "buildup's time codes by %g in this layer", ours, theirs, ours / theirs)


def _set_provenance(spec: Sdf.Layer, out_dir: Path, layer: Path, frame: int | None, variant_set: str,
                    variant: str, animated: bool, snow_stage: Usd.Stage, time_offset: float) -> None:
    info: dict[str, Any] = {
        "out": relative_asset_path(out_dir, layer.parent), "variantSet": variant_set, "variant": variant,
        "animated": animated, "version": __version__,
        "shotFrames": Vt.IntArray([int(snow_stage.GetStartTimeCode()), int(snow_stage.GetEndTimeCode())]),
    }
    if frame is not None:
        info["frame"] = int(frame)
    if time_offset:
        info["timeOffset"] = float(time_offset)
    spec.customLayerData = {PROVENANCE_KEY: info}


def _author_variants(spec: Sdf.Layer, prim_path: Sdf.Path, variant_set: str, variant: str, prim_name: str,
                     payload: str, transform: Gf.Matrix4d, time_offset: float) -> None:
    stage = Usd.Stage.Open(spec, Usd.Stage.LoadNone)
    stage.SetEditTarget(Usd.EditTarget(spec))
    over = stage.OverridePrim(prim_path)
    sets = over.GetVariantSets().AddVariantSet(variant_set, Usd.ListPositionFrontOfPrependList)
    sets.AddVariant(OFF_VARIANT)
    sets.AddVariant(variant)
    sets.SetVariantSelection(variant)
    with sets.GetVariantEditContext():
        snow = UsdGeom.Xform.Define(stage, prim_path.AppendChild(prim_name))
        snow.GetPrim().GetPayloads().AddPayload(Sdf.Payload(payload, SNOW_PRIM_PATH, Sdf.LayerOffset(time_offset)))
        if not Gf.IsClose(transform, Gf.Matrix4d(1.0), 1e-12):
            snow.AddTransformOp().Set(transform)


def _validate(tmp: Path, layer: Path, snow_path: Sdf.Path, times: list[Usd.TimeCode], out_dir: Path) -> None:
    """Open the written layer with the snow loaded; refuse it if the snow is missing or a
    validator reports an error. Only the default prim's branch is composed (population mask):
    the asset's own other prims are not this layer's to judge, and neither are the asset's
    unresolved files (a kit's missing textures): a dependency error counts only where it
    names OUT's snow."""
    mask = Usd.StagePopulationMask([snow_path.GetParentPath()])
    stage = Usd.Stage.OpenMasked(str(tmp), mask, Usd.Stage.LoadAll)
    snow = stage.GetPrimAtPath(snow_path) if stage else None
    if not snow or not any(child.IsA(UsdGeom.Mesh) for child in snow.GetChildren()):
        raise OutputError(f"{layer}: the payload did not compose a snow mesh under {snow_path}")
    errors, _warnings = usd_validation(stage, times)
    own = str(Path(out_dir).absolute())
    errors = [e for e in errors if ": UnresolvableDependency: " not in e
              or own in e.split(": UnresolvableDependency: ", 1)[1]]
    if errors:
        raise OutputError(f"{layer}: fails USD validation: {errors[0].replace(tmp.name, layer.name)}")
    _check_vdbs(stage, out_dir, snow_path, times)


def _check_vdbs(stage: Usd.Stage, out_dir: Path, snow_path: Sdf.Path, times: list[Usd.TimeCode]) -> None:
    """Every VDB the snow's volume fields point at, at the handed-off times, opens as a VDB
    and holds the grid each field names. USD validation only checks that the files exist: a
    0-byte or garbled VDB would reach lighting as a render error."""
    volume = stage.GetPrimAtPath(snow_path.AppendChild(VOLUME_PRIM_PATH.name))
    # A missing file has been refused by the USD validation before this.
    uses = vdb_uses(out_dir, stage, volume, times, problems=[]) if volume and volume.IsA(UsdVol.Volume) else {}
    for path in sorted(uses):
        grids = set(_grid_names(path))
        missing = sorted(set(uses[path].classes) - grids)
        if missing:
            raise OutputError(f"{path}: VDB has no grid {', '.join(missing)} "
                              f"(has {', '.join(sorted(grids)) or 'none'})")


def _grid_names(path: Path) -> list[str]:
    """vdb_print as ``snowpipe validate`` reads VDBs (a crash stays in its process); without it
    on PATH, the native core's reader, so a handoff still gets checked."""
    if shutil.which("vdb_print") is not None:
        return vdb_grid_names(path)
    try:
        return list(native().vdb_grid_names(str(path)))
    except (RuntimeError, ValueError) as exc:
        raise OutputError(f"{path}: not a readable VDB: {_last_line(exc)}") from None


def _last_line(exc: BaseException) -> str:
    text = str(exc).strip()
    return text.splitlines()[-1].strip() if text else type(exc).__name__
