"""``tiltd teleop --script`` end to end against a served fake daemon, in a separate process."""

from __future__ import annotations

import asyncio
import os
import subprocess
import sys
from pathlib import Path

import pytest

from tests.teleop.harness import served
from tiltd.teleop.keys import ARROW_DOWN, ARROW_UP, line_for_key

REPO = Path(__file__).resolve().parents[2]

SCRIPT = """\
# the authors' scheme as script lines
take
jog m1_pos +1
jog m1_pos +1
jog m2_torque -1
expect ok
jog m2_pos +1      # refused: POS-T mode
expect refused
mode
jog m2_pos -1 2
phase tilt
status
"""


def _run(args: list[str], stdin: str | None = None) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "tiltd", "teleop", *args], cwd=REPO, check=False,
                          input=stdin, capture_output=True, text=True, timeout=60,
                          env={**os.environ, "PYTHONPATH": str(REPO)})


@pytest.mark.parametrize("from_stdin", [False, True])
def test_script_from_file_or_stdin(tmp_path: Path, from_stdin: bool) -> None:
    async def body() -> None:
        async with served() as (_server, fake, ep):
            path = tmp_path / "cmds.txt"
            path.write_text(SCRIPT)
            args = ["--connect", ep] + ([] if from_stdin else ["--script", str(path)])
            proc = await asyncio.wait_for(asyncio.to_thread(
                _run, args, SCRIPT if from_stdin else None), 60)
            assert proc.returncode == 0, proc.stderr
            assert "commands: 8 sent, 7 acked, 1 refused" in proc.stdout
            assert fake.q1_rad == pytest.approx(0.08)
            assert fake.tau2_nm == pytest.approx(-0.1)
            assert fake.q2_rad == pytest.approx(-0.08) and fake.phase == "tilt"
            assert '"q1_rad": 0.08' in proc.stdout  # the status line
    asyncio.run(asyncio.wait_for(body(), 90))


def test_failed_expect_and_missing_daemon_exit_nonzero(tmp_path: Path) -> None:
    async def body() -> None:
        async with served() as (_server, _fake, ep):
            bad = tmp_path / "bad.txt"
            bad.write_text("jog m1_pos +1\nexpect ok\n")  # nobody took control
            proc = await asyncio.wait_for(asyncio.to_thread(
                _run, ["--connect", ep, "--script", str(bad)]), 60)
            assert proc.returncode == 1 and "expected ok, got not_holder" in proc.stderr
    asyncio.run(asyncio.wait_for(body(), 90))
    proc = _run(["--connect", "tcp/127.0.0.1:1", "--mode", "client", "--script", "-"], "")
    assert proc.returncode == 1 and "cannot open zenoh session" in proc.stderr


def test_key_scheme() -> None:
    assert line_for_key(ARROW_UP, "pos_t") == "jog m1_pos +1"
    assert line_for_key(ARROW_DOWN, "pos_pos") == "jog m1_pos -1"
    assert line_for_key("w", "pos_t") == "jog m2_torque -1"
    assert line_for_key("s", "pos_t") == "jog m2_torque +1"
    assert line_for_key("w", "pos_pos") == "jog m2_pos -1"
    assert line_for_key(" ", "pos_t") == "mode"
    assert line_for_key("e", "pos_t") == "estop"
    assert line_for_key("2", "pos_t") == "phase tilt"
    assert line_for_key("z", "pos_t") is None


def test_client_mode_tracking() -> None:
    from tiltd.teleop.keys import next_mode
    assert next_mode("pos_t", "mode", True) == "pos_pos"
    assert next_mode("pos_pos", "mode", True) == "pos_t"
    assert next_mode("pos_t", "mode", False) == "pos_t"          # refused: unchanged
    assert next_mode("pos_t", "mode pos_t", True) == "pos_t"
    assert next_mode("pos_t", "jog m1_pos +1", True, "pos_pos") == "pos_pos"
    assert next_mode("pos_t", "jog m1_pos +1", True, None) == "pos_t"
    assert line_for_key("x", "pos_t") == "phase reset"


def test_router_subcommand_routes_between_clients_and_stops_on_sigterm() -> None:
    import signal
    import time

    import zenoh

    from tests.conftest import free_tcp_port
    from tiltd.teleop.link import safe_config

    ep = f"tcp/127.0.0.1:{free_tcp_port()}"
    proc = subprocess.Popen([sys.executable, "-m", "tiltd", "router", "--listen", ep], cwd=REPO,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env={**os.environ, "PYTHONPATH": str(REPO)})
    try:
        assert proc.stdout is not None and "up" in proc.stdout.readline()
        a = zenoh.open(safe_config("client", [], [ep]))
        b = zenoh.open(safe_config("client", [], [ep]))
        sub = b.declare_subscriber("tiltd/x/telemetry", zenoh.handlers.FifoChannel(4))
        time.sleep(0.2)
        a.put("tiltd/x/telemetry", b"hello")
        deadline = time.monotonic() + 5.0
        while (sample := sub.try_recv()) is None and time.monotonic() < deadline:
            time.sleep(0.01)
        assert sample is not None and sample.payload.to_bytes() == b"hello"
        a.close()
        b.close()
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(timeout=10) == 0
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(timeout=10)
        for stream in (proc.stdout, proc.stderr):
            if stream is not None:
                stream.close()
