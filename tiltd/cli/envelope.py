"""CLI of ``tiltd robot envelope``: the robot's pickability envelope over a family of objects.

Thin: parsing and printing; the work is in :mod:`tiltd_sim.envelope` (imported in the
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
    env.add_argument("--bottom", type=_values, default=None, metavar="M",
                     help="bottom edges, m: a,b,c or lo:hi:n (default 0.15,0.19,0.23)")
    env.add_argument("--height", type=_values, default=None, metavar="M",
                     help="heights, m (default 0.05,0.076,0.10)")
    env.add_argument("--mass", type=_values, default=None, metavar="KG",
                     help="masses, kg (default 0.2,0.5)")
    env.add_argument("--mu-support", type=_values, default=None, metavar="MU",
                     help="friction at the supports (default 0.4)")
    env.add_argument("--mu-palm", type=_values, default=None, metavar="MU",
                     help="friction at the palm (default 0.8)")
    env.add_argument("--flare", type=_values, default=None, metavar="M",
                     help="top minus bottom edge, m; > 0 makes a frustum (default 0)")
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


@json_handler
def _robot_envelope(args: argparse.Namespace) -> int:
    from dataclasses import replace

    from tqdm import tqdm

    from tiltd.model.robot import load_robot
    from tiltd_sim.envelope import MODES, default_family, plot_envelope, run_envelope

    load_robot(args.robot)       # a bad robot file: its error here, not from inside the pool
    fam = default_family()
    for flag, key in (("bottom", "bottom_m"), ("height", "height_m"), ("mass", "mass_kg"),
                      ("mu_support", "mu_support"), ("mu_palm", "mu_palm"),
                      ("flare", "flare_m")):
        v = getattr(args, flag)
        if v is not None:
            fam = replace(fam, **{key: v})
    objects = fam.objects()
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
    print("| object | verdict | " + " | ".join(f"picks {m}" for m in modes) + " |")
    print("|---|---|" + "---|" * len(modes))
    for r in res["results"]:
        verdict = "pickable" if r["pickable"] else f"{r['limit']}: {r['reason']}"
        picks = " | ".join(f"{r['picks'][m]}/{res['trials']}" if m in r["picks"] else "-"
                           for m in modes)
        print(f"| {r['object']['name']} | {verdict} | {picks} |")
    if res["trials"] and res["accepted"]:
        print(f"accepted objects picked >= 90 % in {res['first_mode']}: "
              f"{res['accepted_picked_90pct']}/{res['accepted']}")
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
