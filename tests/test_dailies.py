"""Dailies page tests: real media, and a real headless Chromium loading the page."""
from __future__ import annotations

import re
import shutil
import subprocess
import sys
from html.parser import HTMLParser
from pathlib import Path

import pytest

from render.dailies import volume_plot_svg, write_dailies
from render.pipeline import render_shot
from render.settings import RenderSettings
from render.testing import publish_fixture

REPO = Path(__file__).resolve().parents[1]
SETTINGS = RenderSettings(resolution=(32, 32), spp=2, turntable_frames=3)
META = {"snowpipe:shot": "dailies_box", "snowpipe:temperature_c": -3.0, "snowpipe:package_radius_m": 0.04}


class _Links(HTMLParser):
    def __init__(self) -> None:
        super().__init__()
        self.links: list[str] = []

    def handle_starttag(self, tag: str, attrs: list[tuple[str, str | None]]) -> None:
        self.links += [v for k, v in attrs if k in ("src", "href") and v]


def _chromium() -> str | None:
    return shutil.which("chromium") or shutil.which("chromium-browser") or shutil.which("google-chrome")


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


def test02_page_is_self_contained(shots: list[Path], tmp_path: Path) -> None:
    dest = tmp_path / "page"
    index = write_dailies(shots, dest)
    html = index.read_text()
    parser = _Links()
    parser.feed(html)
    assert parser.links, "the page links its media"
    for link in parser.links:
        assert not re.match(r"^[a-z]+:|^/", link), f"{link} is not a relative link"
        assert (dest / link).is_file(), f"{link} does not resolve inside {dest}"
    assert html.count('class="card"') == 2
    for shot in ("whole", "chunked"):
        for name in ("turntable.mp4", "buildup.mp4", "contact_sheet.png"):
            assert f"{shot}/{name}" in parser.links
    assert "whole/depth.png" in parser.links and "chunked/depth.png" not in parser.links
    for key in ("temperature", "r_wp", "sim time", "render time", "packages emitted"):
        assert f"<td>{key}</td>" in html
    # The copies are the folder's own: removing the sources must not break the page.
    assert all((dest / link).stat().st_size > 0 for link in parser.links)


def test03_page_loads_in_headless_chromium(shots: list[Path], tmp_path: Path) -> None:
    browser = _chromium()
    if browser is None:
        pytest.skip("chromium not installed (the install script apt-gets it)")
    index = write_dailies(shots, tmp_path / "page")
    flags = [browser, "--headless", "--no-sandbox", "--disable-gpu", "--allow-file-access-from-files",
             "--virtual-time-budget=5000"]
    dom = subprocess.run(flags + ["--dump-dom", index.as_uri()], capture_output=True, text=True, timeout=120)
    assert dom.returncode == 0, dom.stderr[-2000:]
    images = re.search(r'data-images="(\d+)"', dom.stdout)
    broken = re.search(r'data-broken-images="(\d+)"', dom.stdout)
    assert images and broken, "the page's load handler ran"
    assert int(images.group(1)) >= 3 and broken.group(1) == "0"
    shot = tmp_path / "screenshot.png"
    subprocess.run(flags + [f"--screenshot={shot}", "--window-size=1280,900", index.as_uri()],
                   capture_output=True, text=True, timeout=120, check=True)
    assert shot.is_file() and shot.stat().st_size > 1000


def test04_cli(shots: list[Path], tmp_path: Path) -> None:
    from snowpipe.cli import dailies as dailies_cli

    assert dailies_cli.main([str(shots[0]), "--out", str(tmp_path / "a"), "-q"]) == 0
    assert (tmp_path / "a" / "index.html").is_file()
    assert dailies_cli.main([str(tmp_path / "missing"), "--out", str(tmp_path / "b"), "-q"]) == 2
    proc = subprocess.run([sys.executable, "-m", "snowpipe.cli", "dailies", *map(str, shots), "--out",
                           str(tmp_path / "c"), "-q"], cwd=REPO, capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip().endswith("index.html")
