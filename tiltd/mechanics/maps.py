"""Force-closure maps over a (theta, delta) grid, computed fast, and the naive baseline.

Owns :func:`force_closure_map` (the fast method), :func:`naive_map` (one LP per grid point, a
fresh solver each time: the baseline of bench/bench_fc_map.py) and :func:`margin_map` (every
grid point's margin, batched).

Why the fast method is exact on the grid. For a fixed theta the contacts A and B and all
normals are fixed and only C slides along the edge, ``C = C0 + delta e``. If internal forces
f1 at delta1 and f2 at delta2 have friction reserves >= t, a positive combination of them is
an internal force at any delta between, with reserve >= t (the moment of the C force varies
with delta through its normal component ``cross2(e, f_C) = f_nC >= 0`` only). So the margin
is quasi-concave in delta, and each row's force-closure set is one interval. The map
(1) drops points that fail cheap necessary conditions (:func:`necessary_mask`); (2) on key
rows (every 8th) solves the LP on every ``stride``-th point, or, when no sample is positive,
on the two cells around the best sample (unimodality); (3) on the rows between, tries the
interval interpolated from the neighbouring key rows (its middle and ends), falling back to
(2) when that finds no positive point; (4) finds each interval's ends by bisection between
the outermost positive and the nearest negative samples. All LPs of a stage are batched
(``BatchSolver``), and blocks of rows are split across worker processes (``workers``, fork
start method).
"""

from __future__ import annotations

import multiprocessing as mp
import os
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass

import numpy as np
from tqdm import tqdm

from tiltd.mechanics.force_closure import (
    MARGIN_TOL,
    BatchSolver,
    ForceClosureSolver,
    Friction,
    force_closure,
    margins_for,
)
from tiltd.mechanics.geometry import contact_arrays, contact_geometry, cross2, perp
from tiltd.model.objects import ObjectProfile


@dataclass(frozen=True, slots=True)
class FcMap:
    """A force-closure map: ``closed[i, j]`` for ``theta_rad[i]``, ``delta_m[j]``."""

    theta_rad: np.ndarray
    delta_m: np.ndarray
    closed: np.ndarray
    friction: Friction
    lp_count: int
    elapsed_s: float

    def to_lists(self) -> list[list[bool]]:
        """A list over theta of lists over delta of booleans (the CLI's JSON ``maps``)."""
        return [[bool(v) for v in row] for row in self.closed]


def grid_axes(profile: ObjectProfile, n_theta: int, n_delta: int | None = None,
              theta_max_rad: float = 0.5 * np.pi) -> tuple[np.ndarray, np.ndarray]:
    """Uniform axes: theta in [0, theta_max], delta in [0, side length]."""
    n_delta = n_theta if n_delta is None else n_delta
    return (np.linspace(0.0, theta_max_rad, n_theta),
            np.linspace(0.0, profile.side_length_m, n_delta))


def necessary_mask(points: np.ndarray, normals: np.ndarray, mu: np.ndarray) -> np.ndarray:
    """Cheap necessary conditions for force closure, vectorised over (N, 3, 2) contacts.

    False means certainly not in force closure. Tests: (a) the six friction-cone edges
    positively span the plane (no angular gap of 180 deg or more), needed for forces to
    balance; (b) about each contact point, the moments the other two cones can apply are
    not of one strict sign for both (the moments of an internal force cancel about any point).
    """
    mu = np.broadcast_to(np.asarray(mu, float), (points.shape[0], 3))
    t = perp(normals)
    edges = np.concatenate([normals + mu[..., None] * t, normals - mu[..., None] * t], 1)
    ang = np.sort(np.arctan2(edges[..., 1], edges[..., 0]), axis=1)
    gaps = np.diff(np.concatenate([ang, ang[:, :1] + 2 * np.pi], 1), axis=1)
    ok = gaps.max(axis=1) < np.pi - 1e-12
    eps = 1e-12
    for k in range(3):
        i, j = [c for c in range(3) if c != k]
        lo, hi = [], []
        for c in (i, j):
            lever = points[:, c] - points[:, k]
            m1 = cross2(lever, edges[:, c])
            m2 = cross2(lever, edges[:, 3 + c])
            lo.append(np.minimum(m1, m2))
            hi.append(np.maximum(m1, m2))
        ok &= ~((lo[0] > eps) & (lo[1] > eps)) & ~((hi[0] < -eps) & (hi[1] < -eps))
    return ok


