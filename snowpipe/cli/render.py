"""``snowpipe render SHOT``: render turntable and buildup frames from the published USD.

Frame numbers (so farm chunks compose): buildup frames are numbered by sim frame; the
turntable frames are numbered on the same timeline from the shot's first frame and show the
last sim frame. ``--frames A-B`` renders every buildup and turntable frame numbered in
[A, B]; frames already rendered with the same settings and input layers are skipped, and a
range at another image size than the frames it leaves is refused. With ``render.camera`` the
image height follows the camera's film gate. Movies and the contact sheet are written when the
range covers every frame (or later by ``snowpipe dailies``).
Chunks hold OUT's shared lock, so they run side by side but never beside a ``sim``; a folder
that a sim left half published is refused.
"""
from __future__ import annotations

import argparse
import logging
import sys
from pathlib import Path
from typing import Any, Sequence

from snowpipe.cli import run_guarded
from snowpipe.cli.common import (add_lock_wait, add_overrides, add_preview, add_shot, add_threads, apply_preview,
                                 load_shot, make_parser, parse_frame_range, path)

log = logging.getLogger(__name__)


def _parsed_args(argv: Sequence[str] | None) -> argparse.Namespace:
    parser = make_parser("render", __doc__.splitlines()[0])
    add_shot(parser)
    parser.add_argument("--out", type=path, default=None, metavar="DIR",
                        help="the published output folder (default: out/<shot name>, or "
                             "out/<shot name>-preview with --preview)")
    add_preview(parser, "render")
    parser.add_argument("--frames", type=parse_frame_range, default=None, metavar="A-B",
                        help="render only frames numbered A..B (buildup: sim frames; turntable: "
                             "numbered from the shot's first frame)")
    parser.add_argument("--turntable", type=int, default=None, metavar="N", help="turntable frame count")
    parser.add_argument("--res", type=int, default=None, metavar="W",
                        help="image width; the height keeps render.resolution's aspect (with "
                             "render.camera: the camera's film gate's)")
    parser.add_argument("--spp", type=int, default=None, metavar="S", help="samples per pixel")
    parser.add_argument("--variant", default=None, choices=("auto", "cuda_ad_rgb", "llvm_ad_rgb", "scalar_rgb"),
                        help="Mitsuba variant (default: the shot's render.variant)")
    add_overrides(parser, "render.spp=16")
    add_threads(parser)
    add_lock_wait(parser)
    args = parser.parse_args(argv)
    apply_preview(parser, args)
    return args


def with_render_flags(cfg: Any, width: int | None, spp: int | None, turntable: int | None) -> Any:
    """``cfg`` with ``--res`` (the height keeps the aspect), ``--spp`` and ``--turntable`` set
    through the schema, so that the flags have the ranges of their [render] keys."""
    if width is not None:
        w, h = cfg.render.resolution
        cfg = cfg.override("render.resolution", [width, max(1, round(width * h / w))], f"--res {width}")
    if spp is not None:
        cfg = cfg.override("render.spp", spp, f"--spp {spp}")
    if turntable is not None:
        cfg = cfg.override("render.turntable_frames", turntable, f"--turntable {turntable}")
    return cfg


def settings_from_config(cfg: Any, variant: str | None = None) -> Any:
    """RenderSettings from a ShotConfig's [render] section (``with_render_flags`` applies
    ``--res``, ``--spp`` and ``--turntable``) and ``--variant``."""
    from render.settings import RenderSettings

    section = cfg.render
    w, h = section.resolution
    return RenderSettings(
        resolution=(w, h), spp=section.spp, turntable_frames=section.turntable_frames,
        sun_elevation_deg=section.sun_elevation_deg, sun_azimuth_deg=section.sun_azimuth_deg,
        sun_irradiance=section.sun_irradiance, sky_radiance=section.sky_radiance, camera=section.camera,
        camera_elevation_deg=section.camera_elevation_deg, variant=variant or section.variant,
        fps=cfg.shot.fps)


def _translate_render_errors(body: Any) -> Any:
    """Renderer errors are about inputs or the machine: exit 2 with one line, as verbs do."""
    from render.errors import BackendError, RenderInputError
    from snowpipe.exceptions import ConfigError, SceneError

    try:
        return body()
    except RenderInputError as exc:
        raise SceneError(str(exc)) from None
    except BackendError as exc:
        raise ConfigError(str(exc)) from None


def render_published(out_dir: Path, settings: Any, frames: tuple[int, int] | None = None,
                     turntable: int | None = None, threads: int | None = None, progress: bool | None = None,
                     wait_s: float = 0.0) -> Any:
    """``render.pipeline.render_shot`` under OUT's shared lock, on a consistently published OUT.

    The EXR headers' simulated settings come from what OUT published (``stats.json``), never from
    the shot.toml read at render time, which may have changed since the sim.

    @throw LockHeld while a sim writes OUT (after ``wait_s``); OutputError when a sim left OUT
    half published; SceneError / ConfigError for the renderer's input and backend errors.
    """
    from render.pipeline import render_shot
    from snowpipe.exceptions import SceneError
    from snowpipe.plumbing.lock import SHARED, check_published, output_lock
    from snowpipe.publish.stats import published_metadata

    out_dir = Path(out_dir)
    if not out_dir.is_dir():
        raise SceneError(f"{out_dir}: no published output folder [hint: run 'snowpipe sim' first]")
    with output_lock(out_dir, SHARED, "render", wait_s):
        check_published(out_dir)
        metadata = published_metadata(out_dir)
        return _translate_render_errors(lambda: render_shot(
            out_dir, settings, metadata, frames, turntable, threads, progress=progress))


def main(argv: Sequence[str] | None = None) -> int:
    args = _parsed_args(sys.argv[1:] if argv is None else argv)

    def body() -> int:
        from snowpipe.plumbing.log import progress_enabled, setup_logging

        setup_logging(args.verbose - args.quiet, args.log_json)
        cfg = with_render_flags(load_shot(args.shot, args.overrides), args.res, args.spp, args.turntable)
        out_dir = args.out or cfg.default_out_dir()
        settings = settings_from_config(cfg, variant=args.variant)
        result = render_published(out_dir, settings, args.frames, None, args.threads,
                                  progress_enabled(), args.wait)
        log.info("render: %d rendered, %d up to date, variant %s, %.1fs -> %s",
                 len(result.rendered), len(result.skipped), result.variant or "-", result.seconds,
                 result.render_dir)
        return 0

    return run_guarded(body)


if __name__ == "__main__":
    sys.exit(main())
