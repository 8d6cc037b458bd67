"""The buildup itself (paper 4.1-4.5), checked against the paper's geometry, not our output.

Scenes are small (1 m, 64-128 voxels across) so that each case runs in a few seconds.
"""
from __future__ import annotations

import numpy as np
import pytest

from snowpipe import _native
from snowpipe.publish.depthmap import column_depths
from snowpipe.geometry.tessellate import sphere

from conftest import box_mesh, make_simulation, rotate_x


def _radial_growth(sim, radius: float, directions: np.ndarray, voxel: float) -> np.ndarray:
    """How far (in voxels) phi_dynamic has moved out of a sphere, half a voxel off its surface."""
    probe = (radius + 0.5 * voxel) * directions
    return (sim.phi_static.sample(probe) - sim.phi_dynamic.sample(probe)) / voxel


def _sphere_cap_edge(temperature: float) -> tuple[float, float]:
    radius, voxel = 0.5, 1.0 / 96
    points, triangles = sphere(radius, segments=96, rings=48)
    sim = make_simulation(points, triangles, voxel_size=voxel, radius=0.03, depth=0.1,
                          frames=2, temperature=temperature)
    sim.simulate_frame()
    sim.simulate_frame()
    latitudes = np.arange(-30.0, 90.5, 1.0)
    longitudes = np.radians(np.arange(0.0, 360.0, 10.0))
    la, lo = np.meshgrid(np.radians(latitudes), longitudes, indexing="ij")
    directions = np.stack([np.cos(la) * np.cos(lo), np.cos(la) * np.sin(lo), np.sin(la)], -1).reshape(-1, 3)
    growth = np.median(_radial_growth(sim, radius, directions, voxel).reshape(la.shape), axis=1)
    covered = latitudes[growth >= 0.05]  # a twentieth of a voxel: any measurable snow
    return float(covered.min()), sim.angle_of_repose_deg


def test01_sphere_keeps_snow_down_to_the_angle_of_repose() -> None:
    """Paper 4.1 and Fig. 9: a point is stable when the normal is at least theta_AOR above the
    horizontal, which on a sphere is latitude >= theta_AOR. h_AOR = r tan(theta - theta_AOR)
    goes to zero there, so the cap thins out towards theta_AOR; we measure its lowest latitude
    with any measurable snow and allow the few degrees that thinning and one package radius
    (0.03 m on r = 0.5 m: 3.4 degrees of arc) account for."""
    warm_edge, warm_aor = _sphere_cap_edge(-2.0)
    cold_edge, cold_aor = _sphere_cap_edge(-15.0)
    assert warm_aor - 1.0 <= warm_edge <= warm_aor + 6.0
    assert cold_aor - 1.0 <= cold_edge <= cold_aor + 6.0
    assert warm_edge < cold_edge  # warmer, stickier snow reaches lower (Fig. 9 left)


def _slab(half: float, voxel: float, radius: float, depth: float, **kw):
    points, triangles = box_mesh([-half, -half, -0.1], [half, half, 0.0])
    return make_simulation(points, triangles, voxel_size=voxel, radius=radius, depth=depth, **kw)


def test02_flat_slab_gets_the_requested_depth() -> None:
    depth = 0.08
    sim = _slab(0.75, 1.5 / 96, 0.04, depth, frames=2)
    sim.simulate_frame()
    sim.simulate_frame()
    grid = np.linspace(-0.35, 0.35, 15)  # away from the edges, where snow slides off
    xy = np.array([[x, y] for x in grid for y in grid])
    measured = column_depths(sim, xy, -0.2, 0.5)
    assert np.all(np.isfinite(measured))
    assert np.mean(measured) == pytest.approx(depth, rel=0.15)


