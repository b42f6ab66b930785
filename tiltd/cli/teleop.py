"""``tiltd teleop``: the operator's terminal client (keys and a live status line) or a script.

Thin: the key scheme is ``tiltd.teleop.keys``, the script language ``tiltd.teleop.script``,
the protocol ``tiltd.teleop.client``.
"""

from __future__ import annotations

import argparse
import os
import select
import signal
import sys
import threading
from pathlib import Path
from typing import Any

from tiltd import names
from tiltd.cli.common import endpoint, input_file, positive_float
from tiltd.errors import TeleopError
from tiltd.teleop.client import TeleopClient
from tiltd.teleop.keys import KEY_HELP, line_for_key, next_mode
from tiltd.teleop.link import config_from_file, open_session, safe_config
from tiltd.teleop.schemas import MODES
from tiltd.teleop.script import execute, run_script


def register(subparsers: Any) -> None:
    p = subparsers.add_parser("teleop", help="operator client: keys, live status, or a script",
                              description=__doc__.splitlines()[0])
    p.add_argument("--robot", default=names.DEFAULT_ROBOT, help="robot name (key space)")
    p.add_argument("--connect", action="append", default=None, metavar="ENDPOINT", type=endpoint,
                   help=f"zenoh endpoint of the daemon or router (default {names.DEFAULT_ENDPOINT})")
    p.add_argument("--mode", choices=("peer", "client"), default="peer",
                   help="zenoh mode (client when going through a router)")
    p.add_argument("--zenoh-config", metavar="FILE", type=input_file,
                   help="JSON5 zenoh config (TLS, credentials); replaces --connect/--mode")
    p.add_argument("--user", help="zenoh user name (user/password authentication)")
    p.add_argument("--password-file", metavar="FILE", type=input_file,
                   help="file holding the zenoh password")
    p.add_argument("--client-id", help="client id (default op-<pid>-<random>)")
    p.add_argument("--script", metavar="FILE", type=input_file,
                   help="run commands from FILE ('-' for stdin)")
    p.add_argument("--take", action="store_true", help="take control before the script")
    p.add_argument("--stop-on-refusal", action="store_true", help="a refusal ends the script")
    p.add_argument("--wait", type=positive_float, default=5.0, metavar="S",
                   help="seconds to wait for the daemon to appear (default 5)")
    p.set_defaults(handler=main)

    r = subparsers.add_parser("router", help="run a zenoh router (for a cell of several robots)",
                              description="A zenoh router in this process (no zenohd needed): "
                              "daemons and operators connect to it in client mode.")
    r.add_argument("--listen", action="append", default=None, metavar="ENDPOINT", type=endpoint,
                   help=f"endpoint to listen on (default {names.DEFAULT_ENDPOINT})")
    r.add_argument("--zenoh-config", metavar="FILE", type=input_file,
                   help="JSON5 router config (TLS, ACL): docs/deploy/router-cell.json5")
    r.set_defaults(handler=router_main)


def router_main(args: argparse.Namespace) -> int:
    if args.zenoh_config:
        cfg = config_from_file(args.zenoh_config)
    else:
        cfg = safe_config("router", args.listen or [names.DEFAULT_ENDPOINT])
    stop = threading.Event()
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, lambda *_: stop.set())
    session = open_session(cfg)
    print(f"router {session.zid()} up", flush=True)
    try:
        stop.wait()
    finally:
        session.close()
    return 0


def _client(args: argparse.Namespace) -> TeleopClient:
    if args.zenoh_config:
        cfg = config_from_file(args.zenoh_config)
    else:
        password = (Path(args.password_file).read_text().strip()
                    if args.password_file else None)
        cfg = safe_config(args.mode, [], args.connect or [names.DEFAULT_ENDPOINT],
                          user=args.user, password=password)
    client = TeleopClient(cfg, args.robot, client_id=args.client_id)
    if not client.wait_for_daemon(args.wait):
        client.close()
        raise TeleopError(f"no tiltd daemon for robot {args.robot!r} within {args.wait:g} s")
    return client


def main(args: argparse.Namespace) -> int:
    client = _client(args)
    try:
        if args.script is not None or not sys.stdin.isatty():
            return _scripted(client, args)
        return _interactive(client)
    finally:
        client.close()


def _scripted(client: TeleopClient, args: argparse.Namespace) -> int:
    if args.take:
        reply = client.take()
        print(f"take -> {reply.code} {reply.reason}", flush=True)
        if not reply.ok:
            return 1
    if args.script in (None, "-"):
        lines: Any = sys.stdin
    else:
        lines = Path(args.script).read_text().splitlines()
    result = run_script(client, lines, out=lambda s: print(s, flush=True),
                        stop_on_refusal=args.stop_on_refusal)
    print(f"commands: {result.sent} sent, {result.acked} acked, {result.refused} refused",
          flush=True)
    return 0 if result.refused == 0 or not args.stop_on_refusal else 1


def _status_line(client: TeleopClient, telemetry: dict[str, Any], mode: str, last: str) -> str:
    motors = telemetry.get("motors", {})
    taus = " ".join(f"tau{mid}={m.get('tau_nm', float('nan')):+.2f}"
                    for mid, m in sorted(motors.items()) if isinstance(m, dict))
    theta = telemetry.get("theta_rad")
    delta = telemetry.get("delta_m", telemetry.get("delta_rad"))
    teleop = telemetry.get("teleop", {})
    return (f"phase={telemetry.get('phase', '?')} mode={mode} "
            f"theta={'?' if theta is None else f'{theta:+.3f}'} "
            f"delta={'?' if delta is None else f'{delta:+.3f}'} {taus} "
            f"cmds={client.acked}/{client.sent} holder={teleop.get('holder')} "
            f"deadman={teleop.get('deadman', '?')} | {last}")


def _interactive(client: TeleopClient) -> int:  # pragma: no cover - needs a terminal
    import termios
    import tty

    fd = sys.stdin.fileno()
    saved = termios.tcgetattr(fd)
    print(KEY_HELP)
    reply = client.take()
    last = f"take: {reply.code} {reply.reason}"
    mode = "pos_t"
    telemetry: dict[str, Any] = {}
    try:
        tty.setcbreak(fd)
        while True:
            ready, _, _ = select.select([fd], [], [], 0.1)
            if ready:
                key = os.read(fd, 8).decode(errors="ignore")
                if key in ("q", "\x03", "\x04"):
                    break
                line = line_for_key(key, mode)
                if line is not None:
                    r = execute(client, line)
                    if r is not None:
                        last = f"{line}: {r.code} {r.reason}"
                        mode = next_mode(mode, line, r.ok, r.data.get("mode"))
            t = client.latest_telemetry()
            if t is not None:
                telemetry = t
                if t.get("mode") in MODES:   # the daemon's word wins when it reports one
                    mode = str(t["mode"])
            sys.stdout.write("\r\x1b[K" + _status_line(client, telemetry, mode, last)[:200])
            sys.stdout.flush()
    finally:
        termios.tcsetattr(fd, termios.TCSADRAIN, saved)
        try:
            client.release_control()
        except TeleopError:
            pass
        print(f"\ncommands: {client.sent} sent, {client.acked} acked", flush=True)
    return 0
