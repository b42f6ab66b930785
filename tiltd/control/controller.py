"""The pick controller: a pure step ``(state, inputs) -> (state, outputs)`` at 1 kHz.

Inputs are only encoder-side motor samples, time and an optional operator command. The
controller owns immutable things made once (kinematics, planned paths, Ruckig instances, a
cache of tuck plans keyed by plain numbers) and carries everything else in
:class:`ControllerState`, so replaying a log through ``step`` reproduces its outputs exactly.

Phases (see :mod:`tiltd.control.phases`): slam (free move to a pre-contact pose, then a slow
soft approach until the torque residual says contact), tilt (motion-force: palm motor on its
planned ramp, crank motor at a constant pressing torque; motion: both on the planned path),
end of tilt from the live (theta, delta) estimate with a stall detector and guards behind it,
tuck (the object's plan's searched joint-space path when it leans on the wall by itself, else
corner-following where the linkage allows it, else press-and-turn about Y then about the tip;
planned at start-up, blended in from the real end of tilt), lift, hold, release. What depends
on the object comes from its plan (:mod:`tiltd.control.pickplan`), made at construction; the
tilt waits for the object when it lags the plan and watches the force-closure margin of the
live estimate in the plan's table.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import replace
from operator import attrgetter
from typing import Any

import numpy as np

from tiltd.control import scoop, tuning
from tiltd.control.estimator import tilt_estimator
from tiltd.control.geometry import ObjectLike, SceneGeometry
from tiltd.control.phases import MODES, MOVING, PickParams, clip_command
from tiltd.control.phases import command as _command
from tiltd.control.pickplan import plan_pick
from tiltd.control.plan import JointPath, PickPlanner
from tiltd.control.press import hold_torque_nm, scaled_press
from tiltd.control.trajectories import Interp1, PathTable, TimeLaw
from tiltd.control.types import (
    ControllerInputs,
    ControllerOutputs,
    ControllerState,
    Event,
    OperatorCommand,
    inputs,
    sample,
)
from tiltd.errors import ControlError, PlanningError
from tiltd.model.kinematics import Kinematics, arc_point
from tiltd.model.robot import RobotDescription
from tiltd.motor.codec.types import MotorCommand

NS = 1_000_000_000
_ALIASES = {"autonomous_pick": "pick", "start_pick": "pick", "stop": "abort",
            "emergency_stop": "estop", "e-stop": "estop"}
_FIELDS = tuple(ControllerState.__dataclass_fields__)  # type: ignore[attr-defined]
_state_values = attrgetter(*_FIELDS)
_ZERO2 = (0.0, 0.0)


_new = object.__new__
_MOVE_S = 1.5                   # the free move's duration (to the pre-contact pose)


def _sigma_limits(duration_s: float) -> tuple[float, float, float]:
    """The path parameter's speed, acceleration and jerk bounds for a phase of
    ``duration_s`` (as ``PickController._sigma`` computes them)."""
    v = 1.0 / duration_s
    return v, 4.0 * v, 40.0 * v


class _OutputSlots:
    """:class:`ControllerOutputs`'s slots, writable (as :class:`_StateSlots`)."""

    __slots__ = ControllerOutputs.__slots__  # type: ignore[attr-defined]


def _make_outputs(commands: dict[int, MotorCommand], phase: str, theta_rad: float,
                  delta_m: float, estimate_valid: bool, events: tuple[Event, ...]
                  ) -> ControllerOutputs:
    """``ControllerOutputs(...)`` made as :func:`_make_state` makes the state."""
    out = _new(_OutputSlots)
    out.commands = commands
    out.phase = phase
    out.theta_rad = theta_rad
    out.delta_m = delta_m
    out.estimate_valid = estimate_valid
    out.events = events
    out.__class__ = ControllerOutputs
    return out


class _StateSlots:
    """:class:`ControllerState`'s slots, writable: :func:`_make_state` fills one with plain
    attribute stores and then makes it a ``ControllerState`` (the same layout, so CPython
    allows the class change; the frozen class's ``__setattr__`` is never called)."""

    __slots__ = _FIELDS


def _make_state(w: _Work) -> ControllerState:
    """The :class:`ControllerState` holding the work's fields: the same object the
    dataclass's ``__init__`` makes, at about a third of the cost (that ``__init__`` stores each
    field through ``object.__setattr__``). Every field of ``ControllerState`` is written out
    here (a test checks it against the dataclass)."""
    st = _new(_StateSlots)
    st.phase = w.phase
    st.stage = w.stage
    st.t_phase_ns = w.t_phase_ns
    st.sigma = w.sigma
    st.sigma_v = w.sigma_v
    st.sigma_a = w.sigma_a
    st.q_hold = w.q_hold
    st.q_from = w.q_from
    st.theta_est = w.theta_est
    st.delta_est = w.delta_est
    st.invalid_ticks = w.invalid_ticks
    st.contact_ticks = w.contact_ticks
    st.tau_base = w.tau_base
    st.stall_t_ns = w.stall_t_ns
    st.stall_q = w.stall_q
    st.tilt_end = w.tilt_end
    st.eot_t_ns = w.eot_t_ns
    st.eot_reason = w.eot_reason
    st.contact0 = w.contact0
    st.ticks = w.ticks
    st.max_tau = w.max_tau
    st.unloaded_ticks = w.unloaded_ticks
    st.fc_low_ticks = w.fc_low_ticks
    st.__class__ = ControllerState
    return st


