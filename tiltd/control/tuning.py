"""A robot's own tuning of the pick: the ``[pick]`` table of a robot description.

``robot_tuning`` reads it (``PickParams`` field names, angles in radians; every number is per
robot: what depends on the object is planned, :mod:`tiltd.control.pickplan`) and
``apply_tuning`` applies it over the defaults, for the fields the caller left at their default
value (never ``mode``). The meaning of each field is in the docs (The pick, per-robot tuning).
A ``[pick.objects.<name>]`` table (per-object numbers) is refused with the file and the key.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import fields, replace
from importlib import resources
from pathlib import Path
from collections.abc import Sequence
from typing import Any

from tiltd.control.phases import PickParams
from tiltd.errors import ConfigError
from tiltd.model.robot import RobotDescription

_PACKAGED = "tiltd/data/robots/"


def robot_tuning(robot: RobotDescription, object_name: str | None = None) -> dict[str, Any]:
    """The ``[pick]`` table of the robot's description file (empty if none or unreadable).
    ``object_name`` is not used (nothing in a robot file is per object); callers may pass it.

    Raises:
        ConfigError: a key that is not a PickParams field, a value of the wrong type, or a
            per-object table (``pick.objects``).
    """
    src = robot.source
    path = Path(src)
    try:
        if path.is_file():
            text = path.read_text("utf-8")
        elif src.startswith(_PACKAGED):
            text = resources.files("tiltd.data").joinpath(
                "robots", src[len(_PACKAGED):]).read_text("utf-8")
        else:
            return {}
        table = dict(tomllib.loads(text).get("pick", {}))
    except (OSError, tomllib.TOMLDecodeError):
        return {}
    if "objects" in table:
        sub = table["objects"]
        name = next(iter(sub), "") if isinstance(sub, dict) else ""
        raise ConfigError(src, f"pick.objects{'.' + name if name else ''}",
                          "per-object numbers are not allowed in a robot file: the pick of "
                          "each object is planned (tiltd.control.pickplan); keep only "
                          "per-robot [pick] fields")
    return _checked(src, "pick", table)


def _checked(src: str, where: str, table: dict[str, Any]) -> dict[str, Any]:
    defaults = {f.name: f.default for f in fields(PickParams)}
    out: dict[str, Any] = {}
    for key, value in table.items():
        if key not in defaults or key == "mode":
            raise ConfigError(src, f"{where}.{key}",
                              "expected a PickParams field other than mode")
        want = type(defaults[key])
        if want is float and isinstance(value, int) and not isinstance(value, bool):
            value = float(value)
        if want is tuple:
            value = _waypoints(src, f"{where}.{key}", value)
        if not isinstance(value, want) or (want is not bool and isinstance(value, bool)):
            raise ConfigError(src, f"{where}.{key}", f"expected {want.__name__}, got {value!r}")
        if want is float and not math.isfinite(value):
            raise ConfigError(src, f"{where}.{key}", f"expected a finite number, got {value!r}")
        if want is tuple and not all(math.isfinite(x) for w in value for x in w):
            raise ConfigError(src, f"{where}.{key}", "expected finite angles")
        if key.startswith(("kp_", "kd_")) and value < 0.0:
            raise ConfigError(src, f"{where}.{key}", f"expected a gain >= 0, got {value!r}")
        out[key] = value
    for key in (k for k in out if k.startswith(("kp_", "kd_"))):
        top = "kp_max" if key.startswith("kp_") else "kd_max"
        hi = out.get(top, defaults[top])
        if out[key] > hi:
            raise ConfigError(src, f"{where}.{key}", f"expected at most {top} = {hi:g} (every "
                                                     f"pick command is clipped to it), got "
                                                     f"{out[key]!r}")
    return out


def _waypoints(src: str, where: str, value: Any) -> tuple[tuple[float, float], ...]:
    """A list of [crank, palm] motor angle pairs (rad) as a tuple of float pairs."""
    ok = isinstance(value, list) and all(
        isinstance(w, list) and len(w) == 2 and all(
            isinstance(x, int | float) and not isinstance(x, bool) for x in w) for w in value)
    if not ok:
        raise ConfigError(src, where, f"expected a list of [crank, palm] pairs, got {value!r}")
    return tuple((float(w[0]), float(w[1])) for w in value)


def apply_tuning(params: PickParams, robot: RobotDescription,
                 object_name: str | None = None) -> PickParams:
    """``params`` with the robot's ``[pick]`` tuning applied to fields still at default
    (``object_name`` is not used: the object's fields come from :mod:`tiltd.control.pickplan`)."""
    base = PickParams()
    tune = {k: v for k, v in robot_tuning(robot).items()
            if getattr(params, k) == getattr(base, k)}
    return replace(params, **tune) if tune else params


def checked_tuning(robot: RobotDescription, profiles: Sequence[str]) -> dict[str, Any]:
    """:func:`robot_tuning` with the gains the pick commands (``kp_*``, ``kd_*`` but the
    clips ``kp_max``/``kd_max``) within the kp/kd range of every named firmware profile
    (the motors'): refused, not clamped by the host's bound later. Raises ConfigError
    naming the robot file and the key."""
    from tiltd.motor.profiles import load_profile

    tuning = robot_tuning(robot)
    loaded = {name: load_profile(name) for name in profiles}
    for key, value in tuning.items():
        if key.startswith(("kp_", "kd_")) and key not in ("kp_max", "kd_max"):
            field_name = "kp" if key.startswith("kp_") else "kd"
            for p in loaded.values():
                if p.family == "mit" and value > p.range_of(field_name)[1]:
                    raise ConfigError(robot.source, f"pick.{key}",
                                      f"expected at most {p.range_of(field_name)[1]:g}, the "
                                      f"{field_name} range of profile {p.name}, got {value!r}")
    return tuning
