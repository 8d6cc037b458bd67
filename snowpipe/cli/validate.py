"""snowpipe validate OUT_DIR [--strict]: check a published output folder.

Runs the UsdCore/UsdGeom/UsdUtils validators over shot_snow.usda and snow.usda at every
frame, checks that the snow composes in the shot stage, that each clip shows its own frame,
every layer's units, up axis and the meshes' orientation, each snow mesh sample's topology,
each referenced VDB (with vdb_print: its grids, and its metadata against the frame, shot and
voxel size) and that every frame has a layer. Prints a short report on stdout
(docs/output-layout.md, "What snowpipe validate checks").

Exit codes: 0 clean, 1 problems (with --strict, warnings too), 2 OUT_DIR is not a snowpipe
output folder or the arguments are wrong.
"""
from __future__ import annotations

import argparse
from pathlib import Path
from typing import Sequence

from snowpipe.cli import run_guarded
from snowpipe.cli.common import make_parser
from snowpipe.plumbing.log import setup_logging


def _parsed_args(argv: Sequence[str] | None) -> argparse.Namespace:
    parser = make_parser("validate", "Validate a published output folder (USD validators, topology, VDBs).")
    parser.add_argument("out_dir", type=Path, metavar="OUT_DIR", help="output folder, e.g. out/<shot name>")
    parser.add_argument("--strict", action="store_true", help="fail (exit 1) on warnings too")
    return parser.parse_args(argv)


def main(argv: Sequence[str] | None = None) -> int:
    args = _parsed_args(argv)
    setup_logging(args.verbose - args.quiet, args.log_json)

    def body() -> int:
        # Imported here so `snowpipe validate --help` answers without loading USD.
        from snowpipe.validate import validate_output

        report = validate_output(args.out_dir)
        print(report.format(max_listed=None if args.verbose else 20))
        if not report.ok or (args.strict and report.warnings):
            return 1
        return 0

    return run_guarded(body)
