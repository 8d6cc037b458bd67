"""render.colormap: the top-view map PNGs with a labelled scale bar that render/ and snowpipe/ share.

The diverging map is checked against ColorBrewer RdBu's published end and centre colours, for
symmetry about zero, and for a scale bar whose labels are really drawn.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import OpenImageIO as oiio
import pytest

from render import colormap


def _hex(code: str) -> tuple[int, int, int]:
    return tuple(int(code[i:i + 2], 16) for i in (0, 2, 4))  # type: ignore[return-value]


def test01_diverging_ramp_ends_and_centre_are_colorbrewer_rdbu() -> None:
    rgb = colormap.apply_ramp(np.array([[-0.05, 0.0, 0.05]]), -0.05, 0.05, colormap.DIVERGING_RAMP)
    assert tuple(rgb[0, 0]) == _hex("67001f")  # darkest red: less snow
    assert tuple(rgb[0, 1]) == _hex("f7f7f7")  # no change
    assert tuple(rgb[0, 2]) == _hex("053061")  # darkest blue: more snow


def test02_equal_changes_either_way_get_mirrored_colours() -> None:
    values = np.linspace(0.0, 0.05, 11)
    more = colormap.apply_ramp(values[None, :], -0.05, 0.05, colormap.DIVERGING_RAMP)[0]
    less = colormap.apply_ramp(-values[None, :], -0.05, 0.05, colormap.DIVERGING_RAMP)[0]
    # RdBu is built symmetric in lightness: the red and blue sides get equally far from white.
    assert np.all(np.diff(more.astype(int).sum(axis=1)) < 0) and np.all(np.diff(less.astype(int).sum(axis=1)) < 0)
    assert np.abs(more.astype(int).sum(axis=1) - less.astype(int).sum(axis=1)).max() < 80
    nan = colormap.apply_ramp(np.array([[np.nan]]), -1.0, 1.0, colormap.DIVERGING_RAMP)
    assert tuple(nan[0, 0]) == tuple(round(c * 255) for c in colormap.NO_DATA_RGB)


@pytest.mark.parametrize("value, nice", [(0.0, 1e-3), (0.013, 0.015), (0.2, 0.2), (0.21, 0.25), (0.3166, 0.4),
                                         (3.1, 4.0), (8.5, 10.0)])
def test03_nice_limit_rounds_up_to_a_round_step(value: float, nice: float) -> None:
    assert colormap.nice_limit(value) == pytest.approx(nice)


def test04_depth_change_png_has_the_map_a_title_and_a_labelled_scale_bar(tmp_path: Path) -> None:
    change = np.zeros((40, 64))
    change[:, :32] = -0.025
    change[:, 32:] = 0.01
    change[5, 5] = -0.03
    change[0, 0] = np.nan
    path = colormap.write_depth_change_png(change, tmp_path / "change.png", title="B - A")
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]  # no temp file left
    buf = oiio.ImageBuf(str(path))
    spec = buf.spec()
    assert spec.getattribute("snowpipe:limit_m") == "0.03"  # max |change|, already a round step
    assert "-0.03 to +0.03 m" in spec.getattribute("ImageDescription")
    px = buf.get_pixels(oiio.UINT8)
    rep = colormap.MIN_WIDTH // 64  # narrow maps are scaled up to MIN_WIDTH
    assert spec.width == colormap.MIN_WIDTH
    top = colormap.TITLE_BAND
    assert (px[:top] < 128).any(), "the title is drawn"
    left, right = px[top + 20 * rep, 10 * rep].astype(int), px[top + 20 * rep, 50 * rep].astype(int)
    assert left[0] > left[2] and right[2] > right[0], "less snow is red, more snow is blue"
    assert tuple(px[top, 0]) == tuple(round(c * 255) for c in colormap.NO_DATA_RGB)
    bar_top = top + 40 * rep
    bar = px[bar_top + colormap.BAR_PAD + colormap.BAR_HEIGHT // 2]
    assert tuple(bar[0]) == _hex("67001f") and tuple(bar[-1]) == _hex("053061")
    labels = px[bar_top + colormap.BAR_PAD + colormap.BAR_HEIGHT + colormap.TICK_HEIGHT:]
    dark = labels.min(axis=2) < 100
    third = spec.width // 3
    assert dark[:, :third].any() and dark[:, third:2 * third].any() and dark[:, 2 * third:].any(), \
        "labels at -limit, 0 and +limit"


def test05_a_given_limit_is_kept_and_must_be_positive(tmp_path: Path) -> None:
    path = colormap.write_depth_change_png(np.full((8, 8), 0.5), tmp_path / "c.png", limit_m=0.1)
    assert oiio.ImageBuf(str(path)).spec().getattribute("snowpipe:limit_m") == "0.1"
    with pytest.raises(ValueError):
        colormap.write_depth_change_png(np.zeros((8, 8)), tmp_path / "d.png", limit_m=0.0)
    with pytest.raises(ValueError):
        colormap.write_depth_change_png(np.zeros(8), tmp_path / "e.png")
