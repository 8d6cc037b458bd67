"""Run a shot: ingest the scene, advance the native snow core frame by frame, publish each frame.

This is the library behind ``snowpipe sim``; tests call :func:`run_simulation` directly.
Frames are snapshots of the buildup (paper section 1): frame ``i`` of ``n`` has received
``i/n`` of the shot's snowfall.
"""
from __future__ import annotations

import logging
import time
from contextlib import contextmanager
from dataclasses import dataclass, field
from functools import partial
from pathlib import Path
from typing import Any, Callable, Iterator

import numpy as np

from snowpipe import __version__, core, drift
from snowpipe.config import ShotConfig, hashed_settings
from snowpipe.exceptions import CheckpointError, Interrupted, SnowpipeError
from snowpipe.ingest import SceneGeometry, load_scene
from snowpipe.plumbing import checkpoint
from snowpipe.plumbing.lock import EXCLUSIVE, Lease, clear_publishing, mark_publishing, output_lock
from snowpipe.plumbing.log import held_warnings, log_context, progress_enabled, usd_diagnostics_as_log
from snowpipe.plumbing.outdir import check_output_folder, prepare_out_dir, remove_if_untouched, remove_temporaries
from snowpipe.plumbing.resources import check_scale, estimate, voxel_size
from snowpipe.plumbing.signals import kill_point, kill_point_armed
from snowpipe.publish.depthmap import depth_map, depth_stats, ground_heights, open_ground_mask, write_frame_depth
from snowpipe.publish.layout import frame_published, published_frame_files, published_frames, shot_layer_path
from snowpipe.publish.stats import frame_record, read_stats, scene_record, stats_problem, write_stats
from snowpipe.publish.usd import StageInfo, assemble, publish_frame
from snowpipe.publish.queue import FrameSnapshot, PublishQueue, take_snapshot
from snowpipe.publish.vdb import MESH_COVER_VOXELS, snow_mesh, stage_wind_grid, write_frame_vdb
from snowpipe.snowmodel import build_simulation, make_wind_field, set_threads
from snowpipe.wind import is_fluid, wind_stats

log = logging.getLogger(__name__)


def stage_info(cfg: ShotConfig, geometry: SceneGeometry) -> StageInfo:
    first, last = cfg.shot.frames
    return StageInfo(
        shot_name=cfg.shot.name, scene_path=cfg.scene_path, up_axis=geometry.up_axis,
        meters_per_unit=geometry.meters_per_unit, fps=cfg.shot.fps, start_frame=first, end_frame=last,
        scene_given_absolute=Path(cfg.shot.scene).is_absolute(),
    )


@dataclass
class SimulationResult:
    out_dir: Path
    frames_published: list[int] = field(default_factory=list)
    stats: dict[str, Any] = field(default_factory=dict)
    simulation: Any = None  #: the native SnowSimulation, for tests that inspect the grids

    @property
    def shot_layer(self) -> Path:
        return shot_layer_path(self.out_dir)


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
    force: bool = False,
    overlap: bool = True,
) -> SimulationResult:
    """Simulate ``cfg`` and publish frames ``frames`` (default: the shot's range) under ``out_dir``.

    The simulation is sequential, so frames before ``frames[0]`` are simulated too; only the
    requested range is published. After every frame a checkpoint is written under
    ``OUT/checkpoint`` (``snowpipe.plumbing.checkpoint``); a later call with the same settings and scene
    resumes after the last complete frame, and does nothing when the range is published
    already. ``restart`` discards the checkpoint once the scene and the guard rails pass. The
    scale guard rails (``snowpipe.plumbing.resources.check_scale``) refuse a shot whose r_wp is under a quarter voxel (and warn under
    two), whose estimated work is absurd for one machine, or whose memory estimate exceeds
    ``max_memory_bytes`` or the machine's available memory; ``force`` goes ahead anyway. ``stop`` (``snowpipe.plumbing.signals.StopFlag``) is checked after each
    frame's checkpoint: when set, the run ends with ``Interrupted``. Each frame publishes while
    the next one simulates (``snowpipe.publish.queue``); ``overlap=False`` publishes it first
    (the same bytes, slower: the serial reference).

    The run holds ``out_dir``'s exclusive lock (``snowpipe.plumbing.lock``), waiting up to
    ``lock_wait_s`` for another writer, and marks the folder as being republished from its
    first frame publish until the new assembly is written.

    Raises SnowpipeError subclasses for bad input: CheckpointError for a corrupt checkpoint or
    one written for other settings, ResourceError for the guard rails, LockHeld when another
    live process writes ``out_dir``.
    """
    first, last = cfg.shot.frames
    publish_from, publish_to = frames if frames is not None else (first, last)
    if publish_from < first or publish_to > last or publish_to < publish_from:
        raise SnowpipeError(f"--frames {publish_from}-{publish_to} is outside the shot's frames {first}-{last}")
    with output_folder(cfg, out_dir, restart) as out_dir:
        with output_lock(out_dir, EXCLUSIVE, "sim", lock_wait_s) as lease:
            return _run_locked(cfg, out_dir, (publish_from, publish_to), threads, on_frame, restart,
                               max_memory_bytes, stop, lease, force, overlap)


