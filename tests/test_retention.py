"""Snow that stays where it lands (issue 10), on scenes where we know what each surface must keep.

The retention scene is the issue's table scene at exactly its settings (tests/snow_scenes.py:
6 x 6 m of ground, a 1.5 m block, a board 0.45 m wide and 1.4 m long at 0.45 m, a ball of radius
0.35 m; calm, r_wp 0.1 m, 0.2 m of snowfall, 192 voxels over 6 m), run at -2, -5 and -15 C
because the angle of repose sets how snow ends at edges and on the ball. The thresholds are the
issue's; where a threshold rests on geometry as well, the docstring derives it.
"""
from __future__ import annotations

import math

import numpy as np
import pytest

from snowpipe import _native

from conftest import make_simulation
from snow_scenes import (BALL_CENTRE, BALL_RADIUS, BLOCK, OPEN_GROUND, RETENTION_SETTINGS, SceneParts,
                         box_mesh, depths_over, ground, make_retention_simulation, measure_retention,
                         sphere_mesh)

TEMPERATURES = (-2.0, -5.0, -15.0)
FRAMES = 4
SNOWFALL = RETENTION_SETTINGS["depth"]
R_WP = RETENTION_SETTINGS["radius"]


class Run:
    """One simulation of the retention scene, with what the tests read after each frame."""

    def __init__(self, temperature: float) -> None:
        self.sim = make_retention_simulation(frames=FRAMES, temperature=temperature)
        self.temperature = temperature
        self.volumes: list[tuple[float, float, float]] = []  # deposited, measured, snow grid
        self.coverage_after_quarter = float("nan")
        for frame in range(FRAMES):
            self.sim.simulate_frame()
            a = self.sim.accounting()
            self.volumes.append((a["volume_deposited"], self.sim.snow_volume(),
                                 self.sim.phi_snow().inside_volume()))
            if frame == 0:
                self.coverage_after_quarter = measure_retention(self.sim, R_WP).coverage
        self.retention = measure_retention(self.sim, R_WP)


_RUNS: dict[float, Run] = {}


@pytest.fixture(scope="module", params=TEMPERATURES, ids=lambda t: f"{t:g}C")
def run(request: pytest.FixtureRequest) -> Run:
    if request.param not in _RUNS:
        _RUNS[request.param] = Run(request.param)
    return _RUNS[request.param]


pytestmark = [pytest.mark.slow, pytest.mark.xdist_group("retention")]


def test01_open_ground_gets_the_snowfall(run: Run) -> None:
    """Calm air: open level ground gets snowfall_depth_m, within the issue's 10%."""
    assert run.retention.open_ground == pytest.approx(SNOWFALL, rel=0.10)


def test02_flat_roof_keeps_the_open_ground_depth(run: Run) -> None:
    """More than 2 r_wp from its edges, the block's roof keeps at least 90% of the open depth."""
    assert run.retention.roof >= 0.90 * run.retention.open_ground


def test03_board_keeps_its_snow_and_shelters_the_ground_under_it(run: Run) -> None:
    """The board (0.45 m wide at 0.45 m) keeps at least 80% of the open depth along its middle; the
    ground under it, more than r_wp inside its edges, where no vertical path from the sky
    arrives, has at most 20% of it."""
    assert run.retention.board >= 0.80 * run.retention.open_ground
    assert run.retention.under_board <= 0.20 * run.retention.open_ground


def test04_ball_keeps_a_cap(run: Run) -> None:
    """A ball of radius 0.35 m on the ground keeps at least 70% of the open depth on its top."""
    assert run.retention.ball_top >= 0.70 * run.retention.open_ground


def test05_open_ground_is_smooth_and_covered_early(run: Run) -> None:
    """At the last frame the snow-top heights of 2-voxel columns over open ground vary by at most
    10% of the depth (std); after a quarter of the snowfall at least 90% of it is covered."""
    assert run.retention.roughness <= 0.10
    assert run.coverage_after_quarter >= 0.90


def test06_volumes_agree_at_every_frame(run: Run) -> None:
    """The snow grid's volume matches the measured one within 2%, and the measured one the
    deposited within 2%, at every frame."""
    for deposited, measured, grid in run.volumes:
        assert measured == pytest.approx(deposited, rel=0.02)
        assert grid == pytest.approx(measured, rel=0.02)


def test07_no_snow_inside_solids(run: Run) -> None:
    """No voxel of the snow grid more than a voxel inside any solid is inside the snow."""
    snow, solid = run.sim.phi_snow(), run.sim.phi_static
    dx = solid.voxel_size
    rng = np.random.default_rng(7)
    points = rng.uniform((-3.0, -3.0, -0.2), (3.0, 3.0, 1.6), size=(200_000, 3))
    inside = points[np.asarray(solid.sample(points)) < -1.01 * dx]
    assert len(inside) > 10_000
    assert float(np.min(np.asarray(snow.sample(inside)))) > 0.0


