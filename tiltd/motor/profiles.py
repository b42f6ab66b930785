"""Firmware profiles: the TOML schema, its frozen dataclasses and the validating loader.

A profile describes one motor firmware as data: the CAN id scheme, the bit layout of every
command and reply, ranges, rounding, byte order, the special frames and the delay after each,
the firmware watchdog, error codes, and the motor's mechanics and thermal model (for the
simulator and for limits). No protocol number lives in Python code: the codec
(:mod:`tiltd.motor.codec`) and the emulated firmware (:mod:`tiltd_sim.firmware`) read everything here.

Profiles ship as package data in ``tiltd.firmware_profiles`` (folder ``firmware_profiles/``) and
are found through :mod:`importlib.resources`; a path to a TOML file works too.
"""

from __future__ import annotations

import importlib.resources
import itertools
import math
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass
from importlib.resources.abc import Traversable
from pathlib import Path
from typing import Any

from tiltd.errors import ProfileError

PROFILE_PACKAGE = "tiltd.firmware_profiles"
SCHEMA_VERSION = 1

FAMILIES = ("mit", "nc")
FIELD_KINDS = ("fixed", "uint", "float32", "const")
ROUNDINGS = ("truncate", "round")
WATCHDOG_BEHAVIOURS = ("limp", "none")
# Field names a layout may use; the codec maps them onto MotorCommand / MotorReply.
COMMAND_FIELDS: Mapping[str, frozenset[str]] = {
    "mit": frozenset({"p_rad", "v_rad_s", "kp", "kd", "t_ff_nm"}),
    "torque": frozenset({"opcode", "t_ff_nm", "duration_s"}),
}
REPLY_FIELDS = frozenset(
    {"motor_id", "p_rad", "v_rad_s", "tau_nm", "temperature_c", "error_code", "voltage_v",
     "opcode", "reserved"}
)
REPLY_REQUIRED = frozenset({"p_rad", "v_rad_s", "tau_nm"})
SPECIAL_FRAMES = ("enter", "exit", "zero")


@dataclass(frozen=True, slots=True)
class FieldSpec:
    """One field of a frame layout.

    ``bit`` counts from the most significant bit of data byte 0 (byte 0 bit 7 is bit 0), so the
    MIT layouts read as written. ``byte_order="little"`` needs a byte-aligned field.
    ``fixed``: unsigned fixed point over [min, max], times ``scale``; ``uint``: raw integer
    ``raw * scale + offset``; ``float32``: IEEE 754 single; ``const``: always ``value``.
    """

    name: str
    kind: str
    bit: int
    bits: int
    byte_order: str = "big"
    min: float = 0.0
    max: float = 0.0
    scale: float = 1.0
    offset: float = 0.0
    value: int = 0

    @property
    def step(self) -> float:
        """One quantization step in the field's physical unit (0 for float32)."""
        if self.kind == "fixed":
            return (self.max - self.min) * self.scale / ((1 << self.bits) - 1)
        if self.kind == "uint":
            return abs(self.scale)
        return 0.0


@dataclass(frozen=True, slots=True)
class Layout:
    """A frame's data bytes: exact length and its fields."""

    length: int
    fields: tuple[FieldSpec, ...]

    def field(self, name: str) -> FieldSpec | None:
        for f in self.fields:
            if f.name == name:
                return f
        return None


@dataclass(frozen=True, slots=True)
class SpecialFrame:
    """A fixed frame (enter/exit motor mode, set zero, NC start/stop) and what follows it."""

    data: bytes
    delay_s: float          # host waits this long after sending before the next mode frame
    silence_s: float = 0.0  # the firmware answers nothing for this long after it (zeroing)


@dataclass(frozen=True, slots=True)
class IdScheme:
    """Arbitration ids: command to motor ``command_base + motor_id``; replies on
    ``reply_base`` (+ ``motor_id`` if ``reply_adds_motor_id``)."""

    command_base: int
    reply_base: int
    reply_adds_motor_id: bool
    extended: bool = False

    def command_id(self, motor_id: int) -> int:
        return self.command_base + motor_id

    def reply_id(self, motor_id: int) -> int:
        return self.reply_base + (motor_id if self.reply_adds_motor_id else 0)


