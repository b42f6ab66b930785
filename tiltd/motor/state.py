"""Per-motor bookkeeping on the host: spec, state, multi-turn unwrap, joint/motor sign and
offset, the host-side MIT law for torque-only firmware, miss and error counting.

No I/O here: :mod:`tiltd.motor.bus` does the sending and waiting and feeds replies in.

Joint convention (per motor): ``q = direction * (q_motor - zero_offset_rad)``, so
``zero_offset_rad`` is the motor's (unwrapped) reading at joint zero. Commands map back:
``p_motor = direction * p + zero_offset_rad``, velocities and torques times ``direction``.
"""

from __future__ import annotations

from dataclasses import dataclass

from tiltd.errors import ConfigError
from tiltd.motor.codec import Frame, MotorCodec, MotorCommand, MotorReply, codec_for
from tiltd.motor.profiles import FirmwareProfile


@dataclass(frozen=True, slots=True)
class MotorSpec:
    """One motor on the bus, as the deployment config describes it."""

    motor_id: int
    profile: FirmwareProfile
    direction: int = 1
    zero_offset_rad: float = 0.0
    zero_on_start: bool = False

    def __post_init__(self) -> None:
        if self.direction not in (1, -1):
            raise ConfigError("motors", f"motors.{self.motor_id}.direction",
                              f"expected +1 or -1, got {self.direction!r}")


@dataclass(frozen=True, slots=True)
class MotorState:
    """The latest known state of one motor, joint units (see the module docstring)."""

    motor_id: int
    q_rad: float            # multi-turn, unwrapped
    dq_rad_s: float
    tau_nm: float
    temperature_c: float | None
    error_code: int | None
    t_ns: int               # clock time the reply was received
    missed: int             # consecutive missed replies

    def to_dict(self) -> dict[str, float | int | None]:
        return {"motor_id": self.motor_id, "q_rad": self.q_rad, "dq_rad_s": self.dq_rad_s,
                "tau_nm": self.tau_nm, "temperature_c": self.temperature_c,
                "error_code": self.error_code, "t_ns": self.t_ns, "missed": self.missed}

    @classmethod
    def from_dict(cls, d: dict[str, float | int | None]) -> MotorState:
        temp, err = d.get("temperature_c"), d.get("error_code")
        return cls(int(d["motor_id"] or 0), float(d["q_rad"] or 0.0),
                   float(d["dq_rad_s"] or 0.0), float(d["tau_nm"] or 0.0),
                   None if temp is None else float(temp), None if err is None else int(err),
                   int(d["t_ns"] or 0), int(d["missed"] or 0))


class MotorTracker:
    """Host-side state of one motor: builds its frames and folds its replies in."""

    def __init__(self, spec: MotorSpec) -> None:
        self.spec = spec
        self.motor_id = spec.motor_id
        self.codec: MotorCodec = codec_for(spec.profile)
        self.torque_only = spec.profile.family != "mit"
        lo, hi = spec.profile.range_of("p_rad")
        self._span = hi - lo if spec.profile.position_wrap else 0.0
        self._last_raw: float | None = None
        self._q_motor = 0.0     # unwrapped, motor frame
        self._dq_motor = 0.0
        self.host_zero_rad = 0.0  # extra offset when the firmware cannot zero itself
        self.state: MotorState | None = None
        self.missed = 0
        self.replies = 0
        self.missed_total = 0
        self.late = 0
        self.malformed = 0

    def reset_unwrap(self) -> None:
        """Forget the unwrap history (after the firmware re-zeroed)."""
        self._last_raw = None

    def command_frame(self, cmd: MotorCommand) -> Frame:
        """The frame for a joint-space command (NC: the MIT law computed here)."""
        d = self.spec.direction
        p_m = d * cmd.p_rad + self.spec.zero_offset_rad + self.host_zero_rad
        v_m, t_m = d * cmd.v_rad_s, d * cmd.t_ff_nm
        if not self.torque_only:
            return self.codec.encode_command(self.motor_id,
                                             MotorCommand(p_m, v_m, cmd.kp, cmd.kd, t_m))
        tau = t_m
        if self.state is not None:  # before the first reply there is no q: feed-forward only
            tau += cmd.kp * (p_m - self._q_motor) + cmd.kd * (v_m - self._dq_motor)
        return self.codec.encode_torque(self.motor_id, tau)

    def on_reply(self, reply: MotorReply, t_ns: int) -> MotorState:
        """Fold a decoded reply in; returns the new state (missed count reset)."""
        raw = reply.p_rad
        if self._last_raw is None:
            self._q_motor = raw
        else:
            delta = raw - self._last_raw
            if self._span:
                delta -= self._span * round(delta / self._span)
            self._q_motor += delta
        self._last_raw = raw
        self._dq_motor = reply.v_rad_s
        d = self.spec.direction
        self.missed = 0
        self.replies += 1
        self.state = MotorState(
            self.motor_id, d * (self._q_motor - self.spec.zero_offset_rad - self.host_zero_rad),
            d * reply.v_rad_s, d * reply.tau_nm, reply.temperature_c, reply.error_code, t_ns, 0)
        return self.state

    def on_miss(self) -> None:
        self.missed += 1
        self.missed_total += 1
        if self.state is not None:
            s = self.state
            self.state = MotorState(s.motor_id, s.q_rad, s.dq_rad_s, s.tau_nm, s.temperature_c,
                                    s.error_code, s.t_ns, self.missed)

    def zero_here(self) -> None:
        """Host-side zero (firmware without a zero frame): the current reading becomes 0."""
        self.host_zero_rad = self._q_motor - self.spec.zero_offset_rad
        if self.state is not None:
            s = self.state
            self.state = MotorState(s.motor_id, 0.0, s.dq_rad_s, s.tau_nm, s.temperature_c,
                                    s.error_code, s.t_ns, s.missed)

    def stats(self) -> dict[str, int]:
        return {"replies": self.replies, "missed": self.missed,
                "missed_total": self.missed_total, "late": self.late,
                "malformed": self.malformed}
