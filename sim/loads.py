"""What the emulated motors drive: the ``Load`` protocol and ``InertiaLoad``.

The firmware hands each motor's output-shaft torque to ``Load.step``; the load integrates the
dynamics, including the rotor's reflected inertia and the gear friction, which it takes from
the profile's :class:`~tiltd.motor.profiles.MotorMechanics`. ``tiltd_sim.plant.PalmPlant`` (MuJoCo:
armature, damping, frictionloss) implements the same protocol for the palm and object.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Protocol, runtime_checkable

from tiltd.motor.profiles import MotorMechanics
from tiltd_sim.motor_model import step_joint, total_inertia_kg_m2


@runtime_checkable
class Load(Protocol):
    """A mechanical load on one or more motor output shafts."""

    motor_ids: tuple[int, ...]

    def step(self, tau_nm: Mapping[int, float], dt_s: float) -> None:
        """Advance by ``dt_s`` with ``tau_nm[motor_id]`` applied at each output shaft."""
        ...

    def joint_state(self, motor_id: int) -> tuple[float, float]:
        """(q_rad, dq_rad_s) of a motor's output shaft."""
        ...


class InertiaLoad:
    """Independent plain inertias, one per motor, with the motors' own rotor and friction."""

    def __init__(self, mechanics: Mapping[int, MotorMechanics],
                 load_inertia_kg_m2: float | Mapping[int, float] = 0.0,
                 q0_rad: Mapping[int, float] | None = None) -> None:
        self.motor_ids = tuple(sorted(mechanics))
        self._mech = dict(mechanics)
        j = load_inertia_kg_m2
        self._inertia = {m: total_inertia_kg_m2(
            self._mech[m], j if isinstance(j, (int, float)) else j.get(m, 0.0))
            for m in self.motor_ids}
        self._q = {m: (q0_rad or {}).get(m, 0.0) for m in self.motor_ids}
        self._dq = dict.fromkeys(self.motor_ids, 0.0)

    def step(self, tau_nm: Mapping[int, float], dt_s: float) -> None:
        for m in self.motor_ids:
            self._q[m], self._dq[m] = step_joint(self._q[m], self._dq[m], tau_nm.get(m, 0.0),
                                                 self._inertia[m], self._mech[m], dt_s)

    def joint_state(self, motor_id: int) -> tuple[float, float]:
        return self._q[motor_id], self._dq[motor_id]

    def inertia_kg_m2(self, motor_id: int) -> float:
        """Total inertia at the output shaft (load + reflected rotor)."""
        return self._inertia[motor_id]
