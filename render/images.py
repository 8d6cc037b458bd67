"""Image files through OpenImageIO: half-float EXRs with a snow matte, 8-bit PNGs, text, contact sheets."""
from __future__ import annotations

import logging
import math
from pathlib import Path
from typing import Mapping, Sequence

import numpy as np
import OpenImageIO as oiio

from render.errors import RenderError
from snowpipe.plumbing.fsutil import atomic_path

log = logging.getLogger(__name__)

MetadataValue = str | int | float
TILE_WIDTH = 256  # contact sheet tile width in pixels
LABEL_HEIGHT = 22
LABEL_FONT_SIZE = 16
FONT = "DroidSans"  # bundled with OpenImageIO, so no system font is needed
#: The snow matte's EXR channel: layer "snow", alpha (Nuke shows it as snow.alpha).
MATTE_CHANNEL = "snow.A"


def write_pixels(path: Path, pixels: np.ndarray, spec: oiio.ImageSpec) -> None:
    """``pixels`` as described by ``spec``, written atomically (the format from the extension).
    An EXR gets no capture date unless ``spec`` names one, so that rendering the same published
    frame again writes the same bytes (OpenEXR's writer otherwise stamps the clock).
    @throw RenderError naming ``path`` when OpenImageIO cannot write it."""
    if not spec.getattribute("DateTime"):
        spec.attribute("DateTime", "")
    with atomic_path(path) as tmp:
        out = oiio.ImageOutput.create(str(tmp))
        if out is None or not out.open(str(tmp), spec):
            raise RenderError(f"{path}: cannot open for writing: {oiio.geterror()}")
        ok = out.write_image(pixels)
        out.close()
        if not ok:
            raise RenderError(f"{path}: write failed: {out.geterror()}")


def _set_attributes(spec: oiio.ImageSpec, metadata: Mapping[str, MetadataValue]) -> None:
    for key, value in metadata.items():
        if isinstance(value, bool):
            value = int(value)
        spec.attribute(key, value if isinstance(value, (str, int, float)) else str(value))


def write_exr(path: Path, linear: np.ndarray, metadata: Mapping[str, MetadataValue],
              matte: np.ndarray | None = None) -> None:
    """Half-float, zip-compressed scene-linear EXR; ``metadata`` become header attributes.

    ``matte`` ``(H, W)`` in [0, 1] is the snow's coverage, written as channel :data:`MATTE_CHANNEL`.
    """
    height, width = linear.shape[:2]
    channels = [np.asarray(linear, np.float32)[..., :3]]
    names = ["R", "G", "B"]
    if matte is not None:
        channels.append(np.asarray(matte, np.float32)[..., None])
        names.append(MATTE_CHANNEL)
    spec = oiio.ImageSpec(width, height, len(names), "half")
    spec.channelnames = tuple(names)
    spec.attribute("compression", "zip")
    _set_attributes(spec, metadata)
    write_pixels(path, np.ascontiguousarray(np.concatenate(channels, axis=-1)), spec)


def read_exr(path: Path) -> tuple[np.ndarray, np.ndarray | None]:
    """``(rgb (H, W, 3) float32, snow matte (H, W) or None)`` of a :func:`write_exr` file."""
    buf = oiio.ImageBuf(str(path))
    if buf.has_error:
        raise RenderError(f"{path}: cannot read: {buf.geterror()}")
    pixels = buf.get_pixels(oiio.FLOAT)
    names = list(buf.spec().channelnames)
    rgb = np.stack([pixels[..., names.index(c)] for c in ("R", "G", "B")], axis=-1)
    matte = pixels[..., names.index(MATTE_CHANNEL)] if MATTE_CHANNEL in names else None
    return rgb, matte


def write_uint8(path: Path, pixels: np.ndarray, metadata: Mapping[str, MetadataValue] | None = None,
                color_space: str = "sRGB") -> None:
    """An 8-bit image (PNG by extension), ``(H, W)`` or ``(H, W, C)``, written atomically."""
    pixels = np.ascontiguousarray(pixels, np.uint8)
    if pixels.ndim == 2:  # OIIO reads a 2D array as rows of interleaved channels
        pixels = pixels[..., None]
    height, width, channels = pixels.shape
    spec = oiio.ImageSpec(width, height, channels, "uint8")
    if color_space:
        spec.attribute("oiio:ColorSpace", color_space)
    _set_attributes(spec, metadata or {})
    write_pixels(path, pixels, spec)


