"""Find a taught tuck for an object that leans on the wall by itself (no physics): where the
palm's tail can lie under its bottom, and a joint-space path there from the end of tilt.

The beverage container's plan on the default robot ends the tilt (about B, the wedge) at
``tilt_theta_rad``; let go, the container drops onto A and leans on the wall. Then:

1. ``insertion_poses``: a grid over the two motor angles around the end of tilt, keeping the
   poses whose palm clears the table (> 0.5 mm) and the wall and does not go into the leaning
   object (< 0.7 mm), with its tail's working face within 3 mm under the object's bottom;
   printed by how close to corner A the tail supports the bottom, with the tail's angle to it.
2. ``taught_path``: Dijkstra on a coarser grid of the same space, cells clear of table, wall
   and object by 1 mm (cost: joint travel, more near obstacles), from the planned end of tilt
   to the chosen pose; the path's corners are the ``tuck_waypoints`` of the robot file.

Usage::

    python bench/taught_tuck.py --theta 30 [--robot default] [--object beverage-container]
    python bench/taught_tuck.py --theta 30 --goal -0.642 -3.583     # the path to that pose

The default robot's waypoints came from a scratch version of this script, ``--theta 30 --goal
-0.642 -3.583`` with the end of tilt then planned at 30 deg; rerun on today's plan (29.5 deg)
it gives the same route within 0.02 rad (more, smaller steps near the goal).
"""

from __future__ import annotations

import argparse
import heapq
import json
import math
import sys

import numpy as np

from tiltd.control.controller import PickController
from tiltd.control.geometry import SceneGeometry
from tiltd.model.kinematics import Kinematics, arc_point, outline, rot, tail_direction
from tiltd.model.objects import get_object
from tiltd.model.robot import load_robot


def _clearance(kin: Kinematics, geom: SceneGeometry, poly: np.ndarray, out: np.ndarray,
               q: np.ndarray) -> tuple[float, float, float]:
    """(table, wall, object) clearance of the palm outline at ``q`` (m; object < 0: inside)."""
    pose = kin.fk(q)
    c, s = math.cos(pose.phi_rad), math.sin(pose.phi_rad)
    pts = np.c_[pose.x_m + c * out[:, 0] - s * out[:, 1], pose.z_m + s * out[:, 0] + c * out[:, 1]]
    edges = np.roll(poly, -1, axis=0) - poly
    nrm = np.c_[edges[:, 1], -edges[:, 0]] / np.hypot(edges[:, 0], edges[:, 1])[:, None]
    d = pts @ nrm.T - np.einsum("ek,ek->e", poly, nrm)[None, :]
    return float(pts[:, 1].min()), float((pts @ geom.wall_normal).min()), float(d.max(axis=1).min())


def insertion_poses(kin: Kinematics, geom: SceneGeometry, theta: float, q_end: np.ndarray
                    ) -> list[tuple[float, float, float, float, float]]:
    """(support from A, support to, tail angle to the bottom deg, q crank, q palm), closest
    support to A first."""
    palm = kin.robot.palm
    out = outline(palm, n_arc=24)
    poly = geom.polygon(theta)
    a, d = poly[0], poly[1]
    e_l, td_l = arc_point(palm, palm.arc_to_rad), tail_direction(palm)
    n_l = e_l / palm.arc_radius_m
    bdir = (a - d) / np.linalg.norm(a - d)
    found = []
    for qc in np.linspace(q_end[0] - 1.5, q_end[0] + 1.5, 151):
        for qp in np.linspace(q_end[1] - 3.0, q_end[1] + 1.0, 201):
            q = np.array([qc, qp])
            if not kin.within_limits(q) or \
                    kin.parallelogram_angle(q) < kin.robot.min_parallelogram_rad:
                continue
            table, wall, obj = _clearance(kin, geom, poly, out, q)
            if table < 0.0005 or wall < 0.002 or obj < -0.0007:
                continue
            pose = kin.fk(q)
            r = rot(pose.phi_rad)
            tw, nw, e = r @ td_l, r @ n_l, pose.point(e_l)
            sup = []
            for v in np.linspace(0.0, float(np.linalg.norm(d - a)), 16):
                p = a + v * (d - a) / np.linalg.norm(d - a)
                u, dist = float((p - e) @ tw), float((p - e) @ nw)
                if 0.0 <= u <= palm.tail_length_m and -0.001 <= dist <= 0.003:
                    sup.append(v)
            if sup:
                ang = math.degrees(math.atan2(tw[0] * bdir[1] - tw[1] * bdir[0], float(tw @ bdir)))
                found.append((min(sup), max(sup), ang, float(qc), float(qp)))
    return sorted(found)