@contextmanager
def output_folder(cfg: ShotConfig, out_dir: Path | None, restart: bool) -> Iterator[Path]:
    """The shot's output folder (``out_dir``, or the shot's default), refused with OutputError
    where publishing would overwrite what the user has (``check_output_folder``), then created.
    A folder made here is removed again if the block is refused before it wrote anything."""
    out_dir = Path(out_dir) if out_dir is not None else cfg.default_out_dir()
    with usd_diagnostics_as_log(log, quiet=True):  # ingest reports what is wrong with the scene
        check_output_folder(out_dir, checkpoint.scene_layer_paths(cfg.scene_path), restart)
    created = not out_dir.exists()
    prepare_out_dir(out_dir)
    try:
        yield out_dir
    except SnowpipeError:
        if created:
            remove_if_untouched(out_dir)
        raise


def _run_locked(cfg: ShotConfig, out_dir: Path, frames: tuple[int, int], threads: int | None,
                on_frame: Callable[[int, dict[str, Any]], None] | None, restart: bool,
                max_memory_bytes: int | None, stop: Any, lease: Lease, force: bool,
                overlap: bool = True) -> SimulationResult:
    """``run_simulation``'s work, inside the output folder's exclusive lock."""
    first, last = cfg.shot.frames
    publish_from, publish_to = frames
    remove_temporaries(out_dir)
    # --restart discards the checkpoint only once the scene and the guard rails have passed, so
    # that a refused run leaves the folder as it was.
    ckpt = None if restart else checkpoint.load(out_dir)
    if ckpt is not None:
        checkpoint.check_settings(cfg, ckpt, out_dir)
    set_threads(threads)

    with log_context(phase="ingest"):
        t0 = time.perf_counter()
        # What ingest finds (animated prims, dropped faces, cages) waits for the checks below.
        with usd_diagnostics_as_log(log), held_warnings("snowpipe.ingest", "snowpipe.geometry") as findings:
            geometry = load_scene(cfg.scene_path, cfg.shot.frames[0])
        lo, hi = geometry.bounds()
        scale_warnings = check_scale(cfg, estimate(cfg, lo, hi, geometry.surface_area(), geometry.up_axis),
                                     max_memory_bytes, force=force)
        log.info("scene %s: %d triangles, up %s, %g m/unit", cfg.scene_path, len(geometry.triangles),
                 geometry.up_axis, geometry.meters_per_unit)
        with usd_diagnostics_as_log(log):
            inputs = checkpoint.shot_inputs(cfg)
            fingerprint = checkpoint.shot_hash(cfg, inputs)
        ingest_s = time.perf_counter() - t0
    if ckpt is not None and ckpt.config_hash != fingerprint:
        change = checkpoint.changed_input(ckpt.inputs, inputs)
        what = (f"{change} since the checkpoint was written" if change else
                f"the checkpoint was written for another version of the scene {cfg.scene_path} (or a layer it "
                f"uses) or of snowpipe or its native build")
        raise CheckpointError(f"{checkpoint.manifest_path(out_dir)}: {what}; rerun with --restart to discard it, "
                              f"or use another --out")
    if ckpt is not None:
        checkpoint.check_shot_name(cfg, ckpt, out_dir)
    if restart:
        checkpoint.discard(out_dir)
        # The discarded run's frames go too: one outside the new range (a shorter shot) or outside
        # --frames would otherwise be assembled beside frames simulated with other settings.
        stale = published_frame_files(out_dir)
        if stale:
            mark_publishing(out_dir, lease)
            for path in stale:
                path.unlink()
        log.info("--restart: discarded any checkpoint under %s and %d published frame files",
                 checkpoint.checkpoint_dir(out_dir), len(stale))
    findings.emit_held()
    for warning in scale_warnings:
        log.warning("%s", warning)
    info = stage_info(cfg, geometry)
    result = SimulationResult(out_dir=out_dir)
    if ckpt is not None:
        ckpt.published = [f for f in ckpt.published if frame_published(out_dir, f)]
        # A damaged stats.json is written again from the checkpoint's records (the resume below).
        if ckpt.finished(publish_from, publish_to) and shot_layer_path(out_dir).is_file() \
                and stats_problem(out_dir) is None:
            log.info("frames %d-%d are already published in %s with these settings: nothing to do",
                     publish_from, publish_to, out_dir)
            clear_publishing(out_dir)  # a run killed after its assembly left the mark
            result.stats = read_stats(out_dir)
            return result

    with log_context(phase="scan"):
        t0 = time.perf_counter()
        dx = voxel_size(cfg, lo, hi)
        with core.native_errors(str(cfg.path)):
            wind = make_wind_field(cfg, geometry)
        sim = build_simulation(cfg, geometry, wind=wind)
        # The fluid's initial steady solve runs inside construction, once the scene is scanned.
        wind_s = float(sim.initial_wind_s)
        scan_s = time.perf_counter() - t0 - wind_s
        log.info("voxel %.4g m, band %d voxels, theta_AOR %.3f deg, %d volume / %d sheet components (%.2fs)",
                 dx, sim.half_width_voxels, sim.angle_of_repose_deg, sim.volume_components,
                 sim.sheet_components, scan_s)
        _report_reoriented(geometry, sim.reoriented_triangles)
        _report_unresolved(geometry, sim.phi_static, dx)
    result.simulation = sim

    needed = [f for f in range(publish_from, publish_to + 1) if ckpt is None or f not in ckpt.published]
    records: list[dict[str, Any]] = []
    published: set[int] = set(ckpt.published) if ckpt is not None else set()
    start = first
    ground: np.ndarray | None = None  # the depth maps' bare-scene heights, once per shot
    open_mask: np.ndarray | None = None  # and their open ground
    resumed = ckpt is not None and (not needed or needed[0] > ckpt.last_frame_done)
    if resumed:
        with log_context(phase="resume"):
            checkpoint.restore(sim, ckpt, out_dir, wind)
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
    # A resume starts from the checkpoint's own state: when no frame is left to simulate (a kill
    # or a full disk after the last frame's checkpoint), the assembly writes this manifest as it is.
    state = checkpoint.Checkpoint(
        config_hash=fingerprint, settings=hashed_settings(cfg), frames=[first, last],
        frames_done=ckpt.frames_done if resumed else 0,
        next_package_id=int(ckpt.next_package_id) if resumed else 0, voxel_size_m=float(dx),
        accounting=dict(ckpt.accounting) if resumed else {}, records=records,
        published=sorted(published), assembled=list(ckpt.assembled) if ckpt is not None else [],
        version=__version__, shot_name=cfg.shot.name, inputs=inputs,
    )
    if resumed:
        state.files = dict(ckpt.files)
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

    def publish_and_checkpoint(frame: int, snap: FrameSnapshot, record: dict[str, Any], progress: dict[str, Any],
                               queue: PublishQueue) -> None:
        """Frame ``frame``'s files, then its checkpoint: a PublishQueue job (snowpipe.publish.queue)."""
        t0 = time.perf_counter()
        depth = None
        snow = snap.snow()
        record["active_voxels"] = {"snow": snow.active_voxel_count}
        if frame >= publish_from:
            with log_context(frame=frame, phase="publish"):
                lease.check()
                mark_publishing(out_dir, lease)
                _, volume_extent = write_frame_vdb(out_dir, frame, cfg, geometry, snow, snap.phi_dynamic, dx,
                                                   wind if is_fluid(wind) else None, snap.wind_grid)
                queue.step()
                depth = write_frame_depth(out_dir, frame, snap, geometry, ground=ground)
                if "drift" in progress:
                    drift.write_drift_png(out_dir, frame, progress["drift"])
                kill_point("publish", frame)
                queue.step()
                mesh = snow_mesh(snap.snow(MESH_COVER_VOXELS), geometry, cfg.publish.mesh_adaptivity)
                publish_frame(out_dir, frame, info, mesh, wind=is_fluid(wind), volume_extent=volume_extent)
                result.frames_published.append(frame)
                published.add(frame)
                record["wall_time_s"]["publish"] = time.perf_counter() - t0
        if depth is None:  # a frame simulated again only to reach the first one to publish
            depth = depth_map(snap, geometry, ground=ground)
        record["depth_m"] = depth_stats(depth, open_mask)
        queue.step()  # an abandoned frame writes no checkpoint: the last one stays as it was
        records.append(record)
        with log_context(frame=frame, phase="checkpoint"):
            state.frames_done = progress["frames_done"]
            state.next_package_id = progress["next_package_id"]
            state.accounting = progress["accounting"]
            state.records = records
            state.published = sorted(published)
            lease.check()
            checkpoint.save(out_dir, state, snap, snap.wind_state)
        with log_context(frame=frame, phase="simulate"):
            log.info("frame %d: %s; snow %.4g m3 (%.2fs)", frame, _frame_summary(record),
                     record["volume_m3"]["measured"], record["wall_time_s"]["total"])
        if on_frame is not None:
            on_frame(frame, record)
        if bar is not None:
            bar.update(1)
            bar.set_postfix(snow_m3=f"{record['volume_m3']['measured']:.3g}")

    drift_threshold = (drift.threshold_friction_velocity(cfg, core.native())
                       if cfg.drift.mode != "none" else None)
    with PublishQueue(overlap) as queue:
        for frame in range(start, publish_to + 1):
            with log_context(frame=frame, phase="simulate"):
                t0 = time.perf_counter()
                if kill_point_armed("trace", frame):
                    queue.wait()
                kill_point("trace", frame)
                timings = sim.simulate_frame()
                if ground is None:
                    ground = ground_heights(sim, geometry)
                    open_mask = open_ground_mask(ground, geometry)
                waited = time.perf_counter()
                queue.wait()  # one frame in flight: the previous frame's files and checkpoint are done
                waited = time.perf_counter() - waited
                snap = take_snapshot(sim, wind, cfg.publish.band_voxels,
                                     (lambda w: stage_wind_grid(w, geometry))
                                     if frame >= publish_from and is_fluid(wind) else None)
                timings["total"] = time.perf_counter() - t0 - waited
                record = frame_record(frame, sim, timings)
                fluid = wind_stats(wind)
                if fluid is not None:
                    record["wind"] = fluid
                progress = {"frames_done": sim.frames_done, "next_package_id": int(sim.next_package_id),
                            "accounting": dict(sim.accounting())}
                if drift_threshold is not None:  # the frame's drift, taken before the next frame runs
                    progress["drift"] = sim.last_drift()
                    record["drift"] = drift.drift_record(progress["drift"], progress["accounting"], drift_threshold)
            queue.submit(partial(publish_and_checkpoint, frame, snap, record, progress, queue))
            del snap  # the job holds the only reference: its grids go when it is done
            if stop and frame < publish_to:
                queue.wait()
                if bar is not None:
                    bar.close()
                raise Interrupted(f"{stop.signal_name}: stopped after frame {frame}; the checkpoint in "
                                  f"{checkpoint.checkpoint_dir(out_dir)} is complete, rerun the same command "
                                  f"(without --restart) to resume")
    if bar is not None:
        bar.close()
    with log_context(phase="assemble"):
        kill_point("assemble", publish_to)
        lease.check()
        stats["sim_time_s"] = sum(r["wall_time_s"]["total"] for r in records)
        write_stats(out_dir, stats)
        assembled = published_frames(out_dir, first, last)
        assemble(out_dir, info, assembled)
        state.assembled = assembled
        checkpoint.write_manifest(out_dir, state)
        clear_publishing(out_dir)
    result.stats = stats
    return result


