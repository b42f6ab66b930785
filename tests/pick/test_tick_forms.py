"""The tick's plain-float forms give the very numbers of the array forms they stand in for
(bit for bit: replay and the campaigns' results depend on it)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from tiltd.control.controller import PickController
from tiltd.control.geometry import SceneGeometry
from tiltd.control.phases import PickParams, clip_command
from tiltd.control.plan import JointPath, PickPlanner
from tiltd.control.trajectories import Interp1, PathTable, TimeLaw
from tiltd.model.kinematics import Kinematics
from tiltd.model.objects import get_object
from tiltd.model.robot import load_robot
from tiltd.model.scenario import load_scenario
from tiltd.motor.codec.types import MotorCommand
from tiltd_sim.campaign import default_firmware, mit_torque
from tiltd_sim.plant import PalmPlant

RNG = np.random.default_rng(7)


def _paths() -> list[JointPath]:
    out = []
    for n in (2, 3, 40, 120):
        for uniform in (True, False):
            sig = (np.linspace(0.0, 1.0, n) if uniform
                   else np.r_[0.0, np.sort(RNG.uniform(0.0, 1.0, n - 2)), 1.0])
            out.append(JointPath("p", sig, RNG.normal(size=(n, 2)), np.zeros(n)))
    return out


@pytest.mark.parametrize("path", _paths())
def test_path_table_is_joint_path_bit_for_bit(path: JointPath) -> None:
    tb = PathTable(path)
    xs = np.r_[RNG.uniform(-0.2, 1.2, 400), path.sigma, np.nextafter(path.sigma, 2.0),
               np.nextafter(path.sigma, -1.0)]
    for s in xs.tolist():
        a, b = path.at(s), tb.at(s)
        assert (a[0], a[1]) == b
        k, m = path.slope(s), tb.slope(s)
        assert (k[0], k[1]) == m


def test_path_table_refuses_a_repeated_parameter() -> None:
    path = JointPath("p", np.array([0.0, 0.5, 0.5, 1.0]), np.zeros((4, 2)), np.zeros(4))
    with pytest.raises(ValueError, match="strictly increasing"):
        PathTable(path)


def test_interp1_is_np_interp_bit_for_bit() -> None:
    xs = np.r_[0.0, np.sort(RNG.uniform(0.0, 1.0, 30)), 1.0]
    ys = RNG.normal(size=len(xs))
    f = Interp1(xs, ys)
    for x in np.r_[RNG.uniform(-0.5, 1.5, 500), xs].tolist():
        assert f(x) == float(np.interp(x, xs, ys))


def test_time_law_step1_is_step() -> None:
    a, b = TimeLaw(1, 0.001), TimeLaw(1, 0.001)
    s = (0.0, 0.0, 0.0)
    for k in range(6000):
        v = 1.0 / (2.5 if k < 1500 else 4.0)        # the limits change half way
        p, pv, pa, done = a.step([s[0]], [s[1]], [s[2]], [1.0], [v], [4 * v], [40 * v])
        got = b.step1(s[0], s[1], s[2], 1.0, v, 4 * v, 40 * v)
        assert got == (p[0], pv[0], pa[0], done)
        s = got[:3]
    assert s[0] == pytest.approx(1.0)


@pytest.mark.parametrize(("name", "angle_deg", "pivot"), [
    ("yoga-block", 90.0, "A"), ("beverage-container", 90.0, "B"), ("beverage-container", 80.0, "A"),
    ("steel-box-4", 61.0, "A")])
def test_side_point_dir_fn_is_side_frame_f(name: str, angle_deg: float, pivot: str) -> None:
    geom = SceneGeometry(get_object(name), math.radians(angle_deg), pivot=pivot)
    side = geom.side_point_dir_fn()
    assert geom.side_point_dir_fn() is side            # made once
    for th in np.linspace(-0.4, 1.4, 301).tolist():
        assert side(th) == geom.side_frame_f(th)[:4]


def test_clip_command_keeps_the_command_unless_a_limit_acts() -> None:
    p = PickParams()
    inside = MotorCommand(0.1, 0.2, 100.0, 2.4, 0.5)
    assert clip_command(inside, -1.0, 1.0, p, 0.1, 0.0) is inside
    high = MotorCommand(0.1, 0.2, 900.0, 2.4, 0.5)       # kp above kp_max
    out = clip_command(high, -1.0, 1.0, p, 0.1, 0.0)
    assert out is not high and out.kp == p.kp_max and out.p_rad == 0.1


def test_rolling_poses_are_the_same_when_asked_again() -> None:
    robot = load_robot()
    obj = get_object("yoga-block")
    delta0 = PickController(robot, obj, math.pi / 2).p.delta0_m
    kin = Kinematics(robot)
    first = PickPlanner(kin, SceneGeometry(obj, math.pi / 2)).tilt_rolling(delta0)
    again = PickPlanner(kin, SceneGeometry(obj, math.pi / 2))
    second = again.tilt_rolling(delta0)
    assert first.q.tobytes() == second.q.tobytes()
    assert first.theta_rad.tobytes() == second.theta_rad.tobytes()
    c = again.tilt_pose(0.0, delta0, None, robot.palm.x_normal_rad)[1]
    q, th = again.rolling_pose(c, delta0, 0.0)
    q[0] += 1.0                                          # the caller's copy, not the memo's
    q2, th2 = again.rolling_pose(c, delta0, 0.0)
    assert q2[0] == q[0] - 1.0 and th2 == th


def test_tilt_truth_is_truth() -> None:
    robot = load_robot()
    sc = load_scenario("yoga-90")
    plant = PalmPlant(robot, sc)
    ctl = PickController(robot, plant.obj, sc.support_angle_rad)
    home = ctl.home_q()
    plant.set_motor_angles((float(home[0]), float(home[1])))
    limit = default_firmware().torque_limit_nm
    target = ctl.approach.q[-1]
    seen_palm = False
    for k in range(2500):
        tau = {}
        for i, mid in enumerate(plant.motor_ids):
            q, dq = plant.joint_state(mid)
            tau[mid] = mit_torque(MotorCommand(float(target[i]), 0.0, 40.0, 1.5, 0.0), q, dq,
                                  limit)
        plant.step(tau, 0.001)
        if k % 50 == 0:
            full, quick = plant.truth(), plant.tilt_truth()
            assert quick["theta_rad"] == full["theta_rad"]
            if math.isnan(full["delta_m"]):
                assert math.isnan(quick["delta_m"])
            else:
                seen_palm = True
                assert quick["delta_m"] == full["delta_m"]
    assert seen_palm                                     # the approach pressed the object
