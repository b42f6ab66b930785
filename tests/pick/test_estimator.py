"""The encoder-only (theta, delta) estimator and the object-on-supports geometry it rests on,
for both profiles the catalogue describes: a rectangle (prism) and a trapezoid whose sides are
not perpendicular to its bottom (the frustum). Ground truth comes from outside the estimator:
closed-form poses, MuJoCo's own forward kinematics and distances, finite differences."""

from __future__ import annotations

import math

import mujoco
import numpy as np
import pytest

from tiltd.control.estimator import estimate_tilt
from tiltd.control.geometry import SceneGeometry
from tiltd.control.plan import PickPlanner
from tiltd.model.kinematics import Kinematics
from tiltd.model.objects import get_object
from tiltd.model.robot import load_robot
from tiltd.model.scenario import Scenario
from tiltd_sim.plant import PalmPlant

# the previous default (the scoop): the beverage container has a rolling tilt on it; on the
# high-pin default its pin cannot stay on its crank circle for that tilt (no plan)
ROBOT = load_robot("scoop")
KIN = Kinematics(ROBOT)
OBJECTS = ("yoga-block", "beverage-container")


@pytest.mark.parametrize("name", OBJECTS)
@pytest.mark.parametrize("alpha_deg", [90.0, 61.0])
def test_pose_rests_the_lowest_corner_on_the_table_and_touches_the_wall(name: str,
                                                                       alpha_deg: float) -> None:
    geom = SceneGeometry(get_object(name), math.radians(alpha_deg))
    for th in np.linspace(geom.theta_min_rad, math.radians(70.0), 15):
        poly = geom.polygon(float(th))
        assert poly[:, 1].min() == pytest.approx(0.0, abs=1e-12)
        assert (poly @ geom.wall_normal).min() == pytest.approx(0.0, abs=1e-12)
        # the side frame is the polygon's own right edge, its normal outward
        d, t, n = geom.side_frame(float(th))
        edge = poly[2] - poly[1]
        assert np.allclose(d, poly[1])
        assert np.allclose(t, edge / np.linalg.norm(edge))
        assert abs(float(n @ t)) < 1e-12 and float(n @ (poly[0] - poly[1])) < 0.0
        # the palm normal tangent to that edge is the opposite of n, and back
        nw = geom.palm_normal_at(float(th))
        assert np.allclose([math.cos(nw), math.sin(nw)], -n)
        assert geom.theta_from_palm_normal(nw) == pytest.approx(float(th), abs=1e-12)


def test_frustum_turns_back_until_its_wall_side_is_flat_on_a_vertical_wall() -> None:
    obj = get_object("beverage-container")
    geom = SceneGeometry(obj, math.pi / 2)
    beta = math.atan2(obj.overhang_m, obj.height_m)
    assert geom.theta_min_rad == pytest.approx(-beta)
    poly = geom.polygon(geom.theta_min_rad)
    assert poly[0, 0] == pytest.approx(0.0, abs=1e-12)     # A and the top-left corner ...
    assert poly[3, 0] == pytest.approx(0.0, abs=1e-12)     # ... both on the wall
    assert poly[1, 1] == pytest.approx(0.0, abs=1e-12)     # D on the table, A above it
    assert poly[0, 1] == pytest.approx(obj.bottom_m * math.sin(beta))
    # a rectangle cannot turn back against a vertical wall
    assert SceneGeometry(get_object("yoga-block"), math.pi / 2).theta_min_rad == 0.0


def test_side_normal_follows_the_tilt_by_finite_differences() -> None:
    geom = SceneGeometry(get_object("beverage-container"), math.pi / 2)
    h = 1e-6
    for th in (-0.05, 0.0, 0.4, 1.0):
        _, t0, _ = geom.side_frame(th)
        _, t1, _ = geom.side_frame(th + h)
        # d(t)/d(theta) is t turned by +90 deg (the edge turns with the body)
        assert np.allclose((t1 - t0) / h, [-t0[1], t0[0]], atol=1e-5)


