"""The default robot (tiltd/data/robots/default.toml, the high-pin scoop; scoop.toml is the one
it replaced, with the same [pick] structure): a robot file's [pick] tuning, the corner
tuck stopped where the tail lies along the bottom, the turning lift, and a pick that succeeds
in the plant."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from tiltd.control import scoop, tuning
from tiltd.control.controller import PickController
from tiltd.control.phases import PickParams
from tiltd.errors import ConfigError
from tiltd.model.kinematics import rot, tail_direction
from tiltd.model.objects import get_object
from tiltd.control.pickplan import plan_pick
from tiltd.model.robot import load_robot
from tiltd.model.scenario import load_scenario
from tiltd_sim.campaign import run_pick


def _ctl(robot: str = "default", **kw: object) -> PickController:
    return PickController(load_robot(robot), get_object("yoga-block"), math.pi / 2,
                          PickParams(**kw))  # type: ignore[arg-type]


def test_robot_tuning_applies_where_the_caller_kept_defaults() -> None:
    rb = load_robot("default")
    tune = tuning.robot_tuning(rb)
    assert tune["corner_stop_flush"] is True and tune["lift_style"] == "turn"
    p = tuning.apply_tuning(PickParams(mode="motion", corner_press_tau_nm=0.3), rb)
    assert p.mode == "motion" and p.corner_stop_flush and p.lift_style == "turn"
    assert p.corner_press_tau_nm == 0.3          # the caller's explicit value wins
    # robots without a [pick] table are untouched
    assert tuning.apply_tuning(PickParams(), load_robot("coaxial-press")) == PickParams()
    # the controller's parameters are the plan's, made from those defaults
    assert _ctl("coaxial-press").p == plan_pick(load_robot("coaxial-press"),
                                                get_object("yoga-block"), math.pi / 2,
                                                PickParams()).params


def test_robot_tuning_rejects_unknown_keys_and_wrong_types(tmp_path: Path) -> None:
    text = (Path(__file__).parents[2] / "tiltd/data/robots/default.toml").read_text("utf-8")
    for bad, key in (("no_such = 1.0", "pick.no_such"), ('lift_s = "slow"', "pick.lift_s"),
                     ('mode = "motion"', "pick.mode")):
        f = tmp_path / "r.toml"
        # in the robot-wide [pick] table (the file ends with an object's own table)
        f.write_text(text.replace("[pick]\n", f"[pick]\n{bad}\n", 1), "utf-8")
        with pytest.raises(ConfigError) as exc:
            tuning.robot_tuning(load_robot(f))
        assert key in str(exc.value) and str(f) in str(exc.value)


def test_flush_cut_ends_the_tuck_with_the_tail_along_the_bottom() -> None:
    ctl = _ctl()
    full, _ = ctl.planner.corner_tuck(ctl.tilt_path.q[-1], ctl.theta_target,
                                      ctl.theta_target - ctl.p.corner_lower_rad,
                                      ctl.p.corner_turn_rad)
    assert ctl.tuck_style == "corner" and len(ctl.tip_path.sigma) < len(full.sigma)
    assert ctl.tip_path.sigma[0] == 0.0 and ctl.tip_path.sigma[-1] == 1.0
    assert len(ctl.corner_press) == len(ctl.tip_path.sigma)
    q, th = ctl.tip_path.q[-1], float(ctl.tip_path.theta_rad[-1])
    td = rot(ctl.kin.fk(q).phi_rad) @ tail_direction(ctl.robot.palm)
    assert float(td @ ctl.geom.bottom_dir(th)) > math.cos(math.radians(2.0))
    _, err = scoop.flush_index(ctl.kin, ctl.geom, full)
    assert abs(err) < math.radians(2.0)


def test_turn_lift_turns_crank_and_palm_by_the_asked_angles() -> None:
    ctl = _ctl()
    lp = ctl.lift_path
    assert lp.name == "lift-turn"
    a0, a1 = ctl.kin.crank_angles(lp.q[0])[0], ctl.kin.crank_angles(lp.q[-1])[0]
    assert math.remainder(a1 - a0, 2 * math.pi) == pytest.approx(ctl.p.lift_crank_rad, abs=1e-6)
    d_phi = ctl.kin.fk(lp.q[-1]).phi_rad - ctl.kin.fk(lp.q[0]).phi_rad
    assert math.remainder(d_phi, 2 * math.pi) == pytest.approx(ctl.p.lift_turn_rad, abs=1e-6)
    np.testing.assert_allclose(lp.q[0], ctl.tip_path.q[-1])
    assert ctl.planner.check(lp, skip_object=True) == []


def test_in_the_plant_the_default_robot_picks_the_yoga_block() -> None:
    r = run_pick(load_robot("default"), load_scenario("yoga-90"))
    assert r["success"] and r["final_phase"] == "hold"
    assert abs(r["eot_error_ms"]) < 50.0
    hold = r["truth_at_phase_start"]["hold"]
    # held on the palm, off the table (the success rule's 60 mm; this robot's turn lift
    # holds it lower than the scoop's: 0.077 m against 0.17 m measured)
    assert hold["on_palm"] and hold["object_com_z_m"] > 0.06
    # the tuck no longer scrapes the table: far under the 6.0 Nm bound the scoop hit
    assert max(r["max_torque_nm"].values()) < 3.0
