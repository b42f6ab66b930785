"""Scenarios: which object the robot picks, at which support angle, with which overrides.

A scenario (``tiltd/data/scenarios/<name>.toml`` or a path) names the object and the support
angle and may override mass, frictions and placement. The robot's daemon and the simulator read
the same scenario; nothing here needs a simulator.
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
    return Scenario(
        name=str(sc.get("name", Path(source).stem)), object_name=obj,
        support_angle_rad=math.radians(angle),
        placement_m=num("placement_m", 0.0) or 0.0, mass_kg=num("mass_kg", None),
        mu_support=num("mu_support", None), mu_palm=num("mu_palm", None),
        timestep_s=num("timestep_s", 0.001) or 0.001,
    )


def resolve_object(scenario: Scenario, obj: Any = None) -> Any:
    """The scenario's object from the planner's catalogue, with the scenario's overrides."""
    base: Any = obj
    if base is None:
        from tiltd.model.objects import get_object
        base = get_object(scenario.object_name)
    changes: dict[str, Any] = {}
    for key in ("mass_kg", "mu_support", "mu_palm"):
        v = getattr(scenario, key)
        if v is not None:
            changes[key] = v
    out: Any = replace(base, **changes) if changes else base
    return out
