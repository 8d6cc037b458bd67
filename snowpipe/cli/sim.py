"""``snowpipe sim SHOT``: simulate snow buildup and publish USD + VDB for every frame.

A checkpoint is written under OUT/checkpoint after every published frame. Rerunning the same
command resumes after the last complete frame (the default), and does nothing when the frames
are published already; a checkpoint written with other settings is refused unless --restart.
SIGTERM / SIGINT stop the run after the current frame with exit code 3 (a second signal
abandons the frame at once); the checkpoint is always consistent (see snowpipe.plumbing.signals).
The run holds OUT's exclusive lock: a second writer exits 2 naming it (snowpipe.plumbing.lock).
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Sequence

from snowpipe.cli import run_guarded
from snowpipe.cli.common import (add_lock_wait, add_overrides, add_preview, add_scale_guards, add_shot, add_threads,
                                 apply_preview, load_shot, make_parser, parse_frame_range, path)


def _parsed_args(argv: Sequence[str] | None) -> argparse.Namespace:
    parser = make_parser("sim", __doc__.splitlines()[0])
    add_shot(parser)
    parser.add_argument("--frames", type=parse_frame_range, default=None, metavar="A-B",
                        help="publish only frames A..B (earlier frames are simulated, not published)")
    parser.add_argument("--out", type=path, default=None, metavar="DIR",
                        help="output folder (default: out/<shot name>, or out/<shot name>-preview with --preview)")
    add_overrides(parser, "grid.resolution=64")
    add_preview(parser, "simulate")
    resume = parser.add_mutually_exclusive_group()
    resume.add_argument("--resume", dest="restart", action="store_false", default=False,
                        help="continue from OUT/checkpoint when it matches the shot and settings (default)")
    resume.add_argument("--restart", dest="restart", action="store_true",
                        help="discard OUT/checkpoint and simulate from the first frame")
    add_scale_guards(parser)
    add_threads(parser)
    add_lock_wait(parser)
    args = parser.parse_args(argv)
    apply_preview(parser, args)
    return args


def main(argv: Sequence[str] | None = None) -> int:
    args = _parsed_args(sys.argv[1:] if argv is None else argv)

    def body() -> int:
        from snowpipe.plumbing.log import setup_logging
        from snowpipe.plumbing.signals import graceful_stop
        from snowpipe.simulate import run_simulation

        setup_logging(args.verbose - args.quiet, args.log_json)
        cfg = load_shot(args.shot, args.overrides)
        with graceful_stop() as stop:
            result = run_simulation(cfg, out_dir=args.out, frames=args.frames, threads=args.threads,
                                    restart=args.restart, max_memory_bytes=args.max_memory, stop=stop,
                                    lock_wait_s=args.wait, force=args.force)
        print(result.shot_layer)
        return 0

    return run_guarded(body)


if __name__ == "__main__":
    sys.exit(main())