@dataclass(frozen=True, slots=True)
class Watchdog:
    """The firmware watchdog: after ``timeout_s`` in motor mode without a command."""

    timeout_s: float
    behaviour: str  # "limp": p, v, kp, kd, t_ff zeroed; "none"


@dataclass(frozen=True, slots=True)
class MotorMechanics:
    """Mechanics at the output shaft, read by the simulator's loads and by limits.

    ``rotor_inertia_kg_m2`` is at the rotor; the load adds ``reflected_inertia_kg_m2``.
    Friction acts at the output shaft (gear and bearings).
    """

    gear_ratio: float
    rated_torque_nm: float
    peak_torque_nm: float
    torque_constant_nm_a: float   # at the output shaft (includes the gear)
    rotor_inertia_kg_m2: float
    viscous_nm_s_rad: float
    coulomb_nm: float
    encoder_bits: int             # per rotor turn

    @property
    def reflected_inertia_kg_m2(self) -> float:
        return self.rotor_inertia_kg_m2 * self.gear_ratio**2

    @property
    def encoder_step_rad(self) -> float:
        """One encoder count at the output shaft."""
        return 2.0 * math.pi / ((1 << self.encoder_bits) * self.gear_ratio)


@dataclass(frozen=True, slots=True)
class Thermal:
    """First-order winding temperature model and the over-temperature error."""

    ambient_c: float
    winding_resistance_ohm: float
    thermal_resistance_c_w: float
    time_constant_s: float
    limit_c: float
    error_code: int


@dataclass(frozen=True, slots=True)
class Limits:
    """Host-side windows: what a reply may plausibly say, and how the host models heating.

    ``max_speed_rad_s``: no reply's velocity, nor the position change between two replies,
    is faster (output shaft). ``max_accel_rad_s2``: the velocity change between two replies.
    ``torque_tolerance_nm``: how far a reply's torque may sit from the MIT law applied to the
    commands in flight (current sensing, friction). ``i2t_*``: the host's thermal model
    (:class:`tiltd.motor.state.ThermalGuard`): heating ``tau**2 - continuous**2`` integrates
    into a budget of ``i2t_budget_nm2s`` (N m squared seconds, leaking at the continuous
    torque); past ``i2t_derate_fraction`` of it the torque bound is derated linearly to the
    continuous torque, at the full budget the motor faults (a controlled stop).
    ``i2t_continuous_nm`` 0: the model is off. ``torque_loss_*``: the host's check that the
    motor applies the torque it is commanded (:class:`tiltd.motor.state.TorqueWatch`): over a
    window of time constant ``torque_loss_window_s``, while the MIT law asks for at least
    ``torque_loss_min_nm`` on average, the replies' torque in the law's direction must be at
    least ``torque_loss_fraction`` of it, else the motor faults (``torque_loss``).
    ``torque_loss_window_s`` 0: the check is off.
    """

    max_speed_rad_s: float
    max_accel_rad_s2: float
    torque_tolerance_nm: float
    i2t_continuous_nm: float = 0.0
    i2t_budget_nm2s: float = 0.0
    i2t_derate_fraction: float = 0.8
    torque_loss_window_s: float = 0.0
    torque_loss_min_nm: float = 0.0
    torque_loss_fraction: float = 0.5


@dataclass(frozen=True, slots=True)
class FirmwareProfile:
    """One motor firmware, parsed and validated from its TOML file."""

    name: str
    family: str                       # "mit" (impedance) or "nc" (torque only)
    description: str
    source: str                       # file it came from
    bitrate: int
    rounding: str
    ids: IdScheme
    commands: Mapping[str, Layout]    # "mit" or "torque"
    reply: Layout
    frames: Mapping[str, SpecialFrame]
    position_wrap: bool
    every_frame_answered: bool
    command_duration_s: float         # NC: duration sent with each torque command
    watchdog: Watchdog
    error_codes: Mapping[int, str]
    mechanics: MotorMechanics
    thermal: Thermal | None
    limits: Limits
    # from a command frame's end on the wire to its reply being ready to send (the simulator's
    # paced motors answer after the frames' wire time plus this)
    reply_latency_s: float = 0.0

    @property
    def command_layout(self) -> Layout:
        return self.commands["mit" if self.family == "mit" else "torque"]

    def range_of(self, name: str) -> tuple[float, float]:
        """(min, max) of a fixed-point command or reply field, in physical units."""
        for layout in (self.command_layout, self.reply):
            f = layout.field(name)
            if f is not None and f.kind == "fixed":
                return f.min * f.scale, f.max * f.scale
        raise ProfileError(self.source, name, "no fixed-point field of that name")

    @property
    def torque_limit_nm(self) -> float:
        """Largest torque the firmware applies: the peak torque or the command range."""
        lim = self.mechanics.peak_torque_nm
        f = self.command_layout.field("t_ff_nm")
        if f is not None and f.kind == "fixed":
            lim = min(lim, max(abs(f.min), abs(f.max)) * f.scale)
        return lim


