"""The ``[teleop]`` settings the teleop server reads (same field names as the daemon's
``TeleopSection``): telemetry rate, deadman times, control expiry, rate limit, jog steps."""

from __future__ import annotations

from dataclasses import dataclass, fields
from typing import Any


@dataclass(frozen=True, slots=True)
class TeleopSettings:
    """The ``[teleop]`` config section's fields (same names as ``TeleopSection``)."""

    telemetry_hz: float = 100.0
    deadman_s: float = 0.5
    deadman_stop_s: float = 2.0
    control_expiry_s: float = 300.0
    rate_limit_hz: float = 100.0
    jog_m1_rad: float = 0.04
    jog_m2_torque_nm: float = 0.1
    jog_m2_rad: float = 0.04

    @staticmethod
    def from_section(section: Any) -> TeleopSettings:
        """Read the fields present on any object (the daemon's ``TeleopSection``)."""
        kw = {f.name: float(getattr(section, f.name)) for f in fields(TeleopSettings)
              if hasattr(section, f.name)}
        return TeleopSettings(**kw)
