"""The beverage container's own plan on the default robot (``[pick.objects.beverage-container]``
in default.toml): the slam 140 mm up the side (the planner's wedge needs >= 133 mm), a tilt
about the top corner B (the wedge) that ends early (29.5 deg, the contact still up the side),
then a taught tuck (joint-space waypoints: the palm lets go, the container leans on the wall by
itself, the tail slides under its bottom) and a turn lift that stands it up on the tail.

What these tests pin (docs/pick.md, "Objects and per-object plans"): the per-object
tuning reaches the controller and the design check and leaves the yoga block's plan alone; the
pivot-B geometry; the plan (tilt, taught tuck, lift) and its design check PASS; the corner tuck
it replaces has no pose on this linkage; one nominal pick in the plant succeeds with the end of
tilt detected within 50 ms of the truth and torques under the rating.
"""

from __future__ import annotations

import math
from importlib import resources
from pathlib import Path

import numpy as np
import pytest

from tiltd.control import tuning
from tiltd.control.controller import PickController
from tiltd.control.design import check_design
from tiltd.control.phases import PickParams
from tiltd.errors import ConfigError, PlanningError
from tiltd.model.objects import get_object
from tiltd.model.robot import load_robot
from tiltd.model.scenario import Scenario
from tiltd_sim.campaign import initial_tilt_mode, run_pick

BEV = "beverage-container"


def test_per_object_tuning_applies_to_its_object_only() -> None:
    robot = load_robot("default")
    bev = tuning.apply_tuning(PickParams(), robot, BEV)
    yoga = tuning.apply_tuning(PickParams(), robot, "yoga-block")
    assert bev.delta0_m == pytest.approx(0.140)
    assert bev.tilt_theta_rad == pytest.approx(math.radians(29.5), abs=1e-4)
    assert len(bev.tuck_waypoints) == 7 and all(len(w) == 2 for w in bev.tuck_waypoints)
    assert bev.press_tau_nm == pytest.approx(5.0) and bev.tilt_pivot == "B"
    # the robot-wide tuning still applies to the container where its table is silent
    assert bev.corner_stop_flush and bev.lift_style == "turn"
    assert yoga.delta0_m == PickParams().delta0_m and yoga.tilt_theta_rad == 0.0
    assert yoga.press_tau_nm == pytest.approx(1.4) and yoga.tilt_pivot == "A"
    # the caller's own value wins over the table
    assert tuning.apply_tuning(PickParams(delta0_m=0.12), robot, BEV).delta0_m == 0.12


def test_bad_per_object_key_names_file_and_key(tmp_path: Path) -> None:
    text = resources.files("tiltd.data").joinpath("robots", "default.toml").read_text("utf-8")
    src = tmp_path / "r.toml"
    src.write_text(text + "\n[pick.objects.steel-box-3]\nno_such_field = 1.0\n", "utf-8")
    for name in ("steel-box-3", "yoga-block", None):     # found whichever object is picked
        with pytest.raises(ConfigError, match="pick.objects.steel-box-3.no_such_field"):
            tuning.robot_tuning(load_robot(str(src)), name)


def test_the_contact_is_high_enough_for_the_wedge() -> None:
    p = tuning.apply_tuning(PickParams(), load_robot("default"), BEV)
    mode = initial_tilt_mode(get_object(BEV), math.pi / 2, p.delta0_m)
    assert mode["mode"] == "{B'1 C B'2}" and mode["wedged"]
    assert mode["delta_b2_m"] < p.delta0_m



def test_container_plan_ends_the_tilt_early_then_a_taught_tuck() -> None:
    ctl = PickController(load_robot("default"), get_object(BEV), math.pi / 2)
    assert ctl.theta_target == pytest.approx(math.radians(29.5), abs=1e-4)
    # planned past the target so the end of tilt fires on the path
    assert ctl.tilt_path.theta_rad[-1] == pytest.approx(math.radians(32.5), abs=1e-3)
    assert ctl.tilt_path.theta_rad[0] == pytest.approx(0.0, abs=1e-3)
    q, delta, _c = ctl.planner.contact_on_path(ctl.tilt_path, ctl.theta_target)
    assert 0.10 < delta < 0.13                  # still up the side: not rolled to D
    assert ctl.tuck_style == "waypoints"
    assert np.allclose(ctl.tip_path.q[0], q)
    assert np.allclose(ctl.tip_path.q[-1], ctl.p.tuck_waypoints[-1])
    assert np.allclose(ctl.lift_path.q[0], ctl.tip_path.q[-1])


