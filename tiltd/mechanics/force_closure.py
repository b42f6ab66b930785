"""Force closure of the three frictional point contacts A, B, C, as a linear program (clarabel).

What the LP decides. The object is in *force closure* when the contact forces that A, B and
C can apply (each inside its Coulomb friction cone, normal part pushing only) can balance
every external wrench on the object: gravity, and any disturbance. For frictional point
contacts this holds if and only if (i) the contact wrench matrix ``G`` (3 x 6) has full rank,
and (ii) there is an *internal* force: contact forces that balance each other (``G f = 0``)
with every force strictly inside its friction cone. (Murray, Li, Sastry 1994, Prop. 5.4, and
the converse: add an interior force to the force that resists minus its own wrench.) Three
distinct contact points give rank 3 (with a frictionless contact, only its normal column
counts: that rank is checked separately). The LP decides (ii), with a margin:

    maximise  t
    over      f = (f_nA, f_nB, f_nC, f_tA, f_tB, f_tC), t
    s.t.      G f = 0                          (the contact forces balance each other)
              f_nA + f_nB + f_nC = 1           (normalisation: unit total normal force)
              |f_ti| <= mu_i (f_ni - t)        (f_i - t n_i stays inside cone i)
              f_ni >= t,  f_ni >= 0

The optimum ``t*`` is the **margin**: for the best self-balanced way of squeezing the object,
the share of the total squeeze (total normal force) that every contact could lose from its
normal force without slipping or separating. Dimensionless, at most 1/3. The object is in
force closure iff ``t* > MARGIN_TOL`` (and the rank condition holds). Coefficients below
``MU_MIN`` (1e-4) count as zero. Zero friction
everywhere gives no force closure (three frictionless contacts cannot restrain a planar
body); raising any ``mu_i`` relaxes a constraint, so it never lowers ``t*``.

How gravity enters. It does not enter the verdict: force closure means *every* wrench can be
resisted, gravity included, provided the palm squeezes hard enough; so the map is the set of
configurations in which the object is in force closure, as in the paper, and it does not
depend on mass or centre of mass. Gravity enters (a) :func:`holding_force`, the least palm
normal force that holds the object against gravity in a configuration, and (b) the mode
classification's three-contact tilting check (``tiltd.mechanics.modes``).

Speed. :class:`ForceClosureSolver` builds the clarabel problem once and only updates the
numeric values of ``A`` (fixed sparsity pattern, presolve off) for each query (about 0.1 ms).
:class:`BatchSolver` does the same for a stack of ``chunk`` problems (block-diagonal, one
solve per chunk, the fastest per LP); :func:`margins_batch` stacks K problems into one solve.
"""

from __future__ import annotations

from dataclasses import dataclass

import clarabel
import numpy as np
from scipy import sparse

from tiltd.errors import PlanningError
from tiltd.mechanics.geometry import ContactArrays, ContactGeometry, cross2, perp

MARGIN_TOL = 1e-7
MU_MIN = 1e-4   # friction coefficients below this count as zero (frictionless): with tiny
                # mu the LP's negative margins grow like 1/mu and clarabel loses accuracy
N_VAR = 7       # f_n (3), f_t (3), t
N_EQ = 4        # G f = 0 (3), sum f_n = 1
N_INEQ = 12     # friction reserve (6), f_n >= t (3), f_n >= 0 (3)
NNZ = 48        # non-zeros of one block of A, in column order


@dataclass(frozen=True, slots=True)
class Friction:
    """Friction coefficients at A (support #1), B (support #2) and C (palm)."""

    mu_a: float
    mu_b: float
    mu_c: float

    def as_array(self) -> np.ndarray:
        return np.array([self.mu_a, self.mu_b, self.mu_c], float)