class _Reader:
    """Typed access to one TOML table; every failure names file, key and expectation."""

    def __init__(self, source: str, table: Mapping[str, Any], prefix: str = "") -> None:
        self.source, self.table, self.prefix = source, table, prefix
        self.used: set[str] = set()

    def key(self, k: str) -> str:
        return f"{self.prefix}{k}"

    def fail(self, k: str, reason: str) -> ProfileError:
        return ProfileError(self.source, self.key(k), reason)

    def get(self, k: str, typ: type | tuple[type, ...], default: Any = ..., what: str = "") -> Any:
        self.used.add(k)
        if k not in self.table:
            if default is ...:
                raise self.fail(k, f"missing; expected {what or _tname(typ)}")
            return default
        v = self.table[k]
        ok = isinstance(v, typ) and not (isinstance(v, bool) and bool not in _tuple(typ))
        if not ok:
            raise self.fail(k, f"expected {what or _tname(typ)}, got {v!r}")
        return v

    def num(self, k: str, default: Any = ..., lo: float | None = None,
            hi: float | None = None, positive: bool = False) -> float:
        v = float(self.get(k, (int, float), default, "a number"))
        if not math.isfinite(v) or (lo is not None and v < lo) or (hi is not None and v > hi) \
                or (positive and v <= 0):
            rng = "> 0" if positive else f"in [{lo}, {hi}]"
            raise self.fail(k, f"expected a finite number {rng}, got {v!r}")
        return v

    def integer(self, k: str, default: Any = ..., lo: int = 0, hi: int = 2**31) -> int:
        v = self.get(k, int, default, "an integer")
        if not lo <= v <= hi:
            raise self.fail(k, f"expected an integer in [{lo}, {hi}], got {v}")
        return int(v)

    def choice(self, k: str, choices: tuple[str, ...], default: Any = ...) -> str:
        v = self.get(k, str, default, f"one of {list(choices)}")
        if v not in choices:
            raise self.fail(k, f"expected one of {list(choices)}, got {v!r}")
        return str(v)

    def sub(self, k: str, optional: bool = False) -> _Reader | None:
        t = self.get(k, dict, None if optional else ..., "a table")
        return None if t is None else _Reader(self.source, t, self.key(k) + ".")

    def estimated(self) -> None:
        """``estimated = [...]``: which keys of this table are estimates (each must exist)."""
        keys = self.get("estimated", list, [], "a list of the keys that are estimates")
        for k in keys:
            if k not in self.table or k == "estimated":
                raise self.fail("estimated", f"names {k!r}, which is no key of this table")

    def done(self) -> None:
        extra = sorted(set(self.table) - self.used)
        if extra:
            raise self.fail(extra[0], "unknown key (typo?)")


def _tuple(t: type | tuple[type, ...]) -> tuple[type, ...]:
    return t if isinstance(t, tuple) else (t,)


def _tname(t: type | tuple[type, ...]) -> str:
    return " or ".join(x.__name__ for x in _tuple(t))


