"""Plain records of the pick controller: its state, inputs and outputs.

All frozen dataclasses with ``to_dict()`` / ``from_dict()`` (JSON-safe) so a log can replay the
controller bit for bit. Motor quantities are output-shaft, SI units; time is integer ns.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field
from typing import Any

from tiltd.motor.codec.types import MotorCommand

PHASES = ("idle", "slam", "tilt", "tuck", "lift", "hold", "release", "stopping", "stopped",
          "estop")
COMMANDS = ("pick", "abort", "estop", "release", "reset")


@dataclass(frozen=True, slots=True)
class MotorSample:
    """What the controller may know of one motor: its encoder side."""

    q_rad: float
    dq_rad_s: float
    tau_nm: float

    def to_dict(self) -> dict[str, float]:
        return {"q_rad": self.q_rad, "dq_rad_s": self.dq_rad_s, "tau_nm": self.tau_nm}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> MotorSample:
        return cls(float(d["q_rad"]), float(d["dq_rad_s"]), float(d["tau_nm"]))


@dataclass(frozen=True, slots=True)
class OperatorCommand:
    """One operator command for the controller's step.

    ``name``: ``pick``, ``abort``, ``estop``, ``release``, ``reset``, a phase the controller
    accepts by hand, ``jog`` (``axis`` and ``delta`` in rad or N m) or ``mode`` (``mode``:
    ``pos_t``, ``pos_pos`` or ``toggle``).
    """

    name: str
    axis: str = ""
    delta: float = 0.0
    mode: str = ""

    def __str__(self) -> str:
        if self.name == "jog":
            return f"jog:{self.axis}:{self.delta:+.9g}"
        if self.name == "mode":
            return f"mode:{self.mode or 'toggle'}"
        return self.name

    def to_dict(self) -> dict[str, Any]:
        d: dict[str, Any] = {"name": self.name}
        if self.name == "jog":
            d.update(axis=self.axis, delta=self.delta)
        elif self.name == "mode":
            d["mode"] = self.mode
        return d

    @classmethod
    def from_dict(cls, d: Any) -> OperatorCommand:
        """From :meth:`to_dict`, or from the text form (``jog:<axis>:<delta>``, ``mode:<m>``,
        a name) that logs written before the typed command carry."""
        if isinstance(d, str):
            return cls.parse(d)
        return cls(str(d["name"]), str(d.get("axis", "")), float(d.get("delta", 0.0)),
                   str(d.get("mode", "")))

    @classmethod
    def parse(cls, text: str) -> OperatorCommand:
        """The command a text names; a malformed jog keeps ``delta`` NaN (the step refuses it)."""
        parts = text.strip().split(":")
        if parts[0] == "jog":
            try:
                delta = float(parts[2]) if len(parts) == 3 else math.nan
            except ValueError:
                delta = math.nan
            return cls("jog", parts[1] if len(parts) > 1 else "", delta)
        if parts[0] == "mode":
            return cls("mode", mode=parts[1] if len(parts) == 2 else "")
        return cls(text.strip().lower())


@dataclass(frozen=True, slots=True)
class ControllerInputs:
    """One tick's inputs: time, motor samples by motor id, an optional operator command."""

    t_ns: int
    motors: dict[int, MotorSample]
    command: OperatorCommand | None = None

    def __post_init__(self) -> None:
        if isinstance(self.command, str):        # the text form (scripts, tests)
            object.__setattr__(self, "command", OperatorCommand.parse(self.command))

    def to_dict(self) -> dict[str, Any]:
        return {"t_ns": self.t_ns,
                "command": None if self.command is None else self.command.to_dict(),
                "motors": {str(k): v.to_dict() for k, v in self.motors.items()}}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> ControllerInputs:
        cmd = d.get("command")
        return cls(int(d["t_ns"]), {int(k): MotorSample.from_dict(v)
                                    for k, v in d["motors"].items()},
                   None if cmd is None else OperatorCommand.from_dict(cmd))


class _SampleSlots:
    """:class:`MotorSample`'s slots, writable: :func:`sample` fills one with plain attribute
    stores and then gives it the class (the same layout, so CPython allows the class change;
    the frozen class's ``__setattr__`` is never called)."""

    __slots__ = MotorSample.__slots__  # type: ignore[attr-defined]


