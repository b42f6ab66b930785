"""The controller seam of the loop, the hold controller, and the stop ramp.

The loop drives any object with this shape (the pick's phase controller implements it):

``make_inputs(t_ns, motors, command) -> Inputs``   pack one tick's inputs (motor states by id,
                                                    the pending operator command or None)
``initial_state(inputs) -> State``                 from the first tick's motor states
``step(state, inputs) -> (State, Outputs)``        pure: no I/O, no event loop, deterministic

``Outputs`` has ``commands: Mapping[int, MotorCommand]`` and ``phase: str``; everything else in
it is the controller's business (it goes to the sinks untouched). The hold controller here
holds every motor at the position it had on the first tick (MIT gains from
``control.hold_kp/hold_kd``): the daemon's controller until the phase machine lands, and the
loop's protective-stop behaviour.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, Protocol, TypeVar

from tiltd.motor.codec.types import MotorCommand

StateT = TypeVar("StateT")
InputsT = TypeVar("InputsT")
OutputsT_co = TypeVar("OutputsT_co", bound="ControllerOutputsLike", covariant=True)


class ControllerOutputsLike(Protocol):
    @property
    def commands(self) -> Mapping[int, MotorCommand]: ...

    @property
    def phase(self) -> str: ...


class Controller(Protocol[StateT, InputsT, OutputsT_co]):
    def make_inputs(self, t_ns: int, motors: Mapping[int, Any], command: Any | None) -> InputsT:
        ...

    def initial_state(self, inputs: InputsT) -> StateT: ...

    def step(self, state: StateT, inputs: InputsT) -> tuple[StateT, OutputsT_co]: ...


@dataclass(frozen=True, slots=True)
class HoldInputs:
    t_ns: int
    motors: Mapping[int, Any]          # motor id -> MotorState (needs .q_rad)
    command: Any | None = None


@dataclass(frozen=True, slots=True)
class HoldState:
    q_hold_rad: tuple[tuple[int, float], ...]   # (motor id, held position), sorted by id

    def to_dict(self) -> dict[str, Any]:
        return {"q_hold_rad": {str(i): q for i, q in self.q_hold_rad}}


@dataclass(frozen=True, slots=True)
class HoldOutputs:
    commands: Mapping[int, MotorCommand]
    phase: str = "hold"

    def to_dict(self) -> dict[str, Any]:
        return {"phase": self.phase,
                "commands": {str(i): c.to_dict() for i, c in self.commands.items()}}


class HoldController:
    """Hold each motor where it was on the first tick: p = q0, v = 0, kp, kd, t_ff = 0."""

    def __init__(self, kp: float, kd: float) -> None:
        self.kp = kp
        self.kd = kd

    def make_inputs(self, t_ns: int, motors: Mapping[int, Any],
                    command: Any | None) -> HoldInputs:
        return HoldInputs(t_ns, motors, command)

    def initial_state(self, inputs: HoldInputs) -> HoldState:
        return hold_state_from(inputs.motors)

    def step(self, state: HoldState, inputs: HoldInputs) -> tuple[HoldState, HoldOutputs]:
        return state, HoldOutputs(hold_commands(state, self.kp, self.kd))


def hold_state_from(motors: Mapping[int, Any]) -> HoldState:
    return HoldState(tuple(sorted((int(i), float(s.q_rad)) for i, s in motors.items())))


def hold_commands(state: HoldState, kp: float, kd: float) -> dict[int, MotorCommand]:
    return {i: MotorCommand(p_rad=q, v_rad_s=0.0, kp=kp, kd=kd) for i, q in state.q_hold_rad}


def ramp_commands(last: Mapping[int, MotorCommand], fraction_left: float,
                  kd_rest: float) -> dict[int, MotorCommand]:
    """The controlled-stop command: stiffness and feed-forward torque scaled by
    ``fraction_left`` (1 -> 0 over the ramp), target velocity zero, damping kept at no less
    than ``kd_rest * fraction_left`` so the motors come to rest while the torque fades."""
    f = min(1.0, max(0.0, fraction_left))
    return {
        i: MotorCommand(p_rad=c.p_rad, v_rad_s=0.0, kp=c.kp * f,
                        kd=max(c.kd, kd_rest) * f, t_ff_nm=c.t_ff_nm * f)
        for i, c in last.items()
    }


ZERO_COMMAND = MotorCommand()
