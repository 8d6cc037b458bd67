"""wind.mode = "fluid": the stable-fluids solver (paper 4, [Sta99]) against external references.

The lid-driven cavity is checked against Ghia, Ghia & Shin (1982), shared/reference/
ghia1982_cavity_re100.csv; the surface-mounted cube and the re-classification against their
qualitative flow features. Sizes are kept small enough for a 2-core machine.
"""
from __future__ import annotations

import re
import subprocess
from pathlib import Path

import numpy as np
import pytest

from snowpipe import _native
from snowpipe import units, wind
from snowpipe.exceptions import ConfigError

_REPO = Path(__file__).resolve().parents[1]
# shared/ sits inside the checkout or beside it (CI clones next to a copy of shared/).
REFERENCE = next((p for p in (_REPO / "shared", _REPO.parent / "shared")
                  if (p / "reference" / "ghia1982_cavity_re100.csv").exists()),
                 _REPO.parent / "shared") / "reference" / "ghia1982_cavity_re100.csv"


needs_reference = pytest.mark.skipif(not REFERENCE.exists(),
                                     reason=f"needs the Ghia et al. 1982 table at {REFERENCE} (shared/ beside the repo)")


def _ghia() -> np.ndarray:
    return np.genfromtxt(REFERENCE, delimiter=",", names=True, skip_header=5)


def _cavity(n: int, advection: str = "semi_lagrangian") -> _native.FluidSolver:
    """Re = 100 lid-driven cavity in the unit square (x right, y up), 2D: n x n x 1, slip z faces."""
    h = 1.0 / n
    s = _native.FluidSolver((0.0, 0.0, 0.0), h, (n, n, 1), viscosity=0.01, advection=advection)
    for face in ("x_min", "x_max", "y_min"):
        s.set_boundary(face, "velocity")
    s.set_boundary("y_max", "velocity", (1.0, 0.0, 0.0))  # the lid, u = 1
    s.set_boundary("z_min", "slip")
    s.set_boundary("z_max", "slip")
    assert s.solve_steady(1e-4, 40000), s.stats()
    return s


def _ghia_rms(s: _native.FluidSolver) -> tuple[float, float]:
    ref = _ghia()
    z = 0.5 * s.cell_size
    pu = np.stack([np.full_like(ref["y"], 0.5), ref["y"], np.full_like(ref["y"], z)], 1)
    pv = np.stack([ref["x"], np.full_like(ref["x"], 0.5), np.full_like(ref["x"], z)], 1)
    u = s.sample(pu.astype(np.float32))[:, 0]
    v = s.sample(pv.astype(np.float32))[:, 1]
    return float(np.sqrt(np.mean((u - ref["u"]) ** 2))), float(np.sqrt(np.mean((v - ref["v"]) ** 2)))


@pytest.fixture(scope="module")
def cavities() -> dict[tuple[int, str], _native.FluidSolver]:
    return {}


def _cached(cavities: dict, n: int, advection: str = "semi_lagrangian") -> _native.FluidSolver:
    if (n, advection) not in cavities:
        cavities[(n, advection)] = _cavity(n, advection)
    return cavities[(n, advection)]


@needs_reference
def test01_cavity_re100_matches_ghia_at_64(cavities):
    s = _cached(cavities, 64)
    eu, ev = _ghia_rms(s)
    assert eu < 0.03 and ev < 0.03, (eu, ev)
    st = s.stats()
    assert st["steady_converged"] and st["steady_steps"] > 100
    assert st["max_divergence"] < 1e-4


@needs_reference
def test02_cavity_error_drops_with_refinement(cavities):
    e32 = _ghia_rms(_cached(cavities, 32))
    e64 = _ghia_rms(_cached(cavities, 64))
    assert e64[0] < e32[0] and e64[1] < e32[1], (e32, e64)


@needs_reference
def test03_cavity_maccormack_matches_ghia_at_64(cavities):
    eu, ev = _ghia_rms(_cached(cavities, 64, "maccormack"))
    assert eu < 0.03 and ev < 0.03, (eu, ev)