class _InputSlots:
    """:class:`ControllerInputs`'s slots, writable (as :class:`_SampleSlots`)."""

    __slots__ = ControllerInputs.__slots__  # type: ignore[attr-defined]


_new = object.__new__


def sample(q_rad: float, dq_rad_s: float, tau_nm: float) -> MotorSample:
    """``MotorSample(q_rad, dq_rad_s, tau_nm)`` for the tick: the same frozen record, at
    about half the cost of its ``__init__`` (which stores each field through
    ``object.__setattr__``)."""
    m = _new(_SampleSlots)
    m.q_rad = q_rad
    m.dq_rad_s = dq_rad_s
    m.tau_nm = tau_nm
    m.__class__ = MotorSample
    return m


def inputs(t_ns: int, motors: dict[int, MotorSample], command: OperatorCommand | None
           ) -> ControllerInputs:
    """``ControllerInputs(t_ns, motors, command)`` for a typed command (or None), made as
    :func:`sample` makes a sample."""
    x = _new(_InputSlots)
    x.t_ns = t_ns
    x.motors = motors
    x.command = command
    x.__class__ = ControllerInputs
    return x


@dataclass(frozen=True, slots=True)
class ControllerState:
    """Everything the step carries from one tick to the next (plain data)."""

    phase: str = "idle"
    stage: str = ""                          # sub-step inside a phase
    t_phase_ns: int = 0                      # when the phase (or stage) began
    sigma: float = 0.0                       # path parameter and its time law
    sigma_v: float = 0.0
    sigma_a: float = 0.0
    q_hold: tuple[float, float] = (0.0, 0.0)   # (crank, palm) reference when holding
    q_from: tuple[float, float] = (0.0, 0.0)   # (crank, palm) start of a free move
    theta_est: float = 0.0
    delta_est: float = 0.0
    invalid_ticks: int = 0
    contact_ticks: int = 0
    tau_base: tuple[float, float] = (0.0, 0.0)
    stall_t_ns: int = 0
    stall_q: float = 0.0
    tilt_end: tuple[float, float, float] = (0.0, 0.0, 0.0)   # theta, q_crank, q_palm at EOT
    eot_t_ns: int = -1                       # when the end of tilt was detected
    eot_reason: str = ""
    contact0: tuple[float, float] = (0.0, 0.0)   # arc angle and delta at the slam contact
    ticks: int = 0
    max_tau: tuple[float, float] = (0.0, 0.0)   # (crank, palm) peak |tau| so far
    unloaded_ticks: int = 0                  # motion tilt: ticks the palm's push is low
    fc_low_ticks: int = 0                    # tilt: ticks the force-closure margin is low

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        for k, v in d.items():
            if isinstance(v, tuple):
                d[k] = list(v)
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> ControllerState:
        kw: dict[str, Any] = {}
        fields = cls.__dataclass_fields__  # type: ignore[attr-defined]
        for f in fields:
            # a field added since the record was written takes its default
            v = d[f] if f in d else fields[f].default
            kw[f] = tuple(v) if isinstance(v, list) else v
        return cls(**kw)


@dataclass(frozen=True, slots=True)
class Event:
    """A phase transition (or refusal) with its reason."""

    t_ns: int
    kind: str            # "transition", "refused", "fault", "margin" (the tilt's watch), "tracking"
    from_phase: str
    to_phase: str
    reason: str

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> Event:
        return cls(int(d["t_ns"]), d["kind"], d["from_phase"], d["to_phase"], d["reason"])


@dataclass(frozen=True, slots=True)
class ControllerOutputs:
    """One tick's outputs: commands by motor id, phase, live estimate, events."""

    commands: dict[int, MotorCommand]
    phase: str
    theta_rad: float
    delta_m: float
    estimate_valid: bool
    events: tuple[Event, ...] = field(default_factory=tuple)

    def to_dict(self) -> dict[str, Any]:
        return {"commands": {str(k): v.to_dict() for k, v in self.commands.items()},
                "phase": self.phase, "theta_rad": self.theta_rad, "delta_m": self.delta_m,
                "estimate_valid": self.estimate_valid,
                "events": [e.to_dict() for e in self.events]}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> ControllerOutputs:
        return cls({int(k): MotorCommand(**v) for k, v in d["commands"].items()}, d["phase"],
                   float(d["theta_rad"]), float(d["delta_m"]), bool(d["estimate_valid"]),
                   tuple(Event.from_dict(e) for e in d["events"]))
