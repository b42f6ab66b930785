"""The tuck for an object that stays up by itself: a joint-space path searched at plan time.

When the tilt ends where the object leans on the wall by itself (the quasi-static check in
:mod:`tiltd.control.pickplan`), the palm need not keep its face on corner D: it lets go, swings
round and slides its tail under the object's bottom. The path is found on a grid of the two
motor angles around the end of tilt, with the leaning object at rest (A on the table, B on the
wall), in three steps, all vectorised over the grid:

1. :func:`clearance_grid`: the palm outline's clearance of the table, the wall and the leaning
   object at every grid pose (joint limits and the linkage's dead points excluded).
2. :func:`insertion_goals`: poses whose tail's working face lies nearest flush under the
   bottom edge (within ``flush_deg``), supporting it over the longest stretch that covers the
   centre of mass's projection, palm clear of table, wall and object.
3. :func:`search_path`: Dijkstra on the grid from the end of tilt to that pose through cells
   clear by ``clear_m`` (cost: joint travel, more near obstacles; leaving the object at the
   start and touching its bottom at the goal are allowed); the path's corners are returned.

:func:`turn_lift_clear` then picks the turn lift (crank and palm turns) whose palm stays clear
of the table and the wall, nearest the robot's own lift.
"""

from __future__ import annotations

import heapq
import math
from dataclasses import dataclass

import numpy as np

from tiltd.control.geometry import SceneGeometry
from tiltd.errors import PlanningError
from tiltd.model.kinematics import Kinematics, arc_point, outline, tail_direction


@dataclass(frozen=True)
class Grid:
    """Clearances (m) on a grid of motor angles: ``qc`` (crank) x ``qp`` (palm)."""

    qc: np.ndarray
    qp: np.ndarray
    table: np.ndarray
    wall: np.ndarray
    obj: np.ndarray          # < 0: inside the object
    ok: np.ndarray           # within joint limits, away from dead points

    def cell(self, q: np.ndarray) -> tuple[int, int]:
        i = round((q[0] - self.qc[0]) / (self.qc[1] - self.qc[0]))
        j = round((q[1] - self.qp[0]) / (self.qp[1] - self.qp[0]))
        return (min(len(self.qc) - 1, max(0, i)), min(len(self.qp) - 1, max(0, j)))