@pytest.mark.parametrize("tilt, keeps_snow", [(80.0, False), (55.0, True)])
def test03_plane_steeper_than_90_minus_aor_keeps_no_snow(tilt: float, keeps_snow: bool) -> None:
    """At -5 C theta_AOR = 15.378 deg; a plane tilted by t has its normal 90 - t above the
    horizontal, so it is stable only for t <= 90 - 15.378 = 74.6 deg (paper 4.1)."""
    voxel = 1.2 / 64
    points, triangles = box_mesh([-0.4, -0.4, -0.02], [0.4, 0.4, 0.0])
    points = rotate_x(points, tilt)
    sim = make_simulation(points, triangles, voxel_size=voxel, radius=0.05, depth=0.1)
    sim.simulate_frame()
    normal = rotate_x(np.array([[0.0, 0.0, 1.0]]), tilt)[0]
    u = np.linspace(-0.25, 0.25, 9)  # the face's middle, away from its rounded rims
    face = np.array([rotate_x(np.array([[a, b, 0.0]]), tilt)[0] for a in u for b in u])
    probe = face + 0.5 * voxel * normal
    growth = (sim.phi_static.sample(probe) - sim.phi_dynamic.sample(probe)) / voxel
    if keeps_snow:
        assert np.median(growth) > 0.5
    else:
        assert np.max(growth) < 0.05


def test04_accounting_is_exact_and_measured_volume_matches() -> None:
    sim = _slab(0.5, 1.0 / 128, 0.04, 0.05, frames=3)
    for _ in range(3):
        sim.simulate_frame()
        a = sim.accounting()
        total = a["volume_deposited"] + a["volume_in_flight"] + a["volume_lost"]
        assert total == pytest.approx(a["volume_emitted"], rel=1e-9)
        assert (a["packages_emitted"] + a["packages_slid"] ==
                a["packages_deposited"] + a["packages_lost"] + a["packages_in_flight"])
    assert a["volume_deposited"] > 0.3 * a["volume_emitted"]
    # phi_D <= phi_S, so vol(phi_snow) = vol(phi_D) - vol(phi_S) exactly for the sets; both are
    # LevelSetMeasure volumes of true distance fields (the CSG max itself is not one at the
    # seam where snow meets the solid, and LevelSetMeasure would overcount there).
    assert sim.snow_volume() == pytest.approx(a["volume_deposited"], rel=0.10)


def test05_snow_rises_above_the_initial_bound() -> None:
    """Paper Fig. 9: the band follows the snow, so it can grow past the scene's bound."""
    sim = _slab(0.4, 0.8 / 64, 0.04, 0.1)
    sim.simulate_frame()
    voxel = 0.8 / 64
    top = sim.phi_dynamic.world_bounds()[1][2] - sim.half_width_voxels * voxel
    assert top > 0.05  # the scene ends at z = 0
    centre = column_depths(sim, np.array([[0.0, 0.0]]), -0.2, 0.5)[0]
    assert centre > 0.05


def test06_same_seed_same_bytes_for_one_and_two_threads(tmp_path) -> None:
    files = []
    for threads in (1, 2):
        _native.set_thread_count(threads)
        sim = _slab(0.3, 0.6 / 48, 0.04, 0.05, buffer=16)
        sim.simulate_frame()
        path = tmp_path / f"t{threads}.vdb"
        _native.write_vdb(str(path), [sim.phi_snow(), sim.phi_dynamic], ["snow", "surface"], {},
                          np.eye(4), 1.0)
        files.append(path.read_bytes())
    _native.set_thread_count(0)
    assert files[0] == files[1]


def test07_non_receiving_surface_blocks_but_keeps_no_snow() -> None:
    points, triangles = box_mesh([-0.3, -0.3, -0.05], [0.3, 0.3, 0.0])
    receive = np.zeros(len(triangles), np.uint8)
    sim = make_simulation(points, triangles, voxel_size=0.8 / 64, radius=0.04, depth=0.05, receive=receive)
    sim.simulate_frame()
    a = sim.accounting()
    assert a["volume_deposited"] == 0.0
    assert a["volume_lost"] == pytest.approx(a["volume_emitted"], rel=1e-12)


def test08_single_quad_ground_plane_gets_the_requested_depth_too() -> None:
    """An open one-quad plane is scanned as a sheet a few voxels thick; snow on it must behave
    as on a solid slab (remainders start on the snow's side, not under the sheet)."""
    half, depth = 1.0, 0.1
    points = np.array([[-half, -half, 0], [half, -half, 0], [half, half, 0], [-half, half, 0]], float)
    triangles = np.array([[0, 1, 2], [0, 2, 3]], np.int32)
    sim = make_simulation(points, triangles, voxel_size=2 * half / 128, radius=0.06, depth=depth, frames=2)
    sim.simulate_frame()
    sim.simulate_frame()
    grid = np.linspace(-0.4, 0.4, 17)
    measured = column_depths(sim, np.array([[x, y] for x in grid for y in grid]), -0.2, 0.6)
    assert np.all(np.isfinite(measured))
    assert np.mean(measured) == pytest.approx(depth, rel=0.15)


