"""The one gateway to the compiled core, ``snowpipe._native`` (``native/``).

No other module of the package imports the extension: they call :func:`native` or the typed
wrappers here. The gateway

* checks that the built module belongs to this Python package (``_native.__version__`` against
  ``snowpipe.__version__``): a module left from another checkout or version gives one line that
  says to rerun ``./setup.sh``;
* translates the core's ``std::invalid_argument`` (``ValueError`` in Python) into
  :class:`NativeInputError`, a ``SnowpipeError``, at this one edge (:func:`native_errors`), so a
  bad input the core rejects exits 2 with its message rather than as an internal error.

The user-facing range checks live once, in the shot schema (``snowpipe.config``); the core's own
checks stay as guards behind it.
"""
from __future__ import annotations

from contextlib import contextmanager
from functools import lru_cache
from pathlib import Path
from types import ModuleType
from typing import TYPE_CHECKING, Any, Iterator, Sequence

from snowpipe import __version__
from snowpipe.exceptions import SnowpipeError

if TYPE_CHECKING:
    from snowpipe.config import ShotConfig


class NativeInputError(SnowpipeError):
    """The native core rejected an input (its ``std::invalid_argument``)."""


@lru_cache(maxsize=1)
def native() -> ModuleType:
    """``snowpipe._native``, once its version matches the package's.

    @throw SnowpipeError when the module is not built or was built for another version.
    """
    try:
        from snowpipe import _native
    except ImportError as exc:
        raise SnowpipeError(f"the native core is not built ({exc}); run ./setup.sh") from exc
    built = getattr(_native, "__version__", None)
    if built != __version__:
        raise SnowpipeError(
            f"the native core {_native.__file__} was built for snowpipe {built or '(unknown)'}, but this "
            f"is snowpipe {__version__}; run ./setup.sh to rebuild it")
    return _native


@contextmanager
def native_errors(what: str) -> Iterator[None]:
    """Turn the core's ``ValueError`` (``std::invalid_argument``) inside the block into a
    :class:`NativeInputError` that starts with ``what`` (the shot, key or file it concerns)."""
    try:
        yield
    except ValueError as exc:
        raise NativeInputError(f"{what}: {exc}") from exc


def build_id() -> str:
    """sha256 of the compiled core's file: a rebuilt core may simulate differently."""
    from snowpipe.plumbing.checkpoint import sha256_file

    return sha256_file(Path(native().__file__))


def set_thread_count(threads: int) -> None:
    """Cap TBB, and so every native loop, at ``threads`` (0 lifts the cap)."""
    native().set_thread_count(int(threads))


def angle_of_repose(temperature_c: float) -> float:
    """theta_AOR in degrees for an air temperature in degrees C (paper 4.1, Fearing's fit).

    The schema (``snow.temperature_c``) checks the range [-35, 0]; the core's guard behind it
    gives a NativeInputError.
    """
    with native_errors(f"snow.temperature_c = {temperature_c}"):
        return float(native().angle_of_repose(float(temperature_c)))


def simulation_settings(cfg: ShotConfig, voxel_size_m: float) -> Any:
    """``_native.SimulationSettings`` for ``cfg`` at a voxel edge of ``voxel_size_m`` metres."""
    s = native().SimulationSettings()
    s.voxel_size_m = voxel_size_m
    s.package_radius_m = cfg.snow.package_radius_m
    s.temperature_c = cfg.snow.temperature_c
    s.alpha = cfg.snow.alpha
    s.snowfall_depth_m = cfg.snow.snowfall_depth_m
    s.propagation_buffer = cfg.snow.propagation_buffer
    s.seed = cfg.snow.seed
    first, last = cfg.shot.frames
    s.frame_count = last - first + 1
    s.fall_speed_mps = cfg.snow.fall_speed_mps
    from snowpipe.drift import drift_settings  # drifting snow's own module (beyond the paper)

    s.drift = drift_settings(cfg, native())
    return s


def plan_emission(cfg: ShotConfig, voxel_size_m: float, bounds_min_m: Sequence[float],
                  bounds_max_m: Sequence[float], wind_sim_mps: Sequence[float]) -> dict[str, Any]:
    """What the native SnowSimulation will emit for ``cfg`` over a scene bound (sim frame, metres)
    in the far-field wind ``wind_sim_mps`` (sim frame, m/s), before anything is scanned: ``patch``
    (lo_x, lo_y, hi_x, hi_y, z), ``patch_area_m2`` (margin and the wind's upwind stretch included),
    ``half_width_voxels``, ``package_volume_m3`` and ``total_packages``."""
    with native_errors(str(cfg.path)):
        return dict(native().plan_emission(simulation_settings(cfg, voxel_size_m),
                                           [float(v) for v in bounds_min_m], [float(v) for v in bounds_max_m],
                                           [float(v) for v in wind_sim_mps]))


def narrow_band_half_width(package_radius_m: float, voxel_size_m: float) -> int:
    """The level sets' half-width in voxels for ``r_wp`` and the voxel edge (both metres): the
    band holds |phi| <= r_wp (paper 4.3) plus the renormalization's stencil."""
    return int(native().narrow_band_half_width(float(package_radius_m), float(voxel_size_m)))
