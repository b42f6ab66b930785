"""Search the palm linkage and its [pick] tuning for a yoga-block pick that survives the
campaign's friction draws, with cheap (no physics) objectives.

For a family of objects, scored by the verdict itself, use ``tiltd robot design``
(:mod:`tiltd.control.design_search`, docs/design.md); this script keeps the one-object
objectives (tuck clearance and lift support margin in millimetres, the container's plans).

For a candidate (base O, pin J in the palm frame, tail length, the tuck's turn / tilt change /
mid-turn bump; everything else as in the robot file it starts from) it plans what the pick
plans -- slam contact at X, rolling tilt, corner-following tuck stopped flush, turn lift -- and
scores:

- ``clear_mm``: the tuck's lowest palm point over the table (>= 0: no scraping);
- ``margin_mm``: :func:`tiltd.control.design.lift_support_margin` for the worst +-20 % friction
  draw (support +20 %, palm -20 %): how far inside the tail's tip the tail carries the block at
  the start of the lift (> 0: it does not pivot about the tip);
- feasibility: the rolling tilt exists and is monotonic, the tuck keeps the face on D, the
  approach, tilt, tuck and lift paths pass ``PickPlanner.check`` (limits, dead point, wall,
  table except the tuck's clearance scored above), the crank can press into the side at the
  slam (J's motion along the side's normal).

The crank length follows from O and J (the pin's circle passes through the slam pose with X on
the side) and the motors' zero offsets put q = 0 at that pose, as in the packaged robots.

Usage::

    python bench/design_search.py --samples 400 --seed 1 --top 10 [--write-best FILE]
    python bench/design_search.py --eval '{"base_x": 0.2, "base_z": 0.3}'   # one candidate
    python bench/design_search.py --container [--linkage] --samples 300 --refine 600
    python bench/design_search.py --container --eval '{}'   # the robot's own container plan

With ``--container`` it scores plans for the beverage container instead (``evaluate_container``:
slam high up the side, the tilt ended early, the slide down to D, the corner tuck stopped
flush), on the robot's linkage or, with ``--linkage``, over the linkage too.

Prints one line per scored candidate (feasible ones) and the best ones at the end. The tilt is
planned coarsely here (24 steps instead of 120); ``tiltd robot check --robot FILE`` re-checks a
written candidate with the planner's full resolution.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from dataclasses import replace
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from tiltd.control import scoop, tuning
from tiltd.control.design import lift_support_margin
from tiltd.control.geometry import SceneGeometry
from tiltd.control.phases import PickParams
from tiltd.control.plan import JointPath, PickPlanner, face_sigma
from tiltd.errors import PlanningError
from tiltd.model.kinematics import Kinematics, arc_point, outline, rot
from tiltd.model.objects import get_object
from tiltd.model.robot import MotorJoint, RobotDescription, load_robot

# the search box around the scoop (metres, degrees, radians as named)
BOX = {
    "base_x": (0.10, 0.34), "base_z": (0.20, 0.42),
    "pin_r": (0.04, 0.12), "pin_deg": (-10.0, 100.0),
    "tail_m": (0.185, 0.215),
    "turn_deg": (115.0, 150.0), "lower_deg": (-26.0, -6.0), "bump_rad": (-0.05, 0.25),
}
# with --flush: the tuck also ends with a flush slide to this tilt (PickParams.flush_theta_rad)
FLUSH_BOX = {"flush_deg": (34.0, 56.0)}


def start_params(robot: RobotDescription) -> dict[str, float]:
    """The candidate that is ``robot`` itself."""
    p = tuning.apply_tuning(PickParams(), robot)
    return {"base_x": robot.base_m[0], "base_z": robot.base_m[1],
            "pin_r": math.hypot(*robot.pin_m),
            "pin_deg": math.degrees(math.atan2(robot.pin_m[1], robot.pin_m[0])),
            "tail_m": robot.palm.tail_length_m, "turn_deg": math.degrees(p.corner_turn_rad),
            "lower_deg": math.degrees(p.corner_lower_rad), "bump_rad": p.corner_bump_rad,
            "flush_deg": math.degrees(p.flush_theta_rad)}


def build(base: RobotDescription, geom: SceneGeometry, x: dict[str, float],
          delta0_m: float) -> RobotDescription:
    """The robot of candidate ``x``: crank length and zero offsets fitted to the slam pose."""
    pin = np.array([x["pin_r"] * math.cos(math.radians(x["pin_deg"])),
                    x["pin_r"] * math.sin(math.radians(x["pin_deg"]))])
    palm = replace(base.palm, tail_length_m=x["tail_m"])
    rho = palm.arc_radius_m
    c_pt = geom.contact_c(0.0, delta0_m)
    _, _, nf = geom.side_frame(0.0)
    centre = c_pt + rho * nf
    phi = math.atan2(-nf[1], -nf[0]) - palm.x_normal_rad
    j = centre + rot(phi) @ pin
    o = np.array([x["base_x"], x["base_z"]])
    a1 = math.atan2(j[1] - o[1], j[0] - o[0])
    motors = []
    for m in base.motors:
        world0 = a1 if m.role == "crank" else phi - base.mount_rad
        # the same turn as the base robot's zero when the pose is the same (no 2 pi jumps)
        world0 = m.zero_offset_rad + math.remainder(world0 - m.zero_offset_rad, 2 * math.pi)
        motors.append(MotorJoint(m.motor_id, m.role, m.direction, world0,
                                 m.q_min_rad, m.q_max_rad, m.rated_torque_nm))
    return replace(base, base_m=(float(o[0]), float(o[1])),
                   crank_m=float(np.hypot(*(j - o))), pin_m=(float(pin[0]), float(pin[1])),
                   palm=palm, motors=tuple(motors))


def fast_tilt(planner: PickPlanner, delta0: float, n: int = 24) -> JointPath:
    """The rolling tilt (as ``PickPlanner.tilt_rolling``) on a vectorized theta grid.

    Raises:
        PlanningError: no pose for some step, or theta not monotonic.
    """
    kin, geom, palm = planner.kin, planner.geom, planner.palm
    rho = palm.arc_radius_m
    c_end = palm.x_normal_rad + delta0 / rho
    th_grid = np.linspace(-0.3, 1.5, 721)
    cs, ss = np.cos(th_grid), np.sin(th_grid)
    corners = geom.corners_body
    wn = geom.wall_normal
    proj = np.stack([(cs * p[0] - ss * p[1]) * wn[0] + (ss * p[0] + cs * p[1]) * wn[1]
                     for p in corners])
    ax = (geom.gap - proj.min(axis=0)) / wn[0]
    b = corners[1]
    d = np.c_[ax + cs * b[0], ss * b[0]]
    t = np.c_[cs * geom.side_dir_body[0] - ss * geom.side_dir_body[1],
              ss * geom.side_dir_body[0] + cs * geom.side_dir_body[1]]
    nf = np.c_[cs * geom.side_normal_body[0] - ss * geom.side_normal_body[1],
               ss * geom.side_normal_body[0] + cs * geom.side_normal_body[1]]
    nw = np.arctan2(-nf[:, 1], -nf[:, 0])
    qs, ths = [], []
    th_prev, q_prev = 0.0, None
    for s in np.linspace(0.0, 1.0, n):
        c = palm.x_normal_rad + s * (c_end - palm.x_normal_rad)
        delta = delta0 * (1.0 - s)
        v = kin.pin - arc_point(palm, c)
        phi = nw - c
        j = d + delta * t + np.c_[np.cos(phi) * v[0] - np.sin(phi) * v[1],
                                  np.sin(phi) * v[0] + np.cos(phi) * v[1]]
        f = np.hypot(j[:, 0] - kin.o[0], j[:, 1] - kin.o[1]) - kin.l1
        idx = np.nonzero(f[:-1] * f[1:] <= 0)[0]
        if len(idx) == 0:
            raise PlanningError("no rolling pose")
        roots = th_grid[idx] - f[idx] * (th_grid[idx + 1] - th_grid[idx]) / (f[idx + 1] - f[idx])
        th = float(roots[np.argmin(np.abs(roots - th_prev))])
        q, th = planner.rolling_pose(c, delta, th, q_prev) if s in (0.0, 1.0) else (
            _pose_q(planner, c, delta, th, q_prev), th)
        qs.append(q)
        ths.append(th)
        th_prev, q_prev = th, q
    arr = np.array(ths)
    if np.any(np.diff(arr) < -1e-4):
        raise PlanningError("the rolling tilt is not monotonic in theta")
    return JointPath("tilt", np.linspace(0.0, 1.0, n), np.array(qs), arr)


def _pose_q(planner: PickPlanner, c: float, delta: float, th: float,
            q_ref: np.ndarray | None) -> np.ndarray:
    geom, palm = planner.geom, planner.palm
    _, _, nf = geom.side_frame(th)
    phi = math.atan2(-nf[1], -nf[0]) - c
    j = geom.contact_c(th, delta) + rot(phi) @ (planner.pin - arc_point(palm, c))
    return planner._q_from(j, phi, q_ref)


def flush_stop(kin: Kinematics, geom: SceneGeometry, path: JointPath, sig: np.ndarray,
               flush_deg: float, out: dict[str, Any]
               ) -> tuple[JointPath, np.ndarray, bool] | None:
    """The tuck cut where the tail lies flush, then the flush slide if ``flush_deg`` > 0:
    (path, its sigma, whether it slid); None with ``out["why"]`` when there is no flush pose
    or the slide fails. Notes ``flush_err_deg`` and ``flush_stop_theta_deg`` in ``out``."""
    k, err = scoop.flush_index(kin, geom, path)
    out["flush_err_deg"] = math.degrees(err)
    if abs(err) > math.radians(3.0) or k >= len(path.sigma) - 1:
        out["why"] = f"tuck: no flush pose (closest {math.degrees(err):.1f} deg)"
        return None
    path, sig = scoop.cut(path, k), sig[:k + 1]
    out["flush_stop_theta_deg"] = math.degrees(float(path.theta_rad[-1]))
    if flush_deg <= 0.0:
        return path, sig, False
    try:
        slide = scoop.flush_slide(kin, geom, path.q[-1], float(path.theta_rad[-1]),
                                  math.radians(flush_deg))
    except PlanningError as exc:
        out["why"] = f"flush slide: {exc}"
        return None
    return scoop.join(path, slide, 0.15), sig, True


def lift_start(robot: RobotDescription, obj: Any, geom: SceneGeometry, kin: Kinematics,
               planner: PickPlanner, params: PickParams, path: JointPath, face_s: float,
               out: dict[str, Any]) -> list[str]:
    """At the tuck's end (``face_s``: corner D's place along the palm's face): the tuck's tilt,
    the tail under the object and the lift-start support margins (catalogue frictions and the
    worst +-20 % draw) into ``out``; returns the turn lift's problems."""
    th = float(path.theta_rad[-1])
    out["tuck_theta_deg"] = math.degrees(th)
    palm = robot.palm
    arc_len = palm.arc_radius_m * (palm.arc_to_rad - palm.arc_from_rad)
    under = palm.tail_length_m - max(0.0, face_s - arc_len)
    tip = obj.bottom_m - under
    out["tail_under_mm"] = 1000 * under
    out["margin_cat_mm"] = 1000 * lift_support_margin(geom, th, tip, obj.mu_support, obj.mu_palm)
    out["margin_mm"] = 1000 * lift_support_margin(geom, th, tip, 1.2 * obj.mu_support,
                                                  0.8 * obj.mu_palm)
    lift = scoop.turn_lift(kin, path.q[-1], params.lift_crank_rad, params.lift_turn_rad)
    return planner.check(lift, skip_object=True)


