"""Publish simulated snow as USD: one layer per frame, a value-clip assembly, and a shot layer.

The folder's names are ``snowpipe.publish.layout``'s.

This module is a USD adapter at the edge: it takes meshes already converted to the stage's
units and axes (``snowpipe.units``) and never touches the simulation. Every file goes through
``snowpipe.plumbing.fsutil.atomic_path``, so a reader never sees a half-written layer under its name.
"""
from __future__ import annotations

import logging
import os
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

import numpy as np
from pxr import Sdf, Tf, Usd, UsdGeom, UsdUtils, UsdVol, Vt

from snowpipe.exceptions import OutputError, SceneError
from snowpipe.geometry.walker import SNOW_ALBEDO
from snowpipe.plumbing.fsutil import atomic_path
from snowpipe.publish.layout import (FIELD_NAMES, FRAMES_DIR, SHOT_LAYER_NAME, SNOW_LAYER_NAME, frame_layer_path,
                                     shot_layer_path, snow_layer_path, vdb_path)

log = logging.getLogger(__name__)

SNOW_PRIM_PATH = Sdf.Path("/Snow")
MESH_PRIM_PATH = SNOW_PRIM_PATH.AppendChild("Mesh")
VOLUME_PRIM_PATH = SNOW_PRIM_PATH.AppendChild("Volume")
@dataclass(frozen=True)
class StageInfo:
    """What a published layer needs to know about the shot and its input scene."""

    shot_name: str
    scene_path: Path
    up_axis: str  # "Y" or "Z", the input scene's upAxis
    meters_per_unit: float  # the input scene's metersPerUnit
    fps: float  # timeCodesPerSecond and framesPerSecond of every published layer
    start_frame: int
    end_frame: int
    #: shot.scene was written as an absolute path (a show path such as /show/...): the shot layer
    #: keeps it so, and a copy of OUT anywhere still finds the scene; a relative one stays relative.
    scene_given_absolute: bool = False


@dataclass(frozen=True)
class SnowMesh:
    """One frame's snow surface, in the STAGE's units and axes (the caller converts)."""

    points: np.ndarray  # (N,3) float32
    face_vertex_counts: np.ndarray  # (F,) int32
    face_vertex_indices: np.ndarray  # (K,) int32
    normals: np.ndarray  # (N,3) float32, unit length, pointing out of the snow


def relative_asset_path(target: Path, anchor_dir: Path) -> str:
    """Asset path to ``target`` relative to ``anchor_dir``, './'-prefixed so USD anchors it."""
    rel = Path(os.path.relpath(Path(target).resolve(), Path(anchor_dir).resolve())).as_posix()
    return rel if rel.startswith("../") else f"./{rel}"


def mesh_problems(
    points: np.ndarray,
    face_vertex_counts: np.ndarray,
    face_vertex_indices: np.ndarray,
    normals: np.ndarray,
    extent: np.ndarray | None = None,
) -> list[str]:
    """Everything wrong with one mesh sample, as short sentences; empty when it is valid.

    The one definition of a valid snow mesh, shared by ``publish_frame`` (refuse to write it)
    and ``snowpipe.validate`` (report it after the fact). An empty mesh is valid.
    """
    problems: list[str] = []
    points = np.asarray(points)
    counts = np.asarray(face_vertex_counts)
    indices = np.asarray(face_vertex_indices)
    normals = np.asarray(normals)
    if points.size and (points.ndim != 2 or points.shape[1] != 3):
        return [f"points must be (N,3), got shape {points.shape}"]
    points = points.reshape(-1, 3)
    if not np.all(np.isfinite(points)):
        problems.append("points hold NaN or infinity")
    if counts.size and counts.min() < 3:
        problems.append(f"faceVertexCounts has a face with {int(counts.min())} vertices (need >= 3)")
    if int(counts.sum()) != indices.size:
        problems.append(
            f"faceVertexCounts sum to {int(counts.sum())} but there are {indices.size} faceVertexIndices"
        )
    if indices.size and (indices.min() < 0 or indices.max() >= len(points)):
        problems.append(
            f"faceVertexIndices range [{int(indices.min())}, {int(indices.max())}] is outside "
            f"[0, {len(points) - 1}] for {len(points)} points"
        )
    if normals.size % 3 or normals.size // 3 != len(points):
        problems.append(
            f"{normals.size / 3:g} normals for {len(points)} points (vertex interpolation needs one per point)"
        )
    if extent is not None and len(points):
        extent = np.asarray(extent, dtype=np.float64).reshape(-1, 3)
        if extent.shape != (2, 3):
            problems.append(f"extent must hold 2 corners, got {len(extent)}")
        elif np.any(points < extent[0]) or np.any(points > extent[1]):
            problems.append(f"extent {extent.tolist()} does not contain all points")
    return problems


