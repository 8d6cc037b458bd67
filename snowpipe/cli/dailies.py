"""``snowpipe dailies OUT_DIR... --out DIR``: an HTML dailies page for rendered shots.

Writes DIR/index.html plus copies of every movie and image it shows, linked relatively, so
DIR can be copied or served as one folder. Shots rendered in farm chunks get their movies
and contact sheet here, once all their frames exist. DIR is locked exclusively while the page
is assembled, and each OUT_DIR shared (its movies are made there), so no sim republishes it.
"""
from __future__ import annotations

import argparse
import logging
import sys
from pathlib import Path
from typing import Sequence

from snowpipe.cli import run_guarded
from snowpipe.cli.common import add_lock_wait, make_parser

log = logging.getLogger(__name__)


def _parsed_args(argv: Sequence[str] | None) -> argparse.Namespace:
    parser = make_parser("dailies", __doc__.splitlines()[0])
    parser.add_argument("out_dirs", nargs="+", type=Path, metavar="OUT_DIR", help="published + rendered shot folders")
    parser.add_argument("--out", type=Path, required=True, metavar="DIR", help="where index.html and media go")
    add_lock_wait(parser)
    return parser.parse_args(argv)


def dailies_page(out_dirs: Sequence[Path], dest: Path, wait_s: float = 0.0) -> Path:
    """``render.dailies.write_dailies`` holding DIR's exclusive and each OUT_DIR's shared lock.

    @throw SceneError naming a missing OUT_DIR; LockHeld while another process writes one.
    """
    from render.dailies import write_dailies
    from snowpipe.exceptions import SceneError
    from snowpipe.lock import EXCLUSIVE, SHARED, output_locks

    missing = [d for d in out_dirs if not Path(d).is_dir()]
    if missing:
        raise SceneError(f"{missing[0]}: output folder not found")
    Path(dest).mkdir(parents=True, exist_ok=True)
    with output_locks([(Path(dest), EXCLUSIVE), *((Path(d), SHARED) for d in out_dirs)], "dailies", wait_s):
        return write_dailies(list(out_dirs), Path(dest))


def main(argv: Sequence[str] | None = None) -> int:
    args = _parsed_args(sys.argv[1:] if argv is None else argv)

    def body() -> int:
        from snowpipe.log import setup_logging

        setup_logging(args.verbose - args.quiet, args.log_json)
        index = dailies_page(args.out_dirs, args.out, args.wait)
        print(index)  # data on stdout, so `snowpipe dailies ... | xargs xdg-open` works
        return 0

    return run_guarded(body)


if __name__ == "__main__":
    sys.exit(main())