def test09_stats_count_the_packages_that_deposited() -> None:
    """fig10's accounting in small: a box on a ground plane, r_wp 2.5 voxels, several frames.
    stats.json's frame record (``publish.stats.frame_record``) must report as deposited the
    packages whose snow stayed: what stayed came from deposited packages (at most V_s each,
    paper 4.5) or from slid snow, so volume_deposited <= deposited * V_s + volume_slid. Every
    package ends deposited, lost or in flight: emitted + slid = deposited + lost + in flight.
    (Issue 13 saw fig10's 1,910 packages reported as 1,910 lost and 0 deposited while 0.51 m^3
    was deposited.)"""
    from snowpipe.publish.stats import frame_record

    ground = box_mesh((-0.6, -0.6, -0.05), (0.6, 0.6, 0.0))
    body = box_mesh((-0.15, -0.15, 0.0), (0.15, 0.15, 0.3))
    points = np.concatenate([ground[0], body[0]])
    triangles = np.concatenate([ground[1], body[1] + len(ground[0])])
    sim = make_simulation(points, triangles, voxel_size=1.0 / 64, radius=2.5 / 64, depth=0.05, frames=3)
    for frame in (1, 2, 3):
        sim.simulate_frame()
        record = frame_record(frame, sim, {"total": 0.0})
        p, v = record["packages"], record["volume_m3"]
        assert p["emitted"] + p["slid"] == p["deposited"] + p["lost"] + p["in_flight"]
        assert v["deposited"] > 0.5 * v["emitted"]  # the ground spans most of the patch
        assert v["deposited"] <= p["deposited"] * sim.package_volume * (1 + 1e-9) + v["slid"]
        assert p["lost"] < p["emitted"]


def test10_a_solid_thinner_than_the_grid_holds_is_named() -> None:
    """A 5 cm board on a 9.4 cm grid falls between the voxel centres: phi_static has no inside
    there and snow passes through it (the preview drops its snow, the packages pile it under
    the board). It is named; the 20 cm ground slab, the same board on a 2.3 cm grid and an open
    quad (a sheet 3 voxels thick) are not. The probe's sign is the level set's: inside is
    negative, so a held solid reads -0.25 voxel a quarter voxel inside a flat face."""
    from pathlib import Path

    from snowpipe.ingest import SceneGeometry
    from snowpipe.simulate import unresolved_prims

    def geometry(parts: list[tuple[np.ndarray, np.ndarray]]) -> SceneGeometry:
        points, triangles, owner, offset = [], [], [], 0
        for k, (p, t) in enumerate(parts):
            points.append(p)
            triangles.append(t + offset)
            owner.append(np.full(len(t), k, np.int32))
            offset += len(p)
        tris = np.concatenate(triangles).astype(np.int32)
        return SceneGeometry(points=np.concatenate(points), triangles=tris, receive=np.ones(len(tris), bool),
                             triangle_prim=np.concatenate(owner), prim_paths=("/ground", "/board", "/quad"),
                             up_axis="Z", meters_per_unit=1.0, time_code=1.0, source=Path("scene.usda"))

    quad = (np.array([[-3, -3, 1.5], [3, -3, 1.5], [3, 3, 1.5], [-3, 3, 1.5]], float), np.array([[0, 1, 2], [0, 2, 3]]))
    scene = geometry([box_mesh((-3, -3, -0.2), (3, 3, 0)), box_mesh((-0.75, -0.75, 0.675), (0.75, 0.75, 0.725)), quad])
    for voxel, expected in ((0.09375, ["/board"]), (0.0234375, [])):
        phi = _native.scan_convert(np.ascontiguousarray(scene.points), np.ascontiguousarray(scene.triangles),
                                   voxel, 4, 1.5 * voxel)[0]
        assert [path for path, _ in unresolved_prims(scene, phi, voxel)] == expected, voxel


