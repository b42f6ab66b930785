"""The ground-truth observer on hand-made ticks: the end-of-tilt rule (shared with the direct
harness), extrapolation when the controller detects first, outcome and phase times."""

from __future__ import annotations

import math
from dataclasses import dataclass

import pytest

from tiltd_sim.observer import EotTruth, PickObserver, lifted, truth_eot_reached

TARGET = math.radians(40.0)
MARGIN = math.radians(0.5)


@dataclass
class Ev:
    t_ns: int
    kind: str
    from_phase: str
    to_phase: str
    reason: str


@dataclass
class Motor:
    tau_nm: float


def truth(theta_deg: float, delta_m: float, **kw: object) -> dict[str, object]:
    out: dict[str, object] = {"theta_rad": math.radians(theta_deg), "delta_m": delta_m,
                              "force_a_n": 1.0, "force_b_n": 1.0, "force_c_n": 2.0,
                              "on_palm": True, "object_com_m": [0.1, 0.03]}
    out.update(kw)
    return out


def test_rule_needs_small_delta_past_half_the_target_or_theta_past_target() -> None:
    assert truth_eot_reached(truth(30, 0.002), TARGET, 0.003, MARGIN)
    assert not truth_eot_reached(truth(10, 0.002), TARGET, 0.003, MARGIN)   # too early
    assert not truth_eot_reached(truth(30, 0.010), TARGET, 0.003, MARGIN)
    assert truth_eot_reached(truth(41, 0.010), TARGET, 0.003, MARGIN)       # past target
    assert not truth_eot_reached(truth(30, math.nan), TARGET, 0.003, MARGIN)


def test_truth_crossing_before_detection_is_taken_as_is() -> None:
    eot = EotTruth(TARGET, 0.003, MARGIN)
    eot.update(0, truth(30, 0.002), tilt_started=False, detected_t_ns=-1)
    assert eot.t_ns == -1                       # before the tilt: ignored
    eot.update(5, truth(30, 0.004), tilt_started=True, detected_t_ns=-1)
    eot.update(6, truth(31, 0.0029), tilt_started=True, detected_t_ns=-1)
    assert eot.t_ns == 6 and not eot.extrapolated


def test_detection_first_extrapolates_from_the_true_delta_rate() -> None:
    eot = EotTruth(TARGET, 0.003, MARGIN)
    ms = 1_000_000
    for k in range(40):                         # delta falls 0.1 mm per ms: 10 mm -> 6.1 mm
        eot.update(k * ms, truth(30, 0.010 - 1e-4 * k), True, -1)
    assert eot.t_ns == -1
    eot.update(40 * ms, None, True, detected_t_ns=40 * ms)
    # last sample at 39 ms with 6.1 mm; 3 mm is 31 ms later
    assert eot.extrapolated
    assert abs(eot.t_ns - 70 * ms) <= 1


def test_a_crossing_extrapolated_past_the_horizon_is_not_timed() -> None:
    eot = EotTruth(TARGET, 0.003, MARGIN)
    ms = 1_000_000
    for k in range(40):                         # 0.001 mm per ms: 3 mm short = 3 s away
        eot.update(k * ms, truth(30, 0.010 - 1e-6 * k), True, -1)
    eot.update(40 * ms, None, True, detected_t_ns=40 * ms)
    assert eot.t_ns == -1 and eot.unmeasured and not eot.needs_truth
    eot.update(41 * ms, truth(30, 0.002), True, detected_t_ns=40 * ms)
    assert eot.t_ns == -1                       # settled: later samples change nothing


def test_an_early_ending_tilt_extrapolates_the_true_theta_rate() -> None:
    ms = 1_000_000
    for ends_early in (False, True):
        eot = EotTruth(TARGET, 0.003, MARGIN, ends_early=ends_early)
        for k in range(40):     # the contact stays up the side (delta steady), theta rises
            eot.update(k * ms, truth(35.1 + 0.1 * k, 0.050), True, -1)   # 0.1 deg per ms
        eot.update(40 * ms, None, True, detected_t_ns=40 * ms)
        if not ends_early:      # the delta rule alone has no crossing to extrapolate
            assert eot.t_ns == -1 and eot.unmeasured
        else:                   # 39.0 deg at 39 ms: target + margin (40.5 deg) at 54 ms
            assert eot.extrapolated and abs(eot.t_ns - 54 * ms) <= 1_000