def taught_path(kin: Kinematics, geom: SceneGeometry, theta: float, q_end: np.ndarray,
                goal: np.ndarray) -> list[list[float]]:
    """The joint-space path's corners from ``q_end`` to ``goal`` (see the module docstring).

    Raises:
        RuntimeError: no path on the grid.
    """
    out = outline(kin.robot.palm, n_arc=24)
    poly = geom.polygon(theta)
    qc_ax = np.linspace(q_end[0] - 1.0, q_end[0] + 1.6, 131)
    qp_ax = np.linspace(q_end[1] - 3.2, q_end[1] + 0.6, 191)
    dqc, dqp = qc_ax[1] - qc_ax[0], qp_ax[1] - qp_ax[0]
    clr = np.full((len(qc_ax), len(qp_ax)), -1.0)
    for i, qc in enumerate(qc_ax):
        for j, qp in enumerate(qp_ax):
            q = np.array([qc, qp])
            if kin.within_limits(q) and \
                    kin.parallelogram_angle(q) >= kin.robot.min_parallelogram_rad:
                t, w, o = _clearance(kin, geom, poly, out, q)
                clr[i, j] = min(t, w - 0.001, o)
    ok = clr > 0.001

    def cell(q: np.ndarray) -> tuple[int, int]:
        return round((q[0] - qc_ax[0]) / dqc), round((q[1] - qp_ax[0]) / dqp)

    s0, s1 = cell(q_end), cell(goal)
    dist, prev, pq = {s0: 0.0}, {}, [(0.0, s0)]
    steps = [(a, b) for a in (-1, 0, 1) for b in (-1, 0, 1) if (a, b) != (0, 0)]
    while pq:
        du, u = heapq.heappop(pq)
        if u == s1:
            break
        if du > dist.get(u, 1e9):
            continue
        for a, b in steps:
            v = (u[0] + a, u[1] + b)
            if not (0 <= v[0] < len(qc_ax) and 0 <= v[1] < len(qp_ax)):
                continue
            near_start = abs(v[0] - s0[0]) + abs(v[1] - s0[1]) <= 6   # leaving the object
            near_goal = abs(v[0] - s1[0]) + abs(v[1] - s1[1]) <= 3    # touching its bottom
            if not (ok[v] or (near_start and clr[v] > clr[u] - 1e-4)
                    or (near_goal and clr[v] > -0.0007)):
                continue
            nd = du + math.hypot(a * dqc, b * dqp) * (1.0 + 0.02 / max(0.002, clr[v]))
            if nd < dist.get(v, 1e9):
                dist[v], prev[v] = nd, u
                heapq.heappush(pq, (nd, v))
    if s1 not in prev:
        raise RuntimeError("no path on the grid")
    path = [s1]
    while path[-1] != s0:
        path.append(prev[path[-1]])
    qs = [[float(qc_ax[i]), float(qp_ax[j])] for i, j in reversed(path)]
    keep = [qs[0]]
    for k in range(1, len(qs) - 1):
        if np.any(np.sign(np.subtract(qs[k], qs[k - 1])) != np.sign(np.subtract(qs[k + 1], qs[k]))):
            keep.append(qs[k])
    keep.append(qs[-1])
    return keep


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--robot", default="default")
    ap.add_argument("--object", default="beverage-container")
    ap.add_argument("--theta", type=float, default=30.0, help="the leaning tilt, deg")
    ap.add_argument("--goal", type=float, nargs=2, default=None, help="crank, palm motor rad")
    ap.add_argument("--top", type=int, default=12)
    args = ap.parse_args(argv)
    robot, obj = load_robot(args.robot), get_object(args.object)
    ctl = PickController(robot, obj, math.pi / 2)
    q_end = ctl.planner.contact_on_path(ctl.tilt_path, ctl.theta_target)[0]
    geom = SceneGeometry(obj)                  # leaning: A on the table, B on the wall
    theta = math.radians(args.theta)
    if args.goal is None:
        for lo, hi, ang, qc, qp in insertion_poses(ctl.kin, geom, theta, q_end)[:args.top]:
            print(f"support {1000 * lo:.0f}-{1000 * hi:.0f} mm from A, tail {ang:+.1f} deg to "
                  f"the bottom: --goal {qc:.3f} {qp:.3f}")
        return 0
    pts = taught_path(ctl.kin, geom, theta, q_end, np.array(args.goal))
    print("tuck_waypoints = " + json.dumps([[round(a, 4), round(b, 4)] for a, b in pts[1:]]))
    return 0


if __name__ == "__main__":
    sys.exit(main())
