"""Atomic file publishing: a reader never sees a half-written file under its final name.

Every published file goes through :func:`atomic_path`, so it is also the one place where a full
disk is recognised: whatever the writer (USD, OpenVDB, OpenImageIO, numpy) reports when it runs
out of space, the error names the file and says "no space left on device".
"""
from __future__ import annotations

import errno
import os
import secrets
from contextlib import contextmanager
from pathlib import Path
from typing import Any, Iterator

from snowpipe.exceptions import OutputError

#: A write that failed with less than this free on its file system failed for want of space: the
#: writers buffer far less than this (USD and OpenVDB write through stdio/iostream buffers of
#: kilobytes), so a failing write leaves the device within a buffer of full.
FULL_DEVICE_SLACK_BYTES = 1024**2

#: The mode a new file gets before the umask (and a folder's default ACL) is applied: what
#: ``open(..., "w")`` gives, so a published file is as readable as any file the user makes.
NEW_FILE_MODE = 0o666


def fsync_path(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def create_temporary(final: Path, suffix: str) -> tuple[Path, int]:
    """Create ``.<stem>.<random>.tmp<suffix>`` beside ``final``; return it and the mode it got.

    The file is created with :data:`NEW_FILE_MODE`, so the kernel applies the process umask
    and any default ACL of the folder (0644 under umask 0022, 0664 under 0002), exactly as
    for a file the user creates. ``tempfile.mkstemp`` would make it 0600, and the rename
    would publish it unreadable to everyone else.
    """
    while True:
        tmp = final.parent / f".{final.stem}.{secrets.token_hex(4)}.tmp{suffix}"
        try:
            fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, NEW_FILE_MODE)
        except FileExistsError:
            continue
        try:
            return tmp, os.fstat(fd).st_mode & 0o7777
        finally:
            os.close(fd)


def restore_mode(path: Path, mode: int) -> None:
    """Give ``path`` back the mode its temporary was created with.

    Writers that replace the file themselves (USD saves through a sibling temporary) may not
    keep the mode; a file system without POSIX modes refuses chmod, and then keeps its own.
    """
    try:
        os.chmod(path, mode)
    except OSError as exc:
        if exc.errno not in (errno.EPERM, errno.ENOTSUP, errno.EROFS):
            raise


@contextmanager
def atomic_path(final: Path | str, suffix: str | None = None) -> Iterator[Path]:
    """Yield a temporary path beside ``final``; on success fsync it and rename it into place.

    The temporary name keeps the final extension (USD and OpenVDB pick their format from it).
    The published file has the mode the umask gives a new file (see ``create_temporary``).
    On any exception the temporary file is removed and ``final`` is left untouched.
    """
    final = Path(final)
    ext = suffix if suffix is not None else "".join(final.suffixes[-1:])
    try:
        final.parent.mkdir(parents=True, exist_ok=True)  # a file in the way, or /proc: bad input
        tmp, mode = create_temporary(final, ext)
    except OSError as exc:
        raise _write_error(final, exc) from exc
    try:
        yield tmp
        restore_mode(tmp, mode)
        fsync_path(tmp)
        os.replace(tmp, final)
        dir_fd = os.open(final.parent, os.O_RDONLY)
        try:
            os.fsync(dir_fd)
        finally:
            os.close(dir_fd)
    except Exception as exc:
        # Checked while the partial temporary still holds its space: the device is full now.
        if _out_of_space(tmp, exc):
            raise OutputError(f"{final}: cannot write: no space left on device") from exc
        raise
    finally:
        if tmp.exists():
            tmp.unlink()


def _out_of_space(path: Path, exc: BaseException) -> bool:
    """Whether the write of ``path`` that raised ``exc`` failed because its device is full: the
    error says so (ENOSPC, or a writer's text of it), or the file system has (almost) no room."""
    if isinstance(exc, OSError) and exc.errno in (errno.ENOSPC, errno.EDQUOT):
        return True
    if "no space left on device" in str(exc).lower():
        return True
    try:
        st = os.statvfs(path.parent)
    except OSError:
        return False
    free_blocks = st.f_bfree if os.geteuid() == 0 else st.f_bavail  # root may use the reserve
    return free_blocks * st.f_frsize < FULL_DEVICE_SLACK_BYTES


def _write_error(final: Path, exc: OSError) -> OutputError:
    reason = "no space left on device" if exc.errno in (errno.ENOSPC, errno.EDQUOT) else (exc.strerror or str(exc))
    return OutputError(f"{final}: cannot write: {reason}")


def atomic_write_text(final: Path | str, text: str) -> None:
    with atomic_path(final) as tmp:
        tmp.write_text(text)


def atomic_write_bytes(final: Path | str, data: bytes) -> None:
    with atomic_path(final) as tmp:
        tmp.write_bytes(data)


def json_default(value: Any) -> Any:
    """``json.dumps(default=...)`` for numpy scalars/arrays and paths in stats and checkpoints."""
    import numpy as np

    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, Path):
        return value.as_posix()
    raise TypeError(f"{type(value).__name__} is not JSON-serialisable")