@dataclass(frozen=True, slots=True)
class ForceClosureResult:
    """Verdict and margin of one configuration.

    ``internal_force`` is the optimal internal force, (3, 2): per contact A, B, C its
    (normal, tangential) components, scaled to unit total normal force (dimensionless);
    zeros when infeasible.
    """

    closed: bool
    margin: float
    internal_force: np.ndarray
    status: str

    def to_dict(self) -> dict[str, object]:
        return {"closed": self.closed, "margin": self.margin,
                "internal_force": self.internal_force.tolist(), "status": self.status}


def wrench_matrices(points: np.ndarray, normals: np.ndarray) -> np.ndarray:
    """Contact wrench matrices G, shape (K, 3, 6), columns: normals at A, B, C, then tangents.

    Moments are taken about the centroid of the three contacts and divided by their largest
    distance to it, which keeps the LP well scaled; G f = 0 does not depend on that choice.
    """
    points = np.asarray(points, float).reshape(-1, 3, 2)
    normals = np.asarray(normals, float).reshape(-1, 3, 2)
    ref = points.mean(axis=1, keepdims=True)
    lever = points - ref
    scale = np.maximum(np.linalg.norm(lever, axis=-1).max(axis=1), 1e-9)[:, None]
    tangents = perp(normals)
    k = points.shape[0]
    g = np.empty((k, 3, 6))
    g[:, 0:2, 0:3] = normals.transpose(0, 2, 1)
    g[:, 0:2, 3:6] = tangents.transpose(0, 2, 1)
    g[:, 2, 0:3] = cross2(lever, normals) / scale
    g[:, 2, 3:6] = cross2(lever, tangents) / scale
    return g


def effective_mu(mu: np.ndarray) -> np.ndarray:
    """Friction coefficients as the LP uses them: below ``MU_MIN`` they are zero."""
    mu = np.asarray(mu, float)
    return np.where(mu < MU_MIN, 0.0, mu)


def full_rank(g: np.ndarray, mu: np.ndarray) -> bool:
    """Rank condition: the wrench columns the contacts can use (normals, and tangents where
    there is friction) span the plane's wrench space."""
    cols = [0, 1, 2] + [3 + i for i in range(3) if mu[i] > 0.0]
    return bool(np.linalg.matrix_rank(g[:, cols], tol=1e-9) == 3)


def _apply_rank(margins: np.ndarray, g: np.ndarray, mu: np.ndarray) -> None:
    """Set -inf where a frictionless contact leaves G short of rank 3 (in place)."""
    for i in np.flatnonzero((mu <= 0.0).any(axis=1)):
        if not full_rank(g[i], mu[i]):
            margins[i] = -np.inf


def _block_values(g: np.ndarray, mu: np.ndarray) -> np.ndarray:
    """Non-zero values of A for K blocks, shape (K, NNZ), in the column order of _pattern."""
    k = g.shape[0]
    vals = np.empty((k, NNZ))
    col = 0
    for i in range(3):      # f_n columns: G rows 0..2, sum row, reserve rows, f_n rows
        vals[:, col:col + 3] = g[:, :, i]
        vals[:, col + 3] = 1.0
        vals[:, col + 4] = -mu[:, i]
        vals[:, col + 5] = -mu[:, i]
        vals[:, col + 6] = -1.0
        vals[:, col + 7] = -1.0
        col += 8
    for i in range(3):      # f_t columns: G rows 0..2, +1 in the minus row, -1 in the plus row
        vals[:, col:col + 3] = g[:, :, 3 + i]
        vals[:, col + 3] = 1.0
        vals[:, col + 4] = -1.0
        col += 5
    vals[:, col:col + 3] = mu       # t column: +mu_i in the reserve rows, +1 in f_n >= t
    vals[:, col + 3:col + 6] = mu
    vals[:, col + 6:col + 9] = 1.0
    return vals