def _report_reoriented(geometry: SceneGeometry, triangles: list[int]) -> None:
    """One warning naming the prims whose faces the scan conversion turned to match their
    closed surface (a DCC export's flipped faces): the snow is right, the asset still wants a fix."""
    if not triangles:
        return
    prims = sorted({geometry.prim_paths[i] for i in np.unique(geometry.triangle_prim[np.asarray(triangles)])})
    log.warning("%s: %d triangles of %d prims (first %s) are wound against the rest of their closed surface; "
                "they collide turned to match it", geometry.source, len(triangles), len(prims), prims[0])


#: How far inside each face (voxels) phi_static is read to see whether the level set holds the
#: solid: a held one is inside there (phi = -0.25 voxel on a flat face), one that fell between
#: the voxel centres is outside.
_PROBE_DEPTH_VOXELS = 0.25


def unresolved_prims(geometry: SceneGeometry, phi_static: Any, voxel_size_m: float) -> list[tuple[str, float]]:
    """The prims that the level set does not hold, with phi_static (voxels) a quarter voxel
    inside their faces at the median: closed solids thinner than about half a voxel (a 5 cm
    table top on a 9 cm grid) fall between the voxel centres and leave no inside, so snow passes
    through them. Open meshes are sheets thick enough to hold, and pass."""
    tris = np.asarray(geometry.triangles)
    if not len(tris):
        return []
    normals = geometry.area_vectors()
    length = np.linalg.norm(normals, axis=1, keepdims=True)
    normals = np.divide(normals, length, out=np.zeros_like(normals), where=length > 0)
    probes = np.asarray(geometry.points)[tris].mean(axis=1) - _PROBE_DEPTH_VOXELS * voxel_size_m * normals
    phi = np.asarray(phi_static.sample(np.ascontiguousarray(probes))) / voxel_size_m
    prim = np.asarray(geometry.triangle_prim)
    order = np.argsort(prim, kind="stable")
    starts = np.flatnonzero(np.r_[True, np.diff(prim[order]) != 0])
    found = []
    for begin, end in zip(starts, np.r_[starts[1:], len(order)]):
        median = float(np.median(phi[order[begin:end]]))
        if median > 0.0:
            found.append((geometry.prim_paths[prim[order[begin]]], median))
    return found


