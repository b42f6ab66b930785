"""Teleoperation around the pick: jogs, the jog modes and phase transitions by hand.

:class:`ManualController` wraps a :class:`~tiltd.control.controller.PickController` with the
same pure-step protocol (``initial_state(inputs)``, ``make_inputs(t_ns, motors, command)``,
``step(state, inputs) -> (state, outputs)``; frozen records with ``to_dict``/``from_dict``, so
``tiltd replay --check`` rebuilds and checks it like the pick). Without teleop commands it is
the pick controller: its step runs and its outputs pass through unchanged.

Motor numbering. The paper's motor 1 is position-controlled and motor 2 is the constant-torque
presser during the tilt. In the pick (``tiltd/data/robots/default.toml``) the motor with role
``palm`` follows the planned ramp and the motor with role ``crank`` presses: so paper motor 1 =
role ``palm`` (CAN id 1 on the default robot), paper motor 2 = role ``crank`` (CAN id 2). The
mapping is by role (``PickController.palm_id`` / ``crank_id``), not by id.

The daemon hands over typed operator commands (:class:`tiltd.control.types.OperatorCommand`):
``jog`` (axes ``m1_pos``, ``m2_torque``, ``m2_pos``; the delta already in rad or N m) and
``mode`` (``pos_t``, ``pos_pos`` or ``toggle``). Either puts the wrapper in
its ``teleop`` phase (the operator owns the motors; the pick's step is not run):
POS-T: motor 1 position held with kp 100 / kd 2.4 at its reference, motor 2 a constant torque
t_ff (kp = kd = 0); POS-POS: both positions held. On entering teleop the references are where
the motors are and t_ff is motor 2's measured torque (no step). Every result is clamped to the
robot's joint limits and the firmware profile's ranges, then by the pick's ``clip_command``.

Phase names by hand (``slam``, ``tilt``, ``tuck``, ``lift``, ``hold``, ``idle``, ``teleop``,
``next``): the pick controller has no public command for them, so the wrapper hands back to it
by giving its public step a :class:`ControllerState` in that phase, built the way the pick's own
transitions build it (a hand ``slam`` is the pick's slam whose contact hands over to teleop;
a hand ``tuck`` is the pick's tuck whose end hands over to teleop until ``lift``). A hand
``lift`` (after a tuck) is the pick's lift from where the motors are: as planned when its first
reference is within one torque-limited step of them, else run in a frame shifted by the rest of
the gap (``ManualState.lift_offset``: the pick sees its inputs' angles minus it, its references
get it back), refused when that lift would leave the limits or hit the table or the wall.
``abort`` and ``estop`` always reach the pick's safe stops (from teleop: its ``stopping`` phase
holding where the motors are, and its ``estop``).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from tiltd.control.controller import PickController
from tiltd.control.phases import PickParams, clip_command
from tiltd.control.plan import JointPath, PickPlanner
from tiltd.control.types import ControllerInputs, ControllerState, Event, OperatorCommand
from tiltd.motor.codec.types import MotorCommand

TELEOP = "teleop"
JOG_MODES = ("pos_t", "pos_pos")
JOG_AXES = ("m1_pos", "m2_torque", "m2_pos")
HAND_PHASES = ("slam", "tilt", "tuck", "lift", "hold", "idle", "teleop", "next")
# a hand lift refuses a start whose lift would take the palm further than this into the table
# or the wall (the tuck ends with the tail on the table: a few mm of measured overlap is contact)
LIFT_TABLE_SLACK_M = 0.005
LIFT_CHECK_SAMPLES = 21       # samples of the lift checked on the command's tick (~1 ms)
_SHIFTED = ("lift", "hold", "release")    # the pick's phases that run a shifted lift
_UNTUCKED = ("slam", "tilt", "idle", "stopped", "estop")    # no tuck since these
_NEXT = {"idle": "slam", "stopped": "slam", TELEOP: "tuck", "tilt": "tuck", "tuck": "lift",
         "lift": "hold"}


@dataclass(frozen=True, slots=True)
class ManualState:
    """The pick's state plus the operator's: jog mode, references, the hand-tilt estimate."""

    inner: ControllerState = field(default_factory=ControllerState)
    manual: bool = False          # True: phase "teleop", the operator owns the motors
    jog_mode: str = "pos_t"
    m1_ref_rad: float = 0.0       # paper motor 1 (role palm): position reference
    m2_ref_rad: float = 0.0       # paper motor 2 (role crank): position reference (POS-POS)
    m2_tau_nm: float = 0.0        # paper motor 2: constant torque (POS-T)
    hand_slam: bool = False       # a slam started by hand: its contact hands over to teleop
    hand_tuck: bool = False       # a tuck started by hand: its end waits for "phase lift"
    has_contact: bool = False     # contact0 known: the tilt estimate runs in teleop
    contact0: tuple[float, float] = (0.0, 0.0)
    theta_est: float = 0.0
    delta_est: float = 0.0
    jogs: int = 0                 # jogs applied
    tucked: bool = False          # the pick has tucked since its last slam: a hand lift may start
    # a hand lift from where the motors are: the pick's planned lift runs in a frame shifted by
    # this much (crank, palm rad; its inputs' angles minus it, its references plus it)
    lift_offset: tuple[float, float] = (0.0, 0.0)

    def to_dict(self) -> dict[str, Any]:
        d = {f: getattr(self, f) for f in self.__dataclass_fields__  # type: ignore[attr-defined]
             if f != "inner"}
        d["contact0"] = list(self.contact0)
        d["lift_offset"] = list(self.lift_offset)
        d["inner"] = self.inner.to_dict()
        return d

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> ManualState:
        # fields added later (tucked, lift_offset) default when an older log lacks them
        kw = {f: d[f] for f in cls.__dataclass_fields__  # type: ignore[attr-defined]
              if f != "inner" and f in d}
        kw["contact0"] = tuple(kw["contact0"])
        if "lift_offset" in kw:
            kw["lift_offset"] = tuple(kw["lift_offset"])
        return cls(inner=ControllerState.from_dict(dict(d["inner"])), **kw)


class _StateSlots:
    """:class:`ManualState`'s slots, writable: :func:`_with_inner` fills one with plain
    attribute stores and then gives it the class (the same layout, so CPython allows the
    class change; the frozen class's ``__setattr__`` is never called)."""

    __slots__ = ManualState.__slots__  # type: ignore[attr-defined]


_new = object.__new__


def _with_inner(st: ManualState, inner: ControllerState) -> ManualState:
    """``replace(st, inner=inner)`` (every tick): the same object, the other fields copied by
    plain attribute stores (every field of ``ManualState`` written out; a test checks it)."""
    out = _new(_StateSlots)
    out.inner = inner
    out.manual = st.manual
    out.jog_mode = st.jog_mode
    out.m1_ref_rad = st.m1_ref_rad
    out.m2_ref_rad = st.m2_ref_rad
    out.m2_tau_nm = st.m2_tau_nm
    out.hand_slam = st.hand_slam
    out.hand_tuck = st.hand_tuck
    out.has_contact = st.has_contact
    out.contact0 = st.contact0
    out.theta_est = st.theta_est
    out.delta_est = st.delta_est
    out.jogs = st.jogs
    out.tucked = st.tucked
    out.lift_offset = st.lift_offset
    out.__class__ = ManualState
    return out


@dataclass(frozen=True, slots=True)
class ManualOutputs:
    """The pick's outputs plus the jog mode (``jog_mode`` goes out in telemetry)."""

    commands: dict[int, MotorCommand]
    phase: str
    theta_rad: float
    delta_m: float
    estimate_valid: bool
    events: tuple[Event, ...] = ()
    jog_mode: str = "pos_t"

    def to_dict(self) -> dict[str, Any]:
        return {"commands": {str(k): v.to_dict() for k, v in self.commands.items()},
                "phase": self.phase, "theta_rad": self.theta_rad, "delta_m": self.delta_m,
                "estimate_valid": self.estimate_valid,
                "events": [e.to_dict() for e in self.events], "jog_mode": self.jog_mode}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> ManualOutputs:
        return cls({int(k): MotorCommand(**v) for k, v in d["commands"].items()}, d["phase"],
                   float(d["theta_rad"]), float(d["delta_m"]), bool(d["estimate_valid"]),
                   tuple(Event.from_dict(e) for e in d["events"]), str(d["jog_mode"]))


class _OutputSlots:
    """:class:`ManualOutputs`'s slots, writable (as :class:`_StateSlots`)."""

    __slots__ = ManualOutputs.__slots__  # type: ignore[attr-defined]


def _outputs(commands: dict[int, MotorCommand], phase: str, theta_rad: float, delta_m: float,
             estimate_valid: bool, events: tuple[Event, ...], jog_mode: str) -> ManualOutputs:
    """``ManualOutputs(...)`` for the tick, made as :func:`_with_inner` makes the state."""
    out = _new(_OutputSlots)
    out.commands = commands
    out.phase = phase
    out.theta_rad = theta_rad
    out.delta_m = delta_m
    out.estimate_valid = estimate_valid
    out.events = events
    out.jog_mode = jog_mode
    out.__class__ = ManualOutputs
    return out


def _clamp(x: float, lo: float, hi: float) -> float:
    return min(hi, max(lo, x))


def _plus(q: tuple[float, ...], off: tuple[float, float]) -> tuple[float, float]:
    return (q[0] + off[0], q[1] + off[1])


class ManualController:
    """Jogs and hand phases around one ``PickController`` (``inner``, read-only here)."""

    def __init__(self, inner: PickController, *,
                 p_range_rad: Mapping[int, tuple[float, float]] | None = None,
                 t_range_nm: Mapping[int, tuple[float, float]] | None = None) -> None:
        """``p_range_rad`` / ``t_range_nm``: the firmware profiles' command ranges per motor id
        (``FirmwareProfile.range_of("p_rad")`` / ``("t_ff_nm")``); they narrow the joint
        limits and the rated torque."""
        self.inner = inner
        self.m1_id = inner.palm_id         # paper motor 1: position-controlled
        self.m2_id = inner.crank_id        # paper motor 2: the presser
        p = inner.p
        kin = inner.kin
        ranges = {inner.crank_id: (float(kin.q_min[0]), float(kin.q_max[0])),
                  inner.palm_id: (float(kin.q_min[1]), float(kin.q_max[1]))}
        for mid, (lo, hi) in (p_range_rad or {}).items():
            a, b = ranges[mid]
            ranges[mid] = (max(a, lo), min(b, hi))
        self.q_range = ranges
        self.t_range = {mid: (-p.torque_limit_nm, p.torque_limit_nm) for mid in ranges}
        # the hand lift's check: the planner's, with a negative clearance (contact is no fault)
        self._lift_planner = PickPlanner(kin, inner.geom, clearance_m=-LIFT_TABLE_SLACK_M)
        for mid, (lo, hi) in (t_range_nm or {}).items():
            a, b = self.t_range[mid]
            self.t_range[mid] = (max(a, lo), min(b, hi))

    def __getattr__(self, name: str) -> Any:
        # the pick's read-only attributes (robot, kin, geom, p, theta_target, replay_factory..)
        if name == "inner":
            raise AttributeError(name)
        return getattr(self.inner, name)

    @property
    def replay_factory(self) -> str | None:
        """Replay factory name (``tiltd.record.service.REPLAY_FACTORIES``): the pick's default
        (None) unless the pick runs another tilt mode than the default one."""
        if self.inner.p.mode == PickParams().mode:
            return None
        return f"pick-{self.inner.p.mode}"

    def with_inner(self, inner: PickController) -> ManualController:
        """The same wrapper around another pick controller (e.g. another tilt mode)."""
        m = ManualController.__new__(ManualController)
        m.__dict__.update(self.__dict__)
        m.inner = inner
        return m

    # ------------------------------------------------------------------ protocol
    def initial_state(self, inputs: ControllerInputs) -> ManualState:
        inner = self.inner.initial_state(inputs)
        return ManualState(inner=inner, m1_ref_rad=inner.q_hold[1], m2_ref_rad=inner.q_hold[0])

    def make_inputs(self, t_ns: int, motors: Mapping[int, Any], command: Any | None
                    ) -> ControllerInputs:
        return self.inner.make_inputs(t_ns, motors, command)

    def step(self, st: ManualState, inp: ControllerInputs
             ) -> tuple[ManualState, ManualOutputs]:
        """One tick. Pure: same (state, inputs) in, same (state, outputs) out."""
        events: list[Event] = []
        op = inp.command
        cmd = None if op is None else str(op)
        pass_on: str | None = None           # what the pick's step gets this tick
        if op is None or cmd is None:
            pass
        elif op.name in ("jog", "mode"):
            st = self._manual_command(st, inp, op, events)
        elif cmd in HAND_PHASES:
            st, pass_on = self._hand_phase(st, inp, cmd, events)
        elif st.manual:
            st, pass_on = self._leave_manual(st, inp, cmd, events)
        else:
            pass_on = cmd
        if st.manual:
            st, mout = self._teleop(st, inp, events)
            if mout is not None:
                return st, mout
        st, out = self._inner_step(st, inp if pass_on is None and op is None else replace(
            inp, command=None if pass_on is None else OperatorCommand(pass_on)))
        inner = st.inner
        events.extend(out.events)
        if out.phase == "tuck":
            if not st.tucked:
                st = replace(st, tucked=True)
        elif out.phase in _UNTUCKED and st.tucked:
            st = replace(st, tucked=False)
        if st.hand_slam and out.phase == "tilt":
            # contact found by a hand slam: the operator tilts (both motors held where they are)
            st = self._enter(st, inp, "pos_pos", events, "contact: the operator tilts")
            st = replace(st, has_contact=True, contact0=inner.contact0,
                         theta_est=inner.theta_est, delta_est=inner.delta_est)
        elif st.hand_slam and out.phase != "slam":
            st = replace(st, hand_slam=False)
        if st.hand_tuck and out.phase == "lift":
            # a tuck by hand ends by hand: hold until the operator lifts, on the tuck's last
            # references (the crank still pressing the block: no force step at the hand-over)
            st = self._enter(st, inp, "pos_pos", events, "tuck complete: the operator lifts")
            st = replace(st, m1_ref_rad=_clamp(out.commands[self.m1_id].p_rad,
                                               *self.q_range[self.m1_id]),
                         m2_ref_rad=_clamp(out.commands[self.m2_id].p_rad,
                                           *self.q_range[self.m2_id]))
        if st.hand_tuck and out.phase != "tuck":
            st = replace(st, hand_tuck=False)
        return st, _outputs(out.commands, TELEOP if st.manual else out.phase,
                            out.theta_rad, out.delta_m, out.estimate_valid,
                            tuple(events), st.jog_mode)

    def _inner_step(self, st: ManualState, inp: ControllerInputs
                    ) -> tuple[ManualState, Any]:
        """The pick's step; after a hand lift from off its planned start, in the lift's frame."""
        off = st.lift_offset
        if off == (0.0, 0.0):
            inner, out = self.inner.step(st.inner, inp)
            return _with_inner(st, inner), out
        by_id = {self.inner.crank_id: off[0], self.inner.palm_id: off[1]}
        seen = {k: replace(m, q_rad=m.q_rad - by_id[k]) for k, m in inp.motors.items()}
        inner, out = self.inner.step(st.inner, replace(inp, motors=seen))
        p = self.inner.p
        cmds = {k: clip_command(replace(c, p_rad=c.p_rad + by_id[k]),
                                *self.q_range[k], p, inp.motors[k].q_rad,
                                inp.motors[k].dq_rad_s) for k, c in out.commands.items()}
        out = replace(out, commands=cmds)
        if inner.phase not in _SHIFTED:
            # the shifted lift is over (released, stopped, e-stopped): its held angles back in
            # the motors' own frame, so what follows (reset, pick) starts from real angles
            inner = replace(inner, q_hold=_plus(inner.q_hold, off),
                            q_from=_plus(inner.q_from, off))
            off = (0.0, 0.0)
        return replace(st, inner=inner, lift_offset=off), out

    # ------------------------------------------------------------------ teleop phase
    def _q(self, inp: ControllerInputs) -> np.ndarray:
        """(crank, palm) measured angles, the order of the pick's state tuples."""
        return np.array([inp.motors[self.inner.crank_id].q_rad,
                         inp.motors[self.inner.palm_id].q_rad])

    def _enter(self, st: ManualState, inp: ControllerInputs, mode: str | None,
               events: list[Event], reason: str) -> ManualState:
        if st.manual:
            return st
        m1, m2 = inp.motors[self.m1_id], inp.motors[self.m2_id]
        events.append(Event(inp.t_ns, "transition", st.inner.phase, TELEOP, reason))
        return replace(st, manual=True, jog_mode=mode or st.jog_mode, m1_ref_rad=m1.q_rad,
                       m2_ref_rad=m2.q_rad, m2_tau_nm=_clamp(m2.tau_nm, *self.t_range[self.m2_id]),
                       hand_slam=False)

    def _refuse(self, st: ManualState, t_ns: int, events: list[Event], reason: str) -> None:
        phase = TELEOP if st.manual else st.inner.phase
        events.append(Event(t_ns, "refused", phase, phase, reason))

    def _manual_command(self, st: ManualState, inp: ControllerInputs, op: OperatorCommand,
                        events: list[Event]) -> ManualState:
        t = inp.t_ns
        cmd = str(op)
        if st.inner.phase in ("estop", "stopping") and not st.manual:
            self._refuse(st, t, events, f"{cmd} not allowed in {st.inner.phase}; reset first")
            return st
        if op.name == "mode":
            want = op.mode or "toggle"
            if want not in (*JOG_MODES, "toggle"):
                self._refuse(st, t, events, f"unknown jog mode {want!r}")
                return st
            st = self._enter(st, inp, None, events, f"operator {cmd}")
            if want == "toggle":
                want = "pos_pos" if st.jog_mode == "pos_t" else "pos_t"
            m2 = inp.motors[self.m2_id]
            if want == "pos_pos" and st.jog_mode != "pos_pos":
                st = replace(st, m2_ref_rad=_clamp(m2.q_rad, *self.q_range[self.m2_id]))
            elif want == "pos_t" and st.jog_mode != "pos_t":
                st = replace(st, m2_tau_nm=_clamp(m2.tau_nm, *self.t_range[self.m2_id]))
            return replace(st, jog_mode=want)
        axis, delta = op.axis, op.delta
        if axis not in JOG_AXES or not math.isfinite(delta):
            self._refuse(st, t, events, f"malformed jog {cmd!r}")
            return st
        need = {"m2_torque": "pos_t", "m2_pos": "pos_pos"}.get(axis)
        mode_now = st.jog_mode
        if need is not None and mode_now != need:
            self._refuse(st, t, events, f"{axis} jogs need {need} mode (now {mode_now})")
            return st
        st = self._enter(st, inp, None, events, f"operator jog {axis}")
        if axis == "m1_pos":
            v, lim, name = st.m1_ref_rad + delta, self.q_range[self.m1_id], "m1_ref_rad"
        elif axis == "m2_pos":
            v, lim, name = st.m2_ref_rad + delta, self.q_range[self.m2_id], "m2_ref_rad"
        else:
            v, lim, name = st.m2_tau_nm + delta, self.t_range[self.m2_id], "m2_tau_nm"
        c = _clamp(v, *lim)
        if c != v:
            events.append(Event(t, "limit", TELEOP, TELEOP, f"{axis} clamped to {c:+.4f} "
                                f"(limits {lim[0]:+.4f} .. {lim[1]:+.4f})"))
        st = replace(st, jogs=st.jogs + 1)
        if name == "m1_ref_rad":
            return replace(st, m1_ref_rad=c)
        if name == "m2_ref_rad":
            return replace(st, m2_ref_rad=c)
        return replace(st, m2_tau_nm=c)

    def _teleop(self, st: ManualState, inp: ControllerInputs, events: list[Event]
                ) -> tuple[ManualState, ManualOutputs | None]:
        """The operator's commands; None (and teleop left) when the speed guard tripped."""
        inner, p = self.inner, self.inner.p
        q = self._q(inp)
        speed = max(abs(s.dq_rad_s) for s in inp.motors.values())
        if speed > p.guard_speed_rad_s:
            st, _ = self._leave_manual(st, inp, "abort", events,
                                       f"guard: motor speed {speed:.1f} rad/s in teleop")
            return st, None                 # the caller steps the pick's controlled stop
        valid = False
        if st.has_contact:
            th, de, valid = inner._estimate(q, st.theta_est, st.contact0[1], st.contact0[0])
            st = replace(st, theta_est=th, delta_est=de)
        cmds = {self.m1_id: MotorCommand(st.m1_ref_rad, 0.0, p.kp_hold, p.kd_hold, 0.0)}
        if st.jog_mode == "pos_t":
            cmds[self.m2_id] = MotorCommand(0.0, 0.0, 0.0, 0.0, st.m2_tau_nm)
        else:
            cmds[self.m2_id] = MotorCommand(st.m2_ref_rad, 0.0, p.kp_hold, p.kd_hold, 0.0)
        cmds = {k: clip_command(c, *self.q_range[k], p, inp.motors[k].q_rad,
                                inp.motors[k].dq_rad_s) for k, c in cmds.items()}
        return st, ManualOutputs(cmds, TELEOP, st.theta_est, st.delta_est, valid,
                                 tuple(events), st.jog_mode)

    # ------------------------------------------------------------------ hand phases
    def _inject(self, st: ManualState, inp: ControllerInputs, phase: str, events: list[Event],
                reason: str, **kw: Any) -> ManualState:
        """Give the pick's step a state in ``phase`` (its own transitions' fields)."""
        src = TELEOP if st.manual else st.inner.phase
        events.append(Event(inp.t_ns, "transition", src, phase, reason))
        off = kw.pop("lift_offset", (0.0, 0.0))
        inner = replace(st.inner, phase=phase, stage=str(kw.pop("stage", "")),
                        t_phase_ns=inp.t_ns, sigma=0.0, sigma_v=0.0, sigma_a=0.0, **kw)
        return replace(st, inner=inner, manual=False, hand_slam=False, hand_tuck=False,
                       lift_offset=off)

    def _leave_manual(self, st: ManualState, inp: ControllerInputs, cmd: str,
                      events: list[Event], reason: str = "") -> tuple[ManualState, str | None]:
        """A pick command while in teleop: the pick's safe stops, or hand back to it."""
        q = tuple(float(x) for x in self._q(inp))
        if cmd == "estop":
            return replace(st, manual=False), "estop"
        if cmd == "abort":
            return self._inject(st, inp, "stopping", events, reason or "operator abort",
                                q_from=q), None
        if cmd in ("reset", "pick"):
            st = self._inject(st, inp, "idle", events, f"operator {cmd}: teleop ends",
                              q_hold=q)
            return st, ("pick" if cmd == "pick" else None)
        self._refuse(st, inp.t_ns, events, f"{cmd} not allowed in teleop")
        return st, None

    def _lift_offset(self, q: np.ndarray, q0: np.ndarray) -> tuple[float, float]:
        """(crank, palm) shift of a lift planned from ``q0`` when the motors are at ``q``: zero
        within one step ``torque_limit / kp_hold`` (what the hold gains reach within the
        torque bound; the pick's own lift steps off the tuck's press this way), else the part
        of the gap beyond that step."""
        p = self.inner.p
        step = p.torque_limit_nm / p.kp_hold
        gap = q - q0
        off = np.sign(gap) * np.maximum(0.0, np.abs(gap) - step)
        return (float(off[0]) + 0.0, float(off[1]) + 0.0)     # + 0.0: no -0.0 in the state

    def _lift_problem(self, planned: JointPath, off: tuple[float, float]) -> str:
        """Why the pick's lift shifted by ``off`` is unsafe ("" if it is not): joint limits,
        the parallelogram near its dead point, the palm driven into the table or the wall."""
        sig = np.linspace(0.0, 1.0, LIFT_CHECK_SAMPLES)
        q = np.array([planned.at(float(s)) for s in sig]) + np.array(off)[None, :]
        (lo_c, hi_c), (lo_p, hi_p) = (self.q_range[self.inner.crank_id],
                                      self.q_range[self.inner.palm_id])
        out = [f"lift sigma={s:.2f}: joint or profile limits {np.round(qi, 3).tolist()}"
               for s, qi in zip(sig, q, strict=True)
               if not (lo_c <= qi[0] <= hi_c and lo_p <= qi[1] <= hi_p)]
        out += self._lift_planner.check(JointPath("lift", sig, q, np.zeros(len(sig))),
                                        skip_object=True)
        return "; ".join(out[:2])

    def _hand_phase(self, st: ManualState, inp: ControllerInputs, name: str,
                    events: list[Event]) -> tuple[ManualState, str | None]:
        inner, t = self.inner, inp.t_ns
        ph = TELEOP if st.manual else st.inner.phase
        if name == "next":
            name = "lift" if ph == TELEOP and st.tucked else _NEXT.get(ph, "")
            if not name:
                self._refuse(st, t, events, f"no next phase by hand from {ph}")
                return st, None
        q = self._q(inp)
        qt = (float(q[0]), float(q[1]))
        if ph == "estop" and name != "idle":
            self._refuse(st, t, events, f"phase {name} not allowed in estop; reset first")
            return st, None
        if name == TELEOP:
            return self._enter(st, inp, None, events, "operator phase teleop"), None
        if name in ("idle", "hold"):
            if name == "hold" and ph == "lift":
                # held in the lift's frame (a shifted lift's release runs back along it)
                off = st.lift_offset
                return self._inject(st, inp, "hold", events, "operator hold", lift_offset=off,
                                    q_hold=(qt[0] - off[0], qt[1] - off[1])), None
            if ph in ("idle", "stopped", "estop", TELEOP, "hold"):
                return self._inject(st, inp, "idle", events, f"operator {name}: hold here",
                                    q_hold=qt), None
        elif name == "slam" and ph in ("idle", "stopped", TELEOP):
            if st.manual:
                st = self._inject(st, inp, "idle", events, "operator slam: teleop ends",
                                  q_hold=qt)
            return replace(st, hand_slam=True), "pick"
        elif name == "tilt" and ph == "slam" and st.hand_slam:
            return replace(st, hand_slam=False), None       # contact goes on to the pick's tilt
        elif name == "tilt" and ph == TELEOP and st.has_contact:
            return self._inject(st, inp, "tilt", events, "operator tilt", q_from=qt,
                                stall_t_ns=t, stall_q=qt[1], invalid_ticks=0,
                                contact0=st.contact0, theta_est=st.theta_est,
                                delta_est=st.delta_est), None
        elif name == "tuck" and ph in (TELEOP, "tilt"):
            theta = st.theta_est if st.manual else st.inner.theta_est
            if not (st.has_contact or ph == "tilt"):
                theta = inner.theta_target
            end = (round(theta, 4), round(qt[0], 4), round(qt[1], 4))
            inner.tuck_plan(*end)             # cached by value: a 60-point line, no search
            # the pick's own first tuck stage: press-and-turn about Y, or onto the corner tuck
            stage = "y" if getattr(inner, "tuck_style", "press") == "press" else "tip"
            st = self._inject(st, inp, "tuck", events, "operator tuck", stage=stage,
                              tilt_end=end, eot_t_ns=t, eot_reason="operator tuck", q_from=qt)
            return replace(st, hand_tuck=True), None
        elif name == "lift" and ph in (TELEOP, "tuck"):
            if not (ph == "tuck" or st.tucked):
                self._refuse(st, t, events, "lift by hand only after a tuck (none since the "
                             "last slam)")
                return st, None
            # the pick's own lift from this state; where its first reference lies further from
            # the motors than one torque-limited step, the lift runs moved (a shifted frame)
            # to start that step from them, towards its own start: no jump across the workspace
            planned = inner.tip_plan(*qt)[1]
            off = self._lift_offset(q, planned.q[0])
            problem = self._lift_problem(planned, off)
            if problem:
                self._refuse(st, t, events, f"lift from here refused: {problem}")
                return st, None
            return self._inject(st, inp, "lift", events, "operator lift", lift_offset=off,
                                q_from=(qt[0] - off[0], qt[1] - off[1])), None
        self._refuse(st, t, events, f"phase {name} not allowed in {ph}")
        return st, None