def evaluate(base: RobotDescription, obj: Any, x: dict[str, float], *,
             support_angle_rad: float = math.pi / 2, tuck_n: int = 120,
             full: bool = False) -> dict[str, Any]:
    """Score candidate ``x`` (see the module docstring). ``full``: the planner's own tilt."""
    geom = SceneGeometry(obj, support_angle_rad)
    params = tuning.apply_tuning(PickParams(), base)
    out: dict[str, Any] = {"x": x, "ok": False}
    robot = build(base, geom, x, params.delta0_m)
    kin = Kinematics(robot)
    planner = PickPlanner(kin, geom)
    try:
        approach = planner.approach(params.delta0_m, params.standoff_m, 0.0)
        tilt = (planner.tilt_rolling(params.delta0_m, approach.q[-1]) if full
                else fast_tilt(planner, params.delta0_m))
    except PlanningError as exc:
        out["why"] = f"tilt: {exc}"
        return out
    th_end = float(tilt.theta_rad[-1])
    out["theta_end_deg"] = math.degrees(th_end)
    problems = planner.check(approach, skip_object=True) + planner.check(tilt)
    # the crank presses into the side at the slam: J's motion direction along the side normal
    j0 = kin.pin_world(approach.q[-1])
    perp = np.array([-(j0[1] - kin.o[1]), j0[0] - kin.o[0]]) / kin.l1
    out["press_cos"] = abs(float(perp @ geom.side_frame(0.0)[2]))
    # the side's normal force at C per Nm of crank torque along the tilt (the motion-force
    # tilt presses with a constant crank torque: a longer crank squeezes less per Nm)
    per_nm = []
    for q, th in zip(tilt.q, tilt.theta_rad, strict=True):
        j = kin.pin_world(q)
        u = np.array([-(j[1] - kin.o[1]), j[0] - kin.o[0]]) / kin.l1
        per_nm.append(1.0 / (kin.l1 * max(1e-6, abs(float(u @ geom.side_frame(float(th))[2])))))
    out["squeeze_n_per_nm"] = float(min(per_nm))
    turn = math.radians(x["turn_deg"])
    try:
        path, sig = planner.corner_tuck(tilt.q[-1], th_end, th_end - math.radians(x["lower_deg"]),
                                        turn, n=tuck_n, bump_rad=x["bump_rad"])
    except PlanningError as exc:
        out["why"] = f"tuck: {exc}"
        return out
    flushed = flush_stop(kin, geom, path, sig, x.get("flush_deg", 0.0), out)
    if flushed is None:
        return out
    path, sig, _ = flushed
    pts = outline(robot.palm)
    out["clear_mm"] = 1000 * min(float(min(kin.fk(q).point(v)[1] for v in pts)) for q in path.q)
    problems += [p for p in planner.check(path, skip_object=True) if "table" not in p]
    th = float(path.theta_rad[-1])
    d_local = kin.fk(path.q[-1]).local(geom.corner_d(th))
    problems += lift_start(robot, obj, geom, kin, planner, params, path,
                           face_sigma(robot.palm, d_local), out)
    out["crank_m"] = robot.crank_m
    out["problems"] = problems
    out["ok"] = not problems and out["press_cos"] > 0.5
    # the score: both margins (clearance, support) with 2 mm to spare, the smaller one counts
    out["score"] = min(out["clear_mm"] - 2.0, out["margin_mm"] - 2.0) if out["ok"] else -1e9
    return out


