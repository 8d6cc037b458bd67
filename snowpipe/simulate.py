"""Run a shot: ingest the scene, advance the native snow core frame by frame, publish each frame.

This is the library behind ``snowpipe sim``; tests call :func:`run_simulation` directly.
Frames are snapshots of the buildup (paper section 1): frame ``i`` of ``n`` has received
``i/n`` of the shot's snowfall.
"""
from __future__ import annotations

import json
import logging
import re
import shutil
import time
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterator

import numpy as np

from snowpipe import __version__, checkpoint, units
from snowpipe.config import ShotConfig, config_hash, hashed_settings
from snowpipe.exceptions import CheckpointError, Interrupted, OutputError, ResourceError, SnowpipeError
from snowpipe.fsutil import atomic_path
from snowpipe.ingest import SceneGeometry, load_scene
from snowpipe.lock import EXCLUSIVE, Lease, clear_publishing, mark_publishing, output_lock
from snowpipe.log import log_context, progress_enabled
from snowpipe.publish import (STATS_NAME, SnowMesh, StageInfo, assemble, publish_frame, shot_layer_path, vdb_path,
                              write_stats)
from snowpipe.depthmap import depth_map, depth_stats, ground_heights, open_ground_mask, write_frame_depth
from snowpipe.resources import estimate, voxel_size
from snowpipe.signals import kill_point
from snowpipe.wind import is_fluid, wind_stats

log = logging.getLogger(__name__)


def native() -> Any:
    """The compiled core; a clear error if the build step was skipped."""
    try:
        from snowpipe import _native
    except ImportError as exc:  # pragma: no cover - only on a broken install
        raise SnowpipeError(
            f"the native core is not built ({exc}); run the README's install command"
        ) from exc
    return _native


def set_threads(threads: int | None) -> int:
    """Cap TBB (and so every native loop) at ``threads``; None = the CPU affinity count."""
    from snowpipe.cli.common import default_threads

    count = default_threads() if threads is None else max(1, int(threads))
    native().set_thread_count(count)
    return count


def wind_velocity_sim(cfg: ShotConfig, geometry: SceneGeometry) -> np.ndarray:
    """The shot's global wind (given in the stage's axes, m/s) in the sim frame."""
    if cfg.wind.mode == "none":
        return np.zeros(3)
    return units.stage_rotation(geometry.up_axis) @ np.asarray(cfg.wind.velocity_mps, dtype=float)


def make_wind_field(cfg: ShotConfig, geometry: SceneGeometry, voxel_size_m: float) -> Any:
    """The wind-field object the core advects wind packages through (paper 4, 4.2)."""
    u = wind_velocity_sim(cfg, geometry)
    if cfg.wind.mode == "fluid":
        from snowpipe.wind import make_fluid_wind  # the stable-fluids solver

        return make_fluid_wind(cfg, geometry, u)
    return native().ConstantWind(float(u[0]), float(u[1]), float(u[2]))


def simulation_settings(cfg: ShotConfig, voxel_size_m: float) -> Any:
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
    return s


def build_simulation(cfg: ShotConfig, geometry: SceneGeometry, localized_renormalization: bool = True,
                     wind: Any = None) -> Any:
    """Scan-convert the scene and set up the dual level sets for ``cfg``: a native SnowSimulation,
    or for ``snow.method = "exposure"`` an ``ExposurePreview`` that answers the same calls."""
    lo, hi = geometry.bounds()
    dx = voxel_size(cfg, lo, hi)
    if cfg.snow.method == "exposure":
        from snowpipe.exposure import build_exposure

        return build_exposure(cfg, geometry, dx, wind_velocity_sim(cfg, geometry))
    settings = simulation_settings(cfg, dx)
    settings.localized_renormalization = localized_renormalization
    if wind is None:
        wind = make_wind_field(cfg, geometry, dx)
    receive = np.ascontiguousarray(geometry.receive, dtype=np.uint8)
    return native().SnowSimulation(
        settings,
        np.ascontiguousarray(geometry.points, dtype=np.float64),
        np.ascontiguousarray(geometry.triangles, dtype=np.int32),
        receive,
        wind,
    )


