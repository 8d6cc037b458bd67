"""Render a published shot: turntable and buildup frames, mattes, movies and a contact sheet.

Frame numbering (so farm chunks compose): buildup frames are numbered by sim frame, and the
``turntable_frames`` turntable frames are numbered on the same timeline from the shot's first
frame (``first .. first + N - 1``). ``frames=(A, B)`` renders every buildup and turntable
frame whose number lies in [A, B]; :func:`full_frame_range` gives the range that covers
everything. The turntable is rendered at the last sim frame.

Each frame writes a scene-linear EXR with the snow matte as channel ``snow.A``, the matte as
an 8-bit PNG (``<sequence>_snowmatte.NNNN.png``) and a sidecar (``<name>.json``: a hash of the
settings, metadata and input, and the frame's exposure meter). A frame whose EXR, matte and
sidecar exist and match is skipped; the input is the content (sha256) of every layer the shot
composes, the scene's included, wherever it lives. A scene camera (``render.camera``) gives
the image its film gate's aspect (:func:`image_settings`). A ``frames`` call is refused when
its image size differs from frames of the shot already rendered outside ``frames``.

The tone-mapped PNG of a frame (:mod:`render.display`) needs the shot's exposure, which comes
from the last buildup frame: a call that renders that frame renders it first; otherwise PNGs
wait until it exists. Movies and the contact sheet are
made when a call covers every frame, or later by :func:`finish_shot` (the dailies step calls it).
"""
from __future__ import annotations

import hashlib
import json
import logging
import os
import re
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterable, Mapping, TypeVar

import numpy as np

from render import camera, display, images, tonemap, usdscene
from render.errors import RenderInputError
from render.settings import RenderSettings
from snowpipe.geometry.walker import SNOW_ALBEDO
from snowpipe.plumbing.fsutil import atomic_write_text as write_text

log = logging.getLogger(__name__)

RENDER_DIR = "render"
MANIFEST = "render.json"
CONTACT_SHEET = "contact_sheet.png"
CONTACT_TILES_PER_SEQUENCE = 8
SEQUENCES = ("turntable", "buildup")
_T = TypeVar("_T")


@dataclass(frozen=True)
class FrameJob:
    sequence: str  # "turntable" or "buildup"
    number: int  # the number in the file name
    sim_frame: int  # the USD time code whose geometry is shown
    angle_deg: float | None = None  # turntable orbit angle

    @property
    def stem(self) -> str:
        return display.frame_stem(self.sequence, self.number)

    @property
    def matte_stem(self) -> str:
        return display.matte_stem(self.sequence, self.number)


@dataclass
class RenderResult:
    render_dir: Path
    variant: str  # the Mitsuba variant used ("" when every frame was skipped)
    rendered: list[Path] = field(default_factory=list)  # EXRs written by this call
    skipped: list[Path] = field(default_factory=list)  # EXRs already up to date
    movies: list[Path] = field(default_factory=list)
    contact_sheet: Path | None = None
    seconds: float = 0.0  # wall time of the whole call


def _jobs(info: usdscene.StageInfo, turntable_frames: int) -> list[FrameJob]:
    jobs = [FrameJob("turntable", info.first_frame + i, info.last_frame,
                     camera.turntable_angle(i, turntable_frames)) for i in range(turntable_frames)]
    jobs += [FrameJob("buildup", f, f) for f in info.sim_frames]
    return jobs


def meter_job(info: usdscene.StageInfo) -> FrameJob:
    """The frame the shot's exposure is metered on: the last buildup frame."""
    return FrameJob("buildup", info.last_frame, info.last_frame)


def full_frame_range(info: usdscene.StageInfo, turntable_frames: int) -> tuple[int, int]:
    """The ``frames`` range that covers every turntable and buildup frame."""
    return info.first_frame, max(info.last_frame, info.first_frame + turntable_frames - 1)


def _input_fingerprint(out_dir: Path) -> list[tuple[str, str]]:
    """The sha256 of every layer the shot composes (the scene's too, inside OUT or not), by its
    path relative to OUT: an edited scene or a re-published sim re-renders, and a copy of OUT
    (new mtimes, same bytes) does not. Paths stay in because which layer says what matters
    (two sublayers trading contents compose differently)."""
    fingerprint = []
    for layer in usdscene.composed_layer_files(out_dir):
        with open(layer, "rb") as f:
            digest = hashlib.file_digest(f, "sha256").hexdigest()
        fingerprint.append((os.path.relpath(layer, out_dir), digest))
    return fingerprint


