"""Random configurations and an independent force-closure check (scipy/HiGHS, cone edges)."""

from __future__ import annotations

import numpy as np
from scipy.optimize import linprog

from tiltd.mechanics.geometry import ContactGeometry, contact_geometry, cross2, perp
from tiltd.model.objects import ObjectProfile, make_profile


def random_profile(rng: np.random.Generator) -> ObjectProfile:
    bottom = rng.uniform(0.04, 0.3)
    top = bottom + rng.choice([0.0, rng.uniform(0.0, 0.08)])
    return make_profile("rand", bottom, top, rng.uniform(0.03, 0.3),
                        mass_kg=rng.uniform(0.1, 2.0))


def random_config(rng: np.random.Generator) -> tuple[ObjectProfile, ContactGeometry]:
    """A random valid pose: random object, support angle 50..90 deg, theta, delta."""
    while True:
        prof = random_profile(rng)
        alpha = np.radians(rng.uniform(50.0, 90.0))
        g = contact_geometry(prof, alpha, rng.uniform(0.0, 0.5 * np.pi),
                             rng.uniform(0.0, prof.side_length_m))
        if g.valid:
            return prof, g


def edge_wrenches(g: ContactGeometry, mu: np.ndarray) -> np.ndarray:
    """(3, 6) wrenches of the six friction-cone edges, moments about the world origin."""
    cols = []
    for p, n, m in zip(g.points, g.normals, mu):
        t = perp(n)
        for e in (n + m * t, n - m * t):
            cols.append([e[0], e[1], float(cross2(p, e))])
    return np.array(cols).T


def closed_by_edges(g: ContactGeometry, mu: np.ndarray) -> bool:
    """Force closure as Lynch & Park's LP: exists k >= 1 with W k = 0 (needs mu > 0).
    HiGHS's simplex, then its interior-point method where the simplex ends undecided (two
    contacts a fraction of a micrometre apart make the LP nearly degenerate)."""
    w = edge_wrenches(g, mu)
    res = None
    for method in ("highs", "highs-ipm"):
        res = linprog(np.zeros(6), A_eq=w, b_eq=np.zeros(3), bounds=[(1.0, None)] * 6,
                      method=method)
        if res.status in (0, 2):
            return bool(res.status == 0)
    raise AssertionError(f"the reference LP is undecided: {res.message if res else ''}")


def margin_by_linprog(g: ContactGeometry, mu: np.ndarray) -> float:
    """The same margin LP as tiltd's, built independently and solved by HiGHS."""
    # x = (fn (3), ft (3), t); maximise t.
    a_eq = np.zeros((4, 7))
    for i, (p, n) in enumerate(zip(g.points, g.normals)):
        t = perp(n)
        a_eq[0:2, i] = n
        a_eq[0:2, 3 + i] = t
        a_eq[2, i] = cross2(p, n)
        a_eq[2, 3 + i] = cross2(p, t)
    a_eq[3, 0:3] = 1.0
    b_eq = np.array([0.0, 0.0, 0.0, 1.0])
    a_ub = []
    for i in range(3):
        for s in (1.0, -1.0):          # s ft - mu fn + mu t <= 0
            row = np.zeros(7)
            row[3 + i], row[i], row[6] = s, -mu[i], mu[i]
            a_ub.append(row)
        row = np.zeros(7)              # t - fn <= 0
        row[6], row[i] = 1.0, -1.0
        a_ub.append(row)
    bounds = [(0.0, None)] * 3 + [(None, None)] * 4
    res = linprog(-np.eye(7)[6], A_ub=np.array(a_ub), b_ub=np.zeros(len(a_ub)), A_eq=a_eq,
                  b_eq=b_eq, bounds=bounds, method="highs")
    if res.status == 2:
        return -np.inf
    assert res.status == 0, res.message
    return float(res.x[6])
