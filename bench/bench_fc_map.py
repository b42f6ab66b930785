"""Force-closure map timing: the fast map against a naive one-LP-at-a-time baseline.

Prints, for 50^2, 100^2, 200^2 and 400^2 grids (yoga block, 90 deg supports, mu_A = mu_B =
0.1, mu_C = 0.1): the fast map (interval search, batched clarabel, 2 processes and 1),
and the naive baseline (a fresh clarabel solver per grid point). The naive map is run in
full up to --full-naive-max points per side and timed on a random sample of grid points
beyond (marked "sampled": per-LP time x grid size). Both maps are compared where both ran.

    python bench/bench_fc_map.py [--repeat 3] [--full-naive-max 100] [--sample 2000]
"""

from __future__ import annotations

import argparse
import os
import statistics
import time

import numpy as np

from tiltd.mechanics.force_closure import Friction, force_closure
from tiltd.mechanics.geometry import contact_geometry
from tiltd.mechanics.maps import force_closure_map, grid_axes, naive_map, reuse_map
from tiltd.model.objects import get_object


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", default="50,100,200,400")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--full-naive-max", type=int, default=100)
    ap.add_argument("--sample", type=int, default=2000)
    args = ap.parse_args()
    obj = get_object("yoga-block")
    alpha = np.pi / 2
    fr = Friction(0.1, 0.1, 0.1)
    rng = np.random.default_rng(0)
    print(f"object {obj.name}, alpha 90 deg, mu = (0.1, 0.1, 0.1); median of {args.repeat}; "
          f"load average {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores")
    print(f"{'grid':>8} {'fast 2p (s)':>12} {'fast 1p (s)':>12} {'LPs':>7} {'naive (s)':>10} "
          f"{'reuse (s)':>10} {'naive/fast':>10}  note (ratio: naive / the faster fast column)")
    for n in [int(v) for v in args.sizes.split(",")]:
        th, de = grid_axes(obj, n)
        t2 = [force_closure_map(obj, alpha, fr, th, de, workers=2).elapsed_s
              for _ in range(args.repeat)]
        runs1 = [force_closure_map(obj, alpha, fr, th, de, workers=1)
                 for _ in range(args.repeat)]
        t1 = [r.elapsed_s for r in runs1]
        fast = runs1[0]
        if n <= args.full_naive_max:
            naive = naive_map(obj, alpha, fr, th, de)
            reuse = reuse_map(obj, alpha, fr, th, de)
            t_naive, t_reuse = naive.elapsed_s, reuse.elapsed_s
            same = np.array_equal(naive.closed, fast.closed) and np.array_equal(
                reuse.closed, fast.closed)
            note = f"full; maps identical: {same}"
        else:
            ii = rng.integers(0, n, args.sample)
            jj = rng.integers(0, n, args.sample)
            t0 = time.perf_counter()
            for i, j in zip(ii, jj):
                force_closure(contact_geometry(obj, alpha, th[i], de[j]), fr)
            t_naive = (time.perf_counter() - t0) / args.sample * n * n
            t_reuse = float("nan")
            note = f"naive sampled on {args.sample} points"
        best = min(statistics.median(t2), statistics.median(t1))
        print(f"{n:>4}^2 {statistics.median(t2):>12.3f} {statistics.median(t1):>12.3f} "
              f"{fast.lp_count:>7d} "
              f"{t_naive:>10.2f} {t_reuse:>10.2f} {t_naive / best:>10.1f}  {note}")


def single_calls(repeat: int = 2000) -> None:
    """Per-call times of the functions the pick calls one configuration at a time."""
    from tiltd.mechanics.force_closure import ForceClosureSolver
    from tiltd.mechanics.mobility import mobility_at_target
    from tiltd.mechanics.modes import classify
    from tiltd.mechanics.plan_report import make_plan

    obj = get_object("yoga-block")
    alpha = np.pi / 2
    fr = Friction(0.1, 0.1, 0.2)
    solver = ForceClosureSolver()
    g = contact_geometry(obj, alpha, 0.5, 0.03)
    cases = [
        ("contact_geometry", lambda: contact_geometry(obj, alpha, 0.5, 0.03), repeat),
        ("ForceClosureSolver.solve (reused)", lambda: solver.solve(g, fr), repeat),
        ("force_closure (fresh solver)", lambda: force_closure(g, fr), repeat // 4),
        ("modes.classify", lambda: classify(obj, alpha, fr, 0.07), repeat // 4),
        ("mobility_at_target", lambda: mobility_at_target(obj, alpha, 1.0), repeat // 4),
        ("make_plan (best path)", lambda: make_plan(obj, alpha, fr), 5),
    ]
    print("\nsingle calls (yoga block, 90 deg, mu = (0.1, 0.1, 0.2))")
    print(f"{'call':>36} {'median (us)':>12} {'p99 (us)':>10} {'n':>6}")
    for name, fn, n in cases:
        ts = []
        for _ in range(n):
            t0 = time.perf_counter_ns()
            fn()
            ts.append(time.perf_counter_ns() - t0)
        ts_us = np.array(ts) / 1e3
        print(f"{name:>36} {np.median(ts_us):>12.1f} {np.percentile(ts_us, 99):>10.1f} {n:>6}")


if __name__ == "__main__":
    main()
    single_calls()