def test_observer_summary_phases_torques_and_success() -> None:
    ms = 1_000_000
    obs = PickObserver((1, 2), TARGET, 0.003, MARGIN, hold_s=0.005)
    plan = [(0, "idle", []), (1, "slam", [Ev(1 * ms, "transition", "idle", "slam", "pick")]),
            (3, "tilt", [Ev(3 * ms, "transition", "slam", "tilt", "contact")]),
            (4, "tilt", []),
            (6, "tuck", [Ev(6 * ms, "transition", "tilt", "tuck", "end of tilt: delta")]),
            (8, "lift", [Ev(8 * ms, "transition", "tuck", "lift", "tuck complete")]),
            (9, "hold", [Ev(9 * ms, "transition", "lift", "hold", "lift complete")])]
    taus = {1: 0.5, 3: 2.0, 4: 3.0, 6: 1.0, 8: 4.0, 9: 0.1}
    for k, phase, events in plan:
        tau = taus.get(k, 9.0)                   # 9 Nm before the pick: not counted
        tr = truth(38, 0.0025, force_a_n=0.0, force_b_n=0.0, object_com_m=[0.1, 0.08]) \
            if k >= 4 else truth(5, 0.05)
        obs.on_tick(k * ms, phase, events, {1: Motor(tau), 2: Motor(-tau / 2)}, tr,
                    theta_est_rad=math.radians(37.0))
        assert obs.done(k * ms) == ""
    assert obs.done(14 * ms) == "held"
    s = obs.summary()
    assert s["success"] and s["final_phase"] == "hold"
    assert s["phase_start_s"] == {"slam": 0.0, "tilt": 0.002, "tuck": 0.005, "lift": 0.007,
                                  "hold": 0.008}
    assert s["phase_durations_s"]["tilt"] == 0.003
    assert s["max_torque_nm"] == {"1": 4.0, "2": 2.0}
    assert s["max_torque_tilt_nm"] == {"1": 3.0, "2": 1.5}
    assert s["tilt_updates"] == 2
    # truth crossed at 4 ms (tick of the first small delta), detected at 6 ms
    assert s["eot_error_ms"] == 2.0 and s["tilt_success"]


def test_lifted_needs_hold_no_supports_on_palm_and_height() -> None:
    up = truth(60, 0.0, force_a_n=0.0, force_b_n=0.0, object_com_m=[0.1, 0.08])
    assert lifted("hold", up)
    assert not lifted("lift", up)
    assert not lifted("hold", {**up, "force_a_n": 0.3})
    assert not lifted("hold", {**up, "on_palm": False})
    assert not lifted("hold", {**up, "object_com_m": [0.1, 0.02]})


def test_failed_controller_ends_the_pick() -> None:
    obs = PickObserver((1, 2), TARGET, 0.003, MARGIN)
    obs.on_tick(0, "slam", [Ev(0, "transition", "idle", "slam", "pick")], {})
    obs.on_tick(1, "stopped", [Ev(1, "transition", "slam", "stopped", "slam timeout")], {})
    assert obs.done(1) == "controller stopped"
    s = obs.summary()
    assert not s["success"] and s["last_event"] == "slam timeout"
    assert s["eot_error_ms"] is None


def test_truth_first_then_detection_keeps_the_truth_at_detection() -> None:
    ms = 1_000_000
    obs = PickObserver((1, 2), TARGET, 0.003, MARGIN)
    obs.on_tick(0, "slam", [Ev(0, "transition", "idle", "slam", "pick")], {})
    obs.on_tick(1 * ms, "tilt", [Ev(1 * ms, "transition", "slam", "tilt", "contact")], {},
                truth(5, 0.05))
    obs.on_tick(2 * ms, "tilt", [], {}, truth(38, 0.002))          # truth crosses here
    assert not obs.wants_truth()                                   # the rule has its answer
    obs.on_tick(9 * ms, "tuck", [Ev(9 * ms, "transition", "tilt", "tuck", "end of tilt")], {},
                truth(39, 0.001), theta_est_rad=math.radians(40.0))
    s = obs.summary()
    assert s["eot_error_ms"] == 7.0 and not s["eot_truth_extrapolated"]
    assert s["truth_at_eot"]["delta_m"] == 0.001
    assert s["tilt_success"] and s["theta_est_at_eot_deg"] == pytest.approx(40.0)
