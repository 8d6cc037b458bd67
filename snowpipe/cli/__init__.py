"""The ``snowpipe`` command: ``snowpipe VERB ...`` dispatches to one module per verb.

Each verb module has ``_parsed_args(argv)`` and ``main(argv=None) -> int`` and calls library
functions that the tests also call directly. Error-to-exit-code mapping lives here, once.
"""
from __future__ import annotations

import importlib
import logging
import os
import sys
from typing import Callable, Sequence

from snowpipe.exceptions import FrameAbandoned, SnowpipeError, one_line

VERBS: dict[str, str] = {
    "sim": "Simulate snow buildup for a shot and publish USD + VDB per frame",
    "info": "Summarize a shot's scene: prims, triangles, bound, units, voxels, memory",
    "validate": "Validate a published output folder (USD validators, topology, VDBs)",
    "render": "Render turntable and buildup frames from the published USD",
    "dailies": "Write an HTML dailies page for one or more output folders",
    "run": "sim + render + dailies for one shot",
    "farm": "Write an OpenJD or OpenCue job for a shot",
    "handoff": "Write a layer adding the snow to an asset as a variant and payload",
}

log = logging.getLogger("snowpipe")


def run_guarded(body: Callable[[], int]) -> int:
    """Run a verb body and turn errors into one stderr line plus the documented exit code."""
    from snowpipe.plumbing.signals import terminate_as_interrupt

    try:
        with terminate_as_interrupt():
            return body()
    except (SnowpipeError, FrameAbandoned) as exc:
        global _abandoned
        _abandoned = _abandoned or isinstance(exc, FrameAbandoned)
        print(f"snowpipe: error: {one_line(str(exc))}", file=sys.stderr)
        return exc.exit_code
    except KeyboardInterrupt as exc:
        print(f"snowpipe: interrupted{f' by {exc}' if str(exc) else ''}", file=sys.stderr)
        return 3
    except BrokenPipeError:
        # The reader of stdout went away (`snowpipe info | head -1`): what it read was its choice,
        # not an error. Point stdout at /dev/null so the interpreter's last flush does not fail too.
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        return 0
    except Exception as exc:  # noqa: BLE001 - the one place internal errors become exit 1
        log.debug("internal error", exc_info=True)
        print(f"snowpipe: internal error: {type(exc).__name__}: {one_line(str(exc))}", file=sys.stderr)
        return 1


def _usage() -> str:
    lines = ["usage: snowpipe VERB [options]", "", "verbs:"]
    lines += [f"  {name:<9} {text}" for name, text in VERBS.items()]
    lines += ["", "Run 'snowpipe VERB --help' for a verb's options."]
    return "\n".join(lines)


#: Whether a verb of this process abandoned a frame (the second SIGINT/SIGTERM).
_abandoned = False


def main(argv: Sequence[str] | None = None) -> int:
    """The ``snowpipe`` command; ``argv`` None reads ``sys.argv`` (the process's own command)."""
    code = _dispatch(list(sys.argv[1:] if argv is None else argv))
    if argv is None and _abandoned:
        _exit_now(code)
    return code


def _exit_now(code: int) -> None:
    """An abandoned run ends here, without the interpreter's teardown: a publish step may still
    be writing (snowpipe.publish.queue), and tearing the native core down after a frame stopped
    midway aborted the process now and then ("terminate called without an active exception",
    exit 134, about one run in seven). Its leases are already released and every file it wrote
    is complete or a temporary that the next run sweeps."""
    logging.shutdown()
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(code)


def _dispatch(args: list[str]) -> int:
    if not args or args[0] in ("-h", "--help"):
        print(_usage())
        return 0 if args else 2
    if args[0] == "--version":
        from snowpipe import __version__

        print(f"snowpipe {__version__}")
        return 0
    verb = args[0]
    if verb not in VERBS:
        print(f"snowpipe: error: unknown verb {verb!r}; choose from {', '.join(VERBS)}", file=sys.stderr)
        return 2
    module = importlib.import_module(f"snowpipe.cli.{verb}")
    return int(module.main(args[1:]))
