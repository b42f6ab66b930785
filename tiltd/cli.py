"""The ``tiltd`` command: a thin argparse front over library code.

Each capability registers its own subcommands from a ``cli_*`` module through
``register(subparsers)``; a registered handler returns the process exit code.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import sys
from collections.abc import Sequence

from tiltd.errors import TiltdError

# Modules that contribute subcommands. Each defines register(subparsers) -> None.
_COMMAND_MODULES = (
    "tiltd.cli_motor",     # profiles, frame, sim (serve) -- motor layer
    "tiltd.cli_daemon",    # run, config -- the daemon
    "tiltd.cli_plan",      # plan -- mechanics and planning
    "tiltd.cli_pick",      # demo, sim campaign, robot check -- the pick
    "tiltd.cli_demo",      # demo, sim campaign-daemon -- the main job
    "tiltd.cli_teleop",    # teleop -- operator client
    "tiltd.cli_record",    # log, replay, report -- recording
)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="tiltd", description=__doc__.splitlines()[0])
    parser.add_argument("-v", "--verbose", action="count", default=0, help="more log output")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in _COMMAND_MODULES:
        try:
            module = importlib.import_module(name)
        except ModuleNotFoundError as exc:
            if exc.name != name:
                raise
            continue
        module.register(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    return run_parser(build_parser(), argv)


def run_parser(parser: argparse.ArgumentParser, argv: Sequence[str] | None = None) -> int:
    """Parse ``argv``, set up logging from ``-v`` and run the chosen handler; a TiltdError
    becomes exit code 1 with its message. ``parser`` needs a ``-v/--verbose`` count option."""
    args = parser.parse_args(argv)
    logging.basicConfig(
        level=logging.WARNING - 10 * min(args.verbose, 2),
        format="%(asctime)s %(levelname)s %(name)s: %(message)s",
    )
    handler = getattr(args, "handler", None)
    if handler is None:
        parser.print_help()
        return 2
    try:
        return int(handler(args))
    except TiltdError as exc:
        print(f"tiltd: error: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