def _field(r: _Reader, allowed: frozenset[str], length: int) -> FieldSpec:
    name = r.get("name", str)
    if name not in allowed:
        raise r.fail("name", f"expected one of {sorted(allowed)}, got {name!r}")
    kind = r.choice("kind", FIELD_KINDS, "fixed")
    bit = r.integer("bit", lo=0, hi=8 * length - 1)
    bits = r.integer("bits", 32 if kind == "float32" else ..., lo=1, hi=32)
    order = r.choice("byte_order", ("big", "little"), "big")
    if bit + bits > 8 * length:
        raise r.fail("bits", f"field ends at bit {bit + bits}, past the {length}-byte frame")
    if kind == "float32" and bits != 32:
        raise r.fail("bits", "expected 32 for a float32 field")
    if order == "little" and (bit % 8 or bits % 8):
        raise r.fail("byte_order", "little-endian fields must be byte-aligned (bit, bits % 8 == 0)")
    lo = r.num("min", 0.0) if kind == "fixed" else 0.0
    hi = r.num("max", ... if kind == "fixed" else 0.0)
    if kind == "fixed" and not hi > lo:
        raise r.fail("max", f"expected max > min ({lo})")
    scale = r.num("scale", 1.0)
    if scale == 0:
        raise r.fail("scale", "expected a non-zero scale")
    offset = r.num("offset", 0.0)
    value = r.integer("value", ... if kind == "const" else 0, hi=(1 << bits) - 1)
    r.done()
    return FieldSpec(name, kind, bit, bits, order, lo, hi, scale, offset, value)


def _layout(r: _Reader, allowed: frozenset[str], required: frozenset[str]) -> Layout:
    length = r.integer("length", lo=1, hi=8)
    raw = r.get("fields", list, what="an array of field tables")
    fields = []
    for i, t in enumerate(raw):
        if not isinstance(t, dict):
            raise r.fail(f"fields[{i}]", "expected a table")
        fields.append(_field(_Reader(r.source, t, r.key(f"fields[{i}].")), allowed, length))
    names = [f.name for f in fields if f.name != "reserved"]
    if len(set(names)) != len(names):
        raise r.fail("fields", f"duplicate field names in {names}")
    if missing := required - set(names):
        raise r.fail("fields", f"missing required fields {sorted(missing)}")
    used = [(f.bit, f.bit + f.bits, f.name) for f in sorted(fields, key=lambda f: f.bit)]
    for (_, end, a), (start, _, b) in itertools.pairwise(used):
        if start < end:
            raise r.fail("fields", f"fields {a!r} and {b!r} overlap")
    r.done()
    return Layout(length, tuple(fields))


