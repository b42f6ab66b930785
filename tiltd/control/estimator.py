"""Encoder-only estimate of the object's tilt (theta, delta).

From the motor angles, forward kinematics gives the palm pose; with the object's size known and
its corners on the two supports, the palm's arc is tangent to the object's palm-side edge at C.
That fixes theta (one equation: the distance from the arc centre to the side line equals the arc
radius) and then delta (where the tangent point falls along the side, from corner D). No ground
truth, no force sensor: only q. Pure functions plus a small stateful stall detector whose state
is plain data (it is part of the controller state).
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

from tiltd.control.geometry import SceneGeometry
from tiltd.model.kinematics import Kinematics


def _gap(geom: SceneGeometry, pc: np.ndarray, rho: float, theta: float) -> tuple[float, float]:
    d, t, n = geom.side_frame(theta)
    v = pc - d
    return float(v @ n) - rho, float(v @ t)


def estimate_tilt(kin: Kinematics, geom: SceneGeometry, q: np.ndarray | tuple[float, float],
                  theta_guess_rad: float = 0.0, delta0_m: float | None = None,
                  c0_rad: float | None = None, iterations: int = 6
                  ) -> tuple[float, float, bool]:
    """(theta, delta, valid) for motor angles ``q``.

    The side is tangent to the arc at C, so theta = c + phi - pi - gamma where c is the
    contact's normal angle on the arc, phi the palm angle (FK) and gamma the body-frame angle
    of the side's outward normal (0 for a rectangle; for a trapezoid whose top overhangs, such
    as the frustum, -atan(overhang / height): the side is not perpendicular to the bottom). The contact c follows from C lying on
    the object's side with the object's corners on the supports; near the start of tilt that
    condition alone is ill-conditioned (the palm barely moves as theta changes), so the
    estimate also uses rolling without slipping from the slam contact (c0 = X, delta0):
    delta = delta0 - rho (c - c0). Gauss-Newton on c, from the last estimate. ``valid`` is
    false when the residual (slip or a lost contact) exceeds 6 mm or c leaves the arc.

    The tick's form is :func:`tilt_estimator` (made once per kinematics and scene); this
    makes one and calls it.
    """
    return tilt_estimator(kin, geom, iterations)(
        q, theta_guess_rad, 0.0 if delta0_m is None else delta0_m, c0_rad)


TiltEstimate = Callable[[tuple[float, float] | np.ndarray, float, float, float | None],
                        tuple[float, float, bool]]


def tilt_estimator(kin: Kinematics, geom: SceneGeometry, iterations: int = 6) -> TiltEstimate:
    """:func:`estimate_tilt` for one kinematics and scene, as a function
    ``(q, theta_guess_rad, delta0_m, c0_rad) -> (theta, delta, valid)`` (``c0_rad`` None: the
    palm's X): the same operations in the same order, the constants of the kinematics, the
    palm and the geometry read once (the form the tilt's tick calls)."""
    cos, sin, hypot = math.cos, math.sin, math.hypot
    # the palm centre and angle: Kinematics.fk written out (the same operations)
    kd0, kd1 = kin._d
    kz0, kz1 = kin._z
    mount, l1 = kin.mount, kin.l1
    ox, oz = kin._o_f
    px, pz = kin._pin_f
    palm = kin.robot.palm
    rho = palm.arc_radius_m
    x_normal = palm.x_normal_rad
    arc_lo, arc_hi = palm.arc_from_rad - 0.05, palm.arc_to_rad + 0.05
    theta_min = geom.theta_min_rad
    side = geom.side_point_dir_fn()   # plain floats: this runs a dozen times a tick
    gamma = geom.side_normal_angle_body_rad
    pi = math.pi
    h = 1e-6
    rng = range(iterations)

    def estimate(q: tuple[float, float] | np.ndarray, theta_guess_rad: float,
                 d0: float, c0_rad: float | None) -> tuple[float, float, bool]:
        a1 = kd0 * q[0] + kz0
        phi = kd1 * q[1] + kz1 + mount
        cp, sp = cos(phi), sin(phi)
        pcx = float((ox + l1 * cos(a1)) - (cp * px - sp * pz))
        pcz = float((oz + l1 * sin(a1)) - (sp * px + cp * pz))
        c0 = x_normal if c0_rad is None else c0_rad
        # the residual at c (the arc point of normal c + phi minus the side's point at the
        # rolled delta), written out where it is used: a = c + phi, th = a - pi - gamma (the
        # geometry's theta_from_palm_normal), the side at max(th, theta_min), delta = d0 -
        # rho (c - c0); min/max written as comparisons that pick the same operand
        c = theta_guess_rad + pi + gamma - phi                   # palm_normal_at(guess) - phi
        c = c if c > c0 else c0                                  # max(c0, .)
        for _ in rng:
            a = c + phi
            th = a - pi - gamma
            dx, dz, tx, tz = side(theta_min if theta_min > th else th)   # max(th, theta_min)
            delta = d0 - rho * (c - c0)
            r0 = pcx + rho * cos(a) - (dx + delta * tx)
            r1 = pcz + rho * sin(a) - (dz + delta * tz)
            ch = c + h
            a = ch + phi
            th = a - pi - gamma
            dx, dz, tx, tz = side(theta_min if theta_min > th else th)
            delta = d0 - rho * (ch - c0)
            e0 = pcx + rho * cos(a) - (dx + delta * tx)
            e1 = pcz + rho * sin(a) - (dz + delta * tz)
            j0, j1 = (e0 - r0) / h, (e1 - r1) / h
            den = j0 * j0 + j1 * j1
            if den < 1e-12:
                break
            step = -(j0 * r0 + j1 * r1) / den
            lim = step if step < 0.2 else 0.2                    # max(-0.2, min(0.2, step))
            c += lim if lim > -0.2 else -0.2
            if abs(step) < 1e-8:
                break
        a = c + phi
        th_est = a - pi - gamma                                  # theta_from_palm_normal(a)
        th_est = th_est if th_est > theta_min else theta_min     # max(theta_min, .)
        # delta where C really is along the side (slip included), given theta
        dx, dz, tx, tz = side(th_est)
        ca, sa = cos(a), sin(a)
        delta = (pcx + rho * ca - dx) * tx + (pcz + rho * sa - dz) * tz
        # the residual at the final c (its side is the one above: a - pi - gamma is th_est's
        # theta before the clamp)
        dr = d0 - rho * (c - c0)
        err = hypot(pcx + rho * ca - (dx + dr * tx), pcz + rho * sa - (dz + dr * tz))
        valid = err < 0.006 and arc_lo <= c <= arc_hi
        return th_est, float(delta), bool(valid)

    return estimate


def _on_arc(kin: Kinematics, geom: SceneGeometry, phi: float, th: float) -> bool:
    """Whether the tangent point at tilt ``th`` lies on the palm's arc (palm angle ``phi``)."""
    _, _, n = geom.side_frame(th)
    normal_world = math.atan2(-n[1], -n[0])
    p = kin.robot.palm
    c_local = p.arc_from_rad + (normal_world - phi - p.arc_from_rad) % (2 * math.pi)
    return bool(c_local <= p.arc_to_rad + 0.05)