def _pattern(k: int) -> tuple[np.ndarray, np.ndarray]:
    """CSC row indices and column pointers of K stacked blocks (zero-cone rows first)."""
    rows = []
    for b in range(k):
        z = N_EQ * b                      # this block's equality rows
        q = N_EQ * k + N_INEQ * b         # this block's inequality rows
        for i in range(3):
            rows += [z, z + 1, z + 2, z + 3, q + i, q + 3 + i, q + 6 + i, q + 9 + i]
        for i in range(3):
            rows += [z, z + 1, z + 2, q + i, q + 3 + i]
        rows += [q + j for j in range(9)]
    counts = ([8] * 3 + [5] * 3 + [9]) * k
    indptr = np.concatenate([[0], np.cumsum(counts)])
    return np.asarray(rows, np.int64), indptr.astype(np.int64)


def _settings() -> clarabel.DefaultSettings:
    s = clarabel.DefaultSettings()
    s.verbose = False
    s.presolve_enable = False        # data updates need the structure kept
    s.input_sparse_dropzeros = False
    s.max_threads = 1
    return s


def _problem(k: int, vals: np.ndarray) -> tuple[sparse.csc_matrix, np.ndarray, np.ndarray,
                                                 sparse.csc_matrix, list[object]]:
    rows, indptr = _pattern(k)
    n = N_VAR * k
    m = (N_EQ + N_INEQ) * k
    a = sparse.csc_matrix((vals.ravel(), rows, indptr), shape=(m, n))
    b = np.zeros(m)
    b[N_EQ * np.arange(k) + 3] = 1.0
    q = np.zeros(n)
    q[N_VAR * np.arange(k) + 6] = -1.0
    p = sparse.csc_matrix((n, n))
    cones = [clarabel.ZeroConeT(N_EQ * k), clarabel.NonnegativeConeT(N_INEQ * k)]
    return p, q, b, a, cones


_SOLVED = {"Solved", "AlmostSolved"}
_INFEASIBLE = {"PrimalInfeasible", "AlmostPrimalInfeasible"}


def _status_name(status: object) -> str:
    return str(status).split(".")[-1]


class ForceClosureSolver:
    """A reusable clarabel LP for one configuration at a time (set up once, updated per call)."""

    def __init__(self) -> None:
        pts = np.array([[[0.1, 0.0], [0.0, 0.1], [0.2, 0.1]]])
        nrm = np.array([[[0.0, 1.0], [1.0, 0.0], [-1.0, 0.0]]])
        vals = _block_values(wrench_matrices(pts, nrm), np.full((1, 3), 0.3))
        p, q, b, a, cones = _problem(1, vals)
        self._solver = clarabel.DefaultSolver(p, q, a, b, cones, _settings())

    def solve_arrays(self, points: np.ndarray, normals: np.ndarray,
                     mu: np.ndarray) -> ForceClosureResult:
        """Force closure of contacts at ``points`` (3, 2) with inward ``normals`` (3, 2)."""
        mu = effective_mu(mu)
        g = wrench_matrices(points, normals)
        if (mu <= 0.0).any() and not full_rank(g[0], mu):
            return ForceClosureResult(False, -np.inf, np.zeros((3, 2)), "RankDeficient")
        vals = _block_values(g, mu[None, :])
        self._solver.update(A=vals.ravel())
        sol = self._solver.solve()
        status = _status_name(sol.status)
        if status not in _SOLVED | _INFEASIBLE:
            # Rare numerical trouble: solve this one problem afresh (own equilibration).
            p, q, b, a, cones = _problem(1, vals)
            sol = clarabel.DefaultSolver(p, q, a, b, cones, _settings()).solve()
            status = _status_name(sol.status)
        if status in _SOLVED:
            x = np.asarray(sol.x)
            margin = float(x[6])
            forces = np.stack([x[0:3], x[3:6]], 1)
            return ForceClosureResult(margin > MARGIN_TOL, margin, forces, status)
        if status in _INFEASIBLE:
            return ForceClosureResult(False, -np.inf, np.zeros((3, 2)), status)
        raise PlanningError(f"force-closure LP ended with status {status}")

    def solve(self, geom: ContactGeometry, friction: Friction) -> ForceClosureResult:
        """Force closure of one configuration; an invalid pose is never in force closure."""
        if not geom.valid:
            return ForceClosureResult(False, -np.inf, np.zeros((3, 2)), "InvalidPose")
        return self.solve_arrays(geom.points, geom.normals, friction.as_array())


