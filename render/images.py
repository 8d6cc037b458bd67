"""Image files through OpenImageIO: half-float EXRs with metadata, sRGB PNGs, contact sheets."""
from __future__ import annotations

import logging
import math
from pathlib import Path
from typing import Mapping, Sequence

import numpy as np
import OpenImageIO as oiio

from render.errors import RenderError
from render.files import atomic_path

log = logging.getLogger(__name__)

MetadataValue = str | int | float
TILE_WIDTH = 256  # contact sheet tile width in pixels
LABEL_HEIGHT = 22
LABEL_FONT_SIZE = 16


def linear_to_srgb(linear: np.ndarray) -> np.ndarray:
    """IEC 61966-2-1 transfer function on [0, 1]-clipped values; returns uint8."""
    x = np.clip(np.nan_to_num(linear, nan=0.0), 0.0, 1.0)
    encoded = np.where(x <= 0.0031308, 12.92 * x, 1.055 * np.power(x, 1.0 / 2.4) - 0.055)
    return np.round(encoded * 255.0).astype(np.uint8)


def _write(path: Path, pixels: np.ndarray, spec: oiio.ImageSpec) -> None:
    with atomic_path(path) as tmp:
        out = oiio.ImageOutput.create(str(tmp))
        if out is None or not out.open(str(tmp), spec):
            raise RenderError(f"{path}: cannot open for writing: {oiio.geterror()}")
        ok = out.write_image(pixels)
        out.close()
        if not ok:
            raise RenderError(f"{path}: write failed: {out.geterror()}")


def write_exr(path: Path, linear: np.ndarray, metadata: Mapping[str, MetadataValue]) -> None:
    """Half-float, zip-compressed scene-linear EXR; ``metadata`` become header attributes."""
    height, width = linear.shape[:2]
    spec = oiio.ImageSpec(width, height, 3, "half")
    spec.attribute("compression", "zip")
    for key, value in metadata.items():
        if isinstance(value, bool):
            value = int(value)
        spec.attribute(key, value if isinstance(value, (str, int, float)) else str(value))
    _write(path, np.ascontiguousarray(linear, np.float32), spec)


def write_png(path: Path, linear: np.ndarray) -> None:
    """An 8-bit sRGB preview of a scene-linear image."""
    height, width = linear.shape[:2]
    spec = oiio.ImageSpec(width, height, 3, "uint8")
    spec.attribute("oiio:ColorSpace", "sRGB")
    _write(path, linear_to_srgb(linear), spec)


def read_metadata(path: Path) -> dict[str, MetadataValue]:
    spec = oiio.ImageInput.open(str(path))
    if spec is None:
        raise RenderError(f"{path}: cannot read: {oiio.geterror()}")
    try:
        return {attr.name: attr.value for attr in spec.spec().extra_attribs}
    finally:
        spec.close()


def _tile(path: Path, label: str) -> oiio.ImageBuf:
    source = oiio.ImageBuf(str(path))
    spec = source.spec()
    height = max(1, round(spec.height * TILE_WIDTH / spec.width))
    scaled = oiio.ImageBufAlgo.resize(source, roi=oiio.ROI(0, TILE_WIDTH, 0, height, 0, 1, 0, 3))
    tile = oiio.ImageBuf(oiio.ImageSpec(TILE_WIDTH, height + LABEL_HEIGHT, 3, "uint8"))
    oiio.ImageBufAlgo.paste(tile, 0, 0, 0, 0, scaled)
    # render_text uses the fonts OIIO bundles (DroidSans), so no system font is needed.
    if not oiio.ImageBufAlgo.render_text(tile, 6, height + LABEL_HEIGHT - 6, label, LABEL_FONT_SIZE,
                                         "DroidSans", (1.0, 1.0, 1.0)):
        log.warning("contact sheet: label %r not drawn: %s", label, oiio.geterror())
    return tile


def contact_sheet(path: Path, tiles: Sequence[tuple[Path, str]], columns: int = 4) -> None:
    """A labelled grid of PNG previews, written as one sRGB PNG."""
    if not tiles:
        raise RenderError(f"{path}: no frames to put on a contact sheet")
    bufs = [_tile(p, label) for p, label in tiles]
    columns = min(columns, len(bufs))
    rows = math.ceil(len(bufs) / columns)
    cell_h = max(b.spec().height for b in bufs)
    sheet = oiio.ImageBuf(oiio.ImageSpec(columns * TILE_WIDTH, rows * cell_h, 3, "uint8"))
    for i, buf in enumerate(bufs):
        oiio.ImageBufAlgo.paste(sheet, (i % columns) * TILE_WIDTH, (i // columns) * cell_h, 0, 0, buf)
    spec = sheet.spec()
    spec.attribute("oiio:ColorSpace", "sRGB")
    _write(path, sheet.get_pixels(oiio.UINT8), spec)
