"""Stand-ins for teleop tests: a small fake daemon that applies jogs to a fake state and clamps
them; motors that stay still and a phase controller for runs of a real ``Daemon``."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

from tiltd.motor.codec.types import MotorCommand
from tiltd.teleop.schemas import Command, Reply

Q1_LIMITS_RAD = (-1.0, 1.0)
Q2_LIMITS_RAD = (-1.5, 1.5)
TAU2_LIMITS_NM = (-0.3, 0.3)
PHASES = ("approach", "tilt", "tuck", "lift")


@dataclass
class FakeDaemon:
    q1_rad: float = 0.0
    q2_rad: float = 0.0
    tau2_nm: float = 0.0
    mode: str = "pos_t"
    phase: str = "idle"
    estopped: bool = False
    holding: bool = False
    stopped: bool = False
    commands: list[Command] = field(default_factory=list)
    protective: list[str] = field(default_factory=list)
    controlled: list[str] = field(default_factory=list)

    def on_command(self, cmd: Command) -> Reply:
        self.commands.append(cmd)
        if cmd.op == "estop":
            self.estopped = True
            return Reply.ack({"estopped": True})
        if self.estopped:
            return Reply.refuse("emergency stop latched")
        self.holding = False
        if cmd.op == "jog":
            if cmd.axis == "m1_pos":
                self.q1_rad = _clamp(self.q1_rad + cmd.delta, Q1_LIMITS_RAD)
            elif cmd.axis == "m2_torque":
                if self.mode != "pos_t":
                    return Reply.refuse("m2_torque jog needs pos_t mode")
                self.tau2_nm = _clamp(self.tau2_nm + cmd.delta, TAU2_LIMITS_NM)
            else:
                if self.mode != "pos_pos":
                    return Reply.refuse("m2_pos jog needs pos_pos mode")
                self.q2_rad = _clamp(self.q2_rad + cmd.delta, Q2_LIMITS_RAD)
            return Reply.ack(self.state())
        if cmd.op == "mode":
            self.mode = cmd.mode or ("pos_pos" if self.mode == "pos_t" else "pos_t")
            return Reply.ack({"mode": self.mode})
        if cmd.op == "phase":
            if cmd.phase not in PHASES:
                return Reply.refuse(f"unknown phase {cmd.phase}")
            self.phase = cmd.phase
        elif cmd.op == "pick_start":
            self.phase = "approach"
        elif cmd.op in ("abort", "release"):
            self.phase = "idle"
        return Reply.ack({"phase": self.phase})

    def protective_stop(self, reason: str) -> None:
        self.holding = True
        self.protective.append(reason)

    def controlled_stop(self, reason: str) -> None:
        self.stopped = True
        self.controlled.append(reason)

    def state(self) -> dict[str, float | str]:
        return {"q1_rad": self.q1_rad, "q2_rad": self.q2_rad, "tau2_nm": self.tau2_nm,
                "mode": self.mode, "phase": self.phase}


def _clamp(x: float, lim: tuple[float, float]) -> float:
    return min(max(x, lim[0]), lim[1])


@dataclass(frozen=True, slots=True)
class State:
    motor_id: int
    q_rad: float
    dq_rad_s: float
    tau_nm: float
    t_ns: int


class StillBus:
    """Motors that stay where they are and report the commanded torque."""

    async def start(self) -> None: ...

    async def stop(self) -> None: ...

    async def exchange(self, commands: Mapping[int, MotorCommand],
                       deadline_ns: int) -> dict[int, State]:
        return {i: State(i, 0.1 * i, 0.0, c.t_ff_nm, deadline_ns) for i, c in commands.items()}


@dataclass(frozen=True, slots=True)
class Out:
    commands: dict[int, MotorCommand]
    phase: str
    events: tuple[Any, ...] = ()


@dataclass(frozen=True, slots=True)
class Ev:
    kind: str
    reason: str


class PhaseController:
    """A stand-in for the pick controller: reads commands by their text form, refuses what it
    does not know."""

    def __init__(self) -> None:
        self.seen: list[str] = []

    def make_inputs(self, t_ns: int, motors: Any, command: Any) -> Any:
        text = None if command is None else str(command)
        return type("In", (), {"t_ns": t_ns, "motors": motors, "command": text})()

    def initial_state(self, inputs: Any) -> str:
        return "idle"

    def step(self, state: str, inputs: Any) -> tuple[str, Out]:
        cmd, events = inputs.command, ()
        if cmd is not None:
            self.seen.append(cmd)
            if cmd == "pick":
                state = "slam"
            elif cmd == "estop":
                state = "estop"
            elif not cmd.startswith("jog:"):
                events = (Ev("refused", f"{cmd} not allowed now"),)
        return state, Out({1: MotorCommand(), 2: MotorCommand()}, state, events)
