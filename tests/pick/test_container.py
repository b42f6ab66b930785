"""The beverage container's plan on the default robot, from the planner (no per-object table):
the press 140 mm up the side (the paper's planner: the wedge needs >= 133 mm; the first 5 mm
step with a margin of 0.03), a tilt about the top corner B that ends early where the container
leans on the wall by itself, the searched tuck that lets go and slides the tail under its
bottom, and a turn lift clear of table and wall.

What these tests pin (docs/pick.md, "The object's plan"): the plan's numbers and their
reasons; a robot file with a per-object table is refused; the pivot-B geometry; the design
check PASSes the plan; one nominal pick in the plant succeeds with the end of tilt detected
within 50 ms of the truth and torques under the rating.
"""

from __future__ import annotations

import math
import tomllib
from importlib import resources
from pathlib import Path

import numpy as np
import pytest

from tiltd.control import tuning
from tiltd.control.controller import PickController
from tiltd.control.design import check_design
from tiltd.control.phases import PickParams
from tiltd.control.pickplan import plan_pick
from tiltd.errors import ConfigError
from tiltd.model.objects import get_object
from tiltd.model.robot import load_robot
from tiltd.model.scenario import Scenario
from tiltd_sim.campaign import initial_tilt_mode, run_pick

BEV = "beverage-container"


def _plan(name: str = BEV):  # type: ignore[no-untyped-def]
    robot = load_robot("default")
    return plan_pick(robot, get_object(name), math.pi / 2,
                     tuning.apply_tuning(PickParams(), robot))


def test_the_container_plan_comes_from_the_planner() -> None:
    plan = _plan()
    p = plan.params
    assert p.delta0_m == pytest.approx(0.140)            # the wedge's first secure 5 mm step
    assert plan.fc_margin is not None and plan.fc_margin >= p.fc_margin_min
    assert plan.pivot == "B" and plan.mode == "{B'1 C B'2}"
    # leans by itself from 24.5 deg with frictions -20 %: the tilt ends 5 deg past that
    assert plan.leans_from_rad == pytest.approx(math.radians(24.5), abs=1e-6)
    assert p.tilt_theta_rad == pytest.approx(math.radians(29.5), abs=1e-6)
    assert 0.105 < p.eot_delta_m < 0.115                 # the contact still up the side
    assert p.tilt_s == pytest.approx((0.140 - p.eot_delta_m) / p.contact_speed_m_s)
    assert plan.tuck == "searched" and len(p.tuck_waypoints) >= 3
    assert p.lift_style == "turn" and p.lift_turn_rad < -0.3
    yoga = _plan("yoga-block")
    assert yoga.pivot == "A" and yoga.tuck == "corner"
    assert yoga.params.tilt_theta_rad == 0.0 and yoga.params.tilt_s == 4.0
    assert yoga.params.delta0_m == pytest.approx(0.0652, abs=1e-4)     # the robot's X


def test_the_callers_own_press_point_is_kept() -> None:
    robot = load_robot("default")
    p = tuning.apply_tuning(PickParams(delta0_m=0.15), robot)
    assert plan_pick(robot, get_object(BEV), math.pi / 2, p).params.delta0_m == 0.15


def test_a_robot_file_with_a_per_object_table_is_refused(tmp_path: Path) -> None:
    text = resources.files("tiltd.data").joinpath("robots", "default.toml").read_text("utf-8")
    src = tmp_path / "r.toml"
    src.write_text(text + "\n[pick.objects.steel-box-3]\ndelta0_m = 0.1\n", "utf-8")
    with pytest.raises(ConfigError, match="pick.objects.steel-box-3") as err:
        tuning.robot_tuning(load_robot(str(src)))
    assert str(src) in str(err.value) and "per-object" in str(err.value)
    assert "objects" not in tomllib.loads(text)["pick"]     # the packaged robot has none


def test_the_contact_is_high_enough_for_the_wedge() -> None:
    p = _plan().params
    mode = initial_tilt_mode(get_object(BEV), math.pi / 2, p.delta0_m)
    assert mode["mode"] == "{B'1 C B'2}" and mode["wedged"]
    assert mode["delta_b2_m"] < p.delta0_m


