"""``snowpipe dailies A B --compare --out DIR``: two versions of one shot, side by side.

The page shows A and B together: their buildup and turntable movies (B follows A's play,
pause and seek, so the two stay in step), a wipe and a toggle between their last frames, the
difference of their last top-view depth maps (B - A, :func:`render.colormap.write_depth_change_png`)
and the mean open-ground depth of both against frame. Both shots go through one exposure
(:func:`render.tonemap.shared_exposure`), so the wipe shows the snow and not the exposure;
the movies and stills are tone-mapped again from the EXRs for that. Nothing is rendered.

A and B must share the scene's bound and units (``stats.json``'s ``scene``); otherwise
:func:`write_compare` raises :class:`RenderInputError` before it writes anything.

In each ``.pair`` of movies the first (A) leads and the second (B) follows within half a
frame. ``index.html#wipe=30`` opens the wipe at 30 % (A on the left of the line), so a link
can point a reviewer at one spot; the toggle button swaps between all-A and all-B. Like the
dailies page, the load handler sets ``data-images`` and ``data-broken-images`` on ``<body>``.
"""
from __future__ import annotations

import html
import logging
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from render import colormap, display, tonemap
from render.dailies import (check_page_folder, depth_plot_svg, key_numbers, page_html, read_stats,
                            unique_slug, video_figure)
from render.errors import RenderInputError
from render.pipeline import RENDER_DIR, SEQUENCES, read_manifest, sequence_numbers
from snowpipe.plumbing.fsutil import atomic_write_text as write_text
from snowpipe.publish.layout import depth_exr_path, stats_path

log = logging.getLogger(__name__)

DEPTH_CHANGE_PNG = "depth_change.png"
SIDE_COLORS = ("#2b7bba", "#d9822b")
BOUND_TOLERANCE = 1e-6  # relative to the scene's size: the same scene, re-ingested


@dataclass
class Side:
    label: str  # "A" or "B"
    out_dir: Path
    name: str  # the shot name
    manifest: dict[str, Any]
    stats: dict[str, Any]
    exposure: tonemap.Exposure
    slug: str = ""

    @property
    def render_dir(self) -> Path:
        return self.out_dir / RENDER_DIR

    @property
    def last_frame(self) -> int:
        return int(self.manifest["last_frame"])


def _side(label: str, out_dir: Path) -> Side:
    out_dir = Path(out_dir)
    manifest = read_manifest(out_dir)
    if manifest is None:
        raise RenderInputError(f"{out_dir / RENDER_DIR / 'render.json'}: not found; render {label} first")
    stats = read_stats(out_dir)
    if not isinstance(stats.get("scene"), dict):
        raise RenderInputError(f"{stats_path(out_dir)}: no 'scene' record (units and bound) to compare; "
                               "re-run 'snowpipe sim' with this version")
    render_dir = out_dir / RENDER_DIR
    for sequence, numbers in sequence_numbers(manifest).items():
        missing = [n for n in numbers if not (render_dir / f"{display.frame_stem(sequence, n)}.exr").is_file()]
        if missing:
            raise RenderInputError(f"{render_dir}: {len(missing)} of {len(numbers)} {sequence} frames not "
                                   f"rendered (first {display.frame_stem(sequence, missing[0])}.exr)")
    exposure = display.exposure_of(render_dir, manifest)
    if exposure is None:  # the EXRs exist, so only the meter's sidecar is missing
        raise RenderInputError(f"{render_dir}: the last buildup frame has no sidecar; render {label} again")
    name = display.shot_title(manifest, out_dir.name)
    return Side(label, out_dir, name, manifest, stats, exposure)


def check_comparable(a: Side, b: Side) -> None:
    """Raise :class:`RenderInputError` (one line) unless A and B share units and scene bound."""
    sa, sb = a.stats["scene"], b.stats["scene"]
    units_a = (sa.get("up_axis"), float(sa.get("meters_per_unit", float("nan"))))
    units_b = (sb.get("up_axis"), float(sb.get("meters_per_unit", float("nan"))))
    if units_a[0] != units_b[0] or not math.isclose(units_a[1], units_b[1], rel_tol=1e-9):
        raise RenderInputError(f"{a.out_dir} vs {b.out_dir}: the outputs do not share units "
                               f"({units_a[0]}-up, {units_a[1]:g} m per unit vs {units_b[0]}-up, "
                               f"{units_b[1]:g} m per unit); compare needs the same scene")
    try:
        box_a = np.array([sa["bounds_m"]["min"], sa["bounds_m"]["max"]], dtype=np.float64)
        box_b = np.array([sb["bounds_m"]["min"], sb["bounds_m"]["max"]], dtype=np.float64)
    except (KeyError, TypeError, ValueError):
        raise RenderInputError(f"{a.out_dir} vs {b.out_dir}: stats.json 'scene.bounds_m' is missing or "
                               "malformed") from None
    size = max(float(np.max(box_a[1] - box_a[0])), 1e-9)
    if box_a.shape != box_b.shape or np.max(np.abs(box_a - box_b)) > BOUND_TOLERANCE * size:
        raise RenderInputError(f"{a.out_dir} vs {b.out_dir}: the outputs do not share the scene's bound "
                               f"(min {box_a[0].round(4).tolist()} max {box_a[1].round(4).tolist()} m vs "
                               f"min {box_b[0].round(4).tolist()} max {box_b[1].round(4).tolist()} m); "
                               "compare needs the same scene")


