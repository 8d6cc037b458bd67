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
import os
import re
from dataclasses import dataclass
from typing import Sequence

import numpy as np

from snowpipe.config import GridSection, ShotConfig, SnowSection, ignored_settings
from snowpipe.config_spec import field_spec
from snowpipe.exceptions import ConfigError, ResourceError, SceneError

log = logging.getLogger(__name__)

# The simulation keeps two level sets: phi_static (the scene) and phi_dynamic (scene + snow).
LEVEL_SET_COUNT = 2

# The band width, the emission patch (its margin and the wind's upwind stretch) and the package
# count come from the native core itself (``_native.plan_emission``), the numbers SnowSimulation
# then uses, so that the estimate cannot drift from the simulation.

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
# step count = about 88 B with padding) times about 1.5 for std::vector growth. A frame emits
# its share of the shot's packages at once and traces them; the queue holds no more than that.
BYTES_PER_PACKAGE = 128

# One cell of the fluid wind (wind.mode = "fluid", native/fluid.h): face velocities, their advected
# copy, the mean over the averaging steps and the pressure solve's vectors and multigrid levels.
# Measured: the demo at wind.fluid_resolution = 96 (294,912 cells, semi-Lagrangian) peaked 81.5 MB
# above the same shot without wind, 283 B a cell; vorticity confinement keeps four more fields
# per cell (80 B), and the estimate stays on the high side.
BYTES_PER_FLUID_CELL = 384

# Fixed cost of the process: Python, numpy, usd-core and the loaded scene's USD layers.
RUNTIME_BYTES = 300 * 1024**2

# Guard rails against scale mistakes (a scene read in the wrong units, a typo in r_wp):
# r_wp must span a quarter voxel: a deposit's footprint F_s of radius r_wp (paper 4.5) narrower
# than half a voxel across falls between the grid's samples. (Issue 13 asked to refuse under two
# voxels, but the paper's own Fig. 12 settings, which fig12_buildings ships, are 1.28 voxels, and
# the tests run the shots on grids down to 0.48 voxels per r_wp, where the buildup still meets its
# checks; so under two voxels warns, and a quarter voxel still refuses the 0.01 voxels of a scene
# read in the wrong units, and any unit slip of 4x or more on the shots.)
MIN_PACKAGE_RADIUS_VOXELS = 0.25
# Under two voxels the footprint is resolved too coarsely for the buildup to be independent of
# the grid (issue 13's threshold): such a shot runs, with a warning that says how to refine it.
RESOLVED_PACKAGE_RADIUS_VOXELS = 2.0
# A shot's work, counted in propagations (one per deposit a package makes, paper 4.5: fig10 at
# 128 voxels made 0.83 per emitted package, so one per package is the estimate). At about a
# millisecond per propagation (bench/paper_table2.py's "sim ms/propagation") 10^8 are more than
# a day of one machine: absurd for a shot, and almost surely a unit or radius mistake.
PROPAGATIONS_PER_PACKAGE = 1.0
MAX_PROPAGATIONS = 10**8


@dataclass
class ResourceEstimate:
    voxel_size_m: float  # level-set voxel edge, metres
    active_voxels: int  # narrow-band voxels over both level sets, leaf overhead included
    packages: int  # wind packages emitted over the shot
    memory_bytes: int  # peak resident memory estimate of `snowpipe sim`
    propagations: int = 0  # deposit propagations over the shot (PROPAGATIONS_PER_PACKAGE each)
    footprint_voxels: float = math.inf  # voxels across the scene's largest horizontal extent
    fluid_bytes: int = 0  # the fluid wind's share of memory_bytes (wind.mode = "fluid")

    @property
    def memory_mib(self) -> int:
        return math.ceil(self.memory_bytes / 1024**2)


def voxel_size(cfg: ShotConfig, bounds_min_m: Sequence[float], bounds_max_m: Sequence[float]) -> float:
    """Voxel edge (metres): ``grid.voxel_size_m``, or the largest horizontal extent / resolution.

    The sim frame is Z up, so the horizontal extent is the larger of the x and y sizes.
    """
    if cfg.grid.voxel_size_m is not None:
        return cfg.grid.voxel_size_m
    extent = _horizontal_extent(cfg, bounds_min_m, bounds_max_m)
    assert cfg.grid.resolution is not None  # config guarantees one of the two
    return extent / cfg.grid.resolution


