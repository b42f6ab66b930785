"""Print the searched tuck of an object's plan (no physics), and how long the search takes.

The search itself is planner code (:mod:`tiltd.control.freetuck`, run by
:func:`tiltd.control.pickplan.plan_pick` when the tilt ends where the object leans on the wall
by itself): the candidate goals (the tail flush under the bottom), the joint-space path's
corners to the first one reached, and the turn lift clear of table and wall.

Usage::

    python bench/taught_tuck.py [--robot default] [--object beverage-container] [--top 8]
"""

from __future__ import annotations

import argparse
import math
import sys
import time

import numpy as np

from tiltd.control import freetuck, tuning
from tiltd.control.geometry import SceneGeometry
from tiltd.control.phases import PickParams
from tiltd.control.pickplan import plan_pick
from tiltd.control.plan import PickPlanner
from tiltd.model.kinematics import Kinematics
from tiltd.model.objects import get_object
from tiltd.model.robot import load_robot


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--robot", default="default")
    ap.add_argument("--object", default="beverage-container")
    ap.add_argument("--catalogue", action="append", default=[])
    ap.add_argument("--top", type=int, default=8)
    args = ap.parse_args(argv)
    robot = load_robot(args.robot)
    obj = get_object(args.object, catalogues=args.catalogue)
    kin = Kinematics(robot)
    t0 = time.process_time()
    plan = plan_pick(robot, obj, math.pi / 2, tuning.apply_tuning(PickParams(), robot))
    t_plan = time.process_time() - t0
    p = plan.params
    print(f"plan: {t_plan:.2f} s CPU; press {1000 * p.delta0_m:.1f} mm up the side, pivot "
          f"{plan.pivot}, tuck {plan.tuck}")
    if not p.ends_early:
        print("the tilt rolls to D: the corner-following tuck, no search")
        return 0
    planner = PickPlanner(kin, SceneGeometry(obj, math.pi / 2, pivot=p.tilt_pivot))
    assert plan.tilt is not None
    q_end = planner.contact_on_path(plan.tilt, p.tilt_theta_rad)[0]
    rest = SceneGeometry(obj, math.pi / 2)
    t0 = time.process_time()
    goals = freetuck.insertion_goals(kin, rest, p.tilt_theta_rad, q_end)
    t_goals = time.process_time() - t0
    for q, f in goals[:args.top]:
        print(f"goal {q[0]:+.3f} {q[1]:+.3f}: support {f['support_from_mm']:.0f}-"
              f"{f['support_to_mm']:.0f} mm from A, tail {f['tail_angle_deg']:+.1f} deg, "
              f"{f['table_mm']:.1f} mm over the table")
    t0 = time.process_time()
    k, pts = freetuck.search_path(kin, rest, p.tilt_theta_rad, q_end, [q for q, _ in goals])
    t_path = time.process_time() - t0
    print(f"end of tilt {np.round(q_end, 4).tolist()} at {math.degrees(p.tilt_theta_rad):.1f} "
          f"deg; path to goal {k}: {np.round(pts, 4).tolist()}")
    print(f"lift: crank {math.degrees(p.lift_crank_rad):+.1f} deg, palm "
          f"{math.degrees(p.lift_turn_rad):+.1f} deg; search CPU: goals {t_goals:.2f} s, path "
          f"{t_path:.2f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
