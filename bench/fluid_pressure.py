"""Time one pressure projection of the fluid wind solver (native/fluid.cpp) at 64^3 and 128^3.

Each run builds a fresh solver (cold start: zero initial pressure) over a unit cube with a wind
inflow at x_min, an open outflow at x_max, wind on the other faces, two solid blocks, and a
divergent initial field; then times one ``project()`` and prints iterations and residuals.

    .venv/bin/python bench/fluid_pressure.py [--sizes 64 128] [--preconditioners multigrid mic0 jacobi]
"""
from __future__ import annotations

import argparse
import sys
import time

import numpy as np


def _parsed_args(argv: list[str] | None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--sizes", type=int, nargs="+", default=[64, 128])
    p.add_argument("--preconditioners", nargs="+", default=["multigrid", "mic0", "jacobi"])
    p.add_argument("--tolerance", type=float, default=1e-6, help="relative residual")
    p.add_argument("--max-iterations", type=int, default=5000)
    p.add_argument("--grain-size", type=int, default=1, help="0 = serial")
    return p.parse_args(argv)


def _solver(native, n: int, preconditioner: str, tolerance: float, max_iterations: int, grain: int):
    s = native.FluidSolver((0.0, 0.0, 0.0), 1.0 / n, (n, n, n), preconditioner=preconditioner,
                           pressure_tolerance=tolerance, pressure_max_iterations=max_iterations,
                           grain_size=grain)
    s.set_boundary("x_min", "velocity", (5.0, 0.0, 0.0))
    s.set_boundary("x_max", "outflow")
    for face in ("y_min", "y_max", "z_max"):
        s.set_boundary(face, "velocity", (5.0, 0.0, 0.0))
    s.set_boundary("z_min", "velocity")  # ground
    s.set_solid_boxes(np.array([[0.3, 0.35, 0.0, 0.45, 0.65, 0.3], [0.6, 0.1, 0.0, 0.8, 0.3, 0.5]]))
    s.fill_velocity((5.0, 1.0, -1.0))
    return s


def main(argv: list[str] | None = None) -> int:
    args = _parsed_args(argv)
    from snowpipe.core import native
    _native = native()

    header = f"{'grid':>8} {'preconditioner':>14} {'iterations':>10} {'rel. residual':>14} " \
             f"{'max |div| h/U':>14} {'seconds':>9}"
    print(header)
    print("-" * len(header))
    for n in args.sizes:
        for pre in args.preconditioners:
            s = _solver(_native, n, pre, args.tolerance, args.max_iterations, args.grain_size)
            t0 = time.perf_counter()
            s.project()
            dt = time.perf_counter() - t0
            st = s.stats()
            div = st["max_divergence"] * s.cell_size / 5.0
            flag = "" if st["pressure_converged"] else "  (not converged)"
            print(f"{f'{n}^3':>8} {pre:>14} {st['pressure_iterations']:>10d} "
                  f"{st['pressure_residual']:>14.3e} {div:>14.3e} {dt:>9.3f}{flag}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
