"""The design check: can this robot tilt this object and then tuck its palm under it?

For a robot description, an object and a support angle it plans the slam approach and the
rolling tilt and finds the end-of-tilt pose (corner D on the arc). Then the two tuck questions:

- Rotate about Y (the original check, kept as a tool): the palm can only turn about a point of
  line OJ (J moves at right angles to OJ), so an exact turn about Y -- the arc point where the
  contact ends -- needs Y on OJ. More generally, keeping the face on D while turning needs the
  instantaneous centre on the contact normal at D (the line through D and the arc centre): OJ
  must cross that normal (reported: where, and at what angle). With the pin J at the arc centre
  OJ always passes through the centre, so this holds trivially for any pose, and the Y-on-OJ
  distance is then just |OY| sin(angle OJ, OY) -- not a condition on the design any more.
- Corner-following tuck (what the controller runs), as this robot's ``[pick]`` tuning asks for
  it (turn, tilt change, stop where the tail lies flush along the bottom; without a tuning the
  defaults: ``TUCK_TURN_DEG`` with the tilt dropping ``TUCK_LOWER_DEG``): can the palm turn
  with its working face kept on D, D sliding from the arc onto the tail, the pin staying on its
  crank circle? That is a finite-angle condition the instantaneous one above does not settle.
  Reported: how far the turn gets, the table and wall clearance along it, and how much of the
  tail ends up under the object against the distance from D to the object's centre of mass
  (the lift needs the tail under it).
- The start of the lift (a flush tuck end only): the object lies on the tail at the tuck's end
  tilt, steeper than the palm's friction cone, held by the wall. Quasi-statically (the
  object's corner on the wall sliding up, its friction pointing down; the least wall force that
  stops it sliding down the tail), the tail's normal force must act between the tail's tip and
  D; :func:`lift_support_margin` says how far inside the tail (beyond the tip) it acts. A
  negative margin: the object pivots about the tip and stands up against the wall. Reported for
  the catalogue frictions and for the worst +-20 % draw (support +20 %, palm -20 %).

It says what is wrong and what would fix it, and checks joint limits, table/wall clearance and
the linkage's distance from a dead point along the way.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field, replace
from typing import Any

import numpy as np

from tiltd.control.geometry import ObjectLike, SceneGeometry
from tiltd.control.phases import PickParams
from tiltd.control.plan import JointPath, PickPlanner, face_sigma
from tiltd.errors import PlanningError
from tiltd.model.kinematics import Kinematics, arc_point
from tiltd.model.robot import RobotDescription

ICR_TOLERANCE_M = 0.002
WALL_TOLERANCE_M = 0.002       # as the planner's tolerance for the palm into the object
TUCK_TURN_DEG = 100.0
TUCK_LOWER_DEG = 6.0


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
    rotate_about_y: bool = False                # Y on line OJ within the tolerance
    normal_crossing_mm: float = float("nan")    # where OJ crosses D's contact normal, from D
    oj_normal_angle_deg: float = float("nan")   # angle between OJ and that normal
    tilt_end_delta_mm: float = 0.0              # contact up the side where the tilt ends
    tuck_style: str = "corner"                  # "corner" or "waypoints" (a searched tuck)
    lift_min_table_clearance_mm: float = float("nan")
    tuck_turn_deg: float = TUCK_TURN_DEG        # the corner-following tuck asked for ...
    tuck_reach_deg: float = float("nan")        # ... and how far it gets with the face on D
    tuck_flush: bool = False                    # ... stopped where the tail lies along the bottom
    tuck_stop_deg: float = float("nan")         # ... after this much of the turn
    tuck_end_theta_deg: float = float("nan")    # object tilt at the end of the tuck
    tuck_min_table_clearance_mm: float = float("nan")
    tail_under_mm: float = float("nan")         # tail beyond D at the end of the tuck
    com_from_d_mm: float = float("nan")         # D to the object's centre of mass, along its bottom
    lift_margin_mm: float = float("nan")        # lift_support_margin, catalogue frictions
    lift_margin_worst_mm: float = float("nan")  # same, support friction +20 %, palm -20 %
    min_table_clearance_mm: float = float("nan")
    min_linkage_margin_deg: float = float("nan")
    x_to_y_mm: float = float("nan")            # where the palm first touches, up the side
    side_mm: float = float("nan")              # the object's palm-side edge
    tilt_fc_margin: float = float("nan")       # the paper's best straight tilt path's margin
    press_needed_nm: float = float("nan")      # largest motor torque holding the object in the tilt
    torque_limit_nm: float = float("nan")      # ... against the robot's torque limit
    press_needed_n: float = float("nan")       # ... the palm's normal force at C there
    press_needed_theta_deg: float = float("nan")   # ... and the tilt where it is largest
    secure_press_from_mm: float = float("nan")  # lowest press up the side with a secure tilt
    secure_press_to_mm: float = float("nan")    # ... and the highest
    problems: list[str] = field(default_factory=list)
    fixes: list[str] = field(default_factory=list)
    limits: list[dict[str, Any]] = field(default_factory=list)   # see :func:`limits_of`
    x_sweep: list[dict[str, Any]] = field(default_factory=list)  # see :func:`_x_sweep`
    plan: dict[str, Any] = field(default_factory=dict)   # the object's plan (pickplan.PickPlan)

    @property
    def pickable(self) -> bool:
        return self.ok

    def to_dict(self) -> dict[str, Any]:
        """JSON-safe: a figure that was not reached (NaN) is None; ``pickable``, and when
        false ``limit`` and ``reason`` (the first physical limit that rules the object out)."""
        out = {k: (None if isinstance(v, float) and not math.isfinite(v) else v)
               for k, v in asdict(self).items()}
        out["pickable"] = self.ok
        first = self.limits[0] if self.limits else None
        out["limit"] = None if first is None else first["limit"]
        out["reason"] = None if first is None else first["detail"]
        return out


def check_design(robot: RobotDescription, obj: ObjectLike,
                 support_angle_rad: float = math.pi / 2, delta0_m: float | None = None,
                 *, sweep_x: bool = True) -> DesignReport:
    """The verdict for one object (see module docstring): the linkage's tilt, tuck and lift,
    the paper's force-closure planner for a secure tilt, the motor torque that holds the
    object in the tilt. ``ok`` (pickable) when no physical limit rules it out; ``limits``
    names them, first the one that decides. ``sweep_x``: for an object ruled out, also
    check the linkage pressing at other heights up the side (``x_sweep``)."""
    rep = _check_linkage(robot, obj, support_angle_rad, delta0_m)
    _friction_check(rep, obj, support_angle_rad)
    rep.limits = limits_of(rep)
    rep.ok = not rep.problems
    if not rep.ok and delta0_m is None and sweep_x:
        _x_sweep(rep, robot, obj, support_angle_rad)
    return rep


X_SWEEP_MIN_M = 0.02     # the lowest palm contact the sweep tries (the arc's radius is 33 mm)
X_SWEEP_N = 5


def _x_sweep(rep: DesignReport, robot: RobotDescription, obj: ObjectLike,
             support_angle_rad: float) -> None:
    """Where else could the palm press? The linkage part of the check for palm contacts from
    ``X_SWEEP_MIN_M`` up the side: each one's first limit (``x_sweep``), and a fix when one
    passes (the robot's X, ``x_normal_deg``, is a property of the robot, not of the object)."""
    top = min(obj.height_m - 0.002, 0.09)
    if top <= X_SWEEP_MIN_M:
        return
    for d0 in np.linspace(X_SWEEP_MIN_M, top, X_SWEEP_N):
        r = _check_linkage(robot, obj, support_angle_rad, float(d0))
        lim = limits_of(r)
        rep.x_sweep.append({"delta0_mm": round(1000 * float(d0), 1), "pickable": not lim,
                            "limit": lim[0]["limit"] if lim else None,
                            "detail": lim[0]["detail"] if lim else None})
    ok = [x["delta0_mm"] for x in rep.x_sweep if x["pickable"]]
    if ok:
        rep.fixes.append(f"the linkage tilts, tucks and lifts it pressed {ok[0]:.0f} mm up the "
                         "side: a robot whose X sits there (x_normal_deg)")


class NotPickable(PlanningError):
    """The design check rules the object out (the message says which physical limit)."""


def require_pickable(robot: RobotDescription, obj: ObjectLike,
                     support_angle_rad: float) -> DesignReport:
    """The design check's report, or :class:`NotPickable` with its first limit, before any
    motion.

    Raises:
        NotPickable: a physical limit rules the object out.
    """
    rep = check_design(robot, obj, support_angle_rad)
    if not rep.ok:
        first: dict[str, Any] = (rep.limits[0] if rep.limits
                                 else {"limit": "unknown", "detail": "no plan"})
        figs = ", ".join(f"{k} {v:.4g}" if isinstance(v, float) else f"{k} {v}"
                         for k, v in first.get("figures", {}).items())
        raise NotPickable(
            f"{obj.name} is not pickable by robot {robot.name} at "
            f"{math.degrees(support_angle_rad):g} deg: {first['limit']}: {first['detail']}"
            + (f" ({figs})" if figs else "")
            + f" [{check_command(robot, obj, support_angle_rad)} for the whole report]")
    return rep


def check_command(robot: RobotDescription, obj: ObjectLike, support_angle_rad: float) -> str:
    """The ``tiltd robot check`` command line that reports on this object (its catalogue
    file, the robot and the support angle when they are not the defaults)."""
    from tiltd.model.objects import _DEFAULT_SOURCE
    cmd = f"tiltd robot check --object {obj.name}"
    src = getattr(obj, "source_file", "")
    if src and src != _DEFAULT_SOURCE:
        cmd += f" --catalogue {src}"
    packaged = robot.source in ("", f"tiltd/data/robots/{robot.name}.toml")
    if not (packaged and robot.name == "default"):
        cmd += f" --robot {robot.name if packaged else robot.source}"
    if abs(math.degrees(support_angle_rad) - 90.0) > 1e-9:
        cmd += f" --support-angle {math.degrees(support_angle_rad):g}"
    return cmd


# figures of the report that back each kind of limit
_FIGURES = {
    "reach": ("x_to_y_mm", "side_mm", "secure_press_from_mm", "secure_press_to_mm",
              "min_linkage_margin_deg"),
    "torque_rating": ("press_needed_nm", "torque_limit_nm", "press_needed_n",
                      "press_needed_theta_deg"),
    "friction_cone": ("tilt_fc_margin",),
    "collision_table": ("min_table_clearance_mm", "tuck_min_table_clearance_mm",
                        "lift_min_table_clearance_mm"),
    "collision_wall": (),
    "collision_object": (),
    "tuck_gap": ("tuck_reach_deg", "tuck_turn_deg", "y_gap_mm"),
    "wedge": ("secure_press_from_mm", "secure_press_to_mm", "side_mm"),
    "lift_support": ("tail_under_mm", "com_from_d_mm", "lift_margin_mm",
                     "lift_margin_worst_mm"),
}


def _mm_before(text: str, tail: str) -> float:
    """The number just before ``tail`` in a planner message ("palm -1.2 mm from the wall")."""
    head = text.split(tail)[0].split()
    try:
        return float(head[-1])
    except (IndexError, ValueError):
        return -math.inf                 # unreadable: keep the problem

def _kind(problem: str) -> str:
    """The physical limit a problem of the report is."""
    p = problem.lower()
    if p.startswith("friction cone"):
        return "friction_cone"
    if p.startswith("torque"):
        return "torque_rating"
    if p.startswith("no rolling tilt: wedge:"):
        return "wedge"
    if p.startswith("no rolling tilt"):
        return "reach"
    if "face leaves corner d" in p or "contact ends" in p:
        return "tuck_gap"
    if "tail under" in p or "lift start" in p:
        return "lift_support"
    if "table" in p:
        return "collision_table"
    if "wall" in p:
        return "collision_wall"
    if "into the" in p:
        return "collision_object"
    return "reach"          # X above the object, no rolling pose, joint limits, dead points


def limits_of(rep: DesignReport) -> list[dict[str, Any]]:
    """The report's problems as physical limits: ``limit`` (reach, torque_rating,
    friction_cone, collision_table, collision_wall, collision_object, tuck_gap,
    lift_support, wedge), ``detail`` (the problem, with its figures) and ``figures`` (the report's
    numbers behind it; none NaN). The friction cone and the torque come first (they rule the
    object out for any linkage), then the linkage's own in the order the pick meets them."""
    out = []
    for prob in rep.problems:
        kind = _kind(prob)
        figs = {k: getattr(rep, k) for k in _FIGURES[kind]
                if isinstance(getattr(rep, k), float) and math.isfinite(getattr(rep, k))}
        out.append({"limit": kind, "detail": prob, "figures": figs})
    rank = {"friction_cone": 0, "torque_rating": 1}
    return sorted(out, key=lambda d: rank.get(d["limit"], 2))


def _friction_check(rep: DesignReport, obj: ObjectLike, support_angle_rad: float) -> None:
    """The paper's planner: is there a straight tilt path inside the force-closure region
    for the object's frictions at these supports?"""
    from tiltd.mechanics.force_closure import Friction
    from tiltd.mechanics.planning import best_plan
    from tiltd.model.objects import ObjectProfile
    if not isinstance(obj, ObjectProfile):
        return
    fr = Friction(obj.mu_support, obj.mu_support, obj.mu_palm)
    try:
        rep.tilt_fc_margin = best_plan(obj, support_angle_rad, fr, grid=31, samples=41
                                       ).min_margin
    except PlanningError as exc:
        rep.problems.insert(0, f"friction cone: {exc}")
        rep.fixes.append("higher friction at the palm (a rubber pad) or at the supports")


def _press_needed(rep: DesignReport, kin: Kinematics, planner: PickPlanner, tilt: JointPath,
                  obj: ObjectLike, d0: float, delta_last: float, limit_nm: float) -> None:
    """The largest motor torque that holds the object against gravity along the tilt
    (:func:`tiltd.control.press.hold_torque_nm`); a torque problem when it passes
    ``limit_nm``."""
    from tiltd.control.press import hold_worst
    rep.torque_limit_nm = limit_nm
    worst, force_n, theta = hold_worst(kin, planner.geom, tilt, obj, d0, delta_last)
    if not math.isfinite(worst):
        return
    rep.press_needed_nm = worst
    rep.press_needed_n = force_n
    rep.press_needed_theta_deg = math.degrees(theta)
    if worst > limit_nm:
        how = (" (wedged between B and C, A off the table)" if planner.geom.pivot == "B"
               else "")
        rep.problems.insert(0, f"torque: holding the object in the tilt{how} takes "
                               f"{worst:.2f} Nm at a motor, over the robot's limit of "
                               f"{limit_nm:.2f} Nm (a palm force of {force_n:.1f} N at C, "
                               f"{obj.mass_kg * 9.81:.1f} N of weight, at a tilt of "
                               f"{math.degrees(theta):.1f} deg)")
        rep.fixes.append("motors with a higher rating, or a shorter crank (more force per Nm)")


def _check_linkage(robot: RobotDescription, obj: ObjectLike, support_angle_rad: float,
                   delta0_m: float | None) -> DesignReport:
    """The linkage's part of :func:`check_design` (``ok`` left to the caller)."""
    kin = Kinematics(robot)
    from tiltd.control import tuning
    from tiltd.control.pickplan import plan_pick, x_delta_m
    palm = robot.palm
    rep = DesignReport(robot.name, obj.name, math.degrees(support_angle_rad),
                       y_deg=math.degrees(palm.y_normal_rad))
    rep.side_mm = 1000 * obj.height_m
    base = tuning.apply_tuning(PickParams(), robot)
    if delta0_m is not None:
        base = replace(base, delta0_m=delta0_m)
    try:
        # the object's plan: where to press, the tilt's model and end, the tuck, the lift
        plan = plan_pick(robot, obj, support_angle_rad, base)
    except PlanningError as exc:
        rep.x_to_y_mm = 1000 * (delta0_m if delta0_m is not None else x_delta_m(robot))
        secure = getattr(exc, "secure_m", ())
        if secure:
            rep.secure_press_from_mm = 1000 * min(secure)
            rep.secure_press_to_mm = 1000 * max(secure)
        rep.problems.append(str(exc) if str(exc).startswith("friction cone")
                            else f"no rolling tilt: {exc}")
        return rep
    rep.plan = plan.to_dict()
    p = plan.params
    geom = SceneGeometry(obj, support_angle_rad, pivot=p.tilt_pivot)
    planner = PickPlanner(kin, geom)
    d0 = p.delta0_m
    early = p.ends_early                 # the object's plan ends the tilt up the side
    rep.x_to_y_mm = 1000 * d0
    if d0 > obj.height_m + palm.arc_radius_m:
        # X above the side by more than the arc's radius: the arc cannot roll onto the side
        rep.problems.append(f"X to Y is {1000 * d0:.1f} mm of arc but the object's side is "
                            f"{1000 * obj.height_m:.1f} mm: X would start above the object "
                            f"by more than the arc's radius ({1000 * palm.arc_radius_m:.1f} mm)")
        rep.fixes.append("move X closer to Y on the arc (x_normal_deg) or pick a taller pose")
        return rep
    try:
        approach = planner.approach(d0, 0.015, 0.0)
        tilt = planner.tilt_rolling(d0, approach.q[-1], p.tilt_theta_rad
                                    + p.tilt_overshoot_rad if early else None)
    except PlanningError as exc:
        rep.problems.append(f"no rolling tilt from X: {exc}")
        rep.fixes.append("the pin J cannot stay on its crank circle while the object rolls on "
                         "the arc: change base_m / crank_m so that circle passes through the "
                         "pin's positions at the start and the end of the tilt")
        return rep
    q_end = tilt.q[-1]
    th_end = float(tilt.theta_rad[-1])
    c_end = palm.x_normal_rad + d0 / palm.arc_radius_m
    slide = None
    if early:
        th_end = p.tilt_theta_rad
        q_end, delta_end, c_end = planner.contact_on_path(tilt, th_end)
        rep.tilt_end_delta_mm = 1000 * delta_end
    if early and not p.tuck_waypoints:
        try:
            slide, _ = planner.slide_to_corner(q_end, th_end, th_end + p.slide_rise_rad,
                                               delta_end, c_end)
        except PlanningError as exc:
            rep.problems.append(f"slide to D: {exc}")
            return rep
    rep.theta_end_deg = math.degrees(th_end)
    rep.contact_end_deg = math.degrees(c_end)
    rep.y_gap_mm = 1000 * palm.arc_radius_m * (palm.y_normal_rad - c_end)
    pose = kin.fk(q_end)
    c_world = pose.point(arc_point(palm, c_end))
    y_world = pose.point(arc_point(palm, palm.y_normal_rad))
    rep.icr_offset_mm = 1000 * kin.icr_offset_m(q_end, c_world)
    rep.y_icr_offset_mm = 1000 * kin.icr_offset_m(q_end, y_world)
    for path in (approach, tilt):
        rep.problems.extend(merge_path_problems(
            planner.check(path, skip_object=path.name == "approach")))
    zs, margins = [], []
    from tiltd.model.kinematics import outline
    out = outline(palm)
    for q in np.vstack([approach.q, tilt.q]):
        zs.append(kin.fk(q).lowest_z(out))
        margins.append(kin.parallelogram_angle(q))
    rep.min_table_clearance_mm = 1000 * float(min(zs))
    rep.min_linkage_margin_deg = math.degrees(float(min(margins)))
    delta_last = (planner.contact_on_path(tilt, float(tilt.theta_rad[-1]))[1] if early
                  else 0.0)
    _press_needed(rep, kin, planner, tilt, obj, d0, delta_last, p.torque_limit_nm)
    j = kin.pin_world(q_end)
    oj = (j - kin.o) / float(np.hypot(*(j - kin.o)))
    normal = pose.point((0.0, 0.0)) - c_world       # D -> arc centre
    normal = normal / float(np.hypot(*normal))
    cross = float(oj[0] * normal[1] - oj[1] * normal[0])
    rep.oj_normal_angle_deg = math.degrees(math.asin(min(1.0, abs(cross))))
    if abs(cross) > 1e-9:
        # c_world + s * normal on line O + t * oj
        rel = c_world - kin.o
        rep.normal_crossing_mm = 1000 * float(-(rel[0] * oj[1] - rel[1] * oj[0]) / cross)
    rep.rotate_about_y = bool(rep.icr_offset_mm <= 1000 * ICR_TOLERANCE_M)
    rep.icr_offset_mm = float(rep.icr_offset_mm)
    rep.y_icr_offset_mm = float(rep.y_icr_offset_mm)
    _tuck_check(rep, planner, q_end, th_end, obj, robot, p, slide)
    if not rep.rotate_about_y and not rep.tuck_reach_deg >= TUCK_TURN_DEG \
            and rep.tuck_style != "waypoints":
        n = np.array([-oj[1], oj[0]])
        side = float((c_world - kin.o) @ n)
        rep.fixes.append(f"to turn about Y instead: move the base O by {1000 * side:+.1f} mm "
                         f"along ({n[0]:+.2f}, {n[1]:+.2f}) (then re-fit crank_m), or the pin J "
                         f"by the same amount in the palm frame, so that O, J and Y line up "
                         f"(Y is {rep.icr_offset_mm:.1f} mm off OJ)")
    if abs(rep.y_gap_mm) > 2.0 and not early and abs(d0 - x_delta_m(robot)) < 1e-9:
        rep.problems.append(f"the contact ends {rep.y_gap_mm:+.1f} mm of arc from Y as described")
        rep.fixes.append(f"set y_normal_deg = {rep.contact_end_deg:.2f}")
    return rep


def merge_path_problems(problems: list[str]) -> list[str]:
    """A path's problems (``"approach sigma=0.05: palm -12.9 mm from the table"``, one per
    sample) as one per path and kind, with the worst figure and the stretch of the path:
    ``"approach sigma=0.00-0.38: palm -13.1 mm from the table (the worst)"``."""
    import re
    pat = re.compile(r"^(\S+) sigma=([-\d.]+): palm (-?[\d.]+) mm (from the table|from the "
                     r"wall|into the object)$")
    groups: dict[tuple[str, str], list[tuple[float, float]]] = {}
    out: list[str | tuple[str, str]] = []
    for prob in problems:
        m = pat.match(prob)
        if m is None:
            out.append(prob)
            continue
        key = (m.group(1), m.group(4))
        if key not in groups:
            groups[key] = []
            out.append(key)
        groups[key].append((float(m.group(2)), float(m.group(3))))
    merged = []
    for item in out:
        if isinstance(item, str):
            merged.append(item)
            continue
        pts = groups[item]
        # from the table / wall: the least is the worst; into the object: the largest
        worst = (max if item[1] == "into the object" else min)(v for _, v in pts)
        span = (f"{pts[0][0]:.2f}" if len(pts) == 1 else f"{pts[0][0]:.2f}-{pts[-1][0]:.2f}")
        merged.append(f"{item[0]} sigma={span}: palm {worst:.1f} mm {item[1]}"
                      + (" (the worst)" if len(pts) > 1 else ""))
    return merged


def lift_support_margin(geom: SceneGeometry, theta_rad: float, tip_from_a_m: float,
                        mu_support: float, mu_palm: float) -> float:
    """Quasi-static support margin (m) of an object lying flush on the tail at tilt
    ``theta_rad``, its top corner on the wall, the tail's tip ``tip_from_a_m`` from corner A
    along the bottom edge (the tail runs from there to beyond D).

    Forces on the object (per unit weight): gravity; the tail's normal force N_t and friction
    F_t (|F_t| <= mu_palm N_t) acting at distance u_c from A along the bottom; the wall's
    normal force N_B at the top corner with friction mu_support N_B pointing down the wall (the
    corner slides up as the palm turns the tail tip up). With the least N_B >= 0 that keeps
    the object from sliding down the tail, u_c follows from the moment balance about A; the
    margin is u_c - tip_from_a_m (positive: the tail carries it; negative: no tail point can,
    the object pivots about the tip). -inf if no wall force holds it.
    """
    c, s = math.cos(theta_rad), math.sin(theta_rad)
    rot_m = np.array([[c, -s], [s, c]])
    t = np.array([c, s])                      # A -> D
    n = np.array([-s, c])                     # into the object from the bottom edge
    r_b = rot_m @ geom.corners_body[3]        # top-left corner (on the wall), from A
    r_g = rot_m @ np.asarray(geom.obj.com_m, dtype=float)
    wn = geom.wall_normal
    down = np.array([wn[1], -wn[0]])          # along the wall, downwards
    w = wn + mu_support * down                # wall force per unit N_B
    g = np.array([0.0, -1.0])

    def cross(a: np.ndarray, b: np.ndarray) -> float:
        return float(a[0] * b[1] - a[1] * b[0])

    for nb in np.linspace(0.0, 5.0, 2001):
        f = g + nb * w
        n_t, f_t = -float(f @ n), -float(f @ t)
        if n_t > 0.0 and abs(f_t) <= mu_palm * n_t:
            u_c = -(cross(r_g, g) + nb * cross(r_b, w)) / n_t
            return float(u_c - tip_from_a_m)
    return float("-inf")


def _searched_tuck_check(rep: DesignReport, planner: PickPlanner, q_end: np.ndarray,
                       th_end: float, robot: RobotDescription, p: PickParams) -> None:
    """A searched tuck (``tuck_waypoints``): the object, let go at the end of tilt, leans on the
    wall with A on the table; the path must clear it (after its first tenth, where the palm
    leaves it), the table and the wall, and so must the lift that follows."""
    from tiltd.control import scoop
    from tiltd.model.kinematics import outline
    rep.tuck_style = "waypoints"
    rep.tuck_turn_deg = rep.tuck_reach_deg = rep.tuck_stop_deg = float("nan")
    path = planner.waypoints(q_end, p.tuck_waypoints)
    lean = PickPlanner(planner.kin, SceneGeometry(planner.geom.obj, planner.geom.alpha))
    out = outline(robot.palm)
    lowest = [planner.kin.fk(q).lowest_z(out) for q in path.q]
    rep.tuck_min_table_clearance_mm = 1000 * min(lowest)
    rep.tuck_end_theta_deg = math.degrees(th_end)
    for i, q in enumerate(path.q):
        if path.sigma[i] < 0.1:
            continue
        depth = lean.penetration_m(planner.kin.fk(q), th_end)
        if depth > 0.002:
            rep.problems.append(f"searched tuck sigma={path.sigma[i]:.2f}: palm {1000 * depth:.1f} "
                                "mm into the leaning object")
            break
    found = planner.check(path, skip_object=True) + planner.check(
        scoop.turn_lift(planner.kin, path.q[-1], p.lift_crank_rad, p.lift_turn_rad),
        skip_object=True)
    lift = scoop.turn_lift(planner.kin, path.q[-1], p.lift_crank_rad, p.lift_turn_rad)
    rep.lift_min_table_clearance_mm = 1000 * min(
        planner.kin.fk(q).lowest_z(out) for q in lift.q)
    # the searched path runs within a millimetre or two of the table by design: only contact
    # (or worse) is a problem; limits, dead points and the wall count as the planner says
    rep.problems.extend(x for x in found if "table" not in x)
    if min(rep.tuck_min_table_clearance_mm, rep.lift_min_table_clearance_mm) < 0.0:
        rep.problems.append(f"searched tuck / lift: the palm goes into the table (tuck "
                            f"{rep.tuck_min_table_clearance_mm:+.1f} mm, lift "
                            f"{rep.lift_min_table_clearance_mm:+.1f} mm)")


def _tuck_check(rep: DesignReport, planner: PickPlanner, q_end: np.ndarray, th_end: float,
                obj: ObjectLike, robot: RobotDescription, p: PickParams,
                slide: JointPath | None = None) -> None:
    """The tuck from the end of tilt as the object's plan ``p`` runs it (the searched path,
    else the corner-following tuck): reach, clearance, tail under the object, and the support
    margin at the start of the lift. ``slide``: an early tilt's slide down the side to D,
    which the corner tuck starts with."""
    from tiltd.control import scoop
    palm = planner.palm
    if slide is not None:
        q_end, th_end = slide.q[-1], float(slide.theta_rad[-1])
    if p.tuck_waypoints:
        _searched_tuck_check(rep, planner, q_end, th_end, robot, p)
        return
    turn = p.corner_turn_rad
    rep.tuck_turn_deg = math.degrees(turn)
    rep.com_from_d_mm = 1000 * (obj.bottom_m - obj.com_m[0])
    try:
        path, sig = planner.corner_tuck(q_end, th_end, th_end - p.corner_lower_rad, turn,
                                        bump_rad=p.corner_bump_rad)
    except PlanningError as exc:
        msg = str(exc)
        rep.tuck_reach_deg = float(msg.split(" deg into")[0].split()[-1]) if " deg into" in msg \
            else 0.0
        rep.problems.append(f"corner tuck: {msg}")
        rep.fixes.append("re-choose the pin J and the base O together so the tilt still "
                         "reaches and the face can follow D round the turn (docs: The pick, "
                         "The tuck; tiltd/data/robots/corner-tuck.toml passes this part)")
        return
    rep.tuck_reach_deg = rep.tuck_turn_deg
    rep.tuck_stop_deg = rep.tuck_turn_deg
    if p.corner_stop_flush:
        k, _ = scoop.flush_index(planner.kin, planner.geom, path)
        rep.tuck_stop_deg = rep.tuck_turn_deg * float(path.sigma[k])
        path, sig = scoop.cut(path, k), sig[:k + 1]
        rep.tuck_flush = True
        if p.flush_theta_rad > 0.0:
            try:
                slide = scoop.flush_slide(planner.kin, planner.geom, path.q[-1],
                                          float(path.theta_rad[-1]), p.flush_theta_rad)
            except PlanningError as exc:
                rep.problems.append(f"tuck, flush slide: {exc}")
                return
            path = scoop.join(path, slide, 0.15)
            pose = planner.kin.fk(path.q[-1])
            sig = np.r_[sig, face_sigma(palm, pose.local(planner.geom.corner_d(
                float(path.theta_rad[-1]))))]
    if slide is not None:
        path = scoop.join(slide, path, 1.0 - p.slide_share)
        sig = np.r_[np.zeros(len(slide.sigma) - 1), sig]
    rep.tuck_end_theta_deg = math.degrees(float(path.theta_rad[-1]))
    from tiltd.model.kinematics import outline
    out = outline(palm)
    rep.tuck_min_table_clearance_mm = 1000 * min(
        planner.kin.fk(q).lowest_z(out) for q in path.q)
    arc_len = palm.arc_radius_m * (palm.arc_to_rad - palm.arc_from_rad)
    rep.tail_under_mm = 1000 * (palm.tail_length_m - max(0.0, float(sig[-1]) - arc_len))
    found = planner.check(path, skip_object=True)
    # the wall: only where the planned palm goes more than WALL_TOLERANCE_M into it (the
    # planner's check flags a palm closer than its 3 mm clearance; the tuck presses the face
    # on D with a torque, so the planned path's millimetre is not the palm's)
    rep.problems.extend(p for p in found if "wall" in p
                        and _mm_before(p, "mm from the wall") < -1000 * WALL_TOLERANCE_M)
    table = [p for p in found if "table" in p]
    if table:
        rep.problems.append(
            f"corner tuck: the palm passes {-rep.tuck_min_table_clearance_mm:.1f} mm into the "
            f"table ({table[0].split(':')[0]} .. {table[-1].split(':')[0].split()[-1]}: the "
            "tail swinging through vertical under D)"
            if rep.tuck_min_table_clearance_mm < 0.0 else
            f"corner tuck: the palm comes within {rep.tuck_min_table_clearance_mm:.1f} mm of "
            "the table")
        rep.fixes.append("a shorter tail, or a linkage that holds the pin higher while the tail "
                         "swings through vertical (the pin is near the bottom of its crank "
                         "circle there)")
    if rep.tail_under_mm < rep.com_from_d_mm:
        rep.problems.append(f"corner tuck ends with {rep.tail_under_mm:.0f} mm of tail under the "
                            f"object, its centre of mass {rep.com_from_d_mm:.0f} mm from D: the "
                            "lift would tip it off")
        rep.fixes.append("a longer tail, or a linkage whose tuck leaves D nearer the tail's start")
    if rep.tuck_flush:
        th = float(path.theta_rad[-1])
        tip = obj.bottom_m - rep.tail_under_mm / 1000
        rep.lift_margin_mm = 1000 * lift_support_margin(planner.geom, th, tip, obj.mu_support,
                                                        obj.mu_palm)
        rep.lift_margin_worst_mm = 1000 * lift_support_margin(
            planner.geom, th, tip, 1.2 * obj.mu_support, 0.8 * obj.mu_palm)
        if not rep.lift_margin_worst_mm > 0.0:
            rep.problems.append(
                f"lift start: the tail's support acts {rep.lift_margin_worst_mm:+.1f} mm from its "
                f"tip with support friction +20 % and palm friction -20 % (catalogue values: "
                f"{rep.lift_margin_mm:+.1f} mm): the object would pivot about the tip")
            rep.fixes.append(f"a tail about {max(1.0, -rep.lift_margin_worst_mm + 1.0):.0f} mm "
                             "longer beyond D at the tuck's end (check the tuck's table "
                             "clearance), or a tuck that ends at a lower tilt")
