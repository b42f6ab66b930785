"""The design check: can this robot tilt this object and then turn its palm about Y?

For a robot description, an object and a support angle it plans the slam approach and the
rolling tilt, finds the end-of-tilt pose (corner D on the arc), and measures how far Y -- the
arc point where the contact ends -- is from line OJ, the only line the palm can instantaneously
rotate about (J moves at right angles to OJ). It says how far off it is and what would fix it
(move the base O, change the crank length, or move the pin J), and checks joint limits,
table/wall clearance and the linkage's distance from a dead point along the way.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from tiltd.control.geometry import ObjectLike, SceneGeometry
from tiltd.control.plan import PickPlanner
from tiltd.errors import PlanningError
from tiltd.kinematics import Kinematics, arc_point
from tiltd.robot import RobotDescription

ICR_TOLERANCE_M = 0.002


@dataclass
class DesignReport:
    """Result of :func:`check_design` (JSON-safe via ``to_dict``)."""

    robot: str
    object: str
    support_angle_deg: float
    ok: bool = False
    theta_end_deg: float = float("nan")
    contact_end_deg: float = float("nan")       # arc normal angle where the contact ends
    y_deg: float = float("nan")                 # Y as described
    y_gap_mm: float = float("nan")              # arc length between Y and the real end contact
    icr_offset_mm: float = float("nan")         # distance from the end contact to line OJ
    y_icr_offset_mm: float = float("nan")       # distance from Y (as described) to line OJ
    min_table_clearance_mm: float = float("nan")
    min_linkage_margin_deg: float = float("nan")
    problems: list[str] = field(default_factory=list)
    fixes: list[str] = field(default_factory=list)

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


def check_design(robot: RobotDescription, obj: ObjectLike,
                 support_angle_rad: float = math.pi / 2, delta0_m: float | None = None
                 ) -> DesignReport:
    """Check the tilt and the Y-on-OJ condition for one object (see module docstring)."""
    kin = Kinematics(robot)
    geom = SceneGeometry(obj, support_angle_rad)
    planner = PickPlanner(kin, geom)
    palm = robot.palm
    rep = DesignReport(robot.name, obj.name, math.degrees(support_angle_rad),
                       y_deg=math.degrees(palm.y_normal_rad))
    d0 = delta0_m if delta0_m is not None else palm.arc_radius_m * (
        palm.y_normal_rad - palm.x_normal_rad)
    if d0 > obj.height_m:
        rep.problems.append(f"X to Y is {1000 * d0:.1f} mm of arc but the object's side is "
                            f"{1000 * obj.height_m:.1f} mm: X would start above the object")
        rep.fixes.append("move X closer to Y on the arc (x_normal_deg) or pick a taller pose")
        return rep
    try:
        approach = planner.approach(d0, 0.015, 0.0)
        tilt = planner.tilt_rolling(d0, approach.q[-1])
    except PlanningError as exc:
        rep.problems.append(f"no rolling tilt from X: {exc}")
        rep.fixes.append("the pin J cannot stay on its crank circle while the object rolls on "
                         "the arc: change base_m / crank_m so that circle passes through the "
                         "pin's positions at the start and the end of the tilt")
        return rep
    q_end = tilt.q[-1]
    th_end = float(tilt.theta_rad[-1])
    rep.theta_end_deg = math.degrees(th_end)
    c_end = palm.x_normal_rad + d0 / palm.arc_radius_m
    rep.contact_end_deg = math.degrees(c_end)
    rep.y_gap_mm = 1000 * palm.arc_radius_m * (palm.y_normal_rad - c_end)
    pose = kin.fk(q_end)
    c_world = pose.point(arc_point(palm, c_end))
    y_world = pose.point(arc_point(palm, palm.y_normal_rad))
    rep.icr_offset_mm = 1000 * kin.icr_offset_m(q_end, c_world)
    rep.y_icr_offset_mm = 1000 * kin.icr_offset_m(q_end, y_world)
    for path in (approach, tilt):
        rep.problems.extend(planner.check(path, skip_object=path.name == "approach"))
    zs, margins = [], []
    from tiltd.kinematics import outline
    out = outline(palm)
    for q in np.vstack([approach.q, tilt.q]):
        p = kin.fk(q)
        zs.append(min(p.point(v)[1] for v in out))
        margins.append(kin.parallelogram_angle(q))
    rep.min_table_clearance_mm = 1000 * float(min(zs))
    rep.min_linkage_margin_deg = math.degrees(float(min(margins)))
    if rep.icr_offset_mm > 1000 * ICR_TOLERANCE_M:
        j = kin.pin_world(q_end)
        oj = j - kin.o
        n = np.array([-oj[1], oj[0]]) / float(np.hypot(*oj))
        side = float((c_world - kin.o) @ n)
        rep.problems.append(f"Y is {rep.icr_offset_mm:.1f} mm off line OJ at the end of tilt: "
                            "turning the palm about it would push into the object or slide off")
        rep.fixes.append(f"move the base O by {1000 * side:+.1f} mm along "
                         f"({n[0]:+.2f}, {n[1]:+.2f}) (then re-fit crank_m), or move the pin "
                         f"J by the same amount in the palm frame, so that O, J and Y line up")
    if abs(rep.y_gap_mm) > 2.0:
        rep.problems.append(f"the contact ends {rep.y_gap_mm:+.1f} mm of arc from Y as described")
        rep.fixes.append(f"set y_normal_deg = {rep.contact_end_deg:.2f}")
    rep.ok = not rep.problems
    return rep
