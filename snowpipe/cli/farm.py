"""snowpipe farm SHOT --engine openjd|opencue --out FILE: write a farm job for one shot.

The job runs ``snowpipe sim`` (one task: the simulation is sequential), ``snowpipe render`` in
chunks of ``--chunk`` frames, then ``snowpipe dailies``. The Sim memory hint comes from the
resource estimate of the shot's scene, so the scene must be readable here.

Exit codes: 0 written, 1 internal error, 2 bad shot, scene or arguments.
"""
from __future__ import annotations

import argparse
from pathlib import Path
from typing import Sequence

from snowpipe.cli import run_guarded
from snowpipe.cli.common import add_overrides, add_shot, add_threads, make_parser, path, positive_int
from snowpipe.plumbing.log import setup_logging


def _parsed_args(argv: Sequence[str] | None) -> argparse.Namespace:
    parser = make_parser("farm", "Write an OpenJD or OpenCue job (Sim -> Render -> Dailies) for a shot.")
    add_shot(parser, type=Path)
    parser.add_argument("--engine", required=True, choices=("openjd", "opencue"), help="job format")
    parser.add_argument("--out", required=True, type=path, metavar="FILE",
                        help="job file to write (OpenJD: .yaml or .json; OpenCue: XML spec)")
    parser.add_argument("--chunk", type=positive_int, default=8, metavar="N",
                        help="frames per Render task (default 8)")
    add_threads(parser)
    parser.add_argument("--sim-out", type=path, default=None, metavar="DIR",
                        help="output folder the job publishes to (default out/<shot name>)")
    add_overrides(parser, "snow.temperature_c=-8", "; passed on to the job's sim and render")
    parser.add_argument("--snowpipe", default="snowpipe", metavar="EXE",
                        help="the snowpipe executable on the farm (default: snowpipe on PATH)")
    args = parser.parse_args(argv)
    return args


def main(argv: Sequence[str] | None = None) -> int:
    args = _parsed_args(argv)
    setup_logging(args.verbose - args.quiet, args.log_json)

    def body() -> int:
        from snowpipe.config import load_shot
        from snowpipe.farm import FarmJob, check_job_path, estimate_for_shot, write_job

        check_job_path(args.out, args.engine)  # before the scene is read for the estimate
        cfg = load_shot(args.shot, args.overrides)
        out_dir = (args.sim_out or cfg.default_out_dir()).absolute()
        job = FarmJob(cfg=cfg, out_dir=out_dir, chunk=args.chunk, threads=args.threads,
                      overrides=tuple(args.overrides), snowpipe=args.snowpipe,
                      estimate=estimate_for_shot(cfg))
        print(write_job(job, args.engine, args.out))
        return 0

    return run_guarded(body)
