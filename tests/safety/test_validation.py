"""Validation before any motor is enabled: bad values refused at load, naming file and key."""

from __future__ import annotations

import tomllib
from pathlib import Path

import pytest

from tiltd.cli import main
from tiltd.config import check_file, load_config
from tiltd.errors import ConfigError, ProfileError
from tiltd.motor.profiles import load_profile, parse_profile

PROFILE = Path(load_profile("ht8108-j6-mit").source)


@pytest.mark.parametrize(("body", "key", "why"), [
    ("[control]\nhold_kp = nan", "control.hold_kp", "finite"),
    ("[control]\nhold_kp = inf", "control.hold_kp", "finite"),
    ("[control]\nhold_kd = nan", "control.hold_kd", "finite"),
    ("[control]\nhold_kd = -inf", "control.hold_kd", "finite"),
    ("[control]\nstop_ramp_s = nan", "control.stop_ramp_s", "finite"),
    ("[[motors]]\nid = 1\nzero_offset_rad = nan\n[[motors]]\nid = 2",
     "motors[0].zero_offset_rad", "finite"),
    ("[control]\nhold_kp = 100000", "control.hold_kp", "at most 500"),
    ("[control]\nhold_kd = 6.0", "control.hold_kd", "at most 5"),
    ("[control]\nrate_hz = 1", "control.rate_hz", "at least 80 Hz"),
    ("[control]\nrate_hz = 50", "control.rate_hz", "watchdog"),
    ("[[motors]]\nid = 257\n[[motors]]\nid = 2", "motors", "1..255"),
    ("[[motors]]\nid = 1\nprofile = \"no-such\"\n[[motors]]\nid = 2", "motors.1.profile",
     "no such profile"),
    ("[[motors]]\nid = 1\ntorque_bound_nm = 30.0\n[[motors]]\nid = 2",
     "motors.1.torque_bound_nm", "limit"),
])
def test_bad_values_refused_at_load_with_file_and_key(tmp_path: Path, body: str, key: str,
                                                      why: str) -> None:
    f = tmp_path / "robot.toml"
    f.write_text(body + "\n")
    with pytest.raises(ConfigError) as err:
        load_config(f, environ={})
    text = str(err.value)
    assert str(f) in text and key in text and why in text


def test_a_bad_value_from_the_environment_names_the_variable() -> None:
    with pytest.raises(ConfigError, match="TILTD_CONTROL__HOLD_KP.*finite"):
        load_config(environ={"TILTD_CONTROL__HOLD_KP": "nan"})


def test_the_defaults_pass() -> None:
    cfg = load_config(environ={})
    assert cfg.motors[0].torque_bound_nm == 0.0


def _profile_with(tmp_path: Path, old: str, new: str) -> Path:
    text = PROFILE.read_text()
    assert old in text
    p = tmp_path / "p.toml"
    p.write_text(text.replace(old, new))
    return p


def test_a_profile_with_a_meaningless_kp_range_is_refused(tmp_path: Path) -> None:
    p = _profile_with(tmp_path, 'name = "kp",      bit = 28, bits = 12, min = 0.0,   max = 500.0',
                      'name = "kp",      bit = 28, bits = 12, min = 0.0,   max = 50000.0')
    with pytest.raises(ProfileError, match="kp max 50000.*peak torque"):
        load_profile(p)


def test_profile_limits_are_checked(tmp_path: Path) -> None:
    data = tomllib.loads(PROFILE.read_text())
    data["limits"]["max_speed_rad_s"] = 100.0           # beyond the velocity field
    with pytest.raises(ProfileError, match="limits.max_speed_rad_s"):
        parse_profile(data, "x.toml")
    data = tomllib.loads(PROFILE.read_text())
    data["limits"]["i2t_budget_nm2s"] = 0.0
    with pytest.raises(ProfileError, match="i2t_budget_nm2s"):
        parse_profile(data, "x.toml")


@pytest.mark.parametrize(("body", "what"), [
    ("[sim]\nscenario = \"no-such-scenario\"", "no-such-scenario"),
    ("[[motors]]\nid = 1\nprofile = \"no-such\"\n[[motors]]\nid = 2", "no such profile"),
    ("[pick]\nobject = \"no-such-object\"", "no-such-object"),
])
def test_config_check_runs_the_whole_start_up_validation(tmp_path: Path, capsys:
                                                         pytest.CaptureFixture[str], body: str,
                                                         what: str) -> None:
    f = tmp_path / "robot.toml"
    f.write_text(body + "\n")
    rc = main(["config", "check", str(f)])
    assert rc != 0
    assert what in capsys.readouterr().err
    with pytest.raises(Exception, match=what):
        check_file(f)


def test_config_check_passes_a_good_file(tmp_path: Path) -> None:
    f = tmp_path / "robot.toml"
    f.write_text("[control]\nhold_kp = 80.0\n")
    assert check_file(f).control.hold_kp == 80.0


ROBOT = Path(__file__).resolve().parents[2] / "tiltd" / "data" / "robots" / "default.toml"
USER_OBJECTS = Path(__file__).resolve().parents[1] / "pick" / "data" / "user-objects.toml"


@pytest.mark.parametrize(("old", "new", "key", "why"), [
    ("press_tau_nm = 1.4 ", "press_tau_nm = nan ", "pick.press_tau_nm", "finite"),
    ("press_tau_nm = 1.4 ", "press_tau_nm = inf ", "pick.press_tau_nm", "finite"),
    ("[pick]\n", "[pick]\nkd_approach = -1.0\n", "pick.kd_approach", "gain >= 0"),
    ("[pick]\n", "[pick]\nkp_approach = 900.0\n", "pick.kp_approach", "kp_max"),
    ("[pick]\n", "[pick]\nkp_max = 2000.0\nkp_approach = 900.0\n", "pick.kp_approach",
     "kp range of profile ht8108-j6-mit"),
])
def test_a_robots_pick_tuning_is_checked_before_start(tmp_path: Path, old: str, new: str,
                                                      key: str, why: str) -> None:
    """A robot file's [pick] numbers the pick would command: refused by ``tiltd config check``
    (and the daemon's load of the tuning), naming the robot file and the key."""
    text = ROBOT.read_text()
    assert old in text
    robot = tmp_path / "robot-desc.toml"
    robot.write_text(text.replace(old, new, 1))
    f = tmp_path / "robot.toml"
    f.write_text(f'[robot]\ndescription = "{robot}"\n')
    with pytest.raises(ConfigError) as err:
        check_file(f)
    text = str(err.value)
    assert str(robot) in text and key in text and why in text
    # the daemon's pick refuses it too, when it attaches (before the motors start)
    from types import SimpleNamespace

    from tiltd.control.pick import attach

    daemon = SimpleNamespace(cfg=load_config(f, environ={}), controller=None)
    with pytest.raises(ConfigError, match=key):
        attach(daemon)
    assert daemon.controller is None


def test_config_check_refuses_an_object_the_design_rules_out(tmp_path: Path,
                                                              capsys: pytest.CaptureFixture[str]
                                                              ) -> None:
    f = tmp_path / "robot.toml"
    f.write_text(f'[pick]\nobject = "book-box"\ncatalogues = ["{USER_OBJECTS}"]\n')
    assert main(["config", "check", str(f)]) != 0
    assert "not pickable" in capsys.readouterr().err