def publish_frame(out_dir: Path, frame: int, info: StageInfo, mesh: SnowMesh,
                  wind: bool = False, volume_extent: np.ndarray | None = None) -> Path:
    """Write ``frames/snow.NNNN.usdc`` for one frame atomically and return its path.

    The mesh topology changes every frame, so points, counts, indices, normals and extent are
    all time samples at ``frame``; the layer's own start/end time code is ``frame`` too, which
    ``UsdUtils.StitchClips`` needs to place it. The frame's VDB is expected at ``vdb_path``
    (written by the native core); the layer points at it with a relative asset path. With
    ``wind`` (a fluid shot, whose VDB holds the wind grid too), /Snow/Volume also gets a
    ``wind`` field (a Vec3f grid) in the same file. ``volume_extent``: the stage-space corners
    (2, 3) of the VDB fields' active voxels (``publish.vdb.stage_extent``), /Snow/Volume's
    extent; without it the mesh's.

    @throw OutputError  the mesh is malformed or the layer cannot be written (names the path).
    """
    final = frame_layer_path(out_dir, frame)
    points = np.ascontiguousarray(mesh.points, dtype=np.float32).reshape(-1, 3)
    counts = np.ascontiguousarray(mesh.face_vertex_counts, dtype=np.int32).reshape(-1)
    indices = np.ascontiguousarray(mesh.face_vertex_indices, dtype=np.int32).reshape(-1)
    normals = np.ascontiguousarray(mesh.normals, dtype=np.float32)
    problems = mesh_problems(points, counts, indices, normals)
    if problems:
        raise OutputError(f"{final}: frame {frame}: refusing to publish a broken mesh: {problems[0]}")
    normals = normals.reshape(-1, 3)

    layer = Sdf.Layer.CreateAnonymous(f"snow.{frame:04d}.usdc")
    stage = Usd.Stage.Open(layer)
    time = Usd.TimeCode(frame)
    UsdGeom.Xform.Define(stage, SNOW_PRIM_PATH)
    mesh_extent = _author_mesh(stage, time, points, counts, indices, normals)
    vdb_asset = relative_asset_path(vdb_path(out_dir, frame), final.parent)
    _author_volume(stage, time, vdb_asset, mesh_extent if volume_extent is None else volume_extent)
    if wind:
        _author_wind_field(stage, time, vdb_asset)
    _set_layer_metadata(layer, info, frame, frame, SNOW_PRIM_PATH.name)
    _export(layer, final)
    log.debug("published frame %d: %d points, %d faces -> %s", frame, len(points), len(counts), final)
    return final


def assemble(out_dir: Path, info: StageInfo, frames: Sequence[int]) -> Path:
    """(Re)write ``snow.usda`` (+ topology and manifest) and ``shot_snow.usda``; return the latter.

    ``UsdUtils.StitchClips`` writes its layers itself, so it runs in a scratch folder inside
    ``out_dir`` and the results are exported into place through ``atomic_path``: manifest and
    topology first, then ``snow.usda`` and ``shot_snow.usda``, so that a reader never sees an
    assembly whose sublayers are missing. The same inputs give the same bytes.

    @throw OutputError  no frames, a frame layer is missing, or a layer cannot be written.
    """
    out_dir = Path(out_dir)
    frames = sorted(set(int(f) for f in frames))
    snow_final = snow_layer_path(out_dir)
    if not frames:
        raise OutputError(f"{snow_final}: no frames to assemble")
    clip_files = [frame_layer_path(out_dir, f) for f in frames]
    for clip in clip_files:
        if not clip.is_file():
            raise OutputError(f"{clip}: frame layer missing, cannot assemble {snow_final}")
    # StitchClips opens frame layers through the layer registry: make it read today's files.
    reload_layers_under(out_dir / FRAMES_DIR)

    out_dir.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(prefix=".assemble.", dir=out_dir) as scratch:
        stitched = _stitch(Path(scratch) / SNOW_LAYER_NAME, clip_files, frames, snow_final)
        topology_name = UsdUtils.GenerateClipTopologyName(SNOW_LAYER_NAME)
        manifest_name = UsdUtils.GenerateClipManifestName(SNOW_LAYER_NAME)
        topology = Sdf.Layer.FindOrOpen(str(Path(scratch) / topology_name))
        manifest = Sdf.Layer.FindOrOpen(str(Path(scratch) / manifest_name))
        if topology is None or manifest is None:
            raise OutputError(f"{snow_final}: StitchClips wrote no {topology_name} / {manifest_name}")
        # StitchClips anchors clip paths at the scratch folder; re-anchor them at out_dir.
        _set_clip_asset_paths(stitched, [relative_asset_path(c, out_dir) for c in clip_files])
        for layer in (stitched, topology, manifest):  # every published layer carries units and rate
            _set_layer_metadata(layer, info, info.start_frame, info.end_frame, SNOW_PRIM_PATH.name)
        _export(manifest, out_dir / manifest_name)
        _export(topology, out_dir / topology_name)
        _export(stitched, snow_final)
        del stitched, topology, manifest  # release the scratch layers before the folder goes
    shot_final = _write_shot_layer(out_dir, info)
    # A stage this process already holds on the old assembly now sees the new one when reopened.
    reload_layers_under(out_dir)
    log.info("assembled %d frames (%d-%d) -> %s", len(frames), frames[0], frames[-1], shot_final)
    return shot_final


