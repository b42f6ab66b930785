"""``tiltd run`` and ``tiltd config show|check``: the daemon's thin CLI front."""

from __future__ import annotations

import argparse
import asyncio
import json
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

from tiltd.cli.common import nonnegative_int, output_file, positive_float
from tiltd.config import WAKE_MODES, check_file, load_config, to_json, to_toml
from tiltd.errors import BusError

EXIT_SIGNAL = 130          # stopped by a second signal (the daemon's EXIT_ABORTED)


def _add_config_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--config", metavar="FILE",
                   help="deployment TOML (default: $TILTD_CONFIG, else the built-in simulator)")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="override one key, e.g. can.channel=can0 or motors.2.direction=-1")


def register(subparsers: Any) -> None:
    run = subparsers.add_parser("run", help="run the daemon (1 kHz loop; simulator by default)")
    _add_config_args(run)
    run.add_argument("--duration", type=positive_float, metavar="S",
                     help="controlled stop after S seconds (default: run until a signal)")
    run.add_argument("--stats-json", metavar="FILE", type=output_file,
                     help="write the timing statistics here as JSON")
    run.add_argument("--lockstep", action="store_true",
                     help="virtual time, as fast as possible (sets sim.lockstep = true)")
    run.add_argument("--wake", choices=WAKE_MODES, help="control.wake: how the loop waits for a tick")
    run.add_argument("--spin-us", type=nonnegative_int, metavar="US",
                     help="control.spin_us: busy-wait tail before each tick, microseconds")
    run.set_defaults(handler=cmd_run)

    config = subparsers.add_parser("config", help="show or check the deployment config")
    csub = config.add_subparsers(dest="config_command", metavar="ACTION", required=True)
    show = csub.add_parser("show", help="print the effective config (all layers applied)")
    _add_config_args(show)
    show.add_argument("--format", choices=("toml", "json"), default="toml",
                      help="output format (default toml)")
    show.set_defaults(handler=cmd_config_show)
    check = csub.add_parser("check", help="validate FILE on top of the defaults")
    check.add_argument("file", help="a deployment TOML file")
    check.set_defaults(handler=cmd_config_check)


def _overrides(args: argparse.Namespace) -> list[str]:
    out = list(args.overrides)
    if getattr(args, "lockstep", False):
        out.append("sim.lockstep=true")
    if getattr(args, "wake", None):
        out.append(f'control.wake="{args.wake}"')
    if getattr(args, "spin_us", None) is not None:
        out.append(f"control.spin_us={args.spin_us}")
    return out


def cmd_run(args: argparse.Namespace) -> int:
    from tiltd.app import build_daemon

    cfg = load_config(args.config, overrides=_overrides(args))
    deploy: Callable[..., Any] | None = None
    if cfg.sim.enabled:                       # the simulated deployment (extra "sim")
        from tiltd.cli.common import need_plant
        from tiltd_sim.deploy import build_motors

        need_plant(cfg.sim.plant)
        deploy = build_motors
    daemon = build_daemon(cfg, deploy=deploy)
    code = asyncio.run(daemon.run(args.duration))
    if code == 2:                             # the daemon's EXIT_ABORTED: a second signal
        code = EXIT_SIGNAL
    if daemon.loop is not None:
        print(f"tiltd: {daemon.loop.stats.text()}", file=sys.stderr)
    if args.stats_json:
        Path(args.stats_json).write_text(json.dumps(daemon.report(), indent=2))
    for failed in daemon.realtime.failed:
        print(f"tiltd: realtime setting not applied: {failed}", file=sys.stderr)
    if daemon.error is not None:
        print(f"tiltd: error: {type(daemon.error).__name__}: {daemon.error}", file=sys.stderr)
        if isinstance(daemon.error, BusError) and not cfg.sim.enabled:
            print(f"tiltd: hint: is {cfg.can.channel} up (ip link show {cfg.can.channel})? "
                  "Without the robot, `tiltd run` with no --config runs the simulator; see "
                  "docs/deployment.md", file=sys.stderr)
    return code


def cmd_config_show(args: argparse.Namespace) -> int:
    cfg = load_config(args.config, overrides=_overrides(args))
    print(to_json(cfg) if args.format == "json" else to_toml(cfg), end="\n")
    return 0


def cmd_config_check(args: argparse.Namespace) -> int:
    check_file(args.file)
    print(f"{args.file}: ok")
    return 0
