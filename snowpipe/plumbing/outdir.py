"""The output folder itself: make sure it can be written, and sweep what a killed run left."""
from __future__ import annotations

import re
import shutil
from pathlib import Path

from snowpipe.exceptions import OutputError
from snowpipe.plumbing.checkpoint import checkpoint_dir
from snowpipe.publish.layout import FRAMES_DIR, VDB_DIR


def prepare_out_dir(out_dir: Path) -> Path:
    """Create ``out_dir`` and probe that it takes a file; OutputError naming it otherwise."""
    out_dir = Path(out_dir)
    if out_dir.exists() and not out_dir.is_dir():
        raise OutputError(f"{out_dir}: the output path exists and is a file, not a folder")
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
        probe = out_dir / ".snowpipe-write-test"
        probe.write_text("")
        probe.unlink()
    except OSError as exc:
        raise OutputError(f"{out_dir}: the output folder cannot be written ({exc.strerror})") from None
    return out_dir


def remove_temporaries(out_dir: Path) -> None:
    """Delete what a killed run left under temporary names (never read; see fsutil.atomic_path).

    Only the names ``atomic_path`` and ``assemble`` make (``.<stem>.<random>.tmp<ext>`` and
    ``.assemble.<random>``) in OUT, OUT/frames, OUT/vdb and OUT/checkpoint are touched.
    """
    for folder in (out_dir, out_dir / FRAMES_DIR, out_dir / VDB_DIR, checkpoint_dir(out_dir)):
        if not folder.is_dir():
            continue
        for path in folder.glob(".*"):
            if path.is_dir() and path.name.startswith(".assemble."):
                shutil.rmtree(path, ignore_errors=True)
            elif path.is_file() and re.fullmatch(r"\..+\.[^.]+\.tmp(\.\w+)?", path.name):
                path.unlink(missing_ok=True)