def test_container_tilt_ends_early_then_the_searched_tuck() -> None:
    ctl = PickController(load_robot("default"), get_object(BEV), math.pi / 2)
    assert ctl.theta_target == pytest.approx(math.radians(29.5), abs=1e-4)
    # planned past the target so the end of tilt fires on the path
    assert ctl.tilt_path.theta_rad[-1] == pytest.approx(math.radians(32.5), abs=1e-3)
    q, delta, _c = ctl.planner.contact_on_path(ctl.tilt_path, ctl.theta_target)
    assert delta == pytest.approx(ctl.p.eot_delta_m, abs=1e-9)
    assert ctl.tuck_style == "waypoints"
    assert np.allclose(ctl.tip_path.q[0], q)
    assert np.allclose(ctl.tip_path.q[-1], ctl.p.tuck_waypoints[-1])
    assert np.allclose(ctl.lift_path.q[0], ctl.tip_path.q[-1])
    # the press from the physics: 4x the torque holding it in the wedge (A off the table),
    # at most the torque limit
    assert ctl.p.press_tau_nm == pytest.approx(min(4.0 * ctl.hold_torque_nm,
                                                   ctl.p.torque_limit_nm))
    assert ctl.hold_torque_nm > 0.5


def test_design_check_passes_the_container_plan() -> None:
    rep = check_design(load_robot("default"), get_object(BEV))
    assert rep.ok, rep.problems
    assert rep.tuck_style == "waypoints"
    assert rep.theta_end_deg == pytest.approx(29.5, abs=0.01)
    assert rep.tilt_end_delta_mm > 100.0
    assert rep.tuck_min_table_clearance_mm >= 0.0 and rep.lift_min_table_clearance_mm >= 0.0
    assert rep.plan["tilt_pivot"] == "B" and rep.plan["tuck"] == "searched"


def test_pivot_b_turns_about_the_top_corner_held_on_the_wall() -> None:
    from tiltd.control.geometry import SceneGeometry
    obj = get_object(BEV)
    a, b = SceneGeometry(obj), SceneGeometry(obj, pivot="B")
    rest = a.polygon(0.0)
    assert np.allclose(b.polygon(0.0), rest)
    poly = b.polygon(math.radians(20.0))
    assert np.allclose(poly[3], rest[3])                      # B where it rested
    th = math.radians(20.0)             # A hangs 160 mm below B, 10 mm (the overhang) off it
    assert poly[0][1] == pytest.approx(0.160 * (1 - math.cos(th)) + 0.010 * math.sin(th),
                                       abs=1e-4)
    assert a.polygon(math.radians(20.0))[0][1] == pytest.approx(0.0)   # A on the table
    with pytest.raises(ValueError, match="pivot"):
        SceneGeometry(obj, pivot="C")


def test_container_is_picked_nominal_draw() -> None:
    """One whole pick in the plant: pushed 140 mm up its side the container leaves the table
    (A unloaded) and turns about its top corner on the wall, as the plan and the estimate
    model it; the end of tilt is detected at the true tilt; let go, it leans on the wall; the
    searched tuck and the turn lift stand it up on the tail."""
    sc = Scenario("bev-90", BEV, math.pi / 2)
    r = run_pick(load_robot("default"), sc, PickParams())
    ev = [e["reason"] for e in r["events"]]
    assert any(x.startswith("contact") and "delta0 13" in x for x in ev), ev
    assert r["truth_at_phase_start"]["tilt"]["force_a_n"] > 0.0     # on the table at contact
    assert r["eot_reason"].startswith("end of tilt: delta 11")     # the plan's contact
    assert r["truth_at_eot"]["theta_rad"] == pytest.approx(math.radians(30.0),
                                                           abs=math.radians(1.5))
    assert abs(r["eot_error_ms"]) <= 50.0
    tuck = r["truth_at_phase_start"]["tuck"]
    assert tuck["force_a_n"] == 0.0 and tuck["on_palm"]            # wedged, off the table
    lift = r["truth_at_phase_start"]["lift"]
    assert lift["force_a_n"] > 0.0             # let go, back on the table, the tail under it
    assert r["success"], (r["final_phase"], r["truth"])
    assert max(r["max_torque_nm"].values()) <= 6.9
