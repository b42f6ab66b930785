"""The honest verdict: ``robot check`` says pickable or the physical limit, never NaN, and
every pick command refuses an object it rules out before any motion."""

from __future__ import annotations

import json
import math
from dataclasses import replace
from pathlib import Path
from types import SimpleNamespace

import pytest

from tiltd.cli import main
from tiltd.config import load_config
from tiltd.control.design import NotPickable, check_design, limits_of, require_pickable
from tiltd.model.objects import get_object
from tiltd.model.robot import load_robot

USER = Path(__file__).parent / "data" / "user-objects.toml"
LIMITS = {"reach", "torque_rating", "friction_cone", "collision_table", "collision_wall",
          "collision_object", "tuck_gap", "lift_support"}


def _no_nan(text: str) -> dict:
    def refuse(c: str) -> None:
        raise AssertionError(f"{c} in the JSON")
    return json.loads(text, parse_constant=refuse)


@pytest.mark.parametrize("name", ["book-box", "cube-120", "tall-box"])
def test_the_users_objects_get_a_verdict_with_a_physical_limit(
        name: str, capsys: pytest.CaptureFixture[str]) -> None:
    rc = main(["robot", "check", "--object", name, "--catalogue", str(USER), "--json"])
    rep = _no_nan(capsys.readouterr().out)
    assert rep["pickable"] is (rc == 0)
    if not rep["pickable"]:
        assert rep["limit"] in LIMITS and rep["reason"]
        assert rep["limits"][0]["figures"], rep["limits"][0]
        assert all(math.isfinite(v) for v in rep["limits"][0]["figures"].values())
        # pressing elsewhere up the side was tried too, each height with its own limit
        assert rep["x_sweep"] and all(x["limit"] in LIMITS for x in rep["x_sweep"]
                                      if not x["pickable"])


def test_the_yoga_block_is_pickable_with_its_figures(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["robot", "check", "--object", "yoga-block", "--json"]) == 0
    rep = _no_nan(capsys.readouterr().out)
    assert rep["pickable"] is True and rep["limit"] is None and rep["limits"] == []
    # the paper's planner finds a secure tilt; holding it takes less than the motors give
    assert rep["tilt_fc_margin"] > 0.0
    assert 0.0 < rep["press_needed_nm"] < rep["torque_limit_nm"]


def test_limits_rank_friction_and_torque_first() -> None:
    rep = check_design(load_robot("default"), get_object("tall-box", catalogues=[USER]))
    rep.problems = ["corner tuck: the palm passes 3.0 mm into the table",
                    "torque: holding the object in the tilt takes 9.00 Nm at a motor, over",
                    "friction cone: no straight tilt path"]
    kinds = [lim["limit"] for lim in limits_of(rep)]
    assert kinds == ["friction_cone", "torque_rating", "collision_table"]


def test_pick_commands_refuse_a_ruled_out_object_before_motion(
        capsys: pytest.CaptureFixture[str]) -> None:
    rc = main(["sim", "pick", "--object", "book-box", "--catalogue", str(USER)])
    err = capsys.readouterr().err
    assert rc == 1 and "not pickable" in err
    assert any(f": {lim}: " in err for lim in LIMITS), err
    with pytest.raises(NotPickable, match="book-box"):
        require_pickable(load_robot("default"), get_object("book-box", catalogues=[USER]),
                         math.pi / 2)


def test_the_daemon_refuses_to_attach_the_pick_of_a_ruled_out_object() -> None:
    from tiltd.control.pick import attach

    cfg = load_config(None, environ={}, overrides=["pick.object=book-box",
                                                   f"pick.catalogues=[\"{USER}\"]"])
    daemon = SimpleNamespace(cfg=cfg, controller=None)
    with pytest.raises(NotPickable, match="not pickable"):
        attach(daemon)
    assert daemon.controller is None


def test_the_daemon_checks_the_catalogue_object_not_a_campaign_draw(tmp_path: Path) -> None:
    from tiltd.control.pick import attach

    # a draw at the edge of the campaign's spread: the check's own worst case (support
    # friction +20 %, palm -20 %) applied on top of it would rule the block out
    sc = tmp_path / "draw.toml"
    sc.write_text('[scenario]\nobject = "yoga-block"\nsupport_angle_deg = 90.0\n'
                  "mu_support = 0.48\nmu_palm = 0.64\n")
    drawn = check_design(load_robot("default"),
                         replace(get_object("yoga-block"), mu_support=0.48, mu_palm=0.64))
    assert not drawn.ok
    cfg = load_config(None, environ={}, overrides=[f"sim.scenario={sc}"])
    daemon = SimpleNamespace(cfg=cfg, controller=None)
    attach(daemon)
    assert daemon.controller is not None