def reload_layers_under(root: Path) -> None:
    """Re-read layers below ``root`` that this process still holds, so USD sees what is on disk.

    USD's layer registry keeps any layer that is still referenced and hands it back on the next
    open, even after the file was replaced (republished frame) or deleted (a fault to report).
    """
    root = Path(root).resolve()
    for layer in Sdf.Layer.GetLoadedLayers():
        real = Path(layer.realPath) if layer.realPath else None
        # Dirty layers hold someone's unsaved edits: leave them alone.
        if real is None or layer.dirty or not real.is_relative_to(root):
            continue
        try:
            layer.Reload(True)
        except Tf.ErrorException:
            log.debug("could not reload %s (deleted?)", real)


def _author_mesh(
    stage: Usd.Stage,
    time: Usd.TimeCode,
    points: np.ndarray,
    counts: np.ndarray,
    indices: np.ndarray,
    normals: np.ndarray,
) -> np.ndarray:
    """/Snow/Mesh at ``time``; returns its extent (2, 3)."""
    mesh = UsdGeom.Mesh.Define(stage, MESH_PRIM_PATH)
    # Uniform attributes cannot vary over time: they are defaults, identical in every frame.
    mesh.CreateSubdivisionSchemeAttr(UsdGeom.Tokens.none)
    mesh.CreateOrientationAttr(UsdGeom.Tokens.rightHanded)
    mesh.CreatePointsAttr().Set(Vt.Vec3fArray.FromNumpy(points), time)
    mesh.CreateFaceVertexCountsAttr().Set(Vt.IntArray.FromNumpy(counts), time)
    mesh.CreateFaceVertexIndicesAttr().Set(Vt.IntArray.FromNumpy(indices), time)
    mesh.CreateNormalsAttr().Set(Vt.Vec3fArray.FromNumpy(normals), time)
    mesh.SetNormalsInterpolation(UsdGeom.Tokens.vertex)
    # What usdview and a layout or lighting scene show before any material is bound: snow-white,
    # not Hydra's grey. A default, as it is the same every frame (the clips' topology carries it).
    mesh.CreateDisplayColorPrimvar(UsdGeom.Tokens.constant).Set(Vt.Vec3fArray([(SNOW_ALBEDO,) * 3]))
    # An empty frame still gets a (degenerate) extent so every clip has the same attributes.
    lo, hi = (points.min(axis=0), points.max(axis=0)) if len(points) else (np.zeros(3), np.zeros(3))
    extent = np.array([lo, hi], dtype=np.float32)
    mesh.CreateExtentAttr().Set(Vt.Vec3fArray.FromNumpy(extent), time)
    return extent


def _author_volume(stage: Usd.Stage, time: Usd.TimeCode, vdb_asset: str, extent: np.ndarray) -> None:
    volume = UsdVol.Volume.Define(stage, VOLUME_PRIM_PATH)
    # A Volume is boundable: without an extent, bounding-box queries and culling see nothing.
    volume.CreateExtentAttr().Set(Vt.Vec3fArray.FromNumpy(np.asarray(extent, np.float32).reshape(2, 3)), time)
    for name in FIELD_NAMES:
        field = UsdVol.OpenVDBAsset.Define(stage, VOLUME_PRIM_PATH.AppendChild(name))
        field.CreateFieldNameAttr(name)
        field.CreateFieldClassAttr(UsdVol.Tokens.levelSet)
        field.CreateFilePathAttr().Set(Sdf.AssetPath(vdb_asset), time)
        volume.CreateFieldRelationship(name, field.GetPath())