def test_slide_to_d_plans_but_the_corner_tuck_after_it_has_no_pose() -> None:
    """Why the tuck is taught: the corner-following tuck (face on D) fails on this linkage."""
    robot = load_robot("default")
    ctl = PickController(robot, get_object(BEV), math.pi / 2)
    th = ctl.theta_target
    q, delta, c = ctl.planner.contact_on_path(ctl.tilt_path, th)
    slide, press = ctl.planner.slide_to_corner(q, th, th, delta, c)
    pose = ctl.kin.fk(slide.q[-1])
    d = ctl.geom.corner_d(th)
    # the slide ends with the arc touching D, tangent to the side; it presses one way
    assert float(np.hypot(pose.x_m - d[0], pose.z_m - d[1])) == pytest.approx(
        robot.palm.arc_radius_m, abs=2e-4)
    assert len(set(press.tolist())) == 1
    with pytest.raises(PlanningError, match="leaves corner D"):
        ctl.planner.corner_tuck(slide.q[-1], th, th - ctl.p.corner_lower_rad,
                                ctl.p.corner_turn_rad, bump_rad=ctl.p.corner_bump_rad)


def test_bad_waypoints_name_file_and_key(tmp_path: Path) -> None:
    text = resources.files("tiltd.data").joinpath("robots", "default.toml").read_text("utf-8")
    src = tmp_path / "r.toml"
    src.write_text(text.replace("[pick]\n", "[pick]\ntuck_waypoints = [[0.1, 0.2, 0.3]]\n", 1),
                   "utf-8")
    with pytest.raises(ConfigError, match="pick.tuck_waypoints"):
        tuning.robot_tuning(load_robot(str(src)), None)


def test_design_check_passes_the_container_plan() -> None:
    rep = check_design(load_robot("default"), get_object(BEV))
    assert rep.ok, rep.problems
    assert rep.tuck_style == "waypoints"
    assert rep.theta_end_deg == pytest.approx(29.5, abs=0.01)
    assert rep.tilt_end_delta_mm > 100.0
    assert rep.tuck_min_table_clearance_mm >= 0.0 and rep.lift_min_table_clearance_mm >= 0.0
    assert check_design(load_robot("default"), get_object("yoga-block")).ok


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
    """One whole pick in the plant (about 5 s here): pushed 140 mm up its side with 5 Nm the
    container leaves the table (A unloaded) and turns about its top corner on the wall, as the
    plan and the estimate model it; the end of tilt is detected at the true tilt; let go, it
    leans on the wall; the taught tuck and the turn lift stand it up on the tail."""
    sc = Scenario("bev-90", BEV, math.pi / 2)
    r = run_pick(load_robot("default"), sc, PickParams())
    ev = [e["reason"] for e in r["events"]]
    assert any(x.startswith("contact") and "delta0 13" in x for x in ev), ev
    assert r["truth_at_phase_start"]["tilt"]["force_a_n"] > 0.0     # on the table at contact
    assert r["eot_reason"].startswith("end of tilt: delta 110")   # the plan's contact at 30 deg
    assert r["truth_at_eot"]["theta_rad"] == pytest.approx(math.radians(30.0),
                                                           abs=math.radians(1.5))
    assert abs(r["eot_error_ms"]) <= 50.0
    tuck = r["truth_at_phase_start"]["tuck"]
    assert tuck["force_a_n"] == 0.0 and tuck["on_palm"]            # wedged, off the table
    assert tuck["object_com_z_m"] > get_object(BEV).com_m[1] + 0.02  # risen, turned about B
    lift = r["truth_at_phase_start"]["lift"]
    assert lift["force_a_n"] > 0.0 and not lift["on_palm"]         # leaning by itself
    assert r["success"], (r["final_phase"], r["truth"])
    assert max(r["max_torque_nm"].values()) <= 6.9


# The campaign draws (``tiltd sim campaign --object beverage-container --seed 0``) that the 4 s
# tilt could not time: seeds 9 and 14 detected 63-67 ms late in motion-force (the estimated
# contact 0.5 mm behind the truth, rolling at 8 mm/s); seeds 3, 10 and 17 (the lowest palm
# frictions) slipped at the end of a motion-mode tilt, the true tilt stalling short of the end.
# With the container's 0.5 s tilt each is picked and timed within 50 ms.
@pytest.mark.slow
@pytest.mark.parametrize(("mode", "seed"), [("motion-force", 9), ("motion-force", 14),
                                            ("motion", 3), ("motion", 10), ("motion", 17)])
def test_hard_draws_are_timed_within_50_ms(mode: str, seed: int) -> None:
    from tiltd_sim.campaign import run_campaign

    res = run_campaign(load_robot("default"), Scenario("bev-90", BEV, math.pi / 2),
                       PickParams(mode=mode), 1, seed)        # that trial of the campaign
    r = res["records"][0]
    assert r["success"], (r["draw"], r["final_phase"], r["last_event"])
    assert not math.isnan(r["eot_error_ms"]), (r["draw"], r["eot_reason"], r["theta_at_eot_deg"])
    assert abs(r["eot_error_ms"]) <= 50.0, (r["draw"], r["eot_error_ms"])
    assert r["tilt_updates"] < 1000                       # the 0.5 s ramp, not the 4 s one
