"""The design check and the encoder-only estimator on planned poses."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from tiltd.control.design import check_design, lift_support_margin
from tiltd.control.estimator import estimate_tilt
from tiltd.control.geometry import SceneGeometry
from tiltd.control.plan import PickPlanner
from tiltd.model.kinematics import Kinematics
from tiltd.model.objects import get_object, make_profile
from tiltd.model.robot import load_robot

ROBOT = load_robot("coaxial-press")  # the first design; the default (scoop) is in test_scoop.py


def test_default_robot_tilts_and_turns_about_y_but_its_face_leaves_d_in_the_tuck() -> None:
    rep = check_design(ROBOT, get_object("yoga-block"), math.pi / 2)
    # the tilt and the instantaneous rotate-about-Y condition hold ...
    assert rep.rotate_about_y and rep.icr_offset_mm < 2.0
    assert abs(rep.normal_crossing_mm) < 5.0          # OJ crosses D's normal at D itself
    assert 30.0 < rep.theta_end_deg < 45.0
    assert rep.min_table_clearance_mm > 3.0
    # ... but a finite turn does not: the face leaves corner D well before the tuck's 100 deg
    assert 5.0 < rep.tuck_reach_deg < 40.0
    assert not rep.ok
    assert any("corner tuck" in p for p in rep.problems), rep.problems
    json.dumps(rep.to_dict())


def test_corner_tuck_robot_follows_the_corner_the_whole_turn_and_says_the_tail_is_short() -> None:
    rep = check_design(load_robot("corner-tuck"), get_object("yoga-block"), math.pi / 2)
    assert 30.0 < rep.theta_end_deg < 45.0
    assert not rep.rotate_about_y                    # it does not turn about Y ...
    assert rep.tuck_reach_deg == rep.tuck_turn_deg   # ... it slides round the corner
    assert 0.0 < rep.tail_under_mm < rep.com_from_d_mm
    assert rep.problems == [p for p in rep.problems if "tail under the object" in p]
    assert not rep.ok
    json.dumps(rep.to_dict())


def test_check_reports_what_is_wrong_for_an_unsuited_object() -> None:
    tall = make_profile("tall", 0.05, 0.05, 0.30, depth_m=0.1, mass_kg=0.3)
    rep = check_design(ROBOT, tall, math.pi / 2)
    assert not rep.ok
    assert rep.problems and rep.fixes


def test_estimator_recovers_theta_and_delta_along_the_planned_tilt() -> None:
    kin = Kinematics(ROBOT)
    geom = SceneGeometry(get_object("yoga-block"))
    plan = PickPlanner(kin, geom)
    d0 = 0.0652
    tilt = plan.tilt_rolling(d0)
    th = 0.0
    for i in range(0, len(tilt.sigma), 7):
        th, delta, ok = estimate_tilt(kin, geom, tilt.q[i], th, d0)
        assert ok
        assert th == np.float64(th)
        assert abs(th - tilt.theta_rad[i]) < 1e-4
        assert abs(delta - d0 * (1 - tilt.sigma[i])) < 1e-4


def test_check_follows_the_scoop_robots_own_tuck_and_reports_the_lift_start() -> None:
    # the scoop robot's [pick] tuning (the default before the high-pin scoop): a 130 deg
    # corner tuck stopped flush, not the check's plain 100 deg turn
    rep = check_design(load_robot("scoop"), get_object("yoga-block"), math.pi / 2)
    assert rep.tuck_flush and rep.tuck_turn_deg == pytest.approx(130.0, abs=0.01)
    assert rep.tuck_reach_deg == rep.tuck_turn_deg
    assert 90.0 < rep.tuck_stop_deg < rep.tuck_turn_deg
    assert 45.0 < rep.tuck_end_theta_deg < 60.0
    assert rep.tail_under_mm > rep.com_from_d_mm
    # the catalogue frictions leave the tail's support inside the tip ...
    assert rep.lift_margin_mm > 0.0
    assert rep.lift_margin_worst_mm < rep.lift_margin_mm
    # ... and the tuck's planned scrape of the table is reported, not hidden
    assert rep.tuck_min_table_clearance_mm < 0.0
    assert any("into the table" in p for p in rep.problems), rep.problems
    json.dumps(rep.to_dict())


def test_default_robot_passes_the_check_clear_of_the_table_and_carrying_the_worst_draw() -> None:
    # the high-pin scoop (bench/design_search.py): the tuck stays over the table and the
    # tail carries the block at the lift's start even for support +20 % / palm -20 % friction
    rep = check_design(load_robot("default"), get_object("yoga-block"), math.pi / 2)
    assert rep.ok, rep.problems
    assert rep.tuck_flush and rep.tuck_reach_deg == rep.tuck_turn_deg
    assert rep.tuck_min_table_clearance_mm > 3.0
    assert rep.lift_margin_worst_mm > 0.0 and rep.lift_margin_mm > rep.lift_margin_worst_mm
    assert rep.tail_under_mm > rep.com_from_d_mm
    # the scoop it replaces fails both (above): the same check tells them apart
    old = check_design(load_robot("scoop"), get_object("yoga-block"), math.pi / 2)
    assert old.tuck_min_table_clearance_mm < rep.tuck_min_table_clearance_mm
    assert old.lift_margin_worst_mm < 0.0 < rep.lift_margin_worst_mm


def test_lift_support_margin_grows_with_palm_friction_and_a_longer_tail() -> None:
    geom = SceneGeometry(get_object("yoga-block"))
    th = math.radians(53.0)
    base = lift_support_margin(geom, th, 0.045, 0.45, 0.75)
    assert lift_support_margin(geom, th, 0.045, 0.45, 0.95) > base       # more palm friction
    assert lift_support_margin(geom, th, 0.045, 0.30, 0.75) > base       # less wall friction
    assert lift_support_margin(geom, th, 0.035, 0.45, 0.75) == pytest.approx(base + 0.010)
    # inside its friction cone the tail alone carries it: no wall force, support at the
    # centre of mass's projection on the bottom edge
    flat = lift_support_margin(geom, math.radians(20.0), 0.0, 0.4, 0.8)
    com = np.array(geom.obj.com_m)
    c, s = math.cos(math.radians(20.0)), math.sin(math.radians(20.0))
    assert flat == pytest.approx(com[0] - com[1] * s / c, abs=1e-9)
