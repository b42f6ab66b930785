"""Contact geometry of the tilting model: corners, contacts A, B, C and their normals.

Owns the map from a configuration (theta, delta) to the positions and inward normals of the
three frictional point contacts of the paper's planar model (Sec. "Mechanics and Planning of
Tilting", Fig. ``fig:tilt_planning``), and the gravity wrench.

World frame (the plane normal to both supports): origin at the corner where the supports
meet, ``x`` along support #1 (horizontal, away from support #2, towards the palm), ``z`` up.
Support #1 is the line ``z = 0``; support #2 leaves the origin at the angle ``alpha`` to
support #1 (90 deg: a vertical wall; acute angles lean over the object), i.e. along
``(cos alpha, sin alpha)``, with inward normal ``(sin alpha, -cos alpha)``.
Moments are scalars, positive counter-clockwise as drawn (x right, z up):
``m = x * f_z - z * f_x``.

Configuration:
- ``theta_rad``: the object's tilt, the angle from support #1 to the object's bottom edge,
  rotating counter-clockwise about the bottom-left corner (the palm side rises). Tilting
  starts at theta = 0.
- ``delta_m``: where the palm touches the object, measured along its palm-side (right) edge
  from the bottom-right corner. Tilting ends at delta = 0 (C at the bottom-right corner, where
  the palm's distal end can tuck under the object).

Contacts: A = the bottom-left corner on support #1 (normal +z); B = the top-left corner on
support #2 (normal of support #2); C = on the right edge at delta (normal of that edge: the
object's side is tangent to the palm at C). Normals point into the object. The tangent of a
contact is its normal turned +90 deg, so the "left" edge of a friction cone (looking along the
normal) is ``n + mu * t``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from tiltd.model.objects import ObjectProfile

GRAVITY_M_S2 = 9.80665
_VALID_TOL_M = 1e-9


def rot(theta_rad: np.ndarray | float) -> np.ndarray:
    """Rotation matrices, shape (..., 2, 2), counter-clockwise by theta."""
    c, s = np.cos(theta_rad), np.sin(theta_rad)
    return np.stack([np.stack([c, -s], -1), np.stack([s, c], -1)], -2)


def perp(v: np.ndarray) -> np.ndarray:
    """Vectors turned +90 deg (counter-clockwise), shape (..., 2)."""
    return np.stack([-v[..., 1], v[..., 0]], -1)


def cross2(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Planar cross product a_x b_z - a_z b_x (the moment of force b at lever a)."""
    return a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]


def support2_normal(alpha_rad: float) -> np.ndarray:
    """Inward unit normal of support #2."""
    return np.array([np.sin(alpha_rad), -np.cos(alpha_rad)])


@dataclass(frozen=True, slots=True)
class ContactArrays:
    """Contact geometry of N configurations (arrays with a leading axis of length N).

    Points are (N, 2), normals (N, 2) unit and inward, ``valid`` (N,) says the trapezoid
    touches both supports without crossing either and ``delta`` lies on the edge.
    """

    theta_rad: np.ndarray
    delta_m: np.ndarray
    corners_m: np.ndarray   # (N, 4, 2): bottom-left (A), bottom-right, top-right, top-left (B)
    p_a: np.ndarray
    p_b: np.ndarray
    p_c: np.ndarray
    n_a: np.ndarray
    n_b: np.ndarray
    n_c: np.ndarray
    com_m: np.ndarray       # (N, 2)
    valid: np.ndarray

    @property
    def points(self) -> np.ndarray:
        """(N, 3, 2): A, B, C."""
        return np.stack([self.p_a, self.p_b, self.p_c], 1)

    @property
    def normals(self) -> np.ndarray:
        """(N, 3, 2): inward normals at A, B, C."""
        return np.stack([self.n_a, self.n_b, self.n_c], 1)


def contact_arrays(profile: ObjectProfile, alpha_rad: float, theta_rad: np.ndarray,
                   delta_m: np.ndarray) -> ContactArrays:
    """Vectorised contact geometry; ``theta_rad`` and ``delta_m`` broadcast to shape (N,)."""
    theta, delta = np.broadcast_arrays(np.atleast_1d(np.asarray(theta_rad, float)),
                                       np.atleast_1d(np.asarray(delta_m, float)))
    theta = theta.ravel()
    delta = delta.ravel()
    n = theta.shape[0]
    body = profile.corners_body_m()                       # (4, 2)
    r = rot(theta)                                        # (N, 2, 2)
    rel = np.einsum("nij,kj->nki", r, body)               # corners relative to A, (N, 4, 2)
    tl = rel[:, 3]
    # A on support #1 at (a, 0); the top-left corner on support #2: n2 . (A + tl) = 0.
    n2 = support2_normal(alpha_rad)
    a_x = -(n2[1] * tl[:, 1] + n2[0] * tl[:, 0]) / n2[0]
    origin = np.stack([a_x, np.zeros(n)], -1)
    corners = rel + origin[:, None, :]
    edge = corners[:, 2] - corners[:, 1]
    e_hat = edge / np.linalg.norm(edge, axis=-1, keepdims=True)
    p_c = corners[:, 1] + delta[:, None] * e_hat
    n_c = perp(e_hat)
    n_a = np.broadcast_to(np.array([0.0, 1.0]), (n, 2)).copy()
    n_b = np.broadcast_to(n2, (n, 2)).copy()
    com = origin + np.einsum("nij,j->ni", r, np.asarray(profile.com_m, float))
    z_min = corners[:, :, 1].min(axis=1)
    wall_min = (corners @ n2).min(axis=1)
    length = profile.side_length_m
    valid = ((z_min >= -_VALID_TOL_M) & (wall_min >= -_VALID_TOL_M)
             & (delta >= -_VALID_TOL_M) & (delta <= length + _VALID_TOL_M)
             & (theta >= -1e-12) & (theta <= 0.5 * np.pi + 1e-12))
    return ContactArrays(theta_rad=theta, delta_m=delta, corners_m=corners, p_a=corners[:, 0],
                         p_b=corners[:, 3], p_c=p_c, n_a=n_a, n_b=n_b, n_c=n_c, com_m=com,
                         valid=valid)


