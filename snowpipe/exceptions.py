"""Error types. Every bad-input error names the file, key, prim path or frame at fault.

The CLI maps ``SnowpipeError`` subclasses to exit code 2 (bad input) in one place
(``snowpipe.cli``); anything else is an internal error (exit 1).
"""
from __future__ import annotations


class SnowpipeError(Exception):
    """Root of every error snowpipe raises on purpose."""

    exit_code = 2


class ConfigError(SnowpipeError):
    """shot.toml or a --set override is invalid (unknown key, wrong type, out of range)."""


class SceneError(SnowpipeError):
    """The USD scene cannot be opened, or holds nothing that collides."""


class MeshError(SceneError):
    """One prim's geometry is broken (NaN points, bad indices, no faces)."""


class OutputError(SnowpipeError):
    """The output location cannot be written, or holds something we must not overwrite."""


class CheckpointError(SnowpipeError):
    """A checkpoint is corrupt or does not match the shot and its settings."""


class ResourceError(SnowpipeError):
    """The estimated memory exceeds what is allowed or available."""


class Interrupted(SnowpipeError):
    """A signal stopped the run after a checkpoint was written."""

    exit_code = 3


class FrameAbandoned(BaseException):
    """The second SIGINT/SIGTERM abandoned the current frame; the last checkpoint is intact.

    A ``BaseException``, as ``KeyboardInterrupt`` is, because the signal handler raises it
    wherever the main thread happens to be, and code on the way that catches ``Exception``
    (logging's ``emit``, which reports and swallows errors) must not absorb it.
    """

    exit_code = 3


def one_line(text: str) -> str:
    """``text`` on one line: USD's and the bindings' messages carry newlines and tabs, and an
    error is one stderr line."""
    return " ".join(text.split())
