"""Ground-truth observer of one pick: outcome, phase times, torques, end-of-tilt error.

``PickObserver`` is fed once per tick with what the controller said (phase and events, from
the daemon's ``TickRecord`` outputs), what the motors replied (``tau_nm``) and, when given,
the plant's ground truth (``PalmPlant.truth()``; never shown to the controller). It keeps the
figures the summary needs: success (the object lifted: off the table and the wall, resting
on the palm, in hold), phase start times and durations, peak motor torque per motor over the
pick and over the tilt, control updates in the tilt, and the end-of-tilt detection time
against ground truth.

The ground-truth end-of-tilt rule is the direct harness's (``tiltd_sim.campaign.run_pick``),
factored here as :func:`truth_eot_reached` and :class:`EotTruth` so both paths give the same
numbers: the truth reaches the end of tilt at the first tick after the tilt starts where the
true delta is at most ``eot_delta_m`` with theta past half the target, or theta is past the
target by the margin; when the controller detects first, the truth's crossing is
extrapolated from the true delta's rate over the last 30 samples (and, for a tilt that ends
early at a planned angle, the true theta's rate up to the target), and counts only when it
lies within 300 ms of the last sample: a tilt whose truth stalls short of its end has no
crossing to time (``eot_truth_s`` None).
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from typing import Any

PICK_PHASES = ("slam", "tilt", "tuck", "lift", "hold")
FAILED_PHASES = ("stopped", "estop")
EXTRAPOLATE_SAMPLES = 30
EXTRAPOLATE_HORIZON_NS = 300_000_000   # a crossing extrapolated further out is not timed
LIFT_HEIGHT_M = 0.06          # object COM above this (and no support contact): lifted


def truth_eot_reached(truth: Mapping[str, Any], theta_target_rad: float, eot_delta_m: float,
                      eot_theta_margin_rad: float) -> bool:
    """The harness's ground-truth end-of-tilt condition on one truth sample."""
    return eot_reached(float(truth["delta_m"]), float(truth["theta_rad"]), theta_target_rad,
                       eot_delta_m, eot_theta_margin_rad)


def eot_reached(delta_m: float, theta_rad: float, theta_target_rad: float, eot_delta_m: float,
                eot_theta_margin_rad: float) -> bool:
    """:func:`truth_eot_reached` on the sample's true delta and theta as floats."""
    return bool((delta_m <= eot_delta_m and theta_rad > 0.5 * theta_target_rad)
                or theta_rad >= theta_target_rad + eot_theta_margin_rad)


def lifted(phase: str, truth: Mapping[str, Any]) -> bool:
    """The harness's success rule: in hold, no table or wall contact, on the palm, raised."""
    return bool(phase == "hold" and float(truth["force_a_n"]) == 0.0
                and float(truth["force_b_n"]) == 0.0 and bool(truth["on_palm"])
                and float(truth["object_com_m"][1]) > LIFT_HEIGHT_M)


STOP_PHASES = ("stopping", "stopped", "estop")


def failure_of(success: bool, final_phase: str | None, events: Iterable[Mapping[str, Any]],
               truth: Mapping[str, Any] | None) -> dict[str, str | None]:
    """Why a pick failed: the event that ended it (the first transition into a stop, with the
    phase it left; not the stop's own "controlled stop complete"), else what the truth says
    of a pick that reached hold without carrying the object, else the phase it was still in.
    ``events``: dicts with ``from_phase``/``to_phase`` (or ``from``/``to``) and ``reason``.
    Both None for a success."""
    if success:
        return {"failure": None, "failure_phase": None}
    for e in events:
        to = e.get("to_phase", e.get("to"))
        if to in STOP_PHASES and e.get("kind", "transition") == "transition":
            return {"failure": str(e["reason"]),
                    "failure_phase": str(e.get("from_phase", e.get("from")))}
    if final_phase == "hold" and truth is not None:
        where = []
        if float(truth["force_a_n"]) > 0.0:
            where.append(f"on the table ({float(truth['force_a_n']):.1f} N at A)")
        if float(truth["force_b_n"]) > 0.0:
            where.append(f"on the wall ({float(truth['force_b_n']):.1f} N at B)")
        if not bool(truth["on_palm"]):
            where.append("off the palm")
        z = float(truth["object_com_m"][1])
        if z <= LIFT_HEIGHT_M:
            where.append(f"centre of mass {1000 * z:.0f} mm up (lifted: > "
                         f"{1000 * LIFT_HEIGHT_M:.0f})")
        return {"failure": "held but not carried: the object is " + ", ".join(where),
                "failure_phase": "hold"}
    return {"failure": f"no outcome: still in {final_phase} when the run ended",
            "failure_phase": final_phase}