def stage_info(cfg: ShotConfig, geometry: SceneGeometry) -> StageInfo:
    first, last = cfg.shot.frames
    return StageInfo(
        shot_name=cfg.shot.name, scene_path=cfg.scene_path, up_axis=geometry.up_axis,
        meters_per_unit=geometry.meters_per_unit, fps=cfg.shot.fps, start_frame=first, end_frame=last,
    )


#: /Snow/Mesh gives snow thinner than this many voxels this thickness, reaching into the solid under it
#: (its top stays put): the first frames of a buildup then mesh as the dusting they hold, not as flecks.
#: The VDB's ``snow`` grid keeps the true layer, so that its volume is the snow's.
MESH_COVER_VOXELS = 1.0


def snow_mesh(snow_level_set: Any, geometry: SceneGeometry) -> SnowMesh:
    """The snow surface (phi_snow = 0) as a mesh in the stage's units and axes."""
    points, normals, triangles, quads = snow_level_set.mesh()
    counts = np.concatenate([np.full(len(quads), 4, np.int32), np.full(len(triangles), 3, np.int32)])
    indices = np.concatenate([quads.reshape(-1), triangles.reshape(-1)]).astype(np.int32)
    stage_points = units.sim_to_stage(points, geometry.up_axis, geometry.meters_per_unit)
    stage_normals = units.sim_to_stage_vectors(normals, geometry.up_axis)
    return SnowMesh(
        points=stage_points.astype(np.float32),
        face_vertex_counts=counts,
        face_vertex_indices=indices,
        normals=stage_normals.astype(np.float32),
    )


def write_frame_vdb(out_dir: Path, frame: int, cfg: ShotConfig, geometry: SceneGeometry,
                    snow: Any, surface: Any, voxel_size_m: float, wind: Any = None) -> Path:
    """vdb/snow.NNNN.vdb with grids ``snow`` (phi_snow) and ``surface`` (phi_dynamic), in stage
    space. With a fluid ``wind`` (``_native.FluidWind``) also the Vec3f grid ``wind``: the
    cell-centred air velocity in stage units per second and stage axes, solid cells inactive."""
    final = vdb_path(out_dir, frame)
    sim_to_stage = units.sim_to_stage_matrix(geometry.up_axis, geometry.meters_per_unit)
    metadata = {
        "snowpipe:shot": cfg.shot.name,
        "snowpipe:frame": str(int(frame)),
        "snowpipe:version": __version__,
        "snowpipe:up_axis": geometry.up_axis,
        "snowpipe:meters_per_unit": repr(geometry.meters_per_unit),
        "snowpipe:temperature_c": repr(cfg.snow.temperature_c),
        "snowpipe:package_radius_m": repr(cfg.snow.package_radius_m),
        "snowpipe:voxel_size_m": repr(voxel_size_m),
    }
    fluid = wind if is_fluid(wind) else None
    if fluid is not None:
        metadata["snowpipe:fluid_cell_size_m"] = repr(float(fluid.cell_size))
    with atomic_path(final) as tmp:
        native().write_vdb(str(tmp), [snow, surface], ["snow", "surface"], metadata,
                           np.ascontiguousarray(sim_to_stage), 1.0 / geometry.meters_per_unit, fluid)
    return final


def prepare_out_dir(out_dir: Path) -> Path:
    out_dir = Path(out_dir)
    if out_dir.exists() and not out_dir.is_dir():
        raise OutputError(f"{out_dir}: the output path exists and is a file, not a folder")
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
        probe = out_dir / ".snowpipe-write-test"
        probe.write_text("")
        probe.unlink()
    except OSError as exc:
        raise OutputError(f"{out_dir}: the output folder cannot be written ({exc.strerror})") from None
    return out_dir


@dataclass
class SimulationResult:
    out_dir: Path
    frames_published: list[int] = field(default_factory=list)
    stats: dict[str, Any] = field(default_factory=dict)
    simulation: Any = None  #: the native SnowSimulation, for tests that inspect the grids

    @property
    def shot_layer(self) -> Path:
        return self.out_dir / "shot_snow.usda"


def scene_record(geometry: SceneGeometry) -> dict[str, Any]:
    """``stats.json``'s ``scene``: units and bound, so two outputs can be checked comparable."""
    low, high = geometry.bounds()
    return {"up_axis": geometry.up_axis, "meters_per_unit": geometry.meters_per_unit,
            "bounds_m": {"min": low.tolist(), "max": high.tolist()}}


