"""The output folder itself: refuse one whose published names would overwrite what the user has,
make sure it can be written, and sweep what a killed run left."""
from __future__ import annotations

import re
import shutil
from pathlib import Path
from typing import Iterable

from snowpipe.exceptions import OutputError
from snowpipe.plumbing.checkpoint import CHECKPOINT_DIR, checkpoint_dir, manifest_path
from snowpipe.plumbing.lock import LOCK_DIR, PUBLISHING_MARK
from snowpipe.publish.layout import (DEPTH_DIR, DRIFT_DIR, FRAMES_DIR, SHOT_LAYER_NAME, SNOW_LAYER_NAME,
                                     STATS_NAME, VDB_DIR, stats_path)

#: What a sim writes at OUT's top level (snow.usda's value-clip layers beside it): a folder that
#: holds any of these without snowpipe having written it is refused, not overwritten.
PUBLISHED_NAMES: tuple[str, ...] = (
    SNOW_LAYER_NAME, "snow.topology.usda", "snow.manifest.usda", SHOT_LAYER_NAME, STATS_NAME,
    FRAMES_DIR, VDB_DIR, DEPTH_DIR, DRIFT_DIR, CHECKPOINT_DIR)


def written_by_snowpipe(out_dir: Path) -> bool:
    """Whether ``out_dir`` shows a sim's own marks: a checkpoint manifest, a stats.json naming
    its snowpipe version, or the publishing mark a sim leaves from its first frame publish. (Not
    the lock folder: any verb makes one, in any folder it is pointed at.)"""
    out_dir = Path(out_dir)
    if manifest_path(out_dir).is_file() or (out_dir / PUBLISHING_MARK).is_file():
        return True
    try:
        return '"snowpipe_version"' in stats_path(out_dir).read_text(errors="replace")
    except OSError:
        return False


def check_output_folder(out_dir: Path, scene_layers: Iterable[Path], restart: bool) -> None:
    """Refuse (OutputError) an ``out_dir`` whose published names would overwrite what the user
    has: a layer of the scene itself, files snowpipe did not write, or, without ``restart``,
    frames published with no checkpoint left to tell their settings."""
    out_dir = Path(out_dir).absolute()
    if not out_dir.is_dir():
        return
    targets = [out_dir / name for name in PUBLISHED_NAMES]
    for layer in scene_layers:
        layer = Path(layer).absolute()
        if any(layer == t or t in layer.parents for t in targets):
            raise OutputError(f"{out_dir}: the output folder would overwrite {layer}, a layer of the scene; "
                              f"choose another --out")
    present = [t.name for t in targets if t.exists()]
    if not present:
        return
    if not written_by_snowpipe(out_dir):
        raise OutputError(f"{out_dir}: holds {', '.join(present)}, which snowpipe did not write; choose an "
                          f"empty or new --out, or move them away")
    if not restart and not manifest_path(out_dir).is_file() and any(
            (out_dir / name).exists() for name in (FRAMES_DIR, SNOW_LAYER_NAME)):
        raise OutputError(f"{out_dir}: holds published frames but no checkpoint to check their settings "
                          f"against; rerun with --restart to replace them, or use another --out")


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


def remove_if_untouched(out_dir: Path) -> None:
    """Remove ``out_dir`` if it holds nothing but the lock folder: a run refused before it wrote
    anything leaves no empty output folder behind."""
    out_dir = Path(out_dir)
    try:
        entries = list(out_dir.iterdir())
    except OSError:
        return
    if all(entry.name == LOCK_DIR and entry.is_dir() for entry in entries):
        shutil.rmtree(out_dir, ignore_errors=True)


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