def _obstacle_solver(preconditioner: str = "multigrid", grain_size: int = 1, n: int = 24,
                     **settings) -> _native.FluidSolver:
    h = 1.0 / n
    s = _native.FluidSolver((0.0, 0.0, 0.0), h, (n, n // 2, n // 2), preconditioner=preconditioner,
                            grain_size=grain_size, **settings)
    s.set_boundary("x_min", "velocity", (2.0, 0.0, 0.0))
    s.set_boundary("x_max", "outflow")
    for face in ("y_min", "y_max", "z_max"):
        s.set_boundary(face, "velocity", (2.0, 0.0, 0.0))
    s.set_solid_boxes(np.array([[0.3, 0.15, 0.0, 0.45, 0.3, 0.2], [0.6, 0.0, 0.0, 0.7, 0.5, 0.1]]))
    s.fill_velocity((2.0, 0.3, -0.2))
    return s


@pytest.mark.parametrize("preconditioner", ["multigrid", "mic0", "jacobi"])
def test04_pressure_projection_converges(preconditioner):
    s = _obstacle_solver(preconditioner)
    s.project()
    st = s.stats()
    assert st["pressure_converged"], st
    assert st["pressure_residual"] < 1e-6
    assert 0 < st["pressure_iterations"] < 1000
    # |div u| * h / U: the discrete divergence is gone to round-off of the solve tolerance.
    assert st["max_divergence"] * s.cell_size / 2.0 < 1e-5, st


def test05_multigrid_needs_fewer_iterations_than_jacobi():
    iters = {}
    for p in ("multigrid", "jacobi"):
        s = _obstacle_solver(p)
        s.project()
        iters[p] = s.stats()["pressure_iterations"]
    assert iters["multigrid"] * 4 < iters["jacobi"], iters


def test06_results_do_not_depend_on_threading():
    grids = []
    for grain in (0, 1):
        s = _obstacle_solver("multigrid", grain_size=grain)
        for _ in range(5):
            s.step()
        grids.append(s.velocity_grid())
    assert np.array_equal(grids[0], grids[1])


def test07_uniform_flow_is_preserved():
    s = _native.FluidSolver((0.0, 0.0, 0.0), 0.1, (16, 8, 8))
    s.set_boundary("x_min", "velocity", (3.0, 0.0, 0.0))
    s.set_boundary("x_max", "outflow")
    for face in ("y_min", "y_max", "z_min", "z_max"):
        s.set_boundary(face, "slip")
    s.fill_velocity((3.0, 0.0, 0.0))
    assert s.solve_steady(1e-6, 200)
    g = s.velocity_grid()
    assert np.allclose(g[..., 0], 3.0, atol=1e-5) and np.allclose(g[..., 1:], 0.0, atol=1e-5)


def test07b_solid_walls_let_the_stream_slide_past():
    """A uniform stream along a solid floor is an exact solution of the Euler equations with a
    free-slip wall, and the solver's walls are free-slip (FluidSolver::Impl::extrapolate_into_solids):
    the wind stays at the stream's speed down to the wall, within 1 % (the solve's tolerance and
    air's viscosity over 3 m of fetch give far less). Blending in the solid's zero velocity, as
    the solver once did, slowed the sample a fifth of a cell above the wall to about 0.7x."""
    s = _native.FluidSolver((0.0, 0.0, 0.0), 0.1, (32, 8, 8))
    s.set_boundary("x_min", "velocity", (3.0, 0.0, 0.0))
    s.set_boundary("x_max", "outflow")
    for face in ("y_min", "y_max", "z_min", "z_max"):
        s.set_boundary(face, "slip")
    s.set_solid_boxes(np.array([[0.0, 0.0, 0.0, 3.2, 0.8, 0.2]]))  # the floor: the two lowest rows of cells
    s.fill_velocity((3.0, 0.0, 0.0))
    assert s.solve_steady(1e-6, 400), s.stats()
    xs = np.linspace(0.5, 2.7, 12)
    for z in (0.22, 0.25, 0.5):
        pts = np.stack([xs, np.full_like(xs, 0.4), np.full_like(xs, z)], 1).astype(np.float32)
        u = s.sample(pts)
        assert np.allclose(u[:, 0], 3.0, rtol=0.01) and np.allclose(u[:, 1:], 0.0, atol=0.03), (z, u)


def _box_phi(lo_box, hi_box, origin, voxel, shape):
    """Signed distance (metres) of an axis-aligned box on a dense grid."""
    idx = np.stack(np.meshgrid(*[np.arange(n) for n in shape], indexing="ij"), -1)
    p = np.asarray(origin) + voxel * idx
    c = (np.asarray(lo_box) + np.asarray(hi_box)) / 2
    e = (np.asarray(hi_box) - np.asarray(lo_box)) / 2
    q = np.abs(p - c) - e
    return (np.linalg.norm(np.maximum(q, 0.0), axis=-1) + np.minimum(q.max(-1), 0.0)).astype(np.float32)


PHI_ORIGIN = (-0.5, -0.5, -0.5)
PHI_VOXEL = 0.05
PHI_SHAPE = (261, 141, 101)  # covers [-0.5, 12.5] x [-0.5, 6.5] x [-0.5, 4.5]
CUBE = ((3.0, 2.5, -1.0), (4.0, 3.5, 1.0))  # a 1 m cube on the ground (z = 0), centred at y = 3


@pytest.fixture(scope="module")
def cube_wind() -> _native.FluidWind:
    """Flow past a surface-mounted cube, Re_H = U H / nu = 5 * 1 / 0.05 = 100 (steady, laminar)."""
    phi = _box_phi(*CUBE, PHI_ORIGIN, PHI_VOXEL, PHI_SHAPE)
    return _native.FluidWind((0.0, 0.0, 0.0), (12.0, 6.0, 4.0), (5.0, 0.0, 0.0), resolution=48,
                             viscosity=0.05, phi=phi, phi_origin=PHI_ORIGIN, phi_voxel_size=PHI_VOXEL)


def test08_cube_is_classified_and_flow_is_steady(cube_wind):
    st = cube_wind.stats()
    assert st["solid_cells"] == 4 * 4 * 4  # h = 0.25 m: the cube is 4 cells wide
    assert st["steady_converged"], st
    assert 0 < st["steady_steps"] < 2000


def test09_cube_wake_reverses_and_reattaches(cube_wind):
    h = cube_wind.cell_size
    xs = np.arange(4.0 + h / 2, 11.0, h / 2)
    pts = np.stack([xs, np.full_like(xs, 3.0), np.full_like(xs, h / 2)], 1)
    u = cube_wind.sample(pts)[:, 0]
    # Reversed flow near the ground just behind the cube.
    assert u[(xs > 4.2) & (xs < 4.8)].max() < -0.1, u[:8]
    # Reattachment (u back to > 0 at the ground) within a few cube heights of the rear face.
    x_r = xs[np.argmax(u > 0.0)]
    assert np.any(u > 0.0) and x_r - 4.0 < 3.0, x_r


def test10_cube_stagnation_in_front(cube_wind):
    z = 0.5
    xs = np.array([0.5, 1.5, 2.25, 2.625, 2.875])
    pts = np.stack([xs, np.full_like(xs, 3.0), np.full_like(xs, z)], 1)
    u = cube_wind.sample(pts)[:, 0]
    assert u[0] > 0.9 * 5.0  # far upstream: the free stream
    assert np.all(np.diff(u) < 0.0), u  # decelerates toward the front face
    assert u[-1] < 0.3 * 5.0, u  # half a cell in front: near stagnation


def test11_outside_domain_is_the_global_wind(cube_wind):
    pts = np.array([[-1.0, 3.0, 1.0], [20.0, 3.0, 1.0], [6.0, 3.0, 9.0]], np.float32)
    assert np.allclose(cube_wind.sample(pts), [[5.0, 0.0, 0.0]] * 3)
    # and the solver's bound covers what it returns anywhere
    g = cube_wind.velocity_grid()
    assert np.linalg.norm(g, axis=-1).max() <= cube_wind.max_speed + 1e-6


def _sheet_phi(lo_xy, hi_xy, half_thickness, origin, voxel, shape):
    """Signed distance (metres) of an open rectangle at z = 0 collided as a sheet: the distance
    to the rectangle less ``half_thickness``, so its edges and corners are rounded."""
    idx = np.stack(np.meshgrid(*[np.arange(n) for n in shape], indexing="ij"), -1)
    p = np.asarray(origin) + voxel * idx
    q = np.maximum(np.maximum(np.asarray(lo_xy) - p[..., :2], p[..., :2] - np.asarray(hi_xy)), 0.0)
    return (np.sqrt((q ** 2).sum(-1) + p[..., 2] ** 2) - half_thickness).astype(np.float32)


@pytest.mark.parametrize("ground", ["slab", "sheet"])
def test11b_a_ground_goes_on_past_the_scene(ground):
    """A scene's ground stands for ground that goes on (FluidWind classifies with
    ground_continues): the domain's margin is solid up to the ground's top, so a uniform stream
    over it meets no step and, as over any flat floor, stays level. The threshold is a noise
    bound: 2 % of the wind, where the one-cell step at the ground's leading edge lifted the air
    over it at about 0.15 of the wind (0.7 m/s at 8 m/s over fig10-like ground). The sheet's
    rounded corners leave the corner columns of its box empty (fig12_drift's ground did so and
    got no continuation); they are filled too. The lone cube of test08 keeps its 64 solid
    cells: a block as tall as it is wide is no ground."""
    if ground == "slab":
        phi = _box_phi((2.0, 1.0, -1.0), (10.0, 5.0, 0.25), PHI_ORIGIN, PHI_VOXEL, PHI_SHAPE)
    else:
        phi = _sheet_phi((2.0, 1.0), (10.0, 5.0), 0.2, PHI_ORIGIN, PHI_VOXEL, PHI_SHAPE)
    w = _native.FluidWind((0.0, 0.0, 0.0), (12.0, 6.0, 4.0), (5.0, 0.0, 0.0), resolution=48,
                          viscosity=0.05, phi=phi, phi_origin=PHI_ORIGIN, phi_voxel_size=PHI_VOXEL)
    solid = w.solid_mask()
    assert solid[:, :, 0].all() and not solid[:, :, 1:].any()  # h = 0.25: the ground is one cell
    h = w.cell_size
    xs = np.arange(0.5, 4.0, h / 2)
    pts = np.stack([xs, np.full_like(xs, 3.0), np.full_like(xs, 1.5 * h)], 1).astype(np.float32)
    assert np.abs(w.sample(pts)[:, 2]).max() < 0.02 * 5.0


def test12_new_snow_reclassifies_and_resolves():
    dmin, dmax = (0.0, 0.0, 0.0), (6.0, 3.0, 2.0)
    base = _box_phi((2.0, 1.0, -1.0), (2.5, 2.0, 0.5), PHI_ORIGIN, PHI_VOXEL, (141, 81, 61))
    w = _native.FluidWind(dmin, dmax, (4.0, 0.0, 0.0), resolution=24, viscosity=0.05, phi=base,
                          phi_origin=PHI_ORIGIN, phi_voxel_size=PHI_VOXEL)
    st0 = w.stats()
    assert st0["resolves"] == 0 and st0["solid_cells"] > 0
    # Unchanged phi: nothing changes, no re-solve.
    assert w.update_solids(base, PHI_ORIGIN, PHI_VOXEL) == 0
    assert w.stats()["resolves"] == 0
    # Snow fills a drift of cells behind the block (union = min of the distances).
    snow = _box_phi((2.5, 1.0, -1.0), (3.5, 2.0, 0.25), PHI_ORIGIN, PHI_VOXEL, (141, 81, 61))
    probe = np.array([[3.125, 1.375, 0.125]], np.float32)  # a cell centre inside the new snow
    assert np.linalg.norm(w.sample(probe)) > 0.0
    changed = w.update_solids(np.minimum(base, snow), PHI_ORIGIN, PHI_VOXEL)
    st1 = w.stats()
    assert changed == 4 * 4 * 1  # h = 0.25: 1 m x 1 m x 0.25 m of new solid cells
    assert st1["resolves"] == 1
    assert st1["solid_cells"] == st0["solid_cells"] + changed
    assert st1["steady_solves"] == st0["steady_solves"] + 1 and st1["steps"] > st0["steps"]
    assert w.solid_mask().sum() == st1["solid_cells"]
    # The snow cell's faces are walls now: no wind through its top face (the walls are free-slip,
    # so inside the cell the sample is the tangential wind extrapolated from the fluid beside it).
    top_face = probe + np.array([[0.0, 0.0, 0.125]], np.float32)
    assert abs(float(w.sample(top_face)[0][2])) < 1e-9


def test13_wrappers_check_inputs():
    with pytest.raises(ConfigError, match="wind.fluid_resolution"):
        wind.FluidWind((0, 0, 0), (1, 1, 1), (1, 0, 0), resolution=1)
    with pytest.raises(ConfigError, match="domain_max"):
        wind.FluidWind((0, 0, 0), (1, 0, 1), (1, 0, 0))
    with pytest.raises(ConfigError, match="wind.advection"):
        wind.FluidSolver((0, 0, 0), 0.1, (4, 4, 4), advection="upwind")  # type: ignore[arg-type]
    with pytest.raises(ConfigError, match="face"):
        wind.FluidSolver((0, 0, 0), 0.1, (4, 4, 4)).set_boundary("top", "slip")  # type: ignore[arg-type]
    with pytest.raises(ValueError):
        _native.FluidSolver((0, 0, 0), -1.0, (4, 4, 4))


def test14_wrapper_fluid_wind_round_trip():
    # A free-slip ground and no obstacles: the uniform wind is the exact steady state.
    w = wind.FluidWind((0, 0, 0), (4, 2, 2), (2.0, 1.0, 0.0), resolution=8, viscosity=0.05,
                       ground_slip=True)
    assert w.dims == (8, 4, 4) and w.cell_size == pytest.approx(0.5)
    v = w.sample([[2.0, 1.0, 1.5], [-5.0, 0.0, 0.0]])
    assert v.shape == (2, 3) and v.dtype == np.float32
    assert np.allclose(v[1], (2.0, 1.0, 0.0))
    assert np.allclose(v[0], (2.0, 1.0, 0.0), atol=1e-4)
    assert w.initial_solve_pending  # no phi yet: the projected global wind until update_solids


def test15_vorticity_confinement_stays_divergence_free():
    plain = _obstacle_solver("multigrid")
    s = _obstacle_solver(vorticity_epsilon=2.0)
    for solver in (plain, s):
        for _ in range(20):
            solver.step()
    g, g0 = s.velocity_grid(), plain.velocity_grid()
    assert np.all(np.isfinite(g)) and not np.allclose(g, g0)
    assert s.stats()["max_divergence"] * s.cell_size / 2.0 < 1e-5


def test16_without_phi_the_first_update_solids_solves():
    phi = _box_phi((2.0, 1.0, -1.0), (2.5, 2.0, 0.5), PHI_ORIGIN, PHI_VOXEL, (141, 81, 61))
    w = wind.FluidWind((0.0, 0.0, 0.0), (6.0, 3.0, 2.0), (4.0, 0.0, 0.0), resolution=24, viscosity=0.05)
    assert w.initial_solve_pending and w.stats()["steady_solves"] == 0
    assert w.update_solids(phi, PHI_ORIGIN, PHI_VOXEL) > 0
    st = w.stats()
    assert not w.initial_solve_pending
    assert st["steady_solves"] == 1 and st["resolves"] == 0 and st["steady_converged"]
    assert isinstance(w.native, _native.WindField)


def test17_bfecc_runs_and_stays_divergence_free():
    s = _native.FluidSolver((0.0, 0.0, 0.0), 1.0 / 24, (24, 12, 12), advection="bfecc")
    s.set_boundary("x_min", "velocity", (2.0, 0.0, 0.0))
    s.set_boundary("x_max", "outflow")
    s.set_solid_boxes(np.array([[0.3, 0.15, 0.0, 0.45, 0.3, 0.2]]))
    s.fill_velocity((2.0, 0.0, 0.0))
    for _ in range(20):
        s.step()
    assert np.all(np.isfinite(s.velocity_grid()))
    assert s.stats()["max_divergence"] * s.cell_size / 2.0 < 1e-5


def test18_fluid_domain_contains_the_scene():
    lo, hi = wind.fluid_domain((0.0, 0.0, 0.0), (10.0, 4.0, 3.0))
    assert lo == (-2.5, -2.5, 0.0)  # the ground stays at the scene's bottom
    assert hi[0] == 12.5 and hi[1] == 6.5 and hi[2] == 5.5


def test19_average_is_the_time_mean():
    a, b = _obstacle_solver("multigrid"), _obstacle_solver("multigrid")
    a.step()
    assert b.average(1) == 1
    assert np.array_equal(a.velocity_grid(), b.velocity_grid())
    fields = []
    for _ in range(3):
        a.step()
        fields.append(a.velocity_grid().astype(np.float64))
    b.average(3)
    assert np.allclose(b.velocity_grid(), np.mean(fields, axis=0), atol=1e-5)
    assert b.stats()["averaged_steps"] == 3


def test20_unconverged_solve_keeps_the_mean_flow():
    phi = _box_phi((2.0, 1.0, -1.0), (2.5, 2.0, 0.5), PHI_ORIGIN, PHI_VOXEL, (141, 81, 61))
    w = wind.FluidWind((0.0, 0.0, 0.0), (6.0, 3.0, 2.0), (4.0, 0.0, 0.0), resolution=24,
                       max_steady_steps=5, average_steps=7, phi=phi, phi_origin=PHI_ORIGIN,
                       phi_voxel_size=PHI_VOXEL)
    st = w.stats()
    assert not st["steady_converged"] and st["averaged_steps"] == 7 and st["steps"] == 12


def _vdb_print_grid(path: Path, name: str) -> dict[str, str]:
    """``vdb_print -l`` facts of grid ``name`` (type, value range, voxel size, active count)."""
    text = subprocess.run(["vdb_print", "-l", str(path)], check=True, capture_output=True, text=True).stdout
    section = text.split(f"Name: {name}\n", 1)[1].split("\nName: ", 1)[0]
    keys = ("Type", "Min value", "Max value", "Number of active voxels", "voxel size")
    return {k: re.search(rf"{k}:\s*(.+)", section).group(1).strip() for k in keys}


def test21_frame_vdb_carries_the_wind_in_stage_units_and_axes(tmp_path: Path):
    """The published wind grid (issue: a Vec3f ``wind`` grid in each frame's VDB) maps sim
    velocities to the stage: a Y-up centimetre stage gets (x, y, z)_sim m/s as (x, z, -y) / 0.01."""
    w = wind.FluidWind((0, 0, 0), (4, 2, 2), (2.0, 1.0, 0.0), resolution=8, viscosity=0.05,
                       ground_slip=True)
    sim_to_stage = np.ascontiguousarray(units.sim_to_stage_matrix("Y", 0.01))
    path = tmp_path / "frame.vdb"
    _native.write_vdb(str(path), [], [], {"snowpipe:frame": "1"}, sim_to_stage, 100.0,
                      _native.stage_wind_grid(w.native, sim_to_stage))
    facts = _vdb_print_grid(path, "wind")
    expected = units.sim_to_stage_vectors(np.array([2.0, 1.0, 0.0]), "Y")[0] / 0.01
    assert np.allclose(expected, (200.0, 0.0, -100.0))  # the stage axes the doc promises
    assert facts["Type"] == "Tree_vec3s_5_4_3"
    for key in ("Min value", "Max value"):
        value = np.array([float(v) for v in facts[key].strip("[]").split(",")])
        np.testing.assert_allclose(value, expected, atol=0.05, err_msg=key)
    assert facts["Number of active voxels"].replace(",", "") == str(8 * 4 * 4)  # no solid cells
    assert float(facts["voxel size"]) == pytest.approx(0.5 / 0.01)
