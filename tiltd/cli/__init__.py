"""The ``tiltd`` command: one argparse parser over library code.

Each module of this package adds the subcommands of one part (``register(subparsers, sim)``,
where ``sim`` is the one ``tiltd sim`` group); a handler returns the process exit code.
Modules import what their commands need inside the handlers, so ``tiltd --help`` and
``tiltd run --help`` need neither the simulator nor plotting. :func:`run_parser` is the CLI
boundary: it turns the errors a user can cause into a message and an exit code
(conventions in :mod:`tiltd.cli.common` and docs/cli.md).
"""

from __future__ import annotations

import argparse
import logging
import sys
from collections.abc import Sequence

from tiltd.cli.common import EXIT_FAILED, EXIT_USAGE, UsageError, print_help_handler
from tiltd.errors import TiltdError

DESCRIPTION = (
    "tiltd controls a two-motor robotic palm that picks large objects by tilting them "
    "against a support. `tiltd run` is the daemon (on the robot, or on the simulator); "
    "`tiltd demo` runs one simulated pick; `tiltd teleop` drives the palm by hand. "
    "Exit codes: 0 success, 1 the job failed, 2 usage error.")


def package_version() -> str:
    """The installed package's version (``tiltd --version``)."""
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("tiltd")
    except PackageNotFoundError:     # running from a source tree that is not installed
        return "unknown"


def _no_traceback_for_tiltd_errors(record: logging.LogRecord) -> bool:
    """Log filter: a TiltdError is an expected failure, its message says it all."""
    if record.exc_info and isinstance(record.exc_info[1], TiltdError):
        record.exc_info = None
        record.exc_text = None
    return True


def build_parser() -> argparse.ArgumentParser:
    from tiltd.cli import daemon, demo, envelope, faults, motor, pick, plan, record, teleop

    parser = argparse.ArgumentParser(prog="tiltd", description=DESCRIPTION, allow_abbrev=False)
    parser.add_argument("-v", "--verbose", action="count", default=0,
                        help="more log output (-v info, -vv debug)")
    parser.add_argument("--version", action="version",
                        version=f"tiltd {package_version()}", help="print the version and exit")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sim_parser = sub.add_parser("sim", help="simulator commands (needs tiltd[sim])")
    sim_parser.set_defaults(handler=print_help_handler(sim_parser))
    sim = sim_parser.add_subparsers(dest="sim_command", metavar="SIMCOMMAND")
    daemon.register(sub)          # run, config
    demo.register(sub, sim)       # demo, sim campaign-daemon
    motor.register(sub, sim)      # profiles, frame, sim serve
    plan.register(sub)            # plan
    pick.register(sub, sim)       # robot check, sim pick, sim campaign
    envelope.register(sub)        # robot envelope (after pick: it joins the robot group)
    teleop.register(sub)          # teleop
    record.register(sub)          # log, replay, report
    faults.register(sim)          # sim faults
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    return run_parser(build_parser(), argv)


def run_parser(parser: argparse.ArgumentParser, argv: Sequence[str] | None = None) -> int:
    """Parse ``argv``, set up logging from ``-v`` and run the chosen handler.

    The CLI boundary: argparse errors exit 2; a :class:`~tiltd.cli.common.UsageError` exits 2
    with its message; a TiltdError, an OSError (a file the user named) or a missing optional
    module exits 1 with its message, never a traceback. ``parser`` needs a ``-v/--verbose``
    count option.
    """
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:            # --help, --version (0) and usage errors (2)
        return exc.code if isinstance(exc.code, int) else EXIT_USAGE
    except TiltdError as exc:            # a file named on the command line (FileProblem)
        print(f"{parser.prog}: error: {exc}", file=sys.stderr)
        return EXIT_FAILED
    logging.basicConfig(
        level=logging.WARNING - 10 * min(args.verbose, 2),
        format="%(asctime)s %(levelname)s %(name)s: %(message)s",
    )
    if args.verbose < 2:                 # -vv keeps the tracebacks of expected failures
        for h in logging.getLogger().handlers:
            h.addFilter(_no_traceback_for_tiltd_errors)
    handler = getattr(args, "handler", None)
    if handler is None:
        parser.print_help()
        return 2
    try:
        return int(handler(args))
    except UsageError as exc:
        print(f"{parser.prog}: usage error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except TiltdError as exc:
        print(f"{parser.prog}: error: {exc}", file=sys.stderr)
        return EXIT_FAILED
    except ModuleNotFoundError as exc:   # an optional extra (sim, plot) is not installed
        extra = {"mujoco": "sim", "tiltd_sim": "sim", "matplotlib": "plot"}.get(
            (exc.name or "").split(".")[0])
        hint = f" (install it with: pip install 'tiltd[{extra}]')" if extra else ""
        print(f"{parser.prog}: error: this command needs the Python module "
              f"{exc.name!r}{hint}", file=sys.stderr)
        return EXIT_FAILED
    except OSError as exc:               # a file or device the user named
        print(f"{parser.prog}: error: {exc}", file=sys.stderr)
        return EXIT_FAILED
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
