"""The "scoop" variant of the tuck's end and of the lift (opt-in, ``PickParams``).

Owns two small planning steps used only when asked for:

- ``flush_index``: where along a corner-following tuck the palm's tail lies along the object's
  bottom face (tail direction parallel to D -> A); ``PickParams.corner_stop_flush`` ends the
  tuck there instead of at the full planned turn.
- ``turn_lift``: a lift in joint space: the crank turns by ``crank_rad`` (its pin moving along
  its circle, away from the wall on a robot built for it) while the palm turns by ``turn_rad``
  (negative: clockwise in the scene plane, the tail's tip up, so the object slides towards the
  arc instead of off the tip).

Neither changes the default pick (``PickParams.corner_stop_flush = False``,
``PickParams.lift_style = "pin"``).

- ``robot_tuning`` / ``apply_tuning``: a robot description may carry a ``[pick]`` table, its own
  tuning of the pick (``PickParams`` field names, angles in radians); the controller applies it
  over the defaults, for the fields the caller left at their default value (never ``mode``).
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import fields, replace
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from tiltd.control.geometry import SceneGeometry
from tiltd.control.phases import PickParams
from tiltd.control.plan import JointPath
from tiltd.errors import ConfigError
from tiltd.kinematics import Kinematics, rot, tail_direction
from tiltd.robot import RobotDescription

_PACKAGED = "tiltd/data/robots/"


def robot_tuning(robot: RobotDescription) -> dict[str, Any]:
    """The ``[pick]`` table of the robot's description file (empty if none or unreadable).

    Raises:
        ConfigError: a key that is not a PickParams field, or a value of the wrong type.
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
        table = tomllib.loads(text).get("pick", {})
    except (OSError, tomllib.TOMLDecodeError):
        return {}
    defaults = {f.name: f.default for f in fields(PickParams)}
    out: dict[str, Any] = {}
    for key, value in table.items():
        if key not in defaults or key == "mode":
            raise ConfigError(src, f"pick.{key}", "expected a PickParams field other than mode")
        want = type(defaults[key])
        if want is float and isinstance(value, int) and not isinstance(value, bool):
            value = float(value)
        if not isinstance(value, want) or (want is not bool and isinstance(value, bool)):
            raise ConfigError(src, f"pick.{key}", f"expected {want.__name__}, got {value!r}")
        out[key] = value
    return out


def apply_tuning(params: PickParams, robot: RobotDescription) -> PickParams:
    """``params`` with the robot's ``[pick]`` tuning applied to fields still at default."""
    base = PickParams()
    tune = {k: v for k, v in robot_tuning(robot).items()
            if getattr(params, k) == getattr(base, k)}
    return replace(params, **tune) if tune else params


def flush_index(kin: Kinematics, geom: SceneGeometry, path: JointPath) -> tuple[int, float]:
    """(sample index, angle error rad) where the tail is most nearly parallel to the object's
    bottom face along ``path`` (its planned theta per sample)."""
    errs = []
    for q, th in zip(path.q, path.theta_rad, strict=True):
        td = rot(kin.fk(q).phi_rad) @ tail_direction(kin.robot.palm)
        bd = geom.bottom_dir(float(th))
        errs.append(math.atan2(td[0] * bd[1] - td[1] * bd[0], float(td @ bd)))
    k = int(np.argmin(np.abs(errs)))
    return k, float(errs[k])


def cut(path: JointPath, k: int) -> JointPath:
    """The first ``k + 1`` samples of ``path``, its sigma rescaled to [0, 1]."""
    k = max(1, k)
    return JointPath(path.name, path.sigma[:k + 1] / path.sigma[k], path.q[:k + 1].copy(),
                     path.theta_rad[:k + 1].copy())


def turn_lift(kin: Kinematics, q_start: np.ndarray, crank_rad: float, turn_rad: float,
              n: int = 120) -> JointPath:
    """Crank world angle += ``crank_rad``, palm orientation += ``turn_rad``, linearly in joint
    space from ``q_start``."""
    a0 = kin.crank_angles(q_start)[0]
    phi0 = kin.fk(q_start).phi_rad
    q1 = kin.unwrap_near(kin.motor_angles(a0 + crank_rad, phi0 + turn_rad - kin.mount), q_start)
    sig = np.linspace(0.0, 1.0, n)
    qs = q_start[None, :] + sig[:, None] * (q1 - q_start)[None, :]
    return JointPath("lift-turn", sig, qs, np.zeros(n))
