"""The scene's solver settings against a finer reference: where a campaign stops changing.

Runs the same randomized trials (``tiltd_sim.campaign.run_campaign``, trial i on seed + i) at
the scene's default settings (``tiltd_sim.scene.ScenePhysics()``), at a finer reference (the
arc's capsules at half the spacing, 20 noslip iterations, the Newton tolerance at 1e-10) and at
any ``--try`` settings, then prints, per setting, the picks, the campaign's own speed (simulated
time over the trials' CPU time) and the largest per-trial difference from the reference of what
the campaign reports: the true tilt at the end of tilt, the end-of-tilt detection error, the
peak torques (tilt and whole pick) and the pick's duration. Prints figures only.

    python bench/bench_physics.py [--object yoga-block] [--object beverage-container]
        [--mode motion-force] [--trials 10] [--seed 0] [--support-angle 90]
        [--try NOSLIP,TOLERANCE,ARC_DEG ...] [--json]

``--try 10,1e-8,3``: ten noslip iterations at MuJoCo's default Newton tolerance;
``--try 0,1e-6,3``: no noslip pass (what it is for: resting contacts creep without it).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from typing import Any

METRICS = ("theta_achieved_deg", "eot_error_ms", "sim_s")


def _physics(spec: str) -> Any:
    from tiltd_sim.scene import ScenePhysics

    try:
        noslip, tol, arc = spec.split(",")
        return ScenePhysics(arc_step_rad=math.radians(float(arc)),
                            noslip_iterations=int(noslip), solver_tolerance=float(tol))
    except ValueError:
        raise SystemExit(f"--try {spec!r}: expected NOSLIP,TOLERANCE,ARC_DEG (e.g. 10,1e-8,3)")


def _label(ph: Any) -> str:
    return (f"noslip {ph.noslip_iterations}, tolerance {ph.solver_tolerance:g}, arc "
            f"{math.degrees(ph.arc_step_rad):g} deg")


def _diff(rec: list[dict[str, Any]], ref: list[dict[str, Any]]) -> dict[str, float | None]:
    out: dict[str, float | None] = {}
    for key in METRICS:
        d = [abs(a[key] - b[key]) for a, b in zip(rec, ref, strict=True)
             if a[key] is not None and b[key] is not None]
        out[key] = max(d) if d and not any(math.isnan(x) for x in d) else None
    for key in ("max_torque_tilt_nm", "max_torque_nm"):
        for m in sorted(ref[0][key]):
            out[f"{key}[{m}]"] = max(abs(a[key][m] - b[key][m])
                                     for a, b in zip(rec, ref, strict=True))
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--object", action="append", default=None)
    ap.add_argument("--mode", default="motion-force")
    ap.add_argument("--trials", type=int, default=10)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--support-angle", type=float, default=90.0)
    ap.add_argument("--try", dest="tries", action="append", default=[],
                    metavar="NOSLIP,TOLERANCE,ARC_DEG")
    ap.add_argument("--json", action="store_true", help="print the figures as JSON")
    args = ap.parse_args()

    from tiltd.control.phases import PickParams
    from tiltd.model.robot import load_robot
    from tiltd.model.scenario import Scenario
    from tiltd_sim.campaign import run_campaign
    from tiltd_sim.scene import ScenePhysics

    default = ScenePhysics()
    reference = ScenePhysics(arc_step_rad=default.arc_step_rad / 2, noslip_iterations=20,
                             solver_tolerance=1e-10)
    settings = [("reference", reference), ("default", default)]
    settings += [(f"try {t}", _physics(t)) for t in args.tries]
    robot = load_robot()
    params = PickParams(mode=args.mode)
    report: dict[str, Any] = {}
    for obj in args.object or ["yoga-block", "beverage-container"]:
        sc = Scenario(f"{obj}-{args.support_angle:g}", obj, math.radians(args.support_angle))
        runs = {}
        for name, ph in settings:
            res = run_campaign(robot, sc, params, args.trials, args.seed, physics=ph)
            runs[name] = res
            print(f"{obj}: {name} ({_label(ph)}): {res['successes']}/{args.trials} picked, "
                  f"{res['speed_x_real_time']:.1f}x real time per core", file=sys.stderr)
        ref = runs["reference"]["records"]
        report[obj] = {name: {"physics": _label(ph), "picks": runs[name]["successes"],
                              "trials": args.trials,
                              "speed_x_real_time": runs[name]["speed_x_real_time"],
                              "max_diff_from_reference": _diff(runs[name]["records"], ref)}
                       for name, ph in settings}
    if args.json:
        print(json.dumps(report, indent=2))
        return 0
    for obj, rows in report.items():
        print(f"\n{obj}, {args.mode}, {args.trials} trials from seed {args.seed}")
        print("| settings | picks | speed | theta at EOT (deg) | EOT error (ms) | duration (s) "
              "| tilt peaks (N m) | whole-pick peaks (N m) |")
        print("|---|---|---|---|---|---|---|---|")
        for name, row in rows.items():
            d = row["max_diff_from_reference"]

            def f(v: float | None, nd: int) -> str:
                return "n/a" if v is None else f"{v:.{nd}f}"
            tilt = " / ".join(f(v, 3) for k, v in d.items() if k.startswith("max_torque_tilt"))
            whole = " / ".join(f(v, 3) for k, v in d.items() if k.startswith("max_torque_nm"))
            print(f"| {name}: {row['physics']} | {row['picks']}/{row['trials']} | "
                  f"{row['speed_x_real_time']:.1f}x | {f(d['theta_achieved_deg'], 3)} | "
                  f"{f(d['eot_error_ms'], 1)} | {f(d['sim_s'], 3)} | {tilt} | {whole} |")
    print("\n(differences: the largest over the trials, against the reference's same trial)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