def test08_walls_stay_bare_and_snow_falls_past_them(run: Run) -> None:
    """The block's vertical sides keep no snow: a package that reaches the edge falls from it as a
    flake instead of creeping down the wall."""
    (x0, y0, _), (x1, y1, z1) = BLOCK
    heights = np.linspace(0.6, z1 - 0.3, 7)  # above the drift of fallen snow at the wall's foot
    probe = np.array([[x0 - 0.5 * run.sim.phi_static.voxel_size, 0.5 * (y0 + y1), z] for z in heights] +
                     [[0.5 * (x0 + x1), y1 + 0.5 * run.sim.phi_static.voxel_size, z] for z in heights])
    growth = np.asarray(run.sim.phi_static.sample(probe)) - np.asarray(run.sim.phi_dynamic.sample(probe))
    assert float(np.max(growth)) < 0.1 * run.sim.phi_static.voxel_size


def test09_accounting_is_exact(run: Run) -> None:
    a = run.sim.accounting()
    total = a["volume_deposited"] + a["volume_in_flight"] + a["volume_lost"]
    assert total == pytest.approx(a["volume_emitted"], rel=1e-9)
    assert (a["packages_emitted"] + a["packages_slid"] ==
            a["packages_deposited"] + a["packages_lost"] + a["packages_in_flight"])


# --- Scenes of our own ------------------------------------------------------------------------


def _plane_sim(temperature: float, depth: float) -> tuple[object, float]:
    """A lone 2 x 2 m plane (an open quad: a thin sheet) with nothing under it, 96 voxels across."""
    half = 1.0
    points = np.array([[-half, -half, 0], [half, -half, 0], [half, half, 0], [-half, half, 0]], float)
    triangles = np.array([[0, 1, 2], [0, 2, 3]], np.int32)
    sim = make_simulation(points, triangles, voxel_size=2 * half / 96, radius=0.08, depth=depth, frames=2,
                          temperature=temperature)
    return sim, (2 * half) ** 2


@pytest.mark.parametrize("temperature", TEMPERATURES)
def test10_plane_keeps_what_falls_on_it(temperature: float) -> None:
    """A 2 m plane keeps at least 95% of the snow that falls on it. What it may lose is the snow
    the angle of repose cannot hold at its rim: a stable edge slopes at beta = 90 - theta_AOR, so
    a depth D loses a wedge of D^2 / (2 tan beta) per metre of rim, a share P D / (2 A tan beta) of
    the snowfall. At D = 0.05 m that is at most 3.2% (-15 C, beta = 57 deg), inside the 5%."""
    depth = 0.05
    sim, area = _plane_sim(temperature, depth)
    sim.simulate_frame()
    sim.simulate_frame()
    assert sim.snow_volume() >= 0.95 * depth * area


def _plate_rim(temperature: float) -> tuple[dict[float, np.ndarray], float, float]:
    """fig10's plate at its own r_wp, voxel and snowfall (0.1 m, 1.25 cm, 0.25 m in 12 frames), on
    a 0.8 m plate: where the snow's wall stands at heights 0.3 and 0.8 of the snowfall, relative
    to the plate's edge (m, negative: inside), at 84 places along the rim; theta_AOR; the voxel."""
    half, voxel, depth = 0.4, 0.0125, 0.25
    points, triangles = box_mesh((-half, -half, -0.025), (half, half, 0.0))
    sim = make_simulation(points, triangles, voxel_size=voxel, radius=0.1, depth=depth, frames=12,
                          temperature=temperature)
    for _ in range(12):
        sim.simulate_frame()
    phi, out = sim.phi_dynamic, np.arange(half - 0.3, half + 0.1, voxel / 4)
    walls = {}
    for z in (0.3 * depth, 0.8 * depth):
        found = []
        for axis, side in ((0, 1), (0, -1), (1, 1), (1, -1)):
            for along in np.arange(-0.2, 0.201, 0.02):  # clear of the corners, where two walls meet
                probes = np.zeros((len(out), 3))
                probes[:, axis], probes[:, 1 - axis], probes[:, 2] = side * out, along, z
                inside = np.flatnonzero(np.asarray(phi.sample(probes)) < 0)
                found.append(out[inside[-1]] - half if len(inside) else np.nan)
        walls[z] = np.array(found)
    return walls, sim.angle_of_repose_deg, voxel