def _poses(kin: Kinematics, qc: np.ndarray, qp: np.ndarray
           ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(J (nc, 2), phi (np,), valid (nc, np)) of the grid."""
    d0, d1 = kin._d
    z0, z1 = kin._z
    a1 = d0 * qc + z0
    a2 = d1 * qp + z1
    j = kin.o[None, :] + kin.l1 * np.c_[np.cos(a1), np.sin(a1)]
    phi = a2 + kin.mount
    lo, hi = kin.q_min, kin.q_max
    lim = ((qc >= lo[0]) & (qc <= hi[0]))[:, None] & ((qp >= lo[1]) & (qp <= hi[1]))[None, :]
    best = np.zeros((len(qc), len(qp)))
    for arm in (0.0, math.pi / 2):
        d = np.mod(a1[:, None] - a2[None, :] - arm, math.pi)
        best = np.maximum(best, np.minimum(d, math.pi - d))
    return j, phi, lim & (best >= kin.robot.min_parallelogram_rad)


def _world(kin: Kinematics, j: np.ndarray, phi: np.ndarray, local: np.ndarray) -> np.ndarray:
    """Palm-frame points ``local`` (k, 2) in the scene at every grid pose: (nc, np, k, 2)."""
    c, s = np.cos(phi), np.sin(phi)
    rel = local - kin.pin[None, :]
    rx = c[:, None] * rel[None, :, 0] - s[:, None] * rel[None, :, 1]       # (np, k)
    rz = s[:, None] * rel[None, :, 0] + c[:, None] * rel[None, :, 1]
    return np.stack([j[:, None, None, 0] + rx[None], j[:, None, None, 1] + rz[None]], -1)


def clearance_grid(kin: Kinematics, geom: SceneGeometry, theta: float, qc: np.ndarray,
                   qp: np.ndarray) -> Grid:
    """The palm's clearances at every pose of the grid, the object at rest at ``theta``."""
    out = outline(kin.robot.palm, n_arc=24)
    j, phi, ok = _poses(kin, qc, qp)
    pts = _world(kin, j, phi, out)                                  # (nc, np, k, 2)
    table = pts[..., 1].min(-1)
    wall = (pts @ geom.wall_normal).min(-1)
    poly = geom.polygon(theta)
    edges = np.roll(poly, -1, axis=0) - poly
    nrm = np.c_[edges[:, 1], -edges[:, 0]] / np.hypot(edges[:, 0], edges[:, 1])[:, None]
    off = np.einsum("ek,ek->e", poly, nrm)
    d = pts @ nrm.T - off                                           # (nc, np, k, 4)
    obj = d.max(-1).min(-1)
    return Grid(qc, qp, table, wall, obj, ok)


def insertion_goals(kin: Kinematics, geom: SceneGeometry, theta: float, q_end: np.ndarray,
                    *, flush_deg: float = 5.0, count: int = 12, n: tuple[int, int] = (151, 201)
                    ) -> list[tuple[np.ndarray, dict[str, float]]]:
    """Candidate goals of the tuck, best first: poses whose tail lies flush (within
    ``flush_deg``) under the bottom of the object leaning at ``theta``, supporting it over a
    stretch that covers its centre of mass, the longest stretch first (see the module
    docstring). Each is (q, figures).

    Raises:
        PlanningError: no such pose near the end of tilt.
    """
    palm = kin.robot.palm
    qc = np.linspace(q_end[0] - 1.5, q_end[0] + 1.5, n[0])
    qp = np.linspace(q_end[1] - 3.0, q_end[1] + 1.0, n[1])
    g = clearance_grid(kin, geom, theta, qc, qp)
    free = g.ok & (g.table >= 0.0005) & (g.wall >= 0.002) & (g.obj >= -0.0007)
    poly = geom.polygon(theta)
    a, d = poly[0], poly[1]
    bottom = float(np.linalg.norm(d - a))
    bdir = (d - a) / bottom
    e_l, td_l = arc_point(palm, palm.arc_to_rad), tail_direction(palm)
    n_l = e_l / palm.arc_radius_m
    j, phi, _ = _poses(kin, qc, qp)
    e = _world(kin, j, phi, e_l[None, :])[:, :, 0, :]                 # (nc, np, 2)
    c, s = np.cos(phi), np.sin(phi)
    tw = np.stack([c * td_l[0] - s * td_l[1], s * td_l[0] + c * td_l[1]], -1)   # (np, 2)
    nw = np.stack([c * n_l[0] - s * n_l[1], s * n_l[0] + c * n_l[1]], -1)
    vs = np.linspace(0.0, bottom, 16)
    p = a[None, :] + vs[:, None] * bdir[None, :]                        # (16, 2)
    rel = p[None, None, :, :] - e[:, :, None, :]                        # (nc, np, 16, 2)
    u = np.einsum("abkx,bx->abk", rel, tw)
    dist = np.einsum("abkx,bx->abk", rel, nw)
    sup = (u >= 0.0) & (u <= palm.tail_length_m) & (dist >= -0.001) & (dist <= 0.003)
    ang = np.degrees(np.arctan2(tw[:, 0] * -bdir[1] + tw[:, 1] * bdir[0], tw @ -bdir))
    first = np.where(sup, vs[None, None, :], np.inf).min(-1)
    last = np.where(sup, vs[None, None, :], -np.inf).max(-1)
    com_u = float(geom.obj.com_m[0]) / geom.obj.bottom_m * bottom
    span = np.where(free & sup.any(-1) & (np.abs(ang)[None, :] <= flush_deg)
                    & (first <= com_u) & (last >= com_u), last - first, -1.0)
    if span.max() < 0.0:
        raise PlanningError(f"no pose puts the tail flush under the object leaning at "
                            f"{math.degrees(theta):.1f} deg (within {flush_deg:.0f} deg, under "
                            "its centre of mass, clear of table and wall)")
    score = np.where(span >= 0.0, span - 1e-4 * np.abs(ang)[None, :], -np.inf)
    order = np.argsort(score, axis=None)[::-1][:count]
    out = []
    for flat in order:
        if not math.isfinite(score.flat[flat]):
            break
        i, k = np.unravel_index(int(flat), span.shape)
        out.append((np.array([qc[i], qp[k]]),
                    {"support_from_mm": 1000 * float(first[i, k]),
                     "support_to_mm": 1000 * float(last[i, k]),
                     "tail_angle_deg": float(ang[k]), "table_mm": 1000 * float(g.table[i, k])}))
    return out


def search_path(kin: Kinematics, geom: SceneGeometry, theta: float, q_end: np.ndarray,
                goals: list[np.ndarray], *, clear_m: float = 0.001,
                step_rad: float = 0.02) -> tuple[int, list[list[float]]]:
    """(index of the first of ``goals`` reached, corners of the joint-space path there from
    ``q_end``) clear of the table, the wall and the object leaning at ``theta`` (see the
    module docstring). One Dijkstra over the grid serves every goal.

    Raises:
        PlanningError: no path on the grid to any goal.
    """
    goal = np.min(np.array(goals), axis=0)
    goal_hi = np.max(np.array(goals), axis=0)
    # room to swing round: the crank 1.6 rad up and 1 rad down, the palm 3.2 rad outwards
    lo = np.minimum(q_end + np.array([-1.0, -3.2]), goal - 0.4)
    hi = np.maximum(q_end + np.array([1.6, 0.6]), goal_hi + 0.4)
    # a 0.02 rad grid anchored on the end of tilt (the start is a grid point)
    qc = q_end[0] + step_rad * np.arange(math.floor((lo[0] - q_end[0]) / step_rad),
                                         math.ceil((hi[0] - q_end[0]) / step_rad) + 1)
    qp = q_end[1] + step_rad * np.arange(math.floor((lo[1] - q_end[1]) / step_rad),
                                         math.ceil((hi[1] - q_end[1]) / step_rad) + 1)
    g = clearance_grid(kin, geom, theta, qc, qp)
    clr = np.where(g.ok, np.minimum(np.minimum(g.table, g.wall - 0.001), g.obj), -1.0)
    ok = clr > clear_m
    dqc, dqp = qc[1] - qc[0], qp[1] - qp[0]
    s0 = g.cell(q_end)
    targets = [g.cell(np.asarray(q)) for q in goals]
    nc, npl = clr.shape
    near_goal = np.zeros(clr.shape, dtype=bool)         # touching its bottom
    for ti, tj in targets:
        for a in range(-3, 4):
            for b in range(-3 + abs(a), 4 - abs(a)):
                if 0 <= ti + a < nc and 0 <= tj + b < npl:
                    near_goal[ti + a, tj + b] = True
    dist = np.full(clr.shape, np.inf)
    prev = -np.ones(clr.shape + (2,), dtype=int)
    dist[s0] = 0.0
    pq: list[tuple[float, int, int]] = [(0.0, *s0)]
    steps = [(a, b, math.hypot(a * dqc, b * dqp)) for a in (-1, 0, 1) for b in (-1, 0, 1)
             if (a, b) != (0, 0)]
    weight = 1.0 + 0.02 / np.maximum(0.002, clr)
    # near the goal the tail may touch the object's bottom, never the table or the wall
    open_ = ok | (near_goal & g.ok & (g.obj > -0.0007) & (g.table > clear_m)
                  & (g.wall > clear_m + 0.001))
    while pq:
        du, ui, uj = heapq.heappop(pq)
        if du > dist[ui, uj]:
            continue
        for a, b, step in steps:
            vi, vj = ui + a, uj + b
            if not (0 <= vi < nc and 0 <= vj < npl):
                continue
            near_start = abs(vi - s0[0]) + abs(vj - s0[1]) <= 6     # leaving the object
            if not (open_[vi, vj] or (near_start and clr[vi, vj] > clr[ui, uj] - 1e-4)):
                continue
            nd = du + step * weight[vi, vj]
            if nd < dist[vi, vj]:
                dist[vi, vj] = nd
                prev[vi, vj] = (ui, uj)
                heapq.heappush(pq, (nd, vi, vj))
    reached = [k for k, t in enumerate(targets) if math.isfinite(dist[t])]
    if not reached:
        raise PlanningError(f"no tuck path clear of the table, the wall and the object leaning "
                            f"at {math.degrees(theta):.1f} deg")
    k_goal = reached[0]
    cells = [targets[k_goal]]
    while cells[-1] != s0:
        cells.append(tuple(prev[cells[-1]]))
    qs = [[float(qc[i]), float(qp[k])] for i, k in reversed(cells)]
    keep = [qs[0]]
    for k in range(1, len(qs) - 1):
        if np.any(np.sign(np.subtract(qs[k], qs[k - 1]))
                  != np.sign(np.subtract(qs[k + 1], qs[k]))):
            keep.append(qs[k])
    keep.append([float(goals[k_goal][0]), float(goals[k_goal][1])])
    return k_goal, keep


def turn_lift_clear(kin: Kinematics, geom: SceneGeometry, q_start: np.ndarray,
                    crank_rad: float, turn_rad: float, *,
                    clear_m: float = 0.003, wall_m: float = 0.0, n: int = 40
                    ) -> tuple[float, float, float]:
    """The turn lift (crank turn, palm turn; see :func:`tiltd.control.scoop.turn_lift`) from
    ``q_start`` that turns the tail's tip up the most (palm turn from ``turn_rad``, the
    robot's own, down to -0.3 rad), then with the crank turn nearest the robot's
    ``crank_rad``, whose palm stays ``clear_m`` off the table (or, from a start closer to the
    table than that, no lower than it starts) and ``max(clear_m, wall_m)`` off the wall
    (``wall_m``: room for the object the tail carries, between the palm and the wall).
    Returns (crank, turn, least palm clearance m).

    Raises:
        PlanningError: no such lift.
    """
    out = outline(kin.robot.palm, n_arc=24)
    a0 = kin.crank_angles(q_start)[0]
    pose0 = kin.fk(q_start)
    phi0 = pose0.phi_rad
    wn = geom.wall_normal
    best: tuple[float, float, float, float, float] | None = None
    for dt in np.linspace(turn_rad, max(-0.3, turn_rad), 12):
        for dc in np.linspace(-0.5, 0.5, 26):
            q1 = kin.unwrap_near(kin.motor_angles(a0 + dc, phi0 + dt - kin.mount), q_start)
            worst = table0 = wall = math.inf
            for sg in np.linspace(0.0, 1.0, n):
                q = q_start + sg * (q1 - q_start)
                if not kin.within_limits(q):
                    worst = -math.inf
                    break
                pose = kin.fk(q)
                c, s = math.cos(pose.phi_rad), math.sin(pose.phi_rad)
                px = pose.x_m + c * out[:, 0] - s * out[:, 1]
                pz = pose.z_m + s * out[:, 0] + c * out[:, 1]
                if table0 == math.inf:
                    table0 = float(pz.min())      # where the tuck left it (may be close)
                table = float(pz.min()) - min(0.0, table0 - clear_m)
                wall = min(wall, float((px * wn[0] + pz * wn[1]).min()))
                worst = min(worst, table, wall)
            if worst < clear_m or wall < wall_m:
                continue
            key = (round(-dt, 6), -abs(dc - crank_rad))
            if best is None or key > (best[0], best[1]):
                best = (key[0], key[1], float(dc), float(dt), worst)
        if best is not None:
            break
    if best is None:
        raise PlanningError("no turn lift from the tuck's end keeps the palm clear of the "
                            "table and the wall")
    return best[2], best[3], best[4]
