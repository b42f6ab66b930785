"""Campaign speed per core and where a trial's CPU time goes.

Runs ``tiltd_sim.campaign.run_campaign`` as ``tiltd sim campaign`` does and prints its own
figure (simulated time over the trials' CPU time: scene, plan and ticks), then the same
trials again with timers around the parts (the process's plan memos are warm by then, and the
trials share a time-law memo as a campaign's do: set-up is cheaper than in the first pass):

- setup: building the MuJoCo scene (``PalmPlant``) and planning the pick (``PickController``);
- controller: ``PickController.step`` (the pure tick: estimate, phase logic, command limits);
- plant: ``PalmPlant.step_torques`` (the harness's tick: ``mj_step`` plus the contact
  bookkeeping; ``PalmPlant.step`` where the harness uses it), and, separately, bare
  ``mj_step`` replaying the trial's own torques (the same trajectory: the floor of the physics)
  and ``step_torques`` replaying them (no timers inside: the plant's own bookkeeping is the
  difference of the two); and ``mj_step`` timed alone in the trials' loop (a third pass, no
  other timers: against the bare replay, what the Python work between steps costs it);
- harness: the rest of the loop (encoder samples, the MIT law, ground truth, summaries);
- start-up: importing the campaign's modules in a fresh interpreter (once per process).

CPU times (``time.process_time``), so the figures hold on a shared machine; the timers add
a few us a tick, so the split's sum is a little above the plain run's. Prints figures only.

    python bench/bench_campaign.py [--object yoga-block] [--mode motion-force] [--trials 3]
                                   [--seed 0] [--support-angle 90] [--json]
"""

from __future__ import annotations

import argparse
import json
import math
import os
import resource
import subprocess
import sys
import time
from typing import Any


