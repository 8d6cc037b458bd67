"""H.264 movies from frames in memory, piped to the ffmpeg command-line tool."""
from __future__ import annotations

import itertools
import logging
import shutil
import subprocess
from pathlib import Path
from typing import Iterable

import numpy as np

from render.errors import RenderError, RenderInputError
from snowpipe.plumbing.fsutil import atomic_path

log = logging.getLogger(__name__)


def make_movie(frames: Iterable[np.ndarray], fps: float, dest: Path, hold: int = 1) -> Path:
    """Encode ``frames`` (uint8 RGB, all one size) at ``fps``, each shown ``hold`` times.

    yuv420p keeps the movie playable in browsers and QuickTime; it needs even dimensions,
    so odd sizes are padded by one pixel rather than scaled. A keyframe every second keeps
    seeking in a browser quick.
    """
    ffmpeg = shutil.which("ffmpeg")
    if ffmpeg is None:
        raise RenderError("ffmpeg not found on PATH [hint: install ffmpeg]")
    frames = iter(frames)
    first = next(frames, None)
    if first is None:
        raise RenderError(f"{dest}: no frames to encode")
    height, width = first.shape[:2]
    with atomic_path(dest) as tmp:
        command = [
            ffmpeg, "-y", "-loglevel", "error", "-f", "rawvideo", "-pix_fmt", "rgb24",
            "-s", f"{width}x{height}", "-framerate", f"{fps:g}", "-i", "-",
            "-vf", "pad=ceil(iw/2)*2:ceil(ih/2)*2", "-c:v", "libx264", "-pix_fmt", "yuv420p",
            "-g", str(max(1, round(fps))), "-r", f"{fps:g}", "-movflags", "+faststart", str(tmp),
        ]
        proc = subprocess.Popen(command, stdin=subprocess.PIPE, stderr=subprocess.PIPE)
        assert proc.stdin is not None
        count = 0
        try:
            for frame in itertools.chain([first], frames):
                if frame.shape[:2] != (height, width):
                    # The render folder holds frames of two resolutions (a later --res on some).
                    raise RenderInputError(f"{dest}: frame {count} is {frame.shape[1]}x{frame.shape[0]}, the movie "
                                           f"is {width}x{height}; render every frame at one resolution")
                data = np.ascontiguousarray(frame[..., :3], np.uint8).tobytes()
                for _ in range(max(1, int(hold))):
                    proc.stdin.write(data)
                count += 1
            proc.stdin.close()
        except BrokenPipeError:
            pass
        except BaseException:
            proc.kill()
            proc.wait()
            raise
        stderr = proc.stderr.read().decode(errors="replace") if proc.stderr else ""
        if proc.wait() != 0:
            raise RenderError(f"{dest}: ffmpeg failed: {stderr.strip().splitlines()[-1:] or proc.returncode}")
    log.info("wrote %s (%d frames, each held %d)", dest, count, hold)
    return dest
