"""Logging for farm logs: timestamped stderr lines with frame and phase, or JSON lines."""
from __future__ import annotations

import json
import logging
import sys
import time
from contextlib import contextmanager
from typing import Iterator

_context: dict[str, object] = {"frame": "-", "phase": "-"}


class _ContextFilter(logging.Filter):
    def filter(self, record: logging.LogRecord) -> bool:
        record.frame = _context["frame"]
        record.phase = _context["phase"]
        return True


class _JsonFormatter(logging.Formatter):
    def format(self, record: logging.LogRecord) -> str:
        return json.dumps(
            {
                "time": time.strftime("%Y-%m-%dT%H:%M:%S", time.gmtime(record.created))
                + f".{int(record.msecs):03d}Z",
                "level": record.levelname,
                "logger": record.name,
                "frame": record.frame,
                "phase": record.phase,
                "message": record.getMessage(),
            }
        )


def setup_logging(verbosity: int = 0, log_json: bool = False) -> None:
    """Configure the root 'snowpipe' and 'render' loggers; -v/-q map to verbosity +1/-1."""
    level = logging.INFO - 10 * verbosity
    handler = logging.StreamHandler(sys.stderr)
    handler.addFilter(_ContextFilter())
    if log_json:
        handler.setFormatter(_JsonFormatter())
    else:
        handler.setFormatter(
            logging.Formatter(
                "%(asctime)s %(levelname)-7s [frame %(frame)s] [%(phase)s] %(name)s: %(message)s",
                datefmt="%Y-%m-%dT%H:%M:%S",
            )
        )
    for name in ("snowpipe", "render"):
        logger = logging.getLogger(name)
        logger.handlers[:] = [handler]
        logger.setLevel(max(logging.DEBUG, min(logging.CRITICAL, level)))
        logger.propagate = False


@contextmanager
def log_context(frame: object = None, phase: str | None = None) -> Iterator[None]:
    """Tag log lines emitted inside the block with a frame and/or phase."""
    saved = dict(_context)
    if frame is not None:
        _context["frame"] = frame
    if phase is not None:
        _context["phase"] = phase
    try:
        yield
    finally:
        _context.update(saved)


def progress_enabled() -> bool:
    """Progress bars only on an interactive stderr (never in a farm log)."""
    return sys.stderr.isatty()


@contextmanager
def usd_diagnostics_as_log(logger: logging.Logger) -> Iterator[None]:
    """Route USD's own warnings (printed to stderr by default) into ``logger``.

    They become log warnings when the block succeeds; when it raises, the SnowpipeError says what
    failed and the USD diagnostics (usually the same fact, e.g. an unresolved reference) go to
    the debug log only, so a bad input costs exactly one stderr line.
    """
    from pxr import UsdUtils

    delegate = UsdUtils.CoalescingDiagnosticDelegate()
    failed = False
    try:
        yield
    except BaseException:
        failed = True
        raise
    finally:
        for diagnostic in delegate.TakeUncoalescedDiagnostics():
            text = " ".join(str(diagnostic.commentary).split())
            logger.log(logging.DEBUG if failed else logging.WARNING, "USD: %s", text)
        del delegate
