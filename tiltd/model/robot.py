"""Robot description: the palm's parallelogram five-bar, its motors and the palm's profile.

Owns the TOML schema of ``tiltd/data/robots/*.toml`` and its loader. The description is data:
link lengths, where the coaxial motor axes sit (point O), how the palm is pinned on the linkage,
the palm's profile (a circular proximal arc running tangentially into a flat distal tail), the
points X and Y on the arc, and per-motor ids, directions, zero offsets and joint limits.

Frames and units: the scene plane is x (horizontal, away from support #2) and z (up); support #1
(the table) is z = 0 and support #2 (the wall) passes through the origin. Angles are radians in
code (degrees only where a key says ``_deg``), lengths metres. The palm frame has its origin at
the arc's centre; its outward normals at the arc are given by angles in that frame.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from tiltd.data import read_toml
from tiltd.errors import ConfigError

ROLES = ("crank", "palm")


@dataclass(frozen=True, slots=True)
class MotorJoint:
    """One motor of the linkage.

    ``role`` "crank": the motor turns the crank O->J that carries the palm's pin J.
    ``role`` "palm": the motor turns the parallel crank, which sets the palm's orientation.
    World crank angle = direction * q_rad + zero_offset_rad (q at the output shaft).
    """

    motor_id: int
    role: str
    direction: int
    zero_offset_rad: float
    q_min_rad: float
    q_max_rad: float
    rated_torque_nm: float | None     # None: the motor's firmware profile says


@dataclass(frozen=True, slots=True)
class PalmProfile:
    """The palm's working face in the palm frame (origin at the arc centre).

    The arc runs over outward-normal angles ``arc_from_rad`` .. ``arc_to_rad`` (increasing); at
    ``arc_to_rad`` the flat tail leaves it tangentially for ``tail_length_m`` (the distal end).
    """

    arc_radius_m: float
    arc_from_rad: float
    arc_to_rad: float
    tail_length_m: float
    width_m: float
    thickness_m: float
    mass_kg: float
    x_normal_rad: float     # point X: contact at the start of tilting
    y_normal_rad: float     # point Y: contact at the end of tilting (the tuck's pivot)


@dataclass(frozen=True, slots=True)
class RobotDescription:
    """A whole robot: linkage, palm, motors. Built by :func:`load_robot`."""

    name: str
    source: str
    base_m: tuple[float, float]          # O: the coaxial motor axes, scene frame
    crank_m: float                       # |OJ|: crank of the "crank" motor
    parallel_m: float                    # |OK| = |JP|: parallel crank of the "palm" motor
    pin_m: tuple[float, float]           # J in the palm frame
    mount_rad: float                     # palm frame angle = parallel crank angle + mount
    link_mass_kg: float                  # each of the three links
    palm: PalmProfile
    motors: tuple[MotorJoint, ...]
    min_parallelogram_rad: float         # keep the two cranks at least this far from collinear

    def motor(self, role: str) -> MotorJoint:
        """The motor with ``role`` ("crank" or "palm")."""
        for m in self.motors:
            if m.role == role:
                return m
        raise KeyError(role)

    @property
    def motor_ids(self) -> tuple[int, ...]:
        return tuple(m.motor_id for m in self.motors)

    def to_dict(self) -> dict[str, Any]:
        """JSON-safe summary for logs."""
        return {
            "name": self.name, "source": self.source, "base_m": list(self.base_m),
            "crank_m": self.crank_m, "parallel_m": self.parallel_m, "pin_m": list(self.pin_m),
            "mount_rad": self.mount_rad,
            "motors": [{"id": m.motor_id, "role": m.role, "direction": m.direction,
                        "zero_offset_rad": m.zero_offset_rad} for m in self.motors],
        }


def _get(table: dict[str, Any], key: str, where: str) -> Any:
    if key not in table:
        raise ConfigError(where, key, "missing")
    return table[key]


def _num(table: dict[str, Any], key: str, where: str, *, positive: bool = False,
         default: float | None = None) -> float:
    value = table.get(key, default)
    if value is None:
        raise ConfigError(where, key, "missing; expected a number")
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ConfigError(where, key, f"expected a number, got {value!r}")
    x = float(value)
    if not math.isfinite(x) or (positive and x <= 0.0):
        raise ConfigError(where, key, f"expected a finite {'positive ' if positive else ''}"
                                      f"number, got {x}")
    return x


def _pair(table: dict[str, Any], key: str, where: str) -> tuple[float, float]:
    value = _get(table, key, where)
    if (not isinstance(value, list) or len(value) != 2
            or not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in value)):
        raise ConfigError(where, key, f"expected [x, z] in metres, got {value!r}")
    return (float(value[0]), float(value[1]))


def _table(data: dict[str, Any], key: str, where: str) -> dict[str, Any]:
    value = data.get(key)
    if not isinstance(value, dict):
        raise ConfigError(where, key, "expected a table")
    return value


def parse_robot(data: dict[str, Any], source: str) -> RobotDescription:
    """Validate a parsed TOML document into a :class:`RobotDescription`.

    Raises:
        ConfigError: naming ``source``, the key and what was expected.
    """
    top = _table(data, "robot", source)
    link = _table(data, "linkage", source)
    palm = _table(data, "palm", source)
    w_link = f"{source} [linkage]"
    w_palm = f"{source} [palm]"
    profile = PalmProfile(
        arc_radius_m=_num(palm, "arc_radius_m", w_palm, positive=True),
        arc_from_rad=math.radians(_num(palm, "arc_from_deg", w_palm)),
        arc_to_rad=math.radians(_num(palm, "arc_to_deg", w_palm)),
        tail_length_m=_num(palm, "tail_length_m", w_palm, positive=True),
        width_m=_num(palm, "width_m", w_palm, positive=True),
        thickness_m=_num(palm, "thickness_m", w_palm, positive=True),
        mass_kg=_num(palm, "mass_kg", w_palm, positive=True),
        x_normal_rad=math.radians(_num(palm, "x_normal_deg", w_palm)),
        y_normal_rad=math.radians(_num(palm, "y_normal_deg", w_palm)),
    )
    if not profile.arc_from_rad < profile.arc_to_rad <= profile.arc_from_rad + 1.5 * math.pi:
        raise ConfigError(w_palm, "arc_to_deg", "expected arc_from_deg < arc_to_deg <= from+270")
    for key, val in (("x_normal_deg", profile.x_normal_rad), ("y_normal_deg", profile.y_normal_rad)):
        if not profile.arc_from_rad <= val <= profile.arc_to_rad:
            raise ConfigError(w_palm, key, "expected an angle inside [arc_from_deg, arc_to_deg]")
    motors_raw = data.get("motors")
    if not isinstance(motors_raw, list) or len(motors_raw) != 2:
        raise ConfigError(source, "motors", "expected two [[motors]] tables")
    motors: list[MotorJoint] = []
    for i, m in enumerate(motors_raw):
        where = f"{source} [[motors]] #{i + 1}"
        if not isinstance(m, dict):
            raise ConfigError(where, "<table>", "expected a table")
        mid = _get(m, "id", where)
        if isinstance(mid, bool) or not isinstance(mid, int) or not 1 <= mid <= 0x7FF:
            raise ConfigError(where, "id", f"expected a CAN id 1..2047, got {mid!r}")
        role = _get(m, "role", where)
        if role not in ROLES:
            raise ConfigError(where, "role", f"expected one of {list(ROLES)}, got {role!r}")
        direction = _get(m, "direction", where)
        if direction not in (1, -1):
            raise ConfigError(where, "direction", f"expected 1 or -1, got {direction!r}")
        q_min = _num(m, "q_min_rad", where)
        q_max = _num(m, "q_max_rad", where)
        if not q_min < q_max:
            raise ConfigError(where, "q_max_rad", f"expected > q_min_rad ({q_min})")
        motors.append(MotorJoint(
            motor_id=mid, role=role, direction=int(direction),
            zero_offset_rad=_num(m, "zero_offset_rad", where, default=0.0),
            q_min_rad=q_min, q_max_rad=q_max,
            rated_torque_nm=(_num(m, "rated_torque_nm", where, positive=True)
                             if "rated_torque_nm" in m else None)))
    if sorted(m.role for m in motors) != sorted(ROLES):
        raise ConfigError(source, "motors", "expected one motor with role 'crank', one 'palm'")
    if motors[0].motor_id == motors[1].motor_id:
        raise ConfigError(source, "motors", "expected two different ids")
    name = top.get("name")
    if not isinstance(name, str) or not name:
        raise ConfigError(f"{source} [robot]", "name", "expected a non-empty string")
    return RobotDescription(
        name=name, source=source, base_m=_pair(link, "base_m", w_link),
        crank_m=_num(link, "crank_m", w_link, positive=True),
        parallel_m=_num(link, "parallel_m", w_link, positive=True),
        pin_m=_pair(palm, "pin_m", w_palm),
        mount_rad=math.radians(_num(palm, "mount_deg", w_palm)),
        link_mass_kg=_num(link, "link_mass_kg", w_link, positive=True, default=0.05),
        palm=profile, motors=tuple(motors),
        min_parallelogram_rad=math.radians(
            _num(link, "min_parallelogram_deg", w_link, default=15.0)),
    )


def load_robot(name_or_path: str | Path = "default") -> RobotDescription:
    """Load a robot description by packaged name (``tiltd/data/robots/<name>.toml``) or path.

    Raises:
        ConfigError: unknown name, unreadable file, bad TOML or an invalid key.
    """
    data, source = read_toml(name_or_path, "robots", "robot")
    return parse_robot(data, source)
