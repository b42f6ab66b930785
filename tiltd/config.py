"""The deployment configuration: layered sources parsed once into frozen dataclasses.

Layers, later wins: built-in defaults (the simulator on the ``virtual`` bus, zenoh on loopback)
< ``--config FILE`` (TOML) < ``TILTD_*`` environment variables < command-line overrides.

Environment mapping: ``TILTD_<SECTION>__<FIELD>=value`` (double underscore between the parts,
case-insensitive), e.g. ``TILTD_CAN__CHANNEL=can0``, ``TILTD_CONTROL__RATE_HZ=500``,
``TILTD_REALTIME__CPU_AFFINITY=[1]``. A motor field is addressed by the motor's CAN id:
``TILTD_MOTORS__2__DIRECTION=-1``. Values are read as TOML values where they parse as one
(``true``, ``500``, ``[1, 2]``, ``"x"``) and as plain strings otherwise. ``TILTD_CONFIG`` names
the config file when ``--config`` is not given. Command-line overrides use the same dotted
keys: ``--set can.channel=can0`` or ``--set motors.2.direction=-1``.

Every unknown key and bad value fails with :class:`tiltd.errors.ConfigError` naming the source
(file path, environment variable or flag), the key and what was expected.
"""

from __future__ import annotations

import dataclasses
import ipaddress
import json
import math
import os
import tomllib
import typing
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from tiltd.errors import ConfigError
from tiltd.names import DEFAULT_ENDPOINT, DEFAULT_ROBOT

ENV_PREFIX = "TILTD_"
ENV_CONFIG_FILE = "TILTD_CONFIG"
WAKE_MODES = ("sleep", "spin", "timerfd", "thread", "busy")
SIM_RESPONDERS = ("process", "inline", "thread")


@dataclass(frozen=True, slots=True)
class RobotSection:
    name: str = DEFAULT_ROBOT
    description: str = "default"


@dataclass(frozen=True, slots=True)
class CanSection:
    interface: str = "virtual"
    channel: str = "tiltd-sim"
    bitrate: int = 1_000_000
    reply_timeout_us: int = 700
    max_missed: int = 5
    host: str = "127.0.0.1"        # interface "socketcand": the gateway's address ...
    port: int = 0                  # ... and TCP port (0: the simulator process picks one)
    reply_spin_us: int = 0         # socketcand: busy-poll replies this long before sleeping
    pipeline: bool = False         # true: a tick does not wait for its replies; the next takes them


@dataclass(frozen=True, slots=True)
class MotorSection:
    id: int = 1
    profile: str = "ht8108-j6-mit"
    direction: int = 1
    zero_offset_rad: float = 0.0
    zero_on_start: bool = False
    torque_bound_nm: float = 0.0   # the host's torque bound on every command (0: the rated torque)


@dataclass(frozen=True, slots=True)
class ControlSection:
    rate_hz: int = 1000
    max_consecutive_overruns: int = 10    # missed periods in a row (overruns and the slots a
                                          # stall dropped) that latch the protective stop
    wake: str = "timerfd"          # sleep | spin | timerfd | thread | busy (docs/daemon.md)
    spin_us: int = 150             # busy-wait tail before each deadline
    stop_ramp_s: float = 0.5       # controlled stop: torque/gains ramped to zero within this
    hold_kp: float = 100.0         # hold controller: MIT gains around the start position
    hold_kd: float = 2.4
    watchdog_s: float = 0.0        # 0: use WATCHDOG_USEC from systemd; >0: feed period


@dataclass(frozen=True, slots=True)
class RealtimeSection:
    sched_fifo: bool = False
    priority: int = 80
    cpu_affinity: tuple[int, ...] = ()
    mlockall: bool = False
    gc_freeze: bool = True
    switch_interval_us: int = 0    # >0: sys.setswitchinterval, bounds GIL hand-off latency
    slack_guard_us: int = 300      # >0: the recorder's writer thread runs Python only in the
    #                                loop's slack, up to this long before the next deadline


@dataclass(frozen=True, slots=True)
class ZenohSection:
    enabled: bool = True
    mode: str = "peer"
    listen: tuple[str, ...] = (DEFAULT_ENDPOINT,)
    connect: tuple[str, ...] = ()
    config_file: str = ""