LINKAGE_BOX = {"base_x": (0.0, 0.5), "base_z": (0.05, 0.6), "pin_r": (0.03, 0.2),
               "pin_deg": (-180.0, 180.0), "tail_m": (0.12, 0.26)}
# the container objective (``--container``): a tall object touched high up its
# side, the tilt ended early, the palm slid down to D, then the corner tuck stopped flush
CONTAINER_BOX = {
    "c_delta0_mm": (134.0, 152.0), "c_tilt_deg": (12.0, 40.0), "c_slide_rise_deg": (-10.0, 20.0),
    "c_rise_deg": (-20.0, 30.0), "c_bump_rad": (-0.3, 0.3), "c_turn_deg": (60.0, 240.0),
}


def container_params(robot: RobotDescription, obj: Any) -> dict[str, float]:
    """The candidate that is the robot's own ``[pick.objects.<obj>]`` tuning."""
    p = tuning.apply_tuning(PickParams(), robot, obj.name)
    return {"c_delta0_mm": 1000 * p.delta0_m, "c_tilt_deg": math.degrees(p.tilt_theta_rad),
            "c_slide_rise_deg": math.degrees(p.slide_rise_rad),
            "c_rise_deg": -math.degrees(p.corner_lower_rad), "c_bump_rad": p.corner_bump_rad,
            "c_turn_deg": math.degrees(p.corner_turn_rad),
            "c_flush_deg": math.degrees(p.flush_theta_rad)}


