"""Published files and folders get the mode the umask gives (issue 14), for every writer.

The expected modes are POSIX's: a new file is 0666 and a new folder 0777, less the umask
(0644/0755 under 0022, 0664/0775 under 0002). Nothing snowpipe publishes is executable.
"""
from __future__ import annotations

import os
import stat
import subprocess
import sys
from pathlib import Path

import pytest
from pxr import Sdf

from snowpipe.plumbing.fsutil import atomic_path, atomic_write_text

REPO = Path(__file__).resolve().parents[1]
DEMO = REPO / "shots" / "demo"
TINY = ["--set", "grid.resolution=24", "--set", "shot.frames=[1,3]", "--threads", "2"]
RENDER = ["--res", "16", "--spp", "1", "--turntable", "1"]


def wrong_modes(root: Path, umask: int, since: set[Path] = frozenset()) -> list[str]:
    """Entries under ``root`` (``root`` included, ``since`` excluded) whose mode is not the
    umask's, as 'path: 0600 (want 0644)'."""
    wrong = []
    for path in [root, *sorted(root.rglob("*"))]:
        if path in since:
            continue
        want = (0o777 if path.is_dir() else 0o666) & ~umask
        mode = stat.S_IMODE(path.lstat().st_mode)
        if mode != want:
            wrong.append(f"{path.relative_to(root.parent)}: {mode:04o} (want {want:04o})")
    return wrong


def run_verb(umask: int, *argv: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "snowpipe", *argv], cwd=REPO, capture_output=True, text=True,
                          timeout=600, preexec_fn=lambda: os.umask(umask))


@pytest.mark.parametrize("umask", [0o022, 0o002, 0o077])
def test01_atomic_writes_get_the_umask_mode(tmp_path: Path, umask: int) -> None:
    """Plain writes, a USD layer Export (which saves through its own temporary) and a binary
    file (what the renderer writes through the same helper) all publish 0666 & ~umask."""
    old = os.umask(umask)
    try:
        atomic_write_text(tmp_path / "a" / "plain.txt", "x")
        layer = Sdf.Layer.CreateAnonymous(".usda")
        with atomic_path(tmp_path / "a" / "layer.usda") as tmp:
            assert layer.Export(str(tmp))
        with atomic_path(tmp_path / "a" / "image.png") as tmp:
            tmp.write_bytes(b"png")
    finally:
        os.umask(old)
    assert wrong_modes(tmp_path / "a", umask) == []


@pytest.mark.parametrize("umask", [0o022, 0o002])
def test02_sim_render_and_dailies_publish_with_the_umask(tmp_path: Path, umask: int) -> None:
    out = tmp_path / "out"
    sim = run_verb(umask, "sim", str(DEMO), "--out", str(out), *TINY)
    assert sim.returncode == 0, sim.stderr
    assert (out / "checkpoint" / "manifest.json").is_file()
    assert wrong_modes(out, umask) == [], "sim"
    before = set(out.rglob("*"))
    render = run_verb(umask, "render", str(DEMO), "--out", str(out), *TINY, *RENDER)
    assert render.returncode == 0, render.stderr
    assert (out / "render" / "turntable.mp4").is_file() and (out / "render" / "buildup.0003.exr").is_file()
    assert wrong_modes(out / "render", umask) == [], "render"
    dailies = run_verb(umask, "dailies", str(out), "--out", str(out / "dailies"))
    assert dailies.returncode == 0, dailies.stderr
    assert wrong_modes(out / "dailies", umask) == [], "dailies"
    assert wrong_modes(out, umask, before) == [], "everything the three verbs wrote"