def read_uint8(path: Path) -> np.ndarray:
    """``(H, W, C)`` uint8 pixels of an 8-bit image."""
    buf = oiio.ImageBuf(str(path))
    if buf.has_error:
        raise RenderError(f"{path}: cannot read: {buf.geterror()}")
    return buf.get_pixels(oiio.UINT8)


def read_metadata(path: Path) -> dict[str, MetadataValue]:
    spec = oiio.ImageInput.open(str(path))
    if spec is None:
        raise RenderError(f"{path}: cannot read: {oiio.geterror()}")
    try:
        return {attr.name: attr.value for attr in spec.spec().extra_attribs}
    finally:
        spec.close()


def image_size(path: Path) -> tuple[int, int] | None:
    """``(width, height)`` from the file's header alone, or None when it cannot be read."""
    image = oiio.ImageInput.open(str(path))
    if image is None:
        oiio.geterror()  # clear it: an unreadable file is the caller's case, not an error here
        return None
    try:
        spec = image.spec()
        return spec.width, spec.height
    finally:
        image.close()


def draw_text(pixels: np.ndarray, x: int, y: int, text: str, size: int,
              color: tuple[float, float, float] = (1.0, 1.0, 1.0), align: str = "left",
              shadow: int = 0) -> np.ndarray:
    """``pixels`` (uint8 RGB) with ``text`` drawn at baseline ``y``; ``align``: left, center, right."""
    buf = oiio.ImageBuf(oiio.ImageSpec(pixels.shape[1], pixels.shape[0], 3, "uint8"))
    buf.set_pixels(buf.roi, np.ascontiguousarray(pixels[..., :3], np.uint8))
    if not oiio.ImageBufAlgo.render_text(buf, int(x), int(y), text, int(size), FONT, color,
                                         alignx=align, shadow=shadow):
        log.warning("text %r not drawn: %s", text, oiio.geterror())
    return buf.get_pixels(oiio.UINT8)


def _tile(path: Path, label: str) -> np.ndarray:
    source = oiio.ImageBuf(str(path))
    spec = source.spec()
    height = max(1, round(spec.height * TILE_WIDTH / spec.width))
    scaled = oiio.ImageBufAlgo.resize(source, roi=oiio.ROI(0, TILE_WIDTH, 0, height, 0, 1, 0, 3))
    tile = np.zeros((height + LABEL_HEIGHT, TILE_WIDTH, 3), np.uint8)
    tile[:height] = scaled.get_pixels(oiio.UINT8)[..., :3]
    return draw_text(tile, 6, height + LABEL_HEIGHT - 6, label, LABEL_FONT_SIZE)


def contact_sheet(path: Path, groups: Sequence[Sequence[tuple[Path, str]]], columns: int = 4) -> None:
    """A labelled grid of PNG previews, written as one sRGB PNG.

    Each group (one sequence) starts on a new row, leaving the rest of its last row empty, so
    no row mixes two sequences and a reader finds each sequence in its own band.
    """
    groups = [list(group) for group in groups if group]
    if not groups:
        raise RenderError(f"{path}: no frames to put on a contact sheet")
    columns = min(columns, max(len(group) for group in groups))
    placed: list[tuple[int, int, np.ndarray]] = []  # row, column, cell
    row = 0
    for group in groups:
        for i, (tile_path, label) in enumerate(group):
            placed.append((row + i // columns, i % columns, _tile(tile_path, label)))
        row += math.ceil(len(group) / columns)
    cell_h = max(cell.shape[0] for _, _, cell in placed)
    sheet = np.zeros((row * cell_h, columns * TILE_WIDTH, 3), np.uint8)
    for r, c, cell in placed:
        sheet[r * cell_h:r * cell_h + cell.shape[0], c * TILE_WIDTH:(c + 1) * TILE_WIDTH] = cell
    write_uint8(path, sheet)
