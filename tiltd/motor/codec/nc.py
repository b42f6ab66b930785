"""Haitai NC torque protocol: start / stop frames and a torque command with a duration.

Torque only: the firmware has no impedance law, so the motor layer computes
``kp*(p - q) + kd*(v - dq) + t_ff`` on the host and sends the result here as a torque.
"""

from __future__ import annotations

import math

from tiltd.errors import CodecError
from tiltd.motor.codec.layout import MotorCodec
from tiltd.motor.codec.types import Frame, MotorCommand


class NcCodec(MotorCodec):
    """Codec for ``family = "nc"`` profiles."""

    def encode_command(self, motor_id: int, cmd: MotorCommand) -> Frame:
        """A torque command from a pure-torque MotorCommand (kp = kd = 0)."""
        if cmd.kp != 0.0 or cmd.kd != 0.0:
            raise CodecError(f"{self.profile.name} is torque-only: compute kp/kd on the host")
        return self.encode_torque(motor_id, cmd.t_ff_nm)

    def encode_torque(self, motor_id: int, tau_nm: float, duration_s: float | None = None
                      ) -> Frame:
        """The torque frame, clamped to the firmware's torque limit, with its duration."""
        cid = self._command_id(motor_id)
        lim = self.profile.torque_limit_nm
        if isinstance(tau_nm, (int, float)) and math.isfinite(tau_nm):  # pack() rejects others
            tau_nm = min(max(tau_nm, -lim), lim)
        d = self.profile.command_duration_s if duration_s is None else duration_s
        data = self._cmd.pack({"t_ff_nm": tau_nm, "duration_s": d})
        return Frame(cid, data)
