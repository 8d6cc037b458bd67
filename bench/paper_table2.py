"""Reproduce Hinks & Museth 2009 Table 2 with snowpipe: time the fig09-fig12 shots, and fig12_drift
(drifting snow, beyond the paper: fluid, drift and level-set time reported apart).

Each shot runs in its own subprocess (so its peak RSS is its own, read from ``os.wait4``'s
rusage) through ``snowpipe.simulate.run_simulation`` into a scratch output folder, and the
table gives, per shot: resolution, r_wp, temperature, our wall time (simulation only, and
total with publish), peak RSS, packages emitted, active snow voxels and the paper's time.

It then runs fig10 twice more through a bare frame loop (no publish), once with the localized
renormalization and once with the full-band ``LevelSetTracker::normalize`` path
(``build_simulation(..., localized_renormalization=False)``), and prints the summed
``renormalize`` phase of both and the speed-up.

Issue 13's publish off the critical path: at each ``--overlap`` resolution (default 128 and
256) fig10 runs three times more, each a child with the same ``--threads``: ``snowpipe sim``
(run_simulation, each frame published while the next simulates), the simulation alone
(ingest, scan and the simulate_frame calls, publishing off) and the serial loop (publish, then
the next frame), with their wall times, the ratio of the first two (target 1.3x), peak RSS of
all three (the overlap may add one frame's grids and mesh to the serial run's) and the last
frame's file sizes. ``--frame-size-at 512`` adds one run at 512 voxels for the file sizes only
(target: a frame at most 50 MB); ``--frame-size-set KEY=VALUE`` overrides its settings.

Usage::

    .venv/bin/python bench/paper_table2.py                      # every Table 2 shot, all frames
    .venv/bin/python bench/paper_table2.py --shots fig10_bunny --frames 1-4 --threads 2

``--frames A-B`` publishes frames A..B and stops the simulation after B, so a shorter range
also means less snow (frame i of n has received i/n of the snowfall).
Exit codes: 0 success, 1 a shot failed, 2 bad usage.
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from snowpipe.cli.common import parse_frame_range, positive_int

REPO = Path(__file__).resolve().parents[1]
SHOTS = REPO / "shots"

#: shot -> (paper figure, paper Table 2 time). The paper ran on a 2.0 GHz single core.
PAPER = {
    "fig09_spheres_m2": ("Fig. 9 (-2 C)", "~1.5 h"),
    "fig09_spheres_m8": ("Fig. 9 (-8 C)", "~1.5 h"),
    "fig10_bunny": ("Fig. 10", "~3 h"),
    "fig11_statue": ("Fig. 11", "~4 h"),
    "fig12_buildings": ("Fig. 12 (wind)", "~4 h"),
    "fig12_drift": ("beyond (drifting snow)", "-"),
}
DEFAULT_SHOTS = list(PAPER)
RENORM_SHOT = "fig10_bunny"
TARGET_SHOT, TARGET_S = "fig10_bunny", 10.0  # issue 10: fig10 at its snowfall simulated in 10 s on 2 cores
WIND_TARGET_SHOT, WIND_TARGET_S = "fig12_buildings", 60.0  # the wind issue: under 60 s on 2 cores
OVERLAP_SHOT, OVERLAP_TARGET = "fig10_bunny", 1.3  # issue 13: snowpipe sim at most 1.3x the simulation alone
FRAME_TARGET_MB = 50.0  # issue 13: a 512-voxel fig10 frame (VDB + USD layer) at most 50 MB
DRIFT_TARGET_SHOT, DRIFT_TARGET_S = "fig12_drift", 120.0  # issue 11 (drifting snow): under 120 s on 2 cores
TARGETS = ((WIND_TARGET_SHOT, WIND_TARGET_S), (DRIFT_TARGET_SHOT, DRIFT_TARGET_S))


# ---------------------------------------------------------------------------------------------
# child: one measurement in this process, one JSON line on stdout


def _frames(cfg, text: str | None) -> tuple[int, int]:
    return parse_frame_range(text) if text else tuple(cfg.shot.frames)


def _child_run(shot: str, out: str, frames: str | None, threads: int | None, overrides: list[str],
               overlap: bool = True) -> dict:
    """The shot through run_simulation (ingest, scan, simulate, publish, assemble); ``overlap``
    False publishes each frame before the next simulates (the serial loop)."""
    from snowpipe.config import load_shot
    from snowpipe.publish.layout import frame_layer_path, vdb_path
    from snowpipe.simulate import run_simulation

    cfg = load_shot(SHOTS / shot, overrides)
    t0 = time.perf_counter()
    result = run_simulation(cfg, out_dir=Path(out), frames=_frames(cfg, frames), threads=threads, overlap=overlap)
    total = time.perf_counter() - t0
    frame = result.frames_published[-1]
    stats = result.stats
    last = stats["frames"][-1]
    setup = sum(stats["setup_time_s"].values())
    packages = last.get("packages", {})  # none for snow.method = "exposure"
    return {
        "shot": shot,
        "resolution": cfg.grid.resolution,
        "voxel_size_m": stats["voxel_size_m"],
        "r_wp": cfg.snow.package_radius_m,
        "temperature_c": cfg.snow.temperature_c,
        "frames": [stats["frames"][0]["frame"], last["frame"]],
        "sim_s": setup + stats["sim_time_s"],  # ingest + scan conversion + simulate_frame calls
        "total_s": total,  # the whole run_simulation, publish and assemble included
        "emitted": packages.get("emitted", 0),
        "propagations": packages.get("propagations", 0),
        "lost": packages.get("lost", 0),
        "active_voxels": last["active_voxels"]["snow"],
        "snow_m3": last["volume_m3"]["measured"],
        # Fluid: the initial steady solve plus every frame's re-solves; level set: the rest.
        "fluid_s": stats["setup_time_s"].get("wind", 0.0) + sum(f["wall_time_s"].get("wind", 0.0) for f in stats["frames"]),
        # The last frame's files: its VDB and its USD layer (the mesh).
        "frame_vdb_mb": vdb_path(Path(out), frame).stat().st_size / 1e6,
        "frame_layer_mb": frame_layer_path(Path(out), frame).stat().st_size / 1e6,
        # Drifting snow: the saltation pass and its renormalization (its slides are level set).
        "drift_s": sum(f["wall_time_s"].get("drift", 0.0) for f in stats["frames"]),
    }


def _child_alone(shot: str, frames: str | None, threads: int | None, overrides: list[str]) -> dict:
    """The simulation alone, publishing off: ingest, scan conversion and the same frames'
    simulate_frame calls, in one wall time (what run_simulation's publish thread overlaps)."""
    from snowpipe.config import load_shot
    from snowpipe.ingest import load_scene
    from snowpipe.snowmodel import build_simulation, set_threads

    cfg = load_shot(SHOTS / shot, overrides)
    t0 = time.perf_counter()
    set_threads(threads)
    _, last = _frames(cfg, frames)
    sim = build_simulation(cfg, load_scene(cfg.scene_path))
    for _ in range(cfg.shot.frames[0], last + 1):
        sim.simulate_frame()
    return {"shot": shot, "alone_s": time.perf_counter() - t0, "resolution": cfg.grid.resolution}


def _child_renorm(shot: str, frames: str | None, threads: int | None, localized: bool) -> dict:
    """The shot's frames through a bare simulate_frame loop, no publish."""
    from snowpipe.config import load_shot
    from snowpipe.ingest import load_scene
    from snowpipe.snowmodel import build_simulation, set_threads

    cfg = load_shot(SHOTS / shot)
    set_threads(threads)
    _, last = _frames(cfg, frames)
    geometry = load_scene(cfg.scene_path)
    sim = build_simulation(cfg, geometry, localized_renormalization=localized)
    phases: dict[str, float] = {}
    t0 = time.perf_counter()
    for _ in range(cfg.shot.frames[0], last + 1):
        for key, value in sim.simulate_frame().items():
            phases[key] = phases.get(key, 0.0) + value
    loop = time.perf_counter() - t0
    return {"shot": shot, "localized": localized, "loop_s": loop, "phases": phases,
            "snow_m3": sim.snow_volume(), "active_voxels": sim.phi_snow().active_voxel_count}


# ---------------------------------------------------------------------------------------------
# parent


def _spawn(args: list[str]) -> tuple[dict | None, float, str]:
    """Run this script as a child; (its JSON, its peak RSS in MiB, its stderr tail)."""
    with tempfile.TemporaryFile("w+") as err, tempfile.TemporaryFile("w+") as out:
        proc = subprocess.Popen([sys.executable, __file__, *args], stdout=out, stderr=err, cwd=REPO)
        _, status, usage = os.wait4(proc.pid, 0)
        proc.returncode = os.waitstatus_to_exitcode(status)
        out.seek(0)
        err.seek(0)
        lines = [line for line in out.read().splitlines() if line.startswith("{")]
        tail = "\n".join(err.read().splitlines()[-5:])
    rss_mib = usage.ru_maxrss / 1024.0  # Linux: kilobytes
    if proc.returncode != 0 or not lines:
        return None, rss_mib, tail
    return json.loads(lines[-1]), rss_mib, tail


def _parsed_args(argv: list[str] | None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--shots", default=",".join(DEFAULT_SHOTS),
                   help="comma-separated shot folders under shots/ (default: %(default)s)")
    p.add_argument("--threads", type=positive_int, default=None, help="native threads (default: the CPU count)")
    p.add_argument("--frames", default=None, help="A-B: publish A..B and stop after B (default: each shot's range)")
    p.add_argument("--out", default=None, help="output folder (default: a temporary folder, removed after)")
    p.add_argument("--no-renorm", action="store_true", help="skip the localized vs full renormalization timing")
    p.add_argument("--json", default=None, help="also write the measurements to this JSON file")
    p.add_argument("--overlap", default="128,256",
                   help="fig10 grid resolutions at which to time snowpipe sim against the simulation alone "
                        "('' skips; default: %(default)s)")
    p.add_argument("--frame-size-at", type=positive_int, default=None, metavar="RES",
                   help="also run fig10 at this grid resolution and report its last frame's file sizes")
    p.add_argument("--frame-size-set", action="append", default=[], metavar="KEY=VALUE",
                   help="a --set for the --frame-size-at run only (e.g. snow.method=exposure for the layout in seconds)")
    p.add_argument("--child", choices=["run", "serial", "local", "full", "alone"], help=argparse.SUPPRESS)
    p.add_argument("--child-shot", help=argparse.SUPPRESS)
    p.add_argument("--child-set", action="append", default=[], help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    if args.frames is not None:
        try:
            parse_frame_range(args.frames)
        except argparse.ArgumentTypeError as exc:
            p.error(str(exc))
    try:
        args.overlap = [int(r) for r in args.overlap.split(",") if r.strip()]
    except ValueError:
        p.error(f"--overlap {args.overlap!r}: expected comma-separated grid resolutions, e.g. 128,256")
    return args


def _fmt_s(seconds: float) -> str:
    return f"{seconds:.1f}"


def _table(rows: list[list[str]], header: list[str]) -> str:
    widths = [max(len(str(r[i])) for r in [header, *rows]) for i in range(len(header))]
    line = lambda r: "| " + " | ".join(str(c).ljust(w) for c, w in zip(r, widths)) + " |"  # noqa: E731
    return "\n".join([line(header), "|" + "|".join("-" * (w + 2) for w in widths) + "|", *map(line, rows)])


def _load() -> str:
    return "load average " + " ".join(f"{v:.1f}" for v in os.getloadavg())


def _overlap_table(args: argparse.Namespace, common: list[str], out_root: Path) -> tuple[list[dict], int]:
    """Issue 13: fig10's snowpipe sim (publish overlapped with the next frame) against the
    simulation alone (publishing off), same threads, at each --overlap resolution; then the
    last frame's file sizes at --frame-size-at."""
    if not (SHOTS / OVERLAP_SHOT / "shot.toml").is_file():
        return [], 0
    rows, records, exit_code = [], [], 0
    runs = [(res, True) for res in args.overlap] + ([(args.frame_size_at, False)] if args.frame_size_at else [])
    for res, timed in runs:
        grid = ["--child-set", f"grid.resolution={res}"]
        if not timed:
            grid += [a for text in args.frame_size_set for a in ("--child-set", text)]
        before = _load()
        print(f"running {OVERLAP_SHOT} at {res} voxels: snowpipe sim ({before}) ...", file=sys.stderr, flush=True)
        run, run_rss, tail = _spawn(["--child", "run", "--child-shot", OVERLAP_SHOT,
                                     "--out", str(out_root / f"{OVERLAP_SHOT}-{res}"), *common, *grid])
        alone, alone_rss, serial, serial_rss = None, 0.0, None, 0.0
        if run is not None and timed:
            print(f"running {OVERLAP_SHOT} at {res} voxels: simulation alone ...", file=sys.stderr, flush=True)
            alone, alone_rss, tail = _spawn(["--child", "alone", "--child-shot", OVERLAP_SHOT, *common, *grid])
            print(f"running {OVERLAP_SHOT} at {res} voxels: serial publish ...", file=sys.stderr, flush=True)
            serial, serial_rss, tail = _spawn(["--child", "serial", "--child-shot", OVERLAP_SHOT, "--out",
                                               str(out_root / f"{OVERLAP_SHOT}-{res}-serial"), *common, *grid])
        if run is None or (timed and (alone is None or serial is None)):
            print(f"error: {OVERLAP_SHOT} at {res} voxels failed:\n{tail}", file=sys.stderr)
            exit_code = 1
            continue
        record = {"resolution": res, "sim_s": run["total_s"], "sim_rss_mib": run_rss,
                  "frame_vdb_mb": run["frame_vdb_mb"], "frame_layer_mb": run["frame_layer_mb"],
                  "load_before": before, "load_after": _load()}
        if alone is not None and serial is not None:
            record.update(alone_s=alone["alone_s"], alone_rss_mib=alone_rss, ratio=run["total_s"] / alone["alone_s"],
                          serial_s=serial["total_s"], serial_rss_mib=serial_rss)
        records.append(record)
        nan = float("nan")
        rows.append([f"{res}^3", _fmt_s(record["sim_s"]), _fmt_s(record.get("alone_s", nan)),
                     f"{record.get('ratio', nan):.2f}", _fmt_s(record.get("serial_s", nan)),
                     f"{run_rss:.0f}", f"{alone_rss:.0f}", f"{serial_rss:.0f}",
                     f"{record['frame_vdb_mb']:.1f}", f"{record['frame_layer_mb']:.1f}",
                     f"{record['load_before']} / {record['load_after']}"])
    if rows:
        print(f"\npublish off the critical path ({OVERLAP_SHOT}; target: snowpipe sim at most "
              f"{OVERLAP_TARGET:g}x the simulation alone; frame = the last frame's files):")
        print(_table(rows, ["res", "snowpipe sim s", "sim alone s", "ratio", "serial publish s", "sim peak RSS MiB",
                            "alone peak RSS MiB", "serial peak RSS MiB", "frame VDB MB", "frame layer MB",
                            "machine load before / after"]))
        for r in records:
            if "ratio" in r:
                print(f"target at {r['resolution']}: ratio {r['ratio']:.2f}: "
                      f"{'met' if r['ratio'] <= OVERLAP_TARGET else 'NOT met'}")
            else:
                size = r["frame_vdb_mb"] + r["frame_layer_mb"]
                print(f"frame size at {r['resolution']}: {size:.1f} MB (target {FRAME_TARGET_MB:g} MB): "
                      f"{'met' if size <= FRAME_TARGET_MB else 'NOT met'}")
    return records, exit_code


def main(argv: list[str] | None = None) -> int:
    args = _parsed_args(argv)
    if args.child:
        threads = args.threads
        if args.child in ("run", "serial"):
            record = _child_run(args.child_shot, args.out, args.frames, threads, args.child_set,
                                overlap=args.child == "run")
        elif args.child == "alone":
            record = _child_alone(args.child_shot, args.frames, threads, args.child_set)
        else:
            record = _child_renorm(args.child_shot, args.frames, threads, localized=args.child == "local")
        print(json.dumps(record))
        return 0

    shots = [s.strip() for s in args.shots.split(",") if s.strip()]
    missing = [s for s in shots if not (SHOTS / s / "shot.toml").is_file()]
    if missing:
        print(f"error: no shot {', '.join(missing)} under {SHOTS}", file=sys.stderr)
        return 2
    common = []
    if args.threads is not None:
        common += ["--threads", str(args.threads)]
    if args.frames is not None:
        common += ["--frames", args.frames]

    scratch = None
    if args.out is None:
        scratch = tempfile.TemporaryDirectory(prefix="snowpipe-table2-")
        out_root = Path(scratch.name)
    else:
        out_root = Path(args.out)
    exit_code = 0
    records = []
    rows = []
    for shot in shots:
        print(f"running {shot} ...", file=sys.stderr, flush=True)
        record, rss, tail = _spawn(["--child", "run", "--child-shot", shot, "--out", str(out_root / shot), *common])
        if record is None:
            print(f"error: {shot} failed:\n{tail}", file=sys.stderr)
            exit_code = 1
            continue
        record["peak_rss_mib"] = rss
        records.append(record)
        fig, paper_time = PAPER.get(shot, ("-", "-"))
        rows.append([shot, fig, f"{record['resolution']}^3", f"{record['r_wp']:g} m", f"{record['temperature_c']:g} C",
                     f"{record['frames'][0]}-{record['frames'][1]}", _fmt_s(record["sim_s"]), _fmt_s(record["total_s"]),
                     f"{rss:.0f}", f"{record['emitted']:,}", f"{record['propagations']:,}",
                     f"{1000.0 * record['sim_s'] / max(1, record['propagations']):.3f}",
                     f"{record['active_voxels']:,}", f"{record['snow_m3']:.4g}", paper_time])
    header = ["shot", "paper", "res", "r_wp", "temp", "frames", "sim s", "total s", "peak RSS MiB",
              "packages", "propagations", "sim ms/propagation", "active voxels", "snow m3", "paper time"]
    if rows:
        print(_table(rows, header))
    for record in records:
        if record["fluid_s"] > 0.05 or record["drift_s"] > 0.0:
            level_set_s = record["sim_s"] - record["fluid_s"] - record["drift_s"]
            print(f"\n{record['shot']}: fluid {record['fluid_s']:.1f} s, drift {record['drift_s']:.1f} s, "
                  f"level set {level_set_s:.1f} s")
        for shot, target_s in TARGETS:
            if record["shot"] == shot:
                met = record["sim_s"] < target_s
                print(f"target: {shot} sim under {target_s:g} s on 2 cores; measured "
                      f"{record['sim_s']:.1f} s: {'met' if met else 'NOT met'}"
                      + ("" if args.frames is None else f" (frames {args.frames} only, not the full shot)"))
        if record["shot"] == TARGET_SHOT:
            met = record["sim_s"] < TARGET_S
            print(f"\ntarget: {TARGET_SHOT} sim under {TARGET_S:g} s on 2 cores; measured {record['sim_s']:.1f} s "
                  f"(total with publish {record['total_s']:.1f} s) on {os.cpu_count()} CPUs: "
                  f"{'met' if met else 'NOT met'}"
                  + ("" if args.frames is None else f" (frames {args.frames} only, not the full shot)"))

    renorm = {}
    if not args.no_renorm and (SHOTS / RENORM_SHOT / "shot.toml").is_file():
        for mode in ("local", "full"):
            print(f"running {RENORM_SHOT} renormalization={mode} ...", file=sys.stderr, flush=True)
            record, rss, tail = _spawn(["--child", mode, "--child-shot", RENORM_SHOT, *common])
            if record is None:
                print(f"error: {RENORM_SHOT} ({mode}) failed:\n{tail}", file=sys.stderr)
                exit_code = 1
                continue
            record["peak_rss_mib"] = rss
            renorm[mode] = record
        if len(renorm) == 2:
            local, full = renorm["local"], renorm["full"]
            renorm_s = {name: r["phases"].get("renormalize", 0.0) for name, r in renorm.items()}
            rows = [[label, _fmt_s(renorm_s[name]), _fmt_s(r["loop_s"]), f"{r['peak_rss_mib']:.0f}",
                     f"{r['snow_m3']:.4g}", f"{r['active_voxels']:,}"]
                    for label, name, r in (("localized", "local", local), ("full band", "full", full))]
            print(f"\nrenormalization on {RENORM_SHOT} (same grid, same run, no publish):")
            print(_table(rows, ["renormalization", "renormalize s", "frame loop s", "peak RSS MiB", "snow m3",
                                "active voxels"]))
            if renorm_s["local"] > 0:
                print(f"speed-up of the renormalize phase: {renorm_s['full'] / renorm_s['local']:.1f}x")
    overlap, code = _overlap_table(args, common, out_root)
    exit_code = exit_code or code
    if args.json:
        Path(args.json).write_text(json.dumps({"shots": records, "renormalization": renorm, "overlap": overlap},
                                              indent=2))
    if scratch is not None:
        scratch.cleanup()
    return exit_code


if __name__ == "__main__":
    sys.exit(main())
