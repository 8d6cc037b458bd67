"""The dailies page: one self-contained folder with an index.html card per shot.

Each card shows the turntable and buildup movies, the contact sheet, the snow volume plotted
against frame (an inline SVG drawn from stats.json, so nothing extra to install), the last
top-view depth map when the sim wrote one, and the shot's key numbers. Media are copied in
beside index.html and linked relatively, so the folder can be zipped, mailed or served as is.
"""
from __future__ import annotations

import html
import json
import logging
import re
import shutil
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Sequence

from render import display
from render.pipeline import CONTACT_SHEET, RENDER_DIR, finish_shot, read_manifest
from snowpipe.exceptions import OutputError
from snowpipe.plumbing.fsutil import atomic_path
from snowpipe.plumbing.fsutil import atomic_write_text as write_text
from snowpipe.publish.layout import depth_png_path, stats_path

log = logging.getLogger(__name__)

PLOT_W, PLOT_H, PLOT_PAD = 420, 200, 40
VOLUME_SERIES = (("deposited", "#2b7bba"), ("measured", "#d9822b"))
DEPTH_COLOR = "#2b7bba"


@dataclass
class ShotCard:
    name: str
    slug: str = ""  # the media folder's name and the card's id: unique on the page, URL-safe
    folder: str = ""  # the output folder's own name, shown when it is not the shot's
    media: dict[str, str] = field(default_factory=dict)  # role -> path relative to index.html
    numbers: dict[str, str] = field(default_factory=dict)
    plot_svg: str = ""
    depth_plot_svg: str = ""


def read_stats(out_dir: Path) -> dict[str, Any]:
    try:
        return json.loads(stats_path(out_dir).read_text())
    except (OSError, ValueError) as exc:
        log.warning("%s: no usable stats.json (%s)", out_dir, exc)
        return {}


Series = tuple[str, str, list[tuple[float, float]]]  # name, colour, (x, y) points


def line_plot_svg(series: Sequence[Series], y_label: str, aria_label: str) -> str:
    """An inline SVG line plot against frame, one polyline per series, y from 0 to the maximum."""
    points = [p for _, _, values in series for p in values]
    if not points:
        return ""
    x0, x1 = min(p[0] for p in points), max(p[0] for p in points)
    y_max = max(p[1] for p in points)
    y1 = max(y_max, 1e-12)
    width, height = PLOT_W - 2 * PLOT_PAD, PLOT_H - 2 * PLOT_PAD

    def sx(x: float) -> float:
        return PLOT_PAD + (x - x0) / max(x1 - x0, 1e-12) * width

    def sy(y: float) -> float:
        return PLOT_PAD + height - y / y1 * height

    parts = [f'<svg xmlns="http://www.w3.org/2000/svg" class="plot" width="{PLOT_W}" height="{PLOT_H}" '
             f'viewBox="0 0 {PLOT_W} {PLOT_H}" role="img" aria-label="{html.escape(aria_label)}">',
             f'<rect x="{PLOT_PAD}" y="{PLOT_PAD}" width="{width}" height="{height}" fill="none" stroke="#999"/>',
             f'<text x="{PLOT_W / 2}" y="{PLOT_H - 8}" text-anchor="middle">frame</text>',
             f'<text x="{PLOT_PAD}" y="{PLOT_PAD - 10}">{y_label}, max {y_max:.4g}</text>',
             f'<text x="{PLOT_PAD}" y="{PLOT_PAD + height + 16}" text-anchor="middle">{x0:g}</text>',
             f'<text x="{PLOT_PAD + width}" y="{PLOT_PAD + height + 16}" text-anchor="middle">{x1:g}</text>']
    for i, (name, color, values) in enumerate(series):
        if not values:
            continue
        path = " ".join(f"{sx(x):.1f},{sy(y):.1f}" for x, y in values)
        label = html.escape(name)
        parts.append(f'<polyline class="series-{label}" fill="none" stroke="{color}" stroke-width="2" points="{path}"/>')
        parts.append(f'<text x="{PLOT_PAD + 8}" y="{PLOT_PAD + 16 + 16 * i}" fill="{color}">{label}</text>')
    parts.append("</svg>")
    return "\n".join(parts)


def volume_plot_svg(frames: list[dict[str, Any]]) -> str:
    """An inline SVG line plot of snow volume (m^3) against frame, one line per series."""
    series = [(name, color, [(float(f["frame"]), float(f["volume_m3"][name])) for f in frames
                             if name in f.get("volume_m3", {})]) for name, color in VOLUME_SERIES]
    return line_plot_svg(series, "volume (m&#179;)", "snow volume against frame")


def open_ground_depths(frames: list[dict[str, Any]]) -> list[tuple[float, float]]:
    """``(frame, mean depth on open ground in metres)`` from stats.json frame records."""
    values = [(f.get("frame"), (f.get("depth_m") or {}).get("open_ground_mean")) for f in frames]
    return [(float(frame), float(depth)) for frame, depth in values if frame is not None and depth is not None]


