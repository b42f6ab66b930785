"""Geometric planning of the whole pick in joint space: slam, tilt, tuck, lift.

Each phase becomes a ``JointPath``: motor angles sampled along a path parameter sigma in
[0, 1]; the controller runs a Ruckig time law along sigma. Paths come from the object model
and the robot's kinematics only:

- tilt: the object rolling without slipping on the arc from its contact at rest (X) towards Y
  (``tilt_rolling``).
- tuck, after a tilt that ended with the contact up the side (a tall object touched high):
  the palm slides down the side to D (``slide_to_corner``), then turns as below.
- tuck, corner-following (``corner_tuck``): the palm turns outwards while its working face stays
  on the object's corner D, D sliding from the arc onto the tail; the crank angle at each step
  is where the pin's circle allows that contact. Possible for the whole turn only on a robot
  built for it (``tiltd robot check`` reports how far it reaches).
- tuck, about the tip: the palm turns outwards with its distal tip held just above the table
  (``tip_on_table``); the first tuck segment (about Y) is a palm-only turn the controller runs
  with the crank pressing, so it needs no plan here.
- tuck, searched (``waypoints``): straight joint-space segments through given motor angles, for
  an object that stays up by itself once let go (the beverage container leaning on the wall).
- lift: raise the pin along its crank circle and turn the tail a little more level.

Every sample is checked for joint limits, the parallelogram's distance from its singular
(collinear) configurations, the table, the wall and palm/object overlap.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from tiltd.control.geometry import SceneGeometry
from tiltd.errors import PlanningError
from tiltd.model.kinematics import (
    Kinematics,
    PalmPose,
    arc_point,
    outline,
    rot,
    tail_direction,
    tip_point,
)
from tiltd.model.robot import PalmProfile


@dataclass(frozen=True)
class JointPath:
    """Motor angles (crank, palm) sampled on sigma in [0, 1]."""

    name: str
    sigma: np.ndarray
    q: np.ndarray                       # (N, 2)
    theta_rad: np.ndarray               # planned object tilt along the path (N,)
    length_rad: float = field(init=False)
    # the two columns of q, contiguous: np.interp copies a strided column on every call
    # (57 us a call on the tilt's table here, twice a tick)
    _q0: np.ndarray = field(init=False, repr=False, compare=False)
    _q1: np.ndarray = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "length_rad",
                           float(np.sum(np.abs(np.diff(self.q, axis=0)).max(axis=1))))
        object.__setattr__(self, "_q0", np.ascontiguousarray(self.q[:, 0], dtype=float))
        object.__setattr__(self, "_q1", np.ascontiguousarray(self.q[:, 1], dtype=float))

    def at(self, s: float) -> np.ndarray:
        s = min(1.0, max(0.0, s))
        return np.array([np.interp(s, self.sigma, self._q0),
                         np.interp(s, self.sigma, self._q1)])

    def slope(self, s: float) -> np.ndarray:
        """dq/dsigma at s (finite difference of the table)."""
        k = int(np.searchsorted(self.sigma, s)) - 1
        i = min(len(self.sigma) - 2, max(0, k))
        ds = self.sigma[i + 1] - self.sigma[i]
        return (self.q[i + 1] - self.q[i]) / ds

    def at_slope(self, s: float) -> tuple[float, float, float, float]:
        """``(*at(s), *slope(s))`` (the form of ``trajectories.PathTable.at_slope``)."""
        a, k = self.at(s), self.slope(s)
        return a[0], a[1], k[0], k[1]

    def theta_at(self, s: float) -> float:
        return float(np.interp(min(1.0, max(0.0, s)), self.sigma, self.theta_rad))


def _root(f: object, lo: float, hi: float, guess: float | None = None) -> float:
    """Secant from a guess, then bisection on [lo, hi]. ``f`` maps float -> float."""
    fn = f  # type: ignore[assignment]
    if guess is not None:
        x0, x1 = guess, guess + 1e-4
        f0, f1 = fn(x0), fn(x1)  # type: ignore[operator]
        for _ in range(30):
            if abs(f1 - f0) < 1e-14:
                break
            x2 = x1 - f1 * (x1 - x0) / (f1 - f0)
            if not lo - 0.5 <= x2 <= hi + 0.5:
                break
            x0, f0, x1 = x1, f1, x2
            f1 = fn(x1)  # type: ignore[operator]
            if abs(f1) < 1e-10:
                return x1
    flo, fhi = fn(lo), fn(hi)  # type: ignore[operator]
    if flo * fhi > 0:
        raise PlanningError("no solution in bracket")
    for _ in range(80):
        mid = 0.5 * (lo + hi)
        fm = fn(mid)  # type: ignore[operator]
        if fm * flo <= 0:
            if mid == hi:
                break       # a fixed point (lo and hi adjacent): the rest of the 80 change nothing
            hi = mid
        else:
            if mid == lo:
                break       # likewise (fm is flo: the same f at the same point)
            lo, flo = mid, fm
    return 0.5 * (lo + hi)


def _scan_root(f: object, lo: float, hi: float, guess: float | None, n: int = 64) -> float:
    """The root of ``f`` on [lo, hi] nearest ``guess`` (the middle if None), by a grid scan
    for sign changes and bisection."""
    fn = f  # type: ignore[assignment]
    xs = np.linspace(lo, hi, n)
    fs = [fn(x) for x in xs]  # type: ignore[operator]
    roots = [_root(fn, xs[i], xs[i + 1]) for i in range(n - 1) if fs[i] * fs[i + 1] <= 0]
    if not roots:
        raise PlanningError("no pose: the pin cannot reach its crank circle here")
    ref = 0.5 * (lo + hi) if guess is None else guess
    return min(roots, key=lambda r: abs(r - ref))


def face_point(profile: PalmProfile, sigma_m: float) -> np.ndarray:
    """The working-face point at arc length ``sigma_m`` from the arc's start (arc, then tail),
    palm frame."""
    rho = profile.arc_radius_m
    arc_len = rho * (profile.arc_to_rad - profile.arc_from_rad)
    if sigma_m <= arc_len:
        return arc_point(profile, profile.arc_from_rad + sigma_m / rho)
    return arc_point(profile, profile.arc_to_rad) + (sigma_m - arc_len) * tail_direction(profile)


def face_sigma(profile: PalmProfile, p_local: np.ndarray) -> float:
    """Arc length of the face point nearest palm-frame point ``p_local`` (arc part only when
    its angle lies on the arc, else on the tail)."""
    rho = profile.arc_radius_m
    ang = profile.arc_from_rad + (math.atan2(p_local[1], p_local[0]) - profile.arc_from_rad) % (
        2 * math.pi)
    if ang <= profile.arc_to_rad:
        return rho * (ang - profile.arc_from_rad)
    u = float((p_local - arc_point(profile, profile.arc_to_rad)) @ tail_direction(profile))
    return rho * (profile.arc_to_rad - profile.arc_from_rad) + max(0.0, u)


def _touch(f: object, a_prev: float, span: float = 0.5, n: int = 41) -> float:
    """The crank angle near ``a_prev`` where the gap ``f`` is smallest but not negative: the
    palm keeps touching the corner if it can, never pushes into the object, and where it
    cannot reach, comes as close as it can (the object then settles onto it)."""
    fn = f  # type: ignore[assignment]
    xs = np.linspace(a_prev - span, a_prev + span, n)
    fs = np.array([fn(x) for x in xs])  # type: ignore[operator]
    cands = []
    for i in range(n - 1):
        if fs[i] * fs[i + 1] <= 0:
            cands.append(_root(fn, xs[i], xs[i + 1]))
    if cands:
        return min(cands, key=lambda a: abs(a - a_prev))
    return float(xs[int(np.argmin(np.abs(fs)))])


# tilt_pose / rolling_pose results by their exact inputs and what they depend on (the robot,
# the object's outline on its supports): a campaign's trials differ in mass and friction, not
# in these poses, and each solves the same ~200 of them (root finding: most of a plan's time)
_POSE_MEMO: dict[tuple[object, ...], tuple[np.ndarray, float]] = {}
_POSE_MEMO_MAX = 50_000


def _pose_key(planner: PickPlanner, kind: str, *args: object) -> tuple[object, ...]:
    g = planner.geom
    return (kind, planner.kin.robot, g._corners_f, g.alpha, g.gap, g.pivot,
            *(None if a is None else tuple(float(x) for x in np.ravel(a))
              if isinstance(a, (np.ndarray, list, tuple)) else float(a)  # type: ignore[arg-type]
              for a in args))


def _memo_get(key: tuple[object, ...]) -> tuple[np.ndarray, float] | None:
    hit = _POSE_MEMO.get(key)
    return None if hit is None else (hit[0].copy(), hit[1])


def _memo_put(key: tuple[object, ...], q: np.ndarray, x: float) -> None:
    if len(_POSE_MEMO) >= _POSE_MEMO_MAX:
        _POSE_MEMO.clear()
    _POSE_MEMO[key] = (q.copy(), x)


class PickPlanner:
    """Plans the pick's joint paths for one robot, object and support angle."""

    def __init__(self, kin: Kinematics, geom: SceneGeometry, *, clearance_m: float = 0.003,
                 n: int = 120) -> None:
        self.kin = kin
        self.geom = geom
        self.clear = clearance_m
        self.corner_press = np.zeros(0)
        self.n = n
        self.palm = kin.robot.palm
        self.rho = self.palm.arc_radius_m
        self.pin = kin.pin
        self._outline = outline(self.palm)

    # --- single poses ---------------------------------------------------------------------
    def _q_from(self, j: np.ndarray, phi: float, q_ref: np.ndarray | None) -> np.ndarray:
        a1 = math.atan2(j[1] - self.kin.o[1], j[0] - self.kin.o[0])
        q = self.kin.motor_angles(a1, phi - self.kin.mount)
        return self.kin.unwrap_near(q, np.zeros(2) if q_ref is None else q_ref)

    def tilt_pose(self, theta: float, delta: float, q_ref: np.ndarray | None = None,
                  c_guess: float | None = None) -> tuple[np.ndarray, float]:
        """Motor angles with the arc tangent to the side at C(theta, delta); returns (q, c)
        where c is the arc's normal angle (palm frame) at the contact."""
        key = _pose_key(self, "tilt", theta, delta, q_ref, c_guess)
        hit = _memo_get(key)
        if hit is not None:
            return hit
        c_pt = self.geom.contact_c(theta, delta)
        _, _, nf = self.geom.side_frame(theta)
        nw = math.atan2(-nf[1], -nf[0])           # palm outward normal at C, world
        pc = c_pt + self.rho * nf

        def resid(c: float) -> float:
            j = pc + rot(nw - c) @ self.pin
            return float(np.hypot(*(j - self.kin.o))) - self.kin.l1

        c = _scan_root(resid, self.palm.arc_from_rad, self.palm.arc_to_rad, c_guess)
        phi = nw - c
        q = self._q_from(pc + rot(phi) @ self.pin, phi, q_ref)
        _memo_put(key, q, c)
        return q, c

    def rolling_pose(self, c: float, delta: float, theta_guess: float,
                     q_ref: np.ndarray | None = None) -> tuple[np.ndarray, float]:
        """Motor angles with arc point c (palm-frame normal angle) touching the side at
        distance ``delta`` from D, tangent; solves theta. Returns (q, theta)."""
        key = _pose_key(self, "roll", c, delta, theta_guess, q_ref)
        hit = _memo_get(key)
        if hit is not None:
            return hit
        p_local = arc_point(self.palm, c)
        arm = self.pin - p_local                   # C to the pin, palm frame
        side = self.geom.side_frame_f
        (ox, oz), l1 = self.kin.o, self.kin.l1
        atan2, hypot = math.atan2, np.hypot

        def resid(th: float) -> float:
            # the pin's distance from O minus the crank: contact_c and side_frame's numbers
            # from one side_frame_f (the same sums, element by element)
            dx, dz, tx, tz, nx, nz = side(th)
            r = rot(atan2(-nz, -nx) - c) @ arm
            return float(hypot(dx + delta * tx + r[0] - ox, dz + delta * tz + r[1] - oz)) - l1

        th = _scan_root(resid, -0.3, 1.5, theta_guess, 48)
        _, _, nf = self.geom.side_frame(th)
        phi = math.atan2(-nf[1], -nf[0]) - c
        j = self.geom.contact_c(th, delta) + rot(phi) @ (self.pin - p_local)
        q = self._q_from(j, phi, q_ref)
        _memo_put(key, q, th)
        return q, th

    def tilt_rolling(self, delta0: float, q_ref: np.ndarray | None = None,
                     theta_end: float | None = None) -> JointPath:
        """The tilt as the object rolls on the arc without slipping: the contact runs from
        where the arc touches the upright object ``delta0`` up its side (X for the object the
        robot was laid out for; on another object the linkage puts the contact elsewhere on
        the arc) to the arc point that meets corner D (delta = 0), or, given ``theta_end``,
        until the object's tilt reaches it (a tall object touched high up its side); the
        linkage decides theta at each step. Starting from X regardless put the first pose at
        a tilt the object at rest does not have (-14 deg for the beverage container on the
        default robot).

        Raises:
            PlanningError: the pin leaves its crank circle, the tilt is not monotonic, or the
                arc runs out before ``theta_end``.
        """
        p = self.palm
        _, c_start = self.tilt_pose(0.0, delta0, q_ref, p.x_normal_rad)
        c_end = c_start + delta0 / self.rho
        if theta_end is not None:
            c_end = self._roll_to_theta(c_start, min(c_end, p.arc_to_rad), delta0,
                                        theta_end, q_ref)
        elif c_end > p.arc_to_rad:
            raise PlanningError("delta0 rolls past the end of the arc")
        sig = np.linspace(0.0, 1.0, self.n)
        qs, ths = [], []
        th, q_prev = 0.0, q_ref
        for s in sig:
            c = c_start + s * (c_end - c_start)
            q, th = self.rolling_pose(c, delta0 - self.rho * (c - c_start), th, q_prev)
            qs.append(q)
            ths.append(th)
            q_prev = q
        arr = np.array(ths)
        if np.any(np.diff(arr) < -1e-4):
            raise PlanningError("the rolling tilt is not monotonic in theta")
        return JointPath("tilt", sig, np.array(qs), arr)

    def _roll_to_theta(self, c_start: float, c_max: float, delta0: float, theta_end: float,
                       q_ref: np.ndarray | None) -> float:
        """The arc angle at which the rolling tilt from ``c_start`` reaches ``theta_end``."""
        cs = np.linspace(c_start, c_max, 61)
        th, q_prev, c_prev, th_prev = 0.0, q_ref, c_start, 0.0
        for c in cs[1:]:
            try:
                q_prev, th = self.rolling_pose(c, delta0 - self.rho * (c - c_start), th, q_prev)
            except PlanningError:
                break
            if th >= theta_end:
                lo, hi, t_lo = c_prev, float(c), th_prev
                for _ in range(30):
                    mid = 0.5 * (lo + hi)
                    _, t_mid = self.rolling_pose(mid, delta0 - self.rho * (mid - c_start),
                                                 t_lo, None)
                    lo, hi, t_lo = (mid, hi, t_mid) if t_mid < theta_end else (lo, mid, t_lo)
                return 0.5 * (lo + hi)
            c_prev, th_prev = float(c), th
        raise PlanningError(f"the rolling tilt from {1000 * delta0:.0f} mm up the side reaches "
                            f"{math.degrees(th):.1f} deg, not {math.degrees(theta_end):.1f}")

    def contact_on_path(self, tilt: JointPath, theta: float) -> tuple[np.ndarray, float, float]:
        """(q, delta, arc normal angle) of the tilt path's pose where its planned tilt is
        ``theta`` (interpolated along sigma)."""
        s = float(np.interp(theta, tilt.theta_rad, tilt.sigma))
        q = tilt.at(s)
        pose = self.kin.fk(q)
        d_w, t_w, nf = self.geom.side_frame(theta)
        c = math.atan2(-nf[1], -nf[0]) - pose.phi_rad
        c = self.palm.arc_from_rad + (c - self.palm.arc_from_rad) % (2 * math.pi)
        delta = float((pose.point(arc_point(self.palm, c)) - d_w) @ t_w)
        return q, delta, c

    def slide_to_corner(self, q_start: np.ndarray, theta0: float, theta1: float,
                        delta_start: float, c_start: float | None = None, n: int = 40
                        ) -> tuple[JointPath, np.ndarray]:
        """From a tilt that ended with the contact ``delta_start`` up the side at ``theta0``:
        the palm slides down the side to corner D, tangent to it, while the tilt goes to
        ``theta1`` (the pin's circle fixes the arc point at each step, starting nearest arc
        normal angle ``c_start``, the tilt's last contact). Returns the path and,
        per sample, the sign of crank motion that presses the arc into the side.

        Raises:
            PlanningError: no tangent pose on the way.
        """
        sig = np.linspace(0.0, 1.0, n)
        qs, ths, press = [], [], []
        q_prev, c_prev = q_start, c_start
        for s in sig:
            th = theta0 + s * (theta1 - theta0)
            try:
                q, c = self.tilt_pose(th, delta_start * (1.0 - s), q_prev, c_prev)
            except PlanningError:
                raise PlanningError(f"the slide to D has no pose {1000 * delta_start * s:.0f} mm "
                                    "down the side") from None
            a1 = self.kin.crank_angles(q)[0]
            n_w = rot(self.kin.fk(q).phi_rad) @ np.array([math.cos(c), math.sin(c)])
            perp = np.array([-math.sin(a1), math.cos(a1)]) * self.kin._d[0]
            press.append(1.0 if float(perp @ n_w) >= 0.0 else -1.0)
            qs.append(q)
            ths.append(th)
            q_prev, c_prev = q, c
        return JointPath("tuck-slide", sig, np.array(qs), np.array(ths)), np.array(press)

    def approach(self, delta0: float, standoff_m: float, overtravel_m: float,
                 q_ref: np.ndarray | None = None) -> JointPath:
        """Slam approach: the contact point moves along the side's normal from ``standoff_m``
        outside the object to ``overtravel_m`` inside it (contact stops it before)."""
        q0, c = self.tilt_pose(0.0, delta0, q_ref, self.palm.x_normal_rad)
        pose0 = self.kin.fk(q0)
        p_local = arc_point(self.palm, c)
        _, _, nf = self.geom.side_frame(0.0)
        c_world = pose0.point(p_local)
        sig = np.linspace(0.0, 1.0, 40)
        qs = []
        for s in sig:
            off = standoff_m + s * (-overtravel_m - standoff_m)
            q = self.kin.ik_point(p_local, c_world + off * nf, pose0.phi_rad)
            qs.append(self.kin.unwrap_near(q, q0))
        return JointPath("approach", sig, np.array(qs), np.zeros(len(sig)))

    def corner_tuck(self, q_start: np.ndarray, theta0: float, theta1: float, turn_rad: float,
                    n: int = 120, bump_rad: float = 0.0) -> tuple[JointPath, np.ndarray]:
        """Turn the palm by ``-turn_rad`` (outwards) keeping its working face on corner D, while
        the object's tilt goes from ``theta0`` to ``theta1`` (plus ``bump_rad * sin(pi s)``,
        s in [0, 1] along the turn; negative: lower mid-turn, where the tail swings through
        vertical under D): D slides along the face (arc, then tail). Returns the path and D's face arc length at each sample; ``self.corner_press``
        keeps, per sample, the sign of crank motor motion that presses the face into D.

        Raises:
            PlanningError: the pin's circle does not allow the contact somewhere on the turn
                (names how far the turn got).
        """
        palm = self.palm
        s_max = self.rho * (palm.arc_to_rad - palm.arc_from_rad) + palm.tail_length_m
        pose0 = self.kin.fk(q_start)
        sig_prev = face_sigma(palm, pose0.local(self.geom.corner_d(theta0)))
        qs, ths, sigs, press = [], [], [], []
        q_prev = q_start
        lam = np.linspace(0.0, 1.0, n)
        for s in lam:
            phi = pose0.phi_rad - s * turn_rad
            th = theta0 + s * (theta1 - theta0) + bump_rad * math.sin(math.pi * s)
            d = self.geom.corner_d(th)
            r = rot(phi)

            def resid(sig: float, d: np.ndarray = d, r: np.ndarray = r) -> float:
                j = d + r @ (self.pin - face_point(palm, sig))
                return float(np.hypot(*(j - self.kin.o))) - self.kin.l1

            xs = np.linspace(max(0.0, sig_prev - 0.06), min(s_max, sig_prev + 0.06), 49)
            fs = [resid(x) for x in xs]
            roots = [_root(resid, xs[i], xs[i + 1]) for i in range(len(xs) - 1)
                     if fs[i] * fs[i + 1] <= 0]
            if not roots:
                raise PlanningError(
                    f"the face leaves corner D {math.degrees(s * turn_rad):.0f} deg into the "
                    f"{math.degrees(turn_rad):.0f} deg tuck (the pin's circle is "
                    f"{1000 * min(abs(v) for v in fs):.1f} mm away)")
            sig = min(roots, key=lambda x: abs(x - sig_prev))
            j = d + r @ (self.pin - face_point(palm, sig))
            a1 = math.atan2(j[1] - self.kin.o[1], j[0] - self.kin.o[0])
            q = self.kin.unwrap_near(self.kin.motor_angles(a1, phi - self.kin.mount), q_prev)
            qs.append(q)
            ths.append(th)
            sigs.append(sig)
            # which way the crank presses the face into D here (+1/-1 in crank motor angle)
            on_tail = sig > self.rho * (palm.arc_to_rad - palm.arc_from_rad)
            n_face = arc_point(palm, palm.arc_to_rad if on_tail else
                               palm.arc_from_rad + sig / self.rho)     # outward normal * rho
            n_w = r @ (n_face / self.rho)
            perp = np.array([-math.sin(a1), math.cos(a1)]) * self.kin._d[0]
            press.append(1.0 if float(perp @ n_w) >= 0.0 else -1.0)
            q_prev, sig_prev = q, sig
        self.corner_press = np.array(press)
        return JointPath("tuck-corner", lam, np.array(qs), np.array(ths)), np.array(sigs)

    def waypoints(self, q_start: np.ndarray, points: tuple[tuple[float, float], ...],
                  n: int = 160) -> JointPath:
        """Straight lines in joint space from ``q_start`` through ``points`` (crank, palm),
        sigma proportional to the joint-space length (the largest motor's travel)."""
        qs = np.vstack([np.asarray(q_start, dtype=float)[None, :], np.array(points, dtype=float)])
        seg = np.abs(np.diff(qs, axis=0)).max(axis=1)
        cum = np.r_[0.0, np.cumsum(seg)]
        if cum[-1] <= 0.0:
            raise PlanningError("the tuck's waypoints do not move")
        sig = np.linspace(0.0, 1.0, n)
        s_len = cum / cum[-1]
        q = np.c_[np.interp(sig, s_len, qs[:, 0]), np.interp(sig, s_len, qs[:, 1])]
        return JointPath("tuck-waypoints", sig, q, np.zeros(n))

    def tip_on_table(self, q_start: np.ndarray, turn_rad: float, tip_z_m: float) -> JointPath:
        """Turn the palm by ``-turn_rad`` (outwards) with its distal tip kept ``tip_z_m`` above
        the table: the crank angle at each step puts the tip at that height (the tip slides
        along the table towards the wall, under the object)."""
        tip = tip_point(self.palm)
        pose0 = self.kin.fk(q_start)
        a_prev = self.kin.crank_angles(q_start)[0]
        lam = np.linspace(0.0, 1.0, self.n)
        qs = []
        q_prev = q_start
        for s in lam:
            phi = pose0.phi_rad - s * turn_rad

            def resid(a1: float, phi: float = phi) -> float:
                j = self.kin.o + self.kin.l1 * np.array([math.cos(a1), math.sin(a1)])
                return float((j + rot(phi) @ (tip - self.pin))[1]) - tip_z_m

            a1 = _touch(resid, a_prev, 0.4, 41)
            q = self.kin.unwrap_near(self.kin.motor_angles(a1, phi - self.kin.mount), q_prev)
            qs.append(q)
            a_prev, q_prev = a1, q
        return JointPath("tuck-tip", lam, np.array(qs), np.zeros(self.n))

    def lift(self, q_start: np.ndarray, lift_m: float, level_rad: float,
             theta_start: float) -> JointPath:
        """Raise the pin by ``lift_m`` along its circle, turning the palm by ``-level_rad``."""
        j0 = self.kin.pin_world(q_start)
        a0 = math.atan2(j0[1] - self.kin.o[1], j0[0] - self.kin.o[0])
        zt = j0[1] + lift_m
        # a short crank cannot raise the pin the whole way: raise it as far as it goes
        sz = max(-0.98, min(0.98, (zt - self.kin.o[1]) / self.kin.l1))
        cands = [math.asin(sz), math.pi - math.asin(sz)]
        a1 = min(cands, key=lambda a: abs(math.remainder(a - a0, 2 * math.pi)))
        a1 = a0 + math.remainder(a1 - a0, 2 * math.pi)
        pose = self.kin.fk(q_start)
        qt = self.kin.unwrap_near(
            self.kin.motor_angles(a1, pose.phi_rad - level_rad - self.kin.mount), q_start)
        sig = np.linspace(0.0, 1.0, self.n)
        # raise first (first 40 %), level the palm while finishing the raise
        w1 = np.clip(sig / 0.6, 0.0, 1.0)
        w2 = np.clip((sig - 0.3) / 0.7, 0.0, 1.0)
        qs = np.c_[q_start[0] + w1 * (qt[0] - q_start[0]), q_start[1] + w2 * (qt[1] - q_start[1])]
        return JointPath("lift", sig, qs, np.full(len(sig), theta_start))

    # --- checks ---------------------------------------------------------------------------
    def check(self, path: JointPath, skip_object: bool = False) -> list[str]:
        """Problems along a path (empty when it is clean)."""
        problems: list[str] = []
        for i in range(0, len(path.sigma), max(1, len(path.sigma) // 40)):
            q = path.q[i]
            where = f"{path.name} sigma={path.sigma[i]:.2f}"
            if not self.kin.within_limits(q):
                problems.append(f"{where}: joint limits {np.round(q, 3).tolist()}")
            if self.kin.parallelogram_angle(q) < self.kin.robot.min_parallelogram_rad:
                problems.append(f"{where}: parallelogram near singular "
                                f"({math.degrees(self.kin.parallelogram_angle(q)):.1f} deg)")
            pose = self.kin.fk(q)
            pts = pose.points(self._outline)
            if pts[:, 1].min() < self.clear:
                problems.append(f"{where}: palm {1000 * pts[:, 1].min():.1f} mm from the table")
            wall = pts @ self.geom.wall_normal
            if wall.min() < self.clear:
                problems.append(f"{where}: palm {1000 * wall.min():.1f} mm from the wall")
            if not skip_object:
                depth = self.penetration_m(pose, float(path.theta_rad[i]))
                if depth > 0.002:
                    problems.append(f"{where}: palm {1000 * depth:.1f} mm into the object")
        return problems

    def penetration_m(self, pose: PalmPose, theta: float) -> float:
        """Deepest palm outline point inside the object polygon (0 if none)."""
        poly = self.geom.polygon(theta)
        pts = pose.points(self._outline)
        worst = 0.0
        edges = np.roll(poly, -1, axis=0) - poly
        normals = np.c_[edges[:, 1], -edges[:, 0]] / np.hypot(edges[:, 0], edges[:, 1])[:, None]
        # every outline point against every edge at once: (point - vertex) . normal, the
        # einsum's two products summed in order
        d = ((pts[:, 0, None] - poly[None, :, 0]) * normals[None, :, 0]
             + (pts[:, 1, None] - poly[None, :, 1]) * normals[None, :, 1])
        inside = (d < 0).all(axis=1)
        if inside.any():
            worst = max(worst, float(-d[inside].max(axis=1).min()))
        return worst
