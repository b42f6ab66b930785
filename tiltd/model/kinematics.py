"""Kinematics of the palm on its parallelogram five-bar: FK, IK, Jacobian, static torque map.

The linkage: two coaxial motors at O. The "crank" motor turns crank OJ (length ``crank_m``);
the palm link is pinned at J. The "palm" motor turns the parallel crank OK (``parallel_m``);
a coupler KP parallel to OJ closes the parallelogram OJPK, so the palm link stays parallel to
OK: the palm's orientation is the palm motor's crank angle plus ``mount_rad``. (The palm
motor's crank has a second arm 90 deg on, with its own coupler: one of the two loops is always
far from its dead point, so the palm can turn through more than 180 deg.) Hence:

    J = O + crank_m * u(a_crank),  phi = a_palm + mount,  p_world = J + R(phi) (p - pin)

for a point p in the palm frame. At any instant the palm can only rotate about a point of the
line OJ (J moves at right angles to OJ): that is the design condition ``tiltd robot check``
tests for point Y at the end of tilt.

Motor angles ``q`` are output-shaft angles in the order (crank motor, palm motor); crank world
angle = direction * q + zero_offset. Plain floats and small numpy arrays; FK is cheap enough to
run every tick.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from tiltd.errors import PlanningError
from tiltd.model.robot import PalmProfile, RobotDescription


def rot(a: float) -> np.ndarray:
    """2x2 rotation matrix."""
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s], [s, c]])


@dataclass(frozen=True, slots=True)
class PalmPose:
    """Pose of the palm frame in the scene plane: origin (arc centre) and angle."""

    x_m: float
    z_m: float
    phi_rad: float

    def point(self, p_local: tuple[float, float] | np.ndarray) -> np.ndarray:
        """A palm-frame point in the scene frame."""
        c, s = math.cos(self.phi_rad), math.sin(self.phi_rad)
        return np.array([self.x_m + c * p_local[0] - s * p_local[1],
                         self.z_m + s * p_local[0] + c * p_local[1]])

    def points(self, p_local: np.ndarray) -> np.ndarray:
        """Palm-frame points (N, 2) in the scene frame: :meth:`point` of each row, the same
        sums element by element."""
        c, s = math.cos(self.phi_rad), math.sin(self.phi_rad)
        px, pz = p_local[:, 0], p_local[:, 1]
        return np.stack((self.x_m + c * px - s * pz, self.z_m + s * px + c * pz), axis=1)

    def lowest_z(self, p_local: np.ndarray) -> float:
        """The least scene height of palm-frame points (N, 2): the least z of :meth:`points`."""
        return float(self.points(p_local)[:, 1].min())

    def local(self, p_world: np.ndarray) -> np.ndarray:
        """A scene point in the palm frame."""
        c, s = math.cos(self.phi_rad), math.sin(self.phi_rad)
        dx, dz = p_world[0] - self.x_m, p_world[1] - self.z_m
        return np.array([c * dx + s * dz, -s * dx + c * dz])


# ---------------------------------------------------------------- palm profile (palm frame)

def arc_point(profile: PalmProfile, normal_rad: float) -> np.ndarray:
    """The arc point whose outward normal has angle ``normal_rad`` (palm frame)."""
    r = profile.arc_radius_m
    return np.array([r * math.cos(normal_rad), r * math.sin(normal_rad)])


def tail_direction(profile: PalmProfile) -> np.ndarray:
    """Unit direction of the flat tail, from the arc's end towards the distal tip."""
    a = profile.arc_to_rad
    return np.array([-math.sin(a), math.cos(a)])


def tip_point(profile: PalmProfile) -> np.ndarray:
    """The palm's distal tip (end of the tail), palm frame."""
    return arc_point(profile, profile.arc_to_rad) + profile.tail_length_m * tail_direction(profile)


def outline(profile: PalmProfile, n_arc: int = 48) -> np.ndarray:
    """Closed outline of the palm body (working face, tip, back face), palm frame, (N, 2)."""
    r, t = profile.arc_radius_m, profile.thickness_m
    a = np.linspace(profile.arc_from_rad, profile.arc_to_rad, n_arc)
    face = np.c_[r * np.cos(a), r * np.sin(a)]
    n_tail = np.array([math.cos(profile.arc_to_rad), math.sin(profile.arc_to_rad)])
    tip = tip_point(profile)
    back_arc = np.c_[(r - t) * np.cos(a[::-1]), (r - t) * np.sin(a[::-1])]
    return np.vstack([face, tip[None, :], (tip - t * n_tail)[None, :], back_arc])


# ---------------------------------------------------------------- the linkage

