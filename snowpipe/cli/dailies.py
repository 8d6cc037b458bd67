"""``snowpipe dailies OUT_DIR... --out DIR``: an HTML dailies page for rendered shots.

Writes DIR/index.html plus copies of every movie and image it shows, linked relatively, so
DIR can be copied or served as one folder. Shots rendered in farm chunks get their movies
and contact sheet here, once all their frames exist. ``--compare A B`` writes a page with two
versions of one shot side by side (synchronized movies, a wipe, the depth difference); it
refuses two outputs that do not share the scene's bound and units. DIR is locked exclusively
while the page is assembled, and each OUT_DIR shared (its movies are made there), so no sim
republishes it.
"""
from __future__ import annotations

import argparse
import logging
import shutil
import sys
from pathlib import Path
from typing import Sequence

from snowpipe.cli import run_guarded
from snowpipe.cli.common import add_lock_wait, make_parser, path

log = logging.getLogger(__name__)


def _parsed_args(argv: Sequence[str] | None) -> argparse.Namespace:
    parser = make_parser("dailies", __doc__.splitlines()[0])
    parser.add_argument("out_dirs", nargs="+", type=Path, metavar="OUT_DIR", help="published + rendered shot folders")
    parser.add_argument("--out", type=path, required=True, metavar="DIR", help="where index.html and media go")
    parser.add_argument("--compare", action="store_true",
                        help="compare exactly two outputs of one scene (A B) side by side")
    add_lock_wait(parser)
    args = parser.parse_args(argv)
    if args.compare and len(args.out_dirs) != 2:
        parser.error(f"--compare takes exactly two output folders (A B), got {len(args.out_dirs)}")
    return args


def dailies_page(out_dirs: Sequence[Path], dest: Path, wait_s: float = 0.0, compare: bool = False) -> Path:
    """``render.dailies.write_dailies`` (or, with ``compare``, ``render.compare.write_compare``
    of the two ``out_dirs``) holding DIR's exclusive and each OUT_DIR's shared lock. A DIR this
    call created is removed again if the page fails, so a refused compare leaves nothing.

    @throw SceneError naming a missing OUT_DIR; LockHeld while another process writes one;
    RenderInputError when the outputs cannot be compared.
    """
    from render.compare import write_compare
    from render.dailies import write_dailies
    from snowpipe.exceptions import OutputError, SceneError
    from snowpipe.plumbing.lock import EXCLUSIVE, SHARED, check_published, output_locks
    from snowpipe.publish.layout import shot_layer_path

    missing = [d for d in out_dirs if not Path(d).is_dir()]
    if missing:
        raise SceneError(f"{missing[0]}: output folder not found")
    dest = Path(dest)
    created = not dest.exists()
    try:
        dest.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise OutputError(f"{dest}: cannot write: {exc.strerror or exc}") from None
    try:
        # The leases first: a folder a sim is still writing for the first time names that sim
        # (or is waited for with --wait) instead of reading as never simulated.
        with output_locks([(dest, EXCLUSIVE), *((Path(d), SHARED) for d in out_dirs)], "dailies", wait_s):
            # A card for a folder with nothing published, or one a sim left half way, is an empty
            # or wrong card: bad input, as for --compare.
            for d in out_dirs:
                if not shot_layer_path(d).is_file():
                    raise SceneError(f"{d}: not a published snowpipe output (no {shot_layer_path(d).name}); "
                                     f"run `snowpipe sim` into it first")
                check_published(d)
            if compare:
                return write_compare(Path(out_dirs[0]), Path(out_dirs[1]), dest)
            return write_dailies(list(out_dirs), dest)
    except BaseException:
        if created:
            shutil.rmtree(dest, ignore_errors=True)
        raise


def main(argv: Sequence[str] | None = None) -> int:
    args = _parsed_args(sys.argv[1:] if argv is None else argv)

    def body() -> int:
        from snowpipe.cli.render import _translate_render_errors
        from snowpipe.plumbing.log import setup_logging

        setup_logging(args.verbose - args.quiet, args.log_json)
        index = _translate_render_errors(lambda: dailies_page(args.out_dirs, args.out, args.wait, args.compare))
        print(index)  # data on stdout, so `snowpipe dailies ... | xargs xdg-open` works
        return 0

    return run_guarded(body)


if __name__ == "__main__":
    sys.exit(main())
