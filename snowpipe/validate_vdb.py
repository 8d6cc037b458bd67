"""``snowpipe validate``'s VDB checks: read a frame's VDB with ``vdb_print`` and compare it with
what the USD layers and ``stats.json`` say it holds.

``vdb_print -l -m`` runs in a subprocess rather than the native core's reader in-process: a
damaged file then costs the check a failed child, never the validator, and the one run gives the
file metadata (``snowpipe:*``, written by ``snowpipe.publish.vdb.write_frame_vdb``), each grid's
class and its voxel size.

Text that the tool or the file supplies (an error, a metadata value, a grid name) is quoted
through :func:`quote_external`: a damaged file can hand back megabytes of binary.
"""
from __future__ import annotations

import math
import re
import shutil
import subprocess
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from snowpipe.exceptions import OutputError
from snowpipe.publish.layout import FIELD_NAMES, STATS_NAME

VDB_PRINT_TIMEOUT_S = 120
#: The most characters of outside text (a tool's error, a file's value) a problem line quotes.
QUOTE_LIMIT = 200
#: vdb_print's report of a good file is a few kB per grid; more than this is a damaged file talking.
_OUTPUT_LIMIT_BYTES = 1 << 20
_ANSI_ESCAPE = re.compile(r"\x1b\[[0-9;]*[A-Za-z]")
# Anchored so that a metadata line whose value says ERROR (a shot named so) is not taken for one.
_ERROR_LINE = re.compile(r"^\s*(?:vdb_print\S*\s+)?ERROR\b")
#: USD's fieldClass token -> the grid class vdb_print names.
_GRID_CLASS = {"levelSet": "level set", "fogVolume": "fog volume", "staggered": "staggered"}
#: vdb_print prints the voxel size to 3 significant digits (0.03125 as 0.0312): up to half a unit
#: in the third digit, 5e-3 relative. Another shot's resolution differs by far more.
_VOXEL_REL_TOL = 5e-3


def quote_external(text: str, limit: int = QUOTE_LIMIT) -> str:
    """``text`` fit to quote in a one-line problem: terminal colours and other non-printable
    characters removed, whitespace runs as one space, and at most ``limit`` characters (an
    ellipsis marks the cut)."""
    text = _ANSI_ESCAPE.sub("", text)
    text = " ".join("".join(c if c.isprintable() else " " for c in text).split())
    return text if len(text) <= limit else text[: limit - 1].rstrip() + "…"


@dataclass(frozen=True)
class VdbGrid:
    """One grid as vdb_print lists it."""

    name: str
    grid_class: str | None  # "level set", "fog volume", "staggered", "unknown"; None if not printed
    voxel_size: float | None  # stage units; None for a non-uniform voxel


@dataclass(frozen=True)
class VdbInfo:
    """A VDB file's file-level metadata (strings) and its grids, in file order."""

    metadata: dict[str, str] = field(default_factory=dict)
    grids: list[VdbGrid] = field(default_factory=list)


@dataclass(frozen=True)
class VdbExpectation:
    """What a published frame VDB should say about itself; None skips that comparison."""

    shot: str | None  # stats.json's shot name
    up_axis: str | None  # the scene's upAxis
    meters_per_unit: float | None  # the scene's metersPerUnit
    voxel_size_m: float | None  # stats.json's voxel_size_m
    units_source: str = "the scene"  # where up_axis and meters_per_unit came from, for the message


def vdb_info(path: Path) -> VdbInfo:
    """Metadata and grids of a VDB file, read with ``vdb_print -l -m``.

    vdb_print exits 0 even on an unreadable file and prints its error on stdout, so any ERROR
    line counts as a failure.

    @throw OutputError  the file does not open as a VDB, or vdb_print is missing or hangs.
    """
    tool = shutil.which("vdb_print")
    if tool is None:
        raise OutputError(f"{path}: cannot check: vdb_print is not on PATH")
    # A file, not a pipe: a garbage string in a damaged VDB can make the error hundreds of MB.
    with tempfile.TemporaryFile() as captured:
        try:
            result = subprocess.run([tool, "-l", "-m", str(path)], stdout=captured, stderr=subprocess.STDOUT,
                                    timeout=VDB_PRINT_TIMEOUT_S)
        except subprocess.TimeoutExpired:
            raise OutputError(f"{path}: vdb_print took over {VDB_PRINT_TIMEOUT_S} s") from None
        captured.seek(0)
        output = _ANSI_ESCAPE.sub("", captured.read(_OUTPUT_LIMIT_BYTES).decode("utf-8", errors="replace"))
    # "\n" only: splitlines() would also break at the form feeds and separators garbage holds.
    errors = [line for line in output.split("\n") if _ERROR_LINE.match(line)]
    if result.returncode != 0 or errors:
        reason = errors[0] if errors else f"vdb_print exited {result.returncode}"
        raise OutputError(f"{path}: not a readable VDB: {quote_external(reason)}")
    return _parse(output)


def vdb_grid_names(path: Path) -> list[str]:
    """Grid names in a VDB file, in file order (see :func:`vdb_info`).

    @throw OutputError  as :func:`vdb_info`.
    """
    return [grid.name for grid in vdb_info(path).grids]