def depth_plot_svg(named_frames: Sequence[tuple[str, str, list[dict[str, Any]]]]) -> str:
    """An inline SVG plot of the mean snow depth on open ground (m) against frame, one line per
    ``(name, colour, stats.json frames)``; empty when no record has ``depth_m.open_ground_mean``."""
    series = [(name, color, open_ground_depths(frames)) for name, color, frames in named_frames]
    return line_plot_svg(series, "mean depth on open ground (m)", "mean snow depth on open ground against frame")


def _sum_wall_time(frames: list[dict[str, Any]]) -> float:
    return sum(float(frame["wall_time_s"]["total"]) for frame in frames)


def _render_seconds(render_dir: Path) -> float:
    total = 0.0
    for sidecar in render_dir.glob("*.json"):
        try:
            total += float(json.loads(sidecar.read_text()).get("seconds", 0.0))
        except (OSError, ValueError, AttributeError):
            continue
    return total


def key_numbers(out_dir: Path, stats: dict[str, Any], manifest: dict[str, Any]) -> dict[str, str]:
    meta = manifest.get("metadata", {})
    frames = stats.get("frames", [])
    numbers: dict[str, str] = {}
    # The render manifest's metadata holds the simulated settings (from the published stats.json).
    temperature = meta.get("snowpipe:temperature_c")
    radius = meta.get("snowpipe:package_radius_m")
    grid = meta.get("snowpipe:grid_resolution")
    method = meta.get("snowpipe:method")
    if method is not None:
        numbers["method"] = "exposure preview" if method == "exposure" else html.escape(str(method))
    if temperature is not None:
        numbers["temperature"] = f"{float(temperature):g} &#176;C"
    if radius is not None:
        numbers["r_wp"] = f"{float(radius):g} m"
    if grid is not None:
        numbers["grid resolution"] = html.escape(str(grid))
    settings = manifest.get("settings", {})
    if "resolution" in settings:
        w, h = settings["resolution"]
        numbers["render resolution"] = f"{w}&#215;{h}, {settings.get('spp')} spp"
    if frames:
        numbers["frames"] = f"{frames[0]['frame']}&#8211;{frames[-1]['frame']}"
        numbers["sim time"] = f"{_sum_wall_time(frames):.1f} s"
        for key, value in frames[-1].get("packages", {}).items():
            numbers[f"packages {html.escape(str(key))}"] = html.escape(str(value))
    numbers["render time"] = f"{_render_seconds(out_dir / RENDER_DIR):.1f} s"
    return numbers


def _copy(source: Path, dest_dir: Path, name: str, root: Path) -> str | None:
    if not source.is_file():
        return None
    # Copied through a temporary (a reader never sees half a movie), with this process's
    # umask rather than the source's mode: the page's media must be as readable as the page.
    with atomic_path(dest_dir / name) as tmp:
        shutil.copyfile(source, tmp)
    return (dest_dir / name).relative_to(root).as_posix()


def _card(out_dir: Path, dest: Path, slug: str) -> ShotCard:
    manifest = read_manifest(out_dir) or {}
    stats = read_stats(out_dir)
    finish_shot(out_dir)  # movies and sheet, if a farm rendered the frames in chunks
    card = ShotCard(name=display.shot_title(manifest, out_dir.name), slug=slug, folder=out_dir.name)
    media_dir = dest / slug
    render_dir = out_dir / RENDER_DIR
    for role, name in (("turntable", "turntable.mp4"), ("buildup", "buildup.mp4"), ("contact", CONTACT_SHEET)):
        rel = _copy(render_dir / name, media_dir, name, dest)
        if rel:
            card.media[role] = rel
    # The shot's last simulated frame's map (stats.json's records), not the last file by name,
    # which a frame number's digits could sort out of order.
    frames = [r["frame"] for r in stats.get("frames", []) if isinstance(r, dict) and isinstance(r.get("frame"), int)]
    last_depth = depth_png_path(out_dir, max(frames)) if frames else None
    if last_depth is not None and last_depth.is_file():
        card.media["depth"] = _copy(last_depth, media_dir, "depth.png", dest) or ""
    card.plot_svg = volume_plot_svg(stats.get("frames", []))
    card.depth_plot_svg = depth_plot_svg([("open ground", DEPTH_COLOR, stats.get("frames", []))])
    card.numbers = key_numbers(out_dir, stats, manifest)
    return card


_STYLE = """
body { font-family: sans-serif; background: #1e1e1e; color: #ddd; margin: 1.5em; }
.card { background: #2a2a2a; border-radius: 8px; padding: 1em; margin-bottom: 1.5em; }
.media { display: flex; flex-wrap: wrap; gap: 1em; align-items: flex-start; }
video, img { max-width: 512px; border: 1px solid #444; }
figure { margin: 0; } figcaption { font-size: 0.85em; color: #aaa; }
.plot { background: #fff; color: #000; } .plot text { font-size: 11px; }
a { color: #8cf; } img.depth { width: 256px; image-rendering: pixelated; }
table { border-collapse: collapse; } td { padding: 2px 12px 2px 0; }
"""

