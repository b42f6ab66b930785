"""Phase names, tuning parameters and command limits of the pick controller.

The state machine: idle -> slam -> tilt -> tuck -> lift -> hold (-> release -> idle); "abort"
from any moving phase goes to stopping (a controlled stop: decelerate to rest, then hold) and
then stopped; "estop" from anywhere goes to estop (no torque but damping). Every transition is
an ``Event`` with its reason. Numbers here are defaults; a deployment may override them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from tiltd.motor.codec.types import MotorCommand

MOVING = ("slam", "tilt", "tuck", "lift", "release")
MODES = ("motion-force", "motion")


class _CommandSlots:
    """:class:`MotorCommand`'s slots, writable (see :func:`command`)."""

    __slots__ = MotorCommand.__slots__  # type: ignore[attr-defined]


_new = object.__new__


def command(p_rad: float, v_rad_s: float, kp: float, kd: float, t_ff_nm: float
            ) -> MotorCommand:
    """``MotorCommand(p_rad, v_rad_s, kp, kd, t_ff_nm)`` for the tick: the fields stored on a
    writable twin of its slots, which is then given the class (the same frozen object, at
    about half the cost of its ``__init__``'s descriptor calls)."""
    c = _new(_CommandSlots)
    c.p_rad = p_rad
    c.v_rad_s = v_rad_s
    c.kp = kp
    c.kd = kd
    c.t_ff_nm = t_ff_nm
    c.__class__ = MotorCommand
    return c


@dataclass(frozen=True, slots=True)
class PickParams:
    """Tuning of one pick. Angles rad, torques Nm, times s, lengths m."""

    mode: str = "motion-force"
    kp_hold: float = 100.0                # the lab's position hold gains
    kd_hold: float = 2.4
    kp_approach: float = 40.0             # softer while slamming: a gentle touch
    kd_approach: float = 1.5
    kd_estop: float = 1.0                 # damping only in an emergency stop
    delta0_m: float = 0.0652              # where X meets the side: the plan's initial delta
    standoff_m: float = 0.015             # pre-contact distance of X from the side
    overtravel_m: float = 0.010           # how far past the side the approach would go
    approach_s: float = 2.5               # slow approach (about 10 mm/s)
    contact_tau_nm: float = 0.35          # torque residual that means contact
    contact_ticks: int = 8
    tilt_s: float = 4.0                   # duration of the tilt ramp
    tilt_theta_rad: float = 0.0           # > 0: the tilt ends at this tilt, the contact still
                                          # up the side (not rolled to D); the corner tuck then
                                          # first slides the palm down the side to D
    tilt_overshoot_rad: float = math.radians(3.0)  # ... planned this far past it (the end of
                                                   # tilt fires at eot_theta_margin_rad past)
    slide_rise_rad: float = 0.0           # ... the tilt's change while the palm slides to D
    slide_share: float = 0.3              # ... the slide's share of the corner tuck's time
    tilt_pivot: str = "A"                 # the tilt model: "A" (bottom corner on the table) or
                                          # "B" (a wedge: about the top corner on the wall)
    tuck_waypoints: tuple[tuple[float, float], ...] = ()   # a searched tuck instead: (crank,
                                          # palm) motor angles after the planned end of tilt,
                                          # joined by straight lines in joint space
    press_tau_nm: float = 0.8             # motion-force: constant crank torque pressing C
    press_margin: float = 0.0             # > 0: press at least this many times the torque
                                          # that holds the object in the tilt (tiltd.control.press)
    eot_delta_m: float = 0.003            # end of tilt: estimated delta below this ...
    eot_theta_margin_rad: float = math.radians(0.5)   # ... or theta within this of target
    stall_window_s: float = 0.15          # model-free backup: no progress for this long
    stall_progress_rad: float = 0.004
    stall_error_rad: float = 0.08         # tracking error that counts as stalled
    guard_speed_rad_s: float = 4.0        # runaway / lost load guard on motor speed
    invalid_ticks_max: int = 60           # estimate invalid this long in tilt: lost load
    unload_force_n: float = 0.5           # motion tilt: palm push (from the torques) below
    unload_ticks_max: int = 150           # this, this long: the palm left the object
    tuck_style: str = "auto"             # "corner" | "press" | "auto" (corner if plannable)
    corner_turn_rad: float = math.radians(100.0)   # corner tuck: palm turn outwards ...
    corner_lower_rad: float = math.radians(6.0)    # ... while the object's tilt drops this much
    corner_tuck_s: float = 4.0                     # ... in this long
    corner_press_tau_nm: float = 0.0               # ... the crank pressing the face on D
    corner_stop_flush: bool = False                # end it where the tail lies along the bottom
    corner_bump_rad: float = 0.0                   # tilt change mid-turn (bump * sin(pi s))
    flush_theta_rad: float = 0.0                   # > 0: after the flush stop, tilt the object
                                                   # to this with the tail kept flush under it
    tuck_s: float = 3.0
    tuck_turn_rad: float = math.radians(55.0)      # first tuck: palm turn about Y ...
    tuck_press_tau_nm: float = 0.8                 # ... with the crank still pressing
    tuck_tip_s: float = 2.5
    tip_turn_rad: float = math.radians(40.0)       # second tuck: turn about the tip ...
    tip_z_m: float = 0.006                         # ... held this high over the table
    lift_m: float = 0.08
    lift_level_rad: float = math.radians(10.0)
    lift_s: float = 3.0
    lift_style: str = "pin"               # "pin": raise the pin; "turn": scoop (tiltd.control.scoop)
    lift_crank_rad: float = math.radians(10.0)     # turn lift: crank turn ...
    lift_turn_rad: float = math.radians(-60.0)     # ... and palm turn (negative: tail tip up)
    move_v_rad_s: float = 1.0             # free moves (to pre-contact, stopping)
    move_a_rad_s2: float = 4.0
    move_j_rad_s3: float = 40.0
    # per-robot rules of the object's plan (tiltd.control.pickplan) and of the tilt's watch
    fc_margin_min: float = 0.03           # least force-closure margin of the paper's straight
                                          # tilt path from the press point (plan time)
    friction_spread: float = 0.2          # the plan's lean check holds for frictions this
                                          # share below the object's
    lean_margin_rad: float = math.radians(5.0)   # an early end: this far past the least tilt
                                          # at which the object leans on the wall by itself
    contact_speed_m_s: float = 0.06       # an early end: the contact's mean speed down the side
    free_tuck_speed_rad_s: float = 0.6    # a searched tuck: the largest motor's mean speed
    fc_watch_margin: float = 0.01         # tilt: an event when the estimate's margin to the
                                          # force-closure boundary falls below this ...
    fc_watch_ticks: int = 300             # ... a controlled stop when it stays below this long
    track_lead_rad: float = math.radians(8.0)    # tilt: the path's reference leads the
                                          # estimated tilt by at most this much
    timeout_slam_s: float = 10.0
    timeout_tilt_s: float = 8.0
    timeout_tuck_s: float = 8.0
    timeout_lift_s: float = 6.0
    torque_limit_nm: float = 6.9          # every command is clipped to it (the daemon sets it
                                          # from the motors' bound: tiltd.control.pick)
    v_limit_rad_s: float = 10.0
    kp_max: float = 500.0
    kd_max: float = 5.0

    @property
    def ends_early(self) -> bool:
        """The tilt ends at ``tilt_theta_rad``, the contact still up the side."""
        return self.tilt_theta_rad > 0.0


