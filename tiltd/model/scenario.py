"""Scenarios: which object the robot picks, at which support angle, with which overrides.

A scenario (``tiltd/data/scenarios/<name>.toml`` or a path) names the object and the support
angle and may override mass, frictions and placement; ``catalogues = ["file.toml", ...]``
(paths relative to the scenario file) adds the user's catalogue files, so the object may be
one of theirs. The robot's daemon and the simulator read the same scenario, with the
deployment's ``[pick]`` section over it (:func:`pick_scenario`); nothing here needs a
simulator.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

from tiltd.data import read_toml
from tiltd.errors import ConfigError


@dataclass(frozen=True, slots=True)
class Scenario:
    """One simulated situation: which object, the support angle and overrides."""

    name: str
    object_name: str
    support_angle_rad: float
    placement_m: float = 0.0               # extra gap between the object and the wall
    mass_kg: float | None = None
    mu_support: float | None = None
    mu_palm: float | None = None
    timestep_s: float = 0.001
    catalogues: tuple[str, ...] = ()       # user catalogue files over the packaged one


def load_scenario(name_or_path: str | Path = "yoga-90") -> Scenario:
    """Load a scenario by packaged name or path.

    Raises:
        ConfigError: unknown name, bad TOML or an invalid key.
    """
    data, source = read_toml(name_or_path, "scenarios", "scenario")
    sc = data.get("scenario")
    if not isinstance(sc, dict):
        raise ConfigError(source, "scenario", "expected a [scenario] table")
    where = f"{source} [scenario]"

    def num(key: str, default: float | None) -> float | None:
        v = sc.get(key, default)
        if v is None:
            return None
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            raise ConfigError(where, key, f"expected a number, got {v!r}")
        return float(v)

    obj = sc.get("object")
    if not isinstance(obj, str) or not obj:
        raise ConfigError(where, "object", "expected an object name from the catalogue")
    angle = num("support_angle_deg", 90.0)
    assert angle is not None
    if not 30.0 <= angle <= 150.0:
        raise ConfigError(where, "support_angle_deg", f"expected 30..150, got {angle}")
    cats = sc.get("catalogues", [])
    if isinstance(cats, str):
        cats = [cats]
    if not isinstance(cats, list) or not all(isinstance(c, str) and c for c in cats):
        raise ConfigError(where, "catalogues", f"expected a list of file paths, got {cats!r}")
    here = Path(source).parent if Path(source).exists() else Path(".")
    catalogues = tuple(str(here / c) if not Path(c).is_absolute() else c for c in cats)
    return Scenario(
        name=str(sc.get("name", Path(source).stem)), object_name=obj, catalogues=catalogues,
        support_angle_rad=math.radians(angle),
        placement_m=num("placement_m", 0.0) or 0.0, mass_kg=num("mass_kg", None),
        mu_support=num("mu_support", None), mu_palm=num("mu_palm", None),
        timestep_s=num("timestep_s", 0.001) or 0.001,
    )


def pick_scenario(cfg: Any) -> Scenario:
    """The scenario a deployment picks in: ``sim.scenario`` with the ``[pick]`` section over
    it (``pick.object``, ``pick.catalogues``, ``pick.support_angle_deg``). A ``pick.object``
    other than the scenario's drops the scenario's mass and friction overrides (they describe
    the scenario's object).

    Raises:
        ConfigError: the scenario file or a catalogue is invalid.
    """
    sc = load_scenario(cfg.sim.scenario)
    pick = getattr(cfg, "pick", None)
    if pick is None:
        return sc
    changes: dict[str, Any] = {}
    if pick.object and pick.object != sc.object_name:
        changes.update(object_name=pick.object, mass_kg=None, mu_support=None, mu_palm=None,
                       name=f"{pick.object}-{sc.name}")
    if pick.catalogues:
        changes["catalogues"] = sc.catalogues + tuple(pick.catalogues)
    if pick.support_angle_deg > 0.0:
        changes["support_angle_rad"] = math.radians(pick.support_angle_deg)
    return replace(sc, **changes) if changes else sc


def nominal_object(scenario: Scenario) -> Any:
    """The scenario's object as its catalogue describes it, without the scenario's mass and
    friction overrides (what the robot knows of it: the design check's input; a campaign's
    draws perturb the simulated world around it)."""
    from tiltd.model.objects import get_object
    return get_object(scenario.object_name, catalogues=scenario.catalogues)


def resolve_object(scenario: Scenario, obj: Any = None) -> Any:
    """The scenario's object from the catalogues (packaged, then the scenario's files), with
    the scenario's overrides."""
    base: Any = obj
    if base is None:
        from tiltd.model.objects import get_object
        base = get_object(scenario.object_name, catalogues=scenario.catalogues)
    changes: dict[str, Any] = {}
    for key in ("mass_kg", "mu_support", "mu_palm"):
        v = getattr(scenario, key)
        if v is not None:
            changes[key] = v
    out: Any = replace(base, **changes) if changes else base
    return out
