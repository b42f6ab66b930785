"""Harness for the teleoperated pick over zenoh from a separate process.

``run_teleop_pick`` runs ``tiltd teleop --script`` in its own process against a daemon that
serves ``tiltd/<robot>/`` (the real one: ``tiltd run`` with the simulator and the pick
controller; or the fake one in the tests) and returns the command count as the paper's
table reports it (one command per key press: the acknowledged jogs, mode switches, phase
commands), parsed from the client's own summary line.
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
SCRIPTS = Path(__file__).resolve().parent / "scripts"


@dataclass(frozen=True)
class PickRun:
    returncode: int
    sent: int
    acked: int
    refused: int
    stdout: str
    stderr: str


def _pythonpath() -> str:
    """This checkout first, then whatever the caller's PYTHONPATH held."""
    rest = os.environ.get("PYTHONPATH", "")
    return str(REPO) + (os.pathsep + rest if rest else "")


def run_teleop_pick(endpoint: str, script: Path, robot: str = "palm",
                    timeout_s: float = 120.0, wait_s: float = 5.0) -> PickRun:
    proc = subprocess.run(
        [sys.executable, "-m", "tiltd", "teleop", "--connect", endpoint, "--robot", robot,
         "--script", str(script), "--wait", str(wait_s)],
        cwd=REPO, capture_output=True, text=True, timeout=timeout_s, check=False,
        env={**os.environ, "PYTHONPATH": _pythonpath()})
    m = re.search(r"commands: (\d+) sent, (\d+) acked, (\d+) refused", proc.stdout)
    sent, acked, refused = (int(g) for g in m.groups()) if m else (0, 0, 0)
    return PickRun(proc.returncode, sent, acked, refused, proc.stdout, proc.stderr)


def start_daemon(endpoint: str, *extra: str) -> subprocess.Popen[str]:
    """``tiltd run`` on the simulator in lockstep, serving teleop on ``endpoint``."""
    return subprocess.Popen(
        [sys.executable, "-m", "tiltd", "run", "--lockstep", "--duration", "600",
         "--set", f'zenoh.listen=["{endpoint}"]', "--set", "record.enabled=false", *extra],
        cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        env={**{k: v for k, v in os.environ.items() if k != "TILTD_CONFIG"},
             "PYTHONPATH": _pythonpath()})


@dataclass(frozen=True)
class LoggedPick:
    """What a daemon's MCAP log says about one pick (ground truth from ``/sim/truth``)."""

    phases: list[str]            # phase changes in order (/tiltd/events "phase")
    max_theta_rad: float         # the object's largest true tilt
    lifted: bool                 # in hold: off table and wall, on the palm, COM above 6 cm
    replay_ok: bool              # tiltd replay --check: the controller replays bit for bit
    replay_detail: str
    theta_at_rad: dict[str, float]   # true tilt when each phase first began
    hold_truth: dict[str, object]    # the last ground truth in hold ({} if never held)


def read_pick_log(path: Path) -> LoggedPick:
    from tiltd import names
    from tiltd.record.reader import read_log
    from tiltd.record.replay import check_log

    log = read_log(path, [names.TOPIC_TRUTH, names.TOPIC_EVENTS])
    events = [m.message for m in log.topic(names.TOPIC_EVENTS)]
    phases = [e["phase"] for e in events if e.get("kind") == "phase"]
    stop_ns = min([e["t_ns"] for e in events if e.get("kind") == "stopping"] or [2**62])
    hold_ns = min([e["t_ns"] for e in events if e.get("kind") == "phase"
                   and e.get("phase") == "hold"] or [2**62])
    truth = [m.message for m in log.topic(names.TOPIC_TRUTH)]
    in_hold = [t for t in truth if hold_ns <= t["t_ns"] < stop_ns]
    last = in_hold[-1] if in_hold else None
    lifted = bool(last is not None and last["force_a_n"] == 0.0 and last["force_b_n"] == 0.0
                  and last["on_palm"] and last["object_com_m"][1] > 0.06)
    theta_at: dict[str, float] = {}
    for e in events:
        if e.get("kind") == "phase" and e["phase"] not in theta_at:
            before = [t for t in truth if t["t_ns"] <= e["t_ns"]]
            if before:
                theta_at[e["phase"]] = float(before[-1]["theta_rad"])
    check = check_log(str(path))
    detail = (f"{check.ticks_checked} ticks checked" if check.ok else
              "; ".join(d.describe() for d in check.divergences) or "nothing checked")
    return LoggedPick(phases, max(t["theta_rad"] for t in truth), lifted, check.ok, detail,
                      theta_at, dict(last) if last is not None else {})
