"""Wind-driven drifts around the Fig. 12 buildings (paper 4, 4.2, Fig. 12) against a calm control.

Field observations of snow around a cube in wind (Beyers, Sundsbo & Harms 2004; Tominaga et al.
2011) show the deepest drift windward (deposits under the horseshoe vortex), erosion beside the
cube and a deposit in its lee. Much of that is *redistribution*: saltating snow eroded where the
surface shear is high and dropped where it is low. The paper's method has no erosion: packages
fall through the (steady, mean) wind and stay where they land. What it does reproduce, and
what these tests check:

* the windward wall intercepts the horizontal snow flux (concentration x wind x wall height);
  those packages cannot rest on a vertical face and slide to its base, so the ground just
  upwind of each building is clearly deeper than the far field and than the calm control;
* the lee is not shadowed: the wake is slow, so packages that cross the roof line fall nearly
  straight into it, and the lee gets at least the far-field depth. A uniform 1 m/s wind, which
  has no wake, leaves the same band at a third to a half of the far field. So the fluid clearly
  changes the lee, in the direction of the observed lee deposit;
* in calm air (the control) the two sides of each building get the same snow.

(Flat open ground in a constant wind keeps the asked depth: test_depthmap.py::test04.)

Not reproduced: the lee differs from the far field by less than the noise, and from the calm
control not at all. Measured at level set 128 / fluid 64 over three seeds, lee/far was 1.0-1.2
in both; the excess is roof snow that slides off in calm air too. The side erosion is missing
as well. That follows from the method. Packages move with u + v_fall, which is divergence-free
like the steady wind u, so the flake concentration is constant along their paths. Open ground
therefore gets the far-field flux wherever the path traced back from it reaches the sky, and
none where it hits a building (a shadow). A slow wake sends those paths straight up. The lee
can then only gain at the lee wall, from snow that reverse flow blows against it; our reverse
flow is about 0.1 U. Vorticity confinement (wind.vorticity_confinement = 1) raises it to about
0.5 U, close to wind-tunnel cubes, but moved only the tall building's lee (to 1.4x far; the
others stayed at 1.0-1.1x). A lee drift needs turbulent dispersion or saltation, neither of
which is in the model.

Reduced size for a 2-core machine: level set 96, fluid 48, 6 frames, same geometry and snowfall
(the lee of the 64 / 32 grid is shadowed by a too-weak wake, so that size does not stand in for
the shot). Thresholds sit below the smallest ratio seen over three seeds at this size; the
seed-to-seed spread of one building's band is about 10%.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from snowpipe import snowmodel
from snowpipe.publish import depthmap
from snowpipe.config import load_shot
from snowpipe.ingest import load_scene

SHOTS = Path(__file__).resolve().parents[1] / "shots"
REDUCED = {"grid.resolution": 96, "wind.fluid_resolution": 48, "shot.frames": (1, 6)}
#: Building centres along y (all at x = -2, 1.5 m square, x from -2.75 to -1.25) and heights.
BUILDINGS = {"low": (-3.0, 1.0), "tall": (0.0, 2.0), "mid": (3.0, 1.5)}
X_WINDWARD_WALL, X_LEE_WALL = -2.75, -1.25


def _run(shot: str, **overrides):
    cfg = load_shot(SHOTS / shot).replace(**REDUCED, **overrides)
    snowmodel.set_threads(2)
    geometry = load_scene(cfg.scene_path)
    sim = snowmodel.build_simulation(cfg, geometry)
    for _ in range(cfg.shot.frames[1] - cfg.shot.frames[0] + 1):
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


@pytest.fixture(scope="module")
def uniform_wind():
    """The windy shot with the fluid replaced by its own 1 m/s boundary wind everywhere."""
    return _run("fig12_buildings", **{"wind.mode": "constant"})


def _band(m, x0, x1, yc, half=0.6):
    d, x, y = m
    return float(np.nanmean(d[np.ix_(np.abs(y - yc) <= half, (x >= x0) & (x <= x1))]))


def _windward(m, yc):  # 0.1-0.5 m in front of the windward wall
    return _band(m, X_WINDWARD_WALL - 0.5, X_WINDWARD_WALL - 0.1, yc)


def _lee(m, yc):  # 0.1-1.0 m behind the lee wall
    return _band(m, X_LEE_WALL + 0.1, X_LEE_WALL + 1.0, yc)


def _far(m, yc):  # 3.2-5.2 m behind the lee wall, before the plane's edge
    return _band(m, 2.0, 4.0, yc)


def _summed(band, m):
    return sum(band(m, yc) for yc, _ in BUILDINGS.values())


@pytest.mark.parametrize("name", list(BUILDINGS))
def test01_windward_band_is_deeper_than_the_far_field(windy, name):
    """Intercepted flux slides down the windward wall (module doc): seen 1.34-2.15x far."""
    yc, _ = BUILDINGS[name]
    assert _windward(windy, yc) > 1.25 * _far(windy, yc), (_windward(windy, yc), _far(windy, yc))


def test02_windward_band_is_deeper_than_in_calm_air(windy, calm):
    """Summed over the buildings, the windward band is deeper than in calm air by more than twice
    the ratio's noise: one building's band varies by about 10% from seed to seed (module doc), a
    sum of three by about 6%, and a ratio of two such sums by about 8%, so windy > 1.16x calm.
    (Seen 1.18-1.23x over seeds 1-3; 1.22-1.27x before deposits rose straight up, when steep
    drift faces also grew outward into the air.)"""
    ww_windy, ww_calm = _summed(_windward, windy), _summed(_windward, calm)
    assert ww_windy > 1.16 * ww_calm, (ww_windy, ww_calm)


@pytest.mark.parametrize("name", list(BUILDINGS))
def test03_the_wake_fills_the_lee_a_uniform_wind_shadows(windy, uniform_wind, name):
    """A uniform wind carries every package a fall height downwind, so the lee within about one
    building height gets only what clears the roof line (seen 0.31-0.60x far). In the fluid the
    wake is slow and packages crossing the roof line drop into it (seen 1.01-1.15x far)."""
    yc, _ = BUILDINGS[name]
    assert _lee(windy, yc) > 0.85 * _far(windy, yc), (_lee(windy, yc), _far(windy, yc))
    assert _lee(uniform_wind, yc) < 0.7 * _far(uniform_wind, yc), (_lee(uniform_wind, yc), _far(uniform_wind, yc))


@pytest.mark.parametrize("name", list(BUILDINGS))
def test04_windward_is_deeper_than_lee(windy, name):
    """The field's deepest drift is windward; the model agrees (seen 1.23-2.06x)."""
    yc, _ = BUILDINGS[name]
    assert _windward(windy, yc) > 1.15 * _lee(windy, yc), (_windward(windy, yc), _lee(windy, yc))


def test05_calm_control_is_symmetric(calm):
    """With no wind nothing tells the two sides of a building apart: the ground just in front
    of and just behind each building gets the same snow. One building's bands hold only a few
    dozen packages, so the sides are compared summed over all three buildings (noise shrinks
    as 1/sqrt(packages))."""
    front = _summed(_windward, calm)
    back = sum(_band(calm, X_LEE_WALL + 0.1, X_LEE_WALL + 0.5, yc) for yc, _ in BUILDINGS.values())
    assert abs(front - back) < 0.2 * max(front, back), (front, back)
