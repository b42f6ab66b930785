"""The corner-following tuck: planned path geometry and what the plant does with it."""

from __future__ import annotations

import math

import numpy as np
import pytest

from tiltd.control.controller import PickController
from tiltd.control.phases import PickParams
from tiltd.control.plan import face_point, face_sigma
from tiltd.errors import ControlError, PlanningError
from tiltd.model.objects import get_object
from tiltd.model.robot import load_robot
from tiltd.model.scenario import load_scenario
from tiltd_sim.campaign import run_pick

YOGA = get_object("yoga-block")


def _controller(robot: str, **kw: object) -> PickController:
    return PickController(load_robot(robot), YOGA, math.pi / 2, PickParams(**kw))  # type: ignore[arg-type]


def test_face_point_and_sigma_round_trip_on_arc_and_tail() -> None:
    palm = load_robot("coaxial-press").palm
    arc_len = palm.arc_radius_m * (palm.arc_to_rad - palm.arc_from_rad)
    for sig in (0.0, 0.02, arc_len - 1e-4, arc_len + 0.01, arc_len + 0.1):
        assert face_sigma(palm, face_point(palm, sig)) == pytest.approx(sig, abs=1e-9)


def test_corner_tuck_keeps_the_face_on_d_and_the_pin_on_its_circle() -> None:
    ctl = _controller("corner-tuck")
    assert ctl.tuck_style == "corner"
    path = ctl.tip_path
    palm, kin, geom = ctl.robot.palm, ctl.kin, ctl.geom
    turned = kin.fk(path.q[-1]).phi_rad - kin.fk(path.q[0]).phi_rad
    assert math.degrees(turned) == pytest.approx(-100.0, abs=0.01)
    arc_len = palm.arc_radius_m * (palm.arc_to_rad - palm.arc_from_rad)
    for q, th in zip(path.q[::7], path.theta_rad[::7]):
        pose = kin.fk(q)
        d_local = pose.local(geom.corner_d(float(th)))
        sig = face_sigma(palm, d_local)
        assert float(np.hypot(*(d_local - face_point(palm, sig)))) < 2e-4   # D on the face
    # D ends on the tail, not on the arc
    assert face_sigma(palm, kin.fk(path.q[-1]).local(
        geom.corner_d(float(path.theta_rad[-1])))) > arc_len
    assert ctl.planner.check(path, skip_object=True) == []
    # one pressing direction (+-1 in crank motor angle) per sample, for corner_press_tau_nm
    assert ctl.corner_press.shape == (len(path.sigma),)
    assert set(np.unique(ctl.corner_press)) <= {-1.0, 1.0}


def test_first_design_cannot_follow_the_corner_and_falls_back_to_press_and_turn() -> None:
    ctl = _controller("coaxial-press")
    assert ctl.tuck_style == "press"
    assert "deg into the 100 deg tuck" in ctl.tuck_note
    with pytest.raises(PlanningError):
        ctl.planner.corner_tuck(ctl.tilt_path.q[-1], ctl.theta_target, ctl.theta_target,
                                math.radians(100.0))
    with pytest.raises(ControlError):
        _controller("coaxial-press", tuck_style="corner")


def test_in_the_plant_the_corner_tuck_keeps_the_block_up_where_press_and_turn_drops_it() -> None:
    sc = load_scenario("yoga-90")
    corner = run_pick(load_robot("corner-tuck"), sc, max_s=13.0)
    default = run_pick(load_robot("coaxial-press"), sc, max_s=14.0)
    at_lift_c = corner["truth_at_phase_start"]["lift"]
    at_lift_d = default["truth_at_phase_start"]["lift"]
    # after the corner tuck the block is still tilted, resting on the palm (and corner A)
    assert at_lift_c["on_palm"] and math.degrees(at_lift_c["theta_rad"]) > 20.0
    # after the press-and-turn tuck it is back on the table
    assert math.degrees(at_lift_d["theta_rad"]) < 5.0 and not at_lift_d["on_palm"]
    # neither picks yet (the corner tuck leaves too little tail under the block)
    assert not corner["success"] and not default["success"]
