"""Randomized pick campaigns through the real daemon (``tiltd sim campaign-daemon``).

Each trial is one :func:`tiltd_sim.demo.run_demo_async` in lockstep: virtual time, the real
``MotorBus`` on the python-can ``virtual`` bus, the emulated firmware driving the MuJoCo palm,
the pick controller attached as in ``tiltd run``. Trial ``i`` uses seed ``seed + i`` and the
direct harness's draw (``tiltd_sim.campaign.randomize``: friction and mass +-20 %, placement
+5 mm at most), written as a scenario file the daemon's plant and controller both load, so a
trial reruns alone with ``--trials 1 --seed <its seed>`` and can be compared with
``tiltd sim campaign`` on the same seed (``--compare-direct`` runs the direct harness on each
trial's draw too and counts where the two agree). Recording is off unless asked for (then each trial
writes its own log). The aggregate has the keys of the direct campaign: ``trials``,
``successes``, ``max_torque_nm`` (per motor ``mean``, ``sd``), ``eot_error_ms`` (``p50``,
``p95``) and one record per trial with its seed and outcome.
"""

from __future__ import annotations

import asyncio
import dataclasses
import json
import math
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from tiltd.config import DaemonConfig
from tiltd_sim.demo import run_demo_async, strict_json
from tiltd_sim.observer import failures

TRIAL_TIMEOUT_S = 600.0        # wall clock per trial (lockstep runs as fast as the CPU allows)


def scenario_toml(name: str, object_name: str, support_angle_deg: float,
                  draw: dict[str, float], catalogues: tuple[str, ...] = ()) -> str:
    """A scenario file (``tiltd/data/scenarios`` shape) with one trial's draw; ``catalogues``
    (the user's catalogue files) are written as absolute paths."""
    lines = ["[scenario]", f'name = "{name}"', f'object = "{object_name}"',
             f"support_angle_deg = {support_angle_deg!r}"]
    if catalogues:
        lines.append("catalogues = " + json.dumps([str(Path(c).resolve()) for c in catalogues]))
    for key in ("placement_m", "mass_kg", "mu_support", "mu_palm"):
        lines.append(f"{key} = {float(draw[key])!r}")
    return "\n".join(lines) + "\n"


def trial_config(cfg: DaemonConfig, scenario_path: Path, seed: int, record: bool
                 ) -> DaemonConfig:
    """``cfg`` for one trial: lockstep, the trial's scenario and seed (its object and support
    angle, not ``[pick]``'s), zenoh off, recording as asked."""
    return dataclasses.replace(
        cfg, pick=dataclasses.replace(cfg.pick, object="", support_angle_deg=0.0),
        sim=dataclasses.replace(cfg.sim, scenario=str(scenario_path), seed=seed, lockstep=True,
                                enabled=True),
        zenoh=dataclasses.replace(cfg.zenoh, enabled=False),
        record=dataclasses.replace(cfg.record, enabled=record))


def trial_record(i: int, seed: int, draw: dict[str, float], s: dict[str, Any]
                 ) -> dict[str, Any]:
    """One trial's line of the campaign JSON (the direct campaign's record keys)."""
    th = (s.get("truth_at_eot") or {}).get("theta_rad")
    return {"trial": i, "seed": seed, "draw": draw, "success": bool(s["success"]),
            "tilt_success": bool(s.get("tilt_success")), "final_phase": s["final_phase"],
            "eot_reason": s["eot_reason"], "eot_error_ms": s["eot_error_ms"],
            "max_torque_nm": s["max_torque_nm"], "max_torque_tilt_nm": s["max_torque_tilt_nm"],
            "tilt_updates": s["tilt_updates"],
            "theta_at_eot_deg": None if th is None else math.degrees(th),
            "failure": (s.get("failure") or (None if s["success"] else
                                             f"daemon: {s['error'] or s['finished']}")),
            "failure_phase": s.get("failure_phase"),
            "theta_planned_deg": s.get("theta_planned_deg"),
            "theta_achieved_deg": s.get("theta_achieved_deg"),
            "theta_estimated_deg": s.get("theta_est_at_eot_deg"),
            "last_event": s["last_event"], "finished": s["finished"],
            "exit_code": s["exit_code"], "error": s["error"], "log_path": s["log_path"],
            "wall_s": s["wall_s"]}


