"""What a fault does: a motor that stops applying its torque (no error field to say so) faults
as ``torque_loss``; a bus-off error frame and a failing send fault the bus; after a motor fault
the faulted motor is sent its exit frame at once and the others get the controlled stop."""

from __future__ import annotations

import asyncio
from typing import Any

import can
import pytest

from tests.motor.rig import rig, run
from tiltd.app import build_daemon
from tiltd.config import load_config
from tiltd.errors import MotorFault
from tiltd.motor.codec import MotorCommand, MotorReply
from tiltd.motor.profiles import load_profile
from tiltd.motor.state import MotorSpec, MotorTracker, TorqueWatch
from tiltd.runtime.scheduler import LoopEvent, TickRecord
from tiltd_sim.deploy import build_motors as sim_deploy
from tiltd_sim.faults import FaultConfig

MS = 1_000_000
HOLD = {"kp": 100.0, "kd": 2.4}


# ---- the torque watch ------------------------------------------------------------------------

def _watch() -> TorqueWatch:
    lim = load_profile("ht8108-j6-mit").limits
    return TorqueWatch(lim.torque_loss_window_s, lim.torque_loss_min_nm,
                       lim.torque_loss_fraction)


def test_a_motor_that_gives_no_torque_is_lost_within_the_window() -> None:
    w = _watch()
    for k in range(200):                    # healthy: the reply is the law
        w.add(-1.4, -1.4, 0.3, k * MS, 0.001)
    assert not w.lost
    for k in range(200, 240):              # output off: torque 0 while the law asks -1.4
        w.add(-1.4, 0.0, 0.3, k * MS, 0.001)
        if w.lost:
            break
    assert w.lost and k - 200 <= 25         # about one window (20 ms)
    assert w.lost_ratio < 0.5 and w.lost_asked_nm == pytest.approx(1.4, rel=0.05)


def test_one_wrong_reply_or_a_small_ask_does_not_trip_it() -> None:
    w = _watch()
    for k in range(300):
        if k == 150:
            w.add(13.7, 0.0, 0.3, k * MS, 0.001)     # a corrupted velocity: a huge law torque
        else:
            w.add(0.2, 0.15, 0.3, k * MS, 0.001)
    assert not w.lost
    small = _watch()
    for k in range(300):                   # the law asks less than torque_loss_min_nm
        small.add(0.3, 0.0, 0.05, k * MS, 0.001)
    assert not small.lost


def test_the_tracker_feeds_the_watch_from_replies() -> None:
    tr = MotorTracker(MotorSpec(1, load_profile("ht8108-j6-mit")))
    assert tr.torque_watch is not None
    tr.forget_commands(0)
    tr.on_reply(MotorReply(1, 0.0, 0.0, 0.0), MS)
    for k in range(2, 60):
        tr.command_frame(MotorCommand(t_ff_nm=3.0), k * MS)
        # at rest, the reply says no torque: the output is off (the first command's reply
        # may still answer the zero command before it)
        reason = tr.check_reply(MotorReply(1, 0.0, 0.0, 0.0), k * MS + 500_000)
        assert reason == ("torque_vs_command" if k > 2 else None)
    assert tr.torque_watch.lost


# ---- on the bus (emulated firmware) ----------------------------------------------------------

@pytest.mark.parametrize("t_ff_nm", [1.2, 3.0])   # within the reply tolerance, and beyond it
def test_output_off_without_an_error_field_is_a_torque_loss_fault(t_ff_nm: float) -> None:
    async def go() -> None:
        # error code 1 on motor 2: its output goes off; the default profile's reply cannot say so
        with rig(faults=FaultConfig(error_codes={2: 1})) as r:
            await r.bus.start()
            cmds = {1: MotorCommand(0.0, **HOLD), 2: MotorCommand(t_ff_nm=t_ff_nm, kd=1.0)}
            with pytest.raises(MotorFault) as err:
                await r.tick(cmds, 200)
            f = err.value
            assert f.motor == 2 and f.reason == "torque_loss" and f.healthy == (1,)
            assert "not applying its torque" in str(f)
            assert r.bus.exchanges < 40              # well before the controller would notice
            assert r.bus.disabled == {2}
            # the faulted motor got its exit frame at once; the other is still driven
            await r.tick(cmds, 3)
            assert not r.sim.motor(2).motor_mode and r.sim.motor(1).motor_mode
            sent_to_2 = r.sim.motor(2).frames_received
            await r.tick(cmds, 3)
            assert r.sim.motor(2).frames_received == sent_to_2   # no more commands to it
            await r.bus.stop()
    run(go())