def _job_hash(job: FrameJob, settings: RenderSettings, metadata: Mapping[str, Any],
              fingerprint: list[tuple[str, str]]) -> str:
    payload = {"job": [job.sequence, job.number, job.sim_frame, job.angle_deg],
               "settings": settings.pixel_fields(), "metadata": {k: str(v) for k, v in metadata.items()},
               "input": fingerprint}
    return hashlib.sha256(json.dumps(payload, sort_keys=True).encode()).hexdigest()[:16]


def _is_done(render_dir: Path, job: FrameJob, digest: str) -> bool:
    outputs = (render_dir / f"{job.stem}.exr", render_dir / f"{job.matte_stem}.png")
    if not all(p.is_file() for p in outputs):
        return False
    sidecar = display.read_sidecar(render_dir / f"{job.stem}.json")
    return sidecar is not None and sidecar.get("hash") == digest


class ShotGeometry:
    """Scene and snow triangles per sim frame, reading the scene once when it is static."""

    def __init__(self, stage: Any, info: usdscene.StageInfo) -> None:
        self.stage, self.info = stage, info
        self.static = usdscene.scene_is_static(stage)
        self._scene_cache: dict[int, dict[str, usdscene.TriMesh]] = {}

    def scene(self, frame: int) -> dict[str, usdscene.TriMesh]:
        key = self.info.first_frame if self.static else frame
        if key not in self._scene_cache:
            merged = usdscene.gather_scene(self.stage, key)
            self._scene_cache = {key: {f"scene_{i}": m for i, m in enumerate(merged)}}
        return self._scene_cache[key]

    def meshes(self, frame: int) -> dict[str, usdscene.TriMesh]:
        return {**self.scene(frame), "snow": usdscene.gather_snow(self.stage, frame, SNOW_ALBEDO)}

    def bound(self) -> tuple[np.ndarray, np.ndarray]:
        """What the automatic camera frames: the scene over every sim frame, plus the snow only
        if it reaches outside the sphere that camera keeps in view.

        Framing the scene rather than the snow keeps two versions of a shot (same scene, other
        snow) on one camera, so a dailies wipe compares the snow pixel for pixel; and no camera
        ever crops the snow.
        """
        scene_boxes, snow_boxes = [], []
        for frame in self.info.sim_frames:
            snow = usdscene.bound_of([usdscene.gather_snow(self.stage, frame, SNOW_ALBEDO)])
            if snow is not None:
                snow_boxes.append(snow)
            if frame == self.info.first_frame or not self.static:
                scene = usdscene.bound_of(list(self.scene(frame).values()))
                if scene is not None:
                    scene_boxes.append(scene)
        if not scene_boxes and not snow_boxes:
            raise RenderInputError(f"{self.stage.GetRootLayer().identifier}: nothing to render "
                                   "(no scene surfaces and no snow at any frame)")
        boxes = scene_boxes or snow_boxes
        lo, hi = np.min([b[0] for b in boxes], axis=0), np.max([b[1] for b in boxes], axis=0)
        centre = 0.5 * (lo + hi)
        reach = camera.FRAMING_MARGIN * 0.5 * float(np.linalg.norm(hi - lo))
        corners = [np.array([x, y, z]) for b in snow_boxes for x in (b[0][0], b[1][0])
                   for y in (b[0][1], b[1][1]) for z in (b[0][2], b[1][2])]
        if any(np.linalg.norm(c - centre) > reach for c in corners):
            log.info("the snow reaches outside the scene's framing: the automatic camera frames it too")
            boxes = boxes + snow_boxes
            lo, hi = np.min([b[0] for b in boxes], axis=0), np.max([b[1] for b in boxes], axis=0)
        return lo, hi


def image_settings(settings: RenderSettings, stage: Any, info: usdscene.StageInfo) -> RenderSettings:
    """``settings`` with the resolution the image is rendered at.

    A scene camera's image takes its film gate's aspect: the width from ``resolution`` and the
    height ``width * verticalAperture / horizontalAperture`` (at the shot's first frame),
    rounded to an even number for yuv420p movies, so the frame shows the gate, no more and no
    less. The automatic camera keeps ``resolution`` as given.
    """
    if not settings.camera:
        return settings
    width, asked = settings.resolution
    height = max(2, 2 * round(width * usdscene.camera_aspect(stage, settings.camera, info.first_frame) / 2))
    if height != asked:
        log.info("%s: %dx%d, the aspect of its film gate (render.resolution asked for %dx%d)",
                 settings.camera, width, height, width, asked)
    return settings.replace(resolution=(width, height))


