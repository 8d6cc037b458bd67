"""H.264 movies from numbered PNG sequences, through the ffmpeg command-line tool."""
from __future__ import annotations

import logging
import shutil
import subprocess
from pathlib import Path

from render.errors import RenderError
from render.files import atomic_path

log = logging.getLogger(__name__)


def make_movie(pattern: Path, first_number: int, fps: float, dest: Path) -> Path:
    """Encode ``pattern`` (e.g. ``render/turntable.%04d.png``) from ``first_number`` on.

    yuv420p keeps the movie playable in browsers and QuickTime; it needs even dimensions,
    so odd sizes are padded by one pixel rather than scaled.
    """
    ffmpeg = shutil.which("ffmpeg")
    if ffmpeg is None:
        raise RenderError("ffmpeg not found on PATH [hint: install ffmpeg]")
    with atomic_path(dest) as tmp:
        command = [
            ffmpeg, "-y", "-loglevel", "error", "-framerate", f"{fps:g}", "-start_number", str(first_number),
            "-i", str(pattern), "-vf", "pad=ceil(iw/2)*2:ceil(ih/2)*2",
            "-c:v", "libx264", "-pix_fmt", "yuv420p", "-r", f"{fps:g}", "-movflags", "+faststart", str(tmp),
        ]
        result = subprocess.run(command, capture_output=True, text=True, check=False)
        if result.returncode != 0:
            raise RenderError(f"{dest}: ffmpeg failed: {result.stderr.strip().splitlines()[-1:] or result.returncode}")
    log.info("wrote %s", dest)
    return dest
