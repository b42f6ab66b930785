"""Autonomous pick of the yoga block in the direct lockstep harness (controller + local MIT
law + MuJoCo plant), both tilt modes at 90 degrees."""

from __future__ import annotations

import math

import pytest

from tiltd.control.phases import PickParams
from tiltd.model.robot import load_robot
from tiltd.model.scenario import load_scenario
from tiltd_sim.campaign import run_pick

ROBOT = load_robot("coaxial-press")  # the first design; the default (scoop) is in test_scoop.py


@pytest.fixture(scope="module", params=["motion-force", "motion"])
def result(request: pytest.FixtureRequest) -> dict:
    return run_pick(ROBOT, load_scenario("yoga-90"), PickParams(mode=request.param), max_s=12)


def test_slam_finds_contact_and_the_tilt_runs_to_the_end(result: dict) -> None:
    reasons = [e["reason"] for e in result["events"]]
    assert any(r.startswith("contact: torque residual") for r in reasons), reasons
    assert result["eot_reason"].startswith("end of tilt: delta"), reasons
    # the object really tilted up to the planned angle (ground truth)
    assert math.degrees(result["truth_at_eot"]["theta_rad"]) > 34.0
    assert result["truth_at_eot"]["delta_m"] < 0.006


def test_end_of_tilt_detected_within_50_ms_of_ground_truth(result: dict) -> None:
    assert result["eot_truth_s"] is not None
    assert abs(result["eot_error_ms"]) <= 50.0


def test_torques_within_rated(result: dict) -> None:
    assert max(result["max_torque_nm"].values()) <= 6.9


def test_no_contact_chatter_through_slam_and_tilt(result: dict) -> None:
    toggles = result["contact_toggles_to_eot_per_s"]
    assert toggles and all(v < 3.0 for v in toggles.values()), toggles