def _check_sizes_outside(render_dir: Path, others: list[FrameJob], resolution: tuple[int, int],
                         frames: tuple[int, int]) -> None:
    """Refuse a partial render whose image size differs from frames it leaves as they are:
    the folder would hold two sizes, render.json would describe only some, and no movie could
    be made of it.

    @throw RenderInputError naming the first such frame's EXR.
    """
    for job in others:
        exr = render_dir / f"{job.stem}.exr"
        size = images.image_size(exr) if exr.is_file() else None
        if size is not None and size != tuple(resolution):
            raise RenderInputError(
                f"{exr}: rendered at {size[0]}x{size[1]}, but --frames {frames[0]}-{frames[1]} would render "
                f"{resolution[0]}x{resolution[1]} beside it; render every frame (no --frames) or use another --out")


def _rotated_about_up(pose: usdscene.CameraPose, pivot: np.ndarray, up_axis: str,
                      angle_deg: float) -> usdscene.CameraPose:
    up = usdscene.up_vector(up_axis)
    a = np.radians(angle_deg)
    # Rodrigues' rotation about the vertical line through the pivot.
    k = np.array([[0, -up[2], up[1]], [up[2], 0, -up[0]], [-up[1], up[0], 0]])
    rot = np.eye(3) + np.sin(a) * k + (1 - np.cos(a)) * (k @ k)
    return usdscene.CameraPose(pivot + rot @ (pose.origin - pivot), pivot + rot @ (pose.target - pivot),
                               rot @ pose.up, pose.fov_x_deg, pose.near, pose.far)


def camera_for(job: FrameJob, settings: RenderSettings, geometry: ShotGeometry,
          bound: tuple[np.ndarray, np.ndarray]) -> usdscene.CameraPose:
    width, height = settings.resolution
    up_axis = geometry.info.up_axis
    if settings.camera:
        pose = usdscene.usd_camera(geometry.stage, settings.camera, job.sim_frame)
        if job.angle_deg is None:
            return pose
        return _rotated_about_up(pose, 0.5 * (bound[0] + bound[1]), up_axis, job.angle_deg)
    azimuth = camera.BUILDUP_AZIMUTH_DEG if job.angle_deg is None else job.angle_deg
    return camera.orbit(bound, up_axis, settings.camera_elevation_deg, azimuth, width / height)


def _frame_metadata(job: FrameJob, settings: RenderSettings, metadata: Mapping[str, Any],
                    variant: str) -> dict[str, images.MetadataValue]:
    values: dict[str, images.MetadataValue] = {str(k): v for k, v in metadata.items()}
    values.update({"snowpipe:sequence": job.sequence, "snowpipe:sim_frame": job.sim_frame,
                   "snowpipe:render_variant": variant, "snowpipe:spp": settings.spp,
                   "snowpipe:seed": settings.seed})
    if job.angle_deg is not None:
        values["snowpipe:turntable_angle_deg"] = float(job.angle_deg)
    return values


def _progress(items: list[_T], enabled: bool | None) -> Iterable[_T]:
    # Only on an interactive stderr by default: farm logs must not fill with carriage returns.
    if not (sys.stderr.isatty() if enabled is None else enabled):
        return items
    from tqdm import tqdm

    return tqdm(items, desc="render", unit="frame")