def _author_wind_field(stage: Usd.Stage, time: Usd.TimeCode, vdb_asset: str) -> None:
    field = UsdVol.OpenVDBAsset.Define(stage, VOLUME_PRIM_PATH.AppendChild("wind"))
    field.CreateFieldNameAttr("wind")
    field.CreateFieldDataTypeAttr("float3")
    field.CreateFilePathAttr().Set(Sdf.AssetPath(vdb_asset), time)
    UsdVol.Volume(stage.GetPrimAtPath(VOLUME_PRIM_PATH)).CreateFieldRelationship("wind", field.GetPath())


def _set_layer_metadata(layer: Sdf.Layer, info: StageInfo, start: int, end: int, default_prim: str) -> None:
    layer.pseudoRoot.SetInfo(UsdGeom.Tokens.upAxis, info.up_axis)
    layer.pseudoRoot.SetInfo(UsdGeom.Tokens.metersPerUnit, float(info.meters_per_unit))
    layer.timeCodesPerSecond = float(info.fps)
    layer.framesPerSecond = float(info.fps)
    layer.startTimeCode = float(start)
    layer.endTimeCode = float(end)
    layer.defaultPrim = default_prim


def _stitch(scratch_layer: Path, clip_files: list[Path], frames: list[int], final: Path) -> Sdf.Layer:
    """Run StitchClips into ``scratch_layer``; its topology/manifest land beside it."""
    stitched = Sdf.Layer.CreateNew(str(scratch_layer))
    try:
        ok = UsdUtils.StitchClips(
            stitched, [str(c) for c in clip_files], SNOW_PRIM_PATH, float(frames[0]), float(frames[-1])
        )
    except Tf.ErrorException as exc:
        raise OutputError(f"{final}: StitchClips failed: {_first_line(exc)}") from None
    if not ok:
        raise OutputError(f"{final}: StitchClips failed over {len(clip_files)} frame layers")
    return stitched


def _set_clip_asset_paths(layer: Sdf.Layer, asset_paths: list[str]) -> None:
    spec = layer.GetPrimAtPath(SNOW_PRIM_PATH)
    clips = dict(spec.GetInfo("clips"))
    clip_set = dict(clips["default"])
    authored = [Path(a.path).name for a in clip_set["assetPaths"]]
    by_name = {Path(a).name: a for a in asset_paths}
    # Keep StitchClips' order (the "active" indices refer to it); only the anchor changes.
    clip_set["assetPaths"] = Sdf.AssetPathArray([Sdf.AssetPath(by_name[name]) for name in authored])
    clips["default"] = clip_set
    spec.SetInfo("clips", clips)


def _write_shot_layer(out_dir: Path, info: StageInfo) -> Path:
    final = shot_layer_path(out_dir)
    layer = Sdf.Layer.CreateAnonymous(SHOT_LAYER_NAME)
    # Snow first: it is the stronger sublayer, so it wins wherever the scene overlaps /Snow.
    layer.subLayerPaths.append(f"./{SNOW_LAYER_NAME}")
    layer.subLayerPaths.append(Path(info.scene_path).absolute().as_posix() if info.scene_given_absolute
                               else relative_asset_path(info.scene_path, out_dir))
    default_prim = _scene_default_prim(Path(info.scene_path)) or SNOW_PRIM_PATH.name
    _set_layer_metadata(layer, info, info.start_frame, info.end_frame, default_prim)
    _export(layer, final)
    return final


def _scene_default_prim(scene_path: Path) -> str:
    try:
        # Metadata only: a production scene can be gigabytes, and we want one field.
        scene = Sdf.Layer.OpenAsAnonymous(str(scene_path), True)
    except Tf.ErrorException as exc:
        raise SceneError(f"{scene_path}: cannot open scene: {_first_line(exc)}") from None
    if scene is None:
        raise SceneError(f"{scene_path}: cannot open scene")
    return scene.defaultPrim


def _export(layer: Sdf.Layer, final: Path) -> None:
    try:
        with atomic_path(final) as tmp:
            if not layer.Export(str(tmp)):
                raise OutputError(f"{final}: USD could not write the layer")
    except Tf.ErrorException as exc:
        raise OutputError(f"{final}: cannot write: {_first_line(exc)}") from None
    except OSError as exc:
        raise OutputError(f"{final}: cannot write: {exc.strerror or exc}") from None


def _first_line(exc: BaseException) -> str:
    text = str(exc).strip()
    return text.splitlines()[-1].strip() if text else type(exc).__name__