def evaluate_container(robot: RobotDescription, obj: Any, xc: dict[str, float], *,
                       support_angle_rad: float = math.pi / 2, n: int = 24) -> dict[str, Any]:
    """Score the container plan ``xc`` on ``robot`` (no physics): the slam ``c_delta0_mm`` up
    the side (the planner's wedge needs >= 133 mm), the rolling tilt to ``c_tilt_deg``, the
    slide down the side to D (tilt change ``c_slide_rise_deg``), the corner tuck (turn, rise,
    bump) stopped flush, optionally a flush slide to ``c_flush_deg``; ``clear_mm`` (tuck and
    slide over the table) and ``margin_mm`` (lift start, worst +-20 % draw) as for the block."""
    geom = SceneGeometry(obj, support_angle_rad)
    kin = Kinematics(robot)
    planner = PickPlanner(kin, geom, n=n)
    params = tuning.apply_tuning(PickParams(), robot, obj.name)
    out: dict[str, Any] = {"xc": xc, "ok": False}
    d0, th_t = xc["c_delta0_mm"] / 1000, math.radians(xc["c_tilt_deg"])
    try:
        approach = planner.approach(d0, params.standoff_m, 0.0)
        tilt = planner.tilt_rolling(d0, approach.q[-1], th_t + params.tilt_overshoot_rad)
    except PlanningError as exc:
        out["why"] = f"tilt: {exc}"
        return out
    problems = planner.check(approach, skip_object=True) + planner.check(tilt)
    q_t, de, c_end = planner.contact_on_path(tilt, th_t)
    out["tilt_delta_mm"] = 1000 * de
    th_s = th_t + math.radians(xc["c_slide_rise_deg"])
    try:
        slide, _ = planner.slide_to_corner(q_t, th_t, th_s, de, c_end, n=n)
    except PlanningError as exc:
        out["why"] = f"slide: {exc}"
        out["reach_deg"] = -10.0
        return out
    for _ in range(2):
        try:
            path, sig = planner.corner_tuck(
                slide.q[-1], th_s, th_s + math.radians(xc["c_rise_deg"]),
                math.radians(xc["c_turn_deg"]), n=60, bump_rad=xc["c_bump_rad"])
            break
        except PlanningError as exc:
            msg = str(exc)
            out["why"] = f"tuck: {msg}"
            # how far the turn got: a continuous objective for a local search
            out["reach_deg"] = (float(msg.split(" deg into")[0].split()[-1])
                                if " deg into" in msg else -10.0)
            if out["reach_deg"] < 20.0 or "retried" in out:
                return out
            # the tuck stops where the tail lies flush: it may get there before it fails;
            # the same plan cut short (turn and rise scaled) is a candidate of its own
            f = (out["reach_deg"] - 5.0) / xc["c_turn_deg"]
            xc = {**xc, "c_turn_deg": xc["c_turn_deg"] * f, "c_rise_deg": xc["c_rise_deg"] * f}
            out["xc"], out["retried"] = xc, True
    out["reach_deg"] = xc["c_turn_deg"]
    flushed = flush_stop(kin, geom, path, sig, xc.get("c_flush_deg", 0.0), out)
    if flushed is None:
        return out
    path, sig, slid = flushed
    if slid:
        sig = np.r_[sig, face_sigma(robot.palm, kin.fk(path.q[-1]).local(
            geom.corner_d(float(path.theta_rad[-1]))))]
    pts = outline(robot.palm)
    out["clear_mm"] = 1000 * min(float(min(kin.fk(q).point(v)[1] for v in pts))
                                 for q in np.vstack([slide.q, path.q]))
    problems += [p for p in planner.check(slide, skip_object=True) + planner.check(
        path, skip_object=True) if "table" not in p]
    problems += lift_start(robot, obj, geom, kin, planner, params, path, float(sig[-1]), out)
    out["problems"] = problems
    out["ok"] = not problems
    out["score"] = min(out["clear_mm"] - 2.0, out["margin_mm"] - 2.0) if out["ok"] else -1e9
    return out