def render_shot(out_dir: Path, settings: RenderSettings, metadata: Mapping[str, Any] | None = None,
                frames: tuple[int, int] | None = None, turntable: int | None = None,
                threads: int | None = None, progress: bool | None = None) -> RenderResult:
    """Render ``out_dir``'s published shot into ``out_dir/render``.

    ``metadata`` (e.g. ``{"snowpipe:shot": ..., "snowpipe:temperature_c": ...}``) is written
    into every EXR header. ``frames`` picks frame numbers (see the module doc); ``turntable``
    overrides ``settings.turntable_frames``; ``threads`` caps drjit's thread pool;
    ``progress`` shows a tqdm bar over frames (default: when stderr is a terminal).
    """
    started = time.perf_counter()
    out_dir = Path(out_dir)
    metadata = dict(metadata or {})
    if turntable is not None:
        settings = settings.replace(turntable_frames=turntable)
    stage = usdscene.open_published(out_dir)
    info = usdscene.stage_info(stage)
    render_dir = out_dir / RENDER_DIR
    settings = image_settings(settings, stage, info)
    every = full_frame_range(info, settings.turntable_frames)
    lo, hi = frames if frames is not None else every
    jobs = _jobs(info, settings.turntable_frames)
    selected = [job for job in jobs if lo <= job.number <= hi]
    if not selected:
        raise RenderInputError(f"{out_dir}: --frames {lo}-{hi} selects no frame; this shot renders frames "
                               f"{every[0]}-{every[1]}")
    # A frame whose layer is gone would render without its snow, and a buildup would flicker.
    missing = usdscene.missing_frame_layers(stage)
    for frame in sorted({job.sim_frame for job in selected} & set(missing)):
        raise RenderInputError(f"frame {frame}: missing layer {missing[frame]}; rerun `snowpipe sim` on "
                               f"{out_dir} to publish it again")
    chosen = set(selected)
    _check_sizes_outside(render_dir, [job for job in jobs if job not in chosen], settings.resolution, (lo, hi))
    render_dir.mkdir(parents=True, exist_ok=True)
    fingerprint = _input_fingerprint(out_dir)
    result = RenderResult(render_dir, variant="")
    todo: list[tuple[FrameJob, str]] = []
    for job in selected:
        digest = _job_hash(job, settings, metadata, fingerprint)
        if _is_done(render_dir, job, digest):
            result.skipped.append(render_dir / f"{job.stem}.exr")
        else:
            todo.append((job, digest))
    # The metering frame goes first, so every later frame's PNG can be written as it renders.
    metering = meter_job(info)
    todo.sort(key=lambda item: item[0] != metering)
    log.info("%s: %d frames selected, %d up to date, %d to render",
             out_dir, len(selected), len(result.skipped), len(todo))
    manifest = _write_manifest(render_dir, settings, metadata, info)
    remove_stale_frames(render_dir, sequence_numbers(manifest))
    exposure = None
    if _is_done(render_dir, metering, _job_hash(metering, settings, metadata, fingerprint)):
        exposure = display.exposure_of(render_dir, read_manifest(out_dir) or {})
    if todo:
        result.variant = _render_jobs(todo, stage, info, settings, metadata, threads, render_dir, result,
                                      progress, exposure)
    if lo <= every[0] and hi >= every[1]:
        made = finish_shot(out_dir, force=bool(result.rendered))
        result.movies = [p for p in made if p.suffix == ".mp4"]
        result.contact_sheet = next((p for p in made if p.suffix == ".png"), None)
    result.seconds = time.perf_counter() - started
    return result


def _render_jobs(todo: list[tuple[FrameJob, str]], stage: Any, info: usdscene.StageInfo,
                 settings: RenderSettings, metadata: Mapping[str, Any], threads: int | None,
                 render_dir: Path, result: RenderResult, progress: bool | None,
                 exposure: tonemap.Exposure | None) -> str:
    from render.mitsuba_scene import SceneRenderer  # imports mitsuba: only when rendering

    renderer = SceneRenderer(settings, info.up_axis, threads)
    geometry = ShotGeometry(stage, info)
    bound = geometry.bound()
    meshes_at: dict[int, dict[str, usdscene.TriMesh]] = {}
    for job, digest in _progress(todo, progress):
        frame_started = time.perf_counter()
        if job.sim_frame not in meshes_at:
            meshes_at = {job.sim_frame: geometry.meshes(job.sim_frame)}  # one frame's worth at a time
        renderer.update(meshes_at[job.sim_frame], camera_for(job, settings, geometry, bound))
        linear = renderer.render(settings.seed + job.number)
        snow, sunlit = renderer.render_matte(settings.seed + job.number)
        exr = render_dir / f"{job.stem}.exr"
        images.write_exr(exr, linear, _frame_metadata(job, settings, metadata, renderer.variant), matte=snow)
        images.write_uint8(render_dir / f"{job.matte_stem}.png", np.round(snow * 255.0), color_space="")
        meter = tonemap.meter(linear, snow, sunlit)
        if job == meter_job(info):
            exposure = tonemap.shot_exposure(meter, job.stem, settings.pixel_fields())
        if exposure is not None:
            display.write_display_png(exr, render_dir / f"{job.stem}.png", exposure, linear)
        seconds = time.perf_counter() - frame_started
        # The sidecar goes last: its presence means the EXR and matte beside it are complete.
        write_text(render_dir / f"{job.stem}.json", json.dumps(
            {"hash": digest, "seconds": round(seconds, 3), "variant": renderer.variant, "meter": meter}) + "\n")
        result.rendered.append(exr)
        log.info("%s: rendered in %.2fs (sim frame %d)", job.stem, seconds, job.sim_frame)
    return renderer.variant


def _write_manifest(render_dir: Path, settings: RenderSettings, metadata: Mapping[str, Any],
                    info: usdscene.StageInfo) -> dict[str, Any]:
    manifest = {"settings": {**settings.pixel_fields(), "fps": settings.fps},
                "metadata": {str(k): v for k, v in metadata.items()},
                "first_frame": info.first_frame, "last_frame": info.last_frame,
                "turntable_frames": settings.turntable_frames}
    write_text(render_dir / MANIFEST, json.dumps(manifest, indent=2, sort_keys=True, default=str) + "\n")
    return manifest


