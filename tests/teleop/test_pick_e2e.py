"""A supervised pick in the simulator, driven over zenoh from a separate client process.

Two processes: ``tiltd run --lockstep`` (simulator, pick controller, teleop attached) and
``tiltd teleop --script`` (take, pick, wait for the hold, release). The client's summary line
is the command count.
"""

from __future__ import annotations

import signal

import pytest

from tests.conftest import free_tcp_port
from tests.teleop.pick_harness import SCRIPTS, run_teleop_pick, start_daemon


@pytest.mark.slow
def test_supervised_pick_over_zenoh() -> None:
    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    # deadman 1.5 s / 10 s: a protective stop from a heartbeat gap on this loaded machine would
    # hold the motors under a pick that goes on (the supervised script sends no motion command
    # to clear it until the hold); the deadman itself is tested in test_deadman_process.py
    daemon = start_daemon(endpoint, "--set", "teleop.deadman_s=1.5",
                          "--set", "teleop.deadman_stop_s=10.0")
    try:
        run = run_teleop_pick(endpoint, SCRIPTS / "pick_supervised.txt", timeout_s=180,
                              wait_s=30)
    finally:
        if daemon.poll() is None:
            daemon.send_signal(signal.SIGTERM)
        _out, err = daemon.communicate(timeout=30)
    assert run.returncode == 0, (run.stdout, run.stderr[-2000:], err[-3000:])
    assert (run.sent, run.acked, run.refused) == (4, 4, 0)
    assert "release -> ack" in run.stdout
    assert daemon.returncode == 0, err[-2000:]