@dataclass(frozen=True, slots=True)
class TeleopSection:
    """``[teleop]``: what the teleop server reads (telemetry rate, deadman, control expiry,
    rate limit, jog steps) and where it runs."""

    telemetry_hz: float = 100.0
    deadman_s: float = 0.5
    deadman_stop_s: float = 2.0
    control_expiry_s: float = 300.0
    rate_limit_hz: float = 100.0
    jog_m1_rad: float = 0.04
    jog_m2_torque_nm: float = 0.1
    jog_m2_rad: float = 0.04
    # "process": zenoh, decoding, arbitration and telemetry in a service process beside the
    # core (wall clock only; lockstep runs keep "inline"); "inline": on the daemon's loop
    service: str = "process"
    # with realtime.sched_fifo on, the service process's threads run SCHED_FIFO at this
    # priority, at most realtime.priority - 1 (the loop preempts them); 0: ordinary policy
    rt_priority: int = 50


@dataclass(frozen=True, slots=True)
class RecordSection:
    """``[record]``: the run log, and the recorder's tuning (``tiltd.record.writer.Recorder``
    takes this section as its options)."""

    enabled: bool = True
    dir: str = "logs"
    chunk_size: int = 65536
    flush_interval_s: float = 0.05
    rotate_mb: float = 512.0
    rotate_s: float = 3600.0
    queue_size: int = 200_000
    compression: str = "zstd"
    stats_interval_s: float = 1.0       # /tiltd/recorder/stats every this long
    snapshot_interval_s: float = 1.0    # controller-state snapshot (replay start points)
    validate: bool = False              # check every message against its schema (slow: tests)
    # wall clock: "process" (the recorder in its own process, fed from shared memory: a
    # SIGKILL of the daemon loses no tick; tiltd.record.process) or "inline" (a writer thread
    # in the daemon's process). Lockstep runs always record inline.
    service: str = "process"


@dataclass(frozen=True, slots=True)
class SimSection:
    enabled: bool = True
    plant: str = "palm"
    scenario: str = "yoga-90"
    seed: int = 0
    lockstep: bool = False
    responder: str = "process"     # wall clock: "process" (own process, shared-memory rings
                                   # or socketcand), "inline" (firmware on the loop), "thread"
    wire_timing: bool = True       # "process": replies after the frames' wire time on the bus
    fault_motor: int = 0           # >0: this motor dies (stops answering) ...
    fault_after_s: float = 1.0     # ... this long into the run (fault-path checks)
    max_consecutive_overruns: int = 1000  # the simulator's protective stop (control.* on the robot)


@dataclass(frozen=True, slots=True)
class SimFaultsSection:
    """``[sim.faults]``: what goes wrong in the simulator (``tiltd_sim.faults``), from when.
    Probabilities are per frame; the random ones start ``after_s`` into the run and touch
    ``motors`` (empty: all)."""

    drop_command_p: float = 0.0
    drop_reply_p: float = 0.0
    delay_reply_p: float = 0.0
    delay_reply_s: float = 0.0
    corrupt_reply_p: float = 0.0
    motors: tuple[int, ...] = ()
    after_s: float = 0.0
    dead_motors: tuple[int, ...] = ()   # stop answering (and driving) ...
    dead_after_s: float = 0.0           # ... this long into the run
    error_motor: int = 0                # >0: this motor's firmware reports error_code ...
    error_code: int = 0                 # (and switches its output off) ...
    error_after_s: float = 0.0          # ... from this long into the run
    bus_off_after_s: float = 0.0        # >0: from then on nothing answers on the bus (every
                                        # motor silent, as after the controller's bus-off)
    teleop_loss_after_s: float = 0.0    # >0: a simulated operator takes control at the start,
                                        # heartbeats, and goes silent this long into the run
    recorder_loss_after_s: float = 0.0  # >0: from then every write of the run log fails
                                        # (ENOSPC, a full disk; the in-process recorder)


