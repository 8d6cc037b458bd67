"""Render a published shot: turntable and buildup frames, movies and a contact sheet.

Frame numbering (so farm chunks compose): buildup frames are numbered by sim frame, and the
``turntable_frames`` turntable frames are numbered on the same timeline from the shot's first
frame (``first .. first + N - 1``). ``frames=(A, B)`` renders every buildup and turntable
frame whose number lies in [A, B]; :func:`full_frame_range` gives the range that covers
everything. The turntable is rendered at the last sim frame. A frame whose EXR, PNG and
sidecar (``<name>.json``, holding a hash of the settings, metadata and input) all exist and
match is skipped. Movies and the contact sheet are made when a call covers every frame, or
later by :func:`finish_shot` (the dailies step calls it).
"""
from __future__ import annotations

import hashlib
import json
import logging
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterable, Mapping, TypeVar

import numpy as np

from render import camera, images, usdscene
from render.errors import RenderInputError
from render.files import write_text
from render.movie import make_movie
from render.settings import RenderSettings

log = logging.getLogger(__name__)

RENDER_DIR = "render"
MANIFEST = "render.json"
SNOW_ALBEDO = 0.9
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
        return f"{self.sequence}.{self.number:04d}"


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


def full_frame_range(info: usdscene.StageInfo, turntable_frames: int) -> tuple[int, int]:
    """The ``frames`` range that covers every turntable and buildup frame."""
    return info.first_frame, max(info.last_frame, info.first_frame + turntable_frames - 1)


def _input_fingerprint(out_dir: Path) -> list[tuple[str, int, int]]:
    """Size and mtime of every published USD layer: a re-published sim re-renders."""
    render_dir = out_dir / RENDER_DIR
    return sorted((str(p.relative_to(out_dir)), p.stat().st_size, p.stat().st_mtime_ns)
                  for p in out_dir.rglob("*.usd*") if render_dir not in p.parents)


def _job_hash(job: FrameJob, settings: RenderSettings, metadata: Mapping[str, Any],
              fingerprint: list[tuple[str, int, int]]) -> str:
    payload = {"job": [job.sequence, job.number, job.sim_frame, job.angle_deg],
               "settings": settings.pixel_fields(), "metadata": {k: str(v) for k, v in metadata.items()},
               "input": fingerprint}
    return hashlib.sha256(json.dumps(payload, sort_keys=True).encode()).hexdigest()[:16]


def _is_done(render_dir: Path, job: FrameJob, digest: str) -> bool:
    sidecar = render_dir / f"{job.stem}.json"
    if not all((render_dir / f"{job.stem}.{ext}").is_file() for ext in ("exr", "png")) or not sidecar.is_file():
        return False
    try:
        return json.loads(sidecar.read_text()).get("hash") == digest
    except (OSError, ValueError):
        return False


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
            self._scene_cache = {key: {f"scene_{i}": m for i, m in enumerate(merged.values())}}
        return self._scene_cache[key]

    def meshes(self, frame: int) -> dict[str, usdscene.TriMesh]:
        return {**self.scene(frame), "snow": usdscene.gather_snow(self.stage, frame, SNOW_ALBEDO)}

    def bound(self) -> tuple[np.ndarray, np.ndarray]:
        """Scene plus snow over every sim frame, so no camera ever crops the snow."""
        boxes = []
        for frame in self.info.sim_frames:
            meshes = [usdscene.gather_snow(self.stage, frame, SNOW_ALBEDO)]
            if frame == self.info.first_frame or not self.static:
                meshes += list(self.scene(frame).values())
            box = usdscene.bound_of(meshes)
            if box is not None:
                boxes.append(box)
        if not boxes:
            raise RenderInputError(f"{self.stage.GetRootLayer().identifier}: nothing to render "
                                   "(no scene surfaces and no snow at any frame)")
        return np.min([b[0] for b in boxes], axis=0), np.max([b[1] for b in boxes], axis=0)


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
    render_dir.mkdir(parents=True, exist_ok=True)
    every = full_frame_range(info, settings.turntable_frames)
    lo, hi = frames if frames is not None else every
    selected = [job for job in _jobs(info, settings.turntable_frames) if lo <= job.number <= hi]
    fingerprint = _input_fingerprint(out_dir)
    result = RenderResult(render_dir, variant="")
    todo: list[tuple[FrameJob, str]] = []
    for job in selected:
        digest = _job_hash(job, settings, metadata, fingerprint)
        if _is_done(render_dir, job, digest):
            result.skipped.append(render_dir / f"{job.stem}.exr")
        else:
            todo.append((job, digest))
    log.info("%s: %d frames selected, %d up to date, %d to render",
             out_dir, len(selected), len(result.skipped), len(todo))
    _write_manifest(render_dir, settings, metadata, info)
    if todo:
        result.variant = _render_jobs(todo, stage, info, settings, metadata, threads, render_dir, result, progress)
    if lo <= every[0] and hi >= every[1]:
        made = finish_shot(out_dir, force=bool(result.rendered))
        result.movies = [p for p in made if p.suffix == ".mp4"]
        result.contact_sheet = next((p for p in made if p.suffix == ".png"), None)
    result.seconds = time.perf_counter() - started
    return result