def _assert_even_across_the_wind(sim, depth: float) -> None:
    """Each 0.3 m band across an x wind over a 4 x 4 m ground centred on the origin, away from
    its 0.3 m rims, holds the snowfall ``depth`` within 15 % (the tolerance of test02 and test08)."""
    ys = np.linspace(-1.5, 1.5, 13)
    for x0 in np.arange(-1.7, 1.7 - 1e-9, 0.3):
        xs = np.linspace(x0 + 0.025, x0 + 0.275, 6)
        measured = column_depths(sim, np.array([[x, y] for x in xs for y in ys]), -0.2, 0.6)
        assert np.all(np.isfinite(measured))
        assert np.mean(measured) == pytest.approx(depth, rel=0.15), (x0, np.mean(measured))


@pytest.mark.parametrize("speed", [8.0, 12.0])
def test11_open_ground_in_a_strong_constant_wind_gets_the_snowfall_everywhere(speed: float) -> None:
    """A uniform wind over uniform ground moves every package alike, so the deposit is as even
    as in still air (the analytic case: translation invariance). With u / v_t of 8-12 a centimetre
    of height is 8-12 cm of drift, so the emission patch must be placed for the surface the
    packages land on, a sheet's top 1.5 voxels above its quads and the snow fallen so far, not
    the bare quads: placed for z = 0 the downwind 0.7 m of a 4 m sheet got half the snowfall at
    8 m/s. Each 0.3 m band across the wind, away from the sheet's 0.3 m rims, is within 15 % of
    the snowfall (the tolerance of the still-air cases above, test02 and test08), two frames so
    that a frame's growth of half the snowfall counts."""
    half, depth = 2.0, 0.15
    points = np.array([[-half, -half, 0], [half, -half, 0], [half, half, 0], [-half, half, 0]], float)
    triangles = np.array([[0, 1, 2], [0, 2, 3]], np.int32)
    sim = make_simulation(points, triangles, voxel_size=2 * half / 64, radius=0.1, depth=depth, frames=2,
                          wind=(speed, 0.0, 0.0))
    sim.simulate_frame()
    sim.simulate_frame()
    _assert_even_across_the_wind(sim, depth)


def test12_a_fluid_wind_over_a_ground_sheet_leaves_no_bare_upwind_strip(tmp_path) -> None:
    """The fluid's domain reaches past the scene, and there the scene's ground goes on
    (FluidWind's ground_continues): a uniform 3 m/s stream over a 4 m ground sheet stays level,
    as over any flat floor (the analytic case), so the snow is as even as in still air. Before,
    the air climbed the sheet's one-cell step at its leading edge and the upwind 0.5 m got under
    half the snowfall. Each 0.3 m band across the wind away from the 0.3 m rims is within 15 %
    of the snowfall, the tolerance of test08 and test11."""
    from snowpipe.config import load_shot
    from snowpipe.ingest import load_scene
    from snowpipe.snowmodel import build_simulation

    (tmp_path / "ground.usda").write_text(
        '#usda 1.0\n(\n    upAxis = "Z"\n    metersPerUnit = 1\n)\ndef Mesh "Ground"\n{\n'
        '    int[] faceVertexCounts = [4]\n    int[] faceVertexIndices = [0, 1, 2, 3]\n'
        '    point3f[] points = [(-2, -2, 0), (2, -2, 0), (2, 2, 0), (-2, 2, 0)]\n}\n')
    (tmp_path / "shot.toml").write_text(
        '[shot]\nname = "sheet"\nscene = "ground.usda"\nframes = [1, 2]\n\n'
        '[snow]\npackage_radius_m = 0.1\nsnowfall_depth_m = 0.15\n\n[grid]\nresolution = 64\n\n'
        '[wind]\nmode = "fluid"\nvelocity_mps = [3.0, 0.0, 0.0]\nfluid_resolution = 64\n')
    cfg = load_shot(tmp_path / "shot.toml")
    sim = build_simulation(cfg, load_scene(cfg.scene_path))
    sim.simulate_frame()
    sim.simulate_frame()
    _assert_even_across_the_wind(sim, 0.15)
