"""Plain records the codec produces and consumes: commands, frames, decoded replies.

All quantities are at the motor's output shaft, SI units. Pure data: no I/O, no python-can.
"""

from __future__ import annotations

from dataclasses import dataclass

from tiltd.errors import CodecError


# The records below are frozen slotted dataclasses built on every tick. Their __init__ is
# written out to store each field through its slot descriptor (what the generated frozen
# __init__ does through object.__setattr__, at about twice the cost); the same fields,
# defaults, equality, hash, repr and immutability.


@dataclass(frozen=True, slots=True, init=False)
class MotorCommand:
    """MIT impedance command, output-shaft units: tau = kp*(p - q) + kd*(v - dq) + t_ff."""

    p_rad: float = 0.0
    v_rad_s: float = 0.0
    kp: float = 0.0
    kd: float = 0.0
    t_ff_nm: float = 0.0

    def __init__(self, p_rad: float = 0.0, v_rad_s: float = 0.0, kp: float = 0.0,
                 kd: float = 0.0, t_ff_nm: float = 0.0) -> None:
        _cmd_set[0](self, p_rad)
        _cmd_set[1](self, v_rad_s)
        _cmd_set[2](self, kp)
        _cmd_set[3](self, kd)
        _cmd_set[4](self, t_ff_nm)

    def to_dict(self) -> dict[str, float]:
        return {"p_rad": self.p_rad, "v_rad_s": self.v_rad_s, "kp": self.kp, "kd": self.kd,
                "t_ff_nm": self.t_ff_nm}


_cmd_set = tuple(MotorCommand.__dict__[n].__set__
                 for n in ("p_rad", "v_rad_s", "kp", "kd", "t_ff_nm"))


@dataclass(frozen=True, slots=True, init=False)
class Frame:
    """One classic CAN frame: arbitration id and 0 to 8 data bytes."""

    arbitration_id: int
    data: bytes

    def __init__(self, arbitration_id: int, data: bytes) -> None:
        _frame_set[0](self, arbitration_id)
        _frame_set[1](self, data)

    def cansend(self, extended: bool = False) -> str:
        """The frame in cansend form ``ID#HEX`` (3 hex digits for a standard id, 8 extended)."""
        width = 8 if extended else 3
        return f"{self.arbitration_id:0{width}X}#{self.data.hex().upper()}"

    @classmethod
    def parse(cls, text: str) -> Frame:
        """Parse cansend form ``ID#HEX``, or a line as ``candump`` prints it
        (``can0  001   [8]  7F FF ...`` or ``candump -L``'s ``(t) can0 001#7FFF...``).
        Raises CodecError on bad text."""
        tokens = text.split()
        hashed = [t for t in tokens if "#" in t]
        try:
            if hashed:
                ident, _, hexdata = hashed[-1].partition("#")
                if not ident:
                    raise ValueError("no id")
                return cls(int(ident, 16), bytes.fromhex(hexdata.replace(".", "")))
            brackets = [i for i, t in enumerate(tokens) if t.startswith("[") and t.endswith("]")]
            if brackets and brackets[0] >= 1:
                i = brackets[0]
                n = int(tokens[i][1:-1])
                data = bytes.fromhex("".join(tokens[i + 1:i + 1 + n]))
                if len(data) != n:
                    raise ValueError(f"[{n}] but {len(data)} bytes")
                return cls(int(tokens[i - 1], 16), data)
        except ValueError as exc:
            raise CodecError(f"expected ID#HEXDATA or a candump line, got {text!r}: {exc}"
                             ) from exc
        raise CodecError(f"expected ID#HEXDATA or a candump line, got {text!r}")


_frame_set = tuple(Frame.__dict__[n].__set__ for n in ("arbitration_id", "data"))


@dataclass(frozen=True, slots=True, init=False)
class MotorReply:
    """A decoded status reply. ``p_rad`` is as reported (wrapped at the profile's range);
    the motor layer unwraps it. Fields a profile does not report are None."""

    motor_id: int
    p_rad: float
    v_rad_s: float
    tau_nm: float
    temperature_c: float | None = None
    error_code: int | None = None
    voltage_v: float | None = None
    opcode: int | None = None

    def __init__(self, motor_id: int, p_rad: float, v_rad_s: float, tau_nm: float,
                 temperature_c: float | None = None, error_code: int | None = None,
                 voltage_v: float | None = None, opcode: int | None = None) -> None:
        s = _reply_set
        s[0](self, motor_id)
        s[1](self, p_rad)
        s[2](self, v_rad_s)
        s[3](self, tau_nm)
        s[4](self, temperature_c)
        s[5](self, error_code)
        s[6](self, voltage_v)
        s[7](self, opcode)

    def to_dict(self) -> dict[str, float | int | None]:
        return {"motor_id": self.motor_id, "p_rad": self.p_rad, "v_rad_s": self.v_rad_s,
                "tau_nm": self.tau_nm, "temperature_c": self.temperature_c,
                "error_code": self.error_code, "voltage_v": self.voltage_v,
                "opcode": self.opcode}


_reply_set = tuple(MotorReply.__dict__[n].__set__ for n in (
    "motor_id", "p_rad", "v_rad_s", "tau_nm", "temperature_c", "error_code", "voltage_v",
    "opcode"))


@dataclass(frozen=True, slots=True)
class FirmwareCommand:
    """A command frame as the firmware sees it (the simulator decodes these).

    ``kind`` is ``"command"`` (impedance or torque) or a special frame name: ``"enter"``,
    ``"exit"``, ``"zero"``. ``duration_s`` is set by torque protocols that carry one.
    """

    motor_id: int
    kind: str
    command: MotorCommand | None = None
    duration_s: float | None = None
    opcode: int | None = None
