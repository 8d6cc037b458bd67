"""Logging for farm logs: timestamped stderr lines with frame and phase, or JSON lines."""
from __future__ import annotations

import json
import logging
import sys
import threading
import time
from contextlib import contextmanager
from typing import Iterator

from snowpipe.exceptions import one_line

# Per thread: the publish thread tags its lines with the frame it writes while the main thread
# simulates the next one (snowpipe.publish.queue).
_local = threading.local()


def _context() -> dict[str, object]:
    context = getattr(_local, "context", None)
    if context is None:
        context = _local.context = {"frame": "-", "phase": "-"}
    return context


class _ContextFilter(logging.Filter):
    def filter(self, record: logging.LogRecord) -> bool:
        context = _context()
        record.frame = context["frame"]
        record.phase = context["phase"]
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
    """Tag log lines this thread emits inside the block with a frame and/or phase."""
    context = _context()
    saved = dict(context)
    if frame is not None:
        context["frame"] = frame
    if phase is not None:
        context["phase"] = phase
    try:
        yield
    finally:
        context.update(saved)


def progress_enabled() -> bool:
    """Progress bars only on an interactive stderr (never in a farm log)."""
    return sys.stderr.isatty()


#: USD warnings logged one by one from a block; the rest are counted (and logged at debug).
USD_DIAGNOSTICS_SHOWN = 5


@contextmanager
def usd_diagnostics_as_log(logger: logging.Logger, quiet: bool = False) -> Iterator[None]:
    """Route USD's own warnings (printed to stderr by default) into ``logger``.

    They become log warnings when the block succeeds; when it raises, the SnowpipeError says what
    failed and the USD diagnostics (usually the same fact, e.g. an unresolved reference) go to
    the debug log only, so a bad input costs exactly one stderr line. ``quiet`` keeps them at
    debug either way (a look ahead whose findings a later step reports).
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
        texts = [one_line(str(d.commentary)) for d in delegate.TakeUncoalescedDiagnostics()]
        level = logging.DEBUG if failed or quiet else logging.WARNING
        # An asset kit with a hundred unresolved textures is one fact, not a hundred log lines.
        for text in texts[:USD_DIAGNOSTICS_SHOWN]:
            logger.log(level, "USD: %s", text)
        if len(texts) > USD_DIAGNOSTICS_SHOWN:
            hint = ", below" if logger.isEnabledFor(logging.DEBUG) else " (all of them with -v)"
            logger.log(level, "USD: %d more warnings like these%s", len(texts) - USD_DIAGNOSTICS_SHOWN, hint)
            for text in texts[USD_DIAGNOSTICS_SHOWN:]:
                logger.debug("USD: %s", text)
        del delegate


class HeldRecords(logging.Handler):
    """The records :func:`held_warnings` kept back, to be emitted by :meth:`emit_held`."""

    def __init__(self) -> None:
        super().__init__(logging.DEBUG)
        self.records: list[logging.LogRecord] = []

    def emit(self, record: logging.LogRecord) -> None:
        self.records.append(record)

    def emit_held(self) -> None:
        """Emit the held records through their loggers' handlers, in the order they came.
        (Not ``release``: logging.Handler's own lock release has that name.)"""
        for record in self.records:
            logging.getLogger(record.name).handle(record)
        self.records.clear()


@contextmanager
def held_warnings(*names: str) -> Iterator[HeldRecords]:
    """Keep back what loggers ``names`` (and their children) log inside the block, so that a run
    refused by a later check prints only its one error line; the caller emits them (``emit_held``) once
    its checks have passed (the sim's ingest findings, e.g. animated prims or flipped faces)."""
    held = HeldRecords()
    loggers = [logging.getLogger(name) for name in names]
    saved = [logger.propagate for logger in loggers]
    for logger in loggers:
        logger.addHandler(held)
        logger.propagate = False
    try:
        yield held
    finally:
        for logger, propagate in zip(loggers, saved):
            logger.removeHandler(held)
            logger.propagate = propagate
