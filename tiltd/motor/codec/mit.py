"""MIT impedance protocol: one frame carries (p, v, kp, kd, t_ff); layout from the profile."""

from __future__ import annotations

from tiltd.motor.codec.layout import MotorCodec
from tiltd.motor.codec.types import Frame, MotorCommand

class MitCodec(MotorCodec):
    """Codec for ``family = "mit"`` profiles."""

    _last: Frame | None = None      # the last command frame (immutable: given out again)

    def encode_command(self, motor_id: int, cmd: MotorCommand) -> Frame:
        """The impedance command frame; values are clamped to the profile's ranges. A frame
        with the last one's id and bytes is the last one's object (frames are immutable)."""
        cid = self._command_id(motor_id)
        ci = self._cmd_index
        if ci is not None:
            xs = (cmd.p_rad, cmd.v_rad_s, cmd.kp, cmd.kd, cmd.t_ff_nm)
            data = self._cmd.pack_seq(xs if self._cmd_identity else tuple([xs[i] for i in ci]))
        else:
            data = self._cmd.pack({"p_rad": cmd.p_rad, "v_rad_s": cmd.v_rad_s, "kp": cmd.kp,
                                   "kd": cmd.kd, "t_ff_nm": cmd.t_ff_nm})
        last = self._last
        if last is not None and last.data == data and last.arbitration_id == cid:
            return last
        frame = self._last = Frame(cid, data)
        return frame