def container_objective(r: dict[str, Any]) -> float:
    """One number for a local search of container plans: how far the corner tuck turns with
    the face on D (0-240), then how near the tail gets to flush (100 - error, deg), then the
    clearance and support margins (>= 200 when both exist; score 200 + min - 2 mm when clean)."""
    if "margin_mm" in r:
        return 200.0 + (r["score"] if r["ok"] else min(r["clear_mm"], r["margin_mm"]) - 50.0)
    if "flush_err_deg" in r:
        return 100.0 - abs(r["flush_err_deg"])
    return float(r.get("reach_deg", -50.0))


def search_container(base: RobotDescription, obj: Any, samples: int, refine: int, seed: int,
                     linkage: bool, step: float) -> list[tuple[float, dict[str, float],
                                                             dict[str, Any]]]:
    """Random then local search of container plans (``CONTAINER_BOX``) on ``base``'s linkage,
    or with ``linkage`` also over O, J and the tail (``LINKAGE_BOX``; the crank fitted to the
    container's slam pose). Returns (objective, candidate, result), best first."""
    rng = np.random.default_rng(seed)
    x0 = start_params(base)
    box = {**(LINKAGE_BOX if linkage else {}), **CONTAINER_BOX}
    geom = SceneGeometry(obj)
    found: list[tuple[float, dict[str, float], dict[str, Any]]] = []
    for i in range(samples + refine):
        if i < samples or not found:
            x = {k: float(rng.uniform(*v)) for k, v in box.items()}
        else:
            top = sorted(found, key=lambda t: -t[0])[:6]
            px = top[int(rng.integers(len(top)))][1]
            x = {k: float(np.clip(px[k] + step * (v[1] - v[0]) * rng.normal(), *v))
                 for k, v in box.items()}
        robot = build(base, geom, {**x0, **x}, x["c_delta0_mm"] / 1000) if linkage else base
        r = evaluate_container(robot, obj, {k: x[k] for k in CONTAINER_BOX})
        val = container_objective(r)
        found.append((val, {**x, **r["xc"]}, r))
        if val > 60.0:
            print(f"[{i}] {val:6.1f} {r.get('why', 'clean' if r['ok'] else r['problems'][:1])} "
                  + json.dumps({k: round(v, 4) for k, v in found[-1][1].items()}), flush=True)
    return sorted(found, key=lambda t: -t[0])


