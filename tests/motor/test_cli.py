"""``tiltd profiles`` and ``tiltd frame`` end to end through the CLI entry point."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from tiltd.cli import main


def run(capsys: pytest.CaptureFixture[str], *argv: str) -> tuple[int, str, str]:
    rc = main(list(argv))
    out, err = capsys.readouterr()
    return rc, out, err


def test_profiles_list_show(capsys: pytest.CaptureFixture[str]) -> None:
    rc, out, _ = run(capsys, "profiles", "list")
    assert rc == 0 and "ht8108-j6-mit " in out and "ht8108-j6-nc" in out
    rc, out, _ = run(capsys, "profiles", "show", "ht8108-j6-mit-t8")
    d = json.loads(out)
    assert rc == 0 and d["name"] == "ht8108-j6-mit-t8" and d["reply"]["length"] == 8
    assert d["frames"]["enter"]["data"] == "FFFFFFFFFFFFFFFC"


def test_profiles_check(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    good = Path(__file__).resolve().parents[2] / "firmware_profiles" / "ht8108-j6-mit.toml"
    rc, out, _ = run(capsys, "profiles", "check", str(good))
    assert rc == 0 and "ok" in out
    bad = tmp_path / "bad.toml"
    bad.write_text(good.read_text().replace("bitrate = 1_000_000", "bitrate = \"fast\""))
    rc, _, err = run(capsys, "profiles", "check", str(bad))
    assert rc != 0 and "bad.toml: bitrate: expected an integer" in err


def test_frame_encode(capsys: pytest.CaptureFixture[str]) -> None:
    rc, out, _ = run(capsys, "frame", "encode", "--profile", "ht8108-j6-mit", "--motor", "1",
                     "--p", "0", "--v", "0", "--kp", "100", "--kd", "2.4", "--t", "0")
    assert rc == 0 and out.strip() == "001#7FFF7FF3337AD7FF"
    for flag, last in (("--enter", "FC"), ("--exit", "FD"), ("--zero", "FE")):
        rc, out, _ = run(capsys, "frame", "encode", "--profile", "ht8108-j6-mit", "--motor",
                         "2", flag)
        assert rc == 0 and out.strip() == f"002#FFFFFFFFFFFFFF{last}"
    rc, out, _ = run(capsys, "frame", "encode", "--profile", "ht8108-j6-nc", "--motor", "2",
                     "--t", "1.5")
    assert out.strip() == "002#930000C03F190000"
    rc, _, err = run(capsys, "frame", "encode", "--profile", "ht8108-j6-nc", "--motor", "1",
                     "--zero")
    assert rc == 1 and "no 'zero' frame" in err


def test_frame_decode(capsys: pytest.CaptureFixture[str]) -> None:
    rc, out, _ = run(capsys, "frame", "decode", "--profile", "ht8108-j6-mit", "000#017FFF7FFABC")
    d = json.loads(out)
    assert rc == 0 and d["type"] == "reply" and d["motor_id"] == 1
    assert d["tau_nm"] == pytest.approx(2748 * 36 / 4095 - 18)
    rc, out, _ = run(capsys, "frame", "decode", "--profile", "ht8108-j6-mit",
                     "001#FFFFFFFFFFFFFFFC")
    assert json.loads(out) == {"type": "enter", "motor_id": 1}
    rc, out, _ = run(capsys, "frame", "decode", "--profile", "ht8108-j6-mit",
                     "001#7FFF7FF3337AD7FF")
    assert json.loads(out)["kp"] == 100.0
    rc, _, err = run(capsys, "frame", "decode", "--profile", "ht8108-j6-mit", "000#01")
    assert rc == 1 and "expected 6 data bytes" in err
    rc, _, err = run(capsys, "frame", "decode", "--profile", "ht8108-j6-mit", "zz")
    assert rc == 1


def test_sim_serve_command_on_virtual(capsys: pytest.CaptureFixture[str]) -> None:
    rc, _, err = run(capsys, "sim", "serve", "--interface", "virtual", "--channel",
                     "tiltd-cli-serve", "--motors", "1", "--duration", "0.1")
    assert rc == 0 and "serving motors [1]" in err
    rc, _, err = run(capsys, "sim", "serve", "--interface", "no-such-iface", "--duration", "0.1")
    assert rc == 1 and "cannot open CAN bus" in err
