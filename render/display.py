"""Display-referred outputs of a rendered shot: tone-mapped PNGs and movies with a burn-in.

The scene-linear EXRs are the source; everything here goes through one exposure per shot
(:mod:`render.tonemap`), metered from the last buildup frame, whose sidecar carries the meter.
A PNG records the exposure it was made with (``snowpipe:exposure``), so a re-metered shot
remakes its PNGs, and with them its movies and contact sheet.

Movies hold each buildup frame long enough that the buildup plays for at least
:data:`MIN_BUILDUP_SECONDS`; the turntable plays one frame per orbit step (the page loops it).
Each movie frame carries a burn-in along its top: shot and sequence on the left, frame number
(and a turntable's angle) on the right.
"""
from __future__ import annotations

import json
import logging
import math
from pathlib import Path
from typing import Any, Iterator, Mapping

import numpy as np

from render import camera, images, tonemap
from render.errors import RenderError
from render.movie import make_movie

log = logging.getLogger(__name__)

MIN_BUILDUP_SECONDS = 4.0
BURN_IN_DARKEN = 0.35  # the band under the burn-in text keeps this much of the picture


def frame_stem(sequence: str, number: int) -> str:
    return f"{sequence}.{number:04d}"


def matte_stem(sequence: str, number: int) -> str:
    """The snow matte PNG beside ``<sequence>.NNNN.exr``: ``<sequence>_snowmatte.NNNN``."""
    return f"{sequence}_snowmatte.{number:04d}"


def shot_title(manifest: Mapping[str, Any], fallback: str) -> str:
    """The shot's name as pages and burn-ins show it: ``demo (preview)`` for the exposure
    preview, which shares the full simulation's shot name (render.json's metadata, from stats.json)."""
    meta = manifest.get("metadata", {})
    name = str(meta.get("snowpipe:shot", fallback))
    return f"{name} (preview)" if meta.get("snowpipe:method") == "exposure" else name


def read_sidecar(path: Path) -> dict[str, Any] | None:
    try:
        data = json.loads(Path(path).read_text())
    except (OSError, ValueError):
        return None
    return data if isinstance(data, dict) else None


def exposure_of(render_dir: Path, manifest: Mapping[str, Any]) -> tonemap.Exposure | None:
    """The shot's exposure, from its last buildup frame; None until that frame is rendered."""
    last = int(manifest["last_frame"])
    stem = frame_stem("buildup", last)
    sidecar = read_sidecar(Path(render_dir) / f"{stem}.json")
    if sidecar is None or not (Path(render_dir) / f"{stem}.exr").is_file():
        return None
    return tonemap.shot_exposure(sidecar.get("meter"), stem, manifest.get("settings", {}))


def _exposure_tag(exposure: tonemap.Exposure) -> str:
    return str(exposure.attributes()["snowpipe:exposure"])


def display_png_stale(exr: Path, png: Path, exposure: tonemap.Exposure) -> bool:
    if not png.is_file() or png.stat().st_mtime_ns < exr.stat().st_mtime_ns:
        return True
    try:
        made_with = images.read_metadata(png).get("snowpipe:exposure")
    except RenderError:
        return True
    return str(made_with) != _exposure_tag(exposure)


def write_display_png(exr: Path, png: Path, exposure: tonemap.Exposure,
                      linear: np.ndarray | None = None) -> Path:
    """``png``: the tone-mapped sRGB preview of ``exr`` (or of ``linear``, its pixels in memory).

    ``linear`` is first rounded to the EXR's half floats, so that a PNG made as its frame renders
    and one made later from the EXR (another render chunk, a new exposure) are the same bytes.
    """
    if linear is None:
        linear, _ = images.read_exr(exr)
    else:
        linear = np.asarray(linear, np.float32)[..., :3].astype(np.float16).astype(np.float32)
    attributes = {k: str(v) for k, v in exposure.attributes().items()}
    images.write_uint8(png, tonemap.to_display(linear, exposure.factor), attributes)
    return png


def refresh_display_pngs(render_dir: Path, stems: list[str], exposure: tonemap.Exposure) -> int:
    """Remake every stale PNG of ``stems`` (whose EXRs exist); returns how many were written."""
    written = 0
    for stem in stems:
        exr, png = render_dir / f"{stem}.exr", render_dir / f"{stem}.png"
        if exr.is_file() and display_png_stale(exr, png, exposure):
            write_display_png(exr, png, exposure)
            written += 1
    if written:
        log.info("%s: %d PNGs tone-mapped (%s, exposure %.4g from %s)", render_dir, written,
                 tonemap.CURVE_NAME, exposure.factor, exposure.source)
    return written


def buildup_hold(frame_count: int, fps: float) -> int:
    """Movie frames per buildup frame, so that the buildup lasts >= MIN_BUILDUP_SECONDS."""
    return max(1, math.ceil(MIN_BUILDUP_SECONDS * fps / max(1, frame_count) - 1e-9))


def turntable_angle(number: int, numbers: list[int]) -> float:
    """Orbit angle (degrees) of turntable frame ``number`` of the sequence ``numbers``."""
    return camera.turntable_angle(number - numbers[0], len(numbers))


def frame_label(sequence: str, number: int, numbers: list[int]) -> str:
    """The burn-in's right-hand text: the frame number (and the orbit angle of a turntable)."""
    if sequence == "turntable":
        return f"frame {number:04d} · {turntable_angle(number, numbers):.0f}°"
    return f"frame {number:04d}"


def burn_in(pixels: np.ndarray, left: str, right: str) -> np.ndarray:
    """``pixels`` with a darkened band along the top holding ``left`` and ``right`` text (the
    top, because players lay their controls over the bottom)."""
    height, width = pixels.shape[:2]
    size = max(10, round(height / 24))
    band = size + 8
    out = np.array(pixels[..., :3], dtype=np.uint8)
    out[:band] = (out[:band] * BURN_IN_DARKEN).astype(np.uint8)
    baseline = band - 5
    out = images.draw_text(out, 5, baseline, left, size)
    return images.draw_text(out, width - 5, baseline, right, size, align="right")


def movie_frames(render_dir: Path, sequence: str, numbers: list[int], exposure: tonemap.Exposure,
                 shot: str) -> Iterator[np.ndarray]:
    """Tone-mapped, burnt-in frames of one sequence, from its EXRs."""
    for number in numbers:
        linear, _ = images.read_exr(render_dir / f"{frame_stem(sequence, number)}.exr")
        yield burn_in(tonemap.to_display(linear, exposure.factor), f"{shot} · {sequence}",
                      frame_label(sequence, number, numbers))


def write_movie(render_dir: Path, sequence: str, numbers: list[int], exposure: tonemap.Exposure,
                shot: str, fps: float, dest: Path) -> Path:
    """``dest``: the sequence as H.264 with burn-in; buildup frames held (:func:`buildup_hold`)."""
    hold = buildup_hold(len(numbers), fps) if sequence == "buildup" else 1
    sources = [Path(render_dir) / f"{frame_stem(sequence, n)}.exr" for n in numbers]
    return make_movie(movie_frames(render_dir, sequence, numbers, exposure, shot), fps, dest, hold, sources)
