"""The design check and the encoder-only estimator on planned poses."""

from __future__ import annotations

import math

import numpy as np

from tiltd.control.design import check_design
from tiltd.control.estimator import estimate_tilt
from tiltd.control.geometry import SceneGeometry
from tiltd.control.plan import PickPlanner
from tiltd.kinematics import Kinematics
from tiltd.mechanics.objects import get_object, make_profile
from tiltd.robot import load_robot

ROBOT = load_robot()


def test_default_robot_passes_its_own_check_for_the_yoga_block() -> None:
    rep = check_design(ROBOT, get_object("yoga-block"), math.pi / 2)
    assert rep.ok, rep.problems
    assert rep.icr_offset_mm < 2.0
    assert 30.0 < rep.theta_end_deg < 45.0
    assert rep.min_table_clearance_mm > 3.0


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