# corner tucks by their exact inputs and what they depend on (the robot, the object's outline
# on its supports): a campaign's trials differ in mass and friction, not in the tuck, and its
# root finding was most of a trial's set-up
_TUCK_MEMO: dict[tuple[object, ...], tuple[JointPath, np.ndarray]] = {}
_TUCK_MEMO_MAX = 256


def _corner_tuck(planner: PickPlanner, q_start: np.ndarray, theta0: float, theta1: float,
                 turn_rad: float, bump_rad: float) -> tuple[JointPath, np.ndarray]:
    """``planner.corner_tuck`` (the path) and its ``corner_press`` (a copy each), kept by
    their exact inputs."""
    g = planner.geom
    key = (planner.kin.robot, g._corners_f, g.alpha, g.gap, g.pivot, planner.n,
           tuple(float(x) for x in np.ravel(q_start)), float(theta0), float(theta1),
           float(turn_rad), float(bump_rad))
    hit = _TUCK_MEMO.get(key)
    if hit is None:
        path, _ = planner.corner_tuck(q_start, theta0, theta1, turn_rad, bump_rad=bump_rad)
        if len(_TUCK_MEMO) >= _TUCK_MEMO_MAX:
            _TUCK_MEMO.clear()
        hit = _TUCK_MEMO[key] = (path, planner.corner_press.copy())
    path, press = hit
    return (JointPath(path.name, path.sigma.copy(), path.q.copy(), path.theta_rad.copy()),
            press.copy())


class _Work:
    """The tick's mutable copy of :class:`ControllerState`'s fields (one per controller,
    reloaded from the state passed in at every step): the phase code sets fields on it, and
    the step makes one new state from it at its end (slots: the tick reads and writes them
    fifty-odd times)."""

    __slots__ = _FIELDS


def operator_command(command: Any | None) -> OperatorCommand | None:
    """The typed operator command for ``command``: an :class:`OperatorCommand` (names
    normalized: "pick", "abort", "estop", "release", "reset"), or its text form; anything
    else passes through by name (and is refused with an event)."""
    if command is None:
        return None
    if not isinstance(command, OperatorCommand):
        if isinstance(command, Mapping):
            command = command.get("cmd") or command.get("op") or command.get("name")
        elif not isinstance(command, str):
            command = (getattr(command, "name", None) or getattr(command, "op", None)
                       or str(command))
        command = OperatorCommand.parse(str(command))
    alias = _ALIASES.get(command.name)
    return replace(command, name=alias) if alias else command


