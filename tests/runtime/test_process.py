"""``python -m tiltd run`` as a real subprocess against the simulator: signals, faults, exits."""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from tests.conftest import free_tcp_port


def clean_env(**extra: str) -> dict[str, str]:
    """This environment without TILTD_*/NOTIFY_*, zenoh on a free loopback port."""
    env = {k: v for k, v in os.environ.items() if not k.startswith(("TILTD_", "NOTIFY_"))}
    env["TILTD_ZENOH__LISTEN"] = f'["tcp/127.0.0.1:{free_tcp_port()}"]'
    env.update(extra)
    return env

START_TIMEOUT_S = 60.0
EXIT_TIMEOUT_S = 30.0


class Service:
    """The daemon as systemd would start it: a NOTIFY_SOCKET, then signals."""

    def __init__(self, tmp_path: Path, *args: str) -> None:
        self.stats_path = tmp_path / "stats.json"
        self.sock_path = tmp_path / "notify.sock"
        self.sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        self.sock.bind(str(self.sock_path))
        self.sock.settimeout(0.2)
        self.messages: list[str] = []
        # the life cycle, not the pick: the plain-inertia load keeps the tick cheap and the
        # loop runs SCHED_FIFO as on the robot (systemd/tiltd.toml), so READY (sent once the
        # loop runs steadily; its exchange waits for the simulator process's paced replies)
        # does not depend on how loaded the machine is
        env = clean_env(NOTIFY_SOCKET=str(self.sock_path), WATCHDOG_USEC="2000000",
                        TILTD_SIM__PLANT="inertia", TILTD_REALTIME__SCHED_FIFO="true",
                        TILTD_REALTIME__SWITCH_INTERVAL_US="100")
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "tiltd", "run", "--stats-json", str(self.stats_path), *args],
            cwd=tmp_path, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)

    def wait_for(self, text: str, timeout_s: float = START_TIMEOUT_S) -> None:
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            if any(text in m for m in self.messages):
                return
            if self.proc.poll() is not None:
                break
            try:
                self.messages.append(self.sock.recv(4096).decode())
            except TimeoutError:
                pass
        raise AssertionError(f"no {text!r} from the daemon; got {self.messages[-5:]}, "
                             f"rc={self.proc.poll()}")

    def finish(self) -> tuple[int, dict, str]:
        try:
            _, err = self.proc.communicate(timeout=EXIT_TIMEOUT_S)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            _, err = self.proc.communicate(timeout=10)
            raise AssertionError(f"daemon did not exit; stderr: {err[-2000:]}") from None
        self.sock.settimeout(0.05)
        while True:
            try:
                self.messages.append(self.sock.recv(4096).decode())
            except (TimeoutError, BlockingIOError):
                break
        self.sock.close()
        report = json.loads(self.stats_path.read_text())
        return self.proc.returncode, report, err

    def kill_if_alive(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.communicate(timeout=10)


@pytest.fixture
def service(tmp_path: Path):
    started: list[Service] = []

    def start(*args: str) -> Service:
        s = Service(tmp_path, *args)
        started.append(s)
        return s

    yield start
    for s in started:
        s.kill_if_alive()


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_signal_gives_controlled_stop_and_exit_0(service, sig: signal.Signals) -> None:
    s = service("--set", "control.stop_ramp_s=0.2")
    s.wait_for("READY=1")
    s.wait_for("WATCHDOG=1")
    s.proc.send_signal(sig)
    rc, report, err = s.finish()
    assert rc == 0, err[-2000:]
    assert report["exit"]["reason"] == sig.name
    assert report["exit"]["motors_stopped"] is True
    assert report["exit"]["sim_motor_mode"] == {"1": False, "2": False}
    assert report["ticks"] > 100
    assert any("STOPPING=1" in m for m in s.messages)
    assert "ticks" in err and "lateness" in err      # stats printed at exit


def test_second_signal_stops_at_once_still_leaving_motor_mode(service) -> None:
    s = service("--set", "control.stop_ramp_s=20")
    s.wait_for("READY=1")
    s.proc.send_signal(signal.SIGTERM)
    s.wait_for("STOPPING=1")
    t0 = time.monotonic()
    s.proc.send_signal(signal.SIGTERM)
    rc, report, err = s.finish()
    assert time.monotonic() - t0 < 15.0               # nowhere near the 20 s ramp
    assert rc == 130, err[-2000:]           # 2 is a usage error; a second signal is 130
    assert "second signal" in report["exit"]["reason"]
    assert report["exit"]["motors_stopped"] is True
    assert report["exit"]["sim_motor_mode"] == {"1": False, "2": False}


def test_motor_fault_ends_in_safe_shutdown_and_nonzero_exit(service) -> None:
    s = service("--duration", "20", "--set", "sim.fault_motor=2", "--set",
                "sim.fault_after_s=1.0")
    rc, report, err = s.finish()
    assert rc == 1
    assert report["exit"]["error"].startswith("MotorFault")
    # Motor 2 is dead (cannot hear the exit frame): not every motor is known out of motor
    # mode, so motors_stopped is false; motor 1 left motor mode.
    assert report["exit"]["motors_stopped"] is False
    assert report["exit"]["sim_motor_mode"]["1"] is False
    assert "MotorFault" in err
    assert any("STOPPING=1" in m for m in s.messages)


def test_run_with_no_arguments_but_a_duration_works(tmp_path: Path) -> None:
    env = clean_env()
    out = subprocess.run([sys.executable, "-m", "tiltd", "run", "--duration", "0.5",
                          "--stats-json", "s.json"], cwd=tmp_path, env=env,
                         capture_output=True, text=True, check=False, timeout=60)
    assert out.returncode == 0, out.stderr[-2000:]
    report = json.loads((tmp_path / "s.json").read_text())
    for key in ("ticks", "rate_hz", "lateness_us", "late_over_1ms", "overruns", "compute_us",
                "cpu_percent"):
        assert key in report
    assert report["rate_hz"] == 1000
    assert report["exit"]["reason"] == "duration elapsed"


def test_lockstep_runs_are_identical(tmp_path: Path) -> None:
    def once(name: str) -> dict:
        out = subprocess.run([sys.executable, "-m", "tiltd", "run", "--lockstep", "--duration",
                              "2", "--stats-json", name], cwd=tmp_path, env=clean_env(),
                             capture_output=True,
                             text=True, check=False, timeout=60)
        assert out.returncode == 0, out.stderr[-2000:]
        return json.loads((tmp_path / name).read_text())

    a, b = once("a.json"), once("b.json")
    assert a["ticks"] == b["ticks"] == 2500           # 2 s, the 0.5 s ramp (its last tick
    #                                                   sends the zero command)
    assert a["lateness_us"]["max"] == 0.0
    assert a["exit"]["sim_motor_mode"] == {"1": False, "2": False}


def test_bad_config_fails_before_anything_starts(tmp_path: Path) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text("[control]\nwake = \"never\"\n")
    out = subprocess.run([sys.executable, "-m", "tiltd", "run", "--config", str(bad)],
                         env=clean_env(), capture_output=True, text=True, check=False, timeout=60)
    assert out.returncode == 1
    assert str(bad) in out.stderr and "control.wake" in out.stderr


def test_realtime_settings_apply_or_are_reported(tmp_path: Path) -> None:
    out = subprocess.run([sys.executable, "-m", "tiltd", "run", "--lockstep", "--duration",
                          "0.2", "--stats-json", "s.json", "--set", "realtime.sched_fifo=true",
                          "--set", "realtime.mlockall=true", "--set", "realtime.priority=10"],
                         cwd=tmp_path, env=clean_env(), capture_output=True, text=True,
                         check=False, timeout=60)
    assert out.returncode == 0, out.stderr[-2000:]
    exit_info = json.loads((tmp_path / "s.json").read_text())["exit"]
    done = exit_info["realtime_applied"] + exit_info["realtime_failed"]
    assert any(s.startswith("SCHED_FIFO priority 10") for s in done)
    assert any(s.startswith("mlockall") for s in done)
    for failed in exit_info["realtime_failed"]:    # refused ones are also said on stderr
        assert failed in out.stderr
