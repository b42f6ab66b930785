"""The tilt's tracking of the planned path and its force-closure margin watch (the controller's
step with synthetic encoder inputs: no plant). The object does not move here (the palm's
encoders stay where the tilt began), so the estimate stays at the slam contact."""

from __future__ import annotations

import math

import pytest

from tiltd.control.controller import PickController
from tiltd.control.phases import PickParams
from tiltd.control.types import ControllerInputs, ControllerState, MotorSample
from tiltd.model.objects import get_object
from tiltd.model.robot import load_robot


def _tilting(params: PickParams) -> tuple[PickController, ControllerState, dict[int, MotorSample]]:
    ctl = PickController(load_robot("default"), get_object("yoga-block"), math.pi / 2, params)
    q0 = ctl.tilt_path.q[0]
    c0, d0 = ctl.contact_at_rest(q0)
    st = ControllerState(phase="tilt", q_from=(float(q0[0]), float(q0[1])), contact0=(c0, d0),
                         theta_est=0.0, delta_est=d0)
    motors = {ctl.crank_id: MotorSample(float(q0[0]), 0.0, 0.0),
              ctl.palm_id: MotorSample(float(q0[1]), 0.0, 0.0)}
    return ctl, st, motors


def _run(ctl: PickController, st: ControllerState, motors: dict[int, MotorSample], ticks: int
         ) -> tuple[ControllerState, list]:
    events = []
    for k in range(ticks):
        st, out = ctl.step(st, ControllerInputs(k * 1_000_000, motors, None))
        events.extend(out.events)
        if st.phase != "tilt":
            break
    return st, events


def test_the_ramp_waits_for_an_object_that_lags_the_plan() -> None:
    # no stall stop and no margin watch here: only the tracking acts
    p = PickParams(stall_error_rad=10.0, fc_watch_margin=-1.0, timeout_tilt_s=100.0)
    ctl, st, motors = _tilting(p)
    st, events = _run(ctl, st, motors, 3000)
    assert st.phase == "tilt"
    waits = [e for e in events if e.kind == "tracking"]
    assert len(waits) == 1 and "the ramp waits" in waits[0].reason
    # the ramp stopped where the plan's tilt leads the estimate (0) by the bound
    assert st.sigma_v == 0.0
    assert ctl.tilt_path.theta_at(st.sigma) == pytest.approx(p.track_lead_rad, abs=1e-3)


def test_a_low_margin_is_reported_then_stops_the_tilt() -> None:
    # the yoga block's margin at its press point is 0.112: a watch at 0.5 fires at once
    p = PickParams(stall_error_rad=10.0, fc_watch_margin=0.5, fc_watch_ticks=40)
    ctl, st, motors = _tilting(p)
    st, events = _run(ctl, st, motors, 200)
    low = [e for e in events if e.kind == "margin"]
    assert low and low[0].reason.startswith("force-closure margin 0.11")
    assert st.phase == "stopping"
    stop = [e for e in events if e.kind == "transition"][-1]
    assert stop.reason.startswith("force-closure margin lost") and "for 41 ms" in stop.reason


def test_the_watch_is_quiet_on_the_planned_path() -> None:
    ctl, st, motors = _tilting(PickParams(stall_error_rad=10.0))
    _, events = _run(ctl, st, motors, 50)
    assert not [e for e in events if e.kind == "margin"]
    # the plan's margins along its own tilt stay above the watch's threshold
    tilt = ctl.tilt_path
    for k in range(0, len(tilt.sigma), 10):
        th = float(tilt.theta_rad[k])
        _, de, _ = ctl.planner.contact_on_path(tilt, th)
        assert ctl.plan.margins.at(th, de) > ctl.p.fc_watch_margin     # type: ignore[union-attr]
