"""The paper's teleoperated pick, by key presses, in the simulator over zenoh: it succeeds.

Two processes: ``tiltd run --lockstep`` (simulator, default robot, the pick in its teleop
wrapper, recording on) and ``tiltd teleop --script pick_by_hand.txt`` (loopback zenoh): a slam by
hand whose contact hands the motors to the operator, POS-T presses (motor 2 torque, then motor 1
position steps) that tilt the block, then the tuck and the lift by hand (the pick's tuck, its
end handed back to the operator; the pick's lift from where the motors are, then its hold).
Ground truth comes from the daemon's MCAP log (``/sim/truth``): the block must end lifted and
held on the palm, and the log must replay bit for bit.
"""

from __future__ import annotations

import math
import signal
from pathlib import Path

import pytest

from tests.conftest import free_tcp_port
from tests.teleop.pick_harness import SCRIPTS, read_pick_log, run_teleop_pick, start_daemon

# phase slam, mode, 11 torque jogs (w), 30 position jogs (down), phase tuck, phase lift
KEY_PRESSES = 45
HAND_ROBOT = "default"          # the scoop (tiltd/data/robots/default.toml)
SCENARIO = "yoga-90"


@pytest.mark.slow
def test_pick_by_hand_over_zenoh(tmp_path: Path) -> None:
    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    # deadman 1.5 s / 10 s instead of 0.5 s / 2 s: on this loaded 2-core machine a 0.5 s gap
    # in the client's heartbeats was seen once (a protective stop, cleared by the next
    # command); the deadman itself is tested in test_deadman_process.py
    daemon = start_daemon(endpoint, "--set", "record.enabled=true",
                          "--set", f'record.dir="{tmp_path}"', "--set", "teleop.deadman_s=1.5",
                          "--set", "teleop.deadman_stop_s=10.0",
                          "--set", f'robot.description="{HAND_ROBOT}"',
                          "--set", f'sim.scenario="{SCENARIO}"')
    try:
        run = run_teleop_pick(endpoint, SCRIPTS / "pick_by_hand.txt", timeout_s=240,
                              wait_s=30)
        assert run.returncode == 0, (run.stdout, run.stderr[-3000:])
        # the paper's count: key presses, plus take and release of control; every one acked
        assert (run.sent, run.acked, run.refused) == (KEY_PRESSES + 2, KEY_PRESSES + 2, 0)
    finally:
        if daemon.poll() is None:
            daemon.send_signal(signal.SIGTERM)
        _out, err = daemon.communicate(timeout=60)
    assert daemon.returncode == 0, err[-2000:]
    logs = sorted(tmp_path.glob("*.mcap"))
    assert len(logs) == 1, logs
    pick = read_pick_log(logs[0])
    phases = [p for p in pick.phases if p != "protective_stop"]
    assert phases[:7] == ["idle", "slam", "teleop", "tuck", "teleop", "lift", "hold"], \
        pick.phases
    # the tilt by jogs: the campaign's rule for a tilt, 90 % of the planned angle in truth
    # when the operator tucks
    target = _planned_theta_rad(SCENARIO)
    assert pick.theta_at_rad["tuck"] >= 0.9 * target, \
        (math.degrees(pick.theta_at_rad["tuck"]), math.degrees(target))
    # the pick succeeds: in hold the block is off the table and the wall, on the palm, lifted
    assert pick.lifted, pick.hold_truth
    assert pick.replay_ok, pick.replay_detail


def _planned_theta_rad(scenario_name: str) -> float:
    from tiltd.control.controller import PickController
    from tiltd.model.robot import load_robot
    from tiltd.model.scenario import load_scenario, resolve_object
    scenario = load_scenario(scenario_name)
    return PickController(load_robot(HAND_ROBOT), resolve_object(scenario),
                          scenario.support_angle_rad).theta_target