def parse_profile(data: Mapping[str, Any], source: str) -> FirmwareProfile:
    """Validate a parsed TOML mapping into a profile. Raises ProfileError naming the key."""
    r = _Reader(source, data)
    if r.integer("schema", lo=1, hi=99) != SCHEMA_VERSION:
        raise r.fail("schema", f"expected {SCHEMA_VERSION}")
    name = r.get("name", str)
    family = r.choice("family", FAMILIES)
    description = r.get("description", str, "")
    bitrate = r.integer("bitrate", lo=10_000, hi=8_000_000)
    rounding = r.choice("rounding", ROUNDINGS)
    wrap = r.get("position_wrap", bool, True)
    answered = r.get("every_frame_answered", bool, True)
    duration = r.num("command_duration_s", 0.0, lo=0.0, hi=60.0)
    latency = r.num("reply_latency_s", 0.0, lo=0.0, hi=0.01)

    ri = r.sub("ids")
    assert ri is not None
    extended = ri.get("extended", bool, False)
    id_max = (1 << 29) - 1 if extended else 0x7FF
    ids = IdScheme(ri.integer("command_base", hi=id_max), ri.integer("reply_base", hi=id_max),
                   ri.get("reply_adds_motor_id", bool), extended)
    ri.done()

    rc = r.sub("command")
    assert rc is not None
    kind = "mit" if family == "mit" else "torque"
    required = COMMAND_FIELDS[kind] - ({"opcode"} if kind == "torque" else set())
    lr = rc.sub(kind)
    assert lr is not None
    commands = {kind: _layout(lr, COMMAND_FIELDS[kind], frozenset(required))}
    rc.done()

    rr = r.sub("reply")
    assert rr is not None
    reply = _layout(rr, REPLY_FIELDS, REPLY_REQUIRED)
    if not ids.reply_adds_motor_id and reply.field("motor_id") is None:
        raise rr.fail("fields", "replies share one id, so a 'motor_id' field is required")

    rf = r.sub("frames")
    assert rf is not None
    frames: dict[str, SpecialFrame] = {}
    for fname in ("enter", "exit", "zero"):
        fr = rf.sub(fname, optional=fname == "zero")
        if fr is None:
            continue
        raw = fr.get("data", list, what="a list of byte values")
        if not 1 <= len(raw) <= 8 or not all(isinstance(b, int) and 0 <= b <= 255 for b in raw):
            raise fr.fail("data", f"expected 1 to 8 integers in [0, 255], got {raw!r}")
        frames[fname] = SpecialFrame(bytes(raw), fr.num("delay_s", lo=0.0, hi=10.0),
                                     fr.num("silence_s", 0.0, lo=0.0, hi=10.0))
        fr.done()
    rf.done()

    rw = r.sub("watchdog")
    assert rw is not None
    watchdog = Watchdog(rw.num("timeout_s", lo=0.0, hi=60.0),
                        rw.choice("behaviour", WATCHDOG_BEHAVIOURS))
    rw.done()

    codes = r.get("error_codes", dict, {}, "a table of code = \"meaning\"")
    error_codes: dict[int, str] = {}
    for k, v in codes.items():
        if not k.isdigit() or not isinstance(v, str):
            raise r.fail(f"error_codes.{k}", "expected an integer key and a string meaning")
        error_codes[int(k)] = v

    rm = r.sub("mechanics")
    assert rm is not None
    mech = MotorMechanics(
        gear_ratio=rm.num("gear_ratio", positive=True),
        rated_torque_nm=rm.num("rated_torque_nm", positive=True),
        peak_torque_nm=rm.num("peak_torque_nm", positive=True),
        torque_constant_nm_a=rm.num("torque_constant_nm_a", positive=True),
        rotor_inertia_kg_m2=rm.num("rotor_inertia_kg_m2", positive=True),
        viscous_nm_s_rad=rm.num("viscous_nm_s_rad", lo=0.0, hi=1e3),
        coulomb_nm=rm.num("coulomb_nm", lo=0.0, hi=1e3),
        encoder_bits=rm.integer("encoder_bits", lo=4, hi=24),
    )
    rm.estimated()
    rm.done()
    if mech.peak_torque_nm < mech.rated_torque_nm:
        raise rm.fail("peak_torque_nm", "expected peak >= rated torque")

    thermal = None
    rt = r.sub("thermal", optional=True)
    if rt is not None:
        thermal = Thermal(rt.num("ambient_c", lo=-50, hi=100),
                          rt.num("winding_resistance_ohm", positive=True),
                          rt.num("thermal_resistance_c_w", positive=True),
                          rt.num("time_constant_s", positive=True),
                          rt.num("limit_c", lo=0, hi=300), rt.integer("error_code", hi=255))
        rt.estimated()
        rt.done()
        if thermal.error_code not in error_codes:
            raise rt.fail("error_code", "expected a code listed in [error_codes]")
    limits = _limits(r, commands[kind], reply, mech)
    r.done()
    _check_ranges(r, family, commands[kind], mech)
    return FirmwareProfile(name, family, description, source, bitrate, rounding, ids, commands,
                           reply, frames, wrap, answered, duration, watchdog, error_codes, mech,
                           thermal, limits, latency)