def frame_record(frame: int, sim: Any, snow: Any, timings: dict[str, float]) -> dict[str, Any]:
    """stats.json's record of a frame: the method's counts (``packages``, or ``exposure`` for the
    exposure method), the volumes (the same keys for both methods), voxels and wall times."""
    from snowpipe.exposure import ExposurePreview

    a = sim.accounting()
    if isinstance(sim, ExposurePreview):
        counts: dict[str, Any] = {"exposure": sim.counts()}
    else:
        counts = {"packages": {
            "emitted": a["packages_emitted"],
            "in_flight": a["packages_in_flight"],
            "deposited": a["packages_deposited"],
            "lost": a["packages_lost"],
            "slid": a["packages_slid"],
            "propagations": a["propagations"],
        }}
    return {
        "frame": frame,
        **counts,
        "volume_m3": {
            "emitted": a["volume_emitted"],
            "deposited": a["volume_deposited"],
            "in_flight": a["volume_in_flight"],
            "lost": a["volume_lost"],
            "lost_unresolved": a["volume_unresolved"],
            "slid": a["volume_slid"],
            "measured": sim.snow_volume(),
        },
        "active_voxels": {"snow": snow.active_voxel_count},
        "flushes": a["flushes"],
        "wall_time_s": dict(timings),
    }


def run_simulation(
    cfg: ShotConfig,
    out_dir: Path | None = None,
    frames: tuple[int, int] | None = None,
    threads: int | None = None,
    on_frame: Callable[[int, dict[str, Any]], None] | None = None,
    *,
    restart: bool = False,
    max_memory_bytes: int | None = None,
    stop: Any = None,
    lock_wait_s: float = 0.0,
) -> SimulationResult:
    """Simulate ``cfg`` and publish frames ``frames`` (default: the shot's range) under ``out_dir``.

    The simulation is sequential, so frames before ``frames[0]`` are simulated too; only the
    requested range is published. After every frame a checkpoint is written under
    ``OUT/checkpoint`` (``snowpipe.checkpoint``); a later call with the same settings and scene
    resumes after the last complete frame, and does nothing when the range is published
    already. ``restart`` discards the checkpoint first. ``max_memory_bytes`` refuses a shot whose
    estimate (``snowpipe.resources.estimate``) exceeds it; the estimate must also fit the
    machine's available memory. ``stop`` (``snowpipe.signals.StopFlag``) is checked after each
    frame's checkpoint: when set, the run ends with ``Interrupted``.

    The run holds ``out_dir``'s exclusive lock (``snowpipe.lock``), waiting up to
    ``lock_wait_s`` for another writer, and marks the folder as being republished from its
    first frame publish until the new assembly is written.

    Raises SnowpipeError subclasses for bad input: CheckpointError for a corrupt checkpoint or
    one written for other settings, ResourceError for the memory guard, LockHeld when another
    live process writes ``out_dir``.
    """
    first, last = cfg.shot.frames
    publish_from, publish_to = frames if frames is not None else (first, last)
    if publish_from < first or publish_to > last or publish_to < publish_from:
        raise SnowpipeError(f"--frames {publish_from}-{publish_to} is outside the shot's frames {first}-{last}")
    out_dir = prepare_out_dir(Path(out_dir) if out_dir is not None else cfg.default_out_dir())
    with output_lock(out_dir, EXCLUSIVE, "sim", lock_wait_s) as lease:
        return _run_locked(cfg, out_dir, (publish_from, publish_to), threads, on_frame, restart,
                           max_memory_bytes, stop, lease)


