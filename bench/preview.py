"""The exposure preview's timings (issue 12), the full method beside it, and where the two differ.

    .venv/bin/python bench/preview.py                       # everything below
    .venv/bin/python bench/preview.py --runs 5 --skip-full --skip-scale --skip-table

1. **Whole process.** ``snowpipe sim shots/fig10_bunny --set snow.method=exposure`` at 128
   voxels, one frame, ``--threads 2``, as a fresh subprocess each time (interpreter start,
   ingest and publish included): the median of ``--runs`` wall times (target <= 3 s), and the
   exposure + level_set + publish phases of its stats.json (target <= 2 s).
2. **The full method**, the same scene and frame, once (``snow.method = packages``).
3. **Scale.** The preview at 128, 256 and 512 voxels: the median wall time of ``--scale-runs``
   and peak memory (the child's ru_maxrss); targets <= 3, <= 6 s and <= 30 s.
4. **Where the methods differ.** Both methods on the retention scene (tests/snow_scenes.py,
   issue 10's table: ground, block, board on legs, ball; -5 C, 0.2 m of snowfall), depths side by
   side at board edges, caps, drip lines and shelter edges, where no threshold is tested.

Record the machine and its load with any number you quote: the 2-core CI machine is shared.
"""
from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parents[1]
FIG10 = REPO / "shots" / "fig10_bunny"
sys.path.insert(0, str(REPO / "tests"))  # the retention scene lives with the tests


def run_sim(out: Path, method: str, resolution: int, threads: int) -> tuple[float, int, dict[str, Any]]:
    """One ``snowpipe sim`` subprocess: (wall seconds, peak RSS bytes, stats.json)."""
    cmd = [sys.executable, "-m", "snowpipe", "sim", str(FIG10), "--out", str(out), "--restart", "-q",
           "--threads", str(threads), "--set", f"snow.method={method}", "--set", "shot.frames=[1,1]",
           "--set", f"grid.resolution={resolution}"]
    t0 = time.perf_counter()
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    _, status, usage = os.wait4(proc.pid, 0)
    wall = time.perf_counter() - t0
    proc.returncode = os.waitstatus_to_exitcode(status)
    err = proc.stderr.read().decode() if proc.stderr else ""
    if proc.returncode != 0:
        raise SystemExit(f"bench/preview.py: {' '.join(cmd)} failed ({proc.returncode}): {err.strip()}")
    stats = json.loads((out / "stats.json").read_text())
    return wall, usage.ru_maxrss * 1024, stats


def phases(stats: dict[str, Any]) -> float:
    wall = stats["frames"][-1]["wall_time_s"]
    return wall.get("exposure", 0.0) + wall.get("level_set", 0.0) + wall.get("publish", 0.0)


def depth_table() -> list[tuple[str, float, float]]:
    """Both methods' depths (m) at the places where they are expected to differ."""
    import numpy as np
    from snow_scenes import BALL_CENTRE, BALL_RADIUS, BLOCK, BOARD, RETENTION_SETTINGS, make_retention_simulation, \
        retention_scene

    from snowpipe.core import native
    _native = native()
    from snowpipe.publish.depthmap import column_depths

    dx = RETENTION_SETTINGS["voxel_size"]
    packages = make_retention_simulation(frames=1)
    packages.simulate_frame()
    s = _native.ExposureSettings()
    s.voxel_size_m, s.snowfall_depth_m = dx, RETENTION_SETTINGS["depth"]
    s.temperature_c = RETENTION_SETTINGS["temperature"]
    points, triangles = retention_scene()
    exposure = _native.ExposureSnow(s, np.ascontiguousarray(points), np.ascontiguousarray(triangles, np.int32),
                                    np.ones(len(triangles), np.uint8))
    exposure.simulate_frame()

    (_, by0, _), (bx1, by1, bz1) = BLOCK
    (cx0, cy0, cz0), (cx1, cy1, cz1) = BOARD
    block_y = np.linspace(by0 + 0.3, by1 - 0.3, 9)
    board_y = np.linspace(cy0 + 0.3, cy1 - 0.3, 9)
    ground, roof, board_top, under = (-0.5, 1.0), (bz1 - 0.2, bz1 + 1.0), (cz1 - 0.02, cz1 + 0.6), (-0.5, cz0 - 0.05)
    places = [
        ("block roof, 1/2 voxel inside its edge (cap)", bx1 - 0.5 * dx, block_y, roof),
        ("block roof, 2 voxels inside (cap)", bx1 - 2 * dx, block_y, roof),
        ("block roof, 0.1 m inside (cap)", bx1 - 0.1, block_y, roof),
        ("ground at the block's wall (drip line)", bx1 + 0.5 * dx, block_y, ground),
        ("ground 0.1 m from the block's wall", bx1 + 0.1, block_y, ground),
        ("board top, 1/2 voxel inside its edge (board edge)", cx0 + 0.5 * dx, board_y, board_top),
        ("board top, middle", 0.5 * (cx0 + cx1), board_y, board_top),
        ("ground beside the board (drip line)", cx0 - 0.5 * dx, board_y, ground),
        ("ground 0.1 m beside the board", cx0 - 0.1, board_y, ground),
        ("under the board, 0.05 m in (shelter edge)", cx0 + 0.05, board_y, under),
        ("under the board, 0.1 m in (shelter)", cx0 + 0.1, board_y, under),
        ("under the board, middle (shelter)", 0.5 * (cx0 + cx1), board_y, under),
    ]
    rows = []
    for label, x, ys, (z_low, z_high) in places:
        xy = np.stack([np.full_like(ys, x), ys], axis=1)
        rows.append((label, float(np.nanmean(column_depths(packages, xy, z_low, z_high))),
                     float(np.nanmean(column_depths(exposure, xy, z_low, z_high)))))
    bx, by, bz = BALL_CENTRE
    for label, xy, (z_low, z_high) in (
            ("top of the ball (cap)", np.array([[bx, by]]), (bz, bz + BALL_RADIUS + 0.6)),
            ("ground at the ball's foot (drip ring)", np.array([[bx + BALL_RADIUS + 0.5 * dx, by]]), ground),
            ("ground under the ball's flank, 0.1 m in (shelter edge)", np.array([[bx + BALL_RADIUS - 0.1, by]]),
             (-0.5, 0.2))):
        rows.append((label, float(np.nanmean(column_depths(packages, xy, z_low, z_high))),
                     float(np.nanmean(column_depths(exposure, xy, z_low, z_high)))))
    return rows


