"""The exposure method (snow.method = "exposure", native/exposure.h, snowpipe/exposure.py).

Thresholds come from issue 12 (open ground and flat roofs within 5 % of snowfall_depth_m, shelter
"none", the wind's shift within one voxel, agreement with the packages method within 10 %) or
from the geometry of the case (the cone's penumbra, theta_AOR's slope); each test says which.
"Snow" below a tenth of a voxel counts as none: snow_level_set drops slivers under a twentieth
of a voxel as renormalization noise, and a column's depth is read to about that.
"""
from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from conftest import REPO, SHARED, rotate_x
from snow_scenes import (BLOCK, RETENTION_SETTINGS, SceneParts, board_with_legs, box_mesh,
                         depths_over, ground, make_retention_simulation, measure_retention, retention_scene)

from snowpipe import _native
from snowpipe.cli import main

DEMO = REPO / "shots" / "demo"
FIG10 = REPO / "shots" / "fig10_bunny"
T = -5.0
THETA_AOR = _native.angle_of_repose(T)  # 15.38 degrees at -5 C (paper 4.1)
MAX_SLOPE = 1.0 / math.tan(math.radians(THETA_AOR))  # the steepest snow top that holds


def exposure_snow(points: np.ndarray, triangles: np.ndarray, *, voxel_size: float, depth: float,
                  temperature: float = T, spread: float = 10.0, wind: tuple[float, float, float] = (0, 0, 0),
                  fall_speed: float = 1.0, frames: int = 1, receive: np.ndarray | None = None) -> Any:
    """A native ExposureSnow with the first frame done (frames=1: the final depth)."""
    s = _native.ExposureSettings()
    s.voxel_size_m = voxel_size
    s.snowfall_depth_m = depth
    s.temperature_c = temperature
    s.spread_deg = spread
    s.wind_mps = wind
    s.fall_speed_mps = fall_speed
    s.frame_count = frames
    if receive is None:
        receive = np.ones(len(triangles), np.uint8)
    snow = _native.ExposureSnow(s, np.ascontiguousarray(points, np.float64), np.ascontiguousarray(triangles, np.int32),
                                np.ascontiguousarray(receive, np.uint8))
    snow.simulate_frame()
    return snow


@pytest.fixture(scope="module")
def retention() -> Any:
    points, triangles = retention_scene()
    return exposure_snow(points, triangles, voxel_size=RETENTION_SETTINGS["voxel_size"],
                         depth=RETENTION_SETTINGS["depth"])


def board_scene(half: float = 2.0) -> tuple[np.ndarray, np.ndarray]:
    """Ground and issue 12's board: 0.4 m wide (x), 1.4 m long (y), its top at 0.45 m, on legs."""
    parts = SceneParts()
    ground(parts, half=half)
    board_with_legs(parts, (-0.2, -0.7, 0.40), (0.2, 0.7, 0.45))
    return parts.arrays()


def test01_open_ground_and_flat_roofs_get_the_snowfall(retention: Any) -> None:
    """Issue 12: open ground and flat roofs get snowfall_depth_m within 5 % (the retention scene:
    open ground, the block's roof, the board's middle, the ball's top)."""
    r = measure_retention(retention, RETENTION_SETTINGS["radius"])
    depth = RETENTION_SETTINGS["depth"]
    for name, value in (("open ground", r.open_ground), ("block roof", r.roof), ("board", r.board)):
        assert value == pytest.approx(depth, rel=0.05), name
    assert r.open_range[0] >= 0.95 * depth and r.open_range[1] <= 1.05 * depth
    assert r.coverage == 1.0


def test02_no_snow_under_a_board_inside_its_edges() -> None:
    """Issue 12: at -5 C under vertical snowfall the ground under a board 0.4 m wide at 0.45 m gets
    none more than 0.1 m inside its edges. (The 10 degree cone reaches 0.40 m * tan 10 = 0.07 m
    under the board's underside, so 0.1 m is outside the penumbra.)"""
    dx = 0.02
    snow = exposure_snow(*board_scene(), voxel_size=dx, depth=0.2)
    under = depths_over(snow, (-0.2 + 0.1, -0.7 + 0.1), (0.2 - 0.1, 0.7 - 0.1), -0.5, 0.3, dx)
    assert np.nanmax(under) < 0.1 * dx
    # ... while the board's top and the open ground get the snowfall (issue 12, 5 %).
    top = depths_over(snow, (-0.1, -0.5), (0.1, 0.5), 0.42, 1.0, dx)
    assert np.nanmean(top) == pytest.approx(0.2, rel=0.05)
    open_ground = depths_over(snow, (1.0, -1.5), (1.8, 1.5), -0.5, 0.3, 2 * dx)
    assert np.nanmean(open_ground) == pytest.approx(0.2, rel=0.05)