def clip_command(cmd: MotorCommand, q_min: float, q_max: float, p: PickParams,
                 q_rad: float | None = None, dq_rad_s: float = 0.0) -> MotorCommand:
    """Enforce limits on one command: position range, speed, gains, feed-forward torque, and
    (given the measured ``q_rad``, ``dq_rad_s``) the torque the MIT law will ask for: the
    position reference is kept close enough to q that kp|p - q| + kd|v - dq| + |t_ff| stays
    within the torque limit (the rated torque). Returns ``cmd`` itself when no field changed
    (``min``/``max`` return the very object of a value within its range)."""
    # min(hi, max(lo, x)) written out (the same value and, in range, the very object): for
    # max(lo, x), x if x > lo else lo; for min(hi, y), y if y < hi else hi
    x = cmd.kp
    x = x if x > 0.0 else 0.0
    kp = x if x < p.kp_max else p.kp_max
    x = cmd.kd
    x = x if x > 0.0 else 0.0
    kd = x if x < p.kd_max else p.kd_max
    lim = p.torque_limit_nm
    x = cmd.t_ff_nm
    x = x if x > -lim else -lim
    t_ff = x if x < lim else lim
    vl = p.v_limit_rad_s
    x = cmd.v_rad_s
    x = x if x > -vl else -vl
    v = x if x < vl else vl
    x = cmd.p_rad
    x = x if x > q_min else q_min
    pos = x if x < q_max else q_max
    if q_rad is not None and kp > 0.0:
        budget = lim - abs(t_ff) - kd * abs(v - dq_rad_s)
        if budget <= 0.0:
            v = dq_rad_s
            budget = lim - abs(t_ff)
            budget = budget if budget > 0.0 else 0.0
        m = budget / kp
        lo = q_rad - m
        x = pos if pos > lo else lo
        hi = q_rad + m
        pos = x if x < hi else hi
    if (pos is cmd.p_rad and v is cmd.v_rad_s and kp is cmd.kp and kd is cmd.kd
            and t_ff is cmd.t_ff_nm):
        return cmd
    return command(pos, v, kp, kd, t_ff)