@dataclass(frozen=True, slots=True)
class ContactGeometry:
    """Contact geometry of one configuration (arrays of shape (2,), world frame, metres)."""

    theta_rad: float
    delta_m: float
    alpha_rad: float
    corners_m: np.ndarray   # (4, 2): bottom-left (A), bottom-right, top-right, top-left (B)
    p_a: np.ndarray
    p_b: np.ndarray
    p_c: np.ndarray
    n_a: np.ndarray
    n_b: np.ndarray
    n_c: np.ndarray
    com_m: np.ndarray
    valid: bool

    @property
    def points(self) -> np.ndarray:
        """(3, 2): A, B, C."""
        return np.stack([self.p_a, self.p_b, self.p_c])

    @property
    def normals(self) -> np.ndarray:
        """(3, 2): inward unit normals at A, B, C."""
        return np.stack([self.n_a, self.n_b, self.n_c])

    @property
    def tangents(self) -> np.ndarray:
        """(3, 2): tangents (normals turned +90 deg) at A, B, C."""
        return perp(self.normals)

    def gravity_wrench(self, mass_kg: float) -> np.ndarray:
        """The gravity wrench (f_x, f_z, m) in N, N, N m about the world origin."""
        f = np.array([0.0, -mass_kg * GRAVITY_M_S2])
        return np.array([f[0], f[1], float(cross2(self.com_m, f))])

    def to_dict(self) -> dict[str, object]:
        """JSON-safe summary (for the pick engineer's logs)."""
        return {
            "theta_rad": self.theta_rad, "delta_m": self.delta_m, "alpha_rad": self.alpha_rad,
            "corners_m": self.corners_m.tolist(), "a_m": self.p_a.tolist(),
            "b_m": self.p_b.tolist(), "c_m": self.p_c.tolist(), "n_a": self.n_a.tolist(),
            "n_b": self.n_b.tolist(), "n_c": self.n_c.tolist(), "com_m": self.com_m.tolist(),
            "valid": self.valid,
        }


def contact_geometry(profile: ObjectProfile, alpha_rad: float, theta_rad: float,
                     delta_m: float) -> ContactGeometry:
    """Contact geometry of one configuration (theta, delta) with supports at ``alpha_rad``.

    The same numbers as :func:`contact_arrays`, computed with scalar arithmetic (a few tens
    of microseconds less per call: this is what the controller calls).
    """
    th, de = float(theta_rad), float(delta_m)
    c, s = math.cos(th), math.sin(th)
    body = profile.corners_body_m()
    rel = body @ np.array([[c, s], [-s, c]])          # rows: R(theta) @ corner
    n2 = np.array([math.sin(alpha_rad), -math.cos(alpha_rad)])
    tl = rel[3]
    a_x = -(n2[1] * tl[1] + n2[0] * tl[0]) / n2[0]
    corners = rel + np.array([a_x, 0.0])
    edge = corners[2] - corners[1]
    e_hat = edge / math.hypot(edge[0], edge[1])
    p_c = corners[1] + de * e_hat
    n_c = np.array([-e_hat[1], e_hat[0]])
    u, v = profile.com_m
    com = np.array([a_x + c * u - s * v, s * u + c * v])
    tol = _VALID_TOL_M
    valid = bool(corners[:, 1].min() >= -tol and (corners @ n2).min() >= -tol
                 and -tol <= de <= profile.side_length_m + tol
                 and -1e-12 <= th <= 0.5 * math.pi + 1e-12)
    return ContactGeometry(
        theta_rad=th, delta_m=de, alpha_rad=float(alpha_rad), corners_m=corners,
        p_a=corners[0].copy(), p_b=corners[3].copy(), p_c=p_c, n_a=np.array([0.0, 1.0]),
        n_b=n2, n_c=n_c, com_m=com, valid=valid,
    )


def theta_range_rad(profile: ObjectProfile, alpha_rad: float, samples: int = 721) -> float:
    """The largest theta in [0, 90 deg] up to which the pose stays valid (both supports
    touched, neither crossed), sampled on ``samples`` points."""
    theta = np.linspace(0.0, 0.5 * np.pi, samples)
    g = contact_arrays(profile, alpha_rad, theta, np.zeros_like(theta))
    bad = np.flatnonzero(~g.valid)
    if bad.size == 0:
        return float(theta[-1])
    if bad[0] == 0:
        return 0.0
    return float(theta[bad[0] - 1])
