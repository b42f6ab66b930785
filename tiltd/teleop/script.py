"""Scripted teleop: one command per line, for automation and tests.

Grammar (``#`` starts a comment; blank lines are skipped)::

    take | release-control          control arbitration
    jog m1_pos|m2_torque|m2_pos +1|-1 [STEPS]
    mode [pos_t|pos_pos]            no argument: switch mode
    phase NAME                      a phase transition by hand (``phase next`` if supported)
    pick [OBJECT] | abort | estop | release
    sleep SECONDS                   (heartbeats keep running)
    wait phase NAME [TIMEOUT_S]     poll status until its phase is NAME (default 30 s)
    wait still [TIMEOUT_S] [FOR_S]  until telemetry shows every motor below 0.02 rad/s for
                                    FOR_S (default 0.2 s) of the daemon's own clock
    status                          print the daemon's status reply
    expect ok|refused               the previous command's outcome must be this

The same lines are what the interactive client's keys produce (``keys.py``).
"""

from __future__ import annotations

import json
import shlex
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass

from tiltd.errors import TeleopError
from tiltd.teleop.client import TeleopClient
from tiltd.teleop.schemas import Reply


class ScriptError(TeleopError):
    """A script line could not be parsed, or an ``expect`` failed."""


@dataclass
class ScriptResult:
    sent: int = 0
    acked: int = 0
    refused: int = 0


def wait_phase(client: TeleopClient, phase: str, timeout_s: float = 30.0) -> None:
    """Poll the daemon's status until its ``phase`` is ``phase``. Raises ``ScriptError``."""
    deadline = time.monotonic() + timeout_s
    seen = None
    while time.monotonic() < deadline:
        seen = client.query("status").get("phase")
        if seen == phase:
            return
        time.sleep(0.05)
    raise ScriptError(f"phase {phase!r} not reached within {timeout_s:g} s (last: {seen!r})")


STILL_RAD_S = 0.02        # "wait still": every motor slower than this ...


def wait_still(client: TeleopClient, timeout_s: float = 30.0, for_s: float = 0.2) -> None:
    """Wait until the telemetry shows the motors at rest (every ``|dq| < STILL_RAD_S``) for
    ``for_s`` of the daemon's clock (telemetry ``t_ns``: virtual time in a lockstep run, so
    the wait means the same on a slow machine). Raises ``ScriptError`` after ``timeout_s``
    (wall clock)."""
    deadline = time.monotonic() + timeout_s
    since_ns: int | None = None
    fastest = float("nan")
    while time.monotonic() < deadline:
        tel = client.latest_telemetry()
        if tel is not None and tel.get("motors"):
            fastest = max(abs(float(m["dq_rad_s"])) for m in tel["motors"].values())
            t_ns = int(tel["t_ns"])
            if fastest >= STILL_RAD_S:
                since_ns = None
            elif since_ns is None:
                since_ns = t_ns
            elif t_ns - since_ns >= for_s * 1e9:
                return
        time.sleep(0.01)
    raise ScriptError(f"motors not still within {timeout_s:g} s (last fastest "
                      f"{fastest:.3f} rad/s)")


def execute(client: TeleopClient, line: str) -> Reply | None:
    """Run one line. Returns the reply (None for sleep/status/blank lines)."""
    words = shlex.split(line, comments=True)
    if not words:
        return None
    verb, args = words[0].lower(), words[1:]
    try:
        if verb == "take":
            return client.take()
        if verb in ("release-control", "release_control", "yield"):
            return client.release_control()
        if verb == "jog":
            steps = int(args[2]) if len(args) > 2 else None
            return client.jog(args[0], int(args[1]), steps)
        if verb == "mode":
            return client.mode(args[0] if args else None)
        if verb == "phase":
            return client.phase(args[0])
        if verb == "pick":
            return client.pick_start(args[0] if args else None)
        if verb == "estop":
            return client.estop()           # the e-stop key (watchers may use it too)
        if verb in ("abort", "release"):
            return client.send(verb)
        if verb == "sleep":
            time.sleep(float(args[0]))
            return None
        if verb == "wait" and args and args[0] == "phase":
            wait_phase(client, args[1], float(args[2]) if len(args) > 2 else 30.0)
            return None
        if verb == "wait" and args and args[0] == "still":
            wait_still(client, float(args[1]) if len(args) > 1 else 30.0,
                       float(args[2]) if len(args) > 2 else 0.2)
            return None
    except (IndexError, ValueError) as exc:
        raise ScriptError(f"bad arguments in {line.strip()!r}: {exc}") from None
    raise ScriptError(f"unknown script verb {verb!r} in {line.strip()!r}")


def run_script(client: TeleopClient, lines: Iterable[str],
               out: Callable[[str], None] = lambda _s: None,
               stop_on_refusal: bool = False) -> ScriptResult:
    """Run lines in order, reporting each reply through ``out``."""
    result = ScriptResult()
    last: Reply | None = None
    for n, line in enumerate(lines, 1):
        words = shlex.split(line, comments=True)
        if words and words[0].lower() == "expect":
            want = words[1].lower() if len(words) > 1 else "ok"
            if last is None or last.ok != (want == "ok"):
                raise ScriptError(f"line {n}: expected {want}, got "
                                  f"{'nothing' if last is None else last.code}")
            continue
        if words and words[0].lower() == "status":
            out(json.dumps(client.query("status"), sort_keys=True))
            continue
        reply = execute(client, line)
        if reply is None:
            continue
        last = reply
        result.sent += 1
        if reply.ok:
            result.acked += 1
        else:
            result.refused += 1
        out(f"{n}: {line.strip()} -> {reply.code}{': ' + reply.reason if reply.reason else ''}")
        if stop_on_refusal and not reply.ok:
            raise ScriptError(f"line {n}: refused: {reply.code}: {reply.reason}")
    return result
