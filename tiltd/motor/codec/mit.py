"""MIT impedance protocol: one frame carries (p, v, kp, kd, t_ff); layout from the profile."""

from __future__ import annotations

from tiltd.motor.codec.layout import MotorCodec
from tiltd.motor.codec.types import Frame, MotorCommand


class MitCodec(MotorCodec):
    """Codec for ``family = "mit"`` profiles."""

    def encode_command(self, motor_id: int, cmd: MotorCommand) -> Frame:
        """The impedance command frame; values are clamped to the profile's ranges."""
        self._check_id(motor_id)
        values = {"p_rad": cmd.p_rad, "v_rad_s": cmd.v_rad_s, "kp": cmd.kp, "kd": cmd.kd,
                  "t_ff_nm": cmd.t_ff_nm}
        data = self._cmd.pack(values)
        return Frame(self.profile.ids.command_id(motor_id), data)
