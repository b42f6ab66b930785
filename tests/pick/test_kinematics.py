"""Kinematics of the default robot: FK/IK round trips, Jacobian and static map against finite
differences, robot description validation."""

from __future__ import annotations

import math

import numpy as np
import pytest

from tiltd.errors import ConfigError, PlanningError
from tiltd.model.kinematics import Kinematics, arc_point, tip_point
from tiltd.model.robot import load_robot, parse_robot

ROBOT = load_robot("coaxial-press")  # the first design; the default (scoop) is in test_scoop.py
KIN = Kinematics(ROBOT)
RNG = np.random.default_rng(5)
QS = [np.array([RNG.uniform(-1.0, 0.5), RNG.uniform(-2.5, 0.5)]) for _ in range(25)]
POINTS = [arc_point(ROBOT.palm, ROBOT.palm.x_normal_rad),
          arc_point(ROBOT.palm, ROBOT.palm.y_normal_rad), tip_point(ROBOT.palm),
          np.array(ROBOT.pin_m)]


def test_default_robot_loads_with_both_roles() -> None:
    assert ROBOT.motor("crank").motor_id == 2
    assert ROBOT.motor("palm").motor_id == 1
    assert KIN.ids == (2, 1)


@pytest.mark.parametrize("q", QS)
def test_ik_point_round_trip(q: np.ndarray) -> None:
    pose = KIN.fk(q)
    for p in POINTS[:3]:
        target = pose.point(p)
        q2 = KIN.ik_point(p, target, pose.phi_rad)
        q2 = KIN.unwrap_near(q2, q)
        np.testing.assert_allclose(KIN.fk(q2).point(p), target, atol=1e-9)


@pytest.mark.parametrize("q", QS)
def test_ik_pose_round_trip(q: np.ndarray) -> None:
    pose = KIN.fk(q)
    p = POINTS[1]
    q2, resid = KIN.ik_pose(pose.phi_rad, p, pose.point(p))
    assert resid < 1e-9
    np.testing.assert_allclose(KIN.unwrap_near(q2, q), q, atol=1e-9)


@pytest.mark.parametrize("q", QS)
def test_jacobian_matches_finite_differences(q: np.ndarray) -> None:
    h = 1e-6
    for p in POINTS:
        jac = KIN.jacobian(q, p)
        for k in range(2):
            dq = np.zeros(2)
            dq[k] = h
            a, b = KIN.fk(q + dq), KIN.fk(q - dq)
            fd = np.r_[(a.point(p) - b.point(p)) / (2 * h), (a.phi_rad - b.phi_rad) / (2 * h)]
            np.testing.assert_allclose(jac[:, k], fd, atol=1e-6)


@pytest.mark.parametrize("q", QS[:10])
def test_static_map_is_virtual_work(q: np.ndarray) -> None:
    """tau . dq equals the wrench's work on the palm point's displacement."""
    f = np.array([3.0, -2.0])
    m = 0.4
    p = POINTS[0]
    tau = KIN.torques_from_wrench(q, p, f, m)
    h = 1e-6
    for k in range(2):
        dq = np.zeros(2)
        dq[k] = h
        a, b = KIN.fk(q + dq), KIN.fk(q - dq)
        work = f @ (a.point(p) - b.point(p)) + m * (a.phi_rad - b.phi_rad)
        assert tau[k] * 2 * h == pytest.approx(work, abs=1e-9)
    f_back = KIN.force_from_torques(q, p, KIN.torques_from_wrench(q, p, f))
    np.testing.assert_allclose(f_back, f, atol=1e-9)


def test_out_of_reach_raises() -> None:
    with pytest.raises(PlanningError):
        KIN.ik_point(POINTS[0], np.array([5.0, 5.0]), 0.0)


def test_linkage_never_near_a_dead_point() -> None:
    for q in QS:
        assert KIN.parallelogram_angle(q) >= math.pi / 4 - 1e-9


def _doc() -> dict:
    import tomllib
    from importlib import resources
    return tomllib.loads(resources.files("tiltd.data").joinpath("robots", "default.toml")
                         .read_text("utf-8"))


@pytest.mark.parametrize("section,key,value,expect", [
    ("linkage", "crank_m", -1.0, "crank_m"),
    ("palm", "y_normal_deg", 10.0, "y_normal_deg"),
    ("palm", "arc_radius_m", "big", "arc_radius_m"),
])
def test_bad_description_names_file_and_key(section: str, key: str, value: object,
                                            expect: str) -> None:
    doc = _doc()
    doc[section][key] = value
    with pytest.raises(ConfigError) as err:
        parse_robot(doc, "bad.toml")
    assert "bad.toml" in str(err.value) and expect in str(err.value)


def test_bad_motor_table() -> None:
    doc = _doc()
    doc["motors"][1]["role"] = "palm"
    with pytest.raises(ConfigError, match="role"):
        parse_robot(doc, "bad.toml")
    with pytest.raises(ConfigError, match="no packaged robot"):
        load_robot("no-such-robot")