class Kinematics:
    """FK, IK, Jacobian and static map of one robot description."""

    def __init__(self, robot: RobotDescription) -> None:
        self.robot = robot
        self.o = np.array(robot.base_m, dtype=float)
        self.l1 = robot.crank_m
        self.pin = np.array(robot.pin_m, dtype=float)
        self.mount = robot.mount_rad
        mc, mp = robot.motor("crank"), robot.motor("palm")
        self._d = (float(mc.direction), float(mp.direction))
        self._z = (mc.zero_offset_rad, mp.zero_offset_rad)
        self.ids = (mc.motor_id, mp.motor_id)
        self.q_min = np.array([mc.q_min_rad, mp.q_min_rad])
        self.q_max = np.array([mc.q_max_rad, mp.q_max_rad])
        self._q_min_f = (float(self.q_min[0]), float(self.q_min[1]))
        self._q_max_f = (float(self.q_max[0]), float(self.q_max[1]))
        # plain floats for fk (every tick): the same numbers as the arrays' elements
        self._o_f = (float(self.o[0]), float(self.o[1]))
        self._pin_f = (float(self.pin[0]), float(self.pin[1]))

    # angles ---------------------------------------------------------------------------------
    def crank_angles(self, q: tuple[float, float] | np.ndarray) -> tuple[float, float]:
        """World angles (a_crank, a_palm) of the two cranks from motor angles."""
        return (self._d[0] * q[0] + self._z[0], self._d[1] * q[1] + self._z[1])

    def motor_angles(self, a_crank: float, a_palm: float) -> np.ndarray:
        """Motor angles from world crank angles (no wrapping: caller picks the branch)."""
        return np.array([(a_crank - self._z[0]) / self._d[0], (a_palm - self._z[1]) / self._d[1]])

    def phi_to_q_palm(self, phi_rad: float) -> float:
        return (phi_rad - self.mount - self._z[1]) / self._d[1]

    # forward ----------------------------------------------------------------------------------
    def fk(self, q: tuple[float, float] | np.ndarray) -> PalmPose:
        """Palm pose from motor angles."""
        d, z = self._d, self._z
        a1, a2 = d[0] * q[0] + z[0], d[1] * q[1] + z[1]      # crank_angles
        phi = a2 + self.mount
        ox, oz = self._o_f
        px, pz = self._pin_f
        jx = ox + self.l1 * math.cos(a1)
        jz = oz + self.l1 * math.sin(a1)
        c, s = math.cos(phi), math.sin(phi)
        return PalmPose(jx - (c * px - s * pz), jz - (s * px + c * pz), phi)

    def pin_world(self, q: tuple[float, float] | np.ndarray) -> np.ndarray:
        a1, _ = self.crank_angles(q)
        return self.o + self.l1 * np.array([math.cos(a1), math.sin(a1)])

    def parallelogram_angle(self, q: tuple[float, float] | np.ndarray) -> float:
        """How far the linkage is from a dead point (rad, 0 = singular). The palm motor's crank
        has two arms 90 deg apart, each closing a parallelogram; the better loop counts, so
        the value never drops below pi/4."""
        a1, a2 = self.crank_angles(q)
        best = 0.0
        for arm in (0.0, math.pi / 2):
            d = (a1 - a2 - arm) % math.pi
            best = max(best, min(d, math.pi - d))
        return best

    # Jacobian and statics -----------------------------------------------------------------------
    def jacobian(self, q: tuple[float, float] | np.ndarray,
                 p_local: tuple[float, float] | np.ndarray) -> np.ndarray:
        """3x2 map from motor speeds to (x_dot, z_dot, phi_dot) of palm point ``p_local``."""
        a1, a2 = self.crank_angles(q)
        phi = a2 + self.mount
        r = rot(phi) @ (np.asarray(p_local, dtype=float) - self.pin)   # J -> p, world
        jac = np.zeros((3, 2))
        jac[0, 0] = -self.l1 * math.sin(a1) * self._d[0]
        jac[1, 0] = self.l1 * math.cos(a1) * self._d[0]
        jac[0, 1] = -r[1] * self._d[1]
        jac[1, 1] = r[0] * self._d[1]
        jac[2, 1] = self._d[1]
        return jac

    def torques_from_wrench(self, q: tuple[float, float] | np.ndarray,
                            p_local: tuple[float, float] | np.ndarray,
                            f_world: tuple[float, float] | np.ndarray,
                            m_nm: float = 0.0) -> np.ndarray:
        """Motor torques that balance-free produce force ``f_world`` and moment ``m_nm`` applied
        BY the palm at ``p_local`` (tau = J^T w)."""
        return self.jacobian(q, p_local).T @ np.array([f_world[0], f_world[1], m_nm])

    def force_from_torques(self, q: tuple[float, float] | np.ndarray,
                           p_local: tuple[float, float] | np.ndarray,
                           tau_nm: tuple[float, float] | np.ndarray) -> np.ndarray:
        """The pure force at ``p_local`` (no moment about it) the palm applies for motor torques
        ``tau_nm``: solves J_xz^T f = tau. Singular where p lies on line OJ."""
        jac = self.jacobian(q, p_local)[:2, :]
        return np.linalg.solve(jac.T, np.asarray(tau_nm, dtype=float))

    def force_from_torques_f(self, q: tuple[float, float] | np.ndarray, px: float, pz: float,
                             tau1: float, tau2: float) -> tuple[float, float] | None:
        """:meth:`force_from_torques` at palm point (``px``, ``pz``) in plain floats, the same
        numbers (the Jacobian's entries as :meth:`jacobian` computes them; the 2x2 system by
        LU with partial pivoting as LAPACK's ``dgesv`` does it, the multiplier by the pivot's
        reciprocal); None where the system is singular (``np.linalg.solve`` raises)."""
        d, z = self._d, self._z
        a1 = d[0] * q[0] + z[0]
        phi = d[1] * q[1] + z[1] + self.mount
        # rot(phi) @ (p - pin) by numpy, as jacobian() (its product is not the plain sum)
        r0, r1 = (rot(phi) @ np.array([px - self._pin_f[0], pz - self._pin_f[1]])).tolist()
        # J_xz^T = [[j00, j10], [j01, j11]]
        a = -self.l1 * math.sin(a1) * d[0]
        c = -r1 * d[1]
        b = self.l1 * math.cos(a1) * d[0]
        e = r0 * d[1]
        x, y = tau1, tau2
        if abs(c) > abs(a):                           # the pivot: the larger first column
            a, b, c, e, x, y = c, e, a, b, y, x
        if a == 0.0:
            return None
        m = c * (1.0 / a)
        u = e - m * b
        if u == 0.0:
            return None
        f1 = (y - m * x) / u
        return (x - b * f1) / a, f1

    # inverse ----------------------------------------------------------------------------------
    def ik_pose(self, phi_rad: float, p_local: tuple[float, float] | np.ndarray,
                p_world: tuple[float, float] | np.ndarray) -> tuple[np.ndarray, float]:
        """Motor angles placing palm point ``p_local`` nearest ``p_world`` at orientation
        ``phi_rad`` (the pin is projected on the crank circle). Returns (q, residual_m)."""
        j = np.asarray(p_world, float) - rot(phi_rad) @ (np.asarray(p_local, float) - self.pin)
        d = j - self.o
        dist = float(np.hypot(d[0], d[1]))
        a1 = math.atan2(d[1], d[0])
        q = self.motor_angles(a1, phi_rad - self.mount)
        return q, abs(dist - self.l1)

    def ik_point(self, p_local: tuple[float, float] | np.ndarray,
                 p_world: tuple[float, float] | np.ndarray,
                 phi_guess_rad: float) -> np.ndarray:
        """Motor angles placing palm point ``p_local`` exactly at ``p_world``; the palm's
        orientation is whichever of the (up to two) solutions is nearest ``phi_guess_rad``.

        Raises:
            PlanningError: the point is out of reach.
        """
        pr = np.asarray(p_local, float) - self.pin
        rr = float(np.hypot(pr[0], pr[1]))
        pw = np.asarray(p_world, float)
        d = pw - self.o
        dd = float(np.hypot(d[0], d[1]))
        if dd > self.l1 + rr or dd < abs(self.l1 - rr) or dd == 0.0:
            raise PlanningError(f"palm point {pw.round(4).tolist()} out of reach")
        # J on circle(O, l1) and circle(p, rr)
        a = (self.l1 ** 2 - rr ** 2 + dd ** 2) / (2 * dd)
        h = math.sqrt(max(self.l1 ** 2 - a ** 2, 0.0))
        base = self.o + a * d / dd
        perp = np.array([-d[1], d[0]]) / dd
        best: tuple[float, np.ndarray] | None = None
        for sgn in (1.0, -1.0):
            j = base + sgn * h * perp
            v = pw - j
            phi = math.atan2(v[1], v[0]) - math.atan2(pr[1], pr[0])
            phi = phi_guess_rad + math.remainder(phi - phi_guess_rad, 2 * math.pi)
            a1 = math.atan2(j[1] - self.o[1], j[0] - self.o[0])
            err = abs(phi - phi_guess_rad)
            if best is None or err < best[0]:
                best = (err, self.motor_angles(a1, phi - self.mount))
        assert best is not None
        return best[1]

    def unwrap_near(self, q: np.ndarray, q_ref: np.ndarray) -> np.ndarray:
        """Shift each motor angle by whole turns to be nearest ``q_ref``."""
        return q_ref + np.remainder(q - q_ref + math.pi, 2 * math.pi) - math.pi

    def within_limits(self, q: np.ndarray | tuple[float, float], margin_rad: float = 0.0
                      ) -> bool:
        """Both motor angles within their limits less ``margin_rad`` (False for nan)."""
        (lo0, lo1), (hi0, hi1) = self._q_min_f, self._q_max_f
        q0, q1 = q[0], q[1]
        return bool(lo0 + margin_rad <= q0 <= hi0 - margin_rad
                    and lo1 + margin_rad <= q1 <= hi1 - margin_rad)

    def icr_offset_m(self, q: tuple[float, float] | np.ndarray, point_world: np.ndarray) -> float:
        """Distance from a scene point to the line OJ: how far the palm is from being able to
        rotate about that point at this instant (0: it can)."""
        j = self.pin_world(q)
        d = j - self.o
        v = point_world - self.o
        return abs(d[0] * v[1] - d[1] * v[0]) / float(np.hypot(d[0], d[1]))
