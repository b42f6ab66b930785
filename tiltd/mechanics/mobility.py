"""Kinematic restraint at the target configuration (the paper's mobility figure).

Owns the first-order (Reuleaux) mobility test of the object at ``delta = 0`` with the palm
approximated by a straight line through C (the object's bottom-right corner), and the
critical palm orientation.

A rotation of the object by ``omega`` about a point ``r`` moves a contact point ``p`` at
``omega * perp(p - r)``; a contact with inward normal ``n`` is not penetrated iff that
velocity has ``. n >= 0``. For a clockwise rotation (``omega < 0``: the object falling back,
"ungrasping") this is ``cross2(r, n_i) >= cross2(p_i, n_i)`` at every contact: three half
planes bounded by the contact normals, whose intersection is the "-" region of the figure.
Ungrasping is possible iff that region has an interior. When the normals positively span the
plane, with the weights ``lam > 0`` that balance the normals turned by -90 deg, the region is
non-empty iff ``sum(lam_i * cross2(p_i, n_i)) < 0``; the sign of that sum (``depth``) changes
exactly when the three normal lines meet in one point: the critical palm orientation.
If the normals do not positively span the plane the object can translate away (possible).

Palm orientation is given by the angle ``phi`` of the palm's normal at C pointing into the
object, from support #1 (x axis), counter-clockwise. A palm tangent to the palm-side edge has
``phi`` = the edge normal's angle; a flat palm under the corner has ``phi = 90 deg``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from tiltd.mechanics.geometry import ContactGeometry, contact_geometry, cross2
from tiltd.model.objects import ObjectProfile


@dataclass(frozen=True, slots=True)
class MobilityResult:
    """First-order mobility at the target for one palm orientation."""

    theta_rad: float
    palm_normal_rad: float
    ungrasp_possible: bool
    depth: float                 # < 0: "-" region has an interior (ungrasp possible)
    critical_palm_normal_rad: float
    restrained_side: int         # +1: restrained for phi above critical, -1: below

    def to_dict(self) -> dict[str, object]:
        return {"theta_deg": float(np.degrees(self.theta_rad)),
                "palm_normal_deg": float(np.degrees(self.palm_normal_rad)),
                "ungrasp_possible": self.ungrasp_possible, "depth": self.depth,
                "critical_palm_normal_deg": float(np.degrees(self.critical_palm_normal_rad)),
                "restrained_side": self.restrained_side}


def _unit(phi: float) -> np.ndarray:
    return np.array([np.cos(phi), np.sin(phi)])


def ungrasp_depth(points: np.ndarray, normals: np.ndarray) -> float:
    """The sign test of the module docstring: < 0 iff clockwise escape is possible, -inf if
    the normals do not positively span the plane (translation escape)."""
    m = np.stack([normals[:, 1], -normals[:, 0]], 1)      # cross2(r, n) = r . m
    # lam in the null space of m^T (2 x 3), scaled to sum 1.
    _, _, vt = np.linalg.svd(m.T)
    lam = vt[-1]
    lam = lam / lam.sum() if abs(lam.sum()) > 1e-12 else lam
    if np.any(lam <= 1e-12):
        return float("-inf")
    c = cross2(points, normals)
    return float(lam @ c)


def critical_palm_normal(geom: ContactGeometry) -> float:
    """The palm normal angle at C (rad) that makes the three normal lines concurrent."""
    # Intersection P of the normal lines at A and B.
    m = np.column_stack([geom.n_a, -geom.n_b])
    s, _ = np.linalg.solve(m, geom.p_b - geom.p_a)
    p = geom.p_a + s * geom.n_a
    d = p - geom.p_c
    if float(d @ (geom.com_m - geom.p_c)) < 0:      # keep the normal pointing into the object
        d = -d
    return float(np.arctan2(d[1], d[0]))


def mobility_at_target(profile: ObjectProfile, alpha_rad: float, theta_rad: float,
                       palm_normal_rad: float | None = None) -> MobilityResult:
    """Can the object ungrasp at the target (theta, delta = 0) with the palm as a line at C?

    Args:
        palm_normal_rad: the palm's inward normal at C; default: tangent to the palm-side
            edge (the palm orientation during tilting).
    """
    geom = contact_geometry(profile, alpha_rad, theta_rad, 0.0)
    phi = float(np.arctan2(geom.n_c[1], geom.n_c[0])) if palm_normal_rad is None \
        else float(palm_normal_rad)
    pts = geom.points

    def depth(angle: float) -> float:
        nrm = np.stack([geom.n_a, geom.n_b, _unit(angle)])
        return ungrasp_depth(pts, nrm)

    d = depth(phi)
    crit = critical_palm_normal(geom)
    eps = np.radians(0.5)
    side = 1 if depth(crit + eps) > depth(crit - eps) else -1
    return MobilityResult(float(theta_rad), phi, bool(d < 0.0), d, crit, side)


def restraining_palm_normal(profile: ObjectProfile, alpha_rad: float, theta_rad: float,
                            margin_rad: float = np.radians(5.0)) -> float:
    """A palm normal angle at the target (rad) that restrains the object: the critical
    orientation turned by ``margin_rad`` towards the restrained side."""
    res = mobility_at_target(profile, alpha_rad, theta_rad)
    return res.critical_palm_normal_rad + res.restrained_side * margin_rad
