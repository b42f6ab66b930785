"""Per-motor bookkeeping on the host: spec, state, multi-turn unwrap, joint/motor sign and
offset, the host-side MIT law for torque-only firmware, miss and error counting, the
plausibility of every reply, the torque bound on every command and the host's thermal model.

No I/O here: :mod:`tiltd.motor.bus` does the sending and waiting and feeds replies in.

Plausible replies only (:meth:`MotorTracker.check_reply`): a decoded reply is checked
against the profile's ``[limits]`` and the last *trusted* reply, with ``dt`` the time since
that reply (an upper bound of the time between the two samples, which can be up to
``jitter_s``, the bus's reply timeout, shorter):

- ``speed``: ``|v| <= max_speed_rad_s``; ``torque``: ``|tau| <=`` the firmware's torque limit;
- ``position_step``: the unwrapped position change ``<= max_speed_rad_s * dt`` (+ two
  quantization steps of the reply's position field and one encoder count);
- the time of a trusted reply is when the frame it
  answers was sent, the earliest it can have been sampled (a reply waited for until a
  deadline is taken later than it was made);
- ``velocity_step``: the velocity change ``<= max_accel_rad_s2 * dt`` (+ two field steps);
- ``velocity_vs_position``: the position change agrees with the mean of the two velocities
  times the time between the samples, within two position steps, ``max_accel * dt**2 / 2``
  and what the sample-time uncertainty explains;
- ``torque_vs_command``: the reply's torque is the MIT law (clamped to the firmware limit) of
  one of the last two commands sent (a special frame counts as a zero command), at the
  reply's own position and
  velocity, within ``torque_tolerance_nm`` (+ 10 %) plus what the motion since the last
  trusted reply (position and velocity change, one period at the reply's speed) and the
  fields' quantization explain. Checked only once a command has been sent.

An implausible reply is not folded in: the bus counts it (per reason) and treats the motor as
not having answered, so the missed-reply fault rule applies to it.

The torque bound (:meth:`MotorTracker.command_frame`): every command, whatever built it, is
passed through :func:`tiltd.motor.mit.bound_command` from the last trusted state, so that
``|kp (p - q) + kd (v - dq) + t_ff| <= torque_bound_nm`` (per motor; default the profile's
rated torque), with ``|v| <= max_speed_rad_s`` and the gains within the profile's ranges.
The state is extrapolated to the middle of the period the command acts in
(``q + dq * (age + T/2)``); taken off the budget: kp times how far off that can be (half a
period's motion, the sample time's uncertainty, ``a * reach**2 / 2``, one step of the reply's
position field and one encoder count: the firmware's law uses its own encoder) and kd times
``a * reach`` plus one step of the reply's velocity field (``reach`` = the state's age, an
upper bound, + one period; ``a`` the
acceleration seen between the last two trusted replies, times ``1 + missed`` while replies
are missing, and ``max_accel_rad_s2`` once the state is older than three periods). When that
margin would be more than half the bound, kp and kd are scaled down until it is half: an
uncertain state gets a soft command, not a stiff one at a guessed position. The frame is then checked as the firmware
decodes it (truncation to the fields' steps) and tightened until the decoded command is within
the bound too. Before the first reply only a feed-forward torque within the bound is sent.

Joint convention (per motor): ``q = direction * (q_motor - zero_offset_rad)``, so
``zero_offset_rad`` is the motor's (unwrapped) reading at joint zero. Commands map back:
``p_motor = direction * p + zero_offset_rad``, velocities and torques times ``direction``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from tiltd.errors import CodecError, ConfigError
from tiltd.motor.codec import Frame, MotorCodec, MotorCommand, MotorReply, codec_for
from tiltd.motor.mit import bound_command, mit_torque
from tiltd.motor.profiles import FirmwareProfile

IMPLAUSIBLE_REASONS = ("speed", "torque", "position_step", "velocity_step",
                       "velocity_vs_position", "torque_vs_command")
_ZERO = MotorCommand()
WINDOW = 500                # exchanges in the miss-rate window
_WINDOW_MASK = (1 << WINDOW) - 1
FALSE_FAULT_P = 1e-7        # a run of misses this unlikely on the seen loss rate: a dead motor


@dataclass(frozen=True, slots=True)
class MotorSpec:
    """One motor on the bus, as the deployment config describes it."""

    motor_id: int
    profile: FirmwareProfile
    direction: int = 1
    zero_offset_rad: float = 0.0
    zero_on_start: bool = False
    torque_bound_nm: float = 0.0    # 0: the profile's rated torque

    def __post_init__(self) -> None:
        where = f"motors.{self.motor_id}"
        if self.direction not in (1, -1):
            raise ConfigError("motors", f"{where}.direction",
                              f"expected +1 or -1, got {self.direction!r}")
        if not math.isfinite(self.zero_offset_rad):
            raise ConfigError("motors", f"{where}.zero_offset_rad",
                              f"expected a finite number, got {self.zero_offset_rad!r}")
        lim = self.profile.torque_limit_nm
        if not (math.isfinite(self.torque_bound_nm) and 0.0 <= self.torque_bound_nm <= lim):
            raise ConfigError("motors", f"{where}.torque_bound_nm",
                              f"expected 0 (the rated torque) or up to the firmware's torque "
                              f"limit {lim:g} N m, got {self.torque_bound_nm!r}")

    @property
    def bound_nm(self) -> float:
        """The torque bound the host holds every command to."""
        return self.torque_bound_nm or self.profile.mechanics.rated_torque_nm


@dataclass(frozen=True, slots=True, init=False)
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

    def __init__(self, motor_id: int, q_rad: float, dq_rad_s: float, tau_nm: float,
                 temperature_c: float | None, error_code: int | None, t_ns: int,
                 missed: int) -> None:
        # built once per reply on the tick: each field stored through its slot descriptor
        # (the generated frozen __init__ goes through object.__setattr__, twice the cost)
        s = _state_set
        s[0](self, motor_id)
        s[1](self, q_rad)
        s[2](self, dq_rad_s)
        s[3](self, tau_nm)
        s[4](self, temperature_c)
        s[5](self, error_code)
        s[6](self, t_ns)
        s[7](self, missed)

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


_state_set = tuple(MotorState.__dict__[n].__set__ for n in (
    "motor_id", "q_rad", "dq_rad_s", "tau_nm", "temperature_c", "error_code", "t_ns", "missed"))


class ThermalGuard:
    """The host's I\u00b2t model of one motor (``[limits] i2t_*`` of its profile).

    Heating ``tau**2 - continuous**2`` (N m squared) integrates over time, never below zero,
    with ``tau`` the torque the command asks for within the robot's bound (before derating,
    so a demand that stays above the continuous torque ends in a stop, not in an endless
    derated fight). ``fraction`` is the integral over ``i2t_budget_nm2s``. From
    ``i2t_derate_fraction`` the bound falls linearly to the continuous torque at 1; at 1 the
    motor is over its budget (:attr:`tripped`): the bus raises a thermal MotorFault.
    """

    __slots__ = ("budget", "continuous", "derate_from", "fraction", "integral", "tripped")

    def __init__(self, continuous_nm: float, budget_nm2s: float, derate_fraction: float) -> None:
        self.continuous = continuous_nm
        self.budget = budget_nm2s
        self.derate_from = derate_fraction
        self.integral = 0.0
        self.fraction = 0.0
        self.tripped = False

    def add(self, tau_nm: float, dt_s: float) -> None:
        """Heat ``tau_nm`` for ``dt_s`` into the integral (and ``fraction``, ``tripped``)."""
        self.add_bound(tau_nm, dt_s, self.continuous)   # a bound at continuous: no derating

    def add_bound(self, tau_nm: float, dt_s: float, bound_nm: float) -> float:
        """:meth:`add`, then :meth:`bound` of ``bound_nm`` (the tick's path: one call)."""
        x = self.integral + (tau_nm * tau_nm - self.continuous * self.continuous) * dt_s
        self.integral = x = x if x > 0.0 else 0.0       # max(0.0, x)
        self.fraction = f = x / self.budget
        if f >= 1.0:
            self.tripped = True
        if f <= self.derate_from or bound_nm <= self.continuous:
            return bound_nm
        return self.bound(bound_nm)

    def bound(self, bound_nm: float) -> float:
        """The derated bound (``bound_nm`` until the derating starts)."""
        f = self.fraction
        if f <= self.derate_from or bound_nm <= self.continuous:
            return bound_nm
        x = min(1.0, (f - self.derate_from) / max(1e-9, 1.0 - self.derate_from))
        return bound_nm - x * (bound_nm - self.continuous)


class TorqueWatch:
    """Whether a motor applies the torque it is commanded (``[limits] torque_loss_*`` of its
    profile): the host's view of a firmware that switched its output off and cannot say so
    (the default profile's reply has no error field).

    Each reply whose kinematics are plausible gives ``e``, the MIT law's torque of the command
    in flight closest to the reply (at the reply's own position and velocity, clamped to the
    firmware limit), ``r``, the reply's torque, and ``s``, what the motion since the last
    trusted reply and the fields' quantization explain (``kp`` times the position's, ``kd``
    times the velocity's, two torque steps; no flat tolerance). The
    shortfall is ``|e| - sign(e) r - s``, within ``[0, |e|]``. Over an exponential window of
    time constant ``window_s`` (each reply weighing the time it stands for, at most one
    period): ``asked = sum |e| dt`` and ``short = sum shortfall dt``. The motor has lost its
    torque (:attr:`lost`) when the law asked for at least ``min_nm`` on average
    (``asked >= min_nm * window_s``), the motor gave less than ``fraction`` of it
    (``short > (1 - fraction) * asked``), and most replies say so: the share (by time) of the
    window's replies short by more than ``1 - fraction`` of their ``|e|`` (and by more than
    ``s``) is over ``1 - fraction`` too. One wrong reply (a corrupted velocity that makes
    ``e`` large) weighs one period, not the window.
    """

    __slots__ = ("_dt", "_k", "_t_ns", "asked", "fraction", "lost", "lost_asked_nm",
                 "lost_ratio", "min_impulse", "n_short", "n_weighed", "short", "window")

    def __init__(self, window_s: float, min_nm: float, fraction: float) -> None:
        self.window = window_s
        self.min_impulse = min_nm * window_s
        self.fraction = fraction
        self.asked = 0.0
        self.short = 0.0
        self.n_weighed = 0.0      # time of the replies in the window ...
        self.n_short = 0.0        # ... and of those short by more than 1 - fraction
        self.lost = False
        self.lost_asked_nm = 0.0    # when lost: the mean torque the law asked for ...
        self.lost_ratio = 0.0       # ... and the part of it the motor gave
        self._t_ns = -1
        self._dt = -1.0             # the last reply's dt and its decay exp(-dt / window)
        self._k = 1.0

    def add(self, expected_nm: float, reply_nm: float, slack_nm: float, t_ns: int,
            period_s: float) -> None:
        last, self._t_ns = self._t_ns, t_ns
        if last < 0 or t_ns <= last:
            return
        dt = (t_ns - last) * 1e-9
        if dt == self._dt:          # the same period as the last reply's: the same decay
            k = self._k
        else:
            k = self._k = math.exp(-dt / self.window)
            self._dt = dt
        w = dt if dt < period_s else period_s       # min(period_s, dt)
        if expected_nm >= 0.0:
            a, short = expected_nm, expected_nm - reply_nm - slack_nm
        else:
            a, short = -expected_nm, reply_nm - expected_nm - slack_nm
        if not short > 0.0:         # min(a, max(0.0, short))
            short = 0.0
        if not short < a:
            short = a
        self.asked = asked = self.asked * k + a * w
        self.short = short_sum = self.short * k + short * w
        self.n_weighed = n_weighed = self.n_weighed * k + w
        n_short = self.n_short * k
        off = 1.0 - self.fraction
        if a > slack_nm and short > off * a:
            n_short += w
        self.n_short = n_short
        if asked >= self.min_impulse and short_sum > off * asked \
                and n_short > off * n_weighed and not self.lost:
            self.lost = True
            self.lost_asked_nm = asked / self.window
            self.lost_ratio = 1.0 - short_sum / asked


class MotorTracker:
    """Host-side state of one motor: builds its frames and folds its replies in."""

    def __init__(self, spec: MotorSpec, jitter_s: float = 0.001) -> None:
        self.spec = spec
        self.motor_id = spec.motor_id
        prof = spec.profile
        self.codec: MotorCodec = codec_for(prof)
        self.torque_only = prof.family != "mit"
        lo, hi = prof.range_of("p_rad")
        self._span = hi - lo if prof.position_wrap else 0.0
        self._last_raw: float | None = None
        self._q_motor = 0.0     # unwrapped, motor frame
        self._dq_motor = 0.0
        self._t_trusted_ns = 0  # earliest time the last trusted reply can have been sampled
        self._t_frame_ns = -1   # when the last frame (command or special) went to the motor
        self._t_rx_ns = 0       # when the last trusted reply came
        self._a_obs = 0.0       # acceleration seen between the last two trusted replies
        self._q_c = 0.0         # the position the last bound was taken at ...
        self._margin = 0.0      # ... and the margin it left
        self._period_s = 0.001  # time between the last two commands (the exchange period)
        self.host_zero_rad = 0.0  # extra offset when the firmware cannot zero itself
        self._direction = spec.direction          # the spec's, read on every command
        self._zero_offset = spec.zero_offset_rad
        self.state: MotorState | None = None
        self.missed = 0
        self.torque_run = 0     # replies in a row refused as torque_vs_command only
        self.replies = 0
        self.missed_total = 0
        self.late = 0
        self.malformed = 0
        self.implausible = 0
        self._window = 0        # the last WINDOW exchanges, one bit each: 1 = missed
        self.window_missed = 0  # how many of them missed
        self.implausible_by = dict.fromkeys(IMPLAUSIBLE_REASONS, 0)
        self.bounded = 0        # commands the torque bound changed
        # plausibility windows (motor frame, SI)
        lim = prof.limits
        self.jitter_s = jitter_s
        self._v_max = lim.max_speed_rad_s
        self._a_max = lim.max_accel_rad_s2
        self._tau_tol = lim.torque_tolerance_nm
        self._tau_limit = prof.torque_limit_nm
        rp, rv, rt = (prof.reply.field(n) for n in ("p_rad", "v_rad_s", "tau_nm"))
        self._q_tol = 2.0 * (rp.step if rp else 0.0) + prof.mechanics.encoder_step_rad
        self._v_tol = 2.0 * (rv.step if rv else 0.0)
        # how far the reply's fields can be from what the firmware's law uses (its own encoder
        # and velocity): one step of each field, one encoder count
        self._q_res = (rp.step if rp else 0.0) + prof.mechanics.encoder_step_rad
        self._v_res = rv.step if rv else 0.0
        self._t_step = rt.step if rt else 0.0
        self._tau_reply_max = self._tau_limit + 2.0 * self._t_step
        # the torque bound and the command fields' windows
        self.bound_nm = spec.bound_nm
        cl = prof.command_layout
        if self.torque_only:
            self._kp_max = self._kd_max = math.inf
            self._p_step = self._v_step = self._c_t_step = 0.0
            self._kp_step = self._kd_step = 0.0
        else:
            self._kp_max = prof.range_of("kp")[1]
            self._kd_max = prof.range_of("kd")[1]
            self._p_step, self._v_step = cl.field("p_rad").step, cl.field("v_rad_s").step
            self._kp_step, self._kd_step = cl.field("kp").step, cl.field("kd").step
            self._c_t_step = cl.field("t_ff_nm").step
        self._sent: MotorCommand = _ZERO        # last command sent, motor frame
        self._sent_before: MotorCommand = _ZERO
        self._commanded = False
        self._t_sent_ns = 0
        self.torque_watch: TorqueWatch | None = None
        if lim.torque_loss_window_s > 0:
            self.torque_watch = TorqueWatch(lim.torque_loss_window_s, lim.torque_loss_min_nm,
                                            lim.torque_loss_fraction)
        self.thermal: ThermalGuard | None = None
        if lim.i2t_continuous_nm > 0:
            self.thermal = ThermalGuard(lim.i2t_continuous_nm, lim.i2t_budget_nm2s,
                                        lim.i2t_derate_fraction)

    def reset_unwrap(self) -> None:
        """Forget the unwrap history (after the firmware re-zeroed)."""
        self._last_raw = None

    # ---- commands ------------------------------------------------------------------------
    def command_frame(self, cmd: MotorCommand, now_ns: int = 0) -> Frame:
        """The frame for a joint-space command, held to the torque bound from the last
        trusted state (NC: the MIT law computed here). Raises CodecError on a non-finite
        command."""
        # finite: x - x is 0.0 for every finite number, nan for inf and nan
        p, v, kp, kd, t_ff = cmd.p_rad, cmd.v_rad_s, cmd.kp, cmd.kd, cmd.t_ff_nm
        if (p - p) + (v - v) + (kp - kp) + (kd - kd) + (t_ff - t_ff) != 0.0:
            raise CodecError(f"not a finite command: {cmd}")
        d = self._direction
        off = self._zero_offset + self.host_zero_rad
        if d == 1 and off == 0.0:
            m_cmd = cmd                       # joint frame is the motor frame
        else:
            m_cmd = MotorCommand(d * p + off, d * v, kp, kd, d * t_ff)
        bound = self.bound_nm
        guard = self.thermal
        t_sent = self._t_sent_ns
        if t_sent and now_ns > t_sent:
            dt = (now_ns - t_sent) * 1e-9
            if guard is not None:
                if self.state is None:
                    ask = m_cmd.t_ff_nm
                else:           # the MIT law at the last trusted state (mit_torque)
                    ask = m_cmd.kp * (m_cmd.p_rad - self._q_motor) \
                        + m_cmd.kd * (m_cmd.v_rad_s - self._dq_motor) + m_cmd.t_ff_nm
                ask = abs(ask)
                bound = guard.add_bound(ask if ask < bound else bound, dt,   # min(bound, |ask|)
                                        bound)
            self._period_s = dt if dt < 0.025 else 0.025            # min(0.025, dt)
        self._t_sent_ns = now_ns
        self._t_frame_ns = now_ns
        if self.torque_only:
            tau = m_cmd.t_ff_nm
            if self.state is not None:  # before the first reply there is no q: feed-forward
                tau = mit_torque(m_cmd, self._q_motor, self._dq_motor)
            if not -bound <= tau <= bound:
                tau = min(bound, max(-bound, tau))
                self.bounded += 1
            self._remember(MotorCommand(t_ff_nm=tau))
            return self.codec.encode_torque(self.motor_id, tau)
        out = self._bound(m_cmd, bound, now_ns)
        frame = self.codec.encode_command(self.motor_id, out)
        q, dq = self._q_c, self._dq_motor
        limit = bound - self._margin
        p, v, kp, kd = out.p_rad, out.v_rad_s, out.kp, out.kd
        if self.state is not None and abs(kp * (p - q) + kd * (v - dq) + out.t_ff_nm) > limit - (
                kp * self._p_step + kd * self._v_step + self._c_t_step
                + self._kp_step * abs(p - q) + self._kd_step * abs(v - dq)):
            # near the bound: check what the firmware will decode, tighten until within
            target = bound
            for _ in range(8):
                fw = self.codec.decode_command(frame).command
                assert fw is not None
                excess = abs(mit_torque(fw, q, dq)) - limit
                if excess <= 0.0:
                    break
                target = max(0.0, target - excess - 1e-6)
                out = self._bound(out, target, now_ns)
                frame = self.codec.encode_command(self.motor_id, out)
            else:       # cannot happen with steps this small; a zero command is within any
                out = _ZERO
                frame = self.codec.encode_command(self.motor_id, out)
        if out is not m_cmd:
            self.bounded += 1
        self._sent_before, self._sent = self._sent, out       # _remember(out)
        self._commanded = True
        return frame

    def _bound(self, m_cmd: MotorCommand, bound: float, now_ns: int) -> MotorCommand:
        if self.state is None:   # no trusted state yet: a bounded feed-forward only
            b = max(0.0, bound - self._c_t_step)     # truncation may add one step
            t = min(b, max(-b, m_cmd.t_ff_nm))
            return m_cmd if (m_cmd.kp == 0.0 and m_cmd.kd == 0.0 and t == m_cmd.t_ff_nm
                             and m_cmd.v_rad_s == 0.0) else MotorCommand(m_cmd.p_rad, 0.0,
                                                                         0.0, 0.0, t)
        # where the motor is while this command acts: extrapolated from the trusted reply
        # (sampled between _t_trusted_ns, when the frame it answers went out, and _t_rx_ns)
        # to the middle of the coming period; dq_pos is how far off that can be
        # (min and max written as comparisons: the same floats, signed zeros included)
        q, dq = self._q_motor, self._dq_motor
        period = self._period_s
        half = 0.5 * period
        t_trusted, t_rx = self._t_trusted_ns, self._t_rx_ns
        sampled_ns = 0.5 * (t_trusted + t_rx)
        age = (now_ns - t_trusted) * 1e-9                  # upper bound
        if not age > 0.0:
            age = 0.0
        ahead = (now_ns - sampled_ns) * 1e-9
        if not ahead > 0.0:
            ahead = 0.0
        q_c = self._q_c = q + dq * (ahead + half)
        reach = age + 2.0 * half
        missed = self.missed
        if missed or age > 3.0 * period:
            # replies missing, or a state older than a few periods (a start-up's delays):
            # it may have accelerated since, more the longer
            a_max = self._a_max
            if age > 3.0 * period:
                a = a_max
            else:
                a = self._a_obs * (1 + missed)
                if not a < a_max:
                    a = a_max
        else:
            a = self._a_obs
        spread = (t_rx - t_trusted) * 0.5e-9
        if not spread > 0.0:
            spread = 0.0
        d_pos = abs(dq) * (half + spread) + 0.5 * a * reach * reach + self._q_res
        d_vel = a * reach + self._v_res
        kp_max, kd_max = self._kp_max, self._kd_max
        kp, kd = m_cmd.kp, m_cmd.kd
        if not kp > 0.0:
            kp = 0.0
        if not kp < kp_max:
            kp = kp_max
        if not kd > 0.0:
            kd = 0.0
        if not kd < kd_max:
            kd = kd_max
        margin = kp * d_pos + kd * d_vel
        if margin > 0.5 * bound:       # too uncertain for these gains: soften them
            f = 0.5 * bound / margin
            kp, kd, margin = kp * f, kd * f, 0.5 * bound
            m_cmd = MotorCommand(m_cmd.p_rad, m_cmd.v_rad_s, kp, kd, m_cmd.t_ff_nm)
        self._margin = margin
        return bound_command(m_cmd, q_c, dq, bound, kp_max=kp_max, kd_max=kd_max,
                             v_max=self._v_max, margin_nm=margin)

    def _estimate(self, m_cmd: MotorCommand) -> float:
        if self.state is None:
            return m_cmd.t_ff_nm
        return mit_torque(m_cmd, self._q_motor, self._dq_motor)

    def _remember(self, sent: MotorCommand) -> None:
        self._sent_before, self._sent = self._sent, sent
        self._commanded = True

    def forget_commands(self, now_ns: int) -> None:
        """After a special frame (enter, exit, zero) the firmware holds no command."""
        self._sent_before = self._sent = _ZERO
        self._t_frame_ns = now_ns

    # ---- replies -------------------------------------------------------------------------
    def check_reply(self, reply: MotorReply, t_ns: int) -> str | None:
        """The reason a reply cannot be true given physics and the trusted history, or None."""
        return self.check_values(reply.p_rad, reply.v_rad_s, reply.tau_nm, t_ns)

    def check_values(self, p: float, v: float, tau: float, t_ns: int) -> str | None:
        """:meth:`check_reply` of a reply given by its position, velocity and torque (the
        bus's tick path: no :class:`MotorReply` built)."""
        v_max = self._v_max
        if not -v_max <= v <= v_max:
            return "speed"
        if not -self._tau_reply_max <= tau <= self._tau_reply_max:
            return "torque"
        last_raw = self._last_raw
        if last_raw is None:
            return None
        # elapsed: an upper bound of the time between the two samples (the trusted one was
        # taken after its command was sent, this one before it came); the samples are at
        # most jitter_s closer together than that (max and min written as comparisons)
        dt = (t_ns - self._t_trusted_ns) * 1e-9
        if not dt > 0.0:
            dt = 0.0
        delta = p - last_raw
        span = self._span
        if span:
            delta -= span * round(delta / span)
        q_tol = self._q_tol
        if abs(delta) > v_max * dt + q_tol:
            return "position_step"
        dq_last = self._dq_motor
        a_dt = self._a_max * dt
        v_tol = self._v_tol
        if abs(v - dq_last) > a_dt + v_tol:
            return "velocity_step"
        jitter = self.jitter_s
        u = 0.5 * (jitter if jitter < dt else dt)        # min(dt, jitter_s)
        mean_v = 0.5 * (v + dq_last)
        if abs(delta - mean_v * (dt - u)) > q_tol + 0.5 * a_dt * dt + v_tol * dt \
                + (abs(mean_v) + a_dt) * u:
            return "velocity_vs_position"
        if self._commanded:
            explained, expected, slack = self._torque_explained(v, tau, delta)
            if self.torque_watch is not None:
                self.torque_watch.add(expected, tau, slack, t_ns, self._period_s)
            if not explained:
                return "torque_vs_command"
        return None

    def _torque_explained(self, dq: float, tau: float, delta: float
                          ) -> tuple[bool, float, float]:
        """Whether the reply's torque ``tau`` (at velocity ``dq``, ``delta`` from the last
        trusted position) is the law of one of the last two commands (within the
        tolerances); the law's torque of the one closest to it, and what the motion since the
        last trusted reply and the fields' quantization explain of it (no flat tolerance)."""
        q = self._q_motor + delta
        # the firmware's torque was made between the last trusted sample and this one
        moved = self._q_tol + (delta if delta >= 0.0 else -delta) \
            + (dq if dq >= 0.0 else -dq) * self.jitter_s
        dv = dq - self._dq_motor
        dv = self._v_tol + (dv if dv >= 0.0 else -dv)
        lim = self._tau_limit
        base = self._tau_tol + 2.0 * self._t_step
        best = 0.0
        best_err = math.inf
        best_c = sent = self._sent
        torque_only = self.torque_only
        for c in (sent, self._sent_before):
            if torque_only:
                exp = c.t_ff_nm
            else:
                exp = c.kp * (c.p_rad - q) + c.kd * (c.v_rad_s - dq) + c.t_ff_nm
            if not exp > -lim:          # min(lim, max(-lim, exp)), as comparisons
                exp = -lim
            if not exp < lim:
                exp = lim
            err = tau - exp
            err = err if err >= 0.0 else -err
            if err <= base + 0.1 * (exp if exp >= 0.0 else -exp) + c.kp * moved + c.kd * dv:
                return True, exp, c.kp * moved + c.kd * dv + 2.0 * self._t_step
            if err < best_err:
                best, best_err, best_c = exp, err, c
        return False, best, best_c.kp * moved + best_c.kd * dv + 2.0 * self._t_step

    def _unwrapped_delta(self, raw: float) -> float:
        if self._last_raw is None:
            return 0.0
        delta = raw - self._last_raw
        if self._span:
            delta -= self._span * round(delta / self._span)
        return delta

    def on_reply(self, reply: MotorReply, t_ns: int) -> MotorState:
        """Fold a decoded (plausible) reply in; returns the new state (missed count reset)."""
        return self.take_values(reply.p_rad, reply.v_rad_s, reply.tau_nm, reply.temperature_c,
                                reply.error_code, t_ns)

    def take_values(self, raw: float, v: float, tau: float, temperature_c: float | None,
                    error_code: int | None, t_ns: int) -> MotorState:
        """:meth:`on_reply` of a reply given by its fields (the bus's tick path)."""
        last_raw = self._last_raw
        if last_raw is None:
            self._q_motor = raw
        else:                           # self._unwrapped_delta(raw)
            delta = raw - last_raw
            span = self._span
            if span:
                delta -= span * round(delta / span)
            self._q_motor += delta
        self._last_raw = raw
        t_rx = self._t_rx_ns
        if t_rx and t_ns > t_rx:
            a = abs(v - self._dq_motor) / ((t_ns - t_rx) * 1e-9)
            a_max = self._a_max
            self._a_obs = a if a < a_max else a_max         # min(a_max, a)
        self._dq_motor = v
        # sampled after the last frame was sent (a reply answers it) and before it came
        self._t_trusted_ns = self._t_frame_ns if 0 <= self._t_frame_ns <= t_ns else t_ns
        self._t_rx_ns = t_ns
        d = self._direction
        self.missed = 0
        self.torque_run = 0
        self.replies += 1
        self.state = state = MotorState(
            self.motor_id, d * (self._q_motor - self._zero_offset - self.host_zero_rad),
            d * v, d * tau, temperature_c, error_code, t_ns, 0)
        return state

    def on_implausible(self, reason: str) -> None:
        self.implausible += 1
        self.implausible_by[reason] += 1
        self.torque_run = self.torque_run + 1 if reason == "torque_vs_command" else 0

    def record_exchange(self, missed: bool) -> None:
        """One exchange into the sliding window of the last ``WINDOW`` (O(1), no allocation)."""
        if not missed and not self._window:
            return              # a clean window stays clean
        old = (self._window >> (WINDOW - 1)) & 1
        self._window = ((self._window << 1) | int(missed)) & _WINDOW_MASK
        self.window_missed += int(missed) - old

    def miss_limit(self, max_missed: int) -> int:
        """Missed replies in a row that fault this motor (see :mod:`tiltd.motor.bus`):
        ``max_missed`` while the window's miss rate ``r`` (the current run left out) is low; on a lossy link the
        smallest ``n`` with ``r**n <= FALSE_FAULT_P``, at most ``2 * max_missed``."""
        r = max(0, self.window_missed - min(self.missed, WINDOW)) / WINDOW  # not this run
        if r <= 0.0:
            return max_missed
        n = math.ceil(math.log(FALSE_FAULT_P) / math.log(r)) if r < 1.0 else max_missed
        return min(2 * max_missed, max(max_missed, n))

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
                "malformed": self.malformed, "implausible": self.implausible,
                "bounded": self.bounded}