def _run_locked(cfg: ShotConfig, out_dir: Path, frames: tuple[int, int], threads: int | None,
                on_frame: Callable[[int, dict[str, Any]], None] | None, restart: bool,
                max_memory_bytes: int | None, stop: Any, lease: Lease) -> SimulationResult:
    """``run_simulation``'s work, inside the output folder's exclusive lock."""
    first, last = cfg.shot.frames
    publish_from, publish_to = frames
    remove_temporaries(out_dir)
    if restart:
        checkpoint.discard(out_dir)
        log.info("--restart: discarded any checkpoint under %s", checkpoint.checkpoint_dir(out_dir))
    ckpt = checkpoint.load(out_dir)
    if ckpt is not None:
        _check_settings(cfg, ckpt, out_dir)
    set_threads(threads)

    with log_context(phase="ingest"):
        t0 = time.perf_counter()
        with usd_diagnostics_as_log():
            geometry = load_scene(cfg.scene_path)
        lo, hi = geometry.bounds()
        check_memory(cfg, geometry, max_memory_bytes)
        log.info("scene %s: %d triangles, up %s, %g m/unit", cfg.scene_path, len(geometry.triangles),
                 geometry.up_axis, geometry.meters_per_unit)
        with usd_diagnostics_as_log():
            fingerprint = shot_hash(cfg)
        ingest_s = time.perf_counter() - t0
    if ckpt is not None and ckpt.config_hash != fingerprint:
        raise CheckpointError(
            f"{checkpoint.manifest_path(out_dir)}: the checkpoint was written for another version of "
            f"the scene {cfg.scene_path} (or a layer it uses) or of snowpipe or its native build; rerun "
            f"with --restart to discard it, or use another --out")
    info = stage_info(cfg, geometry)
    result = SimulationResult(out_dir=out_dir)
    if ckpt is not None:
        ckpt.published = [f for f in ckpt.published if _frame_files_exist(out_dir, f)]
        if ckpt.finished(publish_from, publish_to) and shot_layer_path(out_dir).is_file():
            log.info("frames %d-%d are already published in %s with these settings: nothing to do",
                     publish_from, publish_to, out_dir)
            clear_publishing(out_dir)  # a run killed after its assembly left the mark
            result.stats = _read_stats(out_dir)
            return result

    with log_context(phase="scan"):
        t0 = time.perf_counter()
        dx = voxel_size(cfg, lo, hi)
        wind = make_wind_field(cfg, geometry, dx)
        sim = build_simulation(cfg, geometry, wind=wind)
        # The fluid's initial steady solve runs inside construction, once the scene is scanned.
        wind_s = float(sim.initial_wind_s)
        scan_s = time.perf_counter() - t0 - wind_s
        log.info("voxel %.4g m, band %d voxels, theta_AOR %.3f deg, %d volume / %d sheet components (%.2fs)",
                 dx, sim.half_width_voxels, sim.angle_of_repose_deg, sim.volume_components,
                 sim.sheet_components, scan_s)
    result.simulation = sim

    needed = [f for f in range(publish_from, publish_to + 1) if ckpt is None or f not in ckpt.published]
    records: list[dict[str, Any]] = []
    published: set[int] = set(ckpt.published) if ckpt is not None else set()
    start = first
    ground: np.ndarray | None = None  # the depth maps' bare-scene heights, once per shot
    open_mask: np.ndarray | None = None  # and their open ground
    if ckpt is not None and (not needed or needed[0] > ckpt.last_frame_done):
        with log_context(phase="resume"):
            checkpoint.restore(sim, ckpt, out_dir, native(), wind)
            records = list(ckpt.records)
            start = ckpt.last_frame_done + 1
            if ckpt.frames_done:
                log.info("resuming after frame %d from %s", ckpt.last_frame_done, checkpoint.checkpoint_dir(out_dir))
                if cfg.wind.mode == "fluid" and not checkpoint.has_wind_state(ckpt):
                    log.warning("wind.mode = fluid: the checkpoint holds no fluid state; the resumed "
                                "wind restarts from the restored surface, so frames after %d can differ "
                                "from an uninterrupted run", ckpt.last_frame_done)
    elif ckpt is not None:
        log.info("frame %d is not published and lies before the checkpoint (frame %d): simulating "
                 "from frame %d", needed[0], ckpt.last_frame_done, first)
    state = checkpoint.Checkpoint(
        config_hash=fingerprint, settings=hashed_settings(cfg), frames=[first, last], frames_done=0,
        next_package_id=0, voxel_size_m=float(dx), accounting={}, records=records,
        published=sorted(published), assembled=list(ckpt.assembled) if ckpt is not None else [],
        version=__version__,
    )
    stats: dict[str, Any] = {
        "shot": cfg.shot.name,
        "snowpipe_version": __version__,
        "method": cfg.snow.method,
        "settings": cfg.to_dict(),
        "voxel_size_m": dx,
        "angle_of_repose_deg": sim.angle_of_repose_deg,
        "narrow_band_half_width_voxels": sim.half_width_voxels,
        "setup_time_s": {"ingest": ingest_s, "scan_convert": scan_s, "wind": wind_s},
        "scene": scene_record(geometry),
        "frames": records,
    }
    bar = _progress(publish_to - start + 1)
    for frame in range(start, publish_to + 1):
        with log_context(frame=frame, phase="simulate"):
            t0 = time.perf_counter()
            kill_point("trace", frame)
            timings = sim.simulate_frame()
            snow = sim.phi_snow()
            timings["total"] = time.perf_counter() - t0
        if ground is None:
            ground = ground_heights(sim, geometry)
            open_mask = open_ground_mask(ground, geometry)
        depth = None
        if frame >= publish_from:
            with log_context(frame=frame, phase="publish"):
                t0 = time.perf_counter()
                lease.check()
                mark_publishing(out_dir, lease)
                write_frame_vdb(out_dir, frame, cfg, geometry, snow, sim.phi_dynamic, dx, wind)
                depth = write_frame_depth(out_dir, frame, sim, geometry, ground=ground)
                kill_point("publish", frame)
                publish_frame(out_dir, frame, info, snow_mesh(sim.phi_snow(MESH_COVER_VOXELS), geometry),
                              wind=is_fluid(wind))
                result.frames_published.append(frame)
                published.add(frame)
                timings["publish"] = time.perf_counter() - t0
        record = frame_record(frame, sim, snow, timings)
        if depth is None:  # a frame simulated again only to reach the first one to publish
            depth = depth_map(sim, geometry, ground=ground)
        record["depth_m"] = depth_stats(depth, open_mask)
        fluid = wind_stats(wind)
        if fluid is not None:
            record["wind"] = fluid
        records.append(record)
        with log_context(frame=frame, phase="checkpoint"):
            state.frames_done = sim.frames_done
            state.next_package_id = int(sim.next_package_id)
            state.accounting = dict(sim.accounting())
            state.records = records
            state.published = sorted(published)
            lease.check()
            checkpoint.save(out_dir, state, sim, native(), wind)
        with log_context(frame=frame, phase="simulate"):
            log.info("frame %d: %s; snow %.4g m3 (%.2fs)", frame, _frame_summary(record),
                     record["volume_m3"]["measured"], timings["total"])
        if on_frame is not None:
            on_frame(frame, record)
        if bar is not None:
            bar.update(1)
            bar.set_postfix(snow_m3=f"{record['volume_m3']['measured']:.3g}")
        if stop and frame < publish_to:
            if bar is not None:
                bar.close()
            raise Interrupted(f"{stop.signal_name}: stopped after frame {frame}; the checkpoint in "
                              f"{checkpoint.checkpoint_dir(out_dir)} is complete, rerun the same command to resume")
    if bar is not None:
        bar.close()
    with log_context(phase="assemble"):
        kill_point("assemble", publish_to)
        lease.check()
        stats["sim_time_s"] = sum(r["wall_time_s"]["total"] for r in records)
        write_stats(out_dir, stats)
        assembled = _published_frames(out_dir, first, last)
        assemble(out_dir, info, assembled)
        state.assembled = assembled
        checkpoint.write_manifest(out_dir, state)
        clear_publishing(out_dir)
    result.stats = stats
    return result


