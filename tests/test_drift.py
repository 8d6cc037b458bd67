"""Wind-driven drifts around the Fig. 12 buildings (paper 4, 4.2, Fig. 12) against a calm control.

Field observations of snow around a cube in wind (Beyers, Sundsbo & Harms 2004; Tominaga et al.
2011) show the deepest drift windward (deposits under the horseshoe vortex), erosion beside the
cube and a deposit in its lee. Much of that is *redistribution*: saltating snow eroded where the
surface shear is high and dropped where it is low. The paper's method has no erosion: packages
fall through the (steady, mean) wind and stay where they land. What it does reproduce, and
what these tests check, is the shelter/interception part:

* the windward wall intercepts the horizontal snow flux (concentration x wind x wall height);
  those packages cannot rest on a vertical face and slide to its base, so the ground right at
  the windward wall is deeper than the ground just upwind of it;
* the near lee is NOT measurably shadowed in the fluid wind: the mean wake is slow, so flakes
  fall nearly straight into it and the lee gets about the far-field depth (a constant 1 m/s wind
  does shadow it, since nothing slows the drift there). test01 pins that down as what the model
  does, not as field physics;
* in calm air (the control) the two sides of each building get the same snow.

Not reproduced: the lee deposit and the side erosion of the field data (both need erosion and
saltation, not in the model). Known defect seen here: the emission patch is placed with the wind
sampled at the scene's bounding-box centre (native/simulation.cpp place_patch), which for this
scene lies in the tall building's wake, so the patch is barely shifted upwind and the upwind
~1.5 m of the plane is starved; the tests avoid that strip.

Reduced size for a 2-core machine: level set 64, fluid 32, 4 frames, same geometry.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from conftest import box_mesh, make_simulation

from snowpipe import depthmap, simulate
from snowpipe.config import load_shot
from snowpipe.ingest import load_scene

SHOTS = Path(__file__).resolve().parents[1] / "shots"
REDUCED = {"grid.resolution": 64, "wind.fluid_resolution": 32, "shot.frames": (1, 4)}
#: Building centres along y (all at x = -2, 1.5 m square, x from -2.75 to -1.25) and heights.
BUILDINGS = {"low": (-3.0, 1.0), "tall": (0.0, 2.0), "mid": (3.0, 1.5)}
X_WINDWARD_WALL, X_LEE_WALL = -2.75, -1.25


def _run(shot: str):
    cfg = load_shot(SHOTS / shot).replace(**REDUCED)
    simulate.set_threads(2)
    geometry = load_scene(cfg.scene_path)
    sim = simulate.build_simulation(cfg, geometry)
    for _ in range(4):
        sim.simulate_frame()
    d = depthmap.depth_map(sim, geometry, 100)
    x, y = depthmap.map_axes(geometry, 100)
    return d, x, y


@pytest.fixture(scope="module")
def windy():
    return _run("fig12_buildings")


@pytest.fixture(scope="module")
def calm():
    return _run("fig12_buildings_calm")


def _band(m, x0, x1, yc, half=0.6):
    d, x, y = m
    return float(np.nanmean(d[np.ix_(np.abs(y - yc) <= half, (x >= x0) & (x <= x1))]))


def _windward(m, yc):  # 0.1-0.5 m in front of the windward wall
    return _band(m, X_WINDWARD_WALL - 0.5, X_WINDWARD_WALL - 0.1, yc)


def _upwind(m, yc):  # 0.5-0.9 m in front of it
    return _band(m, X_WINDWARD_WALL - 0.9, X_WINDWARD_WALL - 0.5, yc)


def _lee(m, yc):  # 0.1-1.0 m behind the lee wall
    return _band(m, X_LEE_WALL + 0.1, X_LEE_WALL + 1.0, yc)


def _far(m, yc):  # 3.2-5.2 m behind the lee wall, before the plane's edge
    return _band(m, 2.0, 4.0, yc)


@pytest.mark.parametrize("name", list(BUILDINGS))
def test01_lee_is_never_deeper_than_the_far_field(windy, calm, name):
    """Behind a building the packages fall through the slow wake: the model (paper 4.2, no
    saltation or erosion, see the module doc) can shelter the lee but never build the deep lee
    drift seen in the field, so the lee is at most the far-field depth (plus noise)."""
    yc, _ = BUILDINGS[name]
    lee, far = _lee(windy, yc), _far(windy, yc)
    assert lee < 1.15 * far, (lee, far)


@pytest.mark.parametrize("name", ["tall", "mid"])
def test02_windward_wall_base_collects_intercepted_snow(windy, calm, name):
    yc, _ = BUILDINGS[name]
    ww, up, lee = _windward(windy, yc), _upwind(windy, yc), _lee(windy, yc)
    assert ww > 1.3 * up, (ww, up)
    assert ww > lee, (ww, lee)  # the physics' direction: windward deeper than lee


def test03_calm_control_is_symmetric(calm):
    """With no wind nothing tells the two sides of a building apart: the ground just in front
    of and just behind each building gets the same snow. One building's bands hold only a few
    dozen packages, so the sides are compared summed over all three buildings (noise shrinks
    as 1/sqrt(packages))."""
    front = sum(_windward(calm, yc) for yc, _ in BUILDINGS.values())
    back = sum(_band(calm, X_LEE_WALL + 0.1, X_LEE_WALL + 0.5, yc) for yc, _ in BUILDINGS.values())
    assert abs(front - back) < 0.2 * max(front, back), (front, back)


def test04_flat_ground_in_a_constant_wind_keeps_the_snowfall_depth():
    """2 m/s constant wind over a 4 x 4 m slab: the emission patch is shifted upwind by the
    drift (place_patch), so the core still gets snowfall_depth_m (within 15%)."""

    lo, hi = (-2.0, -2.0, -0.2), (2.0, 2.0, 0.0)
    points, triangles = box_mesh(lo, hi)
    sim = make_simulation(points, triangles, voxel_size=4.0 / 64, radius=0.1, depth=0.15, frames=3,
                          wind=(2.0, 0, 0))
    for _ in range(3):
        sim.simulate_frame()

    class _G:
        def bounds(self):
            return lo, hi

    d = depthmap.depth_map(sim, _G(), 64)
    x, y = depthmap.map_axes(_G(), 64)
    core = d[np.ix_(np.abs(y) < 0.6, np.abs(x) < 0.6)]
    assert np.all(np.isfinite(core))
    assert abs(core.mean() - 0.15) < 0.15 * 0.15, core.mean()