def estimate(cfg: ShotConfig, bounds_min_m: Sequence[float], bounds_max_m: Sequence[float],
             surface_area_m2: float, up_axis: str = "Z") -> ResourceEstimate:
    """Estimate the simulation's voxels, packages and memory for a scene bound and area.

    ``bounds_min_m`` / ``bounds_max_m``: the scene's bound in the sim frame (metres, Z up);
    ``surface_area_m2``: the scene's total surface area; ``up_axis``: the stage's, which turns
    ``wind.velocity_mps`` into the sim frame for the patch's upwind stretch. Raises SceneError for
    a bound with no horizontal extent (nothing for snow to fall on).
    """
    from snowpipe import core
    from snowpipe.wind import global_wind_sim

    extent = _horizontal_extent(cfg, bounds_min_m, bounds_max_m)  # SceneError: no footprint to fall on
    voxel = voxel_size(cfg, bounds_min_m, bounds_max_m)
    wind = global_wind_sim(cfg, up_axis)
    if wind[2] >= cfg.snow.fall_speed_mps:
        # The packages would rise out of the patch and every one be lost: a shot that publishes
        # no snow, most often a wind written in Z-up axes for a Y-up stage.
        raise ConfigError(
            f"{cfg.path}: wind.velocity_mps = {list(cfg.wind.velocity_mps)} blows {wind[2]:g} m/s up the stage's "
            f"{up_axis} axis, at least snow.fall_speed_mps = {cfg.snow.fall_speed_mps:g}: the snow never falls; "
            f"the velocity is in the stage's axes (its up axis is {up_axis})")
    plan = core.plan_emission(cfg, voxel, bounds_min_m, bounds_max_m, wind)
    exposure = cfg.snow.method == "exposure"
    if exposure:  # no packages, and a band for the renormalization only (snowpipe.exposure)
        from snowpipe.exposure import HALF_WIDTH_VOXELS as half_width
    else:
        half_width = plan["half_width_voxels"]
    patch_area = float(plan["patch_area_m2"])
    # Each level set is a shell of 2*half_width+1 voxels around its surface: the scene's
    # surface, plus the snow's top surface, which covers about the emission patch.
    shell_area = max(0.0, float(surface_area_m2)) + patch_area
    active_voxels = math.ceil(LEVEL_SET_COUNT * shell_area / voxel**2 * (2 * half_width + 1) * LEAF_OVERHEAD)
    packages = 0 if exposure else int(plan["total_packages"])
    first, last = cfg.shot.frames
    per_frame = math.ceil(packages / (last - first + 1))
    fluid = 0
    if cfg.wind.mode == "fluid":
        from snowpipe.wind import fluid_cell_count, fluid_domain

        cells = fluid_cell_count(*fluid_domain(bounds_min_m, bounds_max_m), cfg.wind.fluid_resolution)
        fluid = cells * BYTES_PER_FLUID_CELL
    memory = active_voxels * BYTES_PER_VOXEL + per_frame * BYTES_PER_PACKAGE + RUNTIME_BYTES + fluid
    result = ResourceEstimate(voxel_size_m=voxel, active_voxels=active_voxels, packages=packages,
                              memory_bytes=memory, propagations=math.ceil(packages * PROPAGATIONS_PER_PACKAGE),
                              footprint_voxels=extent / voxel, fluid_bytes=fluid)
    log.debug("resource estimate for %s: %s (half-width %d voxels, patch %.3g m^2)",
              cfg.shot.name, result, half_width, patch_area)
    return result


def _horizontal_extent(cfg: ShotConfig, bounds_min_m: Sequence[float], bounds_max_m: Sequence[float]) -> float:
    lo, hi = np.asarray(bounds_min_m, dtype=float), np.asarray(bounds_max_m, dtype=float)
    extent = float(max(hi[0] - lo[0], hi[1] - lo[1]))
    if not math.isfinite(extent) or extent <= 0.0:
        size = (hi - lo).tolist()
        raise SceneError(f"{cfg.scene_path}: the colliding geometry is {size[0]:g} x {size[1]:g} m across the "
                         f"ground and {size[2]:g} m tall; snow needs a footprint to fall on")
    return extent