def _frame_summary(record: dict[str, Any]) -> str:
    """The log's words for a frame record: its packages, or the exposure's rays and volumes."""
    if "packages" in record:
        a = record["packages"]
        return f"{a['emitted']} emitted, {a['deposited']} deposited, {a['lost']} lost, {a['in_flight']} in flight"
    v = record["volume_m3"]
    return (f"{record['exposure']['rays']} rays, {v['deposited']:.4g} m3 held of {v['emitted']:.4g} m3 caught, "
            f"{v['lost']:.4g} m3 lost")


@contextmanager
def usd_diagnostics_as_log() -> Iterator[None]:
    """Route USD's own warnings (printed to stderr by default) into this module's log.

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
            log.log(logging.DEBUG if failed else logging.WARNING, "USD: %s", text)
        del delegate


def shot_hash(cfg: ShotConfig) -> str:
    """The checkpoint key: settings (config_hash), the shot's last frame, the scene fingerprint
    (scene file and the layers it uses), the snowpipe version and the native build.

    The last frame is included because the per-frame snowfall is the shot's total over its frame
    count (``SimulationSettings.frame_count``): extending a shot changes every frame.
    """
    last = cfg.shot.frames[1]
    extra = (f"last_frame={last}\0snowpipe={__version__}\0native={native_build_id()}\0".encode()
             + checkpoint.scene_fingerprint(cfg.scene_path))
    return config_hash(cfg, extra=extra)


def native_build_id() -> str:
    """sha256 of the compiled core's file: a rebuilt core may simulate differently, so its
    checkpoints are not resumed (the results would mix two builds)."""
    return checkpoint.sha256_file(Path(native().__file__))


def _check_settings(cfg: ShotConfig, ckpt: checkpoint.Checkpoint, out_dir: Path) -> None:
    changed = checkpoint.changed_setting(ckpt.settings, json.loads(json.dumps(hashed_settings(cfg))))
    if changed is not None:
        raise CheckpointError(
            f"{checkpoint.manifest_path(out_dir)}: the checkpoint was written with other settings: "
            f"{changed}; rerun with --restart to discard it and simulate from frame {cfg.shot.frames[0]}, "
            f"or use another --out")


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


def check_memory(cfg: ShotConfig, geometry: SceneGeometry, max_memory_bytes: int | None) -> None:
    """Refuse (ResourceError) a shot whose memory estimate exceeds the limit or MemAvailable."""
    lo, hi = geometry.bounds()
    est = estimate(cfg, lo, hi, geometry.surface_area())
    limits = []
    if max_memory_bytes is not None:
        limits.append((max_memory_bytes, f"--max-memory {_mib(max_memory_bytes)}"))
    available = available_memory_bytes()
    if available is not None:
        limits.append((available, f"the machine's available memory ({_mib(available)}, /proc/meminfo MemAvailable)"))
    for limit, what in limits:
        if est.memory_bytes > limit:
            grid = (f"raise grid.voxel_size_m (now {cfg.grid.voxel_size_m:g})" if cfg.grid.voxel_size_m is not None
                    else f"lower grid.resolution (now {cfg.grid.resolution}) or give a coarser grid.voxel_size_m")
            raise ResourceError(
                f"{cfg.path}: estimated memory {_mib(est.memory_bytes)} ({est.active_voxels} voxels of "
                f"{est.voxel_size_m:.4g} m, {est.packages} packages) exceeds {what}; {grid}, or raise "
                f"snow.package_radius_m (now {cfg.snow.package_radius_m:g})")
    log.debug("memory estimate %s fits %s", _mib(est.memory_bytes), [w for _, w in limits])


def remove_temporaries(out_dir: Path) -> None:
    """Delete what a killed run left under temporary names (never read; see fsutil.atomic_path).

    Only the names ``atomic_path`` and ``assemble`` make (``.<stem>.<random>.tmp<ext>`` and
    ``.assemble.<random>``) in OUT, OUT/frames, OUT/vdb and OUT/checkpoint are touched.
    """
    from snowpipe.publish import FRAMES_DIR, VDB_DIR

    for folder in (out_dir, out_dir / FRAMES_DIR, out_dir / VDB_DIR, checkpoint.checkpoint_dir(out_dir)):
        if not folder.is_dir():
            continue
        for path in folder.glob(".*"):
            if path.is_dir() and path.name.startswith(".assemble."):
                shutil.rmtree(path, ignore_errors=True)
            elif path.is_file() and re.fullmatch(r"\..+\.[^.]+\.tmp(\.\w+)?", path.name):
                path.unlink(missing_ok=True)


def _mib(n: int) -> str:
    return f"{n / 1024**3:.2f} GiB" if n >= 1024**3 else f"{n / 1024**2:.1f} MiB"


def _frame_files_exist(out_dir: Path, frame: int) -> bool:
    from snowpipe.publish import frame_layer_path

    return vdb_path(out_dir, frame).is_file() and frame_layer_path(out_dir, frame).is_file()


def _read_stats(out_dir: Path) -> dict[str, Any]:
    try:
        return json.loads((out_dir / STATS_NAME).read_text())
    except (OSError, ValueError):
        return {}


def _published_frames(out_dir: Path, first: int, last: int) -> list[int]:
    from snowpipe.publish import frame_layer_path

    return [f for f in range(first, last + 1) if frame_layer_path(out_dir, f).exists()]


def _progress(total: int) -> Any:
    if not progress_enabled():
        return None
    from tqdm import tqdm

    return tqdm(total=total, unit="frame", desc="sim", leave=False)

