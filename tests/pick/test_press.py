"""The press from the physics: the holding torque along the planned tilt, and the press
scaled to it where the robot's own press is too small."""

from __future__ import annotations

import math
from dataclasses import replace

import pytest

from tiltd.control.controller import PickController
from tiltd.control.phases import PickParams
from tiltd.control.press import scaled_press
from tiltd.model.objects import get_object
from tiltd.model.robot import load_robot


def test_the_press_scales_with_what_holding_the_object_takes() -> None:
    robot = load_robot("default")
    yoga = get_object("yoga-block")
    light = PickController(robot, yoga, math.pi / 2)
    heavy = PickController(robot, replace(yoga, mass_kg=0.5), math.pi / 2)
    # holding torque grows with the weight (same geometry and frictions)
    assert heavy.hold_torque_nm == pytest.approx(2.5 * light.hold_torque_nm, rel=0.05)
    # the robot's 1.4 Nm is kept for the block it was laid out for ...
    assert light.p.press_tau_nm == 1.4 and light.p.corner_press_tau_nm == 1.25
    # ... and raised to 4x the holding torque for the heavier one, the tuck's press likewise
    assert heavy.p.press_tau_nm == pytest.approx(4.0 * heavy.hold_torque_nm)
    f = heavy.p.press_tau_nm / 1.4
    assert heavy.p.corner_press_tau_nm == pytest.approx(1.25 * f)


def test_scaled_press_keeps_params_without_a_margin_and_caps_at_the_limit() -> None:
    p = PickParams(press_tau_nm=1.0, corner_press_tau_nm=1.0, torque_limit_nm=6.0)
    assert scaled_press(p, 2.0) is p                                    # no margin: as given
    m = replace(p, press_margin=4.0)
    assert scaled_press(m, 0.2) is m                                    # 0.8 < 1.0: kept
    assert scaled_press(m, 10.0).press_tau_nm == pytest.approx(6.0)     # capped
    assert scaled_press(m, math.nan) is m