def read_manifest(out_dir: Path) -> dict[str, Any] | None:
    path = Path(out_dir) / RENDER_DIR / MANIFEST
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return None


def sequence_numbers(manifest: Mapping[str, Any]) -> dict[str, list[int]]:
    first, last = int(manifest["first_frame"]), int(manifest["last_frame"])
    return {"turntable": list(range(first, first + int(manifest["turntable_frames"]))),
            "buildup": list(range(first, last + 1))}


_FRAME_FILE = re.compile(r"(?P<sequence>[a-z]+)(?:_snowmatte)?\.(?P<number>-?\d{4,})\.(?:exr|png|json)")


def remove_stale_frames(render_dir: Path, numbers: Mapping[str, list[int]]) -> list[Path]:
    """Delete the frame files (EXR, PNG, matte, sidecar) of ``render_dir`` that ``numbers`` no
    longer has: a shorter turntable or a shot simulated again with fewer frames leaves them,
    and a reader listing the folder would take them for frames of this render. Returns them."""
    removed = []
    for path in sorted(Path(render_dir).iterdir()):
        match = _FRAME_FILE.fullmatch(path.name)
        if (match and match["sequence"] in numbers and path.is_file()
                and int(match["number"]) not in numbers[match["sequence"]]):
            path.unlink()
            removed.append(path)
    if removed:
        log.info("%s: removed %d files of frames this render no longer has (first %s)",
                 render_dir, len(removed), removed[0].name)
    return removed


def _stale(dest: Path, sources: list[Path]) -> bool:
    return not dest.is_file() or dest.stat().st_mtime_ns < max(p.stat().st_mtime_ns for p in sources)


def _pick(numbers: list[int], count: int) -> list[int]:
    if len(numbers) <= count:
        return numbers
    return [numbers[round(i * (len(numbers) - 1) / (count - 1))] for i in range(count)]


def finish_shot(out_dir: Path, force: bool = False) -> list[Path]:
    """Tone-map stale PNGs, then make the movies and contact sheet once every frame's EXR
    exists; returns the movies and sheet that exist.

    A movie or sheet is remade when ``force`` is set or when any of its PNGs is newer (a PNG
    is remade when its EXR is newer or the shot's exposure changed).
    """
    render_dir = Path(out_dir) / RENDER_DIR
    manifest = read_manifest(out_dir)
    if manifest is None:
        log.warning("%s: no %s; render the shot first", render_dir, MANIFEST)
        return []
    exposure = display.exposure_of(render_dir, manifest)
    if exposure is None:
        log.warning("%s: the last buildup frame (the exposure meter) is not rendered yet; no PNGs, "
                    "movies or contact sheet", render_dir)
        return []
    fps = float(manifest["settings"]["fps"])
    shot = display.shot_title(manifest, Path(out_dir).name)
    numbers = sequence_numbers(manifest)
    made: list[Path] = []
    tiles: list[list[tuple[Path, str]]] = []  # one row group per sequence
    complete = True
    for sequence in SEQUENCES:
        stems = [display.frame_stem(sequence, n) for n in numbers[sequence]]
        display.refresh_display_pngs(render_dir, stems, exposure)
        missing = [s for s in stems if not (render_dir / f"{s}.exr").is_file()]
        if missing:
            log.warning("%s: %d of %d %s frames missing (first %s.exr); no movie yet",
                        render_dir, len(missing), len(stems), sequence, missing[0])
            complete = False
            continue
        pngs = [render_dir / f"{s}.png" for s in stems]
        movie = render_dir / f"{sequence}.mp4"
        if force or _stale(movie, pngs):
            display.write_movie(render_dir, sequence, numbers[sequence], exposure, shot, fps, movie)
        made.append(movie)
        tiles.append([])
        for n in _pick(numbers[sequence], CONTACT_TILES_PER_SEQUENCE):
            label = (f"turntable {display.turntable_angle(n, numbers[sequence]):.0f}°"
                     if sequence == "turntable" else f"frame {n:04d}")
            tiles[-1].append((render_dir / f"{display.frame_stem(sequence, n)}.png", label))
    if complete:
        sheet = render_dir / CONTACT_SHEET
        if force or _stale(sheet, [p for group in tiles for p, _ in group]):
            images.contact_sheet(sheet, tiles)
        made.append(sheet)
    return made
