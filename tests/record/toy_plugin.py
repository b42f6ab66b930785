"""A stand-in control plug-in for the replay-factory tests: installs the toy controller with
``kp = control.hold_kp / 10`` (so a config change shows in replay)."""

from __future__ import annotations

from typing import Any

from tests.record.toy import ToyController


def attach(daemon: Any) -> None:
    daemon.controller = ToyController(kp=daemon.cfg.control.hold_kp / 10.0)
