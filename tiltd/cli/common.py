"""Conventions every ``tiltd`` command follows (see docs/cli.md).

- ``--json [FILE]``: :func:`add_json_option` adds it, :func:`emit_json` writes it. Without
  ``FILE`` (or with ``-``) the JSON goes to stdout, and the command's human text goes to stderr
  (:func:`text_out`) so that stdout stays one JSON document.
- Exit codes: 0 the job succeeded; 1 the job failed, including a file the job needs that is
  missing, unreadable or invalid, a name not found in a file (object, scenario, profile) and
  hardware that is not there; 2 the command line itself is wrong (unknown option, missing
  argument, a value out of range, options that do not go together). Argparse exits 2; a
  handler that finds a usage problem later raises :class:`UsageError` (or
  ``raise usage_error(...)``), which :func:`tiltd.cli.run_parser` turns into exit 2.
- Argparse types for values that must be positive (:func:`positive_float`,
  :func:`positive_int`: durations, timeouts, trial counts) or non-negative
  (:func:`nonnegative_float`, :func:`nonnegative_int`): a bad value is a usage error (2)
  before any work starts. :func:`input_file` (must exist), :func:`output_file` (its directory
  must exist) and :func:`output_dir` check paths while parsing too, before any work, but a
  bad path is a :class:`FileProblem`: exit 1, like any file the job cannot use.
"""

from __future__ import annotations

import argparse
import contextlib
import functools
import json
import math
import re
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any, TextIO

from tiltd.errors import TiltdError

EXIT_OK = 0
EXIT_FAILED = 1
EXIT_USAGE = 2

STDOUT = "-"


class UsageError(TiltdError):
    """The command line asks for something that cannot be done (exit code 2)."""


class FileProblem(TiltdError):
    """A file named on the command line cannot be used (missing, a directory, no parent):
    exit 1, found while parsing, before any work."""


def usage_error(message: str) -> UsageError:
    """A :class:`UsageError` to raise: ``raise usage_error("--grid must be at least 3")``."""
    return UsageError(message)


def print_help_handler(parser: argparse.ArgumentParser) -> Callable[[argparse.Namespace], int]:
    """The handler of a command group run without its subcommand: its help, exit 2."""

    def handler(_args: argparse.Namespace) -> int:
        parser.print_help(sys.stderr)
        return EXIT_USAGE

    return handler


# --- --json [FILE] ---------------------------------------------------------------------------

def add_json_option(parser: argparse.ArgumentParser,
                    help: str = "write the result as JSON to FILE (stdout without FILE)",
                    ) -> None:
    """Add ``--json [FILE]``: absent -> ``None``, bare ``--json`` or ``--json -`` -> stdout."""
    parser.add_argument("--json", nargs="?", const=STDOUT, default=None, metavar="FILE",
                        type=_json_target, help=help)


def _json_target(text: str) -> str:
    return text if text == STDOUT else output_file(text)


def json_to_stdout(args: argparse.Namespace) -> bool:
    """Whether ``--json`` sends the JSON to stdout (so the human text must not)."""
    return getattr(args, "json", None) == STDOUT


def text_out(args: argparse.Namespace) -> TextIO:
    """Where a command's human text goes: stderr when the JSON goes to stdout, else stdout."""
    return sys.stderr if json_to_stdout(args) else sys.stdout


def json_handler(handler: Callable[[argparse.Namespace], int]
                 ) -> Callable[[argparse.Namespace], int]:
    """Decorator of a handler with ``--json``: when the JSON goes to stdout, everything else
    the handler prints to stdout goes to stderr, so that stdout is one JSON document."""

    @functools.wraps(handler)
    def wrapper(args: argparse.Namespace) -> int:
        if not json_to_stdout(args):
            return handler(args)
        args._json_stdout = sys.stdout
        with contextlib.redirect_stdout(sys.stderr):
            return handler(args)

    return wrapper


def dumps(obj: Any) -> str:
    """``obj`` as indented JSON; non-finite floats become ``null`` (JSON has no NaN)."""
    return json.dumps(_finite(obj), indent=2, default=str, allow_nan=False)


def emit_json(args: argparse.Namespace, obj: Any) -> str | None:
    """Write ``obj`` where ``--json`` says: nothing if absent, stdout for ``-``, else the file.

    Returns the file's path (``None`` for stdout or no ``--json``) so a command can say where
    it wrote. An unwritable file raises OSError, which the CLI reports without a traceback.
    """
    target = getattr(args, "json", None)
    if target is None:
        return None
    text = dumps(obj)
    if target == STDOUT:
        out = getattr(args, "_json_stdout", sys.stdout)
        out.write(text + "\n")
        out.flush()
        return None
    Path(target).write_text(text + "\n", encoding="utf-8")
    return target


