"""The user's catalogue files: over the packaged catalogue, in scenarios, in the deployment's
``[pick]`` section and on every command that takes ``--object``."""

from __future__ import annotations

import json
import logging
import math
from pathlib import Path

import pytest

from tiltd.cli import main
from tiltd.config import load_config
from tiltd.errors import ConfigError
from tiltd.model.objects import get_object, load_catalogues
from tiltd.model.scenario import load_scenario, pick_scenario, resolve_object

USER = Path(__file__).parent / "data" / "user-objects.toml"


def test_user_objects_join_the_packaged_ones() -> None:
    cat = load_catalogues([USER])
    assert {"yoga-block", "beverage-container", "book-box", "cube-120", "tall-box"} <= set(cat)
    assert cat["tall-box"].height_m == 0.30
    assert cat["tall-box"].source_file == str(USER)
    assert get_object("cube-120", catalogues=[USER]).mass_kg == 0.5


def test_a_user_entry_shadows_a_packaged_one_with_a_warning(
        tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    f = tmp_path / "mine.toml"
    f.write_text("[objects.yoga-block]\nbottom_m = 0.2\ntop_m = 0.2\nheight_m = 0.07\n"
                 "mass_kg = 0.3\n")
    with caplog.at_level(logging.WARNING):
        obj = get_object("yoga-block", catalogues=[f])
    assert obj.bottom_m == 0.2 and obj.mass_kg == 0.3
    assert any("shadows" in r.getMessage() and "yoga-block" in r.getMessage()
               for r in caplog.records)
    assert get_object("yoga-block").bottom_m == 0.229      # the packaged one is untouched


def test_a_malformed_entry_names_file_object_and_key(tmp_path: Path) -> None:
    f = tmp_path / "bad.toml"
    f.write_text("[objects.crate]\nbottom_m = 0.2\ntop_m = 0.2\nheight_m = -0.1\n"
                 "mass_kg = 1.0\n")
    with pytest.raises(ConfigError) as exc:
        get_object("crate", catalogues=[f])
    msg = str(exc.value)
    assert str(f) in msg and "objects.crate" in msg and "height_m" in msg


def test_an_unknown_object_lists_the_files_read() -> None:
    with pytest.raises(ConfigError) as exc:
        get_object("no-such-box", catalogues=[USER])
    assert str(USER) in str(exc.value) and "cube-120" in str(exc.value)


def test_a_scenario_names_an_object_of_its_catalogue_file(tmp_path: Path) -> None:
    (tmp_path / "objs.toml").write_text(USER.read_text())
    sc_file = tmp_path / "cube.toml"
    sc_file.write_text('[scenario]\nobject = "cube-120"\nsupport_angle_deg = 90\n'
                       'catalogues = ["objs.toml"]\nmass_kg = 0.45\n')
    sc = load_scenario(sc_file)
    assert sc.catalogues == (str(tmp_path / "objs.toml"),)
    obj = resolve_object(sc)
    assert obj.name == "cube-120" and obj.mass_kg == 0.45
    bad = tmp_path / "bad.toml"
    bad.write_text('[scenario]\nobject = "cube-120"\ncatalogues = [1]\n')
    with pytest.raises(ConfigError, match="catalogues"):
        load_scenario(bad)


def test_the_pick_section_names_the_object_and_catalogues(tmp_path: Path) -> None:
    cfg_file = tmp_path / "tiltd.toml"
    cfg_file.write_text(f'[pick]\nobject = "tall-box"\ncatalogues = ["{USER}"]\n'
                        "support_angle_deg = 80\n")
    cfg = load_config(cfg_file, environ={})
    sc = pick_scenario(cfg)
    assert sc.object_name == "tall-box" and math.isclose(sc.support_angle_rad,
                                                         math.radians(80))
    assert resolve_object(sc).height_m == 0.30
    # without [pick], the scenario as it was
    plain = pick_scenario(load_config(None, environ={}))
    assert plain == load_scenario("yoga-90")
    with pytest.raises(ConfigError, match="pick.support_angle_deg"):
        load_config(None, environ={}, overrides=["pick.support_angle_deg=10"])


def test_robot_check_takes_the_users_catalogue(capsys: pytest.CaptureFixture[str]) -> None:
    main(["robot", "check", "--object", "cube-120", "--catalogue", str(USER), "--json"])
    rep = json.loads(capsys.readouterr().out)
    assert rep["object"] == "cube-120"


def test_demo_flags_fill_the_pick_section() -> None:
    from tiltd.cli.demo import with_pick

    cfg = with_pick(load_config(None, environ={}), "cube-120", [str(USER)], 90.0)
    assert cfg.pick.object == "cube-120" and cfg.pick.catalogues == (str(USER),)
    assert cfg.pick.support_angle_deg == 90.0