def _read_depth(side: Side) -> tuple[np.ndarray, str] | None:
    """The last frame's depth map (metres) and its footprint, or None when it was not written."""
    import OpenImageIO as oiio

    path = depth_exr_path(side.out_dir, side.last_frame)
    if not path.is_file():
        log.warning("%s: no depth map for the last frame; the page shows no depth difference", path)
        return None
    buf = oiio.ImageBuf(str(path))
    if buf.has_error:
        raise RenderInputError(f"{path}: cannot read the depth map: {buf.geterror()}")
    return buf.get_pixels(oiio.FLOAT)[..., 0].astype(np.float64), str(buf.spec().getattribute("snowpipe:footprint_m"))


def _depth_change(a: Side, b: Side) -> np.ndarray | None:
    depth_a, depth_b = _read_depth(a), _read_depth(b)
    if depth_a is None or depth_b is None:
        return None
    if depth_a[0].shape != depth_b[0].shape or depth_a[1] != depth_b[1]:
        raise RenderInputError(f"{a.out_dir} vs {b.out_dir}: the last depth maps cover different ground "
                               f"({depth_a[0].shape} over {depth_a[1]} m vs {depth_b[0].shape} over {depth_b[1]} m)")
    return depth_b[0] - depth_a[0]


_SYNC_SCRIPT = """
function snowpipeSync(leader, follower, frame) {
  function align() {
    var t = Math.min(leader.currentTime, follower.duration || leader.currentTime);
    if (Math.abs(follower.currentTime - t) > frame / 2) { follower.currentTime = t; }
  }
  leader.addEventListener('play', function () { align(); follower.play(); });
  leader.addEventListener('pause', function () { follower.pause(); align(); });
  leader.addEventListener('seeking', align);
  leader.addEventListener('seeked', align);
  leader.addEventListener('timeupdate', align);
  leader.addEventListener('ratechange', function () { follower.playbackRate = leader.playbackRate; });
}
function snowpipeWipe(position) {
  position = Math.max(0, Math.min(100, Number(position)));
  document.getElementById('wipe-a').style.clipPath = 'inset(0 ' + (100 - position) + '% 0 0)';
  document.getElementById('wipe-line').style.left = position + '%';
  document.getElementById('wipe-position').value = String(position);
  document.body.setAttribute('data-wipe', String(position));
}
window.addEventListener('DOMContentLoaded', function () {
  document.querySelectorAll('.pair').forEach(function (row) {
    var v = row.querySelectorAll('video');
    snowpipeSync(v[0], v[1], 1 / Number(row.getAttribute('data-fps')));
  });
  var slider = document.getElementById('wipe-position');
  slider.addEventListener('input', function () { snowpipeWipe(slider.value); });
  document.getElementById('wipe-toggle').addEventListener('click', function () {
    snowpipeWipe(Number(slider.value) > 50 ? 0 : 100);
  });
  var match = /wipe=(\\d+)/.exec(location.hash);
  snowpipeWipe(match ? match[1] : 50);
});
"""

_COMPARE_STYLE = """
.pair { display: flex; gap: 1em; } .wipe { position: relative; width: 640px; max-width: 100%; }
.wipe img { display: block; width: 100%; max-width: none; } .wipe img.over { position: absolute; left: 0; top: 0; }
.wipe-line { position: absolute; top: 0; bottom: 0; width: 0; border-left: 1px solid rgba(255, 255, 255, 0.7); }
.wipe-controls { margin: 0.5em 0; } .wipe-controls input { width: 320px; vertical-align: middle; }
img.change { max-width: 512px; } th { text-align: left; padding-right: 12px; }
"""


def _numbers_table(a: Side, b: Side, depth_change: np.ndarray | None, exposure: tonemap.Exposure) -> str:
    na, nb = key_numbers(a.out_dir, a.stats, a.manifest), key_numbers(b.out_dir, b.stats, b.manifest)
    rows = [f"<tr><th></th><th>A: {html.escape(a.name)}</th><th>B: {html.escape(b.name)}</th></tr>"]
    for key in dict.fromkeys([*na, *nb]):
        rows.append(f"<tr><td>{html.escape(key)}</td><td>{na.get(key, '')}</td><td>{nb.get(key, '')}</td></tr>")
    if depth_change is not None:
        finite = depth_change[np.isfinite(depth_change)]
        if finite.size:
            rows.append(f"<tr><td>depth B &#8722; A, last frame</td><td colspan=2>mean {finite.mean():+.4g} m, "
                        f"range {finite.min():+.4g} to {finite.max():+.4g} m</td></tr>")
    rows.append(f"<tr><td>exposure (shared)</td><td colspan=2>&#215;{exposure.factor:.4g}, then "
                f"{html.escape(tonemap.CURVE_NAME)}; from sunlit-snow luminance {exposure.metered_luminance:.3f} "
                f"(A {a.exposure.metered_luminance:.3f}, B {b.exposure.metered_luminance:.3f}, geometric mean)"
                "</td></tr>")
    return "<table>" + "\n".join(rows) + "</table>"