class _RowSearch:
    """Evaluated margins of a block of rows and the interval search on them."""

    def __init__(self, profile: ObjectProfile, alpha_rad: float, friction: Friction,
                 theta: np.ndarray, delta: np.ndarray) -> None:
        self.solver = BatchSolver()
        self.n_t, self.n_d = theta.size, delta.size
        th, de = np.meshgrid(theta, delta, indexing="ij")
        arr = contact_arrays(profile, alpha_rad, th.ravel(), de.ravel())
        self.mu = friction.as_array()
        self.valid = arr.valid.reshape(self.n_t, self.n_d)
        need = arr.valid & necessary_mask(arr.points, arr.normals, self.mu)
        self.need = need.reshape(self.n_t, self.n_d)
        self.pts = arr.points.reshape(self.n_t, self.n_d, 3, 2)
        self.nrm = arr.normals.reshape(self.n_t, self.n_d, 3, 2)
        self.known: list[dict[int, float]] = [{} for _ in range(self.n_t)]   # LP margins
        self.dead: list[set[int]] = [set() for _ in range(self.n_t)]   # pruned: negative
        self.lo = np.full(self.n_t, -1)
        self.hi = np.full(self.n_t, -2)
        for i in range(self.n_t):
            idx = np.flatnonzero(self.need[i])
            if idx.size:
                self.lo[i], self.hi[i] = idx[0], idx[-1]
        self.closed = np.zeros((self.n_t, self.n_d), bool)

    def evaluate(self, cells: list[tuple[int, int]], force: bool = False) -> None:
        """Margins of ``cells`` (row, column). Cells failing the necessary conditions are
        marked dead (negative) without an LP unless ``force`` (valid poses only): the unimodal
        search needs true values at its samples."""
        lp = []
        for i, j in dict.fromkeys(cells):
            if j in self.known[i] or (j in self.dead[i] and not force):
                continue
            if self.need[i, j] or (force and self.valid[i, j]):
                lp.append((i, j))
            elif force:
                self.known[i][j] = -np.inf      # invalid pose: its true value
            else:
                self.dead[i].add(j)
        if lp:
            ii = np.array([c[0] for c in lp])
            jj = np.array([c[1] for c in lp])
            vals = self.solver.margins(self.pts[ii, jj], self.nrm[ii, jj], self.mu[None, :])
            for (i, j), v in zip(lp, vals.tolist()):
                self.known[i][j] = v
                self.dead[i].discard(j)

    def coarse(self, rows: list[int], stride: int) -> None:
        """Every ``stride``-th point of each row's candidate range; then, for rows with no
        positive sample, every point of the two cells around the best sample (the margin is
        unimodal along a row)."""
        cells = []
        for i in rows:
            if self.lo[i] >= 0:
                js = set(range(int(self.lo[i]), int(self.hi[i]) + 1, stride)) | {int(self.hi[i])}
                cells += [(i, j) for j in sorted(js)]
        self.evaluate(cells, force=True)
        scan: list[tuple[int, int]] = []
        for i in rows:
            if self.lo[i] < 0 or self.positive(i):
                continue
            samples: list[int] = sorted(j for j in self.known[i] if j not in self.dead[i])
            vals = np.array([self.known[i][j] for j in samples])
            if not np.isfinite(vals.max()):
                continue
            for k in np.flatnonzero(vals >= vals.max() - 1e-12).tolist():
                a = samples[max(k - 1, 0)]
                b = samples[min(k + 1, len(samples) - 1)]
                scan += [(i, j) for j in range(a + 1, b)]
        self.evaluate(scan, force=True)

    def positive(self, i: int) -> list[int]:
        return sorted(j for j, v in self.known[i].items() if v > MARGIN_TOL)

    def bisect(self, rows: list[int]) -> None:
        """Close each row's interval: bisection between the outermost positive samples and
        the nearest negative ones (outside [lo, hi] everything is negative)."""
        brackets: list[tuple[int, int, int]] = []          # (row, negative j, positive j)
        for i in rows:
            pos = self.positive(i)
            if not pos:
                continue
            first, last = pos[0], pos[-1]
            self.closed[i, first:last + 1] = True
            neg: list[int] = [j for j, v in self.known[i].items() if v <= MARGIN_TOL]
            neg += list(self.dead[i])
            neg_left = [j for j in neg if j < first]
            neg_right = [j for j in neg if j > last]
            left = max(neg_left) if neg_left else int(self.lo[i]) - 1
            right = min(neg_right) if neg_right else int(self.hi[i]) + 1
            brackets += [(i, left, first), (i, right, last)]
        while brackets:
            brackets = [b for b in brackets if abs(b[2] - b[1]) > 1]
            self.evaluate([(i, (n_j + p_j) // 2) for i, n_j, p_j in brackets])
            nxt: list[tuple[int, int, int]] = []
            for i, neg_j, pos_j in brackets:
                mid = (neg_j + pos_j) // 2
                if self.known[i].get(mid, -np.inf) > MARGIN_TOL:
                    self.closed[i, min(mid, pos_j):max(mid, pos_j) + 1] = True
                    nxt.append((i, neg_j, mid))
                else:
                    nxt.append((i, mid, pos_j))
            brackets = nxt

    def interval(self, i: int) -> tuple[int, int] | None:
        idx = np.flatnonzero(self.closed[i])
        return (int(idx[0]), int(idx[-1])) if idx.size else None


def _rows_closed(profile: ObjectProfile, alpha_rad: float, friction: Friction,
                 theta: np.ndarray, delta: np.ndarray, stride: int,
                 key_every: int = 8) -> tuple[np.ndarray, int]:
    """The staged interval search for a block of rows; returns (closed, number of LPs).

    Key rows (every ``key_every``-th) get the coarse scan; the rows between them first try
    the interval predicted from their key neighbours (its middle and both ends, one step in
    and out), and fall back to the coarse scan only when that finds no positive point.
    """
    rs = _RowSearch(profile, alpha_rad, friction, theta, delta)
    keys = sorted(set(range(0, rs.n_t, key_every)) | {rs.n_t - 1})
    rs.coarse(keys, stride)
    rs.bisect(keys)
    others = [i for i in range(rs.n_t) if i not in set(keys)]
    cells = []
    for i in others:
        k0 = max(k for k in keys if k < i)
        k1 = min(k for k in keys if k > i)
        a, b = rs.interval(k0), rs.interval(k1)
        if a is None and b is None:
            continue
        a = a or b
        b = b or a
        assert a is not None and b is not None
        w = (i - k0) / (k1 - k0)
        lo_g = round((1 - w) * a[0] + w * b[0])
        hi_g = round((1 - w) * a[1] + w * b[1])
        guesses = {(lo_g + hi_g) // 2, lo_g - 1, lo_g, lo_g + 1, hi_g - 1, hi_g, hi_g + 1}
        cells += [(i, j) for j in guesses if 0 <= j < rs.n_d]
    rs.evaluate(cells)
    rs.coarse([i for i in others if not rs.positive(i)], stride)
    rs.bisect(others)
    return rs.closed, rs.solver.lp_count


def _worker(args: tuple[ObjectProfile, float, Friction, np.ndarray, np.ndarray, int]
            ) -> tuple[np.ndarray, int]:
    return _rows_closed(*args)


POOL_MIN_POINTS = 60_000   # below this, forking costs more than the second core gains


def default_workers(points: int) -> int:
    """Worker processes for a map of ``points`` grid points: both cores (at most 2) for
    large maps, this process alone for small ones (bench/bench_fc_map.py: break-even near
    200 x 200)."""
    if points < POOL_MIN_POINTS:
        return 1
    return max(1, min(2, os.cpu_count() or 1))


def force_closure_map(profile: ObjectProfile, alpha_rad: float, friction: Friction,
                      theta_rad: np.ndarray, delta_m: np.ndarray, *, stride: int = 8,
                      workers: int | None = None, progress: bool = False,
                      pool: ProcessPoolExecutor | None = None) -> FcMap:
    """The force-closure map on the grid ``theta_rad`` x ``delta_m`` (fast, exact on the grid
    up to LP accuracy; see the module docstring).

    Args:
        workers: processes to split the rows over (default: :func:`default_workers`).
            ``1`` stays in this process (use that inside the daemon: the pool forks).
        progress: show a tqdm bar over row blocks.
        pool: an existing pool to reuse (its size is then taken as ``workers``).
    """
    t0 = time.perf_counter()
    theta = np.asarray(theta_rad, float)
    delta = np.asarray(delta_m, float)
    workers = default_workers(theta.size * delta.size) if workers is None else max(1, workers)
    if pool is not None:
        workers = max(1, getattr(pool, "_max_workers", workers))
    n_blocks = 1 if workers == 1 and not progress else max(workers * 4, 1)
    n_blocks = min(n_blocks, theta.size)
    # Contiguous blocks of rows: the rows between key rows are predicted from their neighbours.
    blocks = [b for b in np.array_split(np.arange(theta.size), n_blocks) if b.size]
    tasks = [(profile, alpha_rad, friction, theta[b], delta, stride) for b in blocks]
    closed = np.zeros((theta.size, delta.size), bool)
    lp_count = 0
    bar = tqdm(total=theta.size, unit="row", desc="force-closure map", disable=not progress,
               leave=False)
    try:
        if workers == 1:
            results = map(_worker, tasks)
            for b, (c, n) in zip(blocks, results):
                closed[b] = c
                lp_count += n
                bar.update(b.size)
        else:
            own = pool is None
            ex = pool or ProcessPoolExecutor(workers, mp_context=mp.get_context("fork"))
            try:
                for b, (c, n) in zip(blocks, ex.map(_worker, tasks)):
                    closed[b] = c
                    lp_count += n
                    bar.update(b.size)
            finally:
                if own:
                    ex.shutdown()
    finally:
        bar.close()
    return FcMap(theta, delta, closed, friction, lp_count, time.perf_counter() - t0)


def naive_map(profile: ObjectProfile, alpha_rad: float, friction: Friction,
              theta_rad: np.ndarray, delta_m: np.ndarray) -> FcMap:
    """The baseline: one LP per grid point, each with a freshly built clarabel solver."""
    t0 = time.perf_counter()
    closed = np.zeros((len(theta_rad), len(delta_m)), bool)
    n = 0
    for i, th in enumerate(theta_rad):
        for j, de in enumerate(delta_m):
            closed[i, j] = force_closure(contact_geometry(profile, alpha_rad, th, de),
                                         friction).closed
            n += 1
    return FcMap(np.asarray(theta_rad), np.asarray(delta_m), closed, friction, n,
                 time.perf_counter() - t0)


def reuse_map(profile: ObjectProfile, alpha_rad: float, friction: Friction,
              theta_rad: np.ndarray, delta_m: np.ndarray) -> FcMap:
    """One LP per grid point with one reused solver (the second baseline of the bench)."""
    t0 = time.perf_counter()
    solver = ForceClosureSolver()
    closed = np.zeros((len(theta_rad), len(delta_m)), bool)
    for i, th in enumerate(theta_rad):
        for j, de in enumerate(delta_m):
            closed[i, j] = solver.solve(contact_geometry(profile, alpha_rad, th, de),
                                        friction).closed
    return FcMap(np.asarray(theta_rad), np.asarray(delta_m), closed, friction,
                 closed.size, time.perf_counter() - t0)


def margin_map(profile: ObjectProfile, alpha_rad: float, friction: Friction,
               theta_rad: np.ndarray, delta_m: np.ndarray) -> np.ndarray:
    """Margins at every grid point, shape (n_theta, n_delta); -inf where invalid."""
    th, de = np.meshgrid(theta_rad, delta_m, indexing="ij")
    arr = contact_arrays(profile, alpha_rad, th.ravel(), de.ravel())
    return margins_for(arr, friction).reshape(th.shape)