@pytest.mark.parametrize("temperature", (-5.0, -15.0))
def test10b_a_plates_rim_slopes_at_the_angle_of_repose_all_along(temperature: float) -> None:
    """Paper 4.1: snow steeper than 90 - theta_AOR does not stay, so deep snow on a plate ends in
    a wall at that slope, the same all along a straight rim (fig10's ragged rim grew cornices in
    some stretches and receded in the next): the mean wall between 0.3 and 0.8 of the snowfall
    slopes at 90 - theta_AOR within 3 deg (each height's mean wall is read to a quarter voxel,
    3 mm over 0.125 m: 1.4 deg each), its place along the rim varies by less than half a voxel
    (the level set's resolution; standard deviation), and no stretch of it hangs past the
    plate's edge. (At -2 C, 84 deg, the wall is within a voxel of plumb over the snowfall and its
    place is not resolved to half a voxel.)"""
    walls, aor, voxel = _plate_rim(temperature)
    (low, z_low), (high, z_high) = ((walls[z], z) for z in sorted(walls))
    assert not np.isnan(low).any() and not np.isnan(high).any()
    slope = math.degrees(math.atan2(z_high - z_low, low.mean() - high.mean()))
    assert abs(slope - (90.0 - aor)) < 3.0, (slope, 90.0 - aor)
    for wall in (low, high):
        assert wall.std() < 0.5 * voxel, wall.std()
        assert wall.max() < 0.5 * voxel, wall.max()


def _sphere_cap_edge(temperature: float) -> tuple[float, float]:
    """Lowest latitude whose snow is thicker than a twentieth of a voxel, for a sphere of radius
    0.5 m at 256 voxels across it, and theta_AOR."""
    radius, voxel = 0.5, 1.0 / 256
    points, triangles = sphere_mesh((0.0, 0.0, 0.0), radius, segments=128, rings=64)
    sim = make_simulation(points, triangles, voxel_size=voxel, radius=0.03, depth=0.04, frames=1,
                          temperature=temperature)
    sim.simulate_frame()
    latitudes = np.arange(-30.0, 90.5, 0.5)
    longitudes = np.radians(np.arange(0.0, 360.0, 10.0))
    la, lo = np.meshgrid(np.radians(latitudes), longitudes, indexing="ij")
    directions = np.stack([np.cos(la) * np.cos(lo), np.cos(la) * np.sin(lo), np.sin(la)], -1).reshape(-1, 3)
    probe = (radius + 0.5 * voxel) * directions
    growth = (np.asarray(sim.phi_static.sample(probe)) - np.asarray(sim.phi_dynamic.sample(probe))) / voxel
    thickness = np.median(growth.reshape(la.shape), axis=1)
    return float(latitudes[thickness > 0.05].min()), sim.angle_of_repose_deg


@pytest.mark.parametrize("temperature", TEMPERATURES)
def test11_sphere_cap_ends_at_the_angle_of_repose(temperature: float) -> None:
    """Paper 4.1 and Fig. 9: on a sphere without ground, snow is stable where the normal is at
    least theta_AOR above the horizontal, i.e. from latitude theta_AOR up. The cap's edge, where
    the snow is thicker than a twentieth of a voxel, sits within 4 degrees of it at 256 voxels."""
    edge, aor = _sphere_cap_edge(temperature)
    assert abs(edge - aor) <= 4.0


@pytest.mark.parametrize("wind", [(0.0, 0.0, 0.0), (2.0, 0.0, 0.0)], ids=["still", "2mps"])
def test12_open_ground_gets_the_snowfall_in_wind(wind: tuple[float, float, float]) -> None:
    """Open ground gets snowfall_depth_m within 10% in still air and in a 2 m/s constant wind (the
    emission patch sits upwind, so every column sees the same flux)."""
    parts = SceneParts()
    ground(parts, half=1.5)
    sim = make_simulation(*parts.arrays(), voxel_size=3.0 / 96, radius=0.1, depth=0.1, frames=2, wind=wind)
    sim.simulate_frame()
    sim.simulate_frame()
    depths = depths_over(sim, (-1.0, -1.0), (1.0, 1.0), -0.5, 1.0, 0.05)
    assert float(np.mean(depths)) == pytest.approx(0.1, rel=0.10)


def _convergence_scene(resolution: int) -> dict[str, float]:
    """Ground 2.4 m across with a 0.6 m block and a board 0.3 m wide at 0.3 m, -5 C, r_wp 0.06 m."""
    from snow_scenes import board_with_legs

    parts = SceneParts()
    ground(parts, half=1.2)
    block = ((-0.9, -0.9, 0.0), (-0.3, -0.3, 0.6))
    board = ((0.3, -0.9, 0.26), (0.6, -0.1, 0.3))
    parts.add(*box_mesh(*block))
    board_with_legs(parts, *board)
    r = 0.06
    sim = make_simulation(*parts.arrays(), voxel_size=2.4 / resolution, radius=r, depth=0.1, frames=2)
    sim.simulate_frame()
    sim.simulate_frame()
    (bx0, by0, _), (bx1, by1, bz1) = block
    (cx0, cy0, _), (cx1, cy1, cz1) = board
    spacing = 0.02
    return {
        "retained": sim.snow_volume(),
        "roof": float(np.mean(depths_over(sim, (bx0 + 2 * r, by0 + 2 * r), (bx1 - 2 * r, by1 - 2 * r),
                                          bz1 - 0.2, bz1 + 0.5, spacing))),
        "board": float(np.mean(depths_over(sim, (cx0 + 0.1, cy0 + 2 * r), (cx1 - 0.1, cy1 - 2 * r),
                                           cz1 - 0.02, cz1 + 0.4, spacing))),
    }


