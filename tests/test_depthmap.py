"""snowpipe.publish.depthmap: top-view snow depth maps (paper Fig. 12) and their PNG.

The layout and the difference of the two level sets are checked on analytic height fields; the
flat-ground depth on a real (small) simulation in still air, where the buildup is exactly the
snowfall depth (paper section 3: every package lands straight below its emission point).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pytest

from conftest import box_mesh, make_simulation

from snowpipe.publish import depthmap


class _Heights:
    """A stand-in level set whose top surface is ``z = f(x, y)`` (NaN outside ``inside``)."""

    voxel_size = 0.01

    def __init__(self, f, inside=lambda x, y: np.ones_like(x, bool), floating=None):
        # ``floating``: (bottom, top) of a slab hanging over every column, e.g. a cornice.
        self.f, self.inside, self.floating = f, inside, floating

    def top_heights(self, xy, z_low, z_high):
        x, y = xy[:, 0], xy[:, 1]
        z = np.clip(self.f(x, y), z_low, z_high) if self.floating is None else np.full(len(x), self.floating[1])
        return np.where(self.inside(x, y), z, np.nan)

    def sample(self, points):
        """phi of the height field (the vertical distance, a bound of the true one), united
        with the floating slab's."""
        x, y, z = points[:, 0], points[:, 1], points[:, 2]
        phi = z - self.f(x, y)
        if self.floating is not None:
            bottom, top = self.floating
            phi = np.minimum(phi, np.abs(z - 0.5 * (bottom + top)) - 0.5 * (top - bottom))
        return np.where(self.inside(x, y), phi, 1.0)


@dataclass
class _Sim:
    phi_dynamic: _Heights
    phi_static: _Heights


@dataclass
class _Geometry:
    lo: tuple
    hi: tuple

    def bounds(self):
        return np.asarray(self.lo, float), np.asarray(self.hi, float)


def test01_layout_rows_are_y_down_columns_x_right():
    geo = _Geometry((-2.0, -1.0, 0.0), (2.0, 1.0, 1.0))
    ground = _Heights(lambda x, y: 0.1 * np.ones_like(x))
    snow = _Heights(lambda x, y: 0.1 + 0.01 * (x + 2.0) + 0.1 * (y + 1.0))
    d = depthmap.depth_map(_Sim(snow, ground), geo, resolution=40)
    x, y = depthmap.map_axes(geo, 40)
    assert d.shape == (20, 40) == (len(y), len(x))
    assert np.all(np.diff(x) > 0) and np.all(np.diff(y) < 0)
    assert np.isclose(x[0], -2.0 + 0.05) and np.isclose(y[0], 1.0 - 0.05)
    xx, yy = np.meshgrid(x, y)
    assert np.allclose(d, 0.01 * (xx + 2.0) + 0.1 * (yy + 1.0))
    assert d[0, -1] > d[-1, 0]  # top right (max x, max y) is the deepest corner


def test02_no_solid_is_nan_and_noise_is_clipped():
    geo = _Geometry((0.0, 0.0, 0.0), (1.0, 1.0, 0.5))
    ground = _Heights(lambda x, y: np.zeros_like(x), inside=lambda x, y: x < 0.5)
    snow = _Heights(lambda x, y: -0.001 * np.ones_like(x), inside=lambda x, y: x < 0.5)
    d = depthmap.depth_map(_Sim(snow, ground), geo, resolution=10)
    assert np.all(np.isnan(d[:, 5:])) and np.all(d[:, :5] == 0.0)


def test02b_snow_hanging_over_a_column_is_not_its_depth():
    """A cornice (a roof's snow bulging past its wall) over the ground beside the wall is the
    column's highest snow, but not snow on its ground: the depth is the 0.2 m on the ground,
    not the 1.3 m to the cornice's top (in fig12_buildings a few such columns set depth_m.max
    and the map's scale to twice the drifts')."""
    geo = _Geometry((0.0, 0.0, 0.0), (1.0, 1.0, 0.5))
    ground = _Heights(lambda x, y: np.zeros_like(x))
    snow = _Heights(lambda x, y: 0.2 + np.zeros_like(x), floating=(1.0, 1.3))
    d = depthmap.depth_map(_Sim(snow, ground), geo, resolution=10)
    assert np.allclose(d, 0.2)


def test03_png_has_the_map_and_a_scale_bar(tmp_path):
    oiio = pytest.importorskip("OpenImageIO")
    d = np.tile(np.linspace(0.0, 0.4, 300), (200, 1))
    d[:10, :10] = np.nan
    path = depthmap.write_depth_png(d, depthmap.depth_png_path(tmp_path, 7))
    assert path == tmp_path / "depth" / "depth.0007.png" and path.exists()
    assert not [p for p in path.parent.iterdir() if p.name.startswith(".")]  # no temp file left
    buf = oiio.ImageBuf(str(path))
    spec = buf.spec()
    assert spec.width == 300 and spec.height > 200 and spec.nchannels == 3
    assert spec.format == oiio.UINT8
    assert "0.4" in spec.getattribute("ImageDescription")
    px = buf.get_pixels(oiio.UINT8)
    assert px[100, 299].min() == 255  # deepest: white
    assert px[100, 0].max() < 60  # bare ground: dark
    assert tuple(px[0, 0]) == tuple(int(round(c * 255)) for c in depthmap.NO_DATA_RGB)
    # the scale bar runs from the ramp's bottom to its top
    bar = px[200 + 8]
    assert bar[0].max() < 60 and bar[-1].min() > 240


