"""Campaigns through the daemon: each trial's draw reaches the daemon's plant and controller
exactly as the direct harness's ``randomize`` makes it, and the aggregate has the keys of the
issue (trials, successes, max_torque_nm mean/sd, eot_error_ms p50/p95, records with seeds)."""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from tiltd.cli import build_parser
from tiltd.config import load_config
from tiltd.model.scenario import Scenario, load_scenario, resolve_object
from tiltd_sim.campaign import CAMPAIGN_SPREAD, randomize
from tiltd_sim.demo_campaign import aggregate, scenario_toml, trial_config


@pytest.mark.parametrize("seed", [0, 7, 123])
def test_scenario_file_carries_the_draw(tmp_path: Path, seed: int) -> None:
    base = Scenario("yoga-block-90", "yoga-block", math.radians(90.0))
    obj = resolve_object(base)
    want, draw = randomize(base, obj, seed, CAMPAIGN_SPREAD)
    path = tmp_path / "trial.toml"
    path.write_text(scenario_toml("t", "yoga-block", 90.0, draw))
    got = load_scenario(path)
    assert got.object_name == want.object_name
    assert got.support_angle_rad == pytest.approx(want.support_angle_rad, abs=1e-12)
    for key in ("placement_m", "mass_kg", "mu_support", "mu_palm"):
        assert getattr(got, key) == getattr(want, key), key        # bit for bit (repr floats)
    assert resolve_object(got) == resolve_object(want)


def test_a_trial_of_a_users_object_carries_its_catalogue(tmp_path: Path) -> None:
    user = Path(__file__).parents[1] / "pick" / "data" / "user-objects.toml"
    base = Scenario("cube-90", "cube-120", math.radians(90.0), catalogues=(str(user),))
    want, draw = randomize(base, resolve_object(base), 3, CAMPAIGN_SPREAD)
    path = tmp_path / "trial.toml"
    path.write_text(scenario_toml("t", "cube-120", 90.0, draw, base.catalogues))
    got = load_scenario(path)
    assert got.catalogues == (str(user.resolve()),)
    assert resolve_object(got) == resolve_object(want)
    # the trial's scenario names the object: [pick] does not override it
    cfg = load_config(environ={}, overrides=["pick.object=yoga-block"])
    assert trial_config(cfg, path, 3, record=False).pick.object == ""


def test_trial_config_is_lockstep_without_zenoh(tmp_path: Path) -> None:
    cfg = load_config(environ={})
    t = trial_config(cfg, tmp_path / "x.toml", 42, record=False)
    assert t.sim.lockstep and t.sim.enabled and t.sim.seed == 42
    assert t.sim.scenario == str(tmp_path / "x.toml")
    assert not t.zenoh.enabled and not t.record.enabled
    assert trial_config(cfg, tmp_path / "x.toml", 1, record=True).record.enabled


def test_aggregate_keys_and_statistics() -> None:
    def rec(i: int, ok: bool, tau1: float, err: float | None) -> dict[str, object]:
        return {"trial": i, "seed": 10 + i, "success": ok, "tilt_success": True,
                "max_torque_nm": {"1": tau1, "2": 1.0}, "max_torque_tilt_nm": {"1": tau1,
                                                                               "2": 0.5},
                "tilt_updates": 3000 + i, "eot_error_ms": err}

    records = [rec(0, True, 2.0, -10.0), rec(1, False, 4.0, 30.0), rec(2, True, 3.0, None)]
    agg = aggregate(records, object_name="yoga-block", mode="motion", support_angle_deg=90.0,
                    seed=10)
    assert agg["trials"] == 3 and agg["successes"] == 2 and agg["tilt_successes"] == 3
    assert agg["max_torque_nm"]["1"] == {"mean": 3.0, "sd": pytest.approx(math.sqrt(2 / 3))}
    assert agg["eot_error_ms"]["p50"] == 20.0 and agg["eot_error_ms"]["measured"] == 2
    assert agg["eot_error_ms"]["p95"] == pytest.approx(29.0)
    assert agg["eot_error_ms"]["within_50ms"] == 2
    assert [r["seed"] for r in agg["records"]] == [10, 11, 12]


def test_aggregate_of_trials_whose_daemon_never_ran() -> None:
    records = [{"trial": 0, "seed": 3, "success": False, "tilt_success": False,
                "max_torque_nm": {}, "max_torque_tilt_nm": {}, "tilt_updates": 0,
                "eot_error_ms": None}]
    agg = aggregate(records, object_name="x", mode="motion", support_angle_deg=90.0, seed=3,
                    motor_ids=(1, 2))
    assert agg["max_torque_nm"] == {"1": {"mean": None, "sd": None},
                                    "2": {"mean": None, "sd": None}}
    assert agg["successes"] == 0 and agg["eot_error_ms"]["p50"] is None


def test_cli_has_demo_and_campaign_daemon() -> None:
    parser = build_parser()
    args = parser.parse_args(["sim", "campaign-daemon", "--object", "beverage-container",
                              "--mode", "motion", "--trials", "2", "--seed", "5"])
    assert args.handler.__module__ == "tiltd.cli.demo"
    assert (args.object, args.mode, args.trials, args.seed, args.record,
            args.compare_direct) == ("beverage-container", "motion", 2, 5, False, False)
    assert parser.parse_args(["sim", "campaign-daemon", "--compare-direct"]).compare_direct
    demo = parser.parse_args(["demo", "--lockstep", "--mode", "motion", "--json", "x.json"])
    assert demo.handler.__module__ == "tiltd.cli.demo" and demo.lockstep
