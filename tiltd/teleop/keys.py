"""The operator's key scheme (the authors' teleop keys, plus phases and stops).

Arrows up/down: motor 1 position +/- one step (0.04 rad by default). ``w``/``s``: motor 2
torque -/+ one step (0.1 N m) in POS-T mode, or motor 2 position -/+ one step in POS-POS
mode. Space: switch mode. The rest is tiltd's: phases, pick, abort, release, e-stop, control.
Each key maps to one script line (``script.py``), so a key press is exactly one command.
"""

from __future__ import annotations

# The pick controller's phases (tiltd.control.phases): idle -> slam -> tilt -> tuck -> lift -> hold.
PHASE_KEYS = {"1": "slam", "2": "tilt", "3": "tuck", "4": "lift"}

KEY_HELP = (
    "up/down: motor 1 +/-   w/s: motor 2 -/+ (torque in pos_t, position in pos_pos)   "
    "space: mode   t: take control   y: yield control   p: pick   1-4: phase "
    "(slam, tilt, tuck, lift)   n: next phase   a: abort   r: release   e: E-STOP   "
    "x: reset after a stop   q: quit"
)

# Escape sequences of the arrow keys in a terminal.
ARROW_UP = "\x1b[A"
ARROW_DOWN = "\x1b[B"


def line_for_key(key: str, mode: str) -> str | None:
    """The script line one key press sends in the current mode ("pos_t" or "pos_pos")."""
    m2 = "m2_torque" if mode == "pos_t" else "m2_pos"
    fixed = {
        ARROW_UP: "jog m1_pos +1", ARROW_DOWN: "jog m1_pos -1",
        "w": f"jog {m2} -1", "s": f"jog {m2} +1", " ": "mode",
        "t": "take", "y": "release-control", "p": "pick", "n": "phase next",
        "a": "abort", "r": "release", "e": "estop", "E": "estop", "x": "phase reset",
    }
    if key in fixed:
        return fixed[key]
    if key in PHASE_KEYS:
        return f"phase {PHASE_KEYS[key]}"
    return None


def next_mode(mode: str, line: str, ok: bool, reported: object = None) -> str:
    """The client's idea of the jog mode after a command: the reply's word if it gave one,
    else a switch when an acknowledged ``mode`` line asked for one."""
    if reported in ("pos_t", "pos_pos"):
        return str(reported)
    words = line.split()
    if not ok or not words or words[0] != "mode":
        return mode
    if len(words) > 1 and words[1] in ("pos_t", "pos_pos"):
        return words[1]
    return "pos_pos" if mode == "pos_t" else "pos_t"
