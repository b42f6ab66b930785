"""Object-on-supports geometry for the pick: the object's pose from its tilt angle theta.

The scene plane: support #1 (table) is z = 0; support #2 (wall) is the line through the origin
at ``support_angle_rad`` from the table (pi/2: vertical; less: leaning over the object); the
object sits to the wall's right (x > 0) and the palm comes from the right. The object is the
planner's trapezoid (``tiltd.model.objects.ObjectProfile``: origin at its bottom-left
corner, u along the bottom edge). Tilting turns it counter-clockwise by theta, its bottom-left
corner A on the table, a top corner B on the wall; the palm touches its right side at C, at
distance delta from the bottom-right corner D along that side (the paper's theta, delta).
With ``pivot="B"`` a positive tilt turns the object about its top corner B, held where it rests
on the wall, A rising off the table: the wedge of a tall object pushed high up its side.
"""

from __future__ import annotations

import math
from bisect import bisect_right
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Protocol

import numpy as np


class ObjectLike(Protocol):
    """The fields of the planner's ObjectProfile the pick uses (read-only)."""

    @property
    def name(self) -> str: ...

    @property
    def bottom_m(self) -> float: ...

    @property
    def top_m(self) -> float: ...

    @property
    def height_m(self) -> float: ...

    @property
    def depth_m(self) -> float: ...

    @property
    def mass_kg(self) -> float: ...

    @property
    def com_m(self) -> tuple[float, float]: ...

    @property
    def mu_support(self) -> float: ...

    @property
    def mu_palm(self) -> float: ...

    @property
    def shape(self) -> str: ...


@dataclass(frozen=True, slots=True)
class ObjectPose:
    """Object pose in the scene: position of corner A (bottom-left) and tilt angle."""

    ax_m: float
    az_m: float
    theta_rad: float

    def world(self, p_body: np.ndarray) -> np.ndarray:
        c, s = math.cos(self.theta_rad), math.sin(self.theta_rad)
        p = np.asarray(p_body, dtype=float)
        return np.array([self.ax_m + c * p[..., 0] - s * p[..., 1],
                         self.az_m + s * p[..., 0] + c * p[..., 1]]).T


def _lowest_and_nearest(corners: Sequence[tuple[float, float]], c: float, s: float,
                        n0: float, n1: float) -> tuple[float, float]:
    """Over the body ``corners`` turned by the tilt whose cosine and sine are ``c``, ``s``: the
    lowest height, and the smallest distance along the wall normal ``(n0, n1)`` (before the
    translation; min written as comparisons that keep the same operand)."""
    zmin = best = math.inf
    for px, pz in corners:
        z = s * px + c * pz
        if z < zmin:  # noqa: PLR1730
            zmin = z
        v = (c * px - s * pz) * n0 + z * n1
        if v < best:  # noqa: PLR1730
            best = v
    return zmin, best


