"""The beverage container (an inverted frustum) at 90 deg: the tilt cannot start from the
palm's contact 65 mm up its side, and the controller says why (on the scoop robot, the previous
default, which has a rolling tilt for it; the high-pin default's own plan for the container,
140 mm up the side, is in test_container.py).

The planner's mode analysis (paper, Sec. Mechanics) puts C below both images of B's friction
cone ({B'1 B'2 C}): no palm force balances gravity in a three-contact tilt, and the two-contact
wedge needs C above ~132 mm. In the plant the container turns back instead (clockwise, about
D) until its wall side lies on the wall, and wedges there, off the table. These tests pin that
behaviour so a change to it is seen. The planner refuses this pick (the rolling tilt from
where the wedge holds does not reach the tilt at which the container leans by itself); the
detection tests below force the unplanned press at the robot's X (no margin required, the
margin watch off) to see the controller's own lost-load checks.
"""

from __future__ import annotations

import math
from dataclasses import replace

import pytest

from tiltd.control.phases import PickParams
from tiltd.model.objects import get_object
from tiltd.model.robot import load_robot
from tiltd.model.scenario import Scenario
from tiltd_sim.campaign import initial_tilt_mode, run_pick

# the unplanned press: no force-closure margin required, the margin watch off
FORCED = PickParams(fc_margin_min=-1.0, fc_watch_margin=-2.0)


def test_mode_analysis_says_the_frustum_cannot_start_to_tilt_and_the_yoga_block_can() -> None:
    bev = initial_tilt_mode(get_object("beverage-container"), math.pi / 2, 0.0652)
    assert bev["mode"] == "{B'1 B'2 C}"
    assert not bev["wedged"] and not bev["three_contact_feasible"]
    assert bev["palm_force_n"] is None
    assert bev["delta_b2_m"] > 0.13                 # above the yoga slam's 65.2 mm contact
    yoga = initial_tilt_mode(get_object("yoga-block"), math.pi / 2, 0.0652)
    assert yoga["wedged"] and yoga["three_contact_feasible"]


def test_the_planner_refuses_the_container_on_the_scoop_robot() -> None:
    from tiltd.control.controller import PickController
    from tiltd.errors import ControlError
    with pytest.raises(ControlError, match="reaches 29.6 deg"):
        PickController(load_robot("scoop"), get_object("beverage-container"), math.pi / 2)


def test_frustum_turns_back_against_the_wall_and_the_tilt_stops_saying_so() -> None:
    sc = Scenario("bev-90", "beverage-container", math.pi / 2)
    r = run_pick(load_robot("scoop"), sc, FORCED, max_s=6.0)
    assert not r["success"] and r["final_phase"] == "stopped"
    reasons = [e["reason"] for e in r["events"]]
    stop = next(x for x in reasons if x.startswith("lost load"))
    assert "turned back towards the wall" in stop, reasons
    # ground truth: turned clockwise to (about) the angle where its wall side is flat on the
    # wall, its palm side still on the palm, off the table
    obj = get_object("beverage-container")
    beta = math.atan2(obj.overhang_m, obj.height_m)
    tr = r["truth_at_phase_start"]["stopping"]
    assert tr["theta_rad"] == pytest.approx(-beta, abs=math.radians(0.5))
    assert tr["on_palm"] and tr["force_a_n"] == 0.0
    assert r["eot_detected_s"] is None


def test_motion_tilt_stops_when_the_palm_leaves_the_object() -> None:
    """In motion mode the palm follows its plan whatever the object does, so the encoders
    keep giving a consistent tangency; the motors' torques show the palm no longer pushes."""
    sc = Scenario("bev-90", "beverage-container", math.pi / 2)
    r = run_pick(load_robot("scoop"), sc, replace(FORCED, mode="motion"),
                 max_s=6.0)
    assert not r["success"] and r["final_phase"] == "stopped"
    reasons = [e["reason"] for e in r["events"]]
    assert any("the palm left the object" in x for x in reasons), reasons
    assert r["eot_detected_s"] is None                  # no false end of tilt
    assert not r["truth_at_phase_start"]["stopping"]["on_palm"]
