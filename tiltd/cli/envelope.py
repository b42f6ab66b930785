"""CLI of ``tiltd robot envelope`` (the robot's pickability envelope over a family of objects)
and ``tiltd robot design`` (the search for a robot variant with a larger one).

Thin: parsing and printing; the work is in :mod:`tiltd_sim.envelope` and
:mod:`tiltd.control.design_search` (imported in the
handler; matplotlib only for ``--plot``).
"""

from __future__ import annotations

import argparse
import math
import sys
from typing import Any

from tiltd.cli.common import (
    add_json_option,
    emit_json,
    input_file,
    json_handler,
    nonnegative_int,
    output_file,
    positive_float,
    positive_int,
)


def _values(text: str) -> tuple[float, ...]:
    """``a,b,c`` (values) or ``lo:hi:n`` (n evenly spaced values), all finite and >= 0."""
    try:
        if ":" in text:
            lo, hi, n = text.split(":")
            k = int(n)
            if k < 1:
                raise ValueError
            vals = tuple(float(lo) + (float(hi) - float(lo)) * i / max(1, k - 1)
                         for i in range(k))
        else:
            vals = tuple(float(v) for v in text.split(",") if v.strip())
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"expected numbers a,b,c or lo:hi:n, got {text!r}") from None
    if not vals or any(not math.isfinite(v) or v < 0 for v in vals):
        raise argparse.ArgumentTypeError(f"expected finite numbers >= 0, got {text!r}")
    return vals


def _names(text: str) -> tuple[str, ...]:
    """``a,b,c``: names of design parameters (checked against the search's box)."""
    from tiltd.control.design_search import BOX
    names = tuple(n.strip() for n in text.split(",") if n.strip())
    bad = [n for n in names if n not in BOX]
    if not names or bad:
        raise argparse.ArgumentTypeError(f"expected names from {sorted(BOX)}, got {text!r}")
    return names


