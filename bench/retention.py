"""How much snow each surface keeps (issue 10): the retention table, on two scenes.

1. ``table``: the issue's scene at exactly its settings (tests/snow_scenes.py): 6 x 6 m of open
   ground, a 1.5 m block, a board 0.45 m wide and 1.4 m long at 0.45 m, a ball of radius 0.35 m on
   the ground; calm air, -5 C, r_wp 0.1 m, 0.2 m of snowfall, 192 voxels over 6 m.
2. ``garden``: a scene of our own with a shed under a roof pitched at 30 degrees, a low wall, a
   ball on a post and a table, 4 x 4 m at 128 voxels, -5 C, r_wp 0.08 m, 0.15 m of snowfall.

For each it prints the depths the issue's table lists (open ground, roofs, the board or wall,
sheltered ground, the top of the ball), the roughness (std of 2-voxel column tops over open
ground / open depth), coverage after a quarter of the snowfall, and the simulation's counts and
wall time. bench/README.md records the table before and after issue 10.

Usage::

    .venv/bin/python bench/retention.py                 # both scenes
    .venv/bin/python bench/retention.py --scenes table --temperatures -2 -5 -15 --threads 2
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "tests"))  # the scenes live beside the tests that assert on them

from snow_scenes import (SceneParts, board_with_legs, box_mesh, depths_over, ground,  # noqa: E402
                         make_retention_simulation, measure_retention, sphere_mesh)

FRAMES = 4


def _rotate_y(points: np.ndarray, degrees: float, pivot: np.ndarray) -> np.ndarray:
    a = np.radians(degrees)
    m = np.array([[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]])
    return (points - pivot) @ m.T + pivot


def garden(temperature: float) -> tuple[object, dict]:
    from conftest import make_simulation

    parts = SceneParts()
    ground(parts, half=2.0)
    parts.add(*box_mesh((-1.6, -1.6, 0.0), (-0.6, -0.8, 1.0)))           # the shed
    roof_points, roof_tris = box_mesh((-1.75, -1.7, 0.0), (-0.45, -0.7, 0.05))
    pivot = np.array([-1.1, -1.2, 0.0])
    roof_points = _rotate_y(roof_points, -30.0, pivot) + np.array([0.0, 0.0, 1.2])
    parts.add(roof_points, roof_tris)                                      # its roof, pitched 30 deg
    parts.add(*box_mesh((0.4, -1.8, 0.0), (0.6, 0.2, 0.5)))               # a low wall, 0.2 m thick
    parts.add(*box_mesh((-1.22, 0.98, 0.0), (-1.18, 1.02, 0.8)))          # a post
    parts.add(*sphere_mesh((-1.2, 1.0, 1.05), 0.25))                       # and a ball on it
    board_with_legs(parts, (0.9, 0.8, 0.7), (1.7, 1.5, 0.75))             # a table
    sim = make_simulation(*parts.arrays(), voxel_size=4.0 / 128, radius=0.08, depth=0.15, frames=FRAMES,
                          temperature=temperature)
    return sim, {"open": ((0.8, -1.6), (1.8, 0.4)), "wall": ((0.45, -1.6), (0.55, 0.0), 0.5),
                 "table": ((1.1, 0.95), (1.5, 1.35), 0.75), "under_table": ((1.0, 0.9), (1.6, 1.4), 0.0),
                 "ball": ((-1.25, 0.95), (-1.15, 1.05), 1.3)}


def measure_garden(sim: object, where: dict) -> list[tuple[str, float]]:
    dx = sim.phi_dynamic.voxel_size
    mean = lambda lo, hi, z0, z1: float(np.nanmean(depths_over(sim, lo, hi, z0, z1, dx)))  # noqa: E731
    open_d = mean(*where["open"], -0.5, 1.5)
    lo, hi, top = where["wall"]
    wall = mean(lo, hi, top - 0.1, top + 0.5)
    lo, hi, top = where["table"]
    table = mean(lo, hi, top - 0.02, top + 0.5)
    lo, hi, _ = where["under_table"]
    under = mean(lo, hi, -0.5, 0.6)
    lo, hi, top = where["ball"]
    ball = mean(lo, hi, top - 0.05, top + 0.6)
    # the roof, along its middle: depth measured vertically from the pitched solid's top
    roof = mean((-1.5, -1.4), (-0.7, -1.0), 0.8, 2.4)
    return [("open ground", open_d), ("roof (30 deg)", roof), ("wall top", wall), ("table", table),
            ("under the table", under), ("top of the ball", ball)]


def run_scene(name: str, temperature: float) -> tuple[list[tuple[str, float]], dict, float]:
    t0 = time.perf_counter()
    if name == "table":
        sim = make_retention_simulation(frames=FRAMES, temperature=temperature)
        coverage = None
        for frame in range(FRAMES):
            sim.simulate_frame()
            if frame == 0:
                coverage = measure_retention(sim).coverage
        rows = measure_retention(sim).rows()
        rows = [r for r in rows if r[0] != "coverage"] + [("coverage after 1/4", coverage)]
    else:
        sim, where = garden(temperature)
        for _ in range(FRAMES):
            sim.simulate_frame()
        rows = measure_garden(sim, where)
    return rows, sim.accounting(), time.perf_counter() - t0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--scenes", nargs="+", choices=["table", "garden"], default=["table", "garden"])
    parser.add_argument("--temperatures", nargs="+", type=float, default=[-5.0])
    parser.add_argument("--threads", type=int, default=0, help="native threads (0: all)")
    args = parser.parse_args(argv)
    from snowpipe.core import native
    _native = native()

    _native.set_thread_count(args.threads)
    for name in args.scenes:
        for temperature in args.temperatures:
            rows, a, seconds = run_scene(name, temperature)
            print(f"\n{name} at {temperature:g} C ({seconds:.1f} s, {a['packages_emitted']:,} packages, "
                  f"{a['propagations']:,} propagations)")
            print("| where | snow depth |\n|---|---|")
            for label, value in rows:
                shown = f"{value:.1%}" if label.startswith(("roughness", "coverage")) else f"{value:.3f} m"
                print(f"| {label} | {shown} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