@pytest.mark.skipif(not (SHARED / "assets" / "bunny" / "bunny.usdc").is_file(), reason="needs ../shared/assets/bunny")
def test03_no_snow_under_the_bunny_belly() -> None:
    """Issue 12: at -5 C under vertical snowfall the ground under the bunny's belly gets none.
    "Under the belly": ground under the bunny (a floor with a ceiling) more than 0.15 m from any
    open-sky ground: the 0.1 m the issue allows for a board at 0.45 m (the 10 degree cone's reach
    under the bunny's rim, 0.45 m * tan 10 = 0.08 m, plus smoothing), and the 0.05 m by which the
    ~0.2 m drift of snow shed off the bunny's flanks slumps in under it at theta_AOR's slope."""
    from snowpipe.config import load_shot
    from snowpipe.ingest import load_scene
    from snowpipe.snowmodel import build_simulation

    cfg = load_shot(FIG10, ["snow.method=exposure", "shot.frames=[1,1]", "snow.snowfall_depth_m=0.1",
                            "grid.resolution=96"])
    sim = build_simulation(cfg, load_scene(cfg.scene_path))
    sim.simulate_frame()
    dx = sim.phi_static.voxel_size
    points, depth, _, ceiling = sim.native.floors()
    on_ground = points[:, 2] < 0.05
    xy, ceiling, depth = points[on_ground, :2], ceiling[on_ground], depth[on_ground]
    covered = np.isfinite(ceiling)
    open_sky = xy[~covered]
    sheltered = [k for k in np.flatnonzero(covered) if np.min(np.hypot(*(open_sky - xy[k]).T)) > 0.15]
    assert len(sheltered) > 50  # the belly is there at this resolution
    assert np.max(depth[sheltered]) < 0.1 * dx


def tilted_slab(angle_deg: float) -> tuple[np.ndarray, np.ndarray]:
    """A 1.2 x 1.2 x 0.1 m slab tilted by angle_deg about x, alone (no ground)."""
    points, triangles = box_mesh((-0.6, -0.6, -0.05), (0.6, 0.6, 0.05))
    return rotate_x(points, angle_deg), triangles


def test04_tilted_planes() -> None:
    """Issue 12: a plane steeper than 90 - theta_AOR (74.6 degrees at -5 C) keeps nothing, and a
    gentler one keeps snow: the full vertical depth on a slope that holds (depth times cos
    theta along the normal), away from its free edges (within about depth / (k - tan theta) of
    an edge the cap tapers, k = tan(90 - theta_AOR))."""
    dx, depth = 0.02, 0.1
    steep = exposure_snow(*tilted_slab(80.0), voxel_size=dx, depth=depth)
    points, held, *_ = steep.floors()
    # The plane, not the slab's upper rim (a level strip 0.1 m wide, which holds its snow).
    top = points[:, 2].max()
    assert np.max(held[points[:, 2] < top - 0.1]) < 0.1 * dx
    # What slid off is reported as lost off the scene, not dropped.
    totals = steep.totals()
    assert totals["volume_lost_off_scene"] + totals["volume_unresolved"] == pytest.approx(
        totals["volume_caught"] - totals["volume_deposited"], rel=1e-6)
    assert totals["volume_lost_off_scene"] > 0.5 * totals["volume_caught"]

    gentle = exposure_snow(*tilted_slab(60.0), voxel_size=dx, depth=depth)
    points, held, *_ = gentle.floors()
    taper = depth / (MAX_SLOPE - math.tan(math.radians(60.0))) + 2 * dx
    span = 0.6 * math.cos(math.radians(60.0))  # the slab's half-width seen from above
    inner = (np.abs(points[:, 0]) < 0.6 - taper) & (np.abs(points[:, 1]) < span - taper) & (points[:, 2] > 0)
    assert inner.sum() > 100
    assert np.median(held[inner]) == pytest.approx(depth, rel=0.05)


