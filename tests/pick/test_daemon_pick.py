"""The pick through the daemon, as ``tiltd demo`` runs it: real MotorBus on the virtual CAN bus,
emulated firmware, the MuJoCo palm as the firmware's load, lockstep virtual time; the pick
starts on the operator command and tilts the block to the end of tilt (found from encoders)."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest

from tiltd.cli import main as cli_main


def test_demo_slams_and_tilts_through_the_bus(tmp_path: Path,
                                              capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "demo.json"
    code = cli_main(["demo", "--set", "sim.lockstep=true", "--set", "record.enabled=false",
                     "--timeout", "8.8", "--json", str(out)])
    res = json.loads(out.read_text())
    assert code == (0 if res["success"] else 1)
    assert res["daemon_exit_code"] == 0
    phases = [p["phase"] for p in res["phases"]]
    assert phases[:3] == ["slam", "tilt", "tuck"], res["phases"]
    assert res["phases"][1]["reason"].startswith("contact")
    assert res["phases"][2]["reason"].startswith("end of tilt: delta")
    assert abs(res["eot_error_ms"]) <= 50.0
    assert math.degrees(res["truth"]["theta_rad"]) > 30.0
    assert max(res["max_torque_nm"].values()) <= 6.9
    assert "end of tilt detected" in capsys.readouterr().out
