"""``snowpipe run SHOT``: simulate, publish, render and write the dailies page for one shot."""
from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Sequence

from snowpipe.cli import run_guarded
from snowpipe.cli.common import add_overrides, add_shot, add_threads, make_parser


def _parsed_args(argv: Sequence[str] | None) -> argparse.Namespace:
    parser = make_parser("run", __doc__.splitlines()[0])
    add_shot(parser)
    parser.add_argument("--out", type=Path, default=None, metavar="DIR",
                        help="output folder (default: out/<shot name>)")
    add_overrides(parser)
    parser.add_argument("--no-render", action="store_true", help="stop after the published USD")
    parser.add_argument("--restart", action="store_true",
                        help="discard OUT/checkpoint and simulate from the first frame")
    add_threads(parser)
    return parser.parse_args(argv)


def run_shot(shot: str | Path, out_dir: Path | None = None, overrides: Sequence[str] = (),
             threads: int | None = None, render: bool = True, restart: bool = False) -> Path:
    """sim -> publish -> render -> dailies; returns the dailies page (or the shot layer).

    The sim resumes from its checkpoint and stops cleanly on SIGTERM/SIGINT, as ``snowpipe sim``.
    """
    from snowpipe.cli.render import metadata_from_config, settings_from_config
    from snowpipe.config import load_shot
    from snowpipe.log import progress_enabled
    from snowpipe.signals import graceful_stop
    from snowpipe.simulate import run_simulation

    cfg = load_shot(shot, overrides)
    with graceful_stop() as stop:
        result = run_simulation(cfg, out_dir=out_dir, threads=threads, restart=restart, stop=stop)
    if not render:
        return result.shot_layer
    from render.dailies import write_dailies
    from render.pipeline import render_shot
    from snowpipe.cli.render import _translate_render_errors

    _translate_render_errors(lambda: render_shot(
        result.out_dir, settings_from_config(cfg), metadata_from_config(cfg), None, None, threads,
        progress=progress_enabled()))
    return write_dailies([result.out_dir], result.out_dir / "dailies")


def main(argv: Sequence[str] | None = None) -> int:
    args = _parsed_args(sys.argv[1:] if argv is None else argv)

    def body() -> int:
        from snowpipe.log import setup_logging

        setup_logging(args.verbose - args.quiet, args.log_json)
        print(run_shot(args.shot, args.out, args.overrides, args.threads, render=not args.no_render,
                       restart=args.restart))
        return 0

    return run_guarded(body)


if __name__ == "__main__":
    sys.exit(main())
