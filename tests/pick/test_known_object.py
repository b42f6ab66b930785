"""The pick is planned from the object as its catalogue describes it (what the robot knows);
a scenario's mass and friction overrides, a campaign's draw, are the simulated world's only."""

from __future__ import annotations

from dataclasses import replace
from types import SimpleNamespace
from typing import Any

import pytest

import tiltd.control.controller as controller_mod
import tiltd_sim.campaign as campaign
from tiltd.config import DaemonConfig
from tiltd.control import pick
from tiltd.model.objects import get_object
from tiltd.model.robot import load_robot
from tiltd.model.scenario import load_scenario

DRAW = {"mass_kg": 0.93, "mu_support": 0.27, "mu_palm": 0.55}


class _Stop(Exception):
    pass


def test_a_trial_plans_from_the_catalogue_object_and_simulates_the_draw(
        monkeypatch: pytest.MonkeyPatch) -> None:
    seen: dict[str, Any] = {}
    real_plant = campaign.PalmPlant

    def plant(robot: Any, scenario: Any, obj: Any = None, **kwargs: Any) -> Any:
        p = real_plant(robot, scenario, obj, **kwargs)
        seen["world"] = p.obj
        return p

    def controller(robot: Any, obj: Any, *args: Any, **kwargs: Any) -> Any:
        seen["plan"] = obj
        raise _Stop

    monkeypatch.setattr(campaign, "PalmPlant", plant)
    monkeypatch.setattr(campaign, "PickController", controller)
    sc = replace(load_scenario("yoga-90"), **DRAW)
    with pytest.raises(_Stop):
        campaign.run_pick(load_robot("default"), sc)
    catalogue = get_object("yoga-block")
    assert seen["plan"] == catalogue
    assert (seen["world"].mass_kg, seen["world"].mu_support, seen["world"].mu_palm) == (
        DRAW["mass_kg"], DRAW["mu_support"], DRAW["mu_palm"])


def test_a_campaign_gives_every_trial_the_same_known_object(
        monkeypatch: pytest.MonkeyPatch) -> None:
    known: list[Any] = []
    worlds: list[tuple[float, float, float]] = []

    def run_pick(robot: Any, sc: Any, params: Any, *, obj: Any, **kwargs: Any) -> Any:
        known.append(obj)
        worlds.append((sc.mass_kg, sc.mu_support, sc.mu_palm))
        raise _Stop

    monkeypatch.setattr(campaign, "run_pick", run_pick)
    heavy = replace(load_scenario("yoga-90"), mass_kg=DRAW["mass_kg"])   # the world's centre
    for _ in range(3):
        with pytest.raises(_Stop):
            campaign.run_campaign(load_robot("default"), heavy, campaign.PickParams(), 1,
                                  seed=len(known))
    assert all(k == get_object("yoga-block") for k in known)
    assert len(set(worlds)) == 3                 # the draws differ from trial to trial
    # drawn round the scenario's 0.93 kg (+-20 %), not round the catalogue's mass
    assert all(0.8 * DRAW["mass_kg"] <= m <= 1.2 * DRAW["mass_kg"] for m, _, _ in worlds)


def test_the_daemons_pick_plans_from_the_catalogue_object(
        monkeypatch: pytest.MonkeyPatch, tmp_path: Any) -> None:
    scenario = tmp_path / "heavy.toml"
    scenario.write_text('[scenario]\nname = "heavy"\nobject = "yoga-block"\n'
                        'support_angle_deg = 90.0\n'
                        f'mass_kg = {DRAW["mass_kg"]}\nmu_support = {DRAW["mu_support"]}\n')
    cfg = DaemonConfig()
    cfg = replace(cfg, sim=replace(cfg.sim, scenario=str(scenario)))
    seen: dict[str, Any] = {}

    def controller(robot: Any, obj: Any, *args: Any, **kwargs: Any) -> Any:
        seen["plan"] = obj
        raise _Stop

    monkeypatch.setattr(controller_mod, "PickController", controller)
    with pytest.raises(_Stop):
        pick.attach(SimpleNamespace(cfg=cfg, controller=None, run_info={}))
    assert seen["plan"] == get_object("yoga-block")