class PickController:
    """Pick by tilting, for one robot, object and support angle."""

    def __init__(self, robot: RobotDescription, obj: ObjectLike, support_angle_rad: float,
                 params: PickParams | None = None, dt_s: float = 0.001, *,
                 time_law_memo: dict[tuple[float, ...], tuple[float, float, float, bool]]
                 | None = None, time_law_table: bool = False) -> None:
        """``time_law_memo``: a dict the path parameter's time law keeps its steps in
        (:class:`tiltd.control.trajectories.TimeLaw`; a campaign shares one between its
        trials), None for none. ``time_law_table``: the law's steps from rest for every phase's
        duration made here and fixed (``TimeLaw.prefill``: the daemon's; ~12000 steps, about
        50 ms), so a tick on a phase's path reads its step instead of computing it."""
        # the robot description's own [pick] tuning where the caller kept a default, then
        # the object's plan over it (press point, tilt model and end, press, tuck, lift)
        base = tuning.apply_tuning(params or PickParams(), robot)
        if base.mode not in MODES:
            raise ControlError(f"unknown tilt mode {base.mode!r}; expected one of {MODES}")
        try:
            self.plan = plan_pick(robot, obj, support_angle_rad, base)
        except PlanningError as exc:
            raise ControlError(f"no pick plan for {obj.name}: {exc}") from exc
        self.p = self.plan.params
        if self.p.mode not in MODES:
            raise ControlError(f"unknown tilt mode {self.p.mode!r}; expected one of {MODES}")
        if self.p.tilt_pivot not in ("A", "B"):
            raise ControlError(f"unknown tilt pivot {self.p.tilt_pivot!r}; expected 'A' or 'B'")
        self.robot = robot
        self.kin = Kinematics(robot)
        self.geom = SceneGeometry(obj, support_angle_rad, pivot=self.p.tilt_pivot)
        self.planner = PickPlanner(self.kin, self.geom)
        self._estimate = tilt_estimator(self.kin, self.geom)   # the tilt's, on every tick
        self.dt = dt_s
        self.crank_id, self.palm_id = self.kin.ids
        early = self.p.ends_early
        try:
            # an early end (a tall object touched high): planned a little past the target so
            # the end of tilt (theta past the target) fires on the path, not at its end
            self.tilt_path = self.plan.tilt if self.plan.tilt is not None else \
                self.planner.tilt_rolling(
                    self.p.delta0_m, None,
                    self.p.tilt_theta_rad + self.p.tilt_overshoot_rad if early else None)
            self.approach = self.planner.approach(self.p.delta0_m, self.p.standoff_m,
                                                  self.p.overtravel_m, self.tilt_path.q[0])
        except PlanningError as exc:
            raise ControlError(f"no pick plan for {obj.name}: {exc}") from exc
        self.theta_target = (self.p.tilt_theta_rad if early
                             else float(self.tilt_path.theta_rad[-1]))
        if self.p.press_margin > 0.0:
            # the press from the physics: at least press_margin times the holding torque
            d_last = (self.planner.contact_on_path(self.tilt_path, self.theta_target)[1]
                      if early else 0.0)
            self.hold_torque_nm = hold_torque_nm(self.kin, self.geom, self.tilt_path, obj,
                                                 self.p.delta0_m, d_last)
            self.p = scaled_press(self.p, self.hold_torque_nm)
        # pressing torque: crank torque whose static force at X points into the object
        q0 = self.tilt_path.q[0]
        x_local = arc_point(robot.palm, robot.palm.x_normal_rad)
        _, _, nf = self.geom.side_frame(0.0)
        tau = self.kin.torques_from_wrench(q0, x_local, -nf)
        self.press_sign = 1.0 if tau[0] >= 0 else -1.0
        self._law1 = TimeLaw(1, dt_s, memo=time_law_memo)
        if time_law_table:
            p = self.p
            durations = dict.fromkeys((_MOVE_S, p.approach_s, p.tilt_s, p.tuck_s,
                                       p.corner_tuck_s, p.tuck_tip_s, p.lift_s))
            self._law1.prefill([_sigma_limits(d) for d in durations])
        # the tilt's tracking (the plan's tilt along sigma) and margin watch (the paper's
        # force-closure margin over (theta, delta), tabulated at plan time)
        self._tilt_theta = Interp1(self.tilt_path.sigma, self.tilt_path.theta_rad)
        self._margins = self.plan.margins
        self._work = _Work()
        self._made: ControllerState | None = None   # the state the last step returned
        self._held: tuple[object, dict[int, MotorCommand]] | None = None   # hold commands
        self._press_cmd: tuple[PickParams, MotorCommand] | None = None  # the tilt's press
        self._tuck_press: tuple[PickParams, MotorCommand] | None = None  # the tuck's (about Y)
        self._kept: tuple[object, ...] = (None, None, None)   # a crank command, p, its clip
        self._tables: dict[int, PathTable | JointPath] = {}
        self._tilt_table = self._table(self.tilt_path)
        self._press_table: Interp1 | None = None
        self._limits = {self.crank_id: (self.kin.q_min[0], self.kin.q_max[0]),
                        self.palm_id: (self.kin.q_min[1], self.kin.q_max[1])}
        self._cache: dict[tuple[object, ...], object] = {}
        # the tuck's second segment and the lift are planned once, here, from the planned end
        # of the first segment: planning them at run time took ~50 ms inside one tick
        q_end = self.tilt_path.q[-1]
        slide = None
        if early:
            # the tuck starts where the tilt ends, the contact still up the side (a corner tuck
            # first slides down to D; a searched tuck lets go there)
            q_end, delta_end, c_end = self.planner.contact_on_path(self.tilt_path,
                                                                   self.theta_target)
        # the corner-following tuck where the linkage allows it (face kept on corner D for the
        # whole turn), else the older press-and-turn tuck about Y, then about the tip
        self.tuck_style = "press"
        self.tuck_note = ""
        self.corner_press = np.zeros(0)
        if self.p.tuck_waypoints:
            # the plan's searched tuck: the palm lets go, and its tail goes under the object
            # along straight joint-space segments (the object leaning on the wall by itself)
            self.tip_path = self.planner.waypoints(q_end, self.p.tuck_waypoints)
            self.tuck_style = "waypoints"
        elif self.p.tuck_style in ("auto", "corner"):
            try:
                th0 = self.theta_target
                if early:
                    th0 = self.theta_target + self.p.slide_rise_rad
                    slide, slide_press = self.planner.slide_to_corner(
                        q_end, self.theta_target, th0, delta_end, c_end)
                    q_end = slide.q[-1]
                self.tip_path, self.corner_press = _corner_tuck(
                    self.planner, q_end, th0, th0 - self.p.corner_lower_rad,
                    self.p.corner_turn_rad, self.p.corner_bump_rad)
                self.tuck_style = "corner"
                if self.p.corner_stop_flush:
                    k, _ = scoop.flush_index(self.kin, self.geom, self.tip_path)
                    self.tip_path = scoop.cut(self.tip_path, k)
                    self.corner_press = self.corner_press[:len(self.tip_path.sigma)]
                    if self.p.flush_theta_rad > 0.0:
                        # then the object tilted on in the corner, the tail flush under it
                        fs = scoop.flush_slide(self.kin, self.geom, self.tip_path.q[-1],
                                               float(self.tip_path.theta_rad[-1]),
                                               self.p.flush_theta_rad)
                        self.tip_path = scoop.join(self.tip_path, fs, 0.15)
                        self.corner_press = np.r_[self.corner_press, np.full(
                            len(fs.sigma) - 1, self.corner_press[-1])]
                if slide is not None:
                    self.tip_path = scoop.join(slide, self.tip_path, 1.0 - self.p.slide_share)
                    self.corner_press = np.r_[slide_press, self.corner_press[1:]]
            except PlanningError as exc:
                self.tuck_note = str(exc)
                if self.p.tuck_style == "corner":
                    raise ControlError(f"no corner tuck for {obj.name}: {exc}") from exc
        try:
            if self.tuck_style == "press":
                q_turned = q_end + np.array([0.0, -self.kin._d[1] * self.p.tuck_turn_rad])
                self.tip_path = self.planner.tip_on_table(q_turned, self.p.tip_turn_rad,
                                                          self.p.tip_z_m)
            if self.p.lift_style == "turn":
                self.lift_path = scoop.turn_lift(self.kin, self.tip_path.q[-1],
                                                 self.p.lift_crank_rad, self.p.lift_turn_rad)
            else:
                self.lift_path = self.planner.lift(self.tip_path.q[-1], self.p.lift_m,
                                                   self.p.lift_level_rad, 0.0)
        except PlanningError as exc:
            raise ControlError(f"no tuck plan for {obj.name}: {exc}") from exc

    # ------------------------------------------------------------------ helpers
    def home_q(self) -> np.ndarray:
        """(crank, palm) motor angles of the home pose: clear of the object, near the slam."""
        return self.approach.q[0] + np.array([0.05, 0.12])

    def initial_state(self, t_ns: int | ControllerInputs = 0,
                      q: tuple[float, float] = (0.0, 0.0)) -> ControllerState:
        """The idle state holding ``q`` (or, given the first tick's inputs, where it found the
        motors: the daemon's ``initial_state(inputs)``)."""
        if isinstance(t_ns, ControllerInputs):
            m = t_ns.motors
            return ControllerState(t_phase_ns=t_ns.t_ns,
                                   q_hold=(m[self.crank_id].q_rad, m[self.palm_id].q_rad))
        return ControllerState(t_phase_ns=t_ns, q_hold=q)

    def make_inputs(self, t_ns: int, motors: Mapping[int, Any], command: Any | None
                    ) -> ControllerInputs:
        """Pack one daemon tick: motor states (anything with q_rad, dq_rad_s, tau_nm) and the
        pending operator command (a name, or a dict/object carrying one)."""
        samples = {int(i): sample(float(s.q_rad), float(s.dq_rad_s), float(s.tau_nm))
                   for i, s in motors.items()}
        return inputs(int(t_ns), samples, operator_command(command))

    def tuck_plan(self, theta: float, q_crank: float, q_palm: float) -> JointPath:
        """First tuck segment from an end-of-tilt state: the palm turns outwards about Y while
        the crank keeps pressing (its reference is the end-of-tilt angle). Cached by value."""
        key = ("y", theta, q_crank, q_palm)
        if key not in self._cache:
            q0 = np.array([q_crank, q_palm])
            q1 = q0 + np.array([0.0, -self.kin._d[1] * self.p.tuck_turn_rad])
            sig = np.linspace(0.0, 1.0, 60)
            self._cache[key] = JointPath("tuck-y", sig, q0[None, :] + sig[:, None]
                                         * (q1 - q0)[None, :], np.full(60, theta))
        return self._cache[key]  # type: ignore[return-value]

    def tip_plan(self, q_crank: float, q_palm: float) -> tuple[JointPath, JointPath]:
        """(about the tip, lift): planned once at start-up; the controller blends onto the
        first from wherever the first tuck segment really ended (``q_crank``, ``q_palm``)."""
        return self.tip_path, self.lift_path

    def _table(self, path: JointPath) -> PathTable | JointPath:
        """The tick's plain-float form of ``path`` (the path itself if its parameter repeats a
        value): the same ``at`` and ``slope`` numbers."""
        tb = self._tables.get(id(path))
        if tb is None or (tb.path if isinstance(tb, PathTable) else tb) is not path:
            try:
                tb = PathTable(path)
            except ValueError:
                tb = path
            self._tables[id(path)] = tb
        return tb

    def _corner_sign(self, path: JointPath, s: float) -> float:
        """``np.interp(s, path.sigma, self.corner_press)`` (the corner tuck's press sign), from
        a plain-float table made once."""
        tb = self._press_table
        if tb is None or tb.xs is not path.sigma or tb.ys is not self.corner_press:
            try:
                tb = self._press_table = Interp1(path.sigma, self.corner_press)
            except ValueError:
                return float(np.interp(s, path.sigma, self.corner_press))
        return tb(s)

    def contact_at_rest(self, q: np.ndarray) -> tuple[float, float]:
        """(arc normal angle, delta) where the arc touches the untilted object's side."""
        pose = self.kin.fk(q)
        d, t, n = self.geom.side_frame(0.0)
        c0 = math.atan2(-n[1], -n[0]) - pose.phi_rad
        c0 = self.robot.palm.arc_from_rad + (c0 - self.robot.palm.arc_from_rad) % (2 * math.pi)
        d0 = float((np.array([pose.x_m, pose.z_m]) - d) @ t)
        return c0, d0

    def press_force_n(self, q: tuple[float, float] | np.ndarray, theta: float,
                      tau_nm: tuple[float, float]) -> float:
        """The palm's push into the object (N) along its normal at the contact for tilt
        ``theta``, from (crank, palm) torques ``tau_nm`` (a pure force at C: tau = J^T f)."""
        nw = self.geom.palm_normal_at(theta)        # palm outward normal at C, into the object
        # arc_point(palm, nw - phi) in plain floats (fk's phi: a2 + mount)
        d, z = self.kin._d, self.kin._z
        ang = nw - (d[1] * q[1] + z[1] + self.kin.mount)
        r = self.robot.palm.arc_radius_m
        f = self.kin.force_from_torques_f(q, r * math.cos(ang), r * math.sin(ang),
                                          tau_nm[0], tau_nm[1])
        if f is None:                                # C on line OJ: no estimate this tick
            return math.inf
        return f[0] * math.cos(nw) + f[1] * math.sin(nw)

    def _pos(self, q: np.ndarray | tuple[float, float], dq: np.ndarray | tuple[float, float],
             kp: float, kd: float) -> dict[int, MotorCommand]:
        return {self.crank_id: _command(float(q[0]), float(dq[0]), kp, kd, 0.0),
                self.palm_id: _command(float(q[1]), float(dq[1]), kp, kd, 0.0)}

    def _sigma(self, st: _Work, duration_s: float) -> tuple[float, float, float, bool]:
        v = 1.0 / duration_s                        # (_sigma_limits, written out)
        return self._law1.step1(st.sigma, st.sigma_v, st.sigma_a, 1.0, v, 4.0 * v, 40.0 * v)

    @staticmethod
    def _go(w: _Work, t_ns: int, phase: str, reason: str, events: list[Event],
            **kw: object) -> None:
        events.append(Event(t_ns, "transition", w.phase, phase, reason))
        w.phase = phase
        w.stage = str(kw.pop("stage", ""))
        w.t_phase_ns = t_ns
        w.sigma = w.sigma_v = w.sigma_a = 0.0
        for k, v in kw.items():
            setattr(w, k, v)

    # ------------------------------------------------------------------ the step
    def step(self, st: ControllerState, inp: ControllerInputs
             ) -> tuple[ControllerState, ControllerOutputs]:
        """One tick. Pure: same (state, inputs) in, same (state, outputs) out.

        The tick works on one reused mutable copy of the state's fields (``_Work``) and makes
        one new :class:`ControllerState` at its end (not one per field change); given the
        state it made last, the copy already holds its fields and is not reloaded."""
        p = self.p
        t = inp.t_ns
        motors = inp.motors
        mc, mp = motors[self.crank_id], motors[self.palm_id]
        q = (mc.q_rad, mp.q_rad)
        events: list[Event] = []
        w = self._work
        if st is not self._made:
            for k, v in zip(_FIELDS, _state_values(st), strict=True):
                setattr(w, k, v)
        self._made = None           # the copy changes from here on
        w.ticks += 1
        mt = w.max_tau
        a0, a1 = abs(mc.tau_nm), abs(mp.tau_nm)
        if a0 > mt[0] or a1 > mt[1]:        # (max(mt[0], a0), max(mt[1], a1)): a new peak
            w.max_tau = (max(mt[0], a0), max(mt[1], a1))
        # operator commands ------------------------------------------------------------
        cmd = None if inp.command is None else str(inp.command)
        if cmd is None:
            pass
        elif cmd == "estop":
            self._go(w, t, "estop", "operator emergency stop", events)
        elif cmd == "abort" and w.phase in MOVING:
            self._go(w, t, "stopping", "operator abort", events, q_from=q)
        elif cmd == "pick" and w.phase in ("idle", "stopped"):
            self._go(w, t, "slam", "operator pick", events, stage="move", q_from=q,
                     max_tau=(0.0, 0.0), eot_t_ns=-1, eot_reason="")
        elif cmd == "release" and w.phase == "hold":
            self._go(w, t, "release", "operator release", events, q_from=w.q_from)
        elif cmd == "reset" and w.phase in ("stopped", "estop"):
            self._go(w, t, "idle", "operator reset", events, q_hold=q)
        elif cmd is not None:
            events.append(Event(t, "refused", w.phase, w.phase, f"{cmd} not allowed now"))
        # estimate (tilt only: before contact and after the tilt the model does not apply) --
        valid = False
        if w.phase == "tilt":
            c0 = w.contact0
            th, de, valid = self._estimate(q, w.theta_est, c0[1], c0[0])
            w.theta_est = th
            w.delta_est = de
            w.invalid_ticks = 0 if valid else w.invalid_ticks + 1
        cmds = self._phase(w, inp, q, events)
        # every phase commands both motors: each clipped to its limits
        ci, pi = self.crank_id, self.palm_id
        c = cmds[ci]
        kept = self._kept
        if c is kept[0] and p is kept[1]:
            cmds[ci] = kept[2]
        else:
            lo, hi = self._limits[ci]
            k = cmds[ci] = clip_command(c, lo, hi, p, mc.q_rad, mc.dq_rad_s)
            if not k.kp > 0.0:
                # no position gain (the press): the clip did not read q, and the same command
                # (made once) clips to the same one on the ticks after
                self._kept = (c, p, k)
        lo, hi = self._limits[pi]
        cmds[pi] = clip_command(cmds[pi], lo, hi, p, mp.q_rad, mp.dq_rad_s)
        st = self._made = _make_state(w)
        return st, _make_outputs(cmds, w.phase, w.theta_est, w.delta_est, valid,
                                 tuple(events))

    def _phase(self, w: _Work, inp: ControllerInputs, q: np.ndarray,
               events: list[Event]) -> dict[int, MotorCommand]:
        p = self.p
        t = inp.t_ns
        elapsed = (t - w.t_phase_ns) / NS
        ph = w.phase
        if ph in ("idle", "hold", "stopped"):
            # the same commands every tick while q_hold stays: made once (immutable records)
            qh = w.q_hold
            held = self._held
            if held is None or held[0] is not qh:
                held = self._held = (qh, self._pos(qh, _ZERO2, p.kp_hold, p.kd_hold))
            return dict(held[1])
        if ph == "estop":
            return {i: MotorCommand(0.0, 0.0, 0.0, p.kd_estop, 0.0)
                    for i in (self.crank_id, self.palm_id)}
        motors = inp.motors
        speed = abs(motors[self.crank_id].dq_rad_s)
        v = abs(motors[self.palm_id].dq_rad_s)
        speed = v if v > speed else speed                # max(crank, palm)
        if ph in MOVING and speed > p.guard_speed_rad_s:
            self._go(w, t, "stopping", f"guard: motor speed {speed:.1f} rad/s "
                     "(runaway or lost load)", events, q_from=q)
            ph = "stopping"
        if ph == "stopping":
            # every move here is slow (< 1 rad/s): holding where the abort found the motors
            # brings them to rest within a few ticks without a torque step
            self._go(w, t, "stopped", "controlled stop complete", events, q_hold=w.q_from)
            return self._pos(w.q_from, _ZERO2, p.kp_hold, p.kd_hold)
        if ph == "slam":
            return self._slam(w, inp, q, events, elapsed)
        if ph == "tilt":
            return self._tilt(w, inp, q, events, elapsed)
        return self._carry(w, inp, q, events, elapsed)

    def _slam(self, w: _Work, inp: ControllerInputs, q: np.ndarray,
              events: list[Event], elapsed: float) -> dict[int, MotorCommand]:
        p, t = self.p, inp.t_ns
        if elapsed > p.timeout_slam_s:
            self._go(w, t, "stopping", "slam timeout: no contact", events, q_from=q)
            return self._pos(q, _ZERO2, p.kp_hold, p.kd_hold)
        if w.stage == "move":
            g0, g1 = self._table(self.approach).at(0.0)
            # free move: the time law's own state lives in sigma fields (scalar progress)
            s, sv, sa, done = self._sigma(w, _MOVE_S)
            f0, f1 = w.q_from
            ref = (f0 + s * (g0 - f0), f1 + s * (g1 - f1))
            dref = (sv * (g0 - f0), sv * (g1 - f1))
            w.sigma, w.sigma_v, w.sigma_a = s, sv, sa
            if done:
                w.stage = "approach"
                w.sigma = w.sigma_v = w.sigma_a = 0.0
                w.tau_base = (inp.motors[self.crank_id].tau_nm,
                              inp.motors[self.palm_id].tau_nm)
                w.contact_ticks = 0
                w.stall_t_ns = t
            return self._pos(ref, dref, p.kp_hold, p.kd_hold)
        # approach: slow and soft; contact = torque residual against the free-motion torque
        s, sv, sa, done = self._sigma(w, p.approach_s)
        r0, r1, k0, k1 = self._table(self.approach).at_slope(s)
        ref = (r0, r1)
        dref = (k0 * sv, k1 * sv)
        settle = (t - w.stall_t_ns) / NS > 0.3
        if not settle:
            w.tau_base = (inp.motors[self.crank_id].tau_nm, inp.motors[self.palm_id].tau_nm)
        res = max(abs(inp.motors[self.crank_id].tau_nm - w.tau_base[0]),
                  abs(inp.motors[self.palm_id].tau_nm - w.tau_base[1]))
        n = w.contact_ticks + 1 if (settle and res > p.contact_tau_nm) else 0
        w.sigma, w.sigma_v, w.sigma_a, w.contact_ticks = s, sv, sa, n
        if n >= p.contact_ticks:
            # the object lies flat at contact: where the arc touches it is well determined
            c0, d0 = self.contact_at_rest(q)
            self._go(w, t, "tilt", f"contact: torque residual {res:.2f} Nm, "
                     f"delta0 {1000 * d0:.1f} mm", events, q_from=q, stall_t_ns=t,
                     stall_q=float(q[1]), invalid_ticks=0, unloaded_ticks=0,
                     fc_low_ticks=0, contact0=(c0, d0), theta_est=0.0, delta_est=d0)
            return self._pos(q, _ZERO2, p.kp_hold, p.kd_hold)
        if done:
            self._go(w, t, "stopping", "approach finished without contact", events,
                     q_from=q)
        return self._pos(ref, dref, p.kp_approach, p.kd_approach)

    def _tilt(self, w: _Work, inp: ControllerInputs, q: np.ndarray,
              events: list[Event], elapsed: float) -> dict[int, MotorCommand]:
        p, t = self.p, inp.t_ns
        # ramp from where contact happened onto the planned path; it waits while the plan's
        # tilt leads the estimated one by more than track_lead_rad (the object lags the palm)
        # (stage "wait"; it goes on once the lead is back under three quarters of the bound)
        s, sv, sa, done = self._sigma(w, p.tilt_s)
        waits = False
        if s > 0.1:
            lead = self._tilt_theta(s) - w.theta_est
            waits = lead > p.track_lead_rad or (w.stage == "wait"
                                                and lead > 0.75 * p.track_lead_rad)
        if waits:
            if w.stage != "wait":
                w.stage = "wait"
                events.append(Event(t, "tracking", "tilt", "tilt", (
                    f"tracking: the plan's tilt {math.degrees(self._tilt_theta(s)):.1f} deg "
                    f"leads the estimate {math.degrees(w.theta_est):.1f} deg: the ramp "
                    "waits")))
            s, sv, sa, done = w.sigma, 0.0, 0.0, False
        elif w.stage == "wait":
            w.stage = ""
            events.append(Event(t, "tracking", "tilt", "tilt",
                                "tracking: the object caught up, the ramp goes on"))
        wt = s / 0.1
        wt = wt if wt < 1.0 else 1.0                     # min(1.0, s / 0.1)
        f0, f1 = w.q_from
        a0, a1, k0, k1 = self._tilt_table.at_slope(s)
        ref = ((1.0 - wt) * f0 + wt * a0, (1.0 - wt) * f1 + wt * a1)
        dref = (k0 * sv, k1 * sv)
        invalid = w.invalid_ticks
        # motion mode: the palm follows its plan whatever the object does, so the encoders
        # alone cannot tell a palm in free air (the object left behind) from one that tilts the
        # object; the motors' torques can: the palm's push at C along its normal, from the
        # torques above their free-motion level at the slam (tau = J^T f)
        pressing = math.inf
        if p.mode == "motion" and s > 0.1:
            pressing = self.press_force_n(q, w.theta_est,
                                          (inp.motors[self.crank_id].tau_nm - w.tau_base[0],
                                           inp.motors[self.palm_id].tau_nm - w.tau_base[1]))
        unloaded = w.unloaded_ticks + 1 if pressing < p.unload_force_n else 0
        w.sigma, w.sigma_v, w.sigma_a, w.unloaded_ticks = s, sv, sa, unloaded
        # model-free backup: the palm motor stops following its ramp
        err = abs(ref[1] - q[1])
        if abs(q[1] - w.stall_q) > p.stall_progress_rad:
            w.stall_t_ns = t
            w.stall_q = float(q[1])
        stalled = err > p.stall_error_rad and (t - w.stall_t_ns) / NS > p.stall_window_s
        reason = ""
        if w.delta_est <= p.eot_delta_m and w.theta_est > 0.5 * self.theta_target:
            reason = f"end of tilt: delta {1000 * w.delta_est:.1f} mm"
        elif w.theta_est >= self.theta_target + p.eot_theta_margin_rad:
            reason = f"end of tilt: theta {math.degrees(w.theta_est):.1f} deg past target"
        elif stalled and w.theta_est < 0.8 * self.theta_target:
            self._go(w, t, "stopping", f"stalled at theta {math.degrees(w.theta_est):.1f}"
                     f" deg of {math.degrees(self.theta_target):.1f}: too heavy or jammed",
                     events, q_from=q)
            return self._pos(q, _ZERO2, p.kp_hold, p.kd_hold)
        elif stalled:
            reason = "end of tilt: stall (palm motor stopped following)"
        elif done:
            reason = "end of tilt: ramp complete"
        if invalid > p.invalid_ticks_max:
            why = "lost load: no tangency for the estimate"
            if w.theta_est < -math.radians(0.5):
                # an overhanging object pushed low turns back until its wall side lies on the
                # wall and wedges between wall and palm, lifted off the table
                why += (f" (the object turned back towards the wall, theta "
                        f"{math.degrees(w.theta_est):.1f} deg)")
            self._go(w, t, "stopping", why, events, q_from=q)
            return self._pos(q, _ZERO2, p.kp_hold, p.kd_hold)
        if unloaded > p.unload_ticks_max:
            self._go(w, t, "stopping", f"lost load: the palm pushes {pressing:.1f} N "
                     f"into the object (the palm left the object)", events, q_from=q)
            return self._pos(q, _ZERO2, p.kp_hold, p.kd_hold)
        if elapsed > p.timeout_tilt_s:
            self._go(w, t, "stopping", "tilt timeout", events, q_from=q)
            return self._pos(q, _ZERO2, p.kp_hold, p.kd_hold)
        if self._margins is not None and invalid == 0 and not reason:
            # the margin watch: the estimate against the paper's force-closure map
            m = self._margins.at(w.theta_est, w.delta_est)
            if m < p.fc_watch_margin:
                where = (f"at theta {math.degrees(w.theta_est):.1f} deg, delta "
                         f"{1000 * w.delta_est:.1f} mm")
                if w.fc_low_ticks == 0:
                    events.append(Event(t, "margin", "tilt", "tilt", (
                        f"force-closure margin {m:.3f} below {p.fc_watch_margin:.3f} {where}")))
                w.fc_low_ticks += 1
                if w.fc_low_ticks > p.fc_watch_ticks:
                    self._go(w, t, "stopping", f"force-closure margin lost: {m:.3f} {where} "
                             f"for {w.fc_low_ticks} ms", events, q_from=q)
                    return self._pos(q, _ZERO2, p.kp_hold, p.kd_hold)
            elif w.fc_low_ticks:
                events.append(Event(t, "margin", "tilt", "tilt",
                                    f"force-closure margin {m:.3f}: recovered"))
                w.fc_low_ticks = 0
        if reason:
            end = (round(w.theta_est, 4), round(float(q[0]), 4), round(float(q[1]), 4))
            self.tuck_plan(*end)
            # corner tuck: straight onto the planned path (blended from where the tilt ended)
            stage = "y" if self.tuck_style == "press" else "tip"
            self._go(w, t, "tuck", reason, events, stage=stage, tilt_end=end, eot_t_ns=t,
                     eot_reason=reason, q_from=q)
            return self._pos(q, _ZERO2, p.kp_hold, p.kd_hold)
        if p.mode == "motion":
            # both motors on the path; the crank's reference sits a little into the object so
            # the position loop presses with about press_tau_nm when the palm is blocked
            ref = (ref[0] + self.press_sign * p.press_tau_nm / p.kp_hold, ref[1] + 0.0)
            return self._pos(ref, dref, p.kp_hold, p.kd_hold)
        press = self._press_cmd
        if press is None or press[0] is not p:
            press = self._press_cmd = (p, MotorCommand(0.0, 0.0, 0.0, 0.0,
                                                       self.press_sign * p.press_tau_nm))
        # the crank presses; the palm on its ramp (_pos's palm command)
        return {self.crank_id: press[1],
                self.palm_id: _command(float(ref[1]), float(dref[1]), p.kp_hold, p.kd_hold,
                                       0.0)}

    def _carry(self, w: _Work, inp: ControllerInputs, q: np.ndarray,
               events: list[Event], elapsed: float) -> dict[int, MotorCommand]:
        """tuck, lift and release: follow planned paths (the first tuck segment pressing)."""
        p, t = self.p, inp.t_ns
        phase = w.phase
        tuck_y = phase == "tuck" and w.stage == "y"
        tuck_tip = phase == "tuck" and w.stage == "tip"
        if tuck_y:
            path, dur, timeout = self.tuck_plan(*w.tilt_end), p.tuck_s, p.timeout_tuck_s
        else:
            tt, lf = self.tip_plan(*w.q_from)
            if phase == "tuck":
                dur = p.corner_tuck_s if self.tuck_style in ("corner", "waypoints") \
                    else p.tuck_tip_s
                path, timeout = tt, p.timeout_tuck_s
            else:
                path, dur, timeout = lf, p.lift_s, p.timeout_lift_s
        if elapsed > timeout:
            self._go(w, t, "stopping", f"{phase} timeout", events, q_from=q)
            return self._pos(q, _ZERO2, p.kp_hold, p.kd_hold)
        s, sv, sa, done = self._sigma(w, dur)
        tb = self._table(path)
        if phase == "release":
            r0, r1, k0, k1 = tb.at_slope(1.0 - s)
            dref = (-k0 * sv, -k1 * sv)
        else:
            r0, r1, k0, k1 = tb.at_slope(s)
            dref = (k0 * sv, k1 * sv)
        ref = (r0, r1)
        if tuck_tip:
            # blend from where the first segment really ended onto the planned path
            wt = min(1.0, s / 0.2)
            f0, f1 = w.q_from
            ref = ((1.0 - wt) * f0 + wt * ref[0], (1.0 - wt) * f1 + wt * ref[1])
        w.sigma, w.sigma_v, w.sigma_a = s, sv, sa
        # _pos's two commands, the crank's made as the phase wants it
        kp, kd = p.kp_hold, p.kd_hold
        if tuck_y:
            # keep pressing with the crank (as in the motion-force tilt) while the palm turns,
            # so the palm stays on the object as its contact slides round the corner
            press = self._tuck_press
            if press is None or press[0] is not p:
                press = self._tuck_press = (p, _command(0.0, 0.0, 0.0, 0.0,
                                                        self.press_sign * p.tuck_press_tau_nm))
            crank = press[1]
        elif tuck_tip and self.tuck_style == "corner" and p.corner_press_tau_nm > 0.0:
            # corner tuck: the crank's reference a little into the object, so the position loop
            # keeps the face on D with about corner_press_tau_nm
            sign = self._corner_sign(path, s)
            crank = _command(float(ref[0]) + sign * p.corner_press_tau_nm / kp,
                             float(dref[0]), kp, kd, 0.0)
        else:
            crank = _command(float(ref[0]), float(dref[0]), kp, kd, 0.0)
        cmds = {self.crank_id: crank,
                self.palm_id: _command(float(ref[1]), float(dref[1]), kp, kd, 0.0)}
        if done:
            if tuck_y:
                qe = (round(float(q[0]), 4), round(float(q[1]), 4))
                w.stage = "tip"
                w.sigma = w.sigma_v = w.sigma_a = 0.0
                w.q_from = qe
                w.t_phase_ns = t
                events.append(Event(t, "transition", "tuck", "tuck", "turned about Y; now "
                                    "about the tip"))
            elif phase == "tuck":
                self._go(w, t, "lift", "tuck complete", events, q_from=w.q_from)
            elif phase == "lift":
                self._go(w, t, "hold", "lift complete: holding the object", events,
                         q_hold=tuple(ref), q_from=w.q_from)
            else:
                self._go(w, t, "idle", "released", events, q_hold=tuple(ref))
        return cmds