def _frustum_poses() -> list[tuple[float, float]]:
    return [(math.radians(a), d) for a, d in ((-2.0, 0.066), (0.0, 0.065), (5.0, 0.055),
                                              (20.0, 0.040), (45.0, 0.020), (60.0, 0.008))]


@pytest.mark.parametrize("name", OBJECTS)
def test_estimator_recovers_known_poses_checked_in_mujoco(name: str) -> None:
    """Place the plant's object and linkage at a known (theta, delta); MuJoCo says the object
    touches table and wall and where the palm is; the estimator, from the motor angles alone,
    gives theta and delta back."""
    obj = get_object(name)
    plant = PalmPlant(ROBOT, Scenario("t", name, math.pi / 2), obj)
    geom = SceneGeometry(obj, math.pi / 2)
    planner = PickPlanner(KIN, geom)
    poses = _frustum_poses() if name == "beverage-container" else [
        (math.radians(a), d) for a, d in ((0.0, 0.065), (10.0, 0.05), (30.0, 0.02))]
    q_prev = None
    for th, de in poses:
        q, c = planner.tilt_pose(th, de, q_prev, ROBOT.palm.x_normal_rad)
        q_prev = q
        plant.set_motor_angles((float(q[0]), float(q[1])))
        pose = geom.pose(th)
        adr = plant._obj_adr
        plant.data.qpos[adr[0]] = pose.ax_m - plant._x0
        plant.data.qpos[adr[1]] = pose.az_m
        plant.data.qpos[adr[2]] = th
        mujoco.mj_forward(plant.model, plant.data)
        ft = np.zeros(6)
        for g in (plant._g_floor, plant._g_wall):
            dist = mujoco.mj_geomDistance(plant.model, plant.data, plant._g_obj, g, 0.05, ft)
            assert abs(dist) < 2e-4, (name, math.degrees(th), g, dist)
        assert plant.truth()["theta_rad"] == pytest.approx(th)
        # MuJoCo's palm: its arc centre is one radius out from C along the side's normal
        _, _, n = geom.side_frame(th)
        c_pt = geom.contact_c(th, de)
        assert np.allclose(plant.palm_centre(), c_pt + ROBOT.palm.arc_radius_m * n, atol=2e-4)
        enc = [plant.joint_state(i)[0] for i in KIN.ids]
        est_th, est_de, ok = estimate_tilt(KIN, geom, enc, th, de, c)
        assert ok
        assert est_th == pytest.approx(th, abs=1e-4), (name, math.degrees(th))
        assert est_de == pytest.approx(de, abs=1e-4)
        # delta from MuJoCo's object and palm poses (the truth's rule; it needs a contact
        # force, which a pose without a step has not)
        ax, az, th_true = plant.object_pose()
        d_true = np.array([ax + math.cos(th_true) * obj.bottom_m,
                           az + math.sin(th_true) * obj.bottom_m])
        _, t, _ = geom.side_frame(th_true)
        assert est_de == pytest.approx(float((plant.palm_centre() - d_true) @ t), abs=3e-4)


def test_estimator_follows_the_planned_rolling_tilt_of_the_frustum() -> None:
    obj = get_object("beverage-container")
    geom = SceneGeometry(obj, math.pi / 2)
    plan = PickPlanner(KIN, geom)
    d0 = 0.0652
    tilt = plan.tilt_rolling(d0)
    # the plan starts with the object upright, where the arc touches it (not at X: the robot
    # was laid out for the yoga block) ...
    assert tilt.theta_rad[0] == pytest.approx(0.0, abs=1e-9)
    _, c0 = plan.tilt_pose(0.0, d0, None, ROBOT.palm.x_normal_rad)
    assert abs(c0 - ROBOT.palm.x_normal_rad) > math.radians(10.0)
    # ... and the estimator rolls from there, as the controller's contact at rest tells it
    th = 0.0
    for i in range(0, len(tilt.sigma), 9):
        th, delta, ok = estimate_tilt(KIN, geom, tilt.q[i], th, d0, c0)
        assert ok
        assert th == pytest.approx(tilt.theta_rad[i], abs=1e-4)
        assert delta == pytest.approx(d0 * (1 - tilt.sigma[i]), abs=1e-4)
