"""Initial tilting modes (Sec. "Mechanics" of the paper, Fig. ``fig:mechanics``).

Owns the classification of how the object starts to tilt under the palm, from the order of
``B'1``, ``B'2`` and ``C`` on the line of the palm-side edge, traversed from top to bottom.
``B'1`` (``B'2``) is where the left (right) edge of B's friction cone, ``n_B + mu_B t_B``
(``n_B - mu_B t_B``), meets that line; positions are given as ``delta`` along the edge.

- ``{B'1 C B'2}``: C inside B's cone image: two-contact tilting about B, wedged between B and
  C when C's cone also contains B (force closure of the two contacts).
- ``{C B'1 B'2}``: C above both: three-contact tilting, the object sliding to the right on
  both supports, so A and B push only along the left edges of their cones.
- ``{B'1 B'2 C}``: C below both: three-contact tilting needs a "sticky" C.

For the three-contact modes, feasibility means gravity can be balanced quasi-statically by
the composite wrench cone of A's left edge, B's left edge and C's friction cone (an LP,
clarabel), which also gives the least palm normal force that does it.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import Enum

import clarabel
import numpy as np
from scipy import sparse

from tiltd.mechanics.force_closure import Friction
from tiltd.mechanics.geometry import ContactGeometry, contact_geometry, cross2, perp
from tiltd.model.objects import ObjectProfile


class TiltMode(str, Enum):
    """Order of B'1, B'2 and C on the line of the edge, top to bottom."""

    WEDGE = "{B'1 C B'2}"
    THREE_CONTACT = "{C B'1 B'2}"
    STICKY = "{B'1 B'2 C}"


@dataclass(frozen=True, slots=True)
class ModeAnalysis:
    """The initial tilting mode of one configuration and its feasibility checks."""

    mode: TiltMode
    delta_b1_m: float          # B'1 along the edge (as delta)
    delta_b2_m: float          # B'2
    wedged: bool               # B and C alone are in force closure (two-contact tilting)
    three_contact_feasible: bool
    palm_force_n: float        # least palm normal force for three-contact tilting (inf: none)

    def to_dict(self) -> dict[str, object]:
        return {"mode": self.mode.value, "delta_b1_m": self.delta_b1_m,
                "delta_b2_m": self.delta_b2_m, "wedged": self.wedged,
                "three_contact_feasible": self.three_contact_feasible,
                "palm_force_n": self.palm_force_n}


def _on_edge(geom: ContactGeometry, origin: np.ndarray, direction: np.ndarray) -> float:
    """Delta where the line ``origin + s direction`` meets the line of the palm-side edge."""
    p0 = geom.corners_m[1]
    e = geom.corners_m[2] - p0
    e = e / np.linalg.norm(e)
    # origin + s d = p0 + x e  ->  [d, -e] (s, x) = p0 - origin
    m = np.column_stack([direction, -e])
    if abs(np.linalg.det(m)) < 1e-12:
        return float("inf") if float(cross2(e, direction)) >= 0 else float("-inf")
    _, x = np.linalg.solve(m, p0 - origin)
    return float(x)


def _angle_between(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.arctan2(abs(cross2(a, b)), float(a @ b)))


def three_contact_palm_force(geom: ContactGeometry, friction: Friction,
                             mass_kg: float) -> float:
    """Least palm normal force (N) balancing gravity with A's and B's left cone edges and
    C's friction cone; ``inf`` if gravity cannot be balanced that way."""
    t = perp(geom.normals)
    mu = friction.as_array()
    dirs = [geom.n_a + mu[0] * t[0], geom.n_b + mu[1] * t[1],
            geom.n_c + mu[2] * t[2], geom.n_c - mu[2] * t[2]]
    pts = [geom.p_a, geom.p_b, geom.p_c, geom.p_c]
    scale = max(float(np.ptp(geom.points, axis=0).max()), 1e-9)
    w = np.array([[d[0], d[1], float(cross2(p, d)) / scale] for p, d in zip(pts, dirs)]).T
    grav = geom.gravity_wrench(mass_kg)
    grav[2] /= scale
    # x >= 0 (4); w x = -grav; minimise the normal force at C (x2 + x3).
    a = sparse.csc_matrix(np.vstack([w, -np.eye(4)]))
    b = np.concatenate([-grav, np.zeros(4)])
    q = np.array([0.0, 0.0, 1.0, 1.0])
    cones = [clarabel.ZeroConeT(3), clarabel.NonnegativeConeT(4)]
    settings = clarabel.DefaultSettings()
    settings.verbose = False
    sol = clarabel.DefaultSolver(sparse.csc_matrix((4, 4)), q, a, b, cones, settings).solve()
    if str(sol.status).split(".")[-1] in ("Solved", "AlmostSolved"):
        return float(sol.x[2] + sol.x[3])
    return float("inf")


def classify(profile: ObjectProfile, alpha_rad: float, friction: Friction, delta_m: float,
             theta_rad: float = 0.0) -> ModeAnalysis:
    """The initial tilting mode with the palm at ``delta_m`` (default: the upright object)."""
    geom = contact_geometry(profile, alpha_rad, theta_rad, delta_m)
    t_b = perp(geom.n_b)
    d1 = _on_edge(geom, geom.p_b, geom.n_b + friction.mu_b * t_b)
    d2 = _on_edge(geom, geom.p_b, geom.n_b - friction.mu_b * t_b)
    hi, lo = max(d1, d2), min(d1, d2)
    if delta_m > hi:
        mode = TiltMode.THREE_CONTACT
    elif delta_m < lo:
        mode = TiltMode.STICKY
    else:
        mode = TiltMode.WEDGE
    bc = geom.p_c - geom.p_b
    wedged = (_angle_between(geom.n_b, bc) < np.arctan(friction.mu_b)
              and _angle_between(geom.n_c, -bc) < np.arctan(friction.mu_c))
    force = three_contact_palm_force(geom, friction, profile.mass_kg)
    return ModeAnalysis(mode, d1, d2, bool(wedged), bool(np.isfinite(force)), force)