def force_closure(geom: ContactGeometry, friction: Friction,
                  solver: ForceClosureSolver | None = None) -> ForceClosureResult:
    """Force closure verdict and margin of one configuration (see the module docstring)."""
    return (solver or ForceClosureSolver()).solve(geom, friction)


def margins_batch(points: np.ndarray, normals: np.ndarray, mu: np.ndarray) -> np.ndarray:
    """Margins t* of K configurations in one block-diagonal clarabel solve.

    Args:
        points: (K, 3, 2) contact points A, B, C.
        normals: (K, 3, 2) inward unit normals.
        mu: (K, 3) friction coefficients.

    Returns:
        (K,) margins; ``-inf`` where a problem is infeasible. If the stacked solve does not
        end Solved (one infeasible block makes the whole stack infeasible), each block is
        solved on its own instead.
    """
    k = points.shape[0]
    if k == 0:
        return np.zeros(0)
    mu = np.broadcast_to(effective_mu(mu), (k, 3))
    vals = _block_values(wrench_matrices(points, normals), mu)
    p, q, b, a, cones = _problem(k, vals)
    sol = clarabel.DefaultSolver(p, q, a, b, cones, _settings()).solve()
    if _status_name(sol.status) in _SOLVED:
        out = np.asarray(sol.x).reshape(k, N_VAR)[:, 6].copy()
        _apply_rank(out, wrench_matrices(points, normals), mu)
        return out
    single = ForceClosureSolver()
    return np.array([single.solve_arrays(points[i], normals[i], mu[i]).margin
                     for i in range(k)])


def margins_for(arrays: ContactArrays, friction: Friction) -> np.ndarray:
    """Margins of every configuration in ``arrays`` (one batch; invalid poses get -inf)."""
    out = np.full(arrays.valid.shape, -np.inf)
    idx = np.flatnonzero(arrays.valid)
    if idx.size:
        out[idx] = BatchSolver().margins(arrays.points[idx], arrays.normals[idx],
                                         friction.as_array()[None, :])
    return out


class BatchSolver:
    """Margins of many configurations, ``chunk`` problems per clarabel solve.

    One stacked solver of ``chunk`` blocks is set up once and only its ``A`` values change
    between solves: small stacks solve in about as few iterations as one problem, so this is
    the fastest way found to run thousands of these LPs (see bench/bench_fc_map.py).
    """

    def __init__(self, chunk: int = 32) -> None:
        self.chunk = chunk
        pts = np.tile(np.array([[[0.1, 0.0], [0.0, 0.1], [0.2, 0.1]]]), (chunk, 1, 1))
        nrm = np.tile(np.array([[[0.0, 1.0], [1.0, 0.0], [-1.0, 0.0]]]), (chunk, 1, 1))
        vals = _block_values(wrench_matrices(pts, nrm), np.full((chunk, 3), 0.3))
        p, q, b, a, cones = _problem(chunk, vals)
        self._solver = clarabel.DefaultSolver(p, q, a, b, cones, _settings())
        self._single: ForceClosureSolver | None = None
        self.lp_count = 0

    def margins(self, points: np.ndarray, normals: np.ndarray, mu: np.ndarray) -> np.ndarray:
        """(K,) margins of contacts ``points``/``normals`` (K, 3, 2) with ``mu`` (K, 3)."""
        k = points.shape[0]
        out = np.empty(k)
        if k == 0:
            return out
        mu = np.broadcast_to(effective_mu(mu), (k, 3))
        g_all = wrench_matrices(points, normals)
        for start in range(0, k, self.chunk):
            stop = min(start + self.chunk, k)
            g = g_all[start:stop]
            m = mu[start:stop]
            n = stop - start
            if n < self.chunk:      # pad with copies of the first problem of the chunk
                g = np.concatenate([g, np.repeat(g[:1], self.chunk - n, 0)])
                m = np.concatenate([m, np.repeat(m[:1], self.chunk - n, 0)])
            self._solver.update(A=_block_values(g, m).ravel())
            sol = self._solver.solve()
            self.lp_count += n
            if _status_name(sol.status) in _SOLVED:
                out[start:stop] = np.asarray(sol.x).reshape(self.chunk, N_VAR)[:n, 6]
                continue
            if self._single is None:
                self._single = ForceClosureSolver()
            for i in range(start, stop):
                out[i] = self._single.solve_arrays(points[i], normals[i], mu[i]).margin
        _apply_rank(out, g_all, mu)
        return out


