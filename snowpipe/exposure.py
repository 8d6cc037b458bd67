"""The exposure method (``snow.method = "exposure"``): a preview of a shot's snow layout in seconds.

The native core does the work (``native/exposure.h``): Embree rays cast up the snowfall
direction, through a cone of ``snow.spread_deg``, give each surface its share of the snowfall;
floors that theta_AOR cannot hold, or that ``snowpipe:receive = false`` marks, and walls pass
their share downhill to the nearest floor that holds it (or report it lost); caps keep their
edges within theta_AOR; phi_dynamic is phi_static raised by the depth. Frame ``i`` of ``n``
holds ``i/n`` of the final depth.

:class:`ExposurePreview` is what the frame loop (``snowpipe.simulate``) holds in place of the
native ``SnowSimulation``: the same grids, volume and frame calls, so a preview publishes,
checkpoints, renders, farms and makes dailies exactly as a full simulation does.
"""
from __future__ import annotations

import time
from typing import TYPE_CHECKING, Any

import numpy as np

from snowpipe.config import ShotConfig
from snowpipe.core import native

if TYPE_CHECKING:
    from snowpipe.ingest import SceneGeometry

#: What ExposurePreview reads straight from the native ExposureSnow.
_PASS_THROUGH = ("phi_dynamic", "phi_static", "frames_done", "angle_of_repose_deg", "half_width_voxels",
                 "volume_components", "sheet_components", "reoriented_triangles")

#: The level sets' narrow band, voxels: no package radius to hold, only the renormalization's
#: stencil (3) and a margin, so the band stays thin at any resolution.
HALF_WIDTH_VOXELS = 5


def exposure_settings(cfg: ShotConfig, voxel_size_m: float, wind_sim_mps: np.ndarray) -> Any:
    """``_native.ExposureSettings`` for ``cfg``; ``wind_sim_mps``: the constant wind in the sim frame."""
    s = native().ExposureSettings()
    s.voxel_size_m = voxel_size_m
    s.temperature_c = cfg.snow.temperature_c
    s.snowfall_depth_m = cfg.snow.snowfall_depth_m
    s.spread_deg = cfg.snow.spread_deg
    s.wind_mps = tuple(float(v) for v in wind_sim_mps)
    s.fall_speed_mps = cfg.snow.fall_speed_mps
    s.seed = cfg.snow.seed
    first, last = cfg.shot.frames
    s.frame_count = last - first + 1
    s.half_width_voxels = HALF_WIDTH_VOXELS
    return s


class ExposurePreview:
    """A shot's exposure snow, seen through the calls the frame loop makes on a SnowSimulation.

    It has no packages and no wind solve: ``packages()`` is empty, ``initial_wind_s`` is 0, and
    ``restore`` recomputes the depth, which depends on the settings and the scene only.
    """

    initial_wind_s = 0.0
    next_package_id = 0

    def __init__(self, settings: Any, geometry: SceneGeometry) -> None:
        self._snow = native().ExposureSnow(
            settings,
            np.ascontiguousarray(geometry.points, dtype=np.float64),
            np.ascontiguousarray(geometry.triangles, dtype=np.int32),
            np.ascontiguousarray(geometry.receive, dtype=np.uint8),
        )
        self._phi_snow: Any = None

    def simulate_frame(self) -> dict[str, float]:
        """Raise phi_dynamic to this frame's share of the depth; wall seconds per phase
        (``exposure``: rays, slides and theta_AOR, first frame only; ``level_set``: phi_dynamic
        and the published snow grid)."""
        timings = dict(self._snow.simulate_frame())
        t0 = time.perf_counter()
        self._phi_snow = self._snow.phi_snow()
        timings["level_set"] += time.perf_counter() - t0
        return timings

    def phi_snow(self, cover_thickness_voxels: float = 0.0, half_width_voxels: int = 0,
                 phi_dynamic: Any = None) -> Any:
        if cover_thickness_voxels or half_width_voxels or phi_dynamic is not None:
            return self._snow.phi_snow(cover_thickness_voxels, half_width_voxels, phi_dynamic)
        if self._phi_snow is None:
            self._phi_snow = self._snow.phi_snow()
        return self._phi_snow

    def snow_volume(self) -> float:
        return float(self._snow.snow_volume())

    def __getattr__(self, name: str) -> Any:
        # The grids and the numbers the loop logs read as they are on the native object.
        if name in _PASS_THROUGH:
            return getattr(self._snow, name)
        raise AttributeError(f"{type(self).__name__} has no attribute {name!r}")

    @property
    def native(self) -> Any:
        """The ``_native.ExposureSnow`` (its floors, for tests and the bench)."""
        return self._snow

    def accounting(self) -> dict[str, Any]:
        """The packages method's accounting keys, so checkpoints and stats read alike: the
        volumes from the exposure (``emitted`` = the snowfall the scene caught), no packages."""
        t = self._snow.totals()
        lost = t["volume_lost_off_scene"] + t["volume_unresolved"]
        counts = dict.fromkeys(("packages_emitted", "packages_deposited", "packages_lost", "packages_stuck",
                                "packages_slid", "packages_in_flight", "propagations", "flushes"), 0)
        return {**counts, "volume_emitted": t["volume_caught"], "volume_deposited": t["volume_deposited"],
                "volume_lost": lost, "volume_unresolved": t["volume_unresolved"], "volume_slid": t["volume_moved"],
                "volume_drifted": 0.0, "volume_in_flight": 0.0}

    def counts(self) -> dict[str, Any]:
        """stats.json's ``exposure`` block of a frame: samples, rays, and the snow that moved."""
        t = self._snow.totals()
        return {"floor_samples": t["floor_samples"], "wall_samples": t["wall_samples"], "rays": t["rays"],
                "moved_m3": t["volume_moved"], "lost_off_scene_m3": t["volume_lost_off_scene"],
                "slope_excess_m": t["slope_excess_m"]}

    def packages(self) -> tuple[np.ndarray, np.ndarray]:
        return np.zeros((0, 4), np.uint64), np.zeros((0, 10), np.float64)

    def restore(self, phi_dynamic: Any, package_ints: Any, package_reals: Any, accounting: Any,
                frames_done: int, next_id: int) -> None:
        """Checkpoint restore: the depth is recomputed (the checkpoint's grid is the same)."""
        self._snow.restore(int(frames_done))
        self._phi_snow = None


def build_exposure(cfg: ShotConfig, geometry: SceneGeometry, voxel_size_m: float,
                   wind_sim_mps: np.ndarray) -> ExposurePreview:
    """The exposure method's snow for ``cfg`` on ``geometry``."""
    return ExposurePreview(exposure_settings(cfg, voxel_size_m, wind_sim_mps), geometry)