def test_a_path_problem_is_one_limit_with_its_worst_figure_not_one_per_sample() -> None:
    from tiltd.control.design import merge_path_problems
    probs = [f"approach sigma={s:.2f}: palm {v:.1f} mm from the table"
             for s, v in ((0.0, -12.8), (0.5, -13.5), (1.0, -12.9))]
    probs += ["tilt sigma=0.10: palm 1.0 mm from the wall", "tilt: joint limits [0.1, 0.2]"]
    assert merge_path_problems(probs) == [
        "approach sigma=0.00-1.00: palm -13.5 mm from the table (the worst)",
        "tilt sigma=0.10: palm 1.0 mm from the wall", "tilt: joint limits [0.1, 0.2]"]


def test_the_users_objects_are_ruled_out_by_their_physics_with_figures() -> None:
    robot = load_robot("default")
    book = check_design(robot, get_object("book-box", catalogues=[USER])).to_dict()
    # a 30 mm high book: the palm's approach to its side passes into the table, once
    assert book["limit"] == "collision_table"
    assert book["limits"][0]["figures"]["min_table_clearance_mm"] < 0.0
    assert sum(lim["detail"].startswith("approach") for lim in book["limits"]) == 1
    cube = check_design(robot, get_object("cube-120", catalogues=[USER]), sweep_x=False)
    # the cube is secure only in the wedge (pressed high); the squeeze that carries it there
    # is many times its weight
    assert cube.limits[0]["limit"] == "torque_rating" and cube.plan["tilt_pivot"] == "B"
    figs = cube.limits[0]["figures"]
    assert figs["press_needed_nm"] > figs["torque_limit_nm"]
    assert figs["press_needed_n"] > 5 * 0.5 * 9.81
    assert "N at C" in cube.limits[0]["detail"]
    tall = check_design(robot, get_object("tall-box", catalogues=[USER]), sweep_x=False)
    # secure only pressed near the top of its 300 mm side, out of the linkage's reach
    assert tall.limits[0]["limit"] == "reach"
    figs = tall.limits[0]["figures"]
    assert 250.0 < figs["secure_press_from_mm"] <= figs["secure_press_to_mm"] < 300.0
    assert "secure tilt only pressed" in tall.limits[0]["detail"]


def test_a_press_height_the_caller_fixes_is_named_in_the_friction_limit() -> None:
    rep = check_design(load_robot("default"), get_object("tall-box", catalogues=[USER]),
                       delta0_m=0.05)
    assert rep.limits[0]["limit"] == "friction_cone"
    assert "pressed 50 mm up the side" in rep.limits[0]["detail"]


def test_the_refusal_names_the_check_to_run_with_the_users_catalogue() -> None:
    with pytest.raises(NotPickable) as err:
        require_pickable(load_robot("default"), get_object("cube-120", catalogues=[USER]),
                         math.radians(61.0))
    assert f"[tiltd robot check --object cube-120 --catalogue {USER} --support-angle 61 " \
        "for the whole report]" in str(err.value)


def test_a_wedged_tilt_rolled_to_d_is_refused_and_a_short_one_is_not() -> None:
    # a 0.19 x 0.10 m box pressed at X is wedged (A off the table) and would roll to D: its
    # height on the wall is unobserved, so no press height is accepted for it
    box = replace(get_object("yoga-block"), name="box-19x10", bottom_m=0.19, top_m=0.19,
                  height_m=0.10, com_m=(0.095, 0.05), mass_kg=0.5)
    rep = check_design(load_robot("default"), box).to_dict()
    assert rep["pickable"] is False and rep["limit"] == "wedge"
    assert "rolls the contact to D" in rep["reason"] and "45-75 mm" in rep["reason"]
    figs = rep["limits"][0]["figures"]
    assert figs["side_mm"] == pytest.approx(100.0) and figs["secure_press_from_mm"] > 0
    # the container's wedge ends early, where it leans by itself: accepted, about B
    bev = check_design(load_robot("default"), get_object("beverage-container")).to_dict()
    assert bev["pickable"] is True and bev["plan"]["tilt_pivot"] == "B"
