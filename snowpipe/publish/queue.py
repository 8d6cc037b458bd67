"""Publish frame i while frame i + 1 simulates: a queue that holds at most one frame.

The frame loop (``snowpipe.simulate``) ends each frame by taking a :class:`FrameSnapshot`, the
copies of the grids and counts that the frame's publish and checkpoint read, and hands a job
(a callable that writes the frame's VDB, depth maps, mesh layer and then its checkpoint) to
:class:`PublishQueue`. The job runs on one worker thread while the main thread simulates the
next frame in the native core, which releases the GIL; the VDB writing, meshing and depth
maps release it too, so the two threads overlap wherever either is in native code.

What the serial loop guaranteed still holds:

* **One frame in flight.** ``submit`` first waits for the previous job, so besides the
  simulation only one frame's snapshot and mesh are alive (the bench reports peak RSS).
* **Order.** Jobs run one at a time in frame order, so frame i's checkpoint is written only
  after frame i's files, and before frame i + 1's publish starts; every file still goes
  through ``atomic_path``. The output bytes do not depend on the overlap (a test compares a
  run with the queue on and off).
* **Errors.** An exception in a job is raised again on the main thread, as the same object
  (same message, same exit code), at the next ``submit`` or ``wait``: at the latest when the
  frame being simulated beside it ends, before anything of that frame is written.
* **Interrupts.** Leaving the ``with`` block by an exception (the second SIGINT/SIGTERM, or an
  error) abandons the job at its next :meth:`PublishQueue.step`, so it writes no checkpoint for
  a frame the run gave up on. It waits for the current step (one file) at most
  :data:`ABANDON_WAIT_S`: a step still writing then is left to the process's exit, like a
  SIGKILL there (its temporary never reaches a final name, and the next run sweeps it), so
  the second signal still ends the process within a second (``snowpipe.cli.main``).
"""
from __future__ import annotations

import threading
from dataclasses import dataclass
from types import TracebackType
from typing import Any, Callable

import numpy as np


#: The longest an abandoning run waits for the publish step in flight, seconds.
ABANDON_WAIT_S = 0.5
THREAD_NAME = "snowpipe-publish"


class Abandoned(Exception):
    """Raised inside a job by :meth:`PublishQueue.step` once the run abandoned it."""


class PublishQueue:
    """Runs publish jobs on one worker thread, at most one at a time; ``overlap=False`` runs
    each job at once on the calling thread (the serial reference)."""

    def __init__(self, overlap: bool = True) -> None:
        self.overlap = overlap
        self._thread: threading.Thread | None = None
        self._error: BaseException | None = None
        self._abandoned = threading.Event()

    def submit(self, job: Callable[[], None]) -> None:
        """Wait for the previous job (raising its error), then start ``job``."""
        self.wait()
        if not self.overlap:
            job()
            return
        self._thread = threading.Thread(target=self._run, args=(job,), name=THREAD_NAME, daemon=True)
        self._thread.start()

    def wait(self) -> None:
        """Block until the job in flight is done; raise its exception, if it raised one."""
        thread = self._thread
        if thread is not None:
            thread.join()  # a signal handler's exception interrupts this on the main thread
            self._thread = None
        error, self._error = self._error, None
        if error is not None:
            raise error

    def step(self) -> None:
        """Called by a job between its steps: raises :class:`Abandoned` once the run gave up."""
        if self._abandoned.is_set():
            raise Abandoned()

    def abandon(self) -> None:
        """Stop the job in flight at its next step and wait for it, at most ABANDON_WAIT_S; its
        error is dropped, since the run is already failing with its own."""
        self._abandoned.set()
        thread, self._thread = self._thread, None
        if thread is not None:
            thread.join(ABANDON_WAIT_S)
        self._error = None

    def _run(self, job: Callable[[], None]) -> None:
        try:
            job()
        except Abandoned:
            pass
        except BaseException as exc:  # noqa: BLE001 - handed to the main thread as it is
            self._error = exc

    def __enter__(self) -> PublishQueue:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        if exc is None:
            self.wait()
        else:
            self.abandon()


class _WindState:
    """A fluid wind's checkpoint state at a frame's end, read as ``checkpoint.save`` reads a wind."""

    def __init__(self, arrays: tuple[np.ndarray, ...]) -> None:
        self._arrays = arrays

    def state(self) -> tuple[np.ndarray, ...]:
        return self._arrays


@dataclass
class FrameSnapshot:
    """What one frame's publish and checkpoint read, copied when the frame ends: the simulation
    moves on to the next frame while they are written. It answers the calls that
    ``depthmap`` and ``checkpoint.save`` make on a simulation (``phi_dynamic``, ``phi_static``,
    ``packages()``) and on a wind (``wind_state.state()``)."""

    phi_dynamic: Any  #: a copy, full band (the checkpoint's and the depth maps' grid)
    phi_static: Any  #: the scene's level set; it never changes during a shot
    package_arrays: tuple[np.ndarray, np.ndarray]
    wind_state: _WindState | None  #: a fluid's checkpoint state, else None
    wind_grid: Any  #: a fluid's ``VectorGrid`` for the VDB (published frames), else None
    layer: Callable[[float, Any], Any]  #: (cover voxels, phi_dynamic) -> the snow grid, published band

    def packages(self) -> tuple[np.ndarray, np.ndarray]:
        return self.package_arrays

    def snow(self, cover_voxels: float = 0.0) -> Any:
        """phi_snow of this frame at the published band (the VDB's ``snow``; with
        ``cover_voxels``, the mesh's). Computed on the publish thread, from the copy."""
        return self.layer(cover_voxels, self.phi_dynamic)


def take_snapshot(sim: Any, wind: Any, band_voxels: int, wind_grid: Callable[[Any], Any] | None) -> FrameSnapshot:
    """Copy what frame i's publish needs from ``sim`` (a SnowSimulation or ExposurePreview) and
    ``wind`` before frame i + 1 changes them: phi_dynamic (a copy of the leaves), the packages
    and a fluid's state; ``wind_grid(wind)`` gives a fluid's VDB grid (None: not a fluid, or a
    frame that is not published). The snow grids are derived from the copy later, off the
    simulation's critical path."""
    state = _WindState(tuple(wind.state())) if hasattr(wind, "state") else None
    return FrameSnapshot(
        phi_dynamic=sim.phi_dynamic,  # the binding returns a deep copy
        phi_static=sim.phi_static,
        package_arrays=tuple(np.array(a) for a in sim.packages()),  # type: ignore[arg-type]
        wind_state=state,
        wind_grid=None if wind_grid is None else wind_grid(wind),
        layer=lambda cover, phi: sim.phi_snow(cover, band_voxels, phi),
    )
