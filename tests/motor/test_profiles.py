"""Profile loading and validation: every bad file names file, key and expectation."""

from __future__ import annotations

import tomllib
from pathlib import Path
from typing import Any

import pytest

from tiltd.errors import ConfigError, ProfileError
from tiltd.motor.profiles import list_profiles, load_profile, load_profile_file, parse_profile

SHIPPED = Path(__file__).resolve().parents[2] / "firmware_profiles"


def test_shipped_profiles_load() -> None:
    names = list_profiles()
    assert {"ht8108-j6-mit", "ht8108-j6-mit-t8", "ht8108-j6-nc"} <= set(names)
    for n in names:
        p = load_profile(n)
        assert p.name == n
        assert p.mechanics.gear_ratio == 6.0 and p.mechanics.rated_torque_nm == 6.9
        assert p.mechanics.reflected_inertia_kg_m2 == pytest.approx(
            p.mechanics.rotor_inertia_kg_m2 * 36)
        assert p.watchdog.behaviour == "limp"


def test_ranges_differ_between_mit_builds() -> None:
    a, b = load_profile("ht8108-j6-mit"), load_profile("ht8108-j6-mit-t8")
    assert a.range_of("p_rad") == (-95.5, 95.5) and b.range_of("p_rad") == (-12.5, 12.5)
    assert a.reply.length == 6 and b.reply.length == 8
    assert b.reply.field("error_code") is not None and a.reply.field("error_code") is None


def test_load_by_path() -> None:
    p = load_profile(SHIPPED / "ht8108-j6-nc.toml")
    assert p.family == "nc" and "zero" not in p.frames


def _data() -> dict[str, Any]:
    return tomllib.loads((SHIPPED / "ht8108-j6-mit.toml").read_text())


@pytest.mark.parametrize(
    ("mutate", "key", "expect"),
    [
        (lambda d: d.pop("bitrate"), "bitrate", "missing"),
        (lambda d: d.update(family="xyz"), "family", "expected one of"),
        (lambda d: d["command"]["mit"]["fields"][0].update(bits="16"), "command.mit.fields[0].bits",
         "integer"),
        (lambda d: d["command"]["mit"]["fields"][1].update(bit=8), "command.mit.fields",
         "overlap"),
        (lambda d: d["reply"]["fields"].pop(0), "reply.fields", "motor_id"),
        (lambda d: d["reply"]["fields"][1].update(max=-100.0), "reply.fields[1].max",
         "max > min"),
        (lambda d: d["reply"]["fields"][3].update(bits=20), "reply.fields[3].bits",
         "past the 6-byte frame"),
        (lambda d: d["frames"]["enter"].update(data=[256]), "frames.enter.data", "[0, 255]"),
        (lambda d: d["mechanics"].update(peak_torque_nm=1.0), "mechanics.peak_torque_nm",
         "peak >= rated"),
        (lambda d: d["mechanics"].update(gear_ration=6), "mechanics.gear_ration", "unknown key"),
        (lambda d: d["watchdog"].update(behaviour="explode"), "watchdog.behaviour", "one of"),
        (lambda d: d["ids"].update(command_base=0x800), "ids.command_base", "integer in"),
        (lambda d: d["reply"]["fields"][0].update(name="speed"), "reply.fields[0].name",
         "one of"),
    ],
)
def test_bad_profiles_name_key(mutate: Any, key: str, expect: str) -> None:
    d = _data()
    mutate(d)
    with pytest.raises(ProfileError) as info:
        parse_profile(d, "bad.toml")
    assert info.value.source == "bad.toml"
    assert info.value.key == key
    assert expect in info.value.reason
    assert isinstance(info.value, ConfigError)


def test_bad_file(tmp_path: Path) -> None:
    f = tmp_path / "broken.toml"
    f.write_text("schema = 1\nname = [")
    with pytest.raises(ProfileError, match="broken.toml.*valid TOML"):
        load_profile_file(f)
    with pytest.raises(ProfileError, match="no such profile"):
        load_profile("does-not-exist")
    with pytest.raises(ProfileError, match="cannot read"):
        load_profile(tmp_path / "missing.toml")


def test_estimates_name_real_keys() -> None:
    d = _data()
    d["mechanics"]["estimated"].append("rotor_mass_kg")
    with pytest.raises(ProfileError) as info:
        parse_profile(d, "bad.toml")
    assert info.value.key == "mechanics.estimated" and "rotor_mass_kg" in info.value.reason
    for name in list_profiles():  # and the shipped files do mark their estimates
        raw = tomllib.loads((SHIPPED / f"{name}.toml").read_text())
        assert "rotor_inertia_kg_m2" in raw["mechanics"]["estimated"]