@dataclass(frozen=True, slots=True)
class PickSection:
    """What the pick picks (robot and simulator alike; ``tiltd.model.scenario.pick_scenario``)."""

    object: str = ""               # catalogue name ("": the scenario's object)
    catalogues: tuple[str, ...] = ()   # user catalogue files over the packaged one
    support_angle_deg: float = 0.0     # angle between the supports (0: the scenario's)


def _default_motors() -> tuple[MotorSection, ...]:
    return (MotorSection(id=1), MotorSection(id=2))


@dataclass(frozen=True, slots=True)
class DaemonConfig:
    robot: RobotSection = field(default_factory=RobotSection)
    can: CanSection = field(default_factory=CanSection)
    motors: tuple[MotorSection, ...] = field(default_factory=_default_motors)
    control: ControlSection = field(default_factory=ControlSection)
    realtime: RealtimeSection = field(default_factory=RealtimeSection)
    zenoh: ZenohSection = field(default_factory=ZenohSection)
    teleop: TeleopSection = field(default_factory=TeleopSection)
    record: RecordSection = field(default_factory=RecordSection)
    sim: SimSection = field(default_factory=SimSection)
    pick: PickSection = field(default_factory=PickSection)
    sim_faults: SimFaultsSection = field(default_factory=SimFaultsSection)  # TOML [sim.faults]

    def to_dict(self) -> dict[str, Any]:
        """JSON/TOML-safe nested dict (tuples become lists)."""
        return _plain(dataclasses.asdict(self))

    def motor(self, motor_id: int) -> MotorSection:
        for m in self.motors:
            if m.id == motor_id:
                return m
        raise KeyError(motor_id)


_SECTIONS: dict[str, type] = {
    f.name: typing.get_type_hints(DaemonConfig)[f.name]
    for f in dataclasses.fields(DaemonConfig)
    if f.name != "motors"
}


