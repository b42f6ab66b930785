"""What the daemon takes from a teleop command: the controller's typed command
(:func:`controller_command`), and plain data for the documents the service replies with
(:func:`plain`). Used by the in-process service (:mod:`tiltd.teleop.service`) and the service
process (:mod:`tiltd.teleop.process`)."""

from __future__ import annotations

import dataclasses
from typing import Any

from tiltd.control.types import OperatorCommand
from tiltd.teleop.schemas import Command


def controller_command(cmd: Command) -> OperatorCommand:
    """The typed command the controller's step reads for one teleop command.

    ``pick_start`` -> ``pick``; ``abort``/``estop``/``release`` as is; ``phase NAME`` -> NAME
    (``reset``, or a phase the controller accepts by hand); ``jog`` -> ``jog`` with the axis
    and the delta (rad or N m, already scaled by the configured step); ``mode`` -> ``mode``.
    """
    if cmd.op == "pick_start":
        return OperatorCommand("pick")
    if cmd.op == "phase":
        return OperatorCommand(str(cmd.phase))
    if cmd.op == "jog":
        return OperatorCommand("jog", axis=str(cmd.axis), delta=float(cmd.delta))
    if cmd.op == "mode":
        return OperatorCommand("mode", mode=cmd.mode or "toggle")
    return OperatorCommand(cmd.op)


def plain(x: Any) -> Any:
    """``x`` as JSON-able data: dataclasses and mappings as dicts, sequences as lists, other
    objects as their ``str``."""
    if dataclasses.is_dataclass(x) and not isinstance(x, type):
        return {f.name: plain(getattr(x, f.name)) for f in dataclasses.fields(x)}
    if isinstance(x, dict):
        return {str(k): plain(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [plain(v) for v in x]
    return x if isinstance(x, (str, int, float, bool)) or x is None else str(x)
