"""``snowpipe sim SHOT``: simulate snow buildup and publish USD + VDB for every frame."""
from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Sequence

from snowpipe.cli import run_guarded
from snowpipe.cli.common import add_threads, make_parser, parse_frame_range


def _parsed_args(argv: Sequence[str] | None) -> argparse.Namespace:
    parser = make_parser("sim", __doc__.splitlines()[0])
    parser.add_argument("shot", metavar="SHOT", help="shot folder or its shot.toml")
    parser.add_argument("--frames", type=parse_frame_range, default=None, metavar="A-B",
                        help="publish only frames A..B (earlier frames are simulated, not published)")
    parser.add_argument("--out", type=Path, default=None, metavar="DIR",
                        help="output folder (default: out/<shot name>)")
    parser.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                        help="override a shot.toml key, e.g. --set grid.resolution=64 (repeatable)")
    add_threads(parser)
    args = parser.parse_args(argv)
    if args.threads is not None and args.threads < 1:
        parser.error(f"--threads must be >= 1, got {args.threads}")
    return args


def main(argv: Sequence[str] | None = None) -> int:
    args = _parsed_args(sys.argv[1:] if argv is None else argv)

    def body() -> int:
        from snowpipe.config import load_shot
        from snowpipe.log import setup_logging
        from snowpipe.simulate import run_simulation

        setup_logging(args.verbose - args.quiet, args.log_json)
        cfg = load_shot(args.shot, args.overrides)
        result = run_simulation(cfg, out_dir=args.out, frames=args.frames, threads=args.threads)
        print(result.shot_layer)
        return 0

    return run_guarded(body)


if __name__ == "__main__":
    sys.exit(main())