def _report_unresolved(geometry: SceneGeometry, phi_static: Any, voxel_size_m: float) -> None:
    """One warning naming the prims the grid does not hold, with what to do about them."""
    found = unresolved_prims(geometry, phi_static, voxel_size_m)
    if found:
        path, off = found[0]
        log.warning("%s: %d prims are thinner than the grid holds (first %s: a quarter voxel inside its faces the "
                    "level set is %.2g voxels outside): snow passes through them; use a finer grid (a voxel under "
                    "twice their thickness) or thicker geometry", geometry.source, len(found), path, off)


def _frame_summary(record: dict[str, Any]) -> str:
    """The log's words for a frame record: its packages, or the exposure's rays and volumes."""
    if "packages" in record:
        a = record["packages"]
        return f"{a['emitted']} emitted, {a['deposited']} deposited, {a['lost']} lost, {a['in_flight']} in flight"
    v = record["volume_m3"]
    return (f"{record['exposure']['rays']} rays, {v['deposited']:.4g} m3 held of {v['emitted']:.4g} m3 caught, "
            f"{v['lost']:.4g} m3 lost")


def _progress(total: int) -> Any:
    if not progress_enabled():
        return None
    from tqdm import tqdm

    return tqdm(total=total, unit="frame", desc="sim", leave=False)

