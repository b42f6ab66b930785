"""CLI of the recording area: ``tiltd log recover|info``, ``tiltd replay``, ``tiltd report``.

Thin: argument parsing and printing only; the work is in ``tiltd.record``.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from typing import Any

from tiltd import names
from tiltd.cli.common import (
    add_json_option,
    emit_json,
    endpoint,
    input_file,
    nonnegative_float,
    output_dir,
    output_file,
    positive_int,
    print_help_handler,
    text_out,
    usage_error,
)


def _cmd_recover(args: argparse.Namespace) -> int:
    from tiltd.record.recover import recover

    result = recover(args.input, args.output)
    status = "input was complete" if result.was_complete else f"input was cut ({result.error})"
    span = ""
    if result.first_t_ns is not None and result.last_t_ns is not None:
        span = f", {(result.last_t_ns - result.first_t_ns) / 1e9:.3f} s"
    print(f"{args.output}: {result.messages} messages on {result.channels} channels{span}, "
          f"{result.metadata} metadata, {result.attachments} attachments; {status}")
    return 0


def _cmd_info(args: argparse.Namespace) -> int:
    from tiltd.record.info import format_info, log_info

    info = log_info(args.file, full_scan=args.full_scan)
    if args.json is None or emit_json(args, info.to_dict()) is not None:
        print(format_info(info))
    return 0


def _cmd_replay(args: argparse.Namespace) -> int:
    from tiltd.record import replay

    if args.check:
        result = replay.check_log(args.file, factory_spec=args.controller,
                                  max_divergences=args.max_divergences)
        print(f"{args.file}: {result.ticks_checked} ticks replayed, {result.state_checks} state "
              f"checks, {result.ticks_skipped} skipped, {result.gaps} gaps")
        for d in result.divergences:
            print(f"DIVERGENCE {d.describe()}")
        if result.ticks_checked == 0:
            print("no tick could be replayed (no tick carries a controller state)",
                  file=sys.stderr)
            return 1
        if not result.ok:
            return 1
        print("identical: every output matches the log bit for bit")
        return 0
    if args.publish:
        speed = math.inf if args.speed <= 0 else args.speed
        listen = args.listen or ([] if args.connect else [names.DEFAULT_ENDPOINT])
        pub = replay.publish_file(args.file, connect=args.connect, listen=listen,
                                  robot=args.robot, speed=speed)
        print(f"published {pub.published} messages in {pub.duration_s:.3f} s: "
              f"{json.dumps(pub.by_key)}")
        return 0
    if args.sim:
        from tiltd_sim.simreplay import replay_in_sim

        cmp = replay_in_sim(args.file, args.out)
        print(f"{args.file}: rerun in the simulator ({cmp.ticks_sim} ticks, logged "
              f"{cmp.ticks_logged}; {cmp.commands_replayed} operator commands replayed)"
              + (f" -> {cmp.sim_path}" if args.out else ""))
        print(f"outcome: logged {cmp.outcome_logged}, sim {cmp.outcome_sim}; phases logged "
              f"{' > '.join(cmp.phases_logged)}; sim {' > '.join(cmp.phases_sim)}")
        for motor_id in sorted(cmp.max_dq_rad):
            print(f"motor {motor_id}: max |dq| {cmp.max_dq_rad[motor_id]:.3e} rad, max |dtau| "
                  f"{cmp.max_dtau_nm[motor_id]:.3e} Nm over {cmp.ticks_compared} ticks")
        if not cmp.same_outcome:
            print("DIFFERENT OUTCOME", file=sys.stderr)
            return 1
        worst = max(cmp.max_dq_rad.values(), default=0.0)
        if args.tolerance_rad is not None and not worst <= args.tolerance_rad:
            print(f"trajectory differs by {worst:.3e} rad > {args.tolerance_rad}",
                  file=sys.stderr)
            return 1
        return 0
    raise usage_error("replay: choose one of --check, --publish, --sim")


def _cmd_report(args: argparse.Namespace) -> int:
    from tiltd.record import report

    runs = [report.summarise_run(path) for path in args.files]
    rows = report.results_table(runs)
    out = text_out(args)
    written = emit_json(args, {"rows": [r.to_dict() for r in rows],
                               "runs": [r.to_dict() for r in runs]})
    if args.json is None or written is not None:
        print(report.format_table(rows, runs), file=out)
    if written is not None:
        print(f"wrote {written}", file=out)
    if args.plot:
        for path in report.plot_runs(runs, args.plot):
            print(f"wrote {path}", file=out)
    return 0


def register(subparsers: Any) -> None:
    """Add ``log``, ``replay`` and ``report`` to the ``tiltd`` command."""
    log_p = subparsers.add_parser("log", help="MCAP log tools (recover, info)")
    log_sub = log_p.add_subparsers(dest="log_command", metavar="LOGCMD")
    log_p.set_defaults(handler=print_help_handler(log_p))

    rec = log_sub.add_parser("recover", help="make a valid log of every complete chunk of a cut one")
    rec.add_argument("input", type=input_file, help="the cut (or complete) MCAP log")
    rec.add_argument("output", type=output_file, help="where to write the recovered log")
    rec.set_defaults(handler=_cmd_recover)

    info = log_sub.add_parser("info", help="topics, counts, duration, drops")
    info.add_argument("file", help="an MCAP log")
    add_json_option(info, "write the summary as JSON to FILE (stdout without FILE)")
    info.add_argument("--full-scan", action="store_true",
                      help="read every record even of a complete file (per-topic times)")
    info.set_defaults(handler=_cmd_info)

    rp = subparsers.add_parser("replay", help="replay a log (controller check, publish)")
    rp.add_argument("file", type=input_file, help="an MCAP log")
    mode = rp.add_mutually_exclusive_group()
    mode.add_argument("--check", action="store_true",
                      help="replay the controller step on the logged inputs, compare exactly")
    mode.add_argument("--publish", action="store_true",
                      help="publish the logged telemetry and events on zenoh")
    mode.add_argument("--sim", action="store_true",
                      help="rerun in the simulator (logged operator commands) and compare")
    rp.add_argument("--controller", default=None,
                    help="replay factory name: hold, pick, pick-motion, pick-motion-force (default: from the log)")
    rp.add_argument("--max-divergences", type=positive_int, default=1,
                    help="stop after this many divergences (default 1)")
    rp.add_argument("--speed", type=nonnegative_float, default=1.0,
                    help="publish speed factor; 0 = as fast as possible")
    rp.add_argument("--connect", action="append", default=[], type=endpoint,
                    help="zenoh endpoint to connect to (tcp/127.0.0.1:PORT); repeatable")
    rp.add_argument("--listen", action="append", default=[], type=endpoint,
                    help="zenoh endpoint to listen on; repeatable (default, when no --connect: "
                         f"{names.DEFAULT_ENDPOINT}, where the daemon would listen)")
    rp.add_argument("--robot", default=None, help="robot name (default: from the log)")
    rp.add_argument("--out", type=output_file, default=None,
                    help="--sim: keep the rerun's log here")
    rp.add_argument("--tolerance-rad", type=nonnegative_float, default=None,
                    help="--sim: exit 1 if a motor position differs by more than this")
    rp.set_defaults(handler=_cmd_replay)

    rep = subparsers.add_parser(
        "report", help="the paper's results table (and plots) from run logs",
        description="One row per object, tilt control and teleop/autonomous: picks, the "
                    "largest motor torques over the tilt and over the pick (never start-up), "
                    "operator commands (teleop) or control updates (autonomous).")
    rep.add_argument("files", nargs="+", type=input_file, metavar="LOG",
                     help="MCAP run logs")
    rep.add_argument("--plot", metavar="DIR", type=output_dir, default=None,
                     help="write PNG plots into DIR (created if missing)")
    add_json_option(rep, "write the table and per-run figures as JSON to FILE "
                         "(stdout without FILE)")
    rep.set_defaults(handler=_cmd_report)
