"""``OUT/stats.json``: the run's settings, the scene's units and bound, and one record per frame.

The records are what the dailies, ``compare`` and the benches read; their keys are the same for
both snow methods where the quantity exists for both (``volume_m3``, ``depth_m``).
"""
from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

from snowpipe import __version__
from snowpipe.exceptions import OutputError, SceneError
from snowpipe.plumbing.fsutil import atomic_write_text, json_default
from snowpipe.publish.layout import stats_path


def write_stats(out_dir: Path, stats: dict) -> Path:
    """Write ``OUT/stats.json`` atomically: pretty-printed, sorted keys, numpy values as JSON."""
    final = stats_path(out_dir)
    try:
        text = json.dumps(stats, indent=2, sort_keys=True, default=json_default) + "\n"
    except TypeError as exc:
        raise OutputError(f"{final}: stats are not JSON-serialisable: {exc}") from None
    try:
        atomic_write_text(final, text)
    except OSError as exc:
        raise OutputError(f"{final}: cannot write: {exc.strerror or exc}") from None
    return final


def read_stats(out_dir: Path) -> dict[str, Any]:
    """``OUT/stats.json``, or {} when it is missing, unreadable or not a JSON object."""
    return load_stats(out_dir)[0]


def stats_problem(out_dir: Path) -> str | None:
    """Why ``OUT/stats.json`` cannot serve the readers (render's EXR headers, dailies, handoff):
    missing, not JSON, or without its settings and frame records; None when it can."""
    return load_stats(out_dir)[1]


def load_stats(out_dir: Path) -> tuple[dict[str, Any], str | None]:
    """:func:`read_stats` and :func:`stats_problem` from one read of the file."""
    path = stats_path(out_dir)
    try:
        stats = json.loads(path.read_text())
    except FileNotFoundError:
        return {}, f"{path}: missing"
    except (OSError, ValueError) as exc:
        return {}, f"{path}: not readable JSON ({type(exc).__name__})"
    if not isinstance(stats, dict):
        return {}, f"{path}: has no simulated settings or frame records"
    if not isinstance(stats.get("settings"), dict) or not isinstance(stats.get("frames"), list):
        return stats, f"{path}: has no simulated settings or frame records"
    return stats, None


def published_metadata(out_dir: Path) -> dict[str, Any]:
    """The EXR header values a lighting TD looks for, from the settings ``OUT`` was simulated with
    (``stats.json``'s ``settings``), plus the version of snowpipe that renders.

    @throw SceneError when ``OUT`` has no stats.json with settings (it was never simulated).
    """
    stats, problem = load_stats(out_dir)
    settings = stats.get("settings") if problem is None else None
    try:
        return {"snowpipe:shot": settings["shot"]["name"],
                "snowpipe:temperature_c": float(settings["snow"]["temperature_c"]),
                "snowpipe:package_radius_m": float(settings["snow"]["package_radius_m"]),
                "snowpipe:grid_resolution": str(settings["grid"].get("resolution")),
                # A preview and a full sim of one shot carry one name: the method tells them apart.
                "snowpipe:method": str(settings["snow"].get("method", "packages")),
                "snowpipe:version": __version__}
    except (TypeError, KeyError, ValueError):
        raise SceneError(f"{problem or f'{stats_path(out_dir)}: its settings lack the shot, snow or grid'}; "
                         f"rerun the same `snowpipe sim` to write it again from the checkpoint") from None


def scene_record(geometry: Any) -> dict[str, Any]:
    """``stats.json``'s ``scene``: units, bound and the time code the scene was read at (handoff
    poses the asset at it), so two outputs can be checked comparable.
    ``geometry``: the ingested ``SceneGeometry``."""
    low, high = geometry.bounds()
    time_code = None if math.isnan(geometry.time_code) else geometry.time_code
    return {"up_axis": geometry.up_axis, "meters_per_unit": geometry.meters_per_unit,
            "bounds_m": {"min": low.tolist(), "max": high.tolist()}, "time_code": time_code}


def frame_record(frame: int, sim: Any, timings: dict[str, float]) -> dict[str, Any]:
    """stats.json's record of a frame: the method's counts (``packages``, or ``exposure`` for the
    exposure method), the volumes (the same keys for both methods) and wall times; the publish
    adds the snow grid's ``active_voxels`` and the ``depth_m``.
    ``sim``: the native SnowSimulation or an ExposurePreview."""
    a = sim.accounting()
    counts_of = getattr(sim, "counts", None)  # only the exposure method has ray counts
    if counts_of is not None:
        counts: dict[str, Any] = {"exposure": counts_of()}
    else:
        counts = {"packages": {
            "emitted": a["packages_emitted"],
            "in_flight": a["packages_in_flight"],
            "deposited": a["packages_deposited"],
            "lost": a["packages_lost"],
            "slid": a["packages_slid"],
            "propagations": a["propagations"],
        }}
    return {
        "frame": frame,
        **counts,
        "volume_m3": {
            "emitted": a["volume_emitted"],
            "deposited": a["volume_deposited"],
            "in_flight": a["volume_in_flight"],
            "lost": a["volume_lost"],
            "lost_unresolved": a["volume_unresolved"],
            "slid": a["volume_slid"],
            "measured": sim.snow_volume(),
        },
        "flushes": a["flushes"],
        "wall_time_s": dict(timings),
    }
