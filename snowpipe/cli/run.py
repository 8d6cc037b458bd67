"""``snowpipe run SHOT``: simulate, publish, render and write the dailies page for one shot.

The whole run holds OUT's exclusive lock, so no other writer slips in between its steps.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any, Sequence

from snowpipe.cli import run_guarded
from snowpipe.cli.common import (add_lock_wait, add_overrides, add_preview, add_scale_guards, add_shot, add_threads,
                                 apply_preview, load_shot, make_parser, path)


def _parsed_args(argv: Sequence[str] | None) -> argparse.Namespace:
    parser = make_parser("run", __doc__.splitlines()[0])
    add_shot(parser)
    parser.add_argument("--out", type=path, default=None, metavar="DIR",
                        help="output folder (default: out/<shot name>, or out/<shot name>-preview)")
    add_overrides(parser)
    add_preview(parser, "simulate, render and review")
    parser.add_argument("--no-render", action="store_true", help="stop after the published USD")
    parser.add_argument("--restart", action="store_true",
                        help="discard OUT/checkpoint and simulate from the first frame")
    add_scale_guards(parser, memory=False)
    add_threads(parser)
    add_lock_wait(parser)
    args = parser.parse_args(argv)
    apply_preview(parser, args)
    return args


def run_shot(shot: str | Path, out_dir: Path | None = None, overrides: Sequence[str] = (),
             threads: int | None = None, render: bool = True, restart: bool = False,
             wait_s: float = 0.0, force: bool = False) -> Path:
    """sim -> publish -> render -> dailies; returns the dailies page (or the shot layer).

    The sim resumes from its checkpoint and stops cleanly on SIGTERM/SIGINT, as ``snowpipe sim``.
    OUT's exclusive lock is held throughout (waiting up to ``wait_s`` for it).
    """
    from snowpipe.cli.dailies import dailies_page
    from snowpipe.cli.render import render_published, settings_from_config
    from snowpipe.plumbing.lock import EXCLUSIVE, output_lock
    from snowpipe.plumbing.log import progress_enabled
    from snowpipe.plumbing.signals import graceful_stop
    from snowpipe.simulate import output_folder, run_simulation

    cfg = load_shot(shot, overrides)
    if render and cfg.render.camera:
        _check_camera_before_the_sim(cfg)
    with output_folder(cfg, out_dir, restart) as out, output_lock(out, EXCLUSIVE, "run", wait_s):
        with graceful_stop() as stop:
            result = run_simulation(cfg, out_dir=out, threads=threads, restart=restart, stop=stop, force=force)
        if not render:
            return result.shot_layer
        render_published(out, settings_from_config(cfg), threads=threads,
                         progress=progress_enabled())
        return dailies_page([out], out / "dailies")


def _check_camera_before_the_sim(cfg: Any) -> None:
    """A misspelt render.camera would otherwise be found after the whole simulation. The camera
    is the scene's (the published shot layer references it), so the scene is where to look; a
    scene that does not open is left to the sim's ingest, which names what is wrong with it.
    Only the payloads on the camera's own path are loaded: the sim opens the whole scene next."""
    from pxr import Sdf, Tf, Usd

    from render.errors import RenderInputError
    from render.usdscene import check_camera
    from snowpipe.exceptions import ConfigError

    try:
        stage = Usd.Stage.Open(str(cfg.scene_path), Usd.Stage.LoadNone)
        if stage is not None:
            stage.Load(Sdf.Path(cfg.render.camera))
    except Tf.ErrorException:
        return
    try:
        if stage is not None:
            check_camera(stage, cfg.render.camera)
    except RenderInputError as exc:
        raise ConfigError(f"{cfg.path}: {exc}") from None


def main(argv: Sequence[str] | None = None) -> int:
    args = _parsed_args(sys.argv[1:] if argv is None else argv)

    def body() -> int:
        from snowpipe.plumbing.log import setup_logging

        setup_logging(args.verbose - args.quiet, args.log_json)
        print(run_shot(args.shot, args.out, args.overrides, args.threads, render=not args.no_render,
                       restart=args.restart, wait_s=args.wait, force=args.force))
        return 0

    return run_guarded(body)


if __name__ == "__main__":
    sys.exit(main())
