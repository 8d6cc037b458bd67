"""Reproduce Hinks & Museth 2009 Table 2 with snowpipe: time the fig09, fig10 and fig11 shots.

Each shot runs in its own subprocess (so its peak RSS is its own, read from ``os.wait4``'s
rusage) through ``snowpipe.simulate.run_simulation`` into a scratch output folder, and the
table gives, per shot: resolution, r_wp, temperature, our wall time (simulation only, and
total with publish), peak RSS, packages emitted, active snow voxels and the paper's time.

It then runs fig10 twice more through a bare frame loop (no publish), once with the localized
renormalization and once with the full-band ``LevelSetTracker::normalize`` path
(``build_simulation(..., localized_renormalization=False)``), and prints the summed
``renormalize`` phase of both and the speed-up.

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
}
DEFAULT_SHOTS = list(PAPER)
RENORM_SHOT = "fig10_bunny"
TARGET_SHOT, TARGET_S = "fig10_bunny", 10.0  # issue 10: fig10 at its snowfall simulated in 10 s on 2 cores
WIND_TARGET_SHOT, WIND_TARGET_S = "fig12_buildings", 60.0  # the wind issue: under 60 s on 2 cores


# ---------------------------------------------------------------------------------------------
# child: one measurement in this process, one JSON line on stdout


def _frames(cfg, text: str | None) -> tuple[int, int]:
    return parse_frame_range(text) if text else tuple(cfg.shot.frames)


def _child_run(shot: str, out: str, frames: str | None, threads: int | None) -> dict:
    """The shot through run_simulation (ingest, scan, simulate, publish, assemble)."""
    from snowpipe.config import load_shot
    from snowpipe.simulate import run_simulation

    cfg = load_shot(SHOTS / shot)
    t0 = time.perf_counter()
    result = run_simulation(cfg, out_dir=Path(out), frames=_frames(cfg, frames), threads=threads)
    total = time.perf_counter() - t0
    stats = result.stats
    last = stats["frames"][-1]
    setup = sum(stats["setup_time_s"].values())
    return {
        "shot": shot,
        "resolution": cfg.grid.resolution,
        "voxel_size_m": stats["voxel_size_m"],
        "r_wp": cfg.snow.package_radius_m,
        "temperature_c": cfg.snow.temperature_c,
        "frames": [stats["frames"][0]["frame"], last["frame"]],
        "sim_s": setup + stats["sim_time_s"],  # ingest + scan conversion + simulate_frame calls
        "total_s": total,  # the whole run_simulation, publish and assemble included
        "emitted": last["packages"]["emitted"],
        "propagations": last["packages"]["propagations"],
        "lost": last["packages"]["lost"],
        "active_voxels": last["active_voxels"]["snow"],
        "snow_m3": last["volume_m3"]["measured"],
        # Fluid: the initial steady solve plus every frame's re-solves; level set: the rest.
        "fluid_s": stats["setup_time_s"].get("wind", 0.0) + sum(f["wall_time_s"].get("wind", 0.0) for f in stats["frames"]),
    }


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
    p.add_argument("--child", choices=["run", "local", "full"], help=argparse.SUPPRESS)
    p.add_argument("--child-shot", help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    if args.frames is not None:
        try:
            parse_frame_range(args.frames)
        except argparse.ArgumentTypeError as exc:
            p.error(str(exc))
    return args


def _fmt_s(seconds: float) -> str:
    return f"{seconds:.1f}"


def _table(rows: list[list[str]], header: list[str]) -> str:
    widths = [max(len(str(r[i])) for r in [header, *rows]) for i in range(len(header))]
    line = lambda r: "| " + " | ".join(str(c).ljust(w) for c, w in zip(r, widths)) + " |"  # noqa: E731
    return "\n".join([line(header), "|" + "|".join("-" * (w + 2) for w in widths) + "|", *map(line, rows)])


def main(argv: list[str] | None = None) -> int:
    args = _parsed_args(argv)
    if args.child:
        threads = args.threads
        if args.child == "run":
            record = _child_run(args.child_shot, args.out, args.frames, threads)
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
    print(_table(rows, header))
    for record in records:
        if record["fluid_s"] > 0.05:
            level_set_s = record["sim_s"] - record["fluid_s"]
            print(f"\n{record['shot']}: fluid {record['fluid_s']:.1f} s, level set {level_set_s:.1f} s")
        if record["shot"] == WIND_TARGET_SHOT:
            met = record["sim_s"] < WIND_TARGET_S
            print(f"target: {WIND_TARGET_SHOT} sim under {WIND_TARGET_S:g} s on 2 cores; measured "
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
    if args.json:
        Path(args.json).write_text(json.dumps({"shots": records, "renormalization": renorm}, indent=2))
    if scratch is not None:
        scratch.cleanup()
    return exit_code


if __name__ == "__main__":
    sys.exit(main())