def test05_wind_shifts_the_shelter_by_the_drift() -> None:
    """Issue 12: a constant 2 m/s wind shifts the shelter downwind by the drift over the fall
    height, within one voxel. With fall speed 1 m/s the snow drifts 2 m per metre of fall: the
    shadow's upwind edge comes from the board's underside edge (0.40 m: 0.80 m downwind), its
    downwind edge from the top edge (0.45 m: 0.90 m). Edges are where the ground's depth crosses
    half the snowfall along the board's middle line; calm, they lie under the board. The cone is closed (spread 0) so that the
    edges are the snowfall direction's: tilted 63 degrees, a 10 degree cone's penumbra is lopsided
    (tan is not linear), which moves the half-depth point by about a voxel on its own."""
    dx, depth = 0.02, 0.2
    points, triangles = board_scene(half=2.5)
    calm = exposure_snow(points, triangles, voxel_size=dx, depth=depth, spread=0.0)
    windy = exposure_snow(points, triangles, voxel_size=dx, depth=depth, spread=0.0, wind=(2.0, 0.0, 0.0))
    xs = np.arange(-1.0, 2.0, 0.25 * dx)
    line = np.stack([xs, np.zeros_like(xs)], axis=1)

    def shadow_edges(snow: Any) -> tuple[float, float]:
        from snowpipe.publish.depthmap import column_depths

        d = column_depths(snow, line, -0.5, 0.3)
        low = d < 0.5 * depth
        first, last = np.flatnonzero(low)[[0, -1]]
        return float(xs[first]), float(xs[last])

    (c0, c1), (w0, w1) = shadow_edges(calm), shadow_edges(windy)
    assert -0.2 - dx < c0 < c1 < 0.2 + dx  # under the board, less the snow shed over its edges
    assert w0 == pytest.approx(-0.2 + 0.40 * 2.0, abs=dx)
    assert w1 == pytest.approx(0.2 + 0.45 * 2.0, abs=dx)


def test06_agrees_with_the_packages_method_on_the_retention_scene(retention: Any) -> None:
    """Issue 12: the exposure method agrees with the packages method (issue 10) within 10 % on
    open ground and flat roofs (the block's roof, the board) of the roof/board/ball scene, both
    at the scene's own settings (issue 10's table)."""
    packages = make_retention_simulation(frames=1)
    packages.simulate_frame()
    a = measure_retention(packages, RETENTION_SETTINGS["radius"])
    b = measure_retention(retention, RETENTION_SETTINGS["radius"])
    for name in ("open_ground", "roof", "board"):
        assert getattr(b, name) == pytest.approx(getattr(a, name), rel=0.10), name


def test07_agrees_with_the_packages_method_on_the_demo() -> None:
    """Issue 12: on the demo shot (its constant 0.3 m/s wind and its grid included) the two
    methods agree within 10 % on open ground and on the bench seat (a flat roof)."""
    from snowpipe.config import load_shot
    from snowpipe.publish.depthmap import column_depths
    from snowpipe.ingest import load_scene
    from snowpipe.snowmodel import build_simulation

    geometry = None
    measured = {}
    for method in ("packages", "exposure"):
        cfg = load_shot(DEMO, [f"snow.method={method}", "shot.frames=[1,1]"])
        geometry = geometry or load_scene(cfg.scene_path)
        sim = build_simulation(cfg, geometry)
        sim.simulate_frame()
        dx = sim.phi_static.voxel_size
        # Open ground in the sim frame (Z up; the demo's stage is Y up: sim y = -stage z), far
        # from the bench, ball and sign; and the bench seat's middle (stage (-0.4, 0.49, 0.2),
        # rotated 20 degrees, 1.4 x 0.45 m), within 0.25 x 0.1 m of its centre.
        g = np.array([[x, y] for x in np.arange(-1.8, -1.0, 2 * dx) for y in np.arange(0.6, 1.6, 2 * dx)])
        along, across = math.cos(math.radians(20)), math.sin(math.radians(20))
        seat = np.array([[-0.4 + u * along - v * across, -0.2 + u * across + v * along]
                         for u in np.linspace(-0.25, 0.25, 11) for v in np.linspace(-0.1, 0.1, 5)])
        measured[method] = (np.nanmean(column_depths(sim, g, -0.5, 0.4)),
                            np.nanmean(column_depths(sim, seat, 0.3, 1.2)))
    for k, name in enumerate(("open ground", "bench seat")):
        assert measured["exposure"][k] == pytest.approx(measured["packages"][k], rel=0.10), name


