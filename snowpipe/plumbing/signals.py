"""Graceful SIGTERM / SIGINT for long runs, and the test hook that SIGKILLs at a named point.

A farm scheduler stops a task with SIGTERM; an artist presses Ctrl-C (SIGINT). Inside
:func:`graceful_stop`, the first such signal only sets a flag: ``snowpipe sim`` checks it after
each frame's publish and checkpoint, and stops with ``Interrupted`` (exit code 3), so the last
checkpoint always describes the last published frame. The native ``simulate_frame`` releases
the GIL and polls Python's signal handlers between flushes (every 256 propagations), so the
handler runs within a fraction of a second even in the middle of a native frame.
A second signal abandons the current frame at once: the handler raises ``FrameAbandoned`` (a
``BaseException``); every output goes through ``atomic_path`` and the checkpoint manifest is
renamed last, so an abandoned frame leaves no partial file under a final name. A previous
frame still publishing on the publish thread (``snowpipe.publish.queue``) stops at its next
step, after the file it is writing, and writes no checkpoint.

``SNOWPIPE_TEST_KILL_AT=<point>:<frame>`` (tests only) makes the process SIGKILL itself when
it reaches ``<point>`` for ``<frame>``: ``publish`` (between a frame's VDB and its USD layer),
``checkpoint`` (checkpoint data written, manifest not yet renamed), ``assemble`` (before the
value-clip assembly; frame = the last frame published) or ``trace`` (about 50 ms into the native
simulate_frame of that frame, from a timer thread, so the kill lands inside tracing, once the
previous frame's publish and checkpoint, which otherwise overlap it, are done).
``SNOWPIPE_TEST_STOP_AT=<point>:<frame>`` sends SIGSTOP instead (not at ``trace``): the process
freezes there, holding its lock, until the test sends SIGCONT. ``SNOWPIPE_TEST_STALL_AT=<point>:<frame>``
makes only the thread that reaches it sleep for a minute: a publish step that takes long.
"""
from __future__ import annotations

import logging
import os
import signal
import threading
from contextlib import contextmanager
from typing import Iterator

from snowpipe.exceptions import FrameAbandoned

log = logging.getLogger(__name__)

KILL_ENV = "SNOWPIPE_TEST_KILL_AT"
STOP_ENV = "SNOWPIPE_TEST_STOP_AT"
STALL_ENV = "SNOWPIPE_TEST_STALL_AT"
_STALL_S = 60.0
_TRACE_KILL_DELAY_S = 0.05


class StopFlag:
    """Set by the first SIGTERM/SIGINT; ``signal_name`` says which."""

    def __init__(self) -> None:
        self.signal_name: str | None = None

    def __bool__(self) -> bool:
        return self.signal_name is not None


@contextmanager
def terminate_as_interrupt() -> Iterator[None]:
    """SIGTERM raises KeyboardInterrupt, as SIGINT does, so that a farm's preemption unwinds the
    verb like Ctrl-C: its leases are released and it exits 3 instead of dying on the signal.
    (:func:`graceful_stop` installs its own handlers inside, for the sim.) Off the main thread,
    where handlers cannot be installed, nothing changes."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def handler(signum: int, _frame: object) -> None:
        raise KeyboardInterrupt(signal.Signals(signum).name)

    previous = signal.signal(signal.SIGTERM, handler)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


@contextmanager
def graceful_stop() -> Iterator[StopFlag]:
    """Handle SIGTERM and SIGINT as described in the module docstring; restore on exit.

    Off the main thread (signal handlers cannot be installed there) the flag never sets.
    """
    flag = StopFlag()
    if threading.current_thread() is not threading.main_thread():
        yield flag
        return

    def handler(signum: int, _frame: object) -> None:
        name = signal.Signals(signum).name
        if flag:
            raise FrameAbandoned(f"{name} again: abandoned the current frame; the last checkpoint is intact, "
                              f"rerun the same command (without --restart) to resume")
        flag.signal_name = name
        # Logged from a thread: the handler may run in the middle of the main thread's own log
        # write, and a nested write to the same stream fails ("reentrant call").
        threading.Thread(target=log.warning, name="signal-log", args=(
            "%s received: stopping after the current frame (send it again to abandon the frame)", name)).start()

    saved = {s: signal.signal(s, handler) for s in (signal.SIGTERM, signal.SIGINT)}
    try:
        yield flag
    finally:
        for s, previous in saved.items():
            signal.signal(s, previous)


def _kill_target(env: str = KILL_ENV) -> tuple[str, int] | None:
    text = os.environ.get(env, "")
    point, _, frame = text.partition(":")
    if not point or not frame.lstrip("-").isdigit():
        return None
    return point, int(frame)


def kill_point_armed(point: str, frame: int) -> bool:
    """Whether ``SNOWPIPE_TEST_KILL_AT`` names ``point:frame`` (the frame loop lets the previous
    frame's publish finish before a ``trace`` kill, so that kill finds its checkpoint complete)."""
    return _kill_target() == (point, int(frame))


def kill_point(point: str, frame: int) -> None:
    """SIGKILL (or SIGSTOP, or stall) this process if ``SNOWPIPE_TEST_KILL_AT`` (``_STOP_AT``,
    ``_STALL_AT``) names ``point:frame`` (tests only)."""
    if _kill_target(STOP_ENV) == (point, int(frame)):
        os.kill(os.getpid(), signal.SIGSTOP)
    if _kill_target(STALL_ENV) == (point, int(frame)):
        import time

        log.warning("test hook: stalling this thread at %s:%d for %g s", point, frame, _STALL_S)
        time.sleep(_STALL_S)
    target = _kill_target()
    if target is None or target != (point, int(frame)):
        return
    if point == "trace":
        timer = threading.Timer(_TRACE_KILL_DELAY_S, os.kill, (os.getpid(), signal.SIGKILL))
        timer.daemon = True
        timer.start()
        return
    os.kill(os.getpid(), signal.SIGKILL)