def draw_margins(base: RobotDescription, obj: Any, x: dict[str, float], trials: int = 20,
                 seed: int = 0) -> list[tuple[int, float, float, float]]:
    """(seed, mu_support, mu_palm, margin_mm) for the campaign's own friction draws
    (``tiltd_sim.campaign.randomize``, +-20 %), trial i drawing with seed + i."""
    from tiltd.model.scenario import Scenario
    from tiltd_sim.campaign import CAMPAIGN_SPREAD, randomize

    geom = SceneGeometry(obj)
    r = evaluate(base, obj, x)
    if "tuck_theta_deg" not in r:
        return []
    th = math.radians(r["tuck_theta_deg"])
    tip = obj.bottom_m - r["tail_under_mm"] / 1000
    sc = Scenario("design", obj.name, math.pi / 2)
    out = []
    for s in range(seed, seed + trials):
        _, d = randomize(sc, obj, s, CAMPAIGN_SPREAD)
        m = lift_support_margin(geom, th, tip, d["mu_support"], d["mu_palm"])
        out.append((s, d["mu_support"], d["mu_palm"], 1000 * m))
    return out


def robot_toml(base_text: str, robot: RobotDescription, x: dict[str, float],
               press: tuple[float, float] | None = None) -> str:
    """``base_text`` (a robot file) with the candidate's numbers substituted, line by line;
    ``press``: (press_tau_nm, corner_press_tau_nm) to write as well."""
    mc, mp = robot.motor("crank"), robot.motor("palm")
    subs = {
        "base_m": f"base_m = [{robot.base_m[0]:.5f}, {robot.base_m[1]:.5f}]",
        "crank_m": f"crank_m = {robot.crank_m:.5f}",
        "pin_m": f"pin_m = [{robot.pin_m[0]:.6f}, {robot.pin_m[1]:.6f}]",
        "tail_length_m": f"tail_length_m = {robot.palm.tail_length_m:.4f}",
        "corner_turn_rad": f"corner_turn_rad = {math.radians(x['turn_deg']):.5f}",
        "corner_lower_rad": f"corner_lower_rad = {math.radians(x['lower_deg']):.5f}",
    }
    extra = {"corner_bump_rad": x.get("bump_rad", 0.0),
             "flush_theta_rad": math.radians(x.get("flush_deg", 0.0))}
    if press is not None:
        extra.update(press_tau_nm=press[0], corner_press_tau_nm=press[1])
    lines, motor_i, seen = [], 0, set()
    for line in base_text.splitlines():
        key = line.split("=")[0].strip()
        if key == "id":
            motor_i += 1
        if key in subs:
            comment = line.split("#", 1)[1] if "#" in line else ""
            line = subs[key] + (f"   #{comment}" if comment else "")
        elif key == "zero_offset_rad":
            m = mp if motor_i == 1 else mc
            line = f"zero_offset_rad = {m.zero_offset_rad:.5f}      # q = 0 at the slam pose"
        elif key in extra:
            seen.add(key)
            line = f"{key} = {extra[key]:.5f}"
        lines.append(line)
    lines += [f"{k} = {v:.5f}" for k, v in extra.items() if k not in seen and v != 0.0]
    return "\n".join(lines) + "\n"