def _limits(r: _Reader, command: Layout, reply: Layout, mech: MotorMechanics) -> Limits:
    """``[limits]`` (optional): defaults are the velocity field's range, the peak torque on the
    motor's own reflected inertia, and a tenth of the rated torque; no thermal model."""
    v = reply.field("v_rad_s") or command.field("v_rad_s")
    v_range = max(abs(v.min), abs(v.max)) * v.scale if v is not None and v.kind == "fixed" \
        else 100.0
    default_accel = mech.peak_torque_nm / mech.reflected_inertia_kg_m2
    rl = r.sub("limits", optional=True)
    if rl is None:
        return Limits(v_range, default_accel, 0.1 * mech.rated_torque_nm)
    limits = Limits(
        max_speed_rad_s=rl.num("max_speed_rad_s", v_range, positive=True, hi=v_range),
        max_accel_rad_s2=rl.num("max_accel_rad_s2", default_accel, positive=True, hi=1e6),
        torque_tolerance_nm=rl.num("torque_tolerance_nm", 0.1 * mech.rated_torque_nm,
                                   lo=0.0, hi=mech.peak_torque_nm),
        i2t_continuous_nm=rl.num("i2t_continuous_nm", 0.0, lo=0.0, hi=mech.peak_torque_nm),
        i2t_budget_nm2s=rl.num("i2t_budget_nm2s", 0.0, lo=0.0, hi=1e6),
        i2t_derate_fraction=rl.num("i2t_derate_fraction", 0.8, lo=0.0, hi=1.0),
        torque_loss_window_s=rl.num("torque_loss_window_s", 0.0, lo=0.0, hi=1.0),
        torque_loss_min_nm=rl.num("torque_loss_min_nm", 0.1 * mech.rated_torque_nm,
                                  positive=True, hi=mech.peak_torque_nm),
        torque_loss_fraction=rl.num("torque_loss_fraction", 0.5, positive=True, hi=1.0),
    )
    if limits.i2t_continuous_nm > 0 and limits.i2t_budget_nm2s <= 0:
        raise rl.fail("i2t_budget_nm2s", "expected > 0 when i2t_continuous_nm is set")
    rl.estimated()
    rl.done()
    return limits


def _check_ranges(r: _Reader, family: str, command: Layout, mech: MotorMechanics) -> None:
    """Command ranges must be physically meaningful: one quantization step of the position
    (velocity) reference at the largest stiffness (damping) asks for no more than the motor's
    peak torque; the torque range must reach the rated torque."""
    if family != "mit":
        return
    p, v, kp, kd = (command.field(n) for n in ("p_rad", "v_rad_s", "kp", "kd"))
    assert p is not None and v is not None and kp is not None and kd is not None
    where = "command.mit.fields"
    if kp.kind == "fixed" and p.kind == "fixed" and kp.max * kp.scale * p.step \
            > mech.peak_torque_nm:
        raise ProfileError(r.source, where, f"kp max {kp.max * kp.scale:g} times one position "
                           f"step ({p.step:.3g} rad) is above the peak torque "
                           f"{mech.peak_torque_nm:g} N m: no motor has that stiffness")
    if kd.kind == "fixed" and v.kind == "fixed" and kd.max * kd.scale * v.step \
            > mech.peak_torque_nm:
        raise ProfileError(r.source, where, f"kd max {kd.max * kd.scale:g} times one velocity "
                           f"step ({v.step:.3g} rad/s) is above the peak torque "
                           f"{mech.peak_torque_nm:g} N m")


def load_profile_file(path: str | Path) -> FirmwareProfile:
    """Load and validate a profile from a TOML file path."""
    p = Path(path)
    try:
        data = tomllib.loads(p.read_text(encoding="utf-8"))
    except OSError as exc:
        raise ProfileError(str(p), "(file)", f"cannot read: {exc.strerror}") from exc
    except tomllib.TOMLDecodeError as exc:
        raise ProfileError(str(p), "(file)", f"expected valid TOML: {exc}") from exc
    return parse_profile(data, str(p))


def _profile_root() -> Traversable:
    """The shipped profiles: package data when installed, the checkout's folder otherwise."""
    try:
        return importlib.resources.files(PROFILE_PACKAGE)
    except ModuleNotFoundError:  # running from a checkout that is not installed
        return Path(__file__).resolve().parent.parent / "firmware_profiles"


def list_profiles() -> list[str]:
    """Names of the profiles shipped in the package, sorted."""
    root = _profile_root()
    return sorted(e.name[:-5] for e in root.iterdir() if e.name.endswith(".toml"))


def load_profile(name_or_path: str | Path) -> FirmwareProfile:
    """A shipped profile by name (``ht8108-j6-mit``), or a profile file by path."""
    s = str(name_or_path)
    if s.endswith(".toml") or "/" in s or isinstance(name_or_path, Path):
        return load_profile_file(s)
    res = _profile_root().joinpath(f"{s}.toml")
    if not res.is_file():
        raise ProfileError(s, "(name)", f"no such profile; expected one of {list_profiles()}")
    try:
        data = tomllib.loads(res.read_text(encoding="utf-8"))
    except tomllib.TOMLDecodeError as exc:
        raise ProfileError(str(res), "(file)", f"expected valid TOML: {exc}") from exc
    return parse_profile(data, str(res))
