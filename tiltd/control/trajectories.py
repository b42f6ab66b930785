"""Ruckig time laws for the controller: jerk-limited motion along a path parameter or in joint
space. One Ruckig instance with its InputParameter/OutputParameter per law, made once and
reused every tick; the current kinematic state always comes from the caller (the controller
state), so each call is a pure function of its arguments and replay is exact.
"""

from __future__ import annotations

from ruckig import InputParameter, OutputParameter, Result, Ruckig


class TimeLaw:
    """Jerk-limited motion of ``dofs`` coordinates towards a target, one tick at a time."""

    def __init__(self, dofs: int, dt_s: float) -> None:
        self.dofs = dofs
        self._otg = Ruckig(dofs, dt_s)
        self._inp = InputParameter(dofs)
        self._out = OutputParameter(dofs)

    def step(self, pos: list[float], vel: list[float], acc: list[float], target: list[float],
             v_max: list[float], a_max: list[float], j_max: list[float]
             ) -> tuple[list[float], list[float], list[float], bool]:
        """(position, velocity, acceleration, finished) one tick later."""
        inp = self._inp
        inp.current_position = pos
        inp.current_velocity = vel
        inp.current_acceleration = acc
        inp.target_position = target
        inp.target_velocity = [0.0] * self.dofs
        inp.target_acceleration = [0.0] * self.dofs
        inp.max_velocity = v_max
        inp.max_acceleration = a_max
        inp.max_jerk = j_max
        # Ruckig keeps the last trajectory and only advances it when the input looks
        # unchanged; reset so every call computes from its arguments alone (bit-exact replay)
        self._otg.reset()
        res = self._otg.update(inp, self._out)
        if res not in (Result.Working, Result.Finished):
            # invalid input (e.g. a state outside the limits): hold where we are
            return list(pos), [0.0] * self.dofs, [0.0] * self.dofs, True
        out = self._out
        return (list(out.new_position), list(out.new_velocity), list(out.new_acceleration),
                res == Result.Finished)
