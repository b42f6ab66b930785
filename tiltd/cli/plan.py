"""``tiltd plan``: force-closure maps, the secure tilt path, the mode; ``tiltd plan point``.

A thin front over ``tiltd.mechanics``; the heavy imports happen inside the handlers so that
``tiltd --help`` stays fast.
"""

from __future__ import annotations

import argparse
import math
import time
from typing import Any

from tiltd.cli.common import (
    add_json_option,
    dumps,
    emit_json,
    json_handler,
    output_file,
    positive_int,
    usage_error,
)


def _floats(text: str) -> list[float]:
    try:
        values = [float(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected numbers separated by commas, got {text!r}")
    if not values or any(v < 0 or not math.isfinite(v) for v in values):
        raise argparse.ArgumentTypeError(f"expected non-negative numbers, got {text!r}")
    return values


def _common(p: argparse.ArgumentParser, many_mu_c: bool, inherit: bool = False) -> None:
    """Options shared by ``plan`` and ``plan point``. With ``inherit`` (the point parser) the
    defaults are suppressed, so values given before ``point`` are kept."""

    def d(value: object) -> object:
        return argparse.SUPPRESS if inherit else value

    p.add_argument("--object", default=d("yoga-block"),
                   help="catalogue name (default yoga-block)")
    p.add_argument("--catalogue", action="append", default=d(None), metavar="FILE",
                   help="a catalogue file over the packaged one (repeatable)")
    p.add_argument("--support-angle", type=float, default=d(90.0), metavar="DEG",
                   help="angle between the supports (default 90)")
    p.add_argument("--mu-a", type=float, default=d(None), help="friction at A (default: catalogue)")
    p.add_argument("--mu-b", type=float, default=d(None), help="friction at B (default: catalogue)")
    if many_mu_c:
        p.add_argument("--mu-c", type=_floats, default=d(None), metavar="X[,X...]",
                       help="friction at C, one map per value (default: catalogue)")
    else:
        p.add_argument("--mu-c", type=float, default=d(None), help="friction at C")


def register(subparsers: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    plan = subparsers.add_parser(
        "plan", help="force-closure maps and a secure tilt path", allow_abbrev=False,
        description="Force-closure maps over (theta, delta), the initial tilting mode and a "
                    "straight tilt path inside the force-closure set (paper, Sec. Planning).")
    _common(plan, many_mu_c=True)
    plan.add_argument("--grid", type=positive_int, default=200,
                      help="grid points per axis, at least 3 (default 200)")
    plan.add_argument("--delta0", type=float, default=None, metavar="M",
                      help="initial palm contact (m); with --theta1: check this path only; "
                           "alone: search the target for it")
    plan.add_argument("--theta1", type=float, default=None, metavar="DEG",
                      help="target tilt (deg); alone: search the initial contact for it")
    plan.add_argument("--delta0-range", type=_floats, default=None, metavar="LO,HI",
                      help="allowed initial palm contacts (m) for the search")
    plan.add_argument("--theta1-range", type=_floats, default=None, metavar="LO,HI",
                      help="allowed target tilts (deg) for the search")
    plan.add_argument("--workers", type=positive_int, default=None,
                      help="processes (default: 2 from 60000 grid points, else 1)")
    plan.add_argument("--plot", default=None, metavar="FILE.png", type=output_file,
                      help="write the figure (force-closure regions shaded, the path)")
    add_json_option(plan, "write maps and path as JSON to FILE (stdout without FILE)")
    plan.add_argument("--no-progress", action="store_true", help="no progress bar")
    plan.set_defaults(handler=run_plan)
    sub = plan.add_subparsers(dest="plan_command", metavar="point")
    point = sub.add_parser("point", help="the verdict and margin of one configuration (JSON)",
                           allow_abbrev=False)
    _common(point, many_mu_c=False, inherit=True)
    point.add_argument("--theta", type=float, required=True, metavar="DEG", help="tilt")
    point.add_argument("--delta", type=float, required=True, metavar="M", help="palm contact")
    point.add_argument("--palm-normal", type=float, default=None, metavar="DEG",
                       help="palm normal at C for the mobility test (delta = 0 only)")
    point.set_defaults(handler=run_point)


def _setup(args: argparse.Namespace) -> tuple[Any, float, float, float]:
    from tiltd.model.objects import get_object

    obj = get_object(args.object, catalogues=args.catalogue or ())
    if not 0.0 < args.support_angle <= 90.0:
        raise usage_error(f"--support-angle: expected 0 < DEG <= 90, got {args.support_angle}")
    mu_a = obj.mu_support if args.mu_a is None else args.mu_a
    mu_b = obj.mu_support if args.mu_b is None else args.mu_b
    for name, v in (("--mu-a", mu_a), ("--mu-b", mu_b)):
        if v < 0 or not math.isfinite(v):
            raise usage_error(f"{name}: expected a number >= 0, got {v}")
    return obj, math.radians(args.support_angle), mu_a, mu_b


@json_handler
def run_plan(args: argparse.Namespace) -> int:
    """Maps for each mu_C, the mode, the path; text to stdout, optional JSON and figure.
    Exit 0 with a secure path, 1 without."""
    import numpy as np

    from tiltd.errors import PlanningError
    from tiltd.mechanics.force_closure import Friction
    from tiltd.mechanics.geometry import theta_range_rad
    from tiltd.mechanics.maps import force_closure_map, grid_axes
    from tiltd.mechanics.plan_report import PlanReport, make_plan

    t0 = time.perf_counter()
    obj, alpha, mu_a, mu_b = _setup(args)
    mu_cs = args.mu_c if args.mu_c is not None else [obj.mu_palm]
    if args.grid < 3:
        raise usage_error("--grid must be at least 3")
    theta_max = theta_range_rad(obj, alpha)
    th, de = grid_axes(obj, args.grid, args.grid, theta_max)
    est = " (estimated dimensions)" if obj.estimate else ""
    print(f"object {obj.name}{est}: bottom {obj.bottom_m} m, top {obj.top_m} m, "
          f"height {obj.height_m} m; supports at {args.support_angle:g} deg; "
          f"mu_A {mu_a:g}, mu_B {mu_b:g}")
    maps = {}
    for mu_c in mu_cs:
        fmap = force_closure_map(obj, alpha, Friction(mu_a, mu_b, mu_c), th, de,
                                 workers=args.workers,
                                 progress=not args.no_progress and args.grid >= 300)
        maps[f"{mu_c:g}"] = fmap
        print(f"map mu_C={mu_c:g}: {args.grid}x{args.grid}, "
              f"{100 * fmap.closed.mean():.1f} % in force closure "
              f"({fmap.elapsed_s:.3f} s, {fmap.lp_count} LPs)")
    mu_plan = min(mu_cs)       # the smallest region: a path inside it is inside all others
    fr = Friction(mu_a, mu_b, mu_plan)
    report: PlanReport | None = None
    error = ""
    try:
        report = make_plan(obj, alpha, fr, delta0_m=args.delta0,
                           theta1_rad=None if args.theta1 is None else math.radians(args.theta1),
                           theta_target_deg=_pair(args.theta1_range, "--theta1-range"),
                           delta_initial_m=_pair(args.delta0_range, "--delta0-range"))
    except PlanningError as exc:
        error = str(exc)
    plan = None if report is None else report.plan
    result: dict[str, Any] = {
        "object": obj.to_dict(), "support_angle_deg": args.support_angle,
        "mu_a": mu_a, "mu_b": mu_b, "mu_c": mu_cs,
        "theta_deg": [float(v) for v in np.degrees(th)], "delta_m": [float(v) for v in de],
        "maps": {k: m.to_lists() for k, m in maps.items()},
        "path": [], "mode": None,
    }
    if report is None or plan is None:
        print(f"no secure path: {error}")
    else:
        mode, mob = report.mode, report.mobility
        verdict = "secure" if plan.secure else "NOT secure"
        print(f"path (mu_C={mu_plan:g}): initial theta 0 deg, delta {plan.delta0_m:.4f} m -> "
              f"target theta {math.degrees(plan.theta1_rad):.1f} deg, delta 0 m: {verdict}, "
              f"min margin {plan.min_margin:.4f} over {len(plan.margins)} samples")
        force = (f"palm force >= {mode.palm_force_n:.2f} N" if mode.three_contact_feasible
                 else "infeasible")
        print(f"initial tilting mode {mode.mode.value}: wedged between B and C: "
              f"{'yes' if mode.wedged else 'no'}; three-contact tilting: {force}")
        side = "below" if mob.restrained_side < 0 else "above"
        print(f"at the target, palm tangent to the edge (normal "
              f"{math.degrees(mob.palm_normal_rad):.1f} deg): ungrasp "
              f"{'possible' if mob.ungrasp_possible else 'not possible'}; critical palm normal "
              f"{math.degrees(mob.critical_palm_normal_rad):.1f} deg (restrained {side} it)")
        full = report.to_dict()
        result.update(path=plan.to_dict()["path"], mode=mode.mode.value,
                      mode_analysis=full["mode"], plan=full["plan"],
                      mobility=full["mobility"], plan_mu_c=mu_plan)
    if error:
        result["path_error"] = error
    if args.plot:
        from tiltd.mechanics.plot import plot_planning

        mode_text = "" if report is None else f", initial mode {report.mode.mode.value}"
        plot_planning(maps, plan, args.plot,
                      f"{obj.name}, supports {args.support_angle:g} deg, "
                      f"$\\mu_A$={mu_a:g}, $\\mu_B$={mu_b:g}{mode_text}")
        print(f"figure written to {args.plot}")
    result["elapsed_s"] = time.perf_counter() - t0
    written = emit_json(args, result)
    if written is not None:
        print(f"JSON written to {written}")
    print(f"elapsed {result['elapsed_s']:.2f} s")
    return 0 if plan is not None and plan.secure else 1


def run_point(args: argparse.Namespace) -> int:
    """Verdict, margin and contact geometry of one configuration, as JSON on stdout."""
    from tiltd.mechanics.force_closure import Friction, force_closure, holding_force
    from tiltd.mechanics.geometry import contact_geometry
    from tiltd.mechanics.modes import classify

    obj, alpha, mu_a, mu_b = _setup(args)
    mu_c = obj.mu_palm if args.mu_c is None else args.mu_c
    if isinstance(mu_c, list):       # given before "point", parsed by the plan parser
        mu_c = mu_c[0]
    fr = Friction(mu_a, mu_b, mu_c)
    geom = contact_geometry(obj, alpha, math.radians(args.theta), args.delta)
    res = force_closure(geom, fr)
    out: dict[str, Any] = {
        "object": obj.name, "theta_deg": args.theta, "delta_m": args.delta,
        "support_angle_deg": args.support_angle, "mu_a": mu_a, "mu_b": mu_b, "mu_c": mu_c,
        "valid": geom.valid, "closed": res.closed,
        "margin": res.margin if math.isfinite(res.margin) else None,
        "status": res.status, "internal_force": res.internal_force.tolist(),
        "holding_force_n": _finite(holding_force(geom, fr, obj.mass_kg)),
        "geometry": geom.to_dict(),
    }
    if geom.valid:
        out["mode"] = classify(obj, alpha, fr, args.delta, math.radians(args.theta)).to_dict()
        out["mode"]["palm_force_n"] = _finite(out["mode"]["palm_force_n"])
    if args.delta == 0.0 and geom.valid:
        from tiltd.mechanics.mobility import mobility_at_target

        phi = None if args.palm_normal is None else math.radians(args.palm_normal)
        mob = mobility_at_target(obj, alpha, math.radians(args.theta), phi).to_dict()
        mob["depth"] = _finite(mob["depth"])
        out["mobility"] = mob
    print(dumps(out))
    return 0


def _pair(values: list[float] | None, option: str) -> tuple[float, float] | None:
    if values is None:
        return None
    if len(values) != 2 or values[0] > values[1]:
        raise usage_error(f"{option}: expected LO,HI with LO <= HI, got {values}")
    return (values[0], values[1])


def _finite(x: object) -> object:
    return x if not isinstance(x, float) or math.isfinite(x) else None
