"""The tiltd error tree. Library code raises these; only the CLI decides exit codes."""

from __future__ import annotations


class TiltdError(Exception):
    """Base of every error tiltd raises on purpose."""


class ConfigError(TiltdError):
    """A configuration, profile, robot description or catalogue file is invalid.

    The message names the file, the key and what was expected.
    """

    def __init__(self, source: str, key: str, reason: str) -> None:
        self.source = source
        self.key = key
        self.reason = reason
        super().__init__(f"{source}: {key}: {reason}")


class ProfileError(ConfigError):
    """A firmware profile is invalid."""


class CodecError(TiltdError):
    """A CAN frame could not be encoded or decoded (wrong length, unknown id, bad value)."""


class BusError(TiltdError):
    """The CAN bus failed (bus off, send failure, interface missing)."""


class MotorFault(TiltdError):
    """A motor stopped answering, reported an error code, or left its limits.

    ``motor`` (the motor id, 0 when not one motor's) and ``reason`` (a short word:
    ``missed``, ``error_code``, ``thermal``, ``command``, ...) say which and why, ``t_ns``
    when. ``healthy``: the motors the bus still commands after it disabled the faulted one
    (the loop ramps them down; empty: nothing is left to command)."""

    def __init__(self, message: str, *, motor: int = 0, reason: str = "",
                 t_ns: int | None = None, healthy: tuple[int, ...] = ()) -> None:
        super().__init__(message)
        self.motor = motor
        self.reason = reason
        self.t_ns = t_ns          # clock time the fault was found, when known
        self.healthy = healthy


class ControlError(TiltdError):
    """The controller refused a command or detected an unsafe state."""


class PlanningError(TiltdError):
    """The planner found no feasible answer for the question asked."""


class TeleopError(TiltdError):
    """A teleop message was refused (malformed, unknown, unauthorised, out of order)."""


class RecordError(TiltdError):
    """An MCAP log could not be written, read or recovered."""
