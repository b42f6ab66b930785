"""Force-closure maps over a (theta, delta) grid, computed fast, and the naive baseline.

Owns :func:`force_closure_map` (the fast method), :func:`naive_map` (one LP per grid point, a
fresh solver each time: the baseline of bench/bench_fc_map.py) and :func:`margin_map` (every
grid point's margin, batched).

Why the fast method is exact on the grid. For a fixed theta the contacts A and B and all
normals are fixed and only C slides along the edge, ``C = C0 + delta e``. If internal forces
f1 at delta1 and f2 at delta2 have friction reserves >= t, a positive combination of them is
an internal force at any delta between, with reserve >= t (the moment of the C force varies
with delta through its normal component ``cross2(e, f_C) = f_nC >= 0`` only). So the margin
is quasi-concave in delta, and each row's force-closure set is one interval. Per row the map
(1) drops points that fail cheap necessary conditions (:func:`necessary_mask`), (2) solves
the LP on every ``stride``-th point, (3) finds the interval's ends by bisection between a
negative and a positive sample, or, when no sample is positive, searches the two cells around
the best sample (unimodality). All LPs of a stage are batched (``BatchSolver``), and rows are
split across worker processes (``workers``, fork start method).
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
    MARGIN_TOL, BatchSolver, ForceClosureSolver, Friction, force_closure, margins_for,
)
from tiltd.mechanics.geometry import contact_arrays, contact_geometry, cross2, perp
from tiltd.mechanics.objects import ObjectProfile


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


@dataclass(slots=True)
class _Row:
    lo: int                 # first index that passes the necessary conditions
    hi: int                 # last one
    samples: list[int]
    closed: np.ndarray      # (n_delta,) result


def _rows_closed(profile: ObjectProfile, alpha_rad: float, friction: Friction,
                 theta: np.ndarray, delta: np.ndarray, stride: int) -> tuple[np.ndarray, int]:
    """The staged interval search for a block of rows; returns (closed, number of LPs)."""
    solver = BatchSolver()
    n_t, n_d = theta.size, delta.size
    th, de = np.meshgrid(theta, delta, indexing="ij")
    arr = contact_arrays(profile, alpha_rad, th.ravel(), de.ravel())
    mu = friction.as_array()
    need = arr.valid & necessary_mask(arr.points, arr.normals, mu)
    need = need.reshape(n_t, n_d)
    pts = arr.points.reshape(n_t, n_d, 3, 2)
    nrm = arr.normals.reshape(n_t, n_d, 3, 2)
    known: dict[tuple[int, int], float] = {}

    def evaluate(cells: list[tuple[int, int]]) -> None:
        todo = [c for c in dict.fromkeys(cells) if c not in known]
        lp = [c for c in todo if need[c]]
        for c in todo:
            if not need[c]:
                known[c] = -np.inf
        if lp:
            ii = np.array([c[0] for c in lp])
            jj = np.array([c[1] for c in lp])
            vals = solver.margins(pts[ii, jj], nrm[ii, jj], mu[None, :])
            known.update(zip(lp, vals.tolist()))

    rows: list[_Row] = []
    for i in range(n_t):
        idx = np.flatnonzero(need[i])
        closed = np.zeros(n_d, bool)
        if idx.size == 0:
            rows.append(_Row(-1, -1, [], closed))
            continue
        lo, hi = int(idx[0]), int(idx[-1])
        samples = sorted(set(range(lo, hi + 1, stride)) | {hi})
        rows.append(_Row(lo, hi, samples, closed))
    # Stage 1: coarse samples (evaluated by LP even where pruned inside [lo, hi]: the
    # unimodal search below needs values, not only signs).
    cells = [(i, j) for i, r in enumerate(rows) for j in r.samples]
    for c in cells:
        if not need[c]:
            need[c] = arr.valid.reshape(n_t, n_d)[c]
    evaluate(cells)
    # Stage 2: per row, bracket the interval's ends or the cells around the best sample.
    brackets: list[tuple[int, int, int, bool]] = []   # (row, negative j, positive j, is_left)
    scan: list[tuple[int, int]] = []
    for i, r in enumerate(rows):
        if not r.samples:
            continue
        vals = np.array([known[(i, j)] for j in r.samples])
        pos = np.flatnonzero(vals > MARGIN_TOL)
        if pos.size:
            first, last = r.samples[pos[0]], r.samples[pos[-1]]
            r.closed[first:last + 1] = True
            if pos[0] > 0:
                brackets.append((i, r.samples[pos[0] - 1], first, True))
            if pos[-1] < len(r.samples) - 1:
                brackets.append((i, r.samples[pos[-1] + 1], last, False))
            continue
        best = vals.max()
        if not np.isfinite(best):
            continue
        for k in np.flatnonzero(vals >= best - 1e-12):
            a = r.samples[max(k - 1, 0)]
            b = r.samples[min(k + 1, len(r.samples) - 1)]
            scan += [(i, j) for j in range(a + 1, b) if j not in r.samples]
    evaluate(scan)
    for c in scan:
        if known[c] > MARGIN_TOL:
            rows[c[0]].closed[c[1]] = True
    # Stage 3: bisection rounds, every open bracket advanced in one batch per round.
    while brackets:
        mids = [(i, (neg + pos) // 2) for i, neg, pos, _ in brackets if abs(pos - neg) > 1]
        evaluate(mids)
        nxt = []
        for i, neg, pos, left in brackets:
            if abs(pos - neg) <= 1:
                continue
            mid = (neg + pos) // 2
            if known[(i, mid)] > MARGIN_TOL:
                lo_j, hi_j = (mid, pos) if left else (pos, mid)
                rows[i].closed[lo_j:hi_j + 1] = True
                nxt.append((i, neg, mid, left))
            else:
                nxt.append((i, mid, pos, left))
        brackets = nxt
    return np.stack([r.closed for r in rows]), solver.lp_count


def _worker(args: tuple[ObjectProfile, float, Friction, np.ndarray, np.ndarray, int]
            ) -> tuple[np.ndarray, int]:
    return _rows_closed(*args)


def default_workers() -> int:
    """Worker processes used by maps: both cores of the target machine, at most."""
    return max(1, min(2, os.cpu_count() or 1))


def force_closure_map(profile: ObjectProfile, alpha_rad: float, friction: Friction,
                      theta_rad: np.ndarray, delta_m: np.ndarray, *, stride: int = 8,
                      workers: int | None = None, progress: bool = False,
                      pool: ProcessPoolExecutor | None = None) -> FcMap:
    """The force-closure map on the grid ``theta_rad`` x ``delta_m`` (fast, exact on the grid
    up to LP accuracy; see the module docstring).

    Args:
        workers: processes to split the rows over (default: up to 2). ``1`` stays in this
            process (use that inside the daemon: the pool forks).
        progress: show a tqdm bar over row blocks.
        pool: an existing pool to reuse (its size is then taken as ``workers``).
    """
    t0 = time.perf_counter()
    theta = np.asarray(theta_rad, float)
    delta = np.asarray(delta_m, float)
    workers = default_workers() if workers is None else max(1, workers)
    if pool is not None:
        workers = max(1, getattr(pool, "_max_workers", workers))
    n_blocks = 1 if workers == 1 and not progress else max(workers * 4, 1)
    n_blocks = min(n_blocks, theta.size)
    # Interleave rows across blocks so that each block gets a fair share of hard rows.
    blocks = [np.arange(k, theta.size, n_blocks) for k in range(n_blocks)]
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
