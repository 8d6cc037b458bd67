"""Atomic writes for render outputs: a reader (or a farm retry) never sees half a file.

render/ does not import snowpipe (it reads only the published USD), so it carries this small
helper rather than snowpipe.fsutil.
"""
from __future__ import annotations

import os
import secrets
from contextlib import contextmanager
from pathlib import Path
from typing import Iterator


@contextmanager
def atomic_path(final: Path) -> Iterator[Path]:
    """A temporary path beside ``final`` with the same extension, renamed onto it on success.

    The temporary is created 0666 before the umask, as a user's own file is, so the published
    file is readable by whoever the umask allows (``mkstemp`` would make it 0600).
    """
    final = Path(final)
    final.parent.mkdir(parents=True, exist_ok=True)
    while True:
        tmp = final.parent / f".{final.stem}.{secrets.token_hex(4)}.tmp{final.suffix}"
        try:
            fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666)
            break
        except FileExistsError:
            continue
    mode = os.fstat(fd).st_mode & 0o7777
    os.close(fd)
    try:
        yield tmp
        os.chmod(tmp, mode)  # a writer that replaced the file may not have kept the mode
        os.replace(tmp, final)
    finally:
        if tmp.exists():
            tmp.unlink()


def write_text(final: Path, text: str) -> None:
    with atomic_path(final) as tmp:
        tmp.write_text(text)