def _box(text: str) -> tuple[str, float, float]:
    """``name=lo:hi``: a search range."""
    from tiltd.control.design_search import BOX
    try:
        name, rng = text.split("=")
        lo, hi = (float(v) for v in rng.split(":"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected NAME=LO:HI, got {text!r}") from None
    if name not in BOX or not (math.isfinite(lo) and math.isfinite(hi) and lo < hi):
        raise argparse.ArgumentTypeError(
            f"expected NAME=LO:HI with NAME from {sorted(BOX)} and LO < HI, got {text!r}")
    return name, lo, hi


def _share(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        v = math.nan
    if not 0.0 <= v <= 1.0:
        raise argparse.ArgumentTypeError(f"expected a number in [0, 1], got {text!r}")
    return v


def add_family_options(p: argparse.ArgumentParser) -> None:
    """The family of objects (``robot envelope``, ``robot design``): a file, then flags."""
    p.add_argument("--family", type=input_file, default=None, metavar="FILE.toml",
                   help="the family as a [family] table (keys as the flags below, in SI "
                        "units: bottom_m, height_m, mass_kg, mu_support, mu_palm, flare_m, "
                        "depth_m); flags given as well override its keys")
    p.add_argument("--bottom", type=_values, default=None, metavar="M",
                   help="bottom edges, m: a,b,c or lo:hi:n (default 0.15,0.19,0.23)")
    p.add_argument("--height", type=_values, default=None, metavar="M",
                   help="heights, m (default 0.05,0.076,0.10)")
    p.add_argument("--mass", type=_values, default=None, metavar="KG",
                   help="masses, kg (default 0.2,0.5)")
    p.add_argument("--mu-support", type=_values, default=None, metavar="MU",
                   help="friction at the supports (default 0.4)")
    p.add_argument("--mu-palm", type=_values, default=None, metavar="MU",
                   help="friction at the palm (default 0.8)")
    p.add_argument("--flare", type=_values, default=None, metavar="M",
                   help="top minus bottom edge, m; > 0 makes a frustum (default 0)")


def family_objects(args: argparse.Namespace) -> list[Any]:
    """The objects of the family the options of :func:`add_family_options` describe."""
    from dataclasses import replace

    from tiltd_sim.envelope import default_family, load_family

    fam = load_family(str(args.family)) if args.family else default_family()
    for flag, key in (("bottom", "bottom_m"), ("height", "height_m"), ("mass", "mass_kg"),
                      ("mu_support", "mu_support"), ("mu_palm", "mu_palm"),
                      ("flare", "flare_m")):
        v = getattr(args, flag)
        if v is not None:
            fam = replace(fam, **{key: v})
    return fam.objects()


def register(subparsers: Any) -> None:
    """Adds ``envelope`` to the ``robot`` group (made by :mod:`tiltd.cli.pick`)."""
    robot = subparsers.choices["robot"]
    # the robot group's own subparsers action (argparse keeps it among the parser's actions)
    rs = next(a for a in robot._actions if isinstance(a, argparse._SubParsersAction))
    env = rs.add_parser(
        "envelope", help="which objects the robot can pick: verdicts and simulated picks "
                         "over a family of prisms and frusta (needs tiltd[sim])")
    env.add_argument("--robot", default="default",
                     help="robot description: packaged name or TOML path (default: default)")
    add_family_options(env)
    env.add_argument("--support-angle", type=positive_float, default=90.0, metavar="DEG",
                     help="angle between the supports, degrees (default 90)")
    env.add_argument("--trials", type=nonnegative_int, default=10,
                     help="picks per accepted object and tilt mode (default 10; 0: verdicts "
                          "only)")
    env.add_argument("--seed", type=nonnegative_int, default=0,
                     help="trial i uses seed + i (default 0)")
    env.add_argument("--mode", action="append", choices=("motion-force", "motion"),
                     default=None, help="tilt modes to simulate (repeatable; default both)")
    env.add_argument("--workers", type=positive_int, default=None,
                     help="processes (default: all cores)")
    env.add_argument("--plot", type=output_file, default=None, metavar="FILE.png",
                     help="write the chart (needs tiltd[plot])")
    add_json_option(env, "write the envelope as JSON to FILE (stdout without FILE)")
    env.set_defaults(handler=_robot_envelope)

    des = rs.add_parser(
        "design", help="search robot variants (linkage, tail, arc, tuck) for the largest "
                       "share of a family the verdict accepts; writes the best as a robot file")
    des.add_argument("--robot", default="default",
                     help="the robot to start from: packaged name or TOML path (default: "
                          "default)")
    add_family_options(des)
    des.add_argument("--support-angle", type=positive_float, default=90.0, metavar="DEG",
                     help="angle between the supports, degrees (default 90)")
    des.add_argument("--vary", type=_names, default=None, metavar="P,P,...",
                     help="the numbers to search (default "
                          "base_x,base_z,pin_r,pin_deg,tail_m,arc_to_deg,turn_deg,lower_deg,"
                          "bump_rad; also arc_radius_m, mount_deg, x_deg, flush_deg); the others "
                          "stay the start robot's")
    des.add_argument("--box", action="append", default=[], type=_box, metavar="P=LO:HI",
                     help="search P within [LO, HI] instead of its default range "
                          "(repeatable)")
    des.add_argument("--reference", default="yoga-block", metavar="OBJECT",
                     help="catalogue object whose slam pose fits the crank's length "
                          "(default yoga-block)")
    des.add_argument("--catalogue", action="append", default=[], metavar="FILE",
                     help="catalogue file for --reference (repeatable)")
    des.add_argument("--samples", type=positive_int, default=64,
                     help="variants to score, the start robot first (default 64)")
    des.add_argument("--batch", type=positive_int, default=8,
                     help="variants per generation (default 8; the result depends on it, "
                          "not on --workers)")
    des.add_argument("--step", type=positive_float, default=0.06,
                     help="perturbation, fraction of each range (default 0.06)")
    des.add_argument("--explore", type=_share, default=0.25,
                     help="share of random variants after the first generation (default "
                          "0.25)")
    des.add_argument("--no-screen", action="store_true",
                     help="score every variant on the whole family (default: on one mass "
                          "per shape, the best --final variants on the whole family)")
    des.add_argument("--final", type=positive_int, default=4,
                     help="variants re-scored on the whole family after a screened search "
                          "(default 4)")
    des.add_argument("--seed", type=nonnegative_int, default=0, help="(default 0)")
    des.add_argument("--workers", type=positive_int, default=None,
                     help="processes (default: all cores)")
    des.add_argument("--name", default=None,
                     help="the variant's robot name (default: the output file's stem)")
    des.add_argument("--out", type=output_file, default=None, metavar="FILE.toml",
                     help="write the best variant as a robot file")
    add_json_option(des, "write the search (settings, start, best, every variant) as JSON")
    des.set_defaults(handler=_robot_design)


@json_handler
def _robot_envelope(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from tiltd.model.robot import load_robot
    from tiltd_sim.envelope import MODES, plot_envelope, run_envelope

    load_robot(args.robot)       # a bad robot file: its error here, not from inside the pool
    objects = family_objects(args)
    bar = tqdm(total=len(objects), file=sys.stderr, desc="objects")

    def progress(row: dict[str, Any]) -> None:
        bar.update(1)
        bar.set_postfix_str(f"{row['object']['name']}: "
                            f"{'ok' if row['pickable'] else row['limit']}")

    try:
        res = run_envelope(objects, robot=args.robot, support_angle_deg=args.support_angle,
                           trials=args.trials, seed=args.seed,
                           modes=tuple(args.mode or MODES), workers=args.workers,
                           progress=progress)
    finally:
        bar.close()
    print(f"robot {res['robot']} at {res['support_angle_deg']:g} deg: {res['accepted']}/"
          f"{res['objects']} objects accepted ({100 * res['accepted_share']:.0f} %)")
    modes = res["modes"]
    print("| object | verdict | " + " | ".join(f"picks {m}" for m in modes)
          + " | failed trials |")
    print("|---|---|" + "---|" * len(modes) + "---|")
    for r in res["results"]:
        verdict = "pickable" if r["pickable"] else f"{r['limit']}: {r['reason']}"
        if r["pickable"] and r.get("plan"):
            verdict += f" (pivot {r['plan']['tilt_pivot']})"
        picks = " | ".join(f"{r['picks'][m]}/{res['trials']}" if m in r["picks"] else "-"
                           for m in modes)
        failed = "; ".join(f"{m}: " + ", ".join(f"{n} {k}" for k, n in kinds.items())
                           for m, kinds in r.get("failure_kinds", {}).items() if kinds)
        print(f"| {r['object']['name']} | {verdict} | {picks} | {failed or '-'} |")
    if res["trials"] and res["accepted"]:
        print(f"accepted objects picked >= 90 % in {res['first_mode']}: "
              f"{res['accepted_picked_90pct']}/{res['accepted']} (failing: "
              f"{100 * res['accepted_failing_share']:.0f} %)")
        if res.get("failure_kinds"):
            print(f"failed trials of accepted objects in {res['first_mode']}: " + ", ".join(
                f"{k} {n}" for k, n in res["failure_kinds"].items()))
    if res["limits"]:
        print("limits ruling objects out: " + ", ".join(
            f"{k} {v}" for k, v in res["limits"].items()))
    if res["speed_x_real_time_per_core"] is not None:
        print(f"simulated {res['sim_s']:.0f} s in {res['trial_cpu_s']:.0f} s of trial CPU time "
              f"({res['speed_x_real_time_per_core']:.1f}x real time per core); wall "
              f"{res['wall_s']:.0f} s on {res['workers']} workers")
    if args.plot:
        plot_envelope(res, args.plot)
        print(f"chart: {args.plot}")
    emit_json(args, res)
    return 0


@json_handler
def _robot_design(args: argparse.Namespace) -> int:
    import os
    from pathlib import Path

    from tqdm import tqdm

    from tiltd.control.design_search import (
        DEFAULT_VARY,
        SearchSpec,
        describe_change,
        screen_objects,
        search,
        start_params,
        write_variant,
    )
    from tiltd.model.objects import get_object
    from tiltd.model.robot import load_robot

    base = load_robot(args.robot)
    objects = family_objects(args)
    ref = get_object(args.reference, catalogues=args.catalogue)
    name = args.name or (Path(args.out).stem if args.out else f"{base.name}-design")
    spec = SearchSpec(args.robot, tuple(objects), ref, math.radians(args.support_angle),
                      tuple(args.vary or DEFAULT_VARY), tuple(args.box), name)
    workers = args.workers or os.cpu_count() or 1
    scored = len(objects) if args.no_screen else len(screen_objects(objects))
    bar = tqdm(total=args.samples, file=sys.stderr, desc="variants")

    def progress(r: dict[str, Any], best: dict[str, Any]) -> None:
        bar.update(1)
        bar.set_postfix_str(f"best {best['accepted']}/{scored}"
                            + ("" if scored == len(objects) else " (one mass per shape)"))

    try:
        res = search(spec, samples=args.samples, batch=args.batch, seed=args.seed,
                     explore=args.explore, step=args.step, workers=workers,
                     screen=not args.no_screen, final=args.final, progress=progress)
    finally:
        bar.close()
    st, best = res["start"], res["best"]
    print(f"start {base.name}: {st['accepted']}/{st['objects']} accepted; limits "
          + (", ".join(f"{k} {v}" for k, v in st["limits"].items()) or "none"))
    print(f"best of {res['samples']} variants (#{best['index']}): {best['accepted']}/"
          f"{best['objects']} accepted ({100 * best['accepted_share']:.0f} %); limits "
          + (", ".join(f"{k} {v}" for k, v in best["limits"].items()) or "none"))
    for line in describe_change(start_params(base), best["x"], spec.vary) or ["no change"]:
        print("  " + line)
    if args.out:
        header = (f"A variant of robot {base.name} found by `tiltd robot design` (seed "
                  f"{args.seed}, {res['samples']} variants, reference object {ref.name}):\n"
                  f"the verdict accepts {best['accepted']}/{best['objects']} of the family "
                  f"(the start robot {st['accepted']}). Changes from {base.name}:\n"
                  + "\n".join("  " + ln for ln in describe_change(
                      start_params(base), best["x"], spec.vary) or ["none"])
                  + f"\nThe crank's length and the zero offsets are fitted to the slam on "
                    f"{ref.name}; [pick] is {base.name}'s without per-object tables.")
        write_variant(spec, best["x"], args.out, header,
                      f"variant of {base.name} from tiltd robot design")
        print(f"robot file: {args.out} (check it: tiltd robot envelope --robot {args.out} "
              "--trials 0)")
    emit_json(args, res)
    return 0