def failures(records: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """The failed trials' reasons, phases and planned vs achieved tilt (a campaign's JSON)."""
    keys = ("trial", "seed", "failure", "failure_phase", "theta_planned_deg",
            "theta_achieved_deg", "theta_estimated_deg")
    return [{k: r.get(k) for k in keys} for r in records if not r["success"]]


class EotTruth:
    """When the truth reached the end of tilt (the rule of ``run_pick``), tick by tick."""

    def __init__(self, theta_target_rad: float, eot_delta_m: float,
                 eot_theta_margin_rad: float, ends_early: bool = False) -> None:
        self.theta_target_rad = theta_target_rad
        self.eot_delta_m = eot_delta_m
        self.eot_theta_margin_rad = eot_theta_margin_rad
        self.ends_early = ends_early          # the plan ends the tilt at an angle (theta)
        self.t_ns = -1                        # truth's end of tilt, -1 while unknown
        self.extrapolated = False
        self.unmeasured = False               # detected first, no near crossing to time
        self._samples: list[tuple[int, float, float]] = []   # (t_ns, delta, theta)

    @property
    def needs_truth(self) -> bool:
        return self.t_ns < 0 and not self.unmeasured

    def sample(self, t_ns: int, theta_rad: float, delta_m: float) -> None:
        """:meth:`update` for a tick after the tilt began and before the controller's
        detection, with its truth sample's theta and delta (floats)."""
        if self.t_ns >= 0 or self.unmeasured:
            return
        self._samples.append((t_ns, delta_m, theta_rad))
        if eot_reached(delta_m, theta_rad, self.theta_target_rad, self.eot_delta_m,
                       self.eot_theta_margin_rad):
            self.t_ns = t_ns

    def update(self, t_ns: int, truth: Mapping[str, Any] | None, tilt_started: bool,
               detected_t_ns: int) -> None:
        """One tick: ``truth`` (None when not sampled), whether the tilt has begun, and the
        controller's detection time (-1 before it)."""
        if self.t_ns >= 0 or self.unmeasured or not tilt_started:
            return
        if detected_t_ns < 0:
            if truth is not None:
                self.sample(t_ns, float(truth["theta_rad"]), float(truth["delta_m"]))
            return
        # detected before the truth crossed: when would it, at the truth's current rate?
        self.unmeasured = True
        if len(self._samples) <= EXTRAPOLATE_SAMPLES:
            return
        (t1, d1, h1), (t2, d2, h2) = self._samples[-EXTRAPOLATE_SAMPLES], self._samples[-1]
        whens = []
        rate = (d2 - d1) / (t2 - t1)
        if rate < 0 and not math.isnan(d2):
            whens.append(int(t2 + (self.eot_delta_m - d2) / rate))
        rate_th = (h2 - h1) / (t2 - t1)
        if self.ends_early and rate_th > 0:
            whens.append(int(t2 + (self.theta_target_rad + self.eot_theta_margin_rad - h2)
                             / rate_th))
        near = [w for w in whens if w - t2 < EXTRAPOLATE_HORIZON_NS]
        if near:
            self.t_ns = min(near)
            self.extrapolated = True
            self.unmeasured = False


@dataclass
class _Transition:
    t_ns: int
    from_phase: str
    to_phase: str
    reason: str


class PickObserver:
    """The summary of one pick from per-tick controller outputs, motor replies and truth."""

    def __init__(self, motor_ids: Iterable[int], theta_target_rad: float, eot_delta_m: float,
                 eot_theta_margin_rad: float, hold_s: float = 1.0,
                 ends_early: bool = False) -> None:
        self.motor_ids = tuple(int(m) for m in motor_ids)
        self.hold_ns = round(hold_s * 1e9)
        self.eot = EotTruth(theta_target_rad, eot_delta_m, eot_theta_margin_rad, ends_early)
        self.transitions: list[_Transition] = []
        self.refusals: list[str] = []
        self.phase = "idle"
        self.pick_t_ns = -1                   # the tick the pick began (transition to slam)
        self.detected_t_ns = -1
        self.eot_reason = ""
        self.hold_t_ns = -1
        self.end_t_ns = -1
        self.max_tau_nm = {m: 0.0 for m in self.motor_ids}
        self.max_tau_tilt_nm = {m: 0.0 for m in self.motor_ids}
        self.tilt_updates = 0
        self.ticks = 0
        self.truth_at_eot: dict[str, float] = {}
        self.theta_est_at_eot_rad = math.nan
        self.theta_target_rad = theta_target_rad
        self.theta_at_tilt_exit_rad = math.nan   # truth as the tilt ended (any next phase)
        self.last_truth: dict[str, Any] | None = None
        self.last_truth_t_ns = -1

    # ------------------------------------------------------------------ feeding
    @property
    def tilt_started(self) -> bool:
        return any(tr.to_phase == "tilt" for tr in self.transitions)

    def wants_truth(self) -> bool:
        """True when this tick's truth matters for the end-of-tilt rule (tilt, before it is
        known): the caller may sample truth sparsely otherwise."""
        return self.tilt_started and self.eot.needs_truth

    def on_tick(self, t_ns: int, phase: str, events: Iterable[Any],
                motors: Mapping[int, Any], truth: Mapping[str, Any] | None = None,
                theta_est_rad: float | None = None) -> None:
        """One tick. ``events`` have ``kind, from_phase, to_phase, reason`` (controller
        ``Event``s); ``motors`` map motor id to anything with ``tau_nm`` (replies);
        ``theta_est_rad`` is the controller's own estimate (kept at the end of tilt)."""
        self.ticks += 1
        for e in events:
            if e.kind == "refused":
                self.refusals.append(str(e.reason))
            if e.kind != "transition":
                continue
            self.transitions.append(_Transition(int(e.t_ns), e.from_phase, e.to_phase,
                                                str(e.reason)))
            if (e.from_phase == "tilt" and e.to_phase != "tilt" and truth is not None
                    and math.isnan(self.theta_at_tilt_exit_rad)):
                self.theta_at_tilt_exit_rad = float(truth["theta_rad"])
            if e.to_phase == "slam" and self.pick_t_ns < 0:
                self.pick_t_ns = int(e.t_ns)
            if (e.from_phase == "tilt" and e.to_phase == "tuck" and self.detected_t_ns < 0):
                self.detected_t_ns = int(e.t_ns)
                self.eot_reason = str(e.reason)
                if theta_est_rad is not None:
                    self.theta_est_at_eot_rad = float(theta_est_rad)
                if truth is not None:
                    self.truth_at_eot = {k: float(truth[k]) for k in
                                         ("theta_rad", "delta_m", "force_c_n")}
            if e.to_phase == "hold" and self.hold_t_ns < 0:
                self.hold_t_ns = int(e.t_ns)
        self.phase = phase
        if truth is not None:
            self.last_truth = dict(truth)
            self.last_truth_t_ns = t_ns
        self.eot.update(t_ns, truth, self.tilt_started, self.detected_t_ns)
        if phase in PICK_PHASES and self.pick_t_ns >= 0:
            for m in self.motor_ids:
                s = motors.get(m)
                if s is None:
                    continue
                tau = abs(float(s.tau_nm))
                self.max_tau_nm[m] = max(self.max_tau_nm[m], tau)
                if phase == "tilt":
                    self.max_tau_tilt_nm[m] = max(self.max_tau_tilt_nm[m], tau)
        if phase == "tilt":
            self.tilt_updates += 1
        self.end_t_ns = t_ns

    # ------------------------------------------------------------------ verdicts
    def done(self, t_ns: int) -> str:
        """Why the pick is over at ``t_ns`` ("" while it is not): held long enough, or the
        controller stopped (abort, guard, timeout) or is in its emergency stop."""
        if self.hold_t_ns >= 0 and t_ns - self.hold_t_ns >= self.hold_ns:
            return "held"
        if self.pick_t_ns >= 0 and self.phase in FAILED_PHASES:
            return f"controller {self.phase}"
        if self.pick_t_ns >= 0 and self.phase == "idle" and t_ns > self.pick_t_ns:
            return "controller idle"
        return ""

    def set_truth(self, t_ns: int, truth: Mapping[str, Any]) -> None:
        """A truth sample outside ``on_tick`` (the final one the verdict reads)."""
        self.last_truth = dict(truth)
        self.last_truth_t_ns = t_ns

    def tilt_success(self) -> bool:
        """The tilt reached its end: detected, with the true theta then past 90 % of the
        controller's estimate (the campaign's rule in ``tiltd_sim.campaign``)."""
        th = self.truth_at_eot.get("theta_rad", math.nan)
        return bool(self.eot_reason and not math.isnan(th)
                    and not math.isnan(self.theta_est_at_eot_rad)
                    and th > 0.9 * self.theta_est_at_eot_rad)

    def success(self) -> bool:
        return self.last_truth is not None and lifted(self.phase, self.last_truth)

    def summary(self) -> dict[str, Any]:
        """JSON-safe summary (times in s from the start of the pick)."""
        t0 = self.pick_t_ns

        def rel(t_ns: int) -> float | None:
            return None if t_ns < 0 or t0 < 0 else (t_ns - t0) / 1e9

        starts: dict[str, float] = {}
        order: list[tuple[str, int]] = []
        for tr in self.transitions:
            if tr.to_phase not in starts and t0 >= 0 and tr.t_ns >= t0:
                starts[tr.to_phase] = (tr.t_ns - t0) / 1e9
                order.append((tr.to_phase, tr.t_ns))
        durations: dict[str, float] = {}
        for i, (ph, t) in enumerate(order):
            end = order[i + 1][1] if i + 1 < len(order) else self.end_t_ns
            durations[ph] = (end - t) / 1e9
        err_ms = ((self.detected_t_ns - self.eot.t_ns) / 1e6
                  if self.detected_t_ns >= 0 and self.eot.t_ns >= 0 else None)
        last = self.transitions[-1].reason if self.transitions else ""
        truth = None if self.last_truth is None else _jsonable(self.last_truth)
        events = [{"t_s": rel(tr.t_ns), "from": tr.from_phase, "to": tr.to_phase,
                   "reason": tr.reason} for tr in self.transitions]
        th_end = self.truth_at_eot.get("theta_rad", self.theta_at_tilt_exit_rad)
        return {
            **failure_of(self.success(), self.phase, events, self.last_truth),
            "theta_planned_deg": math.degrees(self.theta_target_rad),
            "theta_achieved_deg": None if math.isnan(th_end) else math.degrees(th_end),
            "success": self.success(),
            "final_phase": self.phase,
            "phase_start_s": starts,
            "phase_durations_s": durations,
            "max_torque_nm": {str(m): v for m, v in self.max_tau_nm.items()},
            "max_torque_tilt_nm": {str(m): v for m, v in self.max_tau_tilt_nm.items()},
            "tilt_updates": self.tilt_updates,
            "eot_detected_s": rel(self.detected_t_ns),
            "eot_truth_s": rel(self.eot.t_ns),
            "eot_truth_extrapolated": self.eot.extrapolated,
            "eot_error_ms": err_ms,
            "eot_reason": self.eot_reason,
            "tilt_success": self.tilt_success(),
            "theta_est_at_eot_deg": (None if math.isnan(self.theta_est_at_eot_rad)
                                     else math.degrees(self.theta_est_at_eot_rad)),
            "truth_at_eot": self.truth_at_eot,
            "truth": truth,
            "events": events,
            "refusals": list(self.refusals),
            "last_event": last,
        }


def _jsonable(x: Any) -> Any:
    if isinstance(x, Mapping):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if hasattr(x, "tolist"):
        return x.tolist()
    if isinstance(x, float) and not math.isfinite(x):
        return None
    return x