def _body(a: Side, b: Side, media: dict[str, dict[str, str]], depth_change: np.ndarray | None,
          exposure: tonemap.Exposure) -> str:
    fps = float(a.manifest["settings"]["fps"])
    parts = [f'<section class="card"><h2>A: {html.escape(a.name)} <small>({html.escape(str(a.out_dir))})</small>'
             f' &#8212; B: {html.escape(b.name)} <small>({html.escape(str(b.out_dir))})</small></h2>']
    for sequence in ("buildup", "turntable"):
        parts.append(f'<h3>{sequence}</h3><div class="pair" data-fps="{fps:g}">')
        parts.append(video_figure(media["A"][sequence], sequence, f"A: {a.name}"))
        parts.append(video_figure(media["B"][sequence], sequence, f"B: {b.name}"))
        parts.append("</div>")
    last_a, last_b = html.escape(media["A"]["last"]), html.escape(media["B"]["last"])
    parts.append(f'<h3>last frame: wipe</h3><div class="wipe"><img class="under" id="wipe-b" src="{last_b}" '
                 f'alt="B, last frame"><img class="over" id="wipe-a" src="{last_a}" alt="A, last frame">'
                 '<div class="wipe-line" id="wipe-line"></div></div>'
                 f'<div class="wipe-controls">A &#9664; <input type="range" id="wipe-position" min="0" max="100" '
                 f'value="50"> &#9654; B <button id="wipe-toggle" type="button">toggle A / B</button></div>')
    parts.append('<div class="media">')
    if depth_change is not None:
        parts.append(f'<figure><img class="change" src="{DEPTH_CHANGE_PNG}" alt="depth difference B - A">'
                     "<figcaption>top-view snow depth, B &#8722; A, last frame: red = less snow in B, "
                     "blue = more</figcaption></figure>")
    else:
        parts.append("<p>No depth difference: a shot has no depth/depth.NNNN.exr for its last frame "
                     "(simulated by an older snowpipe).</p>")
    plot = depth_plot_svg([(f"A: {a.name}", SIDE_COLORS[0], a.stats.get("frames", [])),
                           (f"B: {b.name}", SIDE_COLORS[1], b.stats.get("frames", []))])
    if plot:
        parts.append(f"<figure>{plot}<figcaption>mean snow depth on open ground against frame</figcaption></figure>")
    parts.append("</div>")
    parts.append(_numbers_table(a, b, depth_change, exposure))
    parts.append("</section>")
    return "\n".join(parts)


def write_compare(a_dir: Path, b_dir: Path, dest: Path) -> Path:
    """Write ``dest/index.html`` comparing the rendered outputs ``a_dir`` and ``b_dir``.

    Raises :class:`RenderInputError` before writing anything when either output is not fully
    rendered, or when the two do not share the scene's units and bound. Returns the page.
    """
    a, b = _side("A", Path(a_dir)), _side("B", Path(b_dir))
    check_comparable(a, b)
    depth_change = _depth_change(a, b)
    exposure = tonemap.shared_exposure([a.exposure, b.exposure])
    if a.manifest["settings"].get("resolution") != b.manifest["settings"].get("resolution"):
        log.warning("compare: A and B were rendered at different resolutions; the wipe scales B onto A")
    log.info("compare: shared exposure %.4g (A %.4g, B %.4g)", exposure.factor, a.exposure.factor, b.exposure.factor)
    dest = Path(dest)
    check_page_folder(dest)
    dest.mkdir(parents=True, exist_ok=True)
    used: set[str] = set()
    media: dict[str, dict[str, str]] = {}
    for side in (a, b):
        side.slug = unique_slug(side.out_dir, used)
        folder = dest / side.slug
        numbers = sequence_numbers(side.manifest)
        fps = float(side.manifest["settings"]["fps"])
        media[side.label] = {}
        for sequence in SEQUENCES:
            movie = folder / f"{sequence}.mp4"
            display.write_movie(side.render_dir, sequence, numbers[sequence], exposure, side.name, fps, movie)
            media[side.label][sequence] = movie.relative_to(dest).as_posix()
        last = side.render_dir / f"{display.frame_stem('buildup', side.last_frame)}.exr"
        display.write_display_png(last, folder / "last.png", exposure)
        media[side.label]["last"] = f"{side.slug}/last.png"
    if depth_change is not None:
        colormap.write_depth_change_png(depth_change, dest / DEPTH_CHANGE_PNG,
                                        title=f"B - A: snow depth, frame {b.last_frame}")
    index = dest / "index.html"
    body = _body(a, b, media, depth_change, exposure)
    write_text(index, page_html(f"compare: {a.name} vs {b.name}", body, _SYNC_SCRIPT, _COMPARE_STYLE))
    log.info("compare: %s vs %s -> %s", a.out_dir, b.out_dir, index)
    return index