def test08_cap_edges_keep_within_the_angle_of_repose(retention: Any) -> None:
    """Issue 12: where a cap ends the surface keeps every slope within theta_AOR, with no step at
    the edge: across the block roof's edge the snow top rises at most tan(90 - theta_AOR) per
    metre from the edge (half a voxel out, where the cap's floor ends), and the outermost roof
    column holds no more than that slope allows over one voxel."""
    dx = retention.phi_static.voxel_size
    (x0, y0, _), (x1, y1, z1) = BLOCK
    s = np.arange(0.5 * dx, 0.4, 0.25 * dx)  # distance inside the +x edge
    line = np.stack([x1 - s, np.full_like(s, 0.5 * (y0 + y1))], axis=1)
    from snowpipe.publish.depthmap import column_depths

    d = column_depths(retention, line, z1 - 0.2, z1 + 1.0)
    assert np.all(d <= MAX_SLOPE * (s + 0.5 * dx) + 0.3 * dx)
    assert d[s > 0.3].mean() == pytest.approx(RETENTION_SETTINGS["depth"], rel=0.05)  # the full cap further in


def test09_snow_is_accounted_for(retention: Any) -> None:
    """Nothing is dropped silently (issue 12): what the scene caught is deposited, lost off the
    scene or unresolved, to rounding; the grid measures what the floors hold within 1 % (inside
    fractions, the estimator the packages method books its volume with)."""
    t = retention.totals()
    assert t["volume_caught"] == pytest.approx(t["volume_deposited"] + t["volume_lost_off_scene"]
                                               + t["volume_unresolved"], rel=1e-9)
    assert retention.snow_volume() == pytest.approx(t["volume_deposited"], rel=0.01)
    assert t["slope_excess_m"] < 1e-3 * retention.phi_static.voxel_size


@pytest.mark.parametrize(("dx", "depth", "n"), [(0.03, 0.3, 3), (0.0625, 0.15, 12)])
def test10_frame_i_of_n_holds_i_over_n(dx: float, depth: float, n: int) -> None:
    """Issue 12: frame i of n holds i/n of the final depth (open ground: i/n of the snowfall,
    to 2 % on the 30 mm grid). The second case's first frame is a fifth of a 62.5 mm voxel:
    phi_dynamic took the floor's distance inside the solid under such a layer, and it showed
    64 % of its share (a TD review's demo); its buildup must be as linear as the first's. (Its
    final depth is the coarse grid's own, a few per cent under the snowfall, frame or not.)"""
    points, triangles = board_scene()
    s = _native.ExposureSettings()
    s.voxel_size_m, s.snowfall_depth_m, s.temperature_c, s.frame_count = dx, depth, T, n
    snow = _native.ExposureSnow(s, np.ascontiguousarray(points), np.ascontiguousarray(triangles, np.int32),
                                np.ones(len(triangles), np.uint8))
    depths, volumes = [], []
    for _ in range(n):
        snow.simulate_frame()
        depths.append(float(np.nanmean(depths_over(snow, (1.0, -1.5), (1.8, 1.5), -0.5, 0.5, 2 * dx))))
        volumes.append(snow.snow_volume())
    for i, d in enumerate(depths, start=1):
        assert d == pytest.approx(depths[-1] * i / n, rel=0.02), f"frame {i}"
    if dx == 0.03:
        assert depths[-1] == pytest.approx(depth, rel=0.02)
    assert volumes[0] == pytest.approx(volumes[-1] / n, rel=0.02)


def test11_receive_false_keeps_none_and_blocks() -> None:
    """snowpipe:receive = false keeps no snow but still blocks it, as the packages method has it:
    a non-receiving board stays bare and the ground under it sheltered; its snow goes where it
    can slide to (here: over its edges, no downhill on its level top is reported unresolved)."""
    dx = 0.03
    points, triangles = board_scene()
    receive = np.ones(len(triangles), np.uint8)
    receive[12:] = 0  # everything but the ground box
    snow = exposure_snow(points, triangles, voxel_size=dx, depth=0.2, receive=receive)
    top = depths_over(snow, (-0.15, -0.6), (0.15, 0.6), 0.42, 1.0, dx)
    assert np.nanmax(top) < 0.1 * dx
    under = depths_over(snow, (-0.1, -0.6), (0.1, 0.6), -0.5, 0.3, dx)
    assert np.nanmax(under) < 0.1 * dx
    assert snow.totals()["volume_unresolved"] > 0.0


def _sim_cli(out: Path, *extra: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "snowpipe", "sim", str(DEMO), "--out", str(out), "-q",
                           "--set", "snow.method=exposure", "--set", "grid.resolution=48",
                           "--set", "shot.frames=[1,2]", *extra], capture_output=True, text=True)


