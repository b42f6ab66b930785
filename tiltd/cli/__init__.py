"""tiltd: real-time control daemon for a two-DOF palm that picks objects by tilting them.

The ``tiltd`` command is one argparse parser over library code. Each module of this package
adds the subcommands of one part (``register(subparsers, sim)``, where ``sim`` is the one
``tiltd sim`` group); a handler returns the process exit code. Modules import what their
commands need inside the handlers, so ``tiltd --help`` and ``tiltd run --help`` need neither
the simulator nor plotting.
"""

from __future__ import annotations

import argparse
import logging
import sys
from collections.abc import Sequence

from tiltd.errors import TiltdError


def build_parser() -> argparse.ArgumentParser:
    from tiltd.cli import daemon, demo, motor, pick, plan, record, teleop

    parser = argparse.ArgumentParser(prog="tiltd", description=__doc__.splitlines()[0])
    parser.add_argument("-v", "--verbose", action="count", default=0, help="more log output")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sim_parser = sub.add_parser("sim", help="simulator commands (needs tiltd[sim])")
    sim_parser.set_defaults(handler=lambda a: (sim_parser.print_help(), 2)[1])
    sim = sim_parser.add_subparsers(dest="sim_command", metavar="SIMCOMMAND")
    daemon.register(sub)          # run, config
    demo.register(sub, sim)       # demo, sim campaign-daemon
    motor.register(sub, sim)      # profiles, frame, sim serve
    plan.register(sub)            # plan
    pick.register(sub, sim)       # robot check, sim pick, sim campaign
    teleop.register(sub)          # teleop
    record.register(sub)          # log, replay, report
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
