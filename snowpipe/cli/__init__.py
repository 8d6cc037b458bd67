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


def main(argv: Sequence[str] | None = None) -> int:
    """The ``snowpipe`` command; ``argv`` None reads ``sys.argv`` (the process's own command)."""
    code = _dispatch(list(sys.argv[1:] if argv is None else argv))
    if argv is None and code == FrameAbandoned.exit_code:
        _exit_now_if_publishing(code)
    return code


def _exit_now_if_publishing(code: int) -> None:
    """An abandoned run does not wait for a publish step still writing (snowpipe.publish.queue):
    it ends here, so that the interpreter's shutdown does not run native destructors under that
    thread's feet. Its temporary file never gets a final name; the next run sweeps it."""
    from snowpipe.publish.queue import publishing

    if publishing():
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
