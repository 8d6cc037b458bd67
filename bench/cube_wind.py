"""The fluid's near-ground wind around fig12_drift's cube, against the far field's, per fluid setting.

Issue 11's field observations around a 1 m cube (Oikawa et al.; Tominaga et al. 2011) need the
wind beside the cube's side faces to be faster than the far field's near the ground (scour) and
a low-u* lee that snow reaches (deposit). The drift reads u* from this wind by the log law, so
this table shows, before any snow is simulated, whether a fluid setting can give either. It
solves the shot's initial steady wind over phi_static (the bare scene) once per variant and
samples it one fluid cell above the ground:

* far: open ground 2-3 m downwind of the cube and 3 m to either side;
* side: the bands H/2 wide beside the side faces (test_saltation's), along the cube;
* front and lee: H/2 in front of the windward face, 1-2 H behind the lee face (centre strip);
* then the side wind at growing distance from the side face, and the lee centreline's
  along-wind component (negative: the wake's recirculation flows back toward the cube).

    .venv/bin/python bench/cube_wind.py
    .venv/bin/python bench/cube_wind.py --variant 'fluid 96=wind.fluid_resolution=96'

A variant is ``NAME=KEY=VALUE[;KEY=VALUE...]`` of shot.toml settings (``--set`` syntax).
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))

from snowpipe import core, snowmodel  # noqa: E402
from snowpipe.config import load_shot  # noqa: E402
from snowpipe.ingest import load_scene  # noqa: E402
from snowpipe.wind import make_fluid_wind  # noqa: E402

SHOT = REPO / "shots" / "fig12_drift"
#: shots/fig12_drift/scene.usda: the cube spans x in [-1.5, -0.5], y in [-0.5, 0.5], 1 m high;
#: the wind blows along +x.
H, X_FRONT, X_BACK, Y_SIDE = 1.0, -1.5, -0.5, 0.5
DEFAULT_VARIANTS = [
    "shot=",
    "maccormack=wind.advection=maccormack",
    "maccormack + confinement 0.5=wind.advection=maccormack;wind.vorticity_confinement=0.5",
]
SIDE_OFFSETS_M = (0.05, 0.2, 0.35, 0.5, 0.75, 1.0, 1.5)
LEE_OFFSETS_M = (0.1, 0.5, 1.0, 1.5, 2.0, 2.5)


def _parsed_args(argv: list[str] | None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--variant", action="append", help="NAME=KEY=VALUE[;KEY=VALUE...] (repeatable)")
    p.add_argument("--threads", type=int, default=0, help="native threads (0: all)")
    args = p.parse_args(argv)
    args.variant = args.variant or DEFAULT_VARIANTS
    for v in args.variant:
        if "=" not in v:
            p.error(f"--variant {v!r}: expected NAME=KEY=VALUE[;KEY=VALUE...]")
    return args


def _solved_wind(overrides: list[str]):
    """The shot's fluid wind with ``overrides``, solved over the bare scene; its ground height."""
    cfg = load_shot(SHOT, overrides)
    geometry = load_scene(cfg.scene_path)
    sim = snowmodel.build_simulation(cfg, geometry, wind=core.native().ConstantWind(0.0, 0.0, 0.0))
    phi, dx = sim.phi_static, sim.phi_static.voxel_size
    wind = make_fluid_wind(cfg, geometry, snowmodel.wind_velocity_sim(cfg, geometry))
    lo, hi = np.array(wind.origin), np.array(wind.domain_max)
    axes = [lo[d] + dx * np.arange(int(np.ceil((hi[d] - lo[d]) / dx)) + 1) for d in range(3)]
    X, Y, Z = np.meshgrid(*axes, indexing="ij")
    dense = np.asarray(phi.sample(np.c_[X.ravel(), Y.ravel(), Z.ravel()])).reshape(X.shape)
    t0 = time.perf_counter()
    wind.update_solids(dense.astype(np.float32), tuple(lo), dx)
    solve_s = time.perf_counter() - t0
    # The ground's top (phi_static's zero crossing) on open ground, far from the cube.
    z = np.arange(lo[2], 1.0, dx / 8)
    column = np.asarray(phi.sample(np.c_[np.full_like(z, 3.0), np.zeros_like(z), z]))
    ground = float(z[np.nonzero(column < 0)[0][-1]]) if (column < 0).any() else float(lo[2])
    return wind, ground, solve_s