def holding_force(geom: ContactGeometry, friction: Friction, mass_kg: float,
                  unloaded: tuple[str, ...] = ()) -> float:
    """The least palm normal force (N) at C that holds the object against gravity.

    Solves: minimise f_nC over contact forces inside their friction cones that balance the
    gravity wrench (quasi-static equilibrium). ``unloaded`` names contacts ("A", "B") that
    carry no force (a corner lifted off its support: "A" for the wedge between B and C).
    Returns ``inf`` when gravity cannot be balanced at all (no force closure and no
    equilibrium), e.g. on an invalid pose. 0 means the supports alone hold the object (it
    stays where it is when the palm lets go: see :func:`stands_unaided`).
    """
    if not geom.valid:
        return float("inf")
    g = wrench_matrices(geom.points, geom.normals)[0]
    ref = geom.points.mean(axis=0)
    lever = geom.points - ref
    scale = max(float(np.linalg.norm(lever, axis=-1).max()), 1e-9)
    w = geom.gravity_wrench(mass_kg)
    w_ref = np.array([w[0], w[1], (w[2] - float(cross2(ref, w[:2]))) / scale])
    mu = effective_mu(friction.as_array())
    # x = (f_n (3), f_t (3)); G x = -w; mu f_n -+ f_t >= 0; f_n >= 0.
    a_eq = g
    rows = []
    for i in range(3):
        r1 = np.zeros(6)
        r1[i], r1[3 + i] = -mu[i], 1.0
        r2 = np.zeros(6)
        r2[i], r2[3 + i] = -mu[i], -1.0
        r3 = np.zeros(6)
        r3[i] = -1.0
        rows += [r1, r2, r3]
    for name in unloaded:
        r4 = np.zeros(6)
        r4["AB".index(name)] = 1.0
        rows.append(r4)                      # f_n <= 0, with f_n >= 0 above: no force
    a = sparse.csc_matrix(np.vstack([a_eq, np.array(rows)]))
    b = np.concatenate([-w_ref, np.zeros(len(rows))])
    q = np.zeros(6)
    q[2] = 1.0
    cones = [clarabel.ZeroConeT(3), clarabel.NonnegativeConeT(len(rows))]
    settings = _settings()
    settings.presolve_enable = True
    sol = clarabel.DefaultSolver(sparse.csc_matrix((6, 6)), q, a, b, cones, settings).solve()
    status = _status_name(sol.status)
    if status in _SOLVED:
        return float(np.asarray(sol.x)[2])
    return float("inf")


def stands_unaided(geom: ContactGeometry, friction: Friction, mass_kg: float,
                   tol_n: float = 1e-6) -> bool:
    """Whether the object stays in this configuration on its supports alone when the palm
    lets go (quasi-static: A on support #1 and B on support #2 balance gravity inside their
    friction cones, the palm's force 0)."""
    return holding_force(geom, friction, mass_kg) <= tol_n * max(1.0, mass_kg * 9.81)
