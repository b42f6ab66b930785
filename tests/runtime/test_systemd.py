"""The shipped unit passes ``systemd-analyze verify``; the shipped robot config is valid."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from tiltd.config import check_file

ROOT = Path(__file__).resolve().parents[2]
UNIT = ROOT / "systemd" / "tiltd.service"


def unit_lines() -> dict[str, list[str]]:
    out: dict[str, list[str]] = {}
    for line in UNIT.read_text().splitlines():
        if "=" in line and not line.startswith("#"):
            key, _, value = line.partition("=")
            out.setdefault(key.strip(), []).append(value.strip())
    return out


def test_unit_has_the_required_settings() -> None:
    u = unit_lines()
    assert u["Type"] == ["notify"]
    assert u["Restart"] == ["on-failure"]
    assert u["WatchdogSec"] and u["User"] == ["tiltd"]
    families = u["RestrictAddressFamilies"][0].split()
    assert set(families) == {"AF_CAN", "AF_NETLINK", "AF_UNIX", "AF_INET", "AF_INET6"}
    assert "PrivateNetwork" not in u
    assert "CAP_SYS_NICE" in u["AmbientCapabilities"][0]
    assert u["LimitRTPRIO"] and u["LimitMEMLOCK"] == ["infinity"]
    assert "/etc/tiltd/tiltd.toml" in u["ExecStart"][0]
    assert u["ExecStart"][0].startswith("/opt/tiltd/bin/tiltd run ")     # the venv's tiltd


def test_unit_is_bound_to_can0_and_needs_no_network_privilege() -> None:
    u = unit_lines()
    device = "sys-subsystem-net-devices-can0.device"
    assert u["BindsTo"] == [device]
    assert device in " ".join(u["After"]).split()
    # CAN_RAW sockets need no capability; systemd-networkd, not the daemon, configures can0
    caps = set(u["AmbientCapabilities"][0].split()) | set(u["CapabilityBoundingSet"][0].split())
    assert not caps & {"CAP_NET_RAW", "CAP_NET_ADMIN"}
    assert u["Documentation"] == ["file:/usr/share/doc/tiltd/deployment.md"]


@pytest.mark.skipif(shutil.which("systemd-analyze") is None, reason="no systemd-analyze here")
def test_systemd_analyze_verify_passes(tmp_path: Path) -> None:
    # verify checks that ExecStart's binary exists: point it at this environment's tiltd.
    tiltd = shutil.which("tiltd") or f"{sys.executable}"
    text = UNIT.read_text().replace("/opt/tiltd/bin/tiltd", tiltd)
    if not shutil.which("tiltd"):
        text = text.replace(f"{tiltd} run", f"{tiltd} -m tiltd run")
    unit = tmp_path / "tiltd.service"
    unit.write_text(text)
    out = subprocess.run(["systemd-analyze", "verify", str(unit)], capture_output=True,
                         text=True, check=False, timeout=60)
    assert out.returncode == 0, out.stderr
    assert "tiltd.service" not in out.stderr, out.stderr    # no warning about our unit


def test_shipped_robot_config_is_valid() -> None:
    cfg = check_file(ROOT / "systemd" / "tiltd.toml")
    assert cfg.can.interface == "socketcan" and cfg.can.channel == "can0"
    assert not cfg.sim.enabled and cfg.realtime.sched_fifo