def _finite(x: Any) -> Any:
    if isinstance(x, float) and not math.isfinite(x):
        return None
    if isinstance(x, dict):
        return {k: _finite(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_finite(v) for v in x]
    return x


# --- argparse types --------------------------------------------------------------------------

def _number(text: str, kind: type) -> Any:
    try:
        value = kind(text)
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"expected {'an integer' if kind is int else 'a number'}, got {text!r}") from None
    if isinstance(value, float) and not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"expected a finite number, got {text!r}")
    return value


def positive_float(text: str) -> float:
    """Argparse type: a finite number > 0 (durations, timeouts, periods)."""
    value = _number(text, float)
    if not value > 0.0:
        raise argparse.ArgumentTypeError(f"expected a number > 0, got {text!r}")
    return float(value)


def nonnegative_float(text: str) -> float:
    """Argparse type: a finite number >= 0."""
    value = _number(text, float)
    if not value >= 0.0:
        raise argparse.ArgumentTypeError(f"expected a number >= 0, got {text!r}")
    return float(value)


def positive_int(text: str) -> int:
    """Argparse type: an integer >= 1 (trial counts, grid sizes, worker counts)."""
    value = _number(text, int)
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected an integer >= 1, got {text!r}")
    return int(value)


def nonnegative_int(text: str) -> int:
    """Argparse type: an integer >= 0 (seeds, counts that may be zero)."""
    value = _number(text, int)
    if value < 0:
        raise argparse.ArgumentTypeError(f"expected an integer >= 0, got {text!r}")
    return int(value)


_ENDPOINT = re.compile(r"^[a-z][a-z0-9-]*/\S+$")


def endpoint(text: str) -> str:
    """Argparse type: a zenoh endpoint, ``<protocol>/<address>`` (``tcp/127.0.0.1:7447``)."""
    if not _ENDPOINT.match(text):
        raise argparse.ArgumentTypeError(
            f"expected an endpoint like tcp/127.0.0.1:7447, got {text!r}")
    return text


def input_file(text: str) -> str:
    """Argparse type: a file that exists (``-`` is let through for stdin); else FileProblem."""
    if text != STDOUT and not Path(text).is_file():
        what = "is a directory, expected a file" if Path(text).is_dir() else "no such file"
        raise FileProblem(f"{text}: {what}")
    return text


def output_file(text: str) -> str:
    """Argparse type: a file path whose directory exists (the file itself may not); else
    FileProblem."""
    path = Path(text)
    if path.is_dir():
        raise FileProblem(f"{text}: is a directory, expected a file name")
    parent = path.parent
    if not parent.is_dir():
        raise FileProblem(f"{text}: directory {parent} does not exist")
    return text


def output_dir(text: str) -> str:
    """Argparse type: a directory that exists or can be made in an existing one; else
    FileProblem."""
    path = Path(text)
    if path.exists() and not path.is_dir():
        raise FileProblem(f"{text}: exists and is not a directory")
    if not path.exists() and not path.absolute().parent.is_dir():
        raise FileProblem(f"{text}: directory {path.absolute().parent} does not exist")
    return text


def need_plant(plant: str = "palm") -> None:
    """Import the simulator's MuJoCo plant up front when a run will use it, so that a missing
    ``sim`` extra ends the command with the install hint before any run starts."""
    if plant == "palm":
        import tiltd_sim.plant  # noqa: F401


TILT_MODES = ("motion-force", "motion")


def add_campaign_options(parser: argparse.ArgumentParser, catalogue_help: str) -> None:
    """The options of a randomized pick campaign: object, catalogues, tilt mode, support
    angle, trial count and first seed."""
    parser.add_argument("--object", default="yoga-block",
                        help="object name from the catalogue (default yoga-block)")
    parser.add_argument("--catalogue", action="append", default=[], metavar="FILE",
                        help=catalogue_help)
    parser.add_argument("--mode", choices=TILT_MODES, default="motion-force",
                        help="tilt control (default motion-force)")
    parser.add_argument("--support-angle", type=positive_float, default=90.0, metavar="DEG",
                        help="angle between the supports, degrees (default 90)")
    parser.add_argument("--trials", type=positive_int, default=20,
                        help="number of randomized picks (default 20)")
    parser.add_argument("--seed", type=nonnegative_int, default=0,
                        help="trial i uses seed + i (default 0)")


__all__ = [
    "EXIT_FAILED",
    "EXIT_OK",
    "EXIT_USAGE",
    "STDOUT",
    "TILT_MODES",
    "FileProblem",
    "UsageError",
    "add_campaign_options",
    "add_json_option",
    "dumps",
    "emit_json",
    "endpoint",
    "input_file",
    "json_handler",
    "json_to_stdout",
    "need_plant",
    "nonnegative_float",
    "nonnegative_int",
    "output_dir",
    "output_file",
    "positive_float",
    "positive_int",
    "print_help_handler",
    "text_out",
    "usage_error",
]
