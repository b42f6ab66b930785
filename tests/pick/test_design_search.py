"""``tiltd robot design``: robot variants scored by the verdict, the best written as a robot."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest

from tiltd.cli import main
from tiltd.control import tuning
from tiltd.control.design import check_design
from tiltd.control.design_search import (
    BOX,
    DesignSearchError,
    SearchSpec,
    build_variant,
    robot_toml,
    screen_objects,
    search,
    start_params,
    variant_pick,
)
from tiltd.model.objects import get_object
from tiltd.model.robot import load_robot
from tiltd_sim.envelope import Family, load_family

# two objects: the default robot accepts the yoga block's profile, not the taller one
SMALL = Family(bottom_m=(0.23,), height_m=(0.076, 0.10), mass_kg=(0.2,))


def _accepted(robot_path: str, objects: list) -> int:
    robot = load_robot(robot_path)
    return sum(check_design(robot, o, sweep_x=False).ok for o in objects)


def test_the_start_variant_is_the_robot_and_its_file_loads_back(tmp_path: Path) -> None:
    base = load_robot("default")
    x0 = start_params(base)
    assert set(x0) == set(BOX)
    robot = build_variant(base, x0, get_object("yoga-block"), name="again")
    assert robot.crank_m == pytest.approx(base.crank_m, abs=1e-4)
    for a, b in zip(robot.motors, base.motors, strict=True):
        assert a.zero_offset_rad == pytest.approx(b.zero_offset_rad, abs=1e-4)
    path = tmp_path / "again.toml"
    path.write_text(robot_toml(robot, variant_pick(base, robot, x0)), encoding="utf-8")
    back = load_robot(path)
    assert back.name == "again"
    assert back.base_m == pytest.approx(base.base_m) and back.pin_m == pytest.approx(base.pin_m)
    assert back.palm.tail_length_m == pytest.approx(base.palm.tail_length_m)
    # the same [pick] tuning (the per-object tables left out)
    mine, theirs = tuning.robot_tuning(back), tuning.robot_tuning(base)
    assert mine.keys() == theirs.keys()
    for k, v in theirs.items():
        assert mine[k] == (pytest.approx(v, rel=1e-5) if isinstance(v, float) else v), k


def test_a_changed_tail_is_in_the_variant() -> None:
    base = load_robot("default")
    x = {**start_params(base), "tail_m": 0.23, "arc_to_deg": 300.0}
    robot = build_variant(base, x, get_object("yoga-block"))
    assert robot.palm.tail_length_m == 0.23
    assert math.degrees(robot.palm.arc_to_rad) == pytest.approx(300.0)
    with pytest.raises(DesignSearchError, match="must lie on the arc"):
        build_variant(base, {**x, "arc_to_deg": 270.0}, get_object("yoga-block"))


def test_a_smaller_arc_presses_lower_and_keeps_the_slam_pose() -> None:
    from tiltd.control.pickplan import x_delta_m
    base = load_robot("default")
    x = {**start_params(base), "arc_radius_m": 0.025}
    robot = build_variant(base, x, get_object("yoga-block"))
    assert robot.palm.arc_radius_m == 0.025
    # X and Y keep their angles: the arc from X to Y, X's height up the side, scales
    assert x_delta_m(robot) == pytest.approx(x_delta_m(base) * 0.025 / base.palm.arc_radius_m)
    assert robot.crank_m != pytest.approx(base.crank_m, abs=1e-4)   # refitted to the slam
    with pytest.raises(DesignSearchError, match="thickness"):
        build_variant(base, {**x, "arc_radius_m": 0.01}, get_object("yoga-block"))


def test_the_screen_keeps_the_heaviest_of_each_shape() -> None:
    objs = Family(bottom_m=(0.15, 0.23), height_m=(0.076,), mass_kg=(0.2, 0.5, 0.3)).objects()
    screen = screen_objects(objs)
    assert len(screen) == 2 and {o.mass_kg for o in screen} == {0.5}
    assert {o.bottom_m for o in screen} == {0.15, 0.23}


def test_the_search_is_deterministic_for_a_seed() -> None:
    spec = SearchSpec("default", tuple(SMALL.objects()), get_object("yoga-block"),
                      vary=("tail_m", "turn_deg"))
    a = search(spec, samples=4, batch=2, seed=5, workers=1)
    b = search(spec, samples=4, batch=2, seed=5, workers=2)
    assert a["history"] == b["history"]
    assert a["samples"] == 4 and a["start"]["index"] == 0
    assert a["best"]["accepted"] >= a["start"]["accepted"] == 1
    # only the varied numbers change
    moved = {k for h in a["history"][1:] for k, v in h["x"].items()
             if v != pytest.approx(a["start"]["x"][k])}
    assert moved <= {"tail_m", "turn_deg"} and moved
    with pytest.raises(DesignSearchError, match="unknown design parameters"):
        search(SearchSpec("default", spec.objects, spec.reference, vary=("wings",)), samples=1)


def test_the_command_writes_a_robot_the_verdict_accepts_at_least_as_often(
        tmp_path: Path) -> None:
    out, js = tmp_path / "variant.toml", tmp_path / "search.json"
    rc = main(["robot", "design", "--bottom", "0.23", "--height", "0.076,0.10", "--mass", "0.2",
               "--vary", "tail_m,arc_to_deg,bump_rad", "--samples", "4", "--batch", "2",
               "--seed", "2", "--workers", "1", "--out", str(out), "--json", str(js)])
    assert rc == 0
    data = json.loads(js.read_text())
    objects = SMALL.objects()
    assert data["objects"] == [o.name for o in objects] and data["seed"] == 2
    robot = load_robot(out)
    assert robot.name == "variant"
    got = _accepted(str(out), objects)
    assert got == data["best"]["accepted"] >= _accepted("default", objects)
    assert "tiltd robot design" in out.read_text().splitlines()[0]


def test_bad_options_and_family_files(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    assert main(["robot", "design", "--vary", "wings"]) == 2
    assert main(["robot", "design", "--box", "tail_m=0.3:0.2"]) == 2
    good = tmp_path / "fam.toml"
    good.write_text("[family]\nbottom_m = [0.2, 0.23]\nheight_m = 0.076\ndepth_m = 0.1\n")
    fam = load_family(str(good))
    assert fam.bottom_m == (0.2, 0.23) and fam.height_m == (0.076,) and fam.depth_m == 0.1
    assert len(fam.objects()) == 2 * len(fam.mass_kg)
    bad = tmp_path / "bad.toml"
    bad.write_text("[family]\nbottom = [0.2]\n")
    capsys.readouterr()
    rc = main(["robot", "envelope", "--family", str(bad), "--trials", "0", "--workers", "1"])
    err = capsys.readouterr().err
    assert rc == 1 and str(bad) in err and "family.bottom" in err and "Traceback" not in err