def vdb_problems(path: Path, info: VdbInfo, frames: set[int], field_classes: dict[str, str | None],
                 expect: VdbExpectation) -> list[str]:
    """One line per way the VDB at ``path`` is not the frame VDB its layers point at.

    ``frames``: the frames whose layers point at it; ``field_classes``: grid name -> the
    fieldClass its OpenVDBAsset authors (None: none authored).
    """
    grids = {grid.name: grid for grid in info.grids}
    problems = []
    missing = sorted(set(field_classes) - set(grids))
    if missing:
        has = ", ".join(quote_external(name) for name in sorted(grids)) or "none"
        problems.append(f"{path}: no grid(s) {', '.join(missing)} (has {quote_external(has)})")
    meta = info.metadata
    if not any(key.startswith("snowpipe:") for key in meta):
        problems.append(f"{path}: no snowpipe:* metadata (snowpipe:frame, snowpipe:shot, ...): not a VDB "
                        f"snowpipe published")
        return problems + [text for name in sorted(set(field_classes) & set(grids))
                           for text in _grid_problems(path, grids[name], field_classes[name], expect)]
    for frame in sorted(frames):
        found = meta.get("snowpipe:frame")
        if found is None or not _is_int(found, frame):
            problems.append(_mismatch(path, "snowpipe:frame", found, str(frame),
                                      f"frame {frame}'s layer points at it"))
    if expect.shot is not None and meta.get("snowpipe:shot") != expect.shot:
        problems.append(_mismatch(path, "snowpipe:shot", meta.get("snowpipe:shot"), expect.shot, STATS_NAME))
    if expect.up_axis is not None and meta.get("snowpipe:up_axis") != expect.up_axis:
        problems.append(_mismatch(path, "snowpipe:up_axis", meta.get("snowpipe:up_axis"), expect.up_axis,
                                  expect.units_source))
    if expect.meters_per_unit is not None and not _is_close(meta.get("snowpipe:meters_per_unit"),
                                                            expect.meters_per_unit, 1e-9):
        problems.append(_mismatch(path, "snowpipe:meters_per_unit", meta.get("snowpipe:meters_per_unit"),
                                  f"{expect.meters_per_unit:g}", expect.units_source))
    if expect.voxel_size_m is not None and not _is_close(meta.get("snowpipe:voxel_size_m"), expect.voxel_size_m,
                                                         1e-9):
        problems.append(_mismatch(path, "snowpipe:voxel_size_m", meta.get("snowpipe:voxel_size_m"),
                                  f"{expect.voxel_size_m:g}", "stats.json voxel_size_m"))
    for name in sorted(set(field_classes) & set(grids)):
        problems += _grid_problems(path, grids[name], field_classes[name], expect)
    return problems


def _grid_problems(path: Path, grid: VdbGrid, field_class: str | None, expect: VdbExpectation) -> list[str]:
    problems = []
    wanted_class = _GRID_CLASS.get(field_class or "")
    if wanted_class is not None and grid.grid_class != wanted_class:
        problems.append(f"{path}: grid {grid.name} class is {_shown(grid.grid_class)}, expected '{wanted_class}' "
                        f"(its OpenVDBAsset's fieldClass is {field_class})")
    # The wind grid has the fluid's cells; only the level sets have the sim's voxel.
    if grid.name in FIELD_NAMES and expect.voxel_size_m is not None and expect.meters_per_unit:
        want = expect.voxel_size_m / expect.meters_per_unit
        if grid.voxel_size is None or not math.isclose(grid.voxel_size, want, rel_tol=_VOXEL_REL_TOL):
            found = "non-uniform" if grid.voxel_size is None else f"{grid.voxel_size:g}"
            problems.append(f"{path}: grid {grid.name} voxel size is {found}, expected {want:g} (stats.json "
                            f"voxel_size_m {expect.voxel_size_m:g} in metersPerUnit {expect.meters_per_unit:g})")
    return problems


def _mismatch(path: Path, key: str, found: str | None, expected: str, source: str) -> str:
    if found is None:
        return f"{path}: no {key} metadata, expected '{expected}' ({source}): not a VDB snowpipe published here"
    return f"{path}: {key} is {_shown(found)}, expected '{expected}' ({source})"


def _shown(value: str | None) -> str:
    return "none" if value is None else f"'{quote_external(value)}'"


def _is_int(text: str, value: int) -> bool:
    try:
        return int(text.strip()) == value
    except ValueError:
        return False


def _is_close(text: str | None, value: float, rel_tol: float) -> bool:
    try:
        return text is not None and math.isclose(float(text), value, rel_tol=rel_tol)
    except ValueError:
        return False


def _parse(output: str) -> VdbInfo:
    """vdb_print -l -m's report: ``key: value`` file metadata up to the first ``Name:`` line,
    then per grid its ``class:`` (under "Additional metadata") and ``voxel size:`` (under
    "Transform"; "voxel dimensions" when non-uniform)."""
    metadata: dict[str, str] = {}
    grids: list[dict[str, Any]] = []
    for line in output.splitlines():
        if line.startswith("Name: "):
            grids.append({"name": line[len("Name: "):].strip(), "class": None, "voxel": None})
        elif not grids:
            key, sep, value = line.partition(": ")
            if sep and not line.startswith((" ", "VDB version")):
                metadata[key] = value
        elif line.startswith("  class: ") and grids[-1]["class"] is None:
            grids[-1]["class"] = line.split(": ", 1)[1].strip()
        elif line.startswith("  voxel size: ") and grids[-1]["voxel"] is None:
            try:
                grids[-1]["voxel"] = float(line.split(": ", 1)[1])
            except ValueError:
                pass
    return VdbInfo(metadata, [VdbGrid(g["name"], g["class"], g["voxel"]) for g in grids])