def _plain(value: Any) -> Any:
    if isinstance(value, dict):
        return {k: _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    return value


# ---------------------------------------------------------------- validation of one value


def _coerce(value: Any, hint: Any, source: str, key: str) -> Any:
    """Check ``value`` against a field's type hint; return it in the dataclass's type."""
    origin = typing.get_origin(hint)
    if origin is tuple:
        (item,) = {a for a in typing.get_args(hint) if a is not Ellipsis}
        if not isinstance(value, (list, tuple)):
            raise ConfigError(source, key, f"expected a list of {item.__name__}, got {value!r}")
        return tuple(_coerce(v, item, source, f"{key}[{i}]") for i, v in enumerate(value))
    if hint is bool:
        if not isinstance(value, bool):
            raise ConfigError(source, key, f"expected true or false, got {value!r}")
        return value
    if hint is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(source, key, f"expected an integer, got {value!r}")
        return value
    if hint is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(source, key, f"expected a number, got {value!r}")
        if not math.isfinite(value):
            raise ConfigError(source, key, f"expected a finite number, got {value!r}")
        return float(value)
    if hint is str:
        if not isinstance(value, str):
            raise ConfigError(source, key, f"expected a string, got {value!r}")
        return value
    raise AssertionError(f"unsupported config type {hint!r}")  # pragma: no cover


def _fields(cls: type) -> dict[str, Any]:
    return typing.get_type_hints(cls)


def _loose(value: Any, hint: Any, raw: str | None) -> Any:
    """Environment and flag values: text that parsed as a number where a string is expected
    stays text (``TILTD_CAN__CHANNEL=0``), and one string where a list of strings is expected
    becomes a one-element list (``--set zenoh.listen=tcp/127.0.0.1:7448``)."""
    if raw is None:
        return value
    if hint is str and not isinstance(value, str):
        return raw
    if typing.get_origin(hint) is tuple and str in typing.get_args(hint) and isinstance(
            value, str):
        return [value]
    return value


# ---------------------------------------------------------------- layers


class _Layered:
    """Merged raw values, with the source of every key, built layer by layer."""

    def __init__(self) -> None:
        self.sections: dict[str, dict[str, Any]] = {name: {} for name in _SECTIONS}
        self.motors: list[dict[str, Any]] = [dataclasses.asdict(m) for m in _default_motors()]
        self.source: dict[str, str] = {}   # "section.key" or "motors.<id>.key" -> source

    def set_value(self, section: str, key: str, value: Any, source: str,
                  raw: str | None = None) -> None:
        dotted = f"{section}.{key}"
        cls = _SECTIONS.get(section)
        if cls is None:
            raise ConfigError(source, section, f"unknown section (known: motors, "
                              f"{', '.join(_SECTIONS)})")
        hints = _fields(cls)
        if key not in hints:
            raise ConfigError(source, dotted, f"unknown key (known: {', '.join(hints)})")
        value = _loose(value, hints[key], raw)
        self.sections[section][key] = _coerce(value, hints[key], source, dotted)
        self.source[dotted] = source

    def set_motor_value(self, motor_id: int, key: str, value: Any, source: str,
                        raw: str | None = None) -> None:
        dotted = f"motors.{motor_id}.{key}"
        hints = _fields(MotorSection)
        if key not in hints or key == "id":
            raise ConfigError(source, dotted, f"unknown motor key (known: "
                              f"{', '.join(k for k in hints if k != 'id')})")
        for motor in self.motors:
            if motor["id"] == motor_id:
                motor[key] = _coerce(_loose(value, hints[key], raw), hints[key], source, dotted)
                self.source[dotted] = source
                return
        ids = ", ".join(str(m["id"]) for m in self.motors)
        raise ConfigError(source, dotted, f"no motor with id {motor_id} (configured: {ids})")

    def set_motors(self, value: Any, source: str) -> None:
        if not isinstance(value, list) or not value:
            raise ConfigError(source, "motors", "expected a non-empty array of tables [[motors]]")
        hints = _fields(MotorSection)
        motors: list[dict[str, Any]] = []
        for i, table in enumerate(value):
            where = f"motors[{i}]"
            if not isinstance(table, dict):
                raise ConfigError(source, where, "expected a table")
            if "id" not in table:
                raise ConfigError(source, f"{where}.id", "missing: every motor needs its CAN id")
            entry = dataclasses.asdict(MotorSection())
            for key, raw in table.items():
                if key not in hints:
                    raise ConfigError(source, f"{where}.{key}",
                                      f"unknown key (known: {', '.join(hints)})")
                entry[key] = _coerce(raw, hints[key], source, f"{where}.{key}")
            motors.append(entry)
        self.motors = motors
        self.source["motors"] = source

    def apply_tree(self, tree: Mapping[str, Any], source: str) -> None:
        for section, body in tree.items():
            if section == "motors":
                self.set_motors(body, source)
                continue
            if section not in _SECTIONS:
                raise ConfigError(source, section, f"unknown section (known: motors, "
                                  f"{', '.join(_SECTIONS)})")
            if not isinstance(body, dict):
                raise ConfigError(source, section, "expected a table")
            for key, value in body.items():
                if section == "sim" and key == "faults" and isinstance(value, dict):
                    for fkey, fvalue in value.items():      # [sim.faults]
                        self.set_value("sim_faults", fkey, fvalue, source)
                    continue
                self.set_value(section, key, value, source)

    def apply_dotted(self, dotted: str, value: Any, source: str, raw: str | None = None) -> None:
        parts = dotted.split(".")
        if parts[0] == "motors":
            if len(parts) != 3 or not parts[1].lstrip("-").isdigit():
                raise ConfigError(source, dotted, "expected motors.<id>.<key>")
            self.set_motor_value(int(parts[1]), parts[2], value, source, raw)
        elif len(parts) == 3 and parts[:2] == ["sim", "faults"]:
            self.set_value("sim_faults", parts[2], value, source, raw)
        elif len(parts) == 2:
            self.set_value(parts[0], parts[1], value, source, raw)
        else:
            raise ConfigError(source, dotted, "expected <section>.<key>")

    def build(self) -> DaemonConfig:
        sections = {name: cls(**self.sections[name]) for name, cls in _SECTIONS.items()}
        motors = tuple(MotorSection(**m) for m in self.motors)
        cfg = DaemonConfig(motors=motors, **sections)
        _check(cfg, self.source)
        return cfg


def parse_value(text: str) -> Any:
    """A TOML value if ``text`` parses as one, else the text itself (a bare string)."""
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        return text


def read_toml(path: str | os.PathLike[str]) -> dict[str, Any]:
    """Read a TOML file; a missing or malformed file is a ConfigError naming it."""
    p = Path(path)
    try:
        with p.open("rb") as fh:
            return tomllib.load(fh)
    except FileNotFoundError:
        raise ConfigError(str(p), "(file)", "no such file") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(str(p), "(syntax)", f"not valid TOML: {exc}") from None
    except OSError as exc:
        raise ConfigError(str(p), "(file)", f"cannot read: {exc.strerror}") from None


def env_overrides(environ: Mapping[str, str]) -> list[tuple[str, Any, str, str]]:
    """The ``TILTD_*`` variables as (dotted key, value, source, raw text), sorted by name."""
    out: list[tuple[str, Any, str, str]] = []
    for name in sorted(environ):
        if not name.upper().startswith(ENV_PREFIX) or name.upper() == ENV_CONFIG_FILE:
            continue
        rest = name[len(ENV_PREFIX):]
        if "__" not in rest:
            continue   # not a config variable (TILTD_SOMETHING_ELSE); left to others
        dotted = ".".join(part.lower() for part in rest.split("__"))
        out.append((dotted, parse_value(environ[name]), f"environment {name}", environ[name]))
    return out


def load_config(
    path: str | os.PathLike[str] | None = None,
    environ: Mapping[str, str] | None = None,
    overrides: Sequence[str] = (),
) -> DaemonConfig:
    """Build the effective config from every layer.

    Args:
        path: TOML file (``--config``); None uses ``$TILTD_CONFIG`` if set, else defaults only.
        environ: environment to read ``TILTD_*`` from (default ``os.environ``; ``{}`` for none).
        overrides: ``section.key=value`` strings from the command line, applied last.

    Raises:
        ConfigError: unknown key, bad value or unreadable file (names source, key, reason).
    """
    env = os.environ if environ is None else environ
    layered = _Layered()
    if path is None and env.get(ENV_CONFIG_FILE):
        path = env[ENV_CONFIG_FILE]
    if path is not None:
        layered.apply_tree(read_toml(path), str(path))
    for dotted, value, source, raw in env_overrides(env):
        layered.apply_dotted(dotted, value, source, raw)
    for item in overrides:
        key, sep, text = item.partition("=")
        if not sep or not key.strip():
            raise ConfigError("command line --set", item, "expected section.key=value")
        layered.apply_dotted(key.strip(), parse_value(text.strip()), f"command line --set {key}",
                             text.strip())
    return layered.build()


def check_file(path: str | os.PathLike[str]) -> DaemonConfig:
    """Validate one file on top of the defaults only (no environment, no flags), with the
    daemon's whole start-up validation (:func:`check_startup`)."""
    cfg = load_config(path, environ={})
    check_startup(cfg)
    return cfg


# ---------------------------------------------------------------- cross-field checks


def overrun_limit(cfg: DaemonConfig) -> int:
    """Consecutive overruns that latch the protective stop: ``control.max_consecutive_overruns``
    on the robot, ``sim.max_consecutive_overruns`` on the simulator (a late tick cannot hurt
    emulated motors; a desktop or a shared VM without a real-time kernel overruns often)."""
    return cfg.sim.max_consecutive_overruns if cfg.sim.enabled \
        else cfg.control.max_consecutive_overruns


def _check(cfg: DaemonConfig, source: Mapping[str, str]) -> None:
    def fail(key: str, reason: str) -> None:
        raise ConfigError(source.get(key, source.get(key.split(".")[0], "defaults")), key, reason)

    def positive(section: Any, name: str, key_prefix: str) -> None:
        if getattr(section, name) <= 0:
            fail(f"{key_prefix}.{name}", f"expected > 0, got {getattr(section, name)!r}")

    if not cfg.robot.name or "/" in cfg.robot.name or "*" in cfg.robot.name:
        fail("robot.name", "expected a non-empty name without '/' or '*' (a zenoh key chunk)")
    for name in ("bitrate", "reply_timeout_us", "max_missed"):
        positive(cfg.can, name, "can")
    for name in ("rate_hz", "max_consecutive_overruns", "stop_ramp_s"):
        positive(cfg.control, name, "control")
    c = cfg.control
    if c.wake not in WAKE_MODES:
        fail("control.wake", f"expected one of {', '.join(WAKE_MODES)}, got {c.wake!r}")
    period_us = 1e6 / c.rate_hz
    if not 0 <= c.spin_us < period_us:
        fail("control.spin_us", f"expected 0 <= spin_us, less than the period ({period_us:.0f} us)")
    if cfg.can.reply_timeout_us >= period_us:
        fail("can.reply_timeout_us", f"expected less than the period ({period_us:.0f} us)")
    if not 0 <= cfg.can.reply_spin_us <= cfg.can.reply_timeout_us:
        fail("can.reply_spin_us", f"expected 0 <= reply_spin_us <= can.reply_timeout_us "
                                  f"({cfg.can.reply_timeout_us}), got {cfg.can.reply_spin_us}")
    if c.hold_kp < 0 or c.hold_kd < 0:
        fail("control.hold_kp", "expected gains >= 0")
    if c.watchdog_s < 0:
        fail("control.watchdog_s", "expected >= 0")
    r = cfg.realtime
    if not 1 <= r.priority <= 99:
        fail("realtime.priority", f"expected 1..99 (SCHED_FIFO), got {r.priority}")
    if any(cpu < 0 for cpu in r.cpu_affinity):
        fail("realtime.cpu_affinity", "expected CPU numbers >= 0")
    if r.switch_interval_us < 0:
        fail("realtime.switch_interval_us", "expected >= 0")
    if r.slack_guard_us < 0:
        fail("realtime.slack_guard_us", "expected >= 0 (0: helper threads run at any time)")
    ids = [m.id for m in cfg.motors]
    if len(set(ids)) != len(ids):
        fail("motors", f"duplicate motor ids {ids}")
    for m in cfg.motors:
        if not 0 < m.id < 0x7FF:
            fail("motors", f"motor id {m.id}: expected 1..2046 (an 11-bit CAN id)")
        if m.direction not in (1, -1):
            fail(f"motors.{m.id}.direction", f"expected 1 or -1, got {m.direction}")
    if cfg.zenoh.mode not in ("peer", "client", "router"):
        fail("zenoh.mode", f"expected peer, client or router, got {cfg.zenoh.mode!r}")
    t = cfg.teleop
    for name in ("telemetry_hz", "deadman_s", "deadman_stop_s", "control_expiry_s",
                 "rate_limit_hz"):
        positive(t, name, "teleop")
    if t.deadman_stop_s < t.deadman_s:
        fail("teleop.deadman_stop_s", "expected >= teleop.deadman_s")
    if t.service not in ("inline", "process"):
        fail("teleop.service", f"expected inline or process, got {t.service!r}")
    if not 0 <= t.rt_priority <= 99:
        fail("teleop.rt_priority", f"expected 0 (ordinary policy) or a SCHED_FIFO priority "
                                   f"1..99, got {t.rt_priority}")
    rec = cfg.record
    for name in ("chunk_size", "flush_interval_s", "rotate_mb", "rotate_s", "queue_size"):
        positive(rec, name, "record")
    if rec.compression not in ("zstd", "lz4", "none"):
        fail("record.compression", f"expected zstd, lz4 or none, got {rec.compression!r}")
    if rec.service not in ("inline", "process"):
        fail("record.service", f"expected inline or process, got {rec.service!r}")
    if cfg.sim.plant not in ("palm", "inertia"):
        fail("sim.plant", f"expected palm or inertia, got {cfg.sim.plant!r}")
    if cfg.sim.responder not in SIM_RESPONDERS:
        fail("sim.responder", f"expected {', '.join(SIM_RESPONDERS)}, got {cfg.sim.responder!r}")
    _check_socketcand(cfg, fail)
    _check_motors(cfg, fail)
    if cfg.sim.fault_motor and cfg.sim.fault_motor not in ids:
        fail("sim.fault_motor", f"expected 0 or a configured motor id {ids}")
    if cfg.sim.fault_after_s < 0:
        fail("sim.fault_after_s", "expected >= 0")
    positive(cfg.sim, "max_consecutive_overruns", "sim")
    _check_sim_faults(cfg, ids, fail)
    if cfg.sim.lockstep and not cfg.sim.enabled:
        fail("sim.lockstep", "lockstep needs sim.enabled = true (virtual time drives the sim)")
    a = cfg.pick.support_angle_deg
    if a != 0.0 and not 30.0 <= a <= 150.0:
        fail("pick.support_angle_deg", f"expected 0 (the scenario's) or 30..150, got {a}")


def _check_motors(cfg: DaemonConfig, fail: Callable[[str, str], None]) -> None:
    """Against each motor's firmware profile, before any motor is enabled: the profile loads,
    the id fits the profile's id field, the hold gains are within the command's ranges (refused,
    not clamped), the torque bound within the firmware's torque limit, and the loop's period
    short enough for the firmware watchdog (at most half its timeout: one late tick must not
    let the motors go limp)."""
    from tiltd.errors import ProfileError
    from tiltd.motor.profiles import load_profile

    c = cfg.control
    period_s = 1.0 / c.rate_hz
    for m in cfg.motors:
        where = f"motors.{m.id}"
        try:
            prof = load_profile(m.profile)
        except ProfileError as exc:
            fail(f"{where}.profile", f"{m.profile!r}: {exc}")
            continue
        id_field = prof.reply.field("motor_id")
        id_max = (1 << id_field.bits) - 1 if id_field is not None else 0xFF
        if not 0 < m.id <= id_max:
            fail("motors", f"motor id {m.id}: expected 1..{id_max} (the id field of profile "
                           f"{prof.name})")
        if prof.family == "mit":
            for key, field_name in (("hold_kp", "kp"), ("hold_kd", "kd")):
                hi = prof.range_of(field_name)[1]
                if getattr(c, key) > hi:
                    fail(f"control.{key}", f"expected at most {hi:g}, the {field_name} range of "
                                           f"profile {prof.name} (motor {m.id}), got "
                                           f"{getattr(c, key)!r}")
        lim = prof.torque_limit_nm
        if not 0.0 <= m.torque_bound_nm <= lim:
            fail(f"{where}.torque_bound_nm", f"expected 0 (the rated torque) up to the "
                                             f"firmware's limit {lim:g} N m, got "
                                             f"{m.torque_bound_nm!r}")
        wd = prof.watchdog
        if wd.behaviour == "limp" and wd.timeout_s > 0 and period_s > wd.timeout_s / 2:
            fail("control.rate_hz", f"expected at least {2.0 / wd.timeout_s:g} Hz: the period "
                                    f"must be at most half the firmware watchdog of profile "
                                    f"{prof.name} ({wd.timeout_s * 1e3:g} ms), got "
                                    f"{c.rate_hz} Hz")


def _check_sim_faults(cfg: DaemonConfig, ids: list[int], fail: Callable[[str, str], None]
                      ) -> None:
    f = cfg.sim_faults
    for name in ("drop_command_p", "drop_reply_p", "delay_reply_p", "corrupt_reply_p"):
        if not 0.0 <= getattr(f, name) <= 1.0:
            fail(f"sim_faults.{name}", f"expected a probability in [0, 1], got "
                                       f"{getattr(f, name)!r}")
    for name in ("delay_reply_s", "after_s", "dead_after_s", "error_after_s",
                 "bus_off_after_s", "teleop_loss_after_s", "recorder_loss_after_s"):
        if getattr(f, name) < 0.0:
            fail(f"sim_faults.{name}", "expected >= 0")
    if f.teleop_loss_after_s > 0 and not cfg.zenoh.enabled:
        fail("sim_faults.teleop_loss_after_s", "expected zenoh.enabled = true (the simulated "
                                               "operator reaches the daemon over zenoh)")
    if f.recorder_loss_after_s > 0 and not (
            cfg.record.enabled and (cfg.sim.lockstep or cfg.record.service == "inline")):
        fail("sim_faults.recorder_loss_after_s", "expected record.enabled = true and the "
                                                 "in-process recorder (sim.lockstep = true or "
                                                 "record.service = \"inline\")")
    for name in ("motors", "dead_motors"):
        if any(m not in ids for m in getattr(f, name)):
            fail(f"sim_faults.{name}", f"expected configured motor ids {ids}")
    if f.error_motor and f.error_motor not in ids:
        fail("sim_faults.error_motor", f"expected 0 or a configured motor id {ids}")
    if f.error_motor and not 1 <= f.error_code <= 255:
        fail("sim_faults.error_code", "expected 1..255 with sim.faults.error_motor")


def check_startup(cfg: DaemonConfig) -> list[str]:
    """The daemon's start-up validation without touching a bus: the config (already checked
    when loaded, profiles included), the robot description and its ``[pick]`` tuning (finite,
    gains within every motor profile's kp/kd range), the scenario and its object, and the
    design check the pick makes before any motion (``require_pickable``).
    Returns what was checked, one line each; raises a TiltdError naming what is wrong."""
    from tiltd.control.design import require_pickable
    from tiltd.control.tuning import checked_tuning
    from tiltd.model.robot import load_robot
    from tiltd.model.scenario import nominal_object, pick_scenario, resolve_object
    from tiltd.motor.profiles import load_profile

    profiles = {m.profile: load_profile(m.profile) for m in cfg.motors}
    done = [f"profile {p.name} ({p.source})" for p in profiles.values()]
    robot = load_robot(cfg.robot.description)
    tuning = checked_tuning(robot, [m.profile for m in cfg.motors])
    done.append(f"robot {robot.name} ({len(tuning)} pick tuning values)")
    scenario = pick_scenario(cfg)
    obj = resolve_object(scenario)
    done.append(f"scenario {cfg.sim.scenario}: object {getattr(obj, 'name', obj)}")
    # what the daemon refuses before any motion: an object the robot's design rules out
    require_pickable(robot, nominal_object(scenario), scenario.support_angle_rad)
    done.append("the design admits the object at the scenario's support angle")
    return done


def _check_socketcand(cfg: DaemonConfig, fail: Callable[[str, str], None]) -> None:
    """``can.host`` / ``can.port``: a host name or address; with the simulator (its process
    serves socketcand) a loopback address; a real gateway needs its port."""
    host, port = cfg.can.host, cfg.can.port
    if not host or any(c.isspace() for c in host):
        fail("can.host", f"expected a host name or IP address, got {host!r}")
    if not 0 <= port <= 65535:
        fail("can.port", f"expected a TCP port 0..65535, got {port}")
    if cfg.can.interface != "socketcand":
        return
    if cfg.sim.enabled:
        if not is_loopback(host):
            fail("can.host", f"the simulator serves socketcand on loopback only: expected "
                             f"127.0.0.1, ::1 or localhost, got {host!r}")
        if cfg.sim.responder != "process" and not cfg.sim.lockstep:
            fail("sim.responder", "can.interface = \"socketcand\" with the simulator needs "
                                  "sim.responder = \"process\"")
        if cfg.sim.lockstep:
            fail("sim.lockstep", "lockstep runs the simulator in-process on the virtual bus: "
                                 "expected can.interface = \"virtual\"")
    elif port == 0:
        fail("can.port", "expected the socketcand gateway's TCP port (1..65535; socketcand's "
                         "default is 29536)")


def is_loopback(host: str) -> bool:
    """True for ``localhost`` and loopback IP addresses (127.0.0.0/8, ::1)."""
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


# ---------------------------------------------------------------- output


def _toml_value(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, (int, float)):
        return repr(value)
    if isinstance(value, str):
        return json.dumps(value)
    if isinstance(value, list):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    raise TypeError(value)  # pragma: no cover


def to_toml(cfg: DaemonConfig) -> str:
    """The config as TOML text that :func:`load_config` reads back to an equal config."""
    tree = cfg.to_dict()
    lines: list[str] = []
    for section, body in tree.items():
        if section == "motors":
            for motor in body:
                lines.append("[[motors]]")
                lines.extend(f"{k} = {_toml_value(v)}" for k, v in motor.items())
                lines.append("")
            continue
        lines.append(f"[{section}]")
        lines.extend(f"{k} = {_toml_value(v)}" for k, v in body.items())
        lines.append("")
    return "\n".join(lines)


def to_json(cfg: DaemonConfig) -> str:
    return json.dumps(cfg.to_dict(), indent=2)

