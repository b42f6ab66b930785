"""CLI of the pick: ``tiltd robot check``, ``tiltd sim pick``, ``tiltd sim campaign``.

(``tiltd demo``, the pick through the daemon, lives in ``tiltd.cli.demo``.)

Thin: parsing and printing only; the work is in ``tiltd.control`` and ``tiltd_sim``.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import sys
from typing import Any

from tiltd.cli.common import (
    TILT_MODES,
    add_campaign_options,
    add_json_option,
    emit_json,
    json_handler,
    positive_float,
)

MODES = TILT_MODES
ROBOT_HELP = "robot description: packaged name or TOML path (default: default)"
CATALOGUE_HELP = "a catalogue file over the packaged one (repeatable)"


def register(subparsers: Any, sim: Any) -> None:
    robot = subparsers.add_parser("robot", help="robot description tools")
    rs = robot.add_subparsers(dest="robot_command", metavar="ACTION", required=True)
    chk = rs.add_parser("check", help="design check: can the palm tilt OBJECT and turn about Y")
    chk.add_argument("--robot", default="default", help=ROBOT_HELP)
    chk.add_argument("--object", required=True, help="object name from the catalogue")
    chk.add_argument("--catalogue", action="append", default=[], metavar="FILE",
                     help="a catalogue file over the packaged one (repeatable)")
    chk.add_argument("--support-angle", type=positive_float, default=90.0, metavar="DEG",
                     help="angle between the supports, degrees (default 90)")
    add_json_option(chk, "write the report as JSON to FILE (stdout without FILE)")
    chk.set_defaults(handler=_robot_check)

    pick = sim.add_parser("pick", help="one autonomous pick in the direct lockstep harness")
    pick.add_argument("--robot", default="default", help=ROBOT_HELP)
    pick.add_argument("--scenario", default="yoga-90",
                      help="packaged scenario name or TOML path (default yoga-90)")
    pick.add_argument("--object", default=None, help="the object (default: the scenario's)")
    pick.add_argument("--catalogue", action="append", default=[], metavar="FILE",
                     help="a catalogue file over the packaged one (repeatable)")
    pick.add_argument("--support-angle", type=positive_float, default=None, metavar="DEG",
                      help="angle between the supports, degrees (default: the scenario's)")
    pick.add_argument("--mode", choices=MODES, default="motion-force",
                      help="tilt control (default motion-force)")
    add_json_option(pick, "write the summary as JSON to FILE (stdout without FILE)")
    pick.set_defaults(handler=_sim_pick)

    camp = sim.add_parser("campaign", help="randomized picks on virtual time, paper-style table")
    camp.add_argument("--robot", default="default", help=ROBOT_HELP)
    add_campaign_options(camp, CATALOGUE_HELP)
    add_json_option(camp, "write aggregate and per-trial records as JSON to FILE "
                          "(stdout without FILE)")
    camp.set_defaults(handler=_sim_campaign)


@json_handler
def _robot_check(args: argparse.Namespace) -> int:
    from tiltd.control.design import check_design
    from tiltd.model.objects import get_object
    from tiltd.model.robot import load_robot
    rep = check_design(load_robot(args.robot),
                       get_object(args.object, catalogues=args.catalogue),
                       math.radians(args.support_angle))
    emit_json(args, rep.to_dict())
    if args.json != "-":                 # bare --json: the JSON alone
        rep = _printable(rep.to_dict())  # a figure not reached prints as "-", never nan
        print(f"robot {rep.robot}, object {rep.object}, supports at {rep.support_angle_deg:g} deg")
        plan = rep.plan if isinstance(rep.plan, dict) else {}
        if plan:
            margin = plan.get("fc_margin")
            print(f"  plan: press {plan['delta0_mm']:.1f} mm up the side (force-closure margin "
                  f"{'-' if margin is None else f'{margin:.3f}'}, mode {plan['mode'] or '-'}), "
                  f"tilt about {plan['tilt_pivot']} in {plan['tilt_s']:.2f} s, tuck "
                  f"{plan['tuck']}")
        print(f"  end of tilt: theta {rep.theta_end_deg:.1f} deg, contact at arc angle "
              f"{rep.contact_end_deg:.1f} deg (Y {rep.y_deg:.1f} deg, {rep.y_gap_mm:+.1f} mm)")
        if rep.tilt_end_delta_mm > 0.0:
            print(f"  the object's plan ends the tilt early: the contact is "
                  f"{rep.tilt_end_delta_mm:.0f} mm up the side")
        print(f"  Y off line OJ: {rep.y_icr_offset_mm:.2f} mm (end contact: "
              f"{rep.icr_offset_mm:.2f} mm)")
        print(f"  turn about Y: {'yes' if rep.rotate_about_y else 'no'}; OJ crosses D's contact "
              f"normal {rep.normal_crossing_mm:+.1f} mm from D at {rep.oj_normal_angle_deg:.0f} deg")
        if rep.tuck_style == "waypoints":
            print(f"  searched tuck (the object let go, leaning at {rep.tuck_end_theta_deg:.1f} deg):"
                  f" lowest palm point {rep.tuck_min_table_clearance_mm:+.1f} mm over the table;"
                  f" lift {rep.lift_min_table_clearance_mm:+.1f} mm")
        else:
            print(f"  corner tuck: face on D for {rep.tuck_reach_deg:.0f} of {rep.tuck_turn_deg:.0f} deg"
                  f", tail under the object {rep.tail_under_mm:.0f} mm (centre of mass "
                  f"{rep.com_from_d_mm:.0f} mm from D)")
        if rep.tuck_flush:
            print(f"  tuck stops flush after {rep.tuck_stop_deg:.0f} deg at theta "
                  f"{rep.tuck_end_theta_deg:.1f} deg; lowest palm point "
                  f"{rep.tuck_min_table_clearance_mm:+.1f} mm over the table")
            print(f"  lift start: tail support {rep.lift_margin_mm:+.1f} mm inside the tip "
                  f"(worst +-20 % friction draw: {rep.lift_margin_worst_mm:+.1f} mm)")
        print(f"  table clearance {rep.min_table_clearance_mm:.1f} mm, linkage "
              f"{rep.min_linkage_margin_deg:.0f} deg from a dead point")
        for p in rep.problems:
            print(f"  problem: {p}")
        for f in rep.fixes:
            print(f"  fix: {f}")
        if rep.limits:
            first = rep.limits[0]
            print(f"  not pickable: {first['limit']}: {first['detail']}")
        print("  PASS (pickable)" if rep.ok else "  FAIL")
    return 0 if rep.ok else 1


class _Missing:
    """A figure the check did not reach: printed as "-" whatever the format."""

    def __format__(self, spec: str) -> str:
        return "-"


def _printable(d: dict[str, Any]) -> Any:
    from types import SimpleNamespace
    return SimpleNamespace(**{k: _Missing() if v is None else v for k, v in d.items()})


@json_handler
def _sim_pick(args: argparse.Namespace) -> int:
    from tiltd.control.design import require_pickable
    from tiltd.control.phases import PickParams
    from tiltd.model.robot import load_robot
    from tiltd.model.scenario import load_scenario, nominal_object
    from tiltd_sim.campaign import run_pick
    sc = load_scenario(args.scenario)
    changes: dict[str, Any] = {"catalogues": sc.catalogues + tuple(args.catalogue)}
    if args.object is not None and args.object != sc.object_name:
        changes.update(object_name=args.object, mass_kg=None, mu_support=None, mu_palm=None)
    if args.support_angle is not None:
        changes["support_angle_rad"] = math.radians(args.support_angle)
    sc = dataclasses.replace(sc, **changes)
    robot = load_robot(args.robot)
    require_pickable(robot, nominal_object(sc), sc.support_angle_rad)
    res = run_pick(robot, sc, PickParams(mode=args.mode))
    print(f"{res['object']} at {res['support_angle_deg']:g} deg, {res['mode']}: "
          f"{'SUCCESS' if res['success'] else 'FAILED'} (final phase {res['final_phase']})")
    for ph, t in res["phase_start_s"].items():
        print(f"  {ph:9s} from {t:6.3f} s")
    print("  max torque (slam..hold): " + ", ".join(
        f"motor {k} {v:.2f} Nm" for k, v in res["max_torque_nm"].items()))
    if res["eot_detected_s"] is not None:
        print(f"  end of tilt: {res['eot_reason']} at {res['eot_detected_s']:.3f} s, ground truth "
              f"{res['eot_truth_s']} s, error {res['eot_error_ms']:.1f} ms")
    print(f"  last event: {res['events'][-1]['reason'] if res['events'] else '-'}")
    emit_json(args, res)
    return 0 if res["success"] else 1


def _fmt(x: Any, spec: str = ".1f") -> str:
    return "-" if x is None else format(x, spec)


def print_campaign_table(res: dict[str, Any]) -> None:
    """A campaign's result as one row in the shape of the paper's results table (used by
    ``tiltd sim campaign`` and ``tiltd sim campaign-daemon``)."""
    t = res["max_torque_tilt_nm"]
    ids = sorted(t)
    print("| object | tilt control | support | picks | tilts | " + " | ".join(
        f"max torque motor {m} (tilt, Nm)" for m in ids) + " | control updates per tilt | "
        "EOT error p50 / p95 (ms) |")
    print("|---" * (7 + len(ids)) + "|")
    e = res["eot_error_ms"]
    print(f"| {res['object']} | {res['mode']} | {res['support_angle_deg']:g} deg | "
          f"{res['successes']}/{res['trials']} | {res['tilt_successes']}/{res['trials']} | "
          + " | ".join(f"{_fmt(t[m]['mean'], '.2f')} ± {_fmt(t[m]['sd'], '.2f')}" for m in ids)
          + f" | {res['tilt_updates']['mean']:.0f} ± {res['tilt_updates']['sd']:.0f} | "
          f"{_fmt(e['p50'])} / {_fmt(e['p95'])} |")
    fails = res.get("failures") or []
    if fails:
        print()
        print("| trial | seed | phase | why it failed | theta planned / achieved at end of "
              "tilt (deg) |")
        print("|---|---|---|---|---|")
        for f in fails:
            print(f"| {f['trial']} | {f['seed']} | {f['failure_phase'] or '-'} | "
                  f"{f['failure'] or '-'} | {_fmt(f['theta_planned_deg'])} / "
                  f"{_fmt(f['theta_achieved_deg'])} |")
    speed = res.get("speed_x_real_time")
    if speed is not None:
        print(f"\n{res['sim_s']:.1f} s simulated in {res['cpu_s']:.1f} s of CPU "
              f"({res['wall_s']:.1f} s wall): {speed:.1f}x real time per core")


@json_handler
def _sim_campaign(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from tiltd.control.design import require_pickable
    from tiltd.control.phases import PickParams
    from tiltd.model.robot import load_robot
    from tiltd.model.scenario import Scenario, nominal_object
    from tiltd_sim.campaign import run_campaign
    sc = Scenario(f"{args.object}-{args.support_angle:g}", args.object,
                  math.radians(args.support_angle), catalogues=tuple(args.catalogue))
    robot = load_robot(args.robot)
    require_pickable(robot, nominal_object(sc), sc.support_angle_rad)
    bar = tqdm(total=args.trials, file=sys.stderr, desc="trials")

    def progress(i: int, rec: dict[str, Any]) -> None:
        bar.update(1)

    res = run_campaign(robot, sc, PickParams(mode=args.mode), args.trials,
                       args.seed, progress=progress)
    bar.close()
    print_campaign_table(res)
    emit_json(args, res)
    return 0 if res["successes"] == res["trials"] else 1
