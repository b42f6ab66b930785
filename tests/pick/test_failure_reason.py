"""Why a trial failed: the event that ended the pick, its phase, planned vs achieved tilt."""

from __future__ import annotations

import math
from types import SimpleNamespace

import pytest

from tiltd_sim.observer import PickObserver, failure_of, failures

TRUTH = {"theta_rad": 0.2, "delta_m": 0.03, "force_c_n": 4.0, "force_a_n": 3.0,
         "force_b_n": 0.0, "on_palm": True, "object_com_m": [0.1, 0.04]}


def ev(t: int, a: str, b: str, why: str) -> SimpleNamespace:
    return SimpleNamespace(t_ns=t, kind="transition", from_phase=a, to_phase=b, reason=why)


def test_the_reason_is_the_event_that_stopped_the_pick_not_the_stop() -> None:
    events = [{"kind": "transition", "from_phase": "idle", "to_phase": "slam",
               "reason": "operator pick"},
              {"kind": "transition", "from_phase": "slam", "to_phase": "tilt",
               "reason": "contact"},
              {"kind": "transition", "from_phase": "tilt", "to_phase": "stopping",
               "reason": "lost load: no tangency for the estimate"},
              {"kind": "transition", "from_phase": "stopping", "to_phase": "stopped",
               "reason": "controlled stop complete"}]
    out = failure_of(False, "stopped", events, TRUTH)
    assert out == {"failure": "lost load: no tangency for the estimate",
                   "failure_phase": "tilt"}
    assert failure_of(True, "hold", events, TRUTH) == {"failure": None, "failure_phase": None}


def test_a_hold_that_carries_nothing_says_where_the_object_is() -> None:
    events = [{"from": "lift", "to": "hold", "reason": "lift complete"}]
    out = failure_of(False, "hold", events, TRUTH)
    assert out["failure_phase"] == "hold"
    assert "on the table (3.0 N at A)" in str(out["failure"])
    assert "centre of mass 40 mm up" in str(out["failure"])
    assert failure_of(False, "tuck", [], None)["failure"] == \
        "no outcome: still in tuck when the run ended"


def test_the_observer_reports_reason_phase_and_theta_at_the_end_of_tilt() -> None:
    obs = PickObserver((1, 2), math.radians(45.0), 0.003, math.radians(0.5))
    motors = {1: SimpleNamespace(tau_nm=1.0), 2: SimpleNamespace(tau_nm=1.0)}
    obs.on_tick(0, "slam", [ev(0, "idle", "slam", "operator pick")], motors, TRUTH)
    obs.on_tick(1_000_000, "tilt", [ev(1_000_000, "slam", "tilt", "contact")], motors, TRUTH)
    late = dict(TRUTH, theta_rad=math.radians(12.0))
    obs.on_tick(2_000_000, "stopping",
                [ev(2_000_000, "tilt", "stopping", "stalled at theta 12.0 deg")], motors, late)
    obs.on_tick(3_000_000, "stopped",
                [ev(3_000_000, "stopping", "stopped", "controlled stop complete")], motors, late)
    s = obs.summary()
    assert s["failure"] == "stalled at theta 12.0 deg" and s["failure_phase"] == "tilt"
    assert s["last_event"] == "controlled stop complete"
    assert math.isclose(s["theta_planned_deg"], 45.0)
    assert math.isclose(s["theta_achieved_deg"], 12.0)
    rows = failures([dict(s, trial=0, seed=7)])
    assert rows[0]["seed"] == 7 and rows[0]["failure_phase"] == "tilt"


def test_the_campaign_table_lists_each_failed_trial_with_reason_phase_and_tilt(
        capsys: pytest.CaptureFixture[str]) -> None:
    from tiltd.cli.pick import print_campaign_table
    ok = {"trial": 0, "seed": 3, "success": True, "failure": None, "failure_phase": None,
          "theta_planned_deg": 44.4, "theta_achieved_deg": 42.0}
    bad = {"trial": 1, "seed": 4, "success": False,
           "failure": "lost load: no tangency for the estimate", "failure_phase": "tilt",
           "theta_planned_deg": 50.0, "theta_achieved_deg": None}
    res = {"object": "cube", "mode": "motion-force", "support_angle_deg": 90.0,
           "successes": 1, "trials": 2, "tilt_successes": 1,
           "max_torque_tilt_nm": {"1": {"mean": 1.0, "sd": 0.1}, "2": {"mean": 6.0, "sd": 0.0}},
           "tilt_updates": {"mean": 600.0, "sd": 3.0},
           "eot_error_ms": {"p50": 7.0, "p95": None},
           "failures": failures([ok, bad]), "speed_x_real_time": None}
    print_campaign_table(res)
    out = capsys.readouterr().out
    assert "| 1 | 4 | tilt | lost load: no tangency for the estimate | 50.0 / - |" in out
    assert "| 0 | 3 |" not in out and "nan" not in out
    assert "| cube | motion-force | 90 deg | 1/2 | 1/2 |" in out
