"""The names of a published output folder ``OUT``, spelled once for the writers and the readers.

::

    vdb/snow.NNNN.vdb       grids ``snow`` and ``surface`` (written by the native core)
    frames/snow.NNNN.usdc   /Snow (Xform) with /Snow/Mesh and /Snow/Volume for frame NNNN
    snow.usda               UsdUtils.StitchClips over the frame layers (+ .topology/.manifest)
    shot_snow.usda          sublayers snow.usda and the input scene
    depth/depth.NNNN.png    top-view snow depth map (and .exr, float metres)
    drift/drift.NNNN.png    top-view change in snow depth by drifting snow (drift.mode = "saltation")
    stats.json              run statistics

This module imports nothing of the simulation or of USD: ``render/``, ``validate`` and
``handoff`` read published folders through it.
"""
from __future__ import annotations

import re
from pathlib import Path

#: Volume field relationship name == OpenVDBAsset prim name == VDB grid name.
FIELD_NAMES: tuple[str, ...] = ("snow", "surface")
SNOW_LAYER_NAME = "snow.usda"
SHOT_LAYER_NAME = "shot_snow.usda"
STATS_NAME = "stats.json"
FRAMES_DIR = "frames"
VDB_DIR = "vdb"
DEPTH_DIR = "depth"
DRIFT_DIR = "drift"


def frame_layer_path(out_dir: Path | str, frame: int) -> Path:
    """``OUT/frames/snow.NNNN.usdc``: the USD layer holding one frame's snow."""
    return Path(out_dir) / FRAMES_DIR / f"snow.{int(frame):04d}.usdc"


def vdb_path(out_dir: Path | str, frame: int) -> Path:
    """``OUT/vdb/snow.NNNN.vdb``: the native core's level sets for one frame."""
    return Path(out_dir) / VDB_DIR / f"snow.{int(frame):04d}.vdb"


def snow_layer_path(out_dir: Path | str) -> Path:
    """``OUT/snow.usda``: the value-clip assembly over all frame layers."""
    return Path(out_dir) / SNOW_LAYER_NAME


def shot_layer_path(out_dir: Path | str) -> Path:
    """``OUT/shot_snow.usda``: scene plus snow, the file artists open."""
    return Path(out_dir) / SHOT_LAYER_NAME


def stats_path(out_dir: Path | str) -> Path:
    """``OUT/stats.json``: the run's settings and per-frame records."""
    return Path(out_dir) / STATS_NAME


def depth_png_path(out_dir: Path | str, frame: int) -> Path:
    """``OUT/depth/depth.NNNN.png``."""
    return Path(out_dir) / DEPTH_DIR / f"depth.{int(frame):04d}.png"


def depth_exr_path(out_dir: Path | str, frame: int) -> Path:
    """``OUT/depth/depth.NNNN.exr``: the same map as float metres (compare mode subtracts two)."""
    return Path(out_dir) / DEPTH_DIR / f"depth.{int(frame):04d}.exr"


def drift_png_path(out_dir: Path | str, frame: int) -> Path:
    """``OUT/drift/drift.NNNN.png``: the change in snow depth that frame's drift made."""
    return Path(out_dir) / DRIFT_DIR / f"drift.{int(frame):04d}.png"


def frame_ranges(frames: list[int]) -> str:
    """Frame numbers as a reader writes them: ``1-2, 5-6`` for [1, 2, 5, 6], ``3`` for [3]."""
    runs: list[list[int]] = []
    for frame in sorted(frames):
        if runs and frame == runs[-1][1] + 1:
            runs[-1][1] = frame
        else:
            runs.append([frame, frame])
    return ", ".join(f"{a}" if a == b else f"{a}-{b}" for a, b in runs)


def frame_published(out_dir: Path | str, frame: int) -> bool:
    """Whether ``frame``'s VDB and USD layer are both on disk."""
    return vdb_path(out_dir, frame).is_file() and frame_layer_path(out_dir, frame).is_file()


def published_frames(out_dir: Path | str, first: int, last: int) -> list[int]:
    """The frames of ``first..last`` that have a USD layer."""
    return [f for f in range(first, last + 1) if frame_layer_path(out_dir, f).exists()]


#: (folder, file name pattern) of every per-frame file a sim publishes.
_FRAME_FILES: tuple[tuple[str, re.Pattern[str]], ...] = (
    (FRAMES_DIR, re.compile(r"snow\.-?\d{4,}\.usdc")), (VDB_DIR, re.compile(r"snow\.-?\d{4,}\.vdb")),
    (DEPTH_DIR, re.compile(r"depth\.-?\d{4,}\.(png|exr)")), (DRIFT_DIR, re.compile(r"drift\.-?\d{4,}\.png")))


def published_frame_files(out_dir: Path | str) -> list[Path]:
    """Every per-frame file of ``OUT`` (layers, VDBs, depth and drift maps), by its name alone:
    what ``--restart`` replaces, so that no frame of the discarded run is left beside new ones."""
    found = []
    for folder, pattern in _FRAME_FILES:
        path = Path(out_dir) / folder
        if path.is_dir():
            found += sorted(p for p in path.iterdir() if pattern.fullmatch(p.name) and p.is_file())
    return found
