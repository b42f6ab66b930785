"""The "scoop" variant of the tuck's end and of the lift (opt-in, ``PickParams``).

Owns two small planning steps used only when asked for:

- ``flush_index``: where along a corner-following tuck the palm's tail lies along the object's
  bottom face (tail direction parallel to D -> A); ``PickParams.corner_stop_flush`` ends the
  tuck there instead of at the full planned turn.
- ``flush_slide``: after a flush stop, the object tilted to another angle in the corner with
  the tail kept flush along its bottom face (the crank angle at each step puts the pin on its
  circle; the tail slides along the face): a tuck that swings the tail through vertical at a
  low tilt (clear of the table) can end at the tilt the lift needs.
- ``turn_lift``: a lift in joint space: the crank turns by ``crank_rad`` (its pin moving along
  its circle, away from the wall on a robot built for it) while the palm turns by ``turn_rad``
  (negative: clockwise in the scene plane, the tail's tip up, so the object slides towards the
  arc instead of off the tip).

Neither changes the default pick (``PickParams.corner_stop_flush = False``,
``PickParams.lift_style = "pin"``).

The robot's own tuning of the pick lives in :mod:`tiltd.control.tuning`.
"""

from __future__ import annotations

import math

import numpy as np

from tiltd.control.geometry import SceneGeometry
from tiltd.control.plan import JointPath, _scan_root
from tiltd.errors import PlanningError
from tiltd.model.kinematics import Kinematics, rot, tail_direction


def flush_index(kin: Kinematics, geom: SceneGeometry, path: JointPath) -> tuple[int, float]:
    """(sample index, angle error rad) where the tail is most nearly parallel to the object's
    bottom face along ``path`` (its planned theta per sample)."""
    errs = []
    for q, th in zip(path.q, path.theta_rad, strict=True):
        td = rot(kin.fk(q).phi_rad) @ tail_direction(kin.robot.palm)
        bd = geom.bottom_dir(float(th))
        errs.append(math.atan2(td[0] * bd[1] - td[1] * bd[0], float(td @ bd)))
    k = int(np.argmin(np.abs(errs)))
    return k, float(errs[k])


def cut(path: JointPath, k: int) -> JointPath:
    """The first ``k + 1`` samples of ``path``, its sigma rescaled to [0, 1]."""
    k = max(1, k)
    return JointPath(path.name, path.sigma[:k + 1] / path.sigma[k], path.q[:k + 1].copy(),
                     path.theta_rad[:k + 1].copy())


def flush_slide(kin: Kinematics, geom: SceneGeometry, q_start: np.ndarray, theta0: float,
                theta1: float, n: int = 40) -> JointPath:
    """From a flush pose ``q_start`` (tail along the bottom of the object at ``theta0``), the
    object in the corner turned to ``theta1`` with the tail kept flush under it.

    Raises:
        PlanningError: the pin's circle does not allow a flush pose on the way.
    """
    pose0 = kin.fk(q_start)
    d0, b0 = geom.corner_d(theta0), geom.bottom_dir(theta0)
    # the palm's pose relative to the bottom edge's frame (D, D->A) stays; only the slide
    # along the edge is free
    rel_phi = pose0.phi_rad - math.atan2(b0[1], b0[0])
    p_local = rot(-math.atan2(b0[1], b0[0])) @ (kin.pin_world(q_start) - d0)
    qs, ths = [], []
    q_prev, u_prev = q_start, 0.0
    for s in np.linspace(0.0, 1.0, n):
        th = theta0 + s * (theta1 - theta0)
        d, b = geom.corner_d(th), geom.bottom_dir(th)
        ang = math.atan2(b[1], b[0])

        def resid(u: float, d: np.ndarray = d, ang: float = ang) -> float:
            j = d + rot(ang) @ (p_local + np.array([u, 0.0]))
            return float(np.hypot(*(j - kin.o))) - kin.l1

        try:
            u = _scan_root(resid, u_prev - 0.05, u_prev + 0.05, u_prev, n=41)
        except PlanningError:
            raise PlanningError(f"no flush pose at theta {math.degrees(th):.1f} deg") from None
        j = d + rot(ang) @ (p_local + np.array([u, 0.0]))
        a1 = math.atan2(j[1] - kin.o[1], j[0] - kin.o[0])
        q = kin.unwrap_near(kin.motor_angles(a1, ang + rel_phi - kin.mount), q_prev)
        qs.append(q)
        ths.append(th)
        q_prev, u_prev = q, u
    return JointPath("tuck-flush", np.linspace(0.0, 1.0, n), np.array(qs), np.array(ths))


def join(a: JointPath, b: JointPath, share: float) -> JointPath:
    """``a`` then ``b`` (whose first sample repeats a's last), ``b`` taking ``share`` of sigma."""
    sig = np.r_[a.sigma * (1.0 - share), (1.0 - share) + b.sigma[1:] * share]
    return JointPath(a.name, sig, np.vstack([a.q, b.q[1:]]), np.r_[a.theta_rad, b.theta_rad[1:]])


def turn_lift(kin: Kinematics, q_start: np.ndarray, crank_rad: float, turn_rad: float,
              n: int = 120) -> JointPath:
    """Crank world angle += ``crank_rad``, palm orientation += ``turn_rad``, linearly in joint
    space from ``q_start``."""
    a0 = kin.crank_angles(q_start)[0]
    phi0 = kin.fk(q_start).phi_rad
    q1 = kin.unwrap_near(kin.motor_angles(a0 + crank_rad, phi0 + turn_rad - kin.mount), q_start)
    sig = np.linspace(0.0, 1.0, n)
    qs = q_start[None, :] + sig[:, None] * (q1 - q_start)[None, :]
    return JointPath("lift-turn", sig, qs, np.zeros(n))
