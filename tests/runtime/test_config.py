"""The layered config: defaults < file < TILTD_* env < --set; errors name source, key, reason."""

from __future__ import annotations

from pathlib import Path

import pytest

from tiltd.config import (
    DaemonConfig,
    check_file,
    env_overrides,
    load_config,
    parse_value,
    to_json,
    to_toml,
)
from tiltd.errors import ConfigError


def write(tmp_path: Path, text: str) -> Path:
    p = tmp_path / "tiltd.toml"
    p.write_text(text)
    return p


def test_defaults_are_the_simulator_on_loopback() -> None:
    cfg = load_config(environ={})
    assert cfg == DaemonConfig()
    assert cfg.can.interface == "virtual"
    assert cfg.sim.enabled
    assert [m.id for m in cfg.motors] == [1, 2]
    assert all(ep.startswith("tcp/127.0.0.1:") for ep in cfg.zenoh.listen)
    assert cfg.control.rate_hz == 1000


def test_layers_apply_in_order(tmp_path: Path) -> None:
    path = write(tmp_path, """
[can]
channel = "from-file"
interface = "socketcan"
[control]
rate_hz = 500
""")
    env = {"TILTD_CAN__CHANNEL": "from-env", "TILTD_CONTROL__SPIN_US": "50",
           "TILTD_UNRELATED": "x"}
    cfg = load_config(path, environ=env, overrides=["can.channel=from-flag"])
    assert cfg.can.channel == "from-flag"
    assert cfg.can.interface == "socketcan"
    assert cfg.control.rate_hz == 500
    assert cfg.control.spin_us == 50
    cfg2 = load_config(path, environ=env)
    assert cfg2.can.channel == "from-env"


def test_env_names_the_file_and_motor_fields_by_id(tmp_path: Path) -> None:
    path = write(tmp_path, "[robot]\nname = \"left\"\n")
    env = {"TILTD_CONFIG": str(path), "TILTD_MOTORS__2__DIRECTION": "-1",
           "tiltd_realtime__cpu_affinity": "[1, 0]"}
    cfg = load_config(environ=env)
    assert cfg.robot.name == "left"
    assert cfg.motor(2).direction == -1
    assert cfg.motor(1).direction == 1
    assert cfg.realtime.cpu_affinity == (1, 0)


def test_motors_table_replaces_the_default_list(tmp_path: Path) -> None:
    path = write(tmp_path, """
[[motors]]
id = 7
profile = "ht8108-j6-nc"
""")
    cfg = load_config(path, environ={})
    assert [(m.id, m.profile, m.direction) for m in cfg.motors] == [(7, "ht8108-j6-nc", 1)]


@pytest.mark.parametrize(
    ("text", "key", "reason"),
    [
        ("[can]\nchanel = \"x\"\n", "can.chanel", "unknown key"),
        ("[cann]\n", "cann", "unknown section"),
        ("[control]\nrate_hz = \"fast\"\n", "control.rate_hz", "expected an integer"),
        ("[control]\nrate_hz = 0\n", "control.rate_hz", "expected > 0"),
        ("[control]\nwake = \"later\"\n", "control.wake", "expected one of"),
        ("[control]\nspin_us = 5000\n", "control.spin_us", "less than the period"),
        ("[realtime]\npriority = 120\n", "realtime.priority", "1..99"),
        ("[teleop]\nrt_priority = 100\n", "teleop.rt_priority", "1..99"),
        ("[teleop]\nrt_priority = -1\n", "teleop.rt_priority", "0 (ordinary policy)"),
        ("[realtime]\ncpu_affinity = [\"a\"]\n", "realtime.cpu_affinity[0]", "integer"),
        ("[realtime]\nmlockall = 1\n", "realtime.mlockall", "true or false"),
        ("[[motors]]\nid = 1\n[[motors]]\nid = 1\n", "motors", "duplicate"),
        ("[[motors]]\nprofile = \"x\"\n", "motors[0].id", "missing"),
        ("[[motors]]\nid = 1\ndirection = 2\n", "motors.1.direction", "1 or -1"),
        ("[sim]\nplant = \"moon\"\n", "sim.plant", "palm or inertia"),
        ("[can]\nbitrate = 1.5\n", "can.bitrate", "integer"),
        ("robot = 3\n", "robot", "expected a table"),
    ],
)
def test_bad_files_name_file_key_and_reason(tmp_path: Path, text: str, key: str,
                                            reason: str) -> None:
    path = write(tmp_path, text)
    with pytest.raises(ConfigError) as info:
        check_file(path)
    err = info.value
    assert err.source == str(path)
    assert err.key == key
    assert reason in err.reason
    assert str(path) in str(err) and key in str(err)


def test_bad_env_and_flag_are_named() -> None:
    with pytest.raises(ConfigError) as info:
        load_config(environ={"TILTD_CONTROL__RATE_HZ": "abc"})
    assert info.value.source == "environment TILTD_CONTROL__RATE_HZ"
    assert info.value.key == "control.rate_hz"
    with pytest.raises(ConfigError) as info:
        load_config(environ={}, overrides=["motors.9.direction=1"])
    assert "no motor with id 9" in info.value.reason
    with pytest.raises(ConfigError):
        load_config(environ={}, overrides=["control.rate_hz"])


def test_missing_and_malformed_files(tmp_path: Path) -> None:
    with pytest.raises(ConfigError) as info:
        check_file(tmp_path / "nope.toml")
    assert "no such file" in info.value.reason
    with pytest.raises(ConfigError) as info:
        check_file(write(tmp_path, "[can\n"))
    assert "not valid TOML" in info.value.reason


def test_toml_output_round_trips(tmp_path: Path) -> None:
    cfg = load_config(environ={"TILTD_REALTIME__CPU_AFFINITY": "[1]"},
                      overrides=["motors.2.zero_offset_rad=-0.25", "zenoh.connect=[\"tcp/127.0.0.1:1\"]"])
    path = write(tmp_path, to_toml(cfg))
    assert check_file(path) == cfg
    assert '"realtime"' in to_json(cfg)


def test_parse_value() -> None:
    assert parse_value("true") is True
    assert parse_value("12") == 12
    assert parse_value("[1, 2]") == [1, 2]
    assert parse_value("can0") == "can0"
    assert parse_value('"1"') == "1"
    assert env_overrides({"TILTD_A__B": "1", "OTHER": "2"}) == [
        ("a.b", 1, "environment TILTD_A__B", "1")]


def test_env_and_flag_text_is_read_loosely() -> None:
    cfg = load_config(environ={"TILTD_CAN__CHANNEL": "0"},
                      overrides=["zenoh.listen=tcp/127.0.0.1:7448", "sim.plant=inertia"])
    assert cfg.can.channel == "0"
    assert cfg.zenoh.listen == ("tcp/127.0.0.1:7448",)
    assert cfg.sim.plant == "inertia"
    with pytest.raises(ConfigError):            # files stay strict
        load_config(environ={"TILTD_CONTROL__RATE_HZ": "fast"})