def _speed(wind, xs, ys, z: float) -> float:
    """Mean horizontal speed over the grid of points xs x ys at height z."""
    X, Y = np.meshgrid(np.asarray(xs, float), np.asarray(ys, float), indexing="ij")
    u = np.asarray(wind.sample(np.c_[X.ravel(), Y.ravel(), np.full(X.size, z)]))
    return float(np.mean(np.hypot(u[:, 0], u[:, 1])))


def measure(overrides: list[str]) -> dict[str, object]:
    wind, ground, solve_s = _solved_wind(overrides)
    z = ground + wind.cell_size
    along = np.linspace(X_FRONT + 0.05, X_BACK - 0.05, 7)
    far = 0.5 * (_speed(wind, (2.0, 3.0), (3.0,), z) + _speed(wind, (2.0, 3.0), (-3.0,), z))
    side_band = np.linspace(Y_SIDE + 0.05, Y_SIDE + 0.5 * H - 0.05, 4)
    side = 0.5 * (_speed(wind, along, side_band, z) + _speed(wind, along, -side_band, z))
    front = _speed(wind, np.linspace(X_FRONT - 0.5 * H + 0.05, X_FRONT - 0.05, 3), np.linspace(-0.45, 0.45, 5), z)
    lee = _speed(wind, np.linspace(X_BACK + H, X_BACK + 2 * H, 5), np.linspace(-0.25, 0.25, 3), z)
    profile = [0.5 * (_speed(wind, along, (Y_SIDE + d,), z) + _speed(wind, along, (-Y_SIDE - d,), z)) / far
               for d in SIDE_OFFSETS_M]
    centreline = [float(wind.sample(np.array([[X_BACK + d, 0.0, z]]))[0][0]) / far for d in LEE_OFFSETS_M]
    return {"cell": wind.cell_size, "solve_s": solve_s, "far": far, "side": side / far, "front": front / far,
            "lee": lee / far, "profile": profile, "centreline": centreline}


def main(argv: list[str] | None = None) -> int:
    args = _parsed_args(argv)
    snowmodel.set_threads(args.threads)
    rows = []
    for variant in args.variant:
        name, _, settings = variant.partition("=")
        overrides = [s for s in settings.split(";") if s]
        print(f"solving {name} ({'; '.join(overrides) or 'the shot as it is'})", file=sys.stderr, flush=True)
        rows.append((name, measure(overrides)))
    print("| variant | cell m | solve s | far m/s | side | front | lee | "
          + " | ".join(f"side +{d:g} m" for d in SIDE_OFFSETS_M) + " | "
          + " | ".join(f"lee u_x +{d:g} m" for d in LEE_OFFSETS_M) + " |")
    print("|" + "---|" * (7 + len(SIDE_OFFSETS_M) + len(LEE_OFFSETS_M)))
    for name, m in rows:
        cells = [name, f"{m['cell']:.3f}", f"{m['solve_s']:.1f}", f"{m['far']:.2f}", f"{m['side']:.2f}x",
                 f"{m['front']:.2f}x", f"{m['lee']:.2f}x"]
        cells += [f"{v:.2f}x" for v in m["profile"]] + [f"{v:+.2f}x" for v in m["centreline"]]
        print("| " + " | ".join(cells) + " |")
    print("Ratios are to the far field's speed, one fluid cell above the ground. Side scour needs "
          "side > 1 (field: faster beside the cube); the lee deposit needs a low-u* lee that snow reaches.")
    return 0


if __name__ == "__main__":
    sys.exit(main())
