"""render.compare: ``snowpipe dailies A B --compare``, on two real renders of the fixture shot
(B's slab is twice as deep), checked in a real headless Chromium.

Thresholds: issue 15 (both videos readyState >= 2, HAVE_CURRENT_DATA; after a seek the two
within one frame, 1/fps; the wipe or toggle changes the picture), and the fixture's own
geometry for the depth difference (B - A = +0.2 m on the box top, 0 on the ground).
"""
from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import OpenImageIO as oiio
import pytest

from headless import Chromium, chromium_binary, page_links
from render import images
from render.compare import DEPTH_CHANGE_PNG, write_compare
from render.errors import RenderInputError
from render.pipeline import render_shot
from render.settings import RenderSettings
from published_fixture import SNOW_DEPTH_M, publish_fixture

REPO = Path(__file__).resolve().parents[1]
SETTINGS = RenderSettings(resolution=(64, 48), spp=4, turntable_frames=4)
FPS = SETTINGS.fps


@pytest.fixture(scope="module")
def pair(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    root = tmp_path_factory.mktemp("compare")
    a = publish_fixture(root / "v1" / "box")
    b = publish_fixture(root / "v2" / "box", snow_depth_m=2 * SNOW_DEPTH_M)  # same folder name, other snow
    render_shot(a, SETTINGS, {"snowpipe:shot": "box_v1"})
    render_shot(b, SETTINGS, {"snowpipe:shot": "box_v2"})
    return a, b


@pytest.fixture(scope="module")
def page(pair: tuple[Path, Path], tmp_path_factory: pytest.TempPathFactory) -> Path:
    return write_compare(*pair, tmp_path_factory.mktemp("page") / "cmp")


def _snapshot(folder: Path) -> dict[str, tuple[int, int]]:
    return {str(p.relative_to(folder)): (p.stat().st_size, p.stat().st_mtime_ns) for p in folder.rglob("*")}


def test01_page_links_resolve_and_both_shots_share_one_exposure(page: Path) -> None:
    links = page_links(page.read_text())
    for link in links:
        assert not link.startswith(("/", "file:", "http")) and (page.parent / link).is_file(), link
    media = set(links)
    assert {"box/buildup.mp4", "box_/buildup.mp4", "box/turntable.mp4", "box_/turntable.mp4",
            "box/last.png", "box_/last.png", DEPTH_CHANGE_PNG} <= media
    exposures = {images.read_metadata(page.parent / f"{slug}/last.png")["snowpipe:exposure"] for slug in ("box", "box_")}
    assert len(exposures) == 1, "the wipe compares snow, not exposure"


def test02_depth_difference_is_b_minus_a_in_the_diverging_map(page: Path) -> None:
    buf = oiio.ImageBuf(str(page.parent / DEPTH_CHANGE_PNG))
    assert buf.spec().getattribute("snowpipe:limit_m") == "0.2"  # +0.2 m on the box top, rounded up: 0.2
    px = buf.get_pixels(oiio.UINT8).astype(int)
    from render import colormap

    rep = colormap.MIN_WIDTH // 64
    centre = px[colormap.TITLE_BAND + 32 * rep, 32 * rep]  # the box top: B deeper by the whole limit
    corner = px[colormap.TITLE_BAND + 4 * rep, 4 * rep]  # bare ground in both
    assert tuple(centre[:3]) == (0x05, 0x30, 0x61)
    assert tuple(corner[:3]) == (0xF7, 0xF7, 0xF7)


def test03_compare_renders_nothing(pair: tuple[Path, Path], tmp_path: Path) -> None:
    """Compare mode only tone-maps and encodes: mitsuba is never imported and no file of
    either output changes."""
    before = [_snapshot(p) for p in pair]
    script = ("import sys; from pathlib import Path; from render.compare import write_compare; "
              f"write_compare(Path({str(pair[0])!r}), Path({str(pair[1])!r}), Path({str(tmp_path / 'cmp')!r})); "
              "assert 'mitsuba' not in sys.modules and 'drjit' not in sys.modules, 'compare imported a renderer'")
    proc = subprocess.run([sys.executable, "-c", script], cwd=REPO, capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert [_snapshot(p) for p in pair] == before


def _edited_copy(source: Path, dest: Path, edit) -> Path:
    shutil.copytree(source, dest)
    stats = json.loads((dest / "stats.json").read_text())
    edit(stats["scene"])
    (dest / "stats.json").write_text(json.dumps(stats))
    return dest


@pytest.mark.parametrize("what, edit", [
    ("units", lambda scene: scene.update(up_axis="Z", meters_per_unit=0.01)),
    ("bound", lambda scene: scene["bounds_m"]["max"].__setitem__(0, 5.0))])
def test04_outputs_of_different_scenes_are_refused_with_exit_2(pair: tuple[Path, Path], tmp_path: Path,
                                                                what: str, edit) -> None:
    from snowpipe.cli import dailies as dailies_cli

    other = _edited_copy(pair[1], tmp_path / "other", edit)
    dest = tmp_path / "refused"
    with pytest.raises(RenderInputError, match="do not share"):
        write_compare(pair[0], other, dest)
    proc = subprocess.run([sys.executable, "-m", "snowpipe.cli", "dailies", str(pair[0]), str(other), "--compare",
                           "--out", str(dest), "-q"], cwd=REPO, capture_output=True, text=True)
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and what in lines[0] and str(other) in lines[0], proc.stderr
    assert not dest.exists(), "nothing is written for a refused compare"
    assert dailies_cli.main([str(pair[0]), str(other), "--compare", "--out", str(dest), "-q"]) == 2


def test05_cli_compares_exactly_two(pair: tuple[Path, Path], tmp_path: Path) -> None:
    proc = subprocess.run([sys.executable, "-m", "snowpipe.cli", "dailies", *map(str, pair), "--compare",
                           "--out", str(tmp_path / "ok"), "-q"], cwd=REPO, capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip() == str(tmp_path / "ok" / "index.html")
    three = subprocess.run([sys.executable, "-m", "snowpipe.cli", "dailies", *map(str, pair), str(pair[0]),
                            "--compare", "--out", str(tmp_path / "no")], cwd=REPO, capture_output=True, text=True)
    assert three.returncode == 2 and "exactly two" in three.stderr


_SEEK_LEADERS = """(async function () {
  var out = [];
  for (const row of document.querySelectorAll('.pair')) {
    var v = row.querySelectorAll('video'), a = v[0], b = v[1];
    var seeked = Promise.all([a, b].map(function (x) {
      return new Promise(function (r) { x.addEventListener('seeked', r, {once: true}); }); }));
    a.currentTime = 0.6 * a.duration;  // what a reviewer's scrub does to the leading movie
    await seeked;
    await new Promise(function (r) { setTimeout(r, 200); });
    out.push([a.currentTime, b.currentTime]);
  }
  return out;
})()"""


def test06_page_works_in_headless_chromium_from_a_copied_folder(page: Path, tmp_path: Path) -> None:
    browser = chromium_binary()
    if browser is None:
        pytest.skip("chromium not installed (the install script apt-gets it)")
    copied = tmp_path / "mailed" / "cmp"
    shutil.copytree(page.parent, copied)
    with Chromium(browser) as chromium:
        chromium.open((copied / "index.html").as_uri())
        report = chromium.media_report()
        assert report["broken"] == 0 and report["images"] >= 3
        assert len(report["videos"]) == 4 and min(report["videos"]) >= 2, report
        assert all(src.startswith(copied.as_uri()) for src in report["sources"])
        times = chromium.evaluate(_SEEK_LEADERS)
        assert len(times) == 2
        for leader, follower in times:
            assert leader > 0.0 and abs(leader - follower) <= 1.0 / FPS, times
        all_a = chromium.screenshot(".wipe") if chromium.evaluate("snowpipeWipe(100), 1") else None
        chromium.evaluate("document.getElementById('wipe-toggle').click()")
        assert chromium.evaluate("document.body.getAttribute('data-wipe')") == "0"
        all_b = chromium.screenshot(".wipe")
    assert all_a is not None and all_a.shape == all_b.shape
    changed = np.abs(all_a.astype(int) - all_b.astype(int)).max(axis=2) > 24
    assert changed.mean() > 0.002, "the toggle shows the other shot's last frame"
