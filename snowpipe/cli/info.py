"""``snowpipe info SHOT``: the scene summary (prims, triangles, bound, units) and the estimate
of voxels, packages and memory the simulation will need."""
from __future__ import annotations

import argparse
import json
import logging
import sys
from typing import Any, Sequence

from snowpipe.cli import run_guarded
from snowpipe.cli.common import add_overrides, add_scale_guards, add_shot, make_parser

log = logging.getLogger(__name__)


def _parsed_args(argv: Sequence[str] | None) -> argparse.Namespace:
    parser = make_parser("info", __doc__.splitlines()[0])
    add_shot(parser)
    add_overrides(parser)
    parser.add_argument("--json", action="store_true", help="print JSON instead of text")
    add_scale_guards(parser)
    return parser.parse_args(argv)


def shot_info(cfg: Any, max_memory_bytes: int | None = None, force: bool = False) -> dict[str, Any]:
    """Scene summary plus the resource estimate; the library call behind ``snowpipe info``.

    @throw ResourceError (exit 2) when the shot is out of scale (``check_scale``), unless ``force``.
    """
    from snowpipe.core import angle_of_repose
    from snowpipe.ingest import scene_summary
    from snowpipe.plumbing.log import usd_diagnostics_as_log
    from snowpipe.plumbing.resources import check_scale, estimate

    with usd_diagnostics_as_log(log):  # USD's own warnings as log lines, as in sim
        summary = scene_summary(cfg.scene_path, cfg.shot.frames[0])
    lo, hi = summary["bounds_m"]["min"], summary["bounds_m"]["max"]
    est = estimate(cfg, lo, hi, summary["surface_area_m2"], summary["up_axis"])
    warnings = check_scale(cfg, est, max_memory_bytes, force=force)
    return {
        "warnings": warnings,
        "shot": cfg.shot.name,
        "scene": summary,
        "frames": list(cfg.shot.frames),
        "angle_of_repose_deg": angle_of_repose(cfg.snow.temperature_c),
        "estimate": {
            "voxel_size_m": est.voxel_size_m,
            "active_voxels": est.active_voxels,
            "packages": est.packages,
            "propagations": est.propagations,
            "memory_mib": est.memory_mib,
        },
    }


def _text(info: dict[str, Any]) -> str:
    s, e = info["scene"], info["estimate"]
    lo, hi = s["bounds_m"]["min"], s["bounds_m"]["max"]
    lines = [
        f"shot        {info['shot']}  frames {info['frames'][0]}-{info['frames'][1]}",
        f"scene       {s['source']}",
        f"units       upAxis {s['up_axis']}, metersPerUnit {s['meters_per_unit']:g}",
        "read at     " + ("the default time" if s["time_code"] is None else f"time {s['time_code']:g}")
        + (f"; {len(s['animated'])} prims move or change over time (first {s['animated'][0]})"
           if s["animated"] else "; nothing animated"),
        f"prims       {s['prims']} collected " + ", ".join(f"{k} {v}" for k, v in sorted(s["prims_by_type"].items())),
        f"triangles   {s['triangles']:,} ({s['non_receiving_triangles']:,} not receiving snow)",
        "bound (m)   " + " .. ".join("(" + ", ".join(f"{c:.3f}" for c in v) + ")" for v in (lo, hi)) + "  [sim frame, Z up]",
        f"skipped     " + (", ".join(f"{k} {v}" for k, v in sorted(s["skipped"].items())) or "none"),
        f"repose      {info['angle_of_repose_deg']:.3f} deg",
        f"voxel       {e['voxel_size_m']:.4g} m",
        f"estimate    {e['active_voxels']:,} active voxels, {e['packages']:,} packages, {e['propagations']:,} propagations, "
        f"{e['memory_mib']:,} MiB peak",
    ]
    lines += [f"warning     {w}" for w in info["warnings"]]
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    args = _parsed_args(sys.argv[1:] if argv is None else argv)

    def body() -> int:
        from snowpipe.config import load_shot
        from snowpipe.plumbing.log import setup_logging

        setup_logging(args.verbose - args.quiet, args.log_json)
        info = shot_info(load_shot(args.shot, args.overrides), args.max_memory, args.force)
        print(json.dumps(info, indent=2, default=str) if args.json else _text(info))
        return 0

    return run_guarded(body)


if __name__ == "__main__":
    sys.exit(main())
