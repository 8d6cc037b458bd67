"""Argument helpers shared by the verbs (one definition of each standard flag)."""
from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any


class _Parser(argparse.ArgumentParser):
    """argparse that reports usage errors as one line and exit code 2."""

    def error(self, message: str) -> None:  # type: ignore[override]
        self.exit(2, f"snowpipe: error: {self.prog.split()[-1]}: {message}\n")

    def parse_known_args(self, args: Any = None, namespace: Any = None) -> Any:  # type: ignore[override]
        # argparse takes a value that starts with '-' but is no number ('--max-memory -1G') for an
        # option and says only "expected one argument"; handed over as '--max-memory=-1G' it
        # reaches the option's own check, whose message says what is wrong with it.
        return super().parse_known_args(self._attach_dash_values(args), namespace)

    def _attach_dash_values(self, args: Any) -> list[str]:
        words = list(sys.argv[1:] if args is None else args)
        attached: list[str] = []
        index = 0
        while index < len(words):
            word = words[index]
            action = self._option_string_actions.get(word)
            if (action is not None and action.nargs is None and index + 1 < len(words)
                    and words[index + 1].startswith("-") and words[index + 1] != "--"
                    and words[index + 1] not in self._option_string_actions):
                attached.append(f"{word}={words[index + 1]}")
                index += 2
                continue
            attached.append(word)
            index += 1
        return attached


def make_parser(verb: str, description: str) -> argparse.ArgumentParser:
    # Descriptions are the verbs' module docstrings, written for the API docs: no RST quotes on a terminal.
    parser = _Parser(prog=f"snowpipe {verb}", description=description.replace("``", ""))
    parser.add_argument("-v", "--verbose", action="count", default=0, help="more log output")
    parser.add_argument("-q", "--quiet", action="count", default=0, help="less log output")
    parser.add_argument("--log-json", action="store_true", help="log JSON lines for log shippers")
    return parser


def add_shot(parser: argparse.ArgumentParser, **kwargs: Any) -> None:
    """The positional ``SHOT`` (``args.shot``)."""
    parser.add_argument("shot", metavar="SHOT", help="shot folder or its shot.toml", **kwargs)


def add_overrides(parser: argparse.ArgumentParser, example: str = "", note: str = "") -> None:
    """``--set KEY=VALUE`` (repeatable), collected in ``args.overrides``."""
    example = f", e.g. --set {example}" if example else ""
    parser.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                        help=f"override a shot.toml key{example} (repeatable){note}")


#: What ``--preview`` stands for.
PREVIEW_OVERRIDE = "snow.method=exposure"


def add_preview(parser: argparse.ArgumentParser, what: str) -> None:
    """``--preview`` (``args.preview``): the shot's exposure preview; ``what`` says what of it."""
    parser.add_argument("--preview", action="store_true",
                        help=f"{what} the fast exposure preview: shorthand for --set {PREVIEW_OVERRIDE} "
                             f"(default output folder out/<shot name>-preview)")


def apply_preview(parser: argparse.ArgumentParser, args: argparse.Namespace) -> None:
    """Turn ``--preview`` into its override (after parsing; refuses it beside ``--set snow.method``)."""
    if args.preview:
        if any(text.partition("=")[0].strip() == "snow.method" for text in args.overrides):
            parser.error("--preview sets snow.method itself; drop --preview or --set snow.method")
        args.overrides.append(PREVIEW_OVERRIDE)


def load_shot(shot: Any, overrides: Any) -> Any:
    """``snowpipe.config.load_shot``, with ``--preview``'s override named as the flag the user
    typed in its errors, not as a ``--set`` they never wrote."""
    from snowpipe.config import load_shot as load
    from snowpipe.exceptions import ConfigError

    try:
        return load(shot, overrides)
    except ConfigError as exc:
        raise ConfigError(str(exc).replace(f"--set {PREVIEW_OVERRIDE!r}", "--preview")) from None


#: The most threads (and other counts) a flag takes: well past any machine, inside the native
#: core's 32-bit ints.
MAX_COUNT = 65536


def positive_int(text: str) -> int:
    """argparse type: an integer in [1, MAX_COUNT]; argparse reports anything else as a usage
    error (exit 2)."""
    try:
        value = int(text)
    except ValueError:
        value = 0
    if not 1 <= value <= MAX_COUNT:
        raise argparse.ArgumentTypeError(f"must be an integer in [1, {MAX_COUNT}], got {text!r}")
    return value


def path(text: str) -> Path:
    """argparse type: a non-empty path (an empty one, say an unset variable on a farm, would
    otherwise mean the working folder)."""
    if not text.strip():
        raise argparse.ArgumentTypeError("must be a path, got an empty string")
    return Path(text)


def add_threads(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--threads", type=positive_int, default=None, metavar="N",
        help="cap TBB, drjit and thread pools at N (default: the CPU affinity count)",
    )


def seconds(text: str) -> float:
    """argparse type: a finite number of seconds >= 0."""
    try:
        value = float(text)
    except ValueError:
        value = -1.0
    if not 0.0 <= value < float("inf"):
        raise argparse.ArgumentTypeError(f"must be a number of seconds >= 0, got {text!r}")
    return value


def memory_size(text: str) -> int:
    """``--max-memory`` values: '8G', '512M', ... -> bytes."""
    from snowpipe.plumbing.resources import parse_memory_size

    try:
        return parse_memory_size(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def add_scale_guards(parser: argparse.ArgumentParser, memory: bool = True) -> None:
    """``--max-memory SIZE`` (``args.max_memory``, bytes) and ``--force`` (``args.force``): the
    guard rails against scale mistakes (snowpipe.plumbing.resources.check_scale)."""
    if memory:
        parser.add_argument("--max-memory", type=memory_size, default=None, metavar="SIZE",
                            help="refuse the shot when its memory estimate exceeds SIZE (e.g. 8G, 512M); "
                                 "the machine's available memory is always a limit")
    parser.add_argument("--force", action="store_true",
                        help="go ahead even when r_wp is under a quarter voxel, the estimated work is absurd "
                             "for one machine (over 1e8 propagations) or the memory estimate is too high")


def add_lock_wait(parser: argparse.ArgumentParser) -> None:
    """``--wait SECONDS`` (``args.wait``): how long to wait for another writer's lock."""
    parser.add_argument(
        "--wait", type=seconds, default=0.0, metavar="SECONDS",
        help="wait up to SECONDS while another snowpipe process writes the output folder "
             "(default 0: exit 2 at once, naming it)",
    )


def parse_frame_range(text: str) -> tuple[int, int]:
    """'A-B' or 'A' -> (A, B), inclusive; raises argparse-friendly ValueError."""
    parts = text.split("-") if not text.startswith("-") else [text]
    try:
        if len(parts) == 1:
            a = b = int(parts[0])
        elif len(parts) == 2:
            a, b = int(parts[0]), int(parts[1])
        else:
            raise ValueError
    except ValueError:
        raise argparse.ArgumentTypeError(f"--frames must look like A-B (e.g. 1-24), got {text!r}") from None
    if b < a:
        raise argparse.ArgumentTypeError(f"--frames {text!r}: end {b} is before start {a}")
    return a, b
