"""Up-front resource estimate for a shot: voxel size, narrow-band voxels, packages, memory.

Used by ``snowpipe info`` and by farm job writers for memory hints, before anything is
simulated. It is an order-of-magnitude model, deliberately on the high side, built from the
same geometry the simulation uses (paper section 3: two narrow-band level sets; section 4.2:
wind packages emitted from a patch above the scene). Every constant below says where it
comes from.
"""
from __future__ import annotations

import logging
import math
from dataclasses import dataclass
from typing import Sequence

import numpy as np

from snowpipe.config import ShotConfig
from snowpipe.exceptions import SceneError

log = logging.getLogger(__name__)

# The simulation keeps two level sets: phi_static (the scene) and phi_dynamic (scene + snow).
LEVEL_SET_COUNT = 2

# Voxels beyond the package radius kept in the narrow band: the renormalization stencil needs
# them (native/levelset.h, narrow_band_half_width: radius plus a few voxels).
BAND_STENCIL_VOXELS = 3

# Emission patch margin around the footprint, so packages blown or sliding off the bound's
# edge still have snow arriving: max(2 package radii, 5 % of the largest horizontal extent).
PATCH_MARGIN_RADII = 2.0
PATCH_MARGIN_FRACTION = 0.05

# Factor on the thin-shell voxel count for voxels that OpenVDB allocates in partly filled
# 8^3 leaves and for the band bulging around curved surfaces.
LEAF_OVERHEAD = 1.3

# Bytes per voxel of the estimate: a 4-byte float value plus the tree around it (leaf value
# masks, internal-node tables). Measured with OpenVDB 10.0.1 on createLevelSetSphere (r = 1 m):
# memUsage() per active voxel was 9.5 B (1.5 M voxels, half-width 6) to 14.7 B (0.75 M voxels,
# half-width 3), and more on tiny grids where internal nodes dominate. With LEAF_OVERHEAD the
# estimate charges 13 B per thin-shell voxel, against 8.8 to 12.6 B measured per shell voxel.
BYTES_PER_VOXEL = 10

# One SnowPackage (native/transport.h: id, kind, volume, position and velocity, rng state,
# step count = about 88 B with padding) times about 1.5 for std::vector growth.
BYTES_PER_PACKAGE = 128

# Fixed cost of the process: Python, numpy, usd-core and the loaded scene's USD layers.
RUNTIME_BYTES = 300 * 1024**2


@dataclass
class ResourceEstimate:
    voxel_size_m: float  # level-set voxel edge, metres
    active_voxels: int  # narrow-band voxels over both level sets, leaf overhead included
    packages: int  # wind packages emitted over the shot
    memory_bytes: int  # peak resident memory estimate of `snowpipe sim`

    @property
    def memory_mib(self) -> int:
        return math.ceil(self.memory_bytes / 1024**2)


def voxel_size(cfg: ShotConfig, bounds_min_m: Sequence[float], bounds_max_m: Sequence[float]) -> float:
    """Voxel edge (metres): ``grid.voxel_size_m``, or the largest horizontal extent / resolution.

    The sim frame is Z up, so the horizontal extent is the larger of the x and y sizes.
    """
    if cfg.grid.voxel_size_m is not None:
        return cfg.grid.voxel_size_m
    extent = _horizontal_extent(bounds_min_m, bounds_max_m)
    assert cfg.grid.resolution is not None  # config guarantees one of the two
    return extent / cfg.grid.resolution


def narrow_band_half_width(package_radius_m: float, voxel_size_m: float) -> int:
    """Half-width in voxels: the band must hold |phi| <= package radius (paper 4.3) plus a stencil."""
    return math.ceil(package_radius_m / voxel_size_m) + BAND_STENCIL_VOXELS


def emission_patch_area(cfg: ShotConfig, bounds_min_m: Sequence[float], bounds_max_m: Sequence[float]) -> float:
    """Area (m^2) of the emission patch: the footprint grown by the margin on each side."""
    lo, hi = np.asarray(bounds_min_m, dtype=float), np.asarray(bounds_max_m, dtype=float)
    size = hi - lo
    margin = max(PATCH_MARGIN_RADII * cfg.snow.package_radius_m,
                 PATCH_MARGIN_FRACTION * _horizontal_extent(lo, hi))
    return float((size[0] + 2 * margin) * (size[1] + 2 * margin))


def estimate(cfg: ShotConfig, bounds_min_m: Sequence[float], bounds_max_m: Sequence[float],
             surface_area_m2: float) -> ResourceEstimate:
    """Estimate the simulation's voxels, packages and memory for a scene bound and area.

    ``bounds_min_m`` / ``bounds_max_m``: the scene's bound in the sim frame (metres, Z up);
    ``surface_area_m2``: the scene's total surface area. Raises SceneError for a bound with no
    horizontal extent (nothing for snow to fall on).
    """
    voxel = voxel_size(cfg, bounds_min_m, bounds_max_m)
    exposure = cfg.snow.method == "exposure"
    if exposure:  # no packages, and a band for the renormalization only (snowpipe.exposure)
        from snowpipe.exposure import HALF_WIDTH_VOXELS as half_width
    else:
        half_width = narrow_band_half_width(cfg.snow.package_radius_m, voxel)
    patch_area = emission_patch_area(cfg, bounds_min_m, bounds_max_m)
    # Each level set is a shell of 2*half_width+1 voxels around its surface: the scene's
    # surface, plus the snow's top surface, which covers about the emission patch.
    shell_area = max(0.0, float(surface_area_m2)) + patch_area
    active_voxels = math.ceil(LEVEL_SET_COUNT * shell_area / voxel**2 * (2 * half_width + 1) * LEAF_OVERHEAD)
    package_volume = 4.0 / 3.0 * math.pi * cfg.snow.package_radius_m**3
    packages = 0 if exposure else math.ceil(cfg.snow.snowfall_depth_m * patch_area / package_volume)
    memory = active_voxels * BYTES_PER_VOXEL + packages * BYTES_PER_PACKAGE + RUNTIME_BYTES
    result = ResourceEstimate(voxel_size_m=voxel, active_voxels=active_voxels, packages=packages,
                              memory_bytes=memory)
    log.debug("resource estimate for %s: %s (half-width %d voxels, patch %.3g m^2)",
              cfg.shot.name, result, half_width, patch_area)
    return result


def _horizontal_extent(bounds_min_m: Sequence[float], bounds_max_m: Sequence[float]) -> float:
    lo, hi = np.asarray(bounds_min_m, dtype=float), np.asarray(bounds_max_m, dtype=float)
    extent = float(max(hi[0] - lo[0], hi[1] - lo[1]))
    if not math.isfinite(extent) or extent <= 0.0:
        raise SceneError(f"scene bound {lo.tolist()} .. {hi.tolist()} m has no horizontal (x/y) extent; "
                         f"snow needs a footprint to fall on")
    return extent