def test13_retention_converges_with_resolution() -> None:
    """Retained volume, roof depth and board depth at 128 and 256 voxels agree within 10%."""
    coarse, fine = _convergence_scene(128), _convergence_scene(256)
    for key in coarse:
        assert fine[key] == pytest.approx(coarse[key], rel=0.10), key


BUNNY = __import__("conftest").SHARED / "assets" / "bunny" / "bunny.usdc"


@pytest.mark.skipif(not BUNNY.exists(), reason=f"needs {BUNNY} (../shared/assets, not in the repo)")
def test14_ground_under_the_bunny_stays_bare() -> None:
    """With vertical snowfall on the bunny on a plane (the fig10 scene), no path from the sky
    reaches the ground under its belly: it stays bare, apart from a drip line along the
    silhouette where snow slides off. The drip line's snow lands at the silhouette (to within
    the voxel the map resolves it to) and spreads over its footprint, r_wp. Beyond r_wp plus a
    voxel the ground under the belly is bare: under a twentieth of the open-ground depth
    anywhere (half a voxel here) and a hundredth on average."""
    from snowpipe import snowmodel
    from snowpipe.config import load_shot
    from snowpipe.ingest import load_scene
    from conftest import REPO

    cfg = load_shot(REPO / "shots" / "fig10_bunny" / "shot.toml")
    cfg = cfg.replace(**{"snow.snowfall_depth_m": 0.1, "shot.frames": [1, 2]})
    geometry = load_scene(cfg.scene_path)
    sim = snowmodel.build_simulation(cfg, geometry)
    sim.simulate_frame()
    sim.simulate_frame()
    dx = sim.phi_static.voxel_size
    r = cfg.snow.package_radius_m
    # Columns under the bunny, more than r_wp inside its silhouette seen from above (the drip
    # line), whose first solid above the plane's top is the bunny's underside at least 5 cm up.
    xs = np.arange(-0.6, 0.6, dx)
    xy = np.array([[x, y] for x in xs for y in xs])
    ground_top = float(np.nanmedian(np.asarray(sim.phi_static.top_heights(xy, -0.1, 0.05))))
    heights = np.arange(ground_top + dx, ground_top + 0.6, 0.5 * dx)
    under = np.full(len(xy), np.nan)
    for z in heights[::-1]:
        inside = np.asarray(sim.phi_static.sample(np.column_stack([xy, np.full(len(xy), z)]))) < 0
        under[inside] = z
    clearance = 0.05
    bunny_above = (np.asarray(sim.phi_static.top_heights(xy, -0.1, 1.2)) > ground_top + 0.02).reshape(len(xs), -1)
    inside_drip_line = _eroded(bunny_above, int(math.ceil(r / dx)) + 1).reshape(-1)
    deep = inside_drip_line & (under > ground_top + clearance)
    assert deep.sum() >= 20  # 30 columns of belly at 128 voxels
    from snowpipe.publish.depthmap import column_depths

    snow = column_depths(sim, xy[deep], ground_top - 0.05, ground_top + 0.9 * clearance)
    assert np.all(np.isfinite(snow))  # the search starts in the air under the belly
    corners = np.array([[sx * a, sy * b] for sx in (-1, 1) for sy in (-1, 1)
                        for a in (0.6, 0.65, 0.7) for b in (0.6, 0.65, 0.7)])  # the plane's open corners
    open_ground = float(np.mean(column_depths(sim, corners, -0.1, 0.5)))
    assert open_ground == pytest.approx(0.1, rel=0.1)
    assert float(np.max(snow)) <= 0.05 * open_ground
    assert float(np.mean(snow)) <= 0.01 * open_ground


def _eroded(mask: np.ndarray, steps: int) -> np.ndarray:
    """``mask`` shrunk by ``steps`` cells (8-neighbourhood) from its boundary."""
    out = mask.copy()
    for _ in range(steps):
        padded = np.pad(out, 1, constant_values=False)
        shrunk = out.copy()
        for di in (-1, 0, 1):
            for dj in (-1, 0, 1):
                shrunk &= padded[1 + di:1 + di + out.shape[0], 1 + dj:1 + dj + out.shape[1]]
        out = shrunk
    return out
