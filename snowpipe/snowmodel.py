"""The shot's snow model: the native ``SnowSimulation`` (or the exposure preview) and its wind.

``build_simulation`` scan-converts the ingested scene into the dual level sets (paper 3) and
sets up the wind packages' transport (paper 4, 4.2); the frame loop (``snowpipe.simulate``)
then only calls ``simulate_frame``. Every native call goes through ``snowpipe.core``.
"""
from __future__ import annotations

from typing import Any

import numpy as np

from snowpipe import core
from snowpipe.config import ShotConfig
from snowpipe.ingest import SceneGeometry
from snowpipe.plumbing.resources import default_threads, voxel_size
from snowpipe.wind import global_wind_sim


def set_threads(threads: int | None) -> int:
    """Cap TBB (and so every native loop) at ``threads``; None = the CPU affinity count."""
    count = default_threads() if threads is None else max(1, int(threads))
    core.set_thread_count(count)
    return count


def wind_velocity_sim(cfg: ShotConfig, geometry: SceneGeometry) -> np.ndarray:
    """The shot's global wind (given in the stage's axes, m/s) in the sim frame."""
    return global_wind_sim(cfg, geometry.up_axis)


def make_wind_field(cfg: ShotConfig, geometry: SceneGeometry) -> Any:
    """The wind-field object the core advects wind packages through (paper 4, 4.2)."""
    u = wind_velocity_sim(cfg, geometry)
    if cfg.wind.mode == "fluid":
        from snowpipe.wind import make_fluid_wind  # the stable-fluids solver

        return make_fluid_wind(cfg, geometry, u)
    return core.native().ConstantWind(float(u[0]), float(u[1]), float(u[2]))


def build_simulation(cfg: ShotConfig, geometry: SceneGeometry, localized_renormalization: bool = True,
                     wind: Any = None) -> Any:
    """Scan-convert the scene and set up the dual level sets for ``cfg``: a native SnowSimulation,
    or for ``snow.method = "exposure"`` an ``ExposurePreview`` that answers the same calls.

    @throw NativeInputError (exit 2) when the core rejects the shot's settings or geometry.
    """
    lo, hi = geometry.bounds()
    dx = voxel_size(cfg, lo, hi)
    with core.native_errors(str(cfg.path)):
        if cfg.snow.method == "exposure":
            from snowpipe.exposure import build_exposure

            return build_exposure(cfg, geometry, dx, wind_velocity_sim(cfg, geometry))
        settings = core.simulation_settings(cfg, dx)
        settings.localized_renormalization = localized_renormalization
        if wind is None:
            wind = make_wind_field(cfg, geometry)
        return core.native().SnowSimulation(
            settings,
            np.ascontiguousarray(geometry.points, dtype=np.float64),
            np.ascontiguousarray(geometry.triangles, dtype=np.int32),
            np.ascontiguousarray(geometry.receive, dtype=np.uint8),
            wind,
        )