def test_a_healthy_pair_does_not_trip_the_torque_watch() -> None:
    async def go() -> None:
        with rig(q0_rad={1: 0.3, 2: -0.2}) as r:
            await r.bus.start()
            await r.tick({1: MotorCommand(0.0, **HOLD), 2: MotorCommand(0.5, **HOLD)}, 400)
            await r.tick({1: MotorCommand(t_ff_nm=3.0, kd=1.0),
                          2: MotorCommand(t_ff_nm=-3.0, kd=1.0)}, 200)
            assert not any(t.torque_watch.lost for t in r.bus.trackers.values())
            await r.bus.stop()
    run(go())


def test_a_bus_off_error_frame_faults_the_bus() -> None:
    async def go() -> None:
        with rig() as r:
            await r.bus.start()
            await r.tick({1: MotorCommand(), 2: MotorCommand()}, 3)
            r.sim.bus.send(can.Message(arbitration_id=0x40, is_error_frame=True, data=bytes(8)))
            with pytest.raises(MotorFault, match="bus-off") as err:
                await r.tick({1: MotorCommand(), 2: MotorCommand()}, 2)
            assert err.value.motor == 0 and err.value.reason == "bus_off"
            assert not err.value.healthy and r.bus.error_frames == 1
            assert r.bus.counters()["error_frames"] == 1
    run(go())


def test_other_error_frames_are_counted_not_fatal() -> None:
    async def go() -> None:
        with rig() as r:
            await r.bus.start()
            r.sim.bus.send(can.Message(arbitration_id=0x20, is_error_frame=True, data=bytes(8)))
            await r.tick({1: MotorCommand(), 2: MotorCommand()}, 3)
            assert r.bus.error_frames == 1
            await r.bus.stop()
    run(go())


class _FailingSend(can.BusABC):
    """A bus whose sends fail from a given frame on (a controller gone bus-off)."""

    def __init__(self, inner: can.BusABC, fail_after: int) -> None:
        self.inner, self.left = inner, fail_after
        self.channel_info = "failing test bus"
        super().__init__(channel=None)

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        if self.left <= 0:
            raise can.CanOperationError("Transmit buffer full")
        self.left -= 1
        self.inner.send(msg, timeout)

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        return self.inner.recv(timeout), False

    @property
    def state(self) -> can.BusState:
        return can.BusState.ERROR if self.left <= 0 else can.BusState.ACTIVE


def test_a_failing_send_ends_in_a_bus_fault_naming_the_cause() -> None:
    async def go() -> None:
        with rig() as r:
            await r.bus.start()
            r.bus.can_bus = _FailingSend(r.bus.can_bus, fail_after=5)
            with pytest.raises(MotorFault) as err:
                await r.tick({1: MotorCommand(), 2: MotorCommand()}, 10)
            f = err.value
            assert f.motor == 0 and f.reason == "bus_off"      # python-can's state says so
            assert "Transmit buffer full" in str(f) and "CAN send failed" in str(f)
            assert not f.healthy
    run(go())


# ---- the loop's reaction (the whole daemon, lockstep) ----------------------------------------

def test_after_a_motor_fault_the_other_motor_is_ramped_down_and_the_faulted_one_disabled(
        ) -> None:
    cfg = load_config(None, environ={}, overrides=[
        "sim.lockstep=true", 'sim.plant="inertia"', "zenoh.enabled=false",
        "record.enabled=false", "sim.fault_motor=2", "sim.fault_after_s=0.3",
        "control.stop_ramp_s=0.2"])
    d = build_daemon(cfg, install_signals=False, deploy=sim_deploy)
    seen: list[LoopEvent] = []
    ticks: list[tuple[int, Any, bool]] = []
    d.extras.event_sinks.append(seen.append)

    def sink(rec: TickRecord) -> None:
        ticks.append((rec.wake_ns, rec.commands.get(1), d.deployment.sim.motor(1).motor_mode))

    d.extras.sinks.append(sink)
    code = asyncio.run(asyncio.wait_for(d.run(5.0), 60.0))
    assert code == 1 and isinstance(d.error, MotorFault) and d.error.motor == 2
    (fault,) = [e for e in seen if e.kind == "motor_fault"]
    assert fault.detail.startswith("motor=2 reason=missed")
    (stopping,) = [e for e in seen if e.kind == "stopping"]
    assert "motor fault" in stopping.detail and stopping.t_ns == fault.t_ns
    after = [(t, c, on) for t, c, on in ticks if t > fault.t_ns]
    # motor 1 stays in motor mode through the ramp, its stiffness falls to zero in stop_ramp_s
    assert all(on for _, _, on in after)
    kps = [c.kp for _, c, _ in after]
    assert kps[0] > 0 and kps[-1] == 0.0 and kps == sorted(kps, reverse=True)
    assert (after[-1][0] - fault.t_ns) * 1e-9 == pytest.approx(0.2, abs=0.01)
    # at the end every motor the firmware can hear is out of motor mode (2 is dead)
    assert d.deployment.sim_motor_mode() == {1: False, 2: True}