def test12_one_and_two_threads_give_identical_bytes(tmp_path: Path) -> None:
    """Issue 12: 1 and 2 threads give identical bytes (the published VDBs; every native loop sums
    in a fixed order)."""
    for threads in ("1", "2"):
        proc = _sim_cli(tmp_path / threads, "--threads", threads)
        assert proc.returncode == 0, proc.stderr
    for name in ("snow.0001.vdb", "snow.0002.vdb"):
        assert (tmp_path / "1" / "vdb" / name).read_bytes() == (tmp_path / "2" / "vdb" / name).read_bytes()


@pytest.mark.parametrize("spread", ["-1", "45.5", "90", "true"])
def test13_bad_spread_is_exit_2(spread: str, tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    """Issue 12: snow.spread_deg out of range gets exit 2, with one line naming the key."""
    code = main(["sim", str(DEMO), "--out", str(tmp_path / "o"), "--set", "snow.method=exposure",
                 "--set", f"snow.spread_deg={spread}"])
    assert code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "snow.spread_deg" in err[0] and "[0, 45]" in err[0]
    assert not (tmp_path / "o" / "shot_snow.usda").exists()


def test14_fluid_wind_is_refused_with_a_hint(tmp_path: Path) -> None:
    """Issue 12: the exposure method refuses wind.mode = "fluid" (exit 2) and suggests "constant"."""
    proc = _sim_cli(tmp_path / "o", "--set", "wind.mode=fluid")
    assert proc.returncode == 2
    assert "wind.mode = 'constant'" in proc.stderr and len(proc.stderr.strip().splitlines()) == 1


def test15_preview_publishes_like_a_full_run(tmp_path: Path) -> None:
    """Issue 12: `snowpipe run ... --preview` publishes exactly as the full method does: the
    `snow` and `surface` grids, /Snow/Mesh through value clips, stats.json with `method` and the
    packages method's volume keys; validate passes. `--preview` with `--set snow.method` is a
    usage error (exit 2)."""
    from pxr import Usd, UsdGeom

    out = tmp_path / "preview"
    small = ["--set", "grid.resolution=48", "--set", "shot.frames=[1,2]", "-q"]
    assert main(["run", str(DEMO), "--preview", "--no-render", "--out", str(out), *small]) == 0
    assert main(["validate", str(out)]) == 0
    stats = json.loads((out / "stats.json").read_text())
    assert stats["method"] == "exposure"
    frame = stats["frames"][-1]
    assert set(frame["volume_m3"]) == {"emitted", "deposited", "in_flight", "lost", "lost_unresolved", "measured", "slid"}
    assert frame["exposure"]["rays"] > 0 and "packages" not in frame
    assert {"exposure", "level_set", "publish"} <= set(frame["wall_time_s"])
    assert _native.vdb_grid_names(str(out / "vdb" / "snow.0002.vdb")) == ["snow", "surface"]
    stage = Usd.Stage.Open(str(out / "shot_snow.usda"))
    assert len(UsdGeom.Mesh(stage.GetPrimAtPath("/Snow/Mesh")).GetPointsAttr().Get(2)) > 0
    with pytest.raises(SystemExit) as usage:
        main(["run", str(DEMO), "--preview", "--set", "snow.method=packages", "--out", str(out)])
    assert usage.value.code == 2


def test16_preview_has_its_own_default_folder() -> None:
    """A preview never takes the place of a full simulation: its default output folder is
    out/<shot name>-preview; the keys default to the packages method and a 10 degree cone."""
    from snowpipe.config import load_shot

    full = load_shot(DEMO)
    assert (full.snow.method, full.snow.spread_deg) == ("packages", 10.0)
    assert full.default_out_dir() == Path("out") / "demo"
    assert load_shot(DEMO, ["snow.method=exposure"]).default_out_dir() == Path("out") / "demo-preview"


def test17_render_and_sim_take_preview_too(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                          capsys: pytest.CaptureFixture) -> None:
    """After `run --preview`, `render SHOT --preview` looks in out/<shot>-preview, where the
    preview is (without it render looked in out/<shot> and said to run the sim); an error
    about the preview's override names --preview, which the user typed."""
    monkeypatch.chdir(tmp_path)
    assert main(["render", str(DEMO), "--preview", "-q"]) == 2
    assert "out/demo-preview: no published output folder" in capsys.readouterr().err
    fig12 = REPO / "shots" / "fig12_buildings"
    assert main(["sim", str(fig12), "--preview", "-q"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("snowpipe: error: --preview: snow.method = 'exposure' with wind.mode = 'fluid'"), err
    assert not (tmp_path / "out").exists()