def _fmt(r: dict[str, Any]) -> str:
    x = r["x"]
    head = (f"O ({x['base_x']:.3f}, {x['base_z']:.3f}) pin {1000 * x['pin_r']:.0f} mm "
            f"@ {x['pin_deg']:.0f} deg tail {1000 * x['tail_m']:.0f} mm turn {x['turn_deg']:.0f} "
            f"lower {x['lower_deg']:+.1f} bump {x['bump_rad']:+.3f} flush {x.get('flush_deg', 0.0):.1f}")
    if "margin_mm" not in r:
        return f"{head}: infeasible ({r.get('why', '?')})"
    return (f"{head}: clear {r['clear_mm']:+.1f} mm margin {r['margin_mm']:+.1f} mm "
            f"(cat {r['margin_cat_mm']:+.1f}) tilt {r['theta_end_deg']:.1f} tuck "
            f"{r['tuck_theta_deg']:.1f} deg under {r['tail_under_mm']:.0f} press "
            f"{r['press_cos']:.2f} squeeze {r['squeeze_n_per_nm']:.1f} N/Nm{'' if r['ok'] else ' NOT OK: ' + '; '.join(r['problems'][:2])}")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--robot", default="default")
    ap.add_argument("--object", default="yoga-block")
    ap.add_argument("--samples", type=int, default=300)
    ap.add_argument("--refine", type=int, default=200, help="local perturbations of the best")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--top", type=int, default=8)
    ap.add_argument("--fix", default="{}", help="JSON: parameters held fixed")
    ap.add_argument("--start", default="[]", help="JSON list of candidates to refine from")
    ap.add_argument("--step", type=float, default=0.08, help="refine step, fraction of the box")
    ap.add_argument("--box", default="{}", help='JSON: box overrides, e.g. {"pin_r": [0.05, 0.16]}')
    ap.add_argument("--flush", action="store_true", help="search the flush slide's tilt too")
    ap.add_argument("--eval", default=None, help="JSON: score one candidate (over the robot's)")
    ap.add_argument("--write-best", default=None, help="write the best as a robot TOML file")
    ap.add_argument("--container", action="store_true",
                    help="search plans for the beverage container (CONTAINER_BOX) instead")
    ap.add_argument("--linkage", action="store_true",
                    help="with --container: search the linkage (LINKAGE_BOX) too")
    args = ap.parse_args(argv)
    base = load_robot(args.robot)
    if args.container:
        obj = get_object("beverage-container")
        if args.eval is not None:
            xc = {**container_params(base, obj), **json.loads(args.eval)}
            r = evaluate_container(base, obj, xc, n=120)
            print(json.dumps({k: v for k, v in r.items() if k != "xc"}, default=str))
            return 0
        t0 = time.monotonic()
        best = search_container(base, obj, args.samples, args.refine, args.seed, args.linkage,
                                args.step)
        print(f"# {len(best)} candidates in {time.monotonic() - t0:.0f} s; best "
              "(objective: tuck reach 0-240 deg, flush 100 - error, clean >= 200):")
        for val, x, r in best[:args.top]:
            print(f"{val:6.1f}  {r.get('why', r.get('problems', [])[:1])}  "
                  + json.dumps({k: round(v, 4) for k, v in x.items()}))
        return 0
    obj = get_object(args.object)
    x0 = start_params(base)
    fixed = json.loads(args.fix)
    box = {**BOX, **(FLUSH_BOX if args.flush else {}),
           **{k: tuple(v) for k, v in json.loads(args.box).items()}}
    if args.eval is not None:
        x = {**x0, **json.loads(args.eval)}
        for full in (False, True):
            print(("full: " if full else "fast: ") + _fmt(evaluate(base, obj, x, full=full,
                                                                   tuck_n=120)))
        results = [evaluate(base, obj, x, tuck_n=120)]
        dm = draw_margins(base, obj, x)
        if dm:
            print("campaign draws (seed: mu_support mu_palm margin_mm): " + ", ".join(
                f"{s}: {a:.2f} {b:.2f} {m:+.1f}" for s, a, b, m in dm))
    else:
        rng = np.random.default_rng(args.seed)
        results = [evaluate(base, obj, {**x0, **s}) for s in json.loads(args.start)]
        t0 = time.monotonic()
        for i in range(args.samples + args.refine):
            if i < args.samples:
                x = {k: float(rng.uniform(*v)) for k, v in box.items()}
            else:
                good = sorted(results, key=lambda r: -r.get("score", -1e9))[:5]
                pick = good[int(rng.integers(len(good)))]["x"] if good else x0
                x = {k: float(np.clip(pick[k] + args.step * (v[1] - v[0]) * rng.normal(), *v))
                     for k, v in box.items()}
            x.setdefault("flush_deg", 0.0)
            x.update(fixed)
            r = evaluate(base, obj, x)
            results.append(r)
            if "margin_mm" in r:
                print(f"[{i}] {_fmt(r)}  " + json.dumps({k: round(v, 5) for k, v in x.items()}),
                      flush=True)
        print(f"# {len(results)} candidates in {time.monotonic() - t0:.0f} s", flush=True)
    best = sorted(results, key=lambda r: -r.get("score", -1e9))[:args.top]
    print("# best (score = min(clear, margin) - 2 mm):")
    for r in best:
        print(f"{r.get('score', float('nan')):+.1f}  {_fmt(r)}")
        print("   " + json.dumps({k: round(v, 5) for k, v in r["x"].items()}))
    if args.write_best and best and best[0].get("ok"):
        geom = SceneGeometry(obj)
        params = tuning.apply_tuning(PickParams(), base)
        robot = build(base, geom, best[0]["x"], params.delta0_m)
        src = base.source
        text = (resources.files("tiltd.data").joinpath(src[len("tiltd/data/"):]).read_text(
            "utf-8") if src.startswith("tiltd/data/") else Path(src).read_text(encoding="utf-8"))
        # the same squeeze as the base robot: the tilt's press (least normal force at C over
        # the tilt) and the tuck's press (scaled with the crank's length)
        ref = evaluate(base, obj, x0)
        press = (params.press_tau_nm * ref["squeeze_n_per_nm"] / best[0]["squeeze_n_per_nm"],
                 params.corner_press_tau_nm * robot.crank_m / base.crank_m)
        print(f"# press_tau_nm {press[0]:.3f}, corner_press_tau_nm {press[1]:.3f}")
        with open(args.write_best, "w", encoding="utf-8") as fh:
            fh.write(robot_toml(text, robot, best[0]["x"], press))
        print(f"# wrote {args.write_best}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