class SceneGeometry:
    """Closed-form geometry of one object between the two supports."""

    def __init__(self, obj: ObjectLike, support_angle_rad: float = math.pi / 2,
                 wall_gap_m: float = 0.0, pivot: str = "A") -> None:
        if pivot not in ("A", "B"):
            raise ValueError(f"pivot {pivot!r}: expected 'A' or 'B'")
        self.obj = obj
        self.alpha = support_angle_rad
        self.gap = wall_gap_m
        d = 0.5 * (obj.top_m - obj.bottom_m)
        self.corners_body = np.array([[0.0, 0.0], [obj.bottom_m, 0.0],
                                      [obj.bottom_m + d, obj.height_m], [-d, obj.height_m]])
        side = np.array([d, obj.height_m])
        self.side_len = float(np.hypot(side[0], side[1]))
        self.side_dir_body = side / self.side_len                      # D -> top-right
        self.side_normal_body = np.array([side[1], -side[0]]) / self.side_len   # outward
        # angle of that outward normal in the body frame: 0 for a rectangle, -atan(d / h) for
        # a trapezoid whose top overhangs (the frustum); in the scene it is theta + this
        self.side_normal_angle_body_rad = float(math.atan2(self.side_normal_body[1],
                                                           self.side_normal_body[0]))
        self.wall_normal = np.array([math.sin(self.alpha), -math.cos(self.alpha)])  # into room
        # plain floats for the per-tick estimate (numpy's small-array overhead is most of the
        # cost at this size); the same operations in the same order as the array forms
        self._corners_f = tuple((float(x), float(z)) for x, z in self.corners_body)
        self._side_dir_f = (float(self.side_dir_body[0]), float(self.side_dir_body[1]))
        self._side_normal_f = (float(self.side_normal_body[0]), float(self.side_normal_body[1]))
        self._wall_normal_f = (float(self.wall_normal[0]), float(self.wall_normal[1]))
        edge = self.corners_body[3] - self.corners_body[0]
        edge_ang = math.atan2(edge[1], edge[0])          # > pi/2 when the top overhangs
        self._theta_min = min(0.0, self.alpha - edge_ang)
        # pivot "B": a tilt turns the object about its top corner B held where it rests on the
        # wall (the wedge: pinched between wall and palm, A leaves the table), not about A
        self.pivot = pivot
        self._b_rest: tuple[float, float] | None = None
        if pivot == "B":
            ax, az, _, _ = self._pose_f(0.0, 0.0)
            bx, bz = self._corners_f[3]
            self._b_rest = (ax + bx, az + bz)

    def pose(self, theta_rad: float, lift_m: float = 0.0) -> ObjectPose:
        """Object pose at tilt theta touching the wall, its lowest corner ``lift_m`` above the
        table (0: on it; the object can also be wedged between wall and palm, lifted).

        For theta >= 0 the lowest corner is A; for theta < 0 (the object turned clockwise,
        which a trapezoid whose top overhangs can do until its wall-side edge lies on the wall:
        see :attr:`theta_min_rad`) it is D. Any convex polygon works the same way: lowest
        corner on the table, the corner nearest the wall on the wall."""
        ax, az, _, _ = self._pose_f(theta_rad, lift_m)
        return ObjectPose(ax, az, theta_rad)

    def _pose_f(self, theta_rad: float, lift_m: float) -> tuple[float, float, float, float]:
        """(ax, az, cos theta, sin theta) of :meth:`pose`, in plain floats."""
        c, s = math.cos(theta_rad), math.sin(theta_rad)
        if self._b_rest is not None and theta_rad > 0.0:
            bx, bz = self._corners_f[3]
            return (self._b_rest[0] - (c * bx - s * bz),
                    self._b_rest[1] + lift_m - (s * bx + c * bz), c, s)
        n0, n1 = self._wall_normal_f
        # the lowest corner and the one nearest the wall, corners in order (as min() would)
        zmin, best = _lowest_and_nearest(self._corners_f, c, s, n0, n1)
        az = lift_m - zmin
        return (self.gap - best - az * n1) / n0, az, c, s

    @property
    def theta_min_rad(self) -> float:
        """The least tilt the object can take on the supports: 0, or, when its wall-side edge
        (A to the top-left corner) leans away from the wall at rest (a trapezoid whose top
        overhangs, or a wall leaning over the object), the negative tilt at which that edge
        lies flat on the wall (the object turned clockwise about D)."""
        return self._theta_min

    def corner_d(self, theta_rad: float, lift_m: float = 0.0) -> np.ndarray:
        """Bottom-right corner D (the end of the palm-side edge) in the scene."""
        return self.pose(theta_rad, lift_m).world(self.corners_body[1])

    def side_frame(self, theta_rad: float, lift_m: float = 0.0
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(D, unit direction D->top along the palm side, outward unit normal of that side)."""
        dx, dz, tx, tz, nx, nz = self.side_frame_f(theta_rad, lift_m)
        return np.array([dx, dz]), np.array([tx, tz]), np.array([nx, nz])

    def side_frame_f(self, theta_rad: float, lift_m: float = 0.0
                     ) -> tuple[float, float, float, float, float, float]:
        """:meth:`side_frame` as six plain floats (D, direction, normal): the per-tick form
        (:meth:`_pose_f` written out for the object's four corners: the same numbers)."""
        c, s = math.cos(theta_rad), math.sin(theta_rad)
        if self._b_rest is not None and theta_rad > 0.0:
            ax, az, _, _ = self._pose_f(theta_rad, lift_m)
        else:
            n0, n1 = self._wall_normal_f
            zmin, best = _lowest_and_nearest(self._corners_f, c, s, n0, n1)
            az = lift_m - zmin
            ax = (self.gap - best - az * n1) / n0
        bx, bz = self._corners_f[1]
        t0, t1 = self._side_dir_f
        n0, n1 = self._side_normal_f
        return (ax + c * bx - s * bz, az + s * bx + c * bz,
                c * t0 - s * t1, s * t0 + c * t1, c * n0 - s * n1, s * n0 + c * n1)

    def side_point_dir_fn(self) -> Callable[[float], tuple[float, float, float, float]]:
        """A function of theta giving D and the side's direction (the first four numbers of
        :meth:`side_frame_f` at ``lift_m`` 0, the same numbers) with this geometry's constants
        bound once: the form the per-tick estimate calls a dozen times a tick (made once).
        Where :func:`corner_winners` knows which corners are the lowest and the nearest the
        wall, it computes those two corners' numbers only (the ones the loop keeps)."""
        made = getattr(self, "_side_fn", None)
        if made is not None:
            return made  # type: ignore[no-any-return]
        corners = self._corners_f
        wn0, wn1 = self._wall_normal_f
        gap = self.gap
        bx, bz = corners[1]
        t0, t1 = self._side_dir_f
        cos, sin = math.cos, math.sin
        b_rest = self._b_rest
        # _pose_f's turn about B at lift 0: B's rest, B's body corner
        rx, rz = (b_rest[0], b_rest[1] + 0.0) if b_rest is not None else (0.0, 0.0)
        cx3, cz3 = corners[3]
        bounds, winners = corner_winners(corners, self._wall_normal_f)

        def side(theta_rad: float) -> tuple[float, float, float, float]:
            c, s = cos(theta_rad), sin(theta_rad)
            if b_rest is not None and theta_rad > 0.0:
                ax = rx - (c * cx3 - s * cz3)            # _pose_f (its cos and sin are these)
                az = rz - (s * cx3 + c * cz3)
            else:
                k = bisect_right(bounds, theta_rad)
                if k & 1:                                # in a run of known winners
                    zx, zz, vx, vz = winners[k >> 1]
                    zmin = s * zx + c * zz
                    z = s * vx + c * vz
                    best = (c * vx - s * vz) * wn0 + z * wn1
                else:
                    zmin, best = _lowest_and_nearest(corners, c, s, wn0, wn1)
                az = 0.0 - zmin
                ax = (gap - best - az * wn1) / wn0
            return (ax + c * bx - s * bz, az + s * bx + c * bz, c * t0 - s * t1,
                    s * t0 + c * t1)

        self._side_fn = side
        return side

    def theta_from_palm_normal(self, normal_world_rad: float) -> float:
        """The tilt at which the palm-side edge is tangent to a palm whose outward normal at
        the contact points along ``normal_world_rad`` (the edge's own outward normal is the
        opposite one): theta = normal - pi - the edge normal's body angle."""
        return normal_world_rad - math.pi - self.side_normal_angle_body_rad

    def palm_normal_at(self, theta_rad: float) -> float:
        """The inverse of :meth:`theta_from_palm_normal`: the palm's outward normal angle
        (scene) tangent to the palm-side edge at tilt ``theta_rad``."""
        return theta_rad + math.pi + self.side_normal_angle_body_rad

    def contact_c(self, theta_rad: float, delta_m: float) -> np.ndarray:
        d, t, _ = self.side_frame(theta_rad)
        return d + delta_m * t

    def bottom_dir(self, theta_rad: float) -> np.ndarray:
        """Unit direction from D towards A along the bottom edge."""
        return np.array([-math.cos(theta_rad), -math.sin(theta_rad)])

    def polygon(self, theta_rad: float) -> np.ndarray:
        return self.pose(theta_rad).world(self.corners_body)

    def theta_from_pose(self, pose: ObjectPose) -> float:
        return pose.theta_rad


_WINNER_GAP_RAD = 1e-6      # runs of known winners keep this far from a tie
_WINNER_MIN_M = 1e-4        # ... between corners at least this far apart


def corner_winners(corners: tuple[tuple[float, float], ...], wall_normal: tuple[float, float]
                   ) -> tuple[list[float], list[tuple[float, float, float, float]]]:
    """Runs of tilt in [-pi, pi] over which the same corner is the lowest (least
    ``s px + c pz``, the first of equal ones) and the same the nearest the wall (least
    ``(c px - s pz) n0 + z n1``): ``bounds`` [lo0, hi0, lo1, hi1, ...] (increasing) and, per
    run, (px, pz) of the lowest corner and of the nearest one.

    Two corners' difference in either number is R sin(theta - theta0) (R their distance):
    a run keeps ``_WINNER_GAP_RAD`` from every such zero, where the difference is above
    R 1e-6, far above the few 1e-16 m by which the rounded sums can differ from the exact
    ones, so the loop's comparisons pick the same corners anywhere in the run. Corners
    closer than ``_WINNER_MIN_M`` (but not equal): no runs (the loop decides)."""
    n0, n1 = wall_normal
    zeros: list[float] = []
    for i, (xi, zi) in enumerate(corners):
        for xj, zj in corners[i + 1:]:
            a, b = xi - xj, zi - zj
            r = math.hypot(a, b)
            if r == 0.0:
                continue                       # the same corner twice: the first wins both
            if r < _WINNER_MIN_M:
                return [], []
            # z: a sin + b cos; v: (a n1 - b n0) sin + (a n0 + b n1) cos
            for u, w in ((a, b), (a * n1 - b * n0, a * n0 + b * n1)):
                t = math.atan2(-w, u)
                zeros.extend((t - math.pi, t, t + math.pi))
    zeros.sort()
    edges = [-math.pi]
    for t in zeros:
        if -math.pi - 1.0 < t < math.pi + 1.0:
            edges.extend((t - _WINNER_GAP_RAD, t + _WINNER_GAP_RAD))
    edges.append(math.pi)
    bounds: list[float] = []
    winners: list[tuple[float, float, float, float]] = []
    for lo, hi in zip(edges[::2], edges[1::2], strict=True):
        lo, hi = max(lo, -math.pi), min(hi, math.pi)
        if hi - lo <= 4.0 * _WINNER_GAP_RAD:
            continue
        mid = 0.5 * (lo + hi)
        c, s = math.cos(mid), math.sin(mid)
        zs = [s * px + c * pz for px, pz in corners]
        vs = [(c * px - s * pz) * n0 + z * n1 for (px, pz), z in zip(corners, zs, strict=True)]
        iz, iv = zs.index(min(zs)), vs.index(min(vs))
        bounds.extend((lo, hi))
        winners.append((*corners[iz], *corners[iv]))
    return bounds, winners
