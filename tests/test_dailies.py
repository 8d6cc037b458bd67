"""Dailies page tests: real media, and a real headless Chromium loading the page."""
from __future__ import annotations

import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from headless import Chromium, chromium_binary, page_links
from render.dailies import depth_plot_svg, volume_plot_svg, write_dailies
from render.pipeline import render_shot
from render.settings import RenderSettings
from published_fixture import publish_fixture

REPO = Path(__file__).resolve().parents[1]
SETTINGS = RenderSettings(resolution=(32, 32), spp=2, turntable_frames=3)
META = {"snowpipe:shot": "dailies_box", "snowpipe:temperature_c": -3.0, "snowpipe:package_radius_m": 0.04}


@pytest.fixture(scope="module")
def shots(tmp_path_factory: pytest.TempPathFactory) -> list[Path]:
    root = tmp_path_factory.mktemp("dailies")
    whole = publish_fixture(root / "whole")
    render_shot(whole, SETTINGS, META)
    # A farm-style shot: rendered in chunks, so only dailies can make its movies.
    chunked = publish_fixture(root / "chunked", up_axis="Z", meters_per_unit=0.01, depth=False)
    render_shot(chunked, SETTINGS, META, frames=(1, 1))
    render_shot(chunked, SETTINGS, META, frames=(2, 3))
    return [whole, chunked]


def test01_volume_plot_is_an_svg_polyline() -> None:
    svg = volume_plot_svg([{"frame": f, "volume_m3": {"deposited": f * 0.1, "measured": f * 0.09}} for f in (1, 2, 3)])
    assert svg.startswith("<svg") and svg.count("<polyline") == 2
    assert volume_plot_svg([]) == ""


def test02_depth_plot_follows_the_open_ground_depth() -> None:
    frames = [{"frame": f, "depth_m": {"open_ground_mean": 0.05 * f}} for f in (1, 2, 3)]
    frames.append({"frame": 4, "depth_m": {"open_ground_mean": None}})  # no open ground: no point
    svg = depth_plot_svg([("open ground", "#000", frames)])
    points = re.search(r'points="([^"]+)"', svg).group(1).split()
    assert len(points) == 3
    heights = [float(p.split(",")[1]) for p in points]
    assert heights[0] > heights[1] > heights[2], "deeper snow is drawn higher"
    assert "max 0.15" in svg
    assert depth_plot_svg([("x", "#000", [{"frame": 1}])]) == ""


def test03_page_is_self_contained(shots: list[Path], tmp_path: Path) -> None:
    dest = tmp_path / "page"
    index = write_dailies(shots, dest)
    html = index.read_text()
    links = page_links(html)
    assert links, "the page links its media"
    for link in links:
        assert not re.match(r"^[a-z]+:|^/", link), f"{link} is not a relative link"
        assert (dest / link).is_file(), f"{link} does not resolve inside {dest}"
    assert html.count('class="card"') == 2
    for shot in ("whole", "chunked"):
        for name in ("turntable.mp4", "buildup.mp4", "contact_sheet.png"):
            assert f"{shot}/{name}" in links
    assert "whole/depth.png" in links and "chunked/depth.png" not in links
    for key in ("temperature", "r_wp", "sim time", "render time", "packages emitted"):
        assert f"<td>{key}</td>" in html
    assert html.count("<figcaption>mean snow depth on open ground against frame") == 2, "a depth plot on each card"
    assert 'class="turntable" controls loop' in html and 'class="buildup" controls muted' in html
    # The copies are the folder's own: removing the sources must not break the page.
    assert all((dest / link).stat().st_size > 0 for link in links)


def test04_page_loads_in_headless_chromium_from_a_copied_folder(shots: list[Path], tmp_path: Path) -> None:
    """Every image loads and every movie can play (readyState >= 2, HAVE_CURRENT_DATA) in a
    real headless Chromium, from a copy of the folder whose original is gone."""
    browser = chromium_binary()
    if browser is None:
        pytest.skip("chromium not installed (the install script apt-gets it)")
    index = write_dailies(shots, tmp_path / "page")
    copied = tmp_path / "elsewhere" / "copied"
    shutil.copytree(index.parent, copied)
    shutil.rmtree(index.parent)
    with Chromium(browser) as page:
        page.open((copied / "index.html").as_uri())
        report = page.media_report()
        assert page.evaluate("document.body.getAttribute('data-broken-images')") == "0"
        shot = page.screenshot()
    assert report["images"] >= 3 and report["broken"] == 0
    assert len(report["videos"]) == 4 and min(report["videos"]) >= 2, report
    assert all(src.startswith(copied.as_uri()) for src in report["sources"])
    assert shot.shape[0] > 100 and shot.std() > 5, "the page draws something"


def test05_cli(shots: list[Path], tmp_path: Path) -> None:
    from snowpipe.cli import dailies as dailies_cli

    assert dailies_cli.main([str(shots[0]), "--out", str(tmp_path / "a"), "-q"]) == 0
    assert (tmp_path / "a" / "index.html").is_file()
    assert dailies_cli.main([str(tmp_path / "missing"), "--out", str(tmp_path / "b"), "-q"]) == 2
    proc = subprocess.run([sys.executable, "-m", "snowpipe.cli", "dailies", *map(str, shots), "--out",
                           str(tmp_path / "c"), "-q"], cwd=REPO, capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip().endswith("index.html")