def _import_cpu_s() -> float:
    """CPU time of importing the campaign path in a fresh interpreter, minus a bare one."""
    def child(code: str) -> float:
        before = resource.getrusage(resource.RUSAGE_CHILDREN)
        subprocess.run([sys.executable, "-c", code], check=True)
        after = resource.getrusage(resource.RUSAGE_CHILDREN)
        return (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)

    bare = min(child("pass") for _ in range(2))
    full = min(child("import tiltd_sim.campaign, tiltd.cli") for _ in range(2))
    return max(0.0, full - bare)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--object", default="yoga-block")
    ap.add_argument("--mode", default="motion-force")
    ap.add_argument("--trials", type=int, default=3)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--support-angle", type=float, default=90.0)
    ap.add_argument("--json", action="store_true", help="print the figures as JSON")
    args = ap.parse_args()

    import mujoco

    from tiltd.control.controller import PickController
    from tiltd.control.phases import PickParams
    from tiltd.model.robot import load_robot
    from tiltd.model.scenario import Scenario, resolve_object
    from tiltd_sim import campaign
    from tiltd_sim.plant import PalmPlant

    robot = load_robot()
    sc = Scenario(f"{args.object}-{args.support_angle:g}", args.object,
                  math.radians(args.support_angle))
    params = PickParams(mode=args.mode)

    # 1. the campaign's own figure, nothing instrumented
    res = campaign.run_campaign(robot, sc, params, args.trials, args.seed)
    plain = {"sim_s": res["sim_s"], "cpu_s": res["cpu_s"], "wall_s": res["wall_s"],
             "speed_x_real_time": res["speed_x_real_time"], "picks": res["successes"],
             "trials": res["trials"]}

    # 2. the same trials with timers around the parts
    acc = {"setup": 0.0, "controller": 0.0, "plant": 0.0, "mj_step_floor": 0.0,
           "plant_replay": 0.0, "mj_step_in_loop": 0.0}
    pt = time.process_time
    c_init, c_step = PickController.__init__, PickController.step
    p_init, p_step, p_tick = PalmPlant.__init__, PalmPlant.step, PalmPlant.step_torques

    def timed(fn: Any, key: str) -> Any:
        def wrap(*a: Any, **k: Any) -> Any:
            t0 = pt()
            try:
                return fn(*a, **k)
            finally:
                acc[key] += pt() - t0
        return wrap

    PickController.__init__ = timed(c_init, "setup")      # type: ignore[method-assign]
    PickController.step = timed(c_step, "controller")     # type: ignore[method-assign]
    PalmPlant.__init__ = timed(p_init, "setup")           # type: ignore[method-assign]
    PalmPlant.step = timed(p_step, "plant")               # type: ignore[method-assign]
    PalmPlant.step_torques = timed(p_tick, "plant")       # type: ignore[method-assign]
    sim_s = cpu_s = 0.0
    runs: list[tuple[Any, list[tuple[float, float]]]] = []
    base = resolve_object(sc)
    memo: dict[Any, Any] = {}          # the time-law memo a campaign shares between its trials
    try:
        for i in range(args.trials):
            tr, _ = campaign.randomize(sc, base, args.seed + i, campaign.CAMPAIGN_SPREAD)
            taus: list[tuple[float, float]] = []
            t0 = pt()
            r = campaign.run_pick(robot, tr, params, obj=base, time_law_memo=memo,
                                  on_tick=lambda t, d, taus=taus: taus.append(tuple(d["tau"])))
            cpu_s += pt() - t0
            sim_s += r["sim_s"]
            runs.append((tr, taus))
    finally:
        PickController.__init__, PickController.step = c_init, c_step  # type: ignore[method-assign]
        PalmPlant.__init__, PalmPlant.step = p_init, p_step              # type: ignore[method-assign]
        PalmPlant.step_torques = p_tick                                  # type: ignore[method-assign]
    # the physics floor: each trial's torques through bare mj_step from the same start (the
    # same trajectory: the plant is deterministic and the torques did not depend on timing)
    for tr, taus in runs:
        pl = PalmPlant(robot, tr, base)
        home = PickController(robot, resolve_object(tr, base), tr.support_angle_rad,
                              params).home_q()
        pl.set_motor_angles((float(home[0]), float(home[1])))
        m, d = pl.model, pl.data
        a1, a2 = pl._act[pl.motor_ids[0]], pl._act[pl.motor_ids[1]]
        t0 = pt()
        for u1, u2 in taus:
            d.ctrl[a1] = u1
            d.ctrl[a2] = u2
            mujoco.mj_step(m, d)
        acc["mj_step_floor"] += pt() - t0
        pl = PalmPlant(robot, tr, base)
        pl.set_motor_angles((float(home[0]), float(home[1])))
        step_torques = pl.step_torques
        t0 = pt()
        for u1, u2 in taus:
            step_torques(u1, u2)
        acc["plant_replay"] += pt() - t0
    # 3. mj_step alone timed in the loop of the same trials (the plant looks it up per call)
    bare_step = mujoco.mj_step

    def timed_step(m: Any, d: Any) -> None:
        t0 = pt()
        bare_step(m, d)
        acc["mj_step_in_loop"] += pt() - t0

    mujoco.mj_step = timed_step
    try:
        for tr, _ in runs:
            campaign.run_pick(robot, tr, params, obj=base, time_law_memo=memo)
    finally:
        mujoco.mj_step = bare_step
    ticks = sim_s * 1000.0
    split = {
        "cpu_s": cpu_s,
        "setup_s": acc["setup"],
        "controller_s": acc["controller"],
        "plant_s": acc["plant"],
        "harness_s": cpu_s - acc["controller"] - acc["plant"] - acc["setup"],
        "mj_step_floor_s": acc["mj_step_floor"],
        "plant_replay_s": acc["plant_replay"],
        "mj_step_in_loop_s": acc["mj_step_in_loop"],
    }
    per_tick = {k[:-2] + "_us_per_tick": 1e6 * v / ticks for k, v in split.items()
                if k not in ("cpu_s", "setup_s")}
    out = {
        "object": args.object, "mode": args.mode, "trials": args.trials, "seed": args.seed,
        "campaign": plain, "split": split, "per_tick": per_tick,
        "speed_if": {
            "plant_alone_x": sim_s / acc["plant"] if acc["plant"] else None,
            "mj_step_alone_x": sim_s / acc["mj_step_floor"] if acc["mj_step_floor"] else None,
        },
        "import_cpu_s": _import_cpu_s(),
        "load_average": os.getloadavg(),
    }
    if args.json:
        print(json.dumps(out, indent=1))
        return 0
    p = plain
    print(f"campaign: {args.object}, {args.mode}, {args.trials} trials from seed {args.seed}: "
          f"{p['picks']}/{p['trials']} picked; {p['sim_s']:.1f} s simulated in "
          f"{p['cpu_s']:.2f} s of CPU: {p['speed_x_real_time']:.1f}x real time per core")
    print(f"split (instrumented, {split['cpu_s']:.2f} s of CPU for {sim_s:.1f} s simulated):")
    for k in ("setup_s", "controller_s", "plant_s", "harness_s"):
        v = split[k]
        tick = "" if k == "setup_s" else f", {1e6 * v / ticks:.1f} us a tick"
        print(f"  {k[:-2]:10s} {v:6.2f} s ({100 * v / split['cpu_s']:4.1f} %{tick})")
    print(f"  (of the plant: bare mj_step {split['mj_step_floor_s']:.2f} s, "
          f"{1e6 * split['mj_step_floor_s'] / ticks:.1f} us a tick; replayed alone, "
          f"step_torques {1e6 * split['plant_replay_s'] / ticks:.1f} us a tick; mj_step in "
          f"the loop {1e6 * split['mj_step_in_loop_s'] / ticks:.1f} us a tick)")
    print(f"ceilings: the plant alone would run {out['speed_if']['plant_alone_x']:.1f}x, "
          f"bare mj_step {out['speed_if']['mj_step_alone_x']:.1f}x real time per core")
    print(f"start-up: importing the campaign path {out['import_cpu_s']:.2f} s of CPU per "
          f"process; load average {' '.join(f'{x:.2f}' for x in out['load_average'])}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
