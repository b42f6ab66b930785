"""The press from the physics: the motor torque that holds an object in the tilt, and the
pick's press scaled to it.

:func:`hold_torque_nm` follows the planned rolling tilt: at each sample the least palm normal
force at C that holds the object against gravity on its supports
(:func:`tiltd.mechanics.force_closure.holding_force`, the paper's contact model with the
object's frictions), mapped to motor torques through the linkage's Jacobian; it returns the
largest (for a tilt about B, the wedge, with A carrying nothing). :func:`scaled_press` raises the tilt's and the corner tuck's press torques so that the
tilt presses at least ``press_margin`` times that torque (a per-robot tunable: the robot's own
press is kept where it is larger, so the objects it was laid out for are pressed as before).
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np

from tiltd.control.geometry import ObjectLike, SceneGeometry
from tiltd.control.phases import PickParams
from tiltd.control.plan import JointPath
from tiltd.model.kinematics import Kinematics


def hold_torque_nm(kin: Kinematics, geom: SceneGeometry, tilt: JointPath, obj: ObjectLike,
                   delta0_m: float, delta_last_m: float, samples: int = 12) -> float:
    """The largest motor torque holding ``obj`` against gravity along the planned ``tilt``
    (contact from ``delta0_m`` up the side to ``delta_last_m``); NaN when no sample has an
    equilibrium (or the object is not a catalogue profile)."""
    return hold_worst(kin, geom, tilt, obj, delta0_m, delta_last_m, samples)[0]


def hold_worst(kin: Kinematics, geom: SceneGeometry, tilt: JointPath, obj: ObjectLike,
               delta0_m: float, delta_last_m: float, samples: int = 12
               ) -> tuple[float, float, float]:
    """:func:`hold_torque_nm` with where it is largest: (motor torque, the palm's normal
    force at C there, the tilt there); NaNs when no sample has an equilibrium."""
    from tiltd.mechanics.force_closure import Friction, holding_force
    from tiltd.mechanics.geometry import contact_geometry
    from tiltd.model.objects import ObjectProfile
    if not isinstance(obj, ObjectProfile):
        return math.nan, math.nan, math.nan
    fr = Friction(obj.mu_support, obj.mu_support, obj.mu_palm)
    # the wedge model (pivot B): A off the table, the squeeze between B and C carries it
    unloaded = ("A",) if geom.pivot == "B" else ()
    worst, found, at_n, at_theta = 0.0, False, math.nan, math.nan
    for k in range(0, len(tilt.sigma), max(1, len(tilt.sigma) // samples)):
        th = float(tilt.theta_rad[k])
        de = delta0_m - float(tilt.sigma[k]) * (delta0_m - delta_last_m)
        f_n = holding_force(contact_geometry(obj, geom.alpha, th, de), fr, obj.mass_kg,
                            unloaded)
        if not math.isfinite(f_n):
            continue
        found = True
        _, _, n_out = geom.side_frame(th)
        q = tilt.q[k]
        tau = kin.torques_from_wrench(q, kin.fk(q).local(geom.contact_c(th, de)),
                                      -f_n * n_out)
        t = float(np.abs(tau).max())
        if t >= worst:
            worst, at_n, at_theta = t, float(f_n), th
    return (worst, at_n, at_theta) if found else (math.nan, math.nan, math.nan)


def scaled_press(p: PickParams, hold_nm: float) -> PickParams:
    """``p`` with the tilt's and the corner tuck's press raised by the same factor so the
    tilt presses at least ``p.press_margin * hold_nm`` (capped at the torque limit); ``p``
    itself when the robot's press is already that large, or without a margin."""
    if p.press_margin <= 0.0 or not math.isfinite(hold_nm) or p.press_tau_nm <= 0.0:
        return p
    want = p.press_margin * hold_nm
    if want <= p.press_tau_nm:
        return p
    f = min(want, p.torque_limit_nm) / p.press_tau_nm
    return replace(p, press_tau_nm=p.press_tau_nm * f,
                   corner_press_tau_nm=min(p.torque_limit_nm, p.corner_press_tau_nm * f))
