"""CLI of the main job: ``tiltd demo`` and ``tiltd sim campaign-daemon``.

Thin: parsing and printing; the work is in :mod:`tiltd_sim.demo` and :mod:`tiltd_sim.demo_campaign`.
"""

from __future__ import annotations

import argparse
import sys
from typing import Any

from tiltd.cli.common import (
    TILT_MODES,
    add_campaign_options,
    add_json_option,
    emit_json,
    json_handler,
    need_plant,
    positive_float,
)
from tiltd.config import load_config

MODES = TILT_MODES


def register(subparsers: Any, sim: Any) -> None:
    demo = subparsers.add_parser(
        "demo", help="the daemon picks the yoga block once (simulator, paced in real "
                     "time); exit 0 on success")
    demo.add_argument("--config", metavar="FILE",
                      help="deployment TOML (default: $TILTD_CONFIG, else the embedded "
                           "simulator config)")
    demo.add_argument("--set", dest="overrides", action="append", default=[],
                      metavar="KEY=VALUE", help="override one config key (repeatable)")
    demo.add_argument("--lockstep", action="store_true",
                      help="virtual time, as fast as possible (sim.lockstep = true)")
    demo.add_argument("--strict-timing", action="store_true",
                      help="paced simulator: the robot's protective stop "
                           "(control.max_consecutive_overruns, 10) instead of the "
                           "simulator's (sim.max_consecutive_overruns, 1000)")
    demo.add_argument("--no-realtime", action="store_true",
                      help="paced simulator: the config's real-time settings instead of the "
                           "robot's (SCHED_FIFO, switch interval 100 us)")
    demo.add_argument("--mode", choices=MODES, default=None,
                      help="tilt mode (default: the controller's, motion-force)")
    demo.add_argument("--scenario", metavar="NAME",
                      help="sim.scenario: packaged name or TOML path (default yoga-90)")
    demo.add_argument("--object", default=None,
                      help="pick.object: the object to pick (default: the scenario's)")
    demo.add_argument("--catalogue", action="append", default=[], metavar="FILE",
                     help="a catalogue file over the packaged one (repeatable; pick.catalogues)")
    demo.add_argument("--support-angle", type=positive_float, default=None, metavar="DEG",
                      help="pick.support_angle_deg (default: the scenario's)")
    demo.add_argument("--timeout", type=positive_float, default=120.0, metavar="S",
                      help="wall-clock limit of the run (default 120 s)")
    add_json_option(demo, "write the summary as JSON to FILE (stdout without FILE)")
    demo.set_defaults(handler=cmd_demo)

    camp = sim.add_parser(
        "campaign-daemon", help="randomized picks through the real daemon in lockstep "
                                "(bus, emulated firmware), paper-style table")
    camp.add_argument("--config", metavar="FILE", help="deployment TOML (default: embedded)")
    camp.add_argument("--set", dest="overrides", action="append", default=[],
                      metavar="KEY=VALUE", help="override one config key (repeatable)")
    add_campaign_options(camp, "a catalogue file over the packaged one (repeatable; pick.catalogues)")
    camp.add_argument("--record", action="store_true", help="write a log per trial")
    camp.add_argument("--compare-direct", action="store_true",
                      help="also run each trial in the direct harness and compare")
    add_json_option(camp, "write aggregate and per-trial records as JSON to FILE "
                          "(stdout without FILE)")
    camp.set_defaults(handler=cmd_campaign_daemon)


def _fmt(x: Any, spec: str = ".1f") -> str:
    return "-" if x is None else format(x, spec)


def print_summary(s: dict[str, Any]) -> None:
    """The demo's summary, readably."""
    verdict = "SUCCESS" if s["success"] else "FAILED"
    print(f"tiltd demo: {s['object']} at {_fmt(s['support_angle_deg'], 'g')} deg, "
          f"{s['mode']} tilt{' (lockstep)' if s['lockstep'] else ''}: {verdict} "
          f"(final phase {s['final_phase']}; {s['finished']})")
    starts, durations = s["phase_start_s"], s["phase_durations_s"]
    for ph, t in starts.items():
        print(f"  {ph:9s} from {t:7.3f} s  for {_fmt(durations.get(ph), '6.3f')} s")
    print("  max torque (slam..hold): " + ", ".join(
        f"motor {k} {v:.2f} Nm" for k, v in s["max_torque_nm"].items()))
    print("  max torque (tilt):       " + ", ".join(
        f"motor {k} {v:.2f} Nm" for k, v in s["max_torque_tilt_nm"].items()))
    print(f"  control updates in the tilt: {s['tilt_updates']}")
    if s["eot_detected_s"] is not None:
        print(f"  end of tilt: {s['eot_reason']} at {s['eot_detected_s']:.3f} s; ground truth "
              f"{_fmt(s['eot_truth_s'], '.3f')} s"
              f"{' (extrapolated)' if s.get('eot_truth_extrapolated') else ''}; "
              f"error {_fmt(s['eot_error_ms'])} ms")
    else:
        print("  end of tilt: not detected")
    print(f"  last event: {s['last_event'] or '-'}")
    loop = s["loop"]
    stale = loop.get("stale_exchanges") or 0
    print(f"  loop: {loop.get('ticks')} ticks, {loop.get('overruns')} overruns, lateness p99 "
          f"{_fmt((loop.get('lateness_us') or {}).get('p99'), '.0f')} us"
          + (f", {stale} stalls past the motors' watchdog (stale commands not sent)"
             if stale else "")
          + f"; wall {s['wall_s']:.1f} s; daemon exit {s['exit_code']}")
    timing = s.get("timing") or {}
    if timing.get("simulator"):
        print(f"  simulator: {timing['simulator']}")
    longest = loop.get("max_consecutive_overruns") or 0
    robot_limit = timing.get("robot_protective_stop_after")
    if not s["lockstep"] and robot_limit is not None and (
            longest > robot_limit or not timing.get("steady_at_pick", True)):
        share = 100.0 * (loop.get("overruns") or 0) / max(1, loop.get("ticks") or 1)
        print(f"  timing: this machine did not keep 1 kHz ({share:.0f} % of ticks overran, "
              f"at most {longest} in a row); the simulator's protective stop waits for "
              f"{timing.get('protective_stop_after')}, the robot's for {robot_limit} "
              f"(`--strict-timing` applies the robot's)")
    if s["error"]:
        print(f"  daemon error: {s['error']}")
    print(f"  log: {s['log_path'] or '(recording off)'}")
    if "did not keep" in str(s["finished"]) and not s["lockstep"]:
        print("  hint: this machine did not keep the loop's rate in real time; "
              "`tiltd demo --lockstep` runs the same pick on virtual time")


