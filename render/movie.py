"""H.264 movies from frames in memory, piped to the ffmpeg command-line tool."""
from __future__ import annotations

import itertools
import logging
import shutil
import subprocess
from pathlib import Path
from typing import Iterable, Sequence

import numpy as np

from render.errors import RenderError, RenderInputError
from snowpipe.plumbing.fsutil import atomic_path

log = logging.getLogger(__name__)


def make_movie(frames: Iterable[np.ndarray], fps: float, dest: Path, hold: int = 1,
               sources: Sequence[Path | str] | None = None) -> Path:
    """Encode ``frames`` (uint8 RGB, all one size) at ``fps``, each shown ``hold`` times.

    ``sources`` names the file each frame came from, so that a frame of the wrong size is
    reported by its file rather than by its place in the movie.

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
                    raise RenderInputError(_size_mismatch(dest, count, frame, (width, height), sources))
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


def _size_mismatch(dest: Path, index: int, frame: np.ndarray, size: tuple[int, int],
                   sources: Sequence[Path | str] | None) -> str:
    got = f"{frame.shape[1]}x{frame.shape[0]}"
    expected = f"{size[0]}x{size[1]}"
    if sources is not None and index < len(sources):
        return (f"{sources[index]}: {got}, but {Path(dest).name} is {expected} (the size of "
                f"{Path(sources[0]).name}); render every frame at one resolution")
    return (f"{dest}: frame {index + 1} of the movie (counting from 1) is {got}, the first is {expected}; "
            "render every frame at one resolution")
