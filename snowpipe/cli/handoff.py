"""``snowpipe handoff OUT --asset ASSET.usda --out LAYER.usda``: snow as a variant and payload of an asset.

Writes LAYER (a new layer; the asset is never edited): it sublayers ASSET and adds a variant
set on the asset's default prim with the variants ``none`` and NAME, which holds the snow as
a payload: one frame's layer (``frames/snow.NNNN.usdc``, default the last frame) or, with
``--animated``, ``snow.usda`` and its clips. Prints LAYER on stdout.

LAYER may replace an earlier handoff layer, but only one that nobody edited since snowpipe
wrote it (its recorded digest still matches); ``--force`` replaces an edited one too.

Exit codes: 0 written, 1 internal error, 2 bad input (unfinished OUT, unpublished frame or
unreadable VDB, asset without a default prim, that already carries OUT's snow or whose geometry
misses the scene OUT was simulated on, LAYER that is not a handoff layer or was edited since it
was written, bad names).
"""
from __future__ import annotations

import argparse
import logging
import sys
from pathlib import Path
from typing import Sequence

from snowpipe.cli import run_guarded
from snowpipe.cli.common import make_parser, path


def _parsed_args(argv: Sequence[str] | None) -> argparse.Namespace:
    from snowpipe.handoff import DEFAULT_PRIM_NAME, DEFAULT_VARIANT_SET

    parser = make_parser("handoff", "Write a layer that adds OUT's snow to an asset as a variant and payload.")
    parser.add_argument("out_dir", type=Path, metavar="OUT", help="the published output folder")
    parser.add_argument("--asset", type=Path, required=True, metavar="ASSET.usda",
                        help="the asset to put the snow on (its default prim gets the variant set)")
    parser.add_argument("--out", type=path, required=True, metavar="LAYER.usda", help="the layer to write")
    timing = parser.add_mutually_exclusive_group()
    timing.add_argument("--frame", type=int, default=None, metavar="N",
                        help="hand off frame N's snow (default: the last published frame)")
    timing.add_argument("--animated", action="store_true",
                        help="hand off the whole buildup (snow.usda and its value clips)")
    parser.add_argument("--time-offset", type=float, default=0.0, metavar="FRAMES",
                        help="with --animated: play snow frame f at the asset's time f + FRAMES (the "
                             "payload's layer offset), e.g. 1000 for a shot that starts at 1001")
    parser.add_argument("--variant-set", default=DEFAULT_VARIANT_SET, metavar="NAME",
                        help=f"the variant set's name (default {DEFAULT_VARIANT_SET!r})")
    parser.add_argument("--variant", default=None, metavar="NAME",
                        help="the snow variant's name (default: the shot's name); the other is 'none'")
    parser.add_argument("--prim", default=DEFAULT_PRIM_NAME, metavar="NAME",
                        help=f"the snow prim under the default prim (default {DEFAULT_PRIM_NAME!r})")
    # Not the sim's --force (scale guard rails): the only refusal it lifts here is the edit check.
    parser.add_argument("--force", action="store_true",
                        help="replace LAYER even if it was edited since snowpipe wrote it (or an older "
                             "snowpipe wrote it); a file that is no handoff layer is still never replaced")
    parser.add_argument("--no-placement-check", dest="check_placement", action="store_false",
                        help="hand off even onto an asset whose geometry does not span the scene OUT was "
                             "simulated on (by default refused: the snow would not lie on it)")
    return parser.parse_args(argv)


def main(argv: Sequence[str] | None = None) -> int:
    args = _parsed_args(sys.argv[1:] if argv is None else argv)

    def body() -> int:
        from snowpipe.handoff import write_handoff
        from snowpipe.plumbing.log import setup_logging, usd_diagnostics_as_log

        setup_logging(args.verbose - args.quiet, args.log_json)
        with usd_diagnostics_as_log(logging.getLogger("snowpipe.handoff")):
            result = write_handoff(args.out_dir, args.asset, args.out, frame=args.frame,
                                   variant_set=args.variant_set, variant=args.variant,
                                   animated=args.animated, prim_name=args.prim, force=args.force,
                                   time_offset=args.time_offset, check_placement=args.check_placement)
        print(result.layer)
        return 0

    return run_guarded(body)


if __name__ == "__main__":
    sys.exit(main())