def _render_jobs(todo: list[tuple[FrameJob, str]], stage: Any, info: usdscene.StageInfo,
                 settings: RenderSettings, metadata: Mapping[str, Any], threads: int | None,
                 render_dir: Path, result: RenderResult, progress: bool | None) -> str:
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
        exr = render_dir / f"{job.stem}.exr"
        images.write_exr(exr, linear, _frame_metadata(job, settings, metadata, renderer.variant))
        images.write_png(render_dir / f"{job.stem}.png", linear)
        seconds = time.perf_counter() - frame_started
        # The sidecar goes last: its presence means the EXR and PNG beside it are complete.
        write_text(render_dir / f"{job.stem}.json", json.dumps(
            {"hash": digest, "seconds": round(seconds, 3), "variant": renderer.variant}) + "\n")
        result.rendered.append(exr)
        log.info("%s: rendered in %.2fs (sim frame %d)", job.stem, seconds, job.sim_frame)
    return renderer.variant


def _write_manifest(render_dir: Path, settings: RenderSettings, metadata: Mapping[str, Any],
                    info: usdscene.StageInfo) -> None:
    manifest = {"settings": {**settings.pixel_fields(), "fps": settings.fps},
                "metadata": {str(k): v for k, v in metadata.items()},
                "first_frame": info.first_frame, "last_frame": info.last_frame,
                "turntable_frames": settings.turntable_frames}
    write_text(render_dir / MANIFEST, json.dumps(manifest, indent=2, sort_keys=True, default=str) + "\n")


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


def _stale(dest: Path, sources: list[Path]) -> bool:
    return not dest.is_file() or dest.stat().st_mtime_ns < max(p.stat().st_mtime_ns for p in sources)


def _pick(numbers: list[int], count: int) -> list[int]:
    if len(numbers) <= count:
        return numbers
    return [numbers[round(i * (len(numbers) - 1) / (count - 1))] for i in range(count)]


def finish_shot(out_dir: Path, force: bool = False) -> list[Path]:
    """Make the movies and contact sheet when every frame's PNG exists; returns what exists.

    A movie or sheet is remade when ``force`` is set or when any of its frames is newer.
    """
    render_dir = Path(out_dir) / RENDER_DIR
    manifest = read_manifest(out_dir)
    if manifest is None:
        log.warning("%s: no %s; render the shot first", render_dir, MANIFEST)
        return []
    fps = float(manifest["settings"]["fps"])
    numbers = sequence_numbers(manifest)
    made: list[Path] = []
    tiles: list[tuple[Path, str]] = []
    complete = True
    for sequence in SEQUENCES:
        pngs = [render_dir / f"{sequence}.{n:04d}.png" for n in numbers[sequence]]
        missing = [p for p in pngs if not p.is_file()]
        if missing:
            log.warning("%s: %d of %d %s frames missing (first %s); no movie yet",
                        render_dir, len(missing), len(pngs), sequence, missing[0].name)
            complete = False
            continue
        movie = render_dir / f"{sequence}.mp4"
        if force or _stale(movie, pngs):
            make_movie(render_dir / f"{sequence}.%04d.png", numbers[sequence][0], fps, movie)
        made.append(movie)
        for n in _pick(numbers[sequence], CONTACT_TILES_PER_SEQUENCE):
            if sequence == "turntable":
                index = n - numbers["turntable"][0]
                label = f"turntable {camera.turntable_angle(index, len(numbers['turntable'])):.0f} deg"
            else:
                label = f"frame {n:04d}"
            tiles.append((render_dir / f"{sequence}.{n:04d}.png", label))
    if complete:
        sheet = render_dir / CONTACT_SHEET
        if force or _stale(sheet, [p for p, _ in tiles]):
            images.contact_sheet(sheet, tiles)
        made.append(sheet)
    return made