def with_pick(cfg: Any, object_name: str | None, catalogues: list[str],
              support_angle_deg: float | None) -> Any:
    """``cfg`` with the command line's ``[pick]`` values over it."""
    import dataclasses

    pick = cfg.pick
    if object_name is not None:
        pick = dataclasses.replace(pick, object=object_name)
    if catalogues:
        pick = dataclasses.replace(pick, catalogues=tuple(pick.catalogues) + tuple(catalogues))
    if support_angle_deg is not None:
        pick = dataclasses.replace(pick, support_angle_deg=float(support_angle_deg))
    return dataclasses.replace(cfg, pick=pick)


def check_pick(cfg: Any) -> None:
    """The design check of the configured pick before the daemon starts (it refuses an
    object a physical limit rules out, with that limit; the daemon checks again)."""
    from tiltd.control.design import require_pickable
    from tiltd.model.robot import load_robot
    from tiltd.model.scenario import nominal_object, pick_scenario

    sc = pick_scenario(cfg)
    require_pickable(load_robot(cfg.robot.description), nominal_object(sc),
                     sc.support_angle_rad)


@json_handler
def cmd_demo(args: argparse.Namespace) -> int:
    from tiltd_sim.demo import demo_config, run_demo

    cfg = load_config(args.config, overrides=args.overrides)
    cfg = demo_config(cfg, lockstep=True if args.lockstep else None, scenario=args.scenario,
                      strict_timing=args.strict_timing, realtime=not args.no_realtime)
    cfg = with_pick(cfg, args.object, args.catalogue, args.support_angle)
    need_plant(cfg.sim.plant)
    check_pick(cfg)
    summary = run_demo(cfg, timeout_s=args.timeout, mode=args.mode, install_signals=True)
    print_summary(summary)
    written = emit_json(args, summary)
    if written is not None:
        print(f"  summary: {written}")
    return 0 if summary["success"] else 1


@json_handler
def cmd_campaign_daemon(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from tiltd_sim.demo_campaign import run_daemon_campaign

    cfg = load_config(args.config, overrides=args.overrides)
    need_plant(cfg.sim.plant)
    check_pick(with_pick(cfg, args.object, args.catalogue, args.support_angle))
    bar = tqdm(total=args.trials, file=sys.stderr, desc="trials (daemon)")

    def progress(i: int, rec: dict[str, Any]) -> None:
        bar.update(1)
        bar.set_postfix(ok=rec["success"], seed=rec["seed"])

    try:
        res = run_daemon_campaign(cfg, object_name=args.object, mode=args.mode,
                                  support_angle_deg=args.support_angle, trials=args.trials,
                                  seed=args.seed, record=args.record,
                                  compare_direct=args.compare_direct,
                                  catalogues=tuple(cfg.pick.catalogues) + tuple(args.catalogue),
                                  progress=progress)
    finally:
        bar.close()
    from tiltd.cli.pick import print_campaign_table

    print_campaign_table(res)
    agreement = res.get("direct_agreement")
    if agreement is not None:
        d = agreement["eot_error_diff_ms"]
        print(f"  direct harness on the same draws: {agreement['direct_successes']}/"
              f"{res['trials']} picks; outcome and final phase agree in "
              f"{agreement['agree']}/{res['trials']}; EOT error daemon minus direct "
              f"{_fmt(d['min'], '+.1f')} to {_fmt(d['max'], '+.1f')} ms")
    for rec in res["records"]:
        if rec["error"]:
            print(f"  trial {rec['trial']} (seed {rec['seed']}): daemon error: {rec['error']}")
    emit_json(args, res)
    return 0 if res["successes"] == res["trials"] else 1
