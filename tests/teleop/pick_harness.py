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


def run_teleop_pick(endpoint: str, script: Path, robot: str = "palm",
                    timeout_s: float = 120.0, wait_s: float = 5.0) -> PickRun:
    proc = subprocess.run(
        [sys.executable, "-m", "tiltd", "teleop", "--connect", endpoint, "--robot", robot,
         "--script", str(script), "--wait", str(wait_s)],
        cwd=REPO, capture_output=True, text=True, timeout=timeout_s, check=False,
        env={**os.environ, "PYTHONPATH": str(REPO)})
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
             "PYTHONPATH": str(REPO)})