@pytest.mark.parametrize("wind, frames", [((0.0, 0.0, 0.0), 1), ((2.0, 0.0, 0.0), 3)])
def test04_flat_ground_gets_the_snowfall_depth_in_still_air_and_in_wind(wind, frames):
    """A closed 4 x 4 x 0.2 m slab, top at z = 0; its edges shed snow (angle of repose), so only
    the core is compared (within 15%). In a 2 m/s constant wind the emission patch is shifted
    upwind by the drift over the fall height (place_patch), so the core gets the same depth."""
    lo, hi = (-2.0, -2.0, -0.2), (2.0, 2.0, 0.0)
    points, triangles = box_mesh(lo, hi)
    sim = make_simulation(points, triangles, voxel_size=4.0 / 64, radius=0.1, depth=0.15, frames=frames,
                          wind=wind)
    for _ in range(frames):
        sim.simulate_frame()
    geo = _Geometry(tuple(lo), tuple(hi))
    d = depthmap.depth_map(sim, geo, resolution=64)
    x, y = depthmap.map_axes(geo, 64)
    core = d[np.ix_(np.abs(y) < 0.6, np.abs(x) < 0.6)]
    assert np.all(np.isfinite(core))
    assert abs(core.mean() - 0.15) < 0.15 * 0.15, core.mean()
    # The shot keeps the bare-scene heights across frames; the map must not change for it.
    kept = depthmap.depth_map(sim, geo, resolution=64, ground=depthmap.ground_heights(sim, geo, 64))
    np.testing.assert_array_equal(kept, d)


def test05_open_ground_is_the_flat_lowest_level_of_the_bare_scene():
    """A 4 x 4 m ground at z = 0.1 with a 1 m box in the middle: the box top and the cells
    beside its walls are not open ground, everything else is (a 4-neighbour level test). A lone sphere (no ground:
    its lowest tops are its steep rim) has none."""
    geo = _Geometry((-2.0, -2.0, 0.0), (2.0, 2.0, 1.1))
    box = lambda x, y: (np.abs(x) < 0.5) & (np.abs(y) < 0.5)  # noqa: E731
    ground = depthmap.depth_map(_Sim(_Heights(lambda x, y: np.where(box(x, y), 1.1, 0.1)),
                                     _Heights(lambda x, y: np.zeros_like(x))), geo, resolution=40)
    cell = depthmap.map_cell(geo, 40)
    assert cell == pytest.approx(0.1)
    mask = depthmap.open_ground(ground, cell)
    x, y = depthmap.map_axes(geo, 40)
    xx, yy = np.meshgrid(x, y)
    assert not mask[box(xx, yy)].any()
    beside = (((np.abs(xx) < 0.6) & (np.abs(yy) < 0.5)) | ((np.abs(xx) < 0.5) & (np.abs(yy) < 0.6))) & ~box(xx, yy)
    assert beside.sum() == 4 * 10 and not mask[beside].any(), "cells next to a wall are not level"
    assert mask[~((np.abs(xx) < 0.6) & (np.abs(yy) < 0.6))].all()
    r2 = xx ** 2 + yy ** 2
    sphere = np.where(r2 < 1.0, np.sqrt(np.maximum(1.0 - r2, 0.0)), np.nan)
    assert not depthmap.open_ground(sphere, cell).any()
    depth = np.where(mask, 0.3, 0.05)
    stats = depthmap.depth_stats(depth, mask)
    assert stats["open_ground_mean"] == pytest.approx(0.3) and stats["max"] == pytest.approx(0.3)
    assert depthmap.depth_stats(depth, np.zeros_like(mask))["open_ground_mean"] is None


def test06_depth_exr_holds_metres_and_the_footprint(tmp_path):
    oiio = pytest.importorskip("OpenImageIO")
    geo = _Geometry((-2.0, -1.0, 0.0), (2.0, 1.0, 1.0))
    d = np.tile(np.linspace(0.0, 0.4, 40), (20, 1))
    d[0, 0] = np.nan
    path = depthmap.write_depth_exr(d, depthmap.depth_exr_path(tmp_path, 3), geo, 3)
    assert path == tmp_path / "depth" / "depth.0003.exr"
    buf = oiio.ImageBuf(str(path))
    assert buf.spec().channelnames == ("depth",) and buf.spec().format == oiio.FLOAT
    assert buf.spec().getattribute("snowpipe:footprint_m") == "-2 -1 2 1"
    back = buf.get_pixels(oiio.FLOAT)[..., 0]
    assert np.isnan(back[0, 0]) and np.allclose(back[1:], d[1:].astype(np.float32))
