"""Encoder-only estimate of the object's tilt (theta, delta), and the model-free stall detector.

From the motor angles, forward kinematics gives the palm pose; with the object's size known and
its corners on the two supports, the palm's arc is tangent to the object's palm-side edge at C.
That fixes theta (one equation: the distance from the arc centre to the side line equals the arc
radius) and then delta (where the tangent point falls along the side, from corner D). No ground
truth, no force sensor: only q. Pure functions plus a small stateful stall detector whose state
is plain data (it is part of the controller state).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from tiltd.control.geometry import SceneGeometry
from tiltd.kinematics import Kinematics


def _gap(geom: SceneGeometry, pc: np.ndarray, rho: float, theta: float) -> tuple[float, float]:
    d, t, n = geom.side_frame(theta)
    v = pc - d
    return float(v @ n) - rho, float(v @ t)


def estimate_tilt(kin: Kinematics, geom: SceneGeometry, q: np.ndarray | tuple[float, float],
                  theta_guess_rad: float = 0.0, iterations: int = 8) -> tuple[float, float, bool]:
    """(theta, delta, valid) for motor angles ``q``.

    ``valid`` is false when no tilt in [-0.3, 1.6] rad makes the side tangent to the palm's arc
    within the arc's extent (the palm is not where a tilted object could touch it).
    """
    pose = kin.fk(q)
    pc = np.array([pose.x_m, pose.z_m])
    rho = kin.robot.palm.arc_radius_m
    th = float(theta_guess_rad)
    ok = False
    # Newton with a numerical derivative, from the last estimate (2-4 steps per tick).
    for _ in range(iterations):
        g, _ = _gap(geom, pc, rho, th)
        h = 1e-5
        g2, _ = _gap(geom, pc, rho, th + h)
        dg = (g2 - g) / h
        if abs(dg) < 1e-9:
            break
        step = -g / dg
        step = max(-0.2, min(0.2, step))
        th += step
        if abs(step) < 1e-7:
            ok = True
            break
    if not ok or not -0.3 <= th <= 1.6:
        # bisection fallback on a bracket
        lo, hi = -0.3, 1.6
        glo, _ = _gap(geom, pc, rho, lo)
        ghi, _ = _gap(geom, pc, rho, hi)
        if glo * ghi > 0:
            return float(theta_guess_rad), 0.0, False
        for _ in range(50):
            mid = 0.5 * (lo + hi)
            gm, _ = _gap(geom, pc, rho, mid)
            if gm * glo <= 0:
                hi = mid
            else:
                lo, glo = mid, gm
        th = 0.5 * (lo + hi)
    _, delta = _gap(geom, pc, rho, th)
    # the tangent point must lie on the arc (palm frame normal angle of the contact)
    _, _, n = geom.side_frame(th)
    normal_world = math.atan2(-n[1], -n[0])
    c_local = normal_world - pose.phi_rad
    p = kin.robot.palm
    c_local = p.arc_from_rad + (c_local - p.arc_from_rad) % (2 * math.pi)
    valid = c_local <= p.arc_to_rad + 0.05
    return th, float(delta), bool(valid)


@dataclass(frozen=True, slots=True)
class StallState:
    """Running state of the stall detector (plain data, part of the controller state)."""

    t_last_progress_ns: int = 0
    q_ref_rad: float = 0.0
    armed: bool = False

    def to_dict(self) -> dict[str, object]:
        return {"t_last_progress_ns": self.t_last_progress_ns, "q_ref_rad": self.q_ref_rad,
                "armed": self.armed}

    @classmethod
    def from_dict(cls, d: dict[str, object]) -> StallState:
        return cls(int(d["t_last_progress_ns"]), float(d["q_ref_rad"]),  # type: ignore[arg-type]
                   bool(d["armed"]))


def stall_update(state: StallState, t_ns: int, q_rad: float, progress_rad: float,
                 window_ns: int) -> tuple[StallState, bool]:
    """Model-free stall detector on one motor: true once the motor has not advanced by
    ``progress_rad`` (either way) for ``window_ns`` while armed."""
    if not state.armed:
        return StallState(t_ns, q_rad, True), False
    if abs(q_rad - state.q_ref_rad) >= progress_rad:
        return StallState(t_ns, q_rad, True), False
    return state, (t_ns - state.t_last_progress_ns) >= window_ns