def _mib(n: int) -> str:
    return f"{n / 1024**2:.0f} MiB"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=5, help="preview runs for the median (default 5)")
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--skip-full", action="store_true", help="do not time the full method")
    parser.add_argument("--skip-scale", action="store_true", help="do not run 256 and 512 voxels")
    parser.add_argument("--scale-runs", type=int, default=3, help="runs per resolution for the scale median (default 3)")
    parser.add_argument("--skip-table", action="store_true", help="do not print the depth table")
    args = parser.parse_args(argv)
    if not (REPO.parent / "shared" / "assets" / "bunny" / "bunny.usdc").is_file():
        print("bench/preview.py: needs ../shared/assets/bunny (shots/fig10_bunny)", file=sys.stderr)
        return 2
    print(f"machine: {os.cpu_count()} CPUs, load average {os.getloadavg()[0]:.1f}; --threads {args.threads}")
    with tempfile.TemporaryDirectory(prefix="snowpipe-preview-") as tmp:
        out = Path(tmp)
        walls, phase_sums, rss = [], [], 0
        for k in range(args.runs):
            wall, peak, stats = run_sim(out / "preview", "exposure", 128, args.threads)
            walls.append(wall)
            phase_sums.append(phases(stats))
            rss = max(rss, peak)
        last = stats["frames"][-1]["wall_time_s"]
        print("\nfig10_bunny, 128 voxels, one frame: snowpipe sim --set snow.method=exposure")
        print(f"{'':34s}{'median':>10s}{'min':>10s}{'max':>10s}{'target':>10s}")
        print(f"{'whole process (s)':34s}{statistics.median(walls):10.2f}{min(walls):10.2f}{max(walls):10.2f}{'<= 3':>10s}")
        print(f"{'exposure + level_set + publish (s)':34s}{statistics.median(phase_sums):10.2f}"
              f"{min(phase_sums):10.2f}{max(phase_sums):10.2f}{'<= 2':>10s}")
        setup = stats["setup_time_s"]
        print(f"last run's phases: ingest {setup['ingest']:.2f} s, scan conversion + Embree {setup['scan_convert']:.2f} s, "
              f"exposure {last['exposure']:.2f} s, level set {last['level_set']:.2f} s, publish {last['publish']:.2f} s; "
              f"peak RSS {_mib(rss)}")

        if not args.skip_full:
            wall, peak, stats = run_sim(out / "full", "packages", 128, args.threads)
            print(f"\nthe full method (snow.method = packages), same scene and frame: {wall:.1f} s whole process, "
                  f"{stats['sim_time_s']:.1f} s simulating, peak RSS {_mib(peak)}")

        if not args.skip_scale:
            # A shared or virtual machine's times vary from run to run by 10-25 %: report the median.
            print(f"\n{'voxels':>8s}{'median (s)':>12s}{'min':>8s}{'max':>8s}{'target':>10s}{'peak RSS':>12s}"
                  f"   (whole process, {args.scale_runs} runs)")
            for resolution, target in ((128, 3), (256, 6), (512, 30)):
                runs = [run_sim(out / f"scale{resolution}", "exposure", resolution, args.threads)
                        for _ in range(args.scale_runs)]
                scale_walls = [r[0] for r in runs]
                print(f"{resolution:8d}{statistics.median(scale_walls):12.2f}{min(scale_walls):8.2f}"
                      f"{max(scale_walls):8.2f}{'<= ' + str(target):>10s}{_mib(max(r[1] for r in runs)):>12s}")

    if not args.skip_table:
        print("\nretention scene (issue 10's table), depth in m: where the methods are expected to differ")
        print(f"{'place':58s}{'packages':>10s}{'exposure':>10s}")
        for label, a, b in depth_table():
            print(f"{label:58s}{a:10.3f}{b:10.3f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