# Marks the page once everything has loaded, so a headless browser (and a test) can tell
# whether any image failed to load.
_CHECK_SCRIPT = """
window.addEventListener('load', function () {
  var images = Array.prototype.slice.call(document.images);
  var broken = images.filter(function (im) { return !im.complete || im.naturalWidth === 0; });
  document.body.setAttribute('data-images', String(images.length));
  document.body.setAttribute('data-broken-images', String(broken.length));
});
"""


def video_figure(src: str, role: str, caption: str = "", extra: str = "") -> str:
    """A ``<figure>`` with one movie: a turntable loops, a buildup stops on its last frame."""
    src = html.escape(src)
    loop = " loop" if role == "turntable" else ""
    return (f'<figure><video src="{src}" class="{role}" controls{loop} muted playsinline preload="auto"{extra}>'
            f'</video><figcaption>{html.escape(caption or role)} (<a href="{src}">{html.escape(Path(src).name)}'
            "</a>)</figcaption></figure>")


def _card_html(card: ShotCard) -> str:
    name = html.escape(card.name)
    # Several outputs of one shot (takes, wedges) are told apart by their folders.
    folder = f' <small>{html.escape(card.folder)}</small>' if card.folder and card.folder != card.name else ""
    parts = [f'<section class="card" id="{html.escape(card.slug or card.name)}"><h2>{name}{folder}</h2>'
             '<div class="media">']
    for role in ("turntable", "buildup"):
        if role in card.media:
            parts.append(video_figure(card.media[role], role))
    if "contact" in card.media:
        parts.append(f'<figure><img src="{html.escape(card.media["contact"])}" alt="contact sheet">'
                     "<figcaption>contact sheet</figcaption></figure>")
    if card.plot_svg:
        parts.append(f"<figure>{card.plot_svg}<figcaption>snow volume against frame</figcaption></figure>")
    if card.depth_plot_svg:
        parts.append(f"<figure>{card.depth_plot_svg}<figcaption>mean snow depth on open ground against "
                     "frame</figcaption></figure>")
    if card.media.get("depth"):
        parts.append(f'<figure><img class="depth" src="{html.escape(card.media["depth"])}" alt="top-view depth map">'
                     "<figcaption>top-view depth, last frame</figcaption></figure>")
    parts.append("</div><table>")
    parts += [f"<tr><td>{html.escape(k)}</td><td>{v}</td></tr>" for k, v in card.numbers.items()]
    parts.append("</table></section>")
    return "\n".join(parts)


def unique_slug(out_dir: Path, used: set[str]) -> str:
    """The media folder name for ``out_dir``: its own name with anything a relative URL would
    read as syntax (``#``, ``?``, ``%``, spaces, markup) made ``_``, unique on the page."""
    slug = re.sub(r"[^A-Za-z0-9_.-]", "_", Path(out_dir).name).strip(".") or "shot"
    while slug in used:  # two folders with one name keep separate media
        slug += "_"
    used.add(slug)
    return slug


#: Marks a page as snowpipe's, so that a later page may replace it and nothing else.
GENERATOR_META = '<meta name="generator" content="snowpipe">'


def check_page_folder(dest: Path) -> None:
    """OutputError when ``dest/index.html`` is a page snowpipe did not write (say, a team's own
    page in a web folder), which a dailies or compare page would overwrite."""
    index = Path(dest) / "index.html"
    try:
        head = index.read_text(errors="replace")[:4096]
    except FileNotFoundError:
        return
    except OSError as exc:
        raise OutputError(f"{index}: cannot read it to check it is an earlier snowpipe page ({exc.strerror})") from None
    # Pages from before the generator tag carry snowpipe's own titles.
    if GENERATOR_META not in head and "<title>snowpipe dailies</title>" not in head and "<title>compare: " not in head:
        raise OutputError(f"{index}: exists and is not a page snowpipe wrote; choose another --out, or move it away")


def page_html(title: str, body: str, script: str = "", style: str = "") -> str:
    """A whole dailies page: the shared style and load check, plus ``style``, ``script`` and ``body``."""
    return (f'<!DOCTYPE html>\n<html lang="en"><head><meta charset="utf-8">{GENERATOR_META}'
            f'<title>{html.escape(title)}</title>'
            f"<style>{_STYLE}{style}</style><script>{_CHECK_SCRIPT}{script}</script></head>\n"
            f"<body><h1>{html.escape(title)}</h1>\n{body}\n</body></html>\n")


def write_dailies(out_dirs: Sequence[Path], dest: Path) -> Path:
    """Write ``dest/index.html`` with one card per output folder; returns its path. An
    ``index.html`` there that snowpipe did not write is refused (``check_page_folder``)."""
    dest = Path(dest)
    check_page_folder(dest)
    dest.mkdir(parents=True, exist_ok=True)
    cards: list[ShotCard] = []
    used: set[str] = set()
    for out_dir in out_dirs:
        out_dir = Path(out_dir)
        slug = unique_slug(out_dir, used)
        cards.append(_card(out_dir, dest, slug))
        log.info("dailies: %s -> %s", out_dir, dest / slug)
    index = dest / "index.html"
    write_text(index, page_html("snowpipe dailies", "\n".join(_card_html(c) for c in cards)))
    return index
