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


def test06_folder_names_that_are_url_syntax_still_link(shots: list[Path], tmp_path: Path) -> None:
    """Output folders named like takes on a real show (``shot#2``, ``a?b``, ``50%25 snow``,
    markup): the media folders are URL-safe, so every link is a plain relative path with no
    query or fragment that resolves to its file, and the cards' ids are distinct."""
    from urllib.parse import unquote, urlsplit

    folders = []
    for name in ("shot#2", "a?b", "50%25 snow", "<b>&\"'"):
        folders.append(tmp_path / "takes" / name)
        shutil.copytree(shots[0], folders[-1])
    dest = tmp_path / "page"
    page = write_dailies(folders, dest).read_text()
    links = page_links(page)
    assert len(links) >= 4 * 3
    for link in links:
        parts = urlsplit(link)
        assert not parts.query and not parts.fragment and not parts.scheme, link
        assert (dest / unquote(parts.path)).is_file(), link
    ids = re.findall(r'<section class="card" id="([^"]*)"', page)
    assert len(ids) == len(set(ids)) == 4
    assert "shot#2" in page and "&lt;b&gt;&amp;" in page  # each card shows its folder's name


def test07_a_page_snowpipe_did_not_write_is_not_overwritten(shots: list[Path], tmp_path: Path) -> None:
    """--out a web folder holding the team's own index.html: refused (exit 2, one line), the page
    unchanged; an earlier dailies page there is replaced."""
    web = tmp_path / "www"
    web.mkdir()
    (web / "index.html").write_text("<html>my team page</html>")
    proc = subprocess.run([sys.executable, "-m", "snowpipe.cli", "dailies", str(shots[0]), "--out", str(web), "-q"],
                          cwd=REPO, capture_output=True, text=True)
    assert proc.returncode == 2 and len(proc.stderr.strip().splitlines()) == 1, proc.stderr
    assert "index.html" in proc.stderr and "not a page snowpipe wrote" in proc.stderr
    assert (web / "index.html").read_text() == "<html>my team page</html>"
    ours = tmp_path / "ours"
    write_dailies(shots[:1], ours)
    write_dailies(shots, ours)
    assert ours.joinpath("index.html").read_text().count('class="card"') == 2


def test08_an_output_path_that_cannot_be_a_folder_is_bad_input(shots: list[Path], tmp_path: Path) -> None:
    """--out below a plain file, or under /proc: exit 2 and one 'cannot write' line, not an
    internal error."""
    blocker = tmp_path / "afile"
    blocker.write_text("x")
    for dest in (blocker, blocker / "page", Path("/proc/snowpipe-dailies")):
        proc = subprocess.run([sys.executable, "-m", "snowpipe.cli", "dailies", str(shots[0]), "--out", str(dest),
                               "-q"], cwd=REPO, capture_output=True, text=True)
        assert proc.returncode == 2 and len(proc.stderr.strip().splitlines()) == 1, proc.stderr
        assert str(dest) in proc.stderr
    assert blocker.read_text() == "x"


def test09_a_folder_with_nothing_published_or_half_published_is_refused(shots: list[Path], tmp_path: Path) -> None:
    """dailies of an empty folder, or of one a sim left half way (its publishing mark), would
    make an empty or wrong card: exit 2 naming the folder, and no page, as --compare does."""
    from snowpipe.plumbing.lock import PUBLISHING_MARK

    plain = tmp_path / "plain"
    plain.mkdir()
    half = tmp_path / "half"
    shutil.copytree(shots[0], half)
    (half / PUBLISHING_MARK).write_text('{"host": "h", "pid": 1, "token": "t", "verb": "sim", "mode": "exclusive", '
                                        '"started": 0, "renewed": 0, "user": "u"}')
    for bad, fragment in ((plain, "not a published snowpipe output"), (half, "half published")):
        dest = tmp_path / f"page_{bad.name}"
        proc = subprocess.run([sys.executable, "-m", "snowpipe.cli", "dailies", str(shots[0]), str(bad), "--out",
                               str(dest), "-q"], cwd=REPO, capture_output=True, text=True)
        assert proc.returncode == 2 and len(proc.stderr.strip().splitlines()) == 1, proc.stderr
        assert str(bad) in proc.stderr and fragment in proc.stderr, proc.stderr
        assert not dest.exists()


def test10_the_card_shows_the_last_simulated_frames_depth_map(shots: list[Path], tmp_path: Path) -> None:
    """A depth map the sim did not write this time (a longer run's, or a frame number whose
    digits sort after the last frame's) must not stand for the shot: the card copies the map of
    stats.json's last frame."""
    whole = tmp_path / "whole"
    shutil.copytree(shots[0], whole)
    maps = sorted((whole / "depth").glob("depth.*.png"))
    last = maps[-1]
    shutil.copy(maps[0], whole / "depth" / "depth.9999.png")  # not a frame of this shot
    dest = tmp_path / "page"
    write_dailies([whole], dest)
    assert (dest / "whole" / "depth.png").read_bytes() == last.read_bytes()


def test11_a_preview_says_so_on_its_card(shots: list[Path], tmp_path: Path) -> None:
    """A preview and a full sim of one shot share its name: the card's title, its method row and
    the movies' burn-in (render.json's shot title) say "preview" for the exposure method, from
    the snowpipe:method that the render headers carry; a full sim's card does not."""
    import json

    from render import display
    from render.pipeline import read_manifest

    preview = tmp_path / "preview"
    shutil.copytree(shots[0], preview)
    render_shot(preview, SETTINGS, {**META, "snowpipe:method": "exposure"})
    assert display.shot_title(read_manifest(preview), "x") == "dailies_box (preview)"
    assert display.shot_title(read_manifest(shots[0]), "x") == "dailies_box"
    page = (write_dailies([preview, shots[0]], tmp_path / "page")).read_text()
    assert page.count("<h2>dailies_box (preview)") == 1 and page.count("<h2>dailies_box") == 2, page
    assert "exposure preview" in page
    settings = json.loads((preview / "render" / "render.json").read_text())
    assert settings["metadata"]["snowpipe:method"] == "exposure"