def default_threads() -> int:
    """The CPUs this process may run on (a farm slot's affinity), not the host's core count."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):
        return max(1, os.cpu_count() or 1)


def parse_memory_size(text: str) -> int:
    """'8G', '512M', '1.5GiB', '100000' (bytes) -> bytes; K/M/G/T are powers of 1024.

    @throw ValueError naming the text and the accepted forms.
    """
    match = re.fullmatch(r"\s*([0-9]*\.?[0-9]+)\s*([KMGT]?)(i?B)?\s*", str(text), re.IGNORECASE)
    if not match:
        raise ValueError(f"--max-memory {text!r} is not a size; use a number with K, M, G or T (e.g. 8G, 512M)")
    value = float(match.group(1)) * 1024 ** "BKMGT".index((match.group(2) or "B").upper())
    if value < 1:
        raise ValueError(f"--max-memory {text!r} must be at least 1 byte")
    return int(value)


def available_memory_bytes() -> int | None:
    """MemAvailable from /proc/meminfo, bytes; None where there is no /proc/meminfo."""
    try:
        with open("/proc/meminfo", encoding="ascii") as fh:
            for line in fh:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        return None
    return None


def scale_refusals(cfg: ShotConfig, est: ResourceEstimate, max_memory_bytes: int | None = None) -> list[str]:
    """Why the shot is out of scale for one machine, one line each saying what to change: r_wp
    under MIN_PACKAGE_RADIUS_VOXELS voxels or over half the scene, a snowfall that makes no
    package, fewer voxels across the scene than grid.resolution allows, more than MAX_PROPAGATIONS
    estimated propagations, or the memory estimate above ``max_memory_bytes`` or the machine's
    MemAvailable."""
    problems = []
    radius_voxels = _package_radius_voxels(cfg, est)
    if radius_voxels is not None:
        if radius_voxels < MIN_PACKAGE_RADIUS_VOXELS:
            needed = MIN_PACKAGE_RADIUS_VOXELS * est.voxel_size_m
            raise_it = (f"raise it to at least {needed:.4g} m or " if needed <= field_spec(SnowSection, "package_radius_m").hi
                        else "")  # past the schema's limit: the advice would be refused in turn
            problems.append(
                f"{cfg.path}: snow.package_radius_m = {cfg.snow.package_radius_m:g} is {radius_voxels:.3g} voxels of "
                f"{est.voxel_size_m:.4g} m, under {MIN_PACKAGE_RADIUS_VOXELS:g}; {raise_it}make the grid finer (or "
                f"check the scene's metersPerUnit)")
        footprint_m = est.footprint_voxels * est.voxel_size_m
        if cfg.snow.package_radius_m > footprint_m / 2:
            # One deposit would be wider than the scene: its shape function, not the scene,
            # would shape the snow (and the patch holds a handful of packages).
            problems.append(
                f"{cfg.path}: snow.package_radius_m = {cfg.snow.package_radius_m:g} is more than half the scene's "
                f"{footprint_m:.4g} m across, so one package's deposit is wider than the scene; use at most "
                f"{footprint_m / 2:.4g} m (a few voxels is usual), or check the scene's metersPerUnit")
    if cfg.snow.method == "packages" and est.packages == 0:
        problems.append(
            f"{cfg.path}: snow.snowfall_depth_m = {cfg.snow.snowfall_depth_m:g} over the shot is less than one "
            f"package's snow, so nothing would fall; raise it, or lower snow.package_radius_m (now "
            f"{cfg.snow.package_radius_m:g})")
    fewest = int(field_spec(GridSection, "resolution").lo)
    if est.footprint_voxels < fewest:
        # The schema's least grid.resolution, reached through a coarse grid.voxel_size_m: the
        # level set cannot hold the scene, and its snow is the grid's, not the scene's.
        problems.append(
            f"{cfg.path}: grid.voxel_size_m = {est.voxel_size_m:g} puts {est.footprint_voxels:.2g} voxels across "
            f"the scene's {est.footprint_voxels * est.voxel_size_m:.4g} m, under the {fewest} that "
            f"grid.resolution allows at least; use a voxel of at most "
            f"{est.footprint_voxels * est.voxel_size_m / fewest:.4g} m (or check the scene's metersPerUnit)")
    if est.propagations > MAX_PROPAGATIONS:
        problems.append(
            f"{cfg.path}: about {est.propagations:.3g} propagations ({est.packages:,} packages) is more than "
            f"{MAX_PROPAGATIONS:.0e} for one machine; lower snow.snowfall_depth_m (now "
            f"{cfg.snow.snowfall_depth_m:g}), {_coarser_grid(cfg)}, or raise snow.package_radius_m (now "
            f"{cfg.snow.package_radius_m:g}), or check the scene's metersPerUnit")
    limits = []
    if max_memory_bytes is not None:
        limits.append((max_memory_bytes, f"--max-memory {format_bytes(max_memory_bytes)}"))
    available = available_memory_bytes()
    if available is not None:
        limits.append((available, f"the machine's available memory ({format_bytes(available)}, "
                                  f"/proc/meminfo MemAvailable)"))
    for limit, what in limits:
        if est.memory_bytes > limit:
            problems.append(
                f"{cfg.path}: estimated memory {format_bytes(est.memory_bytes)} ({est.active_voxels} voxels of "
                f"{est.voxel_size_m:.4g} m, {est.packages} packages{_fluid_share(est)}) exceeds {what}; "
                f"{_less_memory(cfg, est)}")
            break
    return problems


def scale_warnings(cfg: ShotConfig, est: ResourceEstimate) -> list[str]:
    """What runs but is coarser than it should be, one line each saying what to change: r_wp
    between MIN_PACKAGE_RADIUS_VOXELS and RESOLVED_PACKAGE_RADIUS_VOXELS voxels; a snowfall
    thinner than the mesh's least cover (``MESH_COVER_VOXELS``), so that the published mesh is
    thicker than the snow that fell everywhere it lies."""
    from snowpipe.publish.vdb import MESH_COVER_VOXELS

    warnings = []
    radius_voxels = _package_radius_voxels(cfg, est)
    if radius_voxels is not None and MIN_PACKAGE_RADIUS_VOXELS <= radius_voxels < RESOLVED_PACKAGE_RADIUS_VOXELS:
        finer = est.voxel_size_m * radius_voxels / RESOLVED_PACKAGE_RADIUS_VOXELS
        warnings.append(
            f"{cfg.path}: snow.package_radius_m = {cfg.snow.package_radius_m:g} is {radius_voxels:.3g} voxels of "
            f"{est.voxel_size_m:.4g} m, under {RESOLVED_PACKAGE_RADIUS_VOXELS:g}: the deposits' footprint is "
            f"coarsely resolved and the buildup depends on the grid; a voxel of at most {finer:.4g} m (a finer "
            f"grid) or snow.package_radius_m of at least {RESOLVED_PACKAGE_RADIUS_VOXELS * est.voxel_size_m:.4g} "
            f"m resolves it")
    cover_m = MESH_COVER_VOXELS * est.voxel_size_m
    if cfg.snow.snowfall_depth_m < cover_m:
        warnings.append(
            f"{cfg.path}: snow.snowfall_depth_m = {cfg.snow.snowfall_depth_m:g} is thinner than a voxel of "
            f"{est.voxel_size_m:.4g} m: the published mesh shows every layer at least {cover_m:.4g} m thick, "
            f"so the snow looks deeper than it fell" + (
                f"; a voxel of at most {cfg.snow.snowfall_depth_m:.4g} m (a finer grid) resolves it"
                if cfg.snow.snowfall_depth_m >= field_spec(GridSection, "voxel_size_m").lo else ""))
    return warnings


def check_scale(cfg: ShotConfig, est: ResourceEstimate, max_memory_bytes: int | None = None, *,
                force: bool = False) -> list[str]:
    """Refuse (ResourceError, exit 2) a shot with a ``scale_refusals`` problem; with ``force`` log
    each as a warning and go ahead. Returns the settings that do nothing
    (``snowpipe.config.ignored_settings``) and the ``scale_warnings``, for the caller to log once
    its other checks have passed (a refused run's stderr stays the one line of its error)."""
    problems = scale_refusals(cfg, est, max_memory_bytes)
    if problems and not force:
        more = f" (and {len(problems) - 1} more)" if len(problems) > 1 else ""
        raise ResourceError(f"{problems[0]}{more}; --force goes ahead anyway")
    for problem in problems:
        log.warning("--force: %s", problem)
    log.debug("scale checks passed for %s: %s", cfg.shot.name, est)
    return ignored_settings(cfg) + scale_warnings(cfg, est)


def _package_radius_voxels(cfg: ShotConfig, est: ResourceEstimate) -> float | None:
    """r_wp in voxels; None for the exposure method, which has no packages."""
    return None if cfg.snow.method == "exposure" else cfg.snow.package_radius_m / est.voxel_size_m


def _fluid_share(est: ResourceEstimate) -> str:
    return f", {format_bytes(est.fluid_bytes)} of fluid wind" if est.fluid_bytes else ""


def _less_memory(cfg: ShotConfig, est: ResourceEstimate) -> str:
    """What to change for less memory, the largest share first. The level sets' band is about
    ceil(r_wp / voxel) + 3 voxels each side, so a smaller r_wp, not a larger, narrows it."""
    grid = (f"{_coarser_grid(cfg)}, or lower snow.package_radius_m (now {cfg.snow.package_radius_m:g}), "
            f"which narrows the level sets' band")
    if est.fluid_bytes > est.memory_bytes / 2:
        return f"lower wind.fluid_resolution (now {cfg.wind.fluid_resolution}), or {grid}"
    return grid


def _coarser_grid(cfg: ShotConfig) -> str:
    """What to change in shot.toml for fewer voxels."""
    if cfg.grid.voxel_size_m is not None:
        return f"raise grid.voxel_size_m (now {cfg.grid.voxel_size_m:g})"
    return f"lower grid.resolution (now {cfg.grid.resolution}) or give a coarser grid.voxel_size_m"


def format_bytes(n: int) -> str:
    """``1.50 GiB``, ``512.0 MiB``, ``1.0 KiB`` or ``512 B``: never a size that reads as zero."""
    if n >= 1024**3:
        return f"{n / 1024**3:.2f} GiB"
    if n >= 1024**2:
        return f"{n / 1024**2:.1f} MiB"
    return f"{n / 1024:.1f} KiB" if n >= 1024 else f"{n} B"