def aggregate(records: list[dict[str, Any]], *, object_name: str, mode: str,
              support_angle_deg: float, seed: int, motor_ids: tuple[int, ...] = ()
              ) -> dict[str, Any]:
    """The campaign's aggregate from its trial records. Torque statistics are over the
    trials that measured them (a trial whose daemon failed to start has none); ``motor_ids``
    names the motors to report even when no trial measured them."""
    ids = sorted({str(m) for m in motor_ids}.union(*(r["max_torque_nm"] for r in records)))

    def stat(key: str, m: str) -> dict[str, float | None]:
        v = [float(r[key][m]) for r in records if m in r[key]]
        if not v:
            return {"mean": None, "sd": None}
        return {"mean": float(np.mean(v)), "sd": float(np.std(v))}

    errs = np.array([abs(r["eot_error_ms"]) for r in records if r["eot_error_ms"] is not None])
    updates = [r["tilt_updates"] for r in records]
    return {
        "path": "daemon", "object": object_name, "mode": mode,
        "support_angle_deg": support_angle_deg, "seed": seed, "trials": len(records),
        "successes": sum(r["success"] for r in records),
        "tilt_successes": sum(r["tilt_success"] for r in records),
        "max_torque_nm": {m: stat("max_torque_nm", m) for m in ids},
        "max_torque_tilt_nm": {m: stat("max_torque_tilt_nm", m) for m in ids},
        "tilt_updates": {"mean": float(np.mean(updates)) if updates else 0.0,
                         "sd": float(np.std(updates)) if updates else 0.0},
        "eot_error_ms": {"p50": float(np.percentile(errs, 50)) if len(errs) else None,
                         "p95": float(np.percentile(errs, 95)) if len(errs) else None,
                         "within_50ms": int(np.sum(errs <= 50.0)), "measured": len(errs)},
        "failures": failures(records),
        "records": records,
    }


def direct_comparison(cfg: DaemonConfig, scenario: Any, mode: str, rec: dict[str, Any]
                      ) -> dict[str, Any]:
    """The same trial in the direct harness (``tiltd_sim.campaign.run_pick``) beside the
    daemon's record: outcome, final phase, end-of-tilt error and whether they agree."""
    from tiltd.control.phases import PickParams
    from tiltd.model.robot import load_robot
    from tiltd_sim.campaign import run_pick

    r = run_pick(load_robot(cfg.robot.description), scenario, PickParams(mode=mode))
    err = r["eot_error_ms"]
    err = None if err is None or math.isnan(err) else float(err)
    diff = (None if err is None or rec["eot_error_ms"] is None
            else float(rec["eot_error_ms"]) - err)
    return {"success": bool(r["success"]), "final_phase": r["final_phase"],
            "eot_error_ms": err, "eot_error_diff_ms": diff,
            "agree": bool(r["success"]) == rec["success"]
            and r["final_phase"] == rec["final_phase"]}


def run_daemon_campaign(cfg: DaemonConfig, *, object_name: str, mode: str,
                        support_angle_deg: float, trials: int, seed: int,
                        record: bool = False, hold_s: float = 1.0,
                        compare_direct: bool = False, catalogues: tuple[str, ...] = (),
                        progress: Callable[[int, dict[str, Any]], None] | None = None
                        ) -> dict[str, Any]:
    """``trials`` randomized picks through the daemon; trial i uses seed ``seed + i``.
    ``compare_direct``: also run each trial in the direct harness (record key ``direct``,
    aggregate key ``direct_agreement``)."""
    from tiltd.model.scenario import Scenario, resolve_object
    from tiltd_sim.campaign import CAMPAIGN_SPREAD, randomize

    base = Scenario(f"{object_name}-{support_angle_deg:g}", object_name,
                    math.radians(support_angle_deg), catalogues=tuple(catalogues))
    obj = resolve_object(base)
    spread = CAMPAIGN_SPREAD
    records: list[dict[str, Any]] = []
    with tempfile.TemporaryDirectory(prefix="tiltd-campaign-") as tmp:
        for i in range(trials):
            s = seed + i
            trial_scenario, draw = randomize(base, obj, s, spread)
            path = Path(tmp) / f"trial-{s}.toml"
            path.write_text(scenario_toml(f"{base.name}-seed{s}", object_name,
                                          support_angle_deg, draw, base.catalogues),
                            encoding="utf-8")
            summary = asyncio.run(run_demo_async(trial_config(cfg, path, s, record), mode=mode,
                                                 hold_s=hold_s, timeout_s=TRIAL_TIMEOUT_S))
            rec = trial_record(i, s, draw, summary)
            if compare_direct:
                rec["direct"] = direct_comparison(cfg, trial_scenario, mode, rec)
            records.append(rec)
            if progress is not None:
                progress(i, rec)
    out: dict[str, Any] = strict_json(aggregate(
        records, object_name=obj.name, mode=mode, support_angle_deg=support_angle_deg,
        seed=seed, motor_ids=tuple(m.id for m in cfg.motors)))
    if compare_direct:
        diffs = [r["direct"]["eot_error_diff_ms"] for r in out["records"]
                 if r["direct"]["eot_error_diff_ms"] is not None]
        out["direct_agreement"] = {
            "agree": sum(r["direct"]["agree"] for r in out["records"]),
            "direct_successes": sum(r["direct"]["success"] for r in out["records"]),
            "eot_error_diff_ms": {"min": min(diffs) if diffs else None,
                                  "max": max(diffs) if diffs else None}}
    return out
