"""The per-object plan's parts (tiltd.control.pickplan, tiltd.control.freetuck): the quasi-static
lean check, the wedge's holding force, the margin table of the tilt's watch, the press point
from the paper's planner, and the searched tuck's clearance. No physics simulation."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from tiltd.control import freetuck, tuning
from tiltd.control.geometry import SceneGeometry
from tiltd.control.phases import PickParams
from tiltd.control.pickplan import MarginTable, fc_scores, lean_range_rad, plan_pick
from tiltd.errors import PlanningError
from tiltd.mechanics.force_closure import (
    ForceClosureSolver,
    Friction,
    holding_force,
    stands_unaided,
)
from tiltd.mechanics.geometry import contact_geometry
from tiltd.model.kinematics import Kinematics, outline
from tiltd.model.objects import get_object
from tiltd.model.robot import load_robot

BEV = "beverage-container"


def test_the_container_leans_by_itself_and_the_yoga_block_only_on_its_side() -> None:
    bev, yoga = get_object(BEV), get_object("yoga-block")
    lo, hi = lean_range_rad(bev, math.pi / 2, 0.8, math.radians(80.0))  # type: ignore[misc]
    assert math.radians(20.0) < lo < math.radians(30.0) < hi
    # the wide, low block leans only when nearly on its side
    assert lean_range_rad(yoga, math.pi / 2, 0.8, math.radians(80.0))[0] > math.radians(60.0)  # type: ignore[index]
    # without friction nothing leans; at 30 deg the container does, with the palm's force 0
    g = contact_geometry(bev, math.pi / 2, math.radians(30.0), 0.1)
    assert stands_unaided(g, Friction(0.24, 0.24, 0.64), bev.mass_kg)
    assert not stands_unaided(g, Friction(0.0, 0.0, 0.64), bev.mass_kg)


def test_the_wedge_needs_more_palm_force_than_with_a_on_the_table() -> None:
    bev = get_object(BEV)
    fr = Friction(bev.mu_support, bev.mu_support, bev.mu_palm)
    g = contact_geometry(bev, math.pi / 2, math.radians(10.0), 0.14)
    free, wedge = holding_force(g, fr, bev.mass_kg), holding_force(g, fr, bev.mass_kg, ("A",))
    assert 0.0 <= free < wedge < math.inf
    # B and C alone must carry the weight by friction: at least m g / (mu_B + mu_C)
    assert wedge >= bev.mass_kg * 9.81 / (bev.mu_support + bev.mu_palm) * 0.9


def test_the_margin_table_matches_the_lp_on_its_grid() -> None:
    yoga = get_object("yoga-block")
    table = MarginTable.build(yoga, math.pi / 2, n=11)
    solver = ForceClosureSolver()
    fr = Friction(yoga.mu_support, yoga.mu_support, yoga.mu_palm)
    for i, j in [(1, 3), (4, 7), (6, 2)]:
        th, de = table.theta0 + i * table.dtheta, table.delta0 + j * table.ddelta
        lp = solver.solve(contact_geometry(yoga, math.pi / 2, th, de), fr).margin
        assert table.at(th, de) == pytest.approx(lp, abs=1e-6)
    # between grid points: bilinear
    th, de = table.theta0 + 2.5 * table.dtheta, table.delta0 + 4.0 * table.ddelta
    v = table.values
    assert table.at(th, de) == pytest.approx(0.5 * (v[2][4] + v[3][4]))


def test_the_press_point_is_the_lowest_secure_height_when_x_is_not() -> None:
    bev = get_object(BEV)
    scores = fc_scores(bev, math.pi / 2, [0.0652, 0.130, 0.135, 0.140])
    assert scores[0][0] < 0.0 and scores[1][0] < 0.03 <= scores[3][0]
    robot = load_robot("default")
    p = tuning.apply_tuning(PickParams(fc_margin_min=0.5), robot)
    with pytest.raises(PlanningError, match="friction cone"):
        plan_pick(robot, bev, math.pi / 2, p)


def test_the_searched_tuck_clears_table_wall_and_the_leaning_object() -> None:
    robot = load_robot("default")
    kin = Kinematics(robot)
    plan = plan_pick(robot, get_object(BEV), math.pi / 2,
                     tuning.apply_tuning(PickParams(), robot))
    p = plan.params
    rest = SceneGeometry(get_object(BEV), math.pi / 2)
    from tiltd.control.plan import PickPlanner
    tilt_planner = PickPlanner(kin, SceneGeometry(get_object(BEV), math.pi / 2, pivot="B"))
    tilt = tilt_planner.tilt_rolling(p.delta0_m, None, p.tilt_theta_rad + p.tilt_overshoot_rad)
    q_end = tilt_planner.contact_on_path(tilt, p.tilt_theta_rad)[0]
    path = PickPlanner(kin, rest).waypoints(q_end, p.tuck_waypoints, n=400)
    out = outline(robot.palm, n_arc=24)
    for s, q in zip(path.sigma, path.q, strict=True):
        pose = kin.fk(q)
        pts = np.array([pose.point(v) for v in out])
        assert pts[:, 1].min() > 0.0, s                       # never into the table
        assert (pts @ rest.wall_normal).min() > 0.001, s      # nor the wall
        if s > 0.1:                                           # once it let go: not the object
            pen = PickPlanner(kin, rest).penetration_m(pose, p.tilt_theta_rad)
            assert pen < 0.001, s
    # it ends with the tail flush under the bottom, under the centre of mass
    goals = freetuck.insertion_goals(kin, rest, p.tilt_theta_rad, q_end)
    f = next(f for q, f in goals if np.allclose(q, p.tuck_waypoints[-1]))
    assert abs(f["tail_angle_deg"]) <= 5.0
    com = get_object(BEV).com_m[0] * 1000
    assert f["support_from_mm"] <= com <= f["support_to_mm"]


def test_the_press_goes_up_the_side_until_the_palm_clears_the_table() -> None:
    from tiltd.control.plan import PickPlanner
    from tiltd.model.objects import make_profile
    robot = load_robot("default")
    low = make_profile("low-box", 0.19, 0.19, 0.05, depth_m=0.15, mass_kg=0.5,
                       mu_support=0.4, mu_palm=0.8)
    p = tuning.apply_tuning(PickParams(), robot)
    plan = plan_pick(robot, low, math.pi / 2, p)
    # the lowest secure press (20 mm) would put the arc, 33.5 mm in radius, into the table
    assert plan.delta0_m > robot.palm.arc_radius_m
    planner = PickPlanner(Kinematics(robot), SceneGeometry(low, math.pi / 2, pivot=plan.pivot))
    approach = planner.approach(plan.delta0_m, p.standoff_m, p.overtravel_m, plan.tilt.q[0])
    assert not [m for m in planner.check(approach, skip_object=True) if "table" in m]
    # pressed where the caller says, it stays there
    at20 = plan_pick(robot, low, math.pi / 2, replace(p, delta0_m=0.02))
    assert at20.delta0_m == pytest.approx(0.02)
