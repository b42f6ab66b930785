"""Fault injection from the config ([sim.faults]), the fault matrix harness, and the host's
I2t model (thermal protection where the firmware reports no temperature)."""

from __future__ import annotations

from pathlib import Path

import can
import pytest

from tiltd.config import load_config
from tiltd.errors import ConfigError, MotorFault
from tiltd.motor.codec import MotorCommand, MotorReply
from tiltd.motor.profiles import load_profile
from tiltd.motor.state import MotorSpec, MotorTracker
from tiltd_sim.faultmatrix import CELLS, cell_config, format_table, run_matrix
from tiltd_sim.faults import FaultConfig, FaultSchedule

MS = 1_000_000


def test_sim_faults_table_from_toml_and_flags(tmp_path: Path) -> None:
    f = tmp_path / "faults.toml"
    f.write_text("[sim.faults]\ndrop_reply_p = 0.1\ndead_motors = [2]\ndead_after_s = 1.5\n")
    cfg = load_config(f, environ={}, overrides=["sim.faults.corrupt_reply_p=0.01"])
    assert cfg.sim_faults.drop_reply_p == 0.1 and cfg.sim_faults.dead_motors == (2,)
    assert cfg.sim_faults.corrupt_reply_p == 0.01


@pytest.mark.parametrize(("override", "key"), [
    ("sim.faults.drop_reply_p=1.5", "sim_faults.drop_reply_p"),
    ("sim.faults.dead_motors=[7]", "sim_faults.dead_motors"),
    ("sim.faults.delay_reply_s=-1.0", "sim_faults.delay_reply_s"),
    ("sim.faults.no_such_key=1", "no_such_key"),
    ("sim.faults.teleop_loss_after_s=-1", "sim_faults.teleop_loss_after_s"),
])
def test_bad_fault_values_are_refused(override: str, key: str) -> None:
    with pytest.raises(ConfigError, match=key):
        load_config(environ={}, overrides=[override])


class _Emu:
    def __init__(self) -> None:
        self.faults = type("F", (), {"config": FaultConfig()})()
        self.sent: list[can.Message] = []
        self.bus = type("B", (), {"send": lambda _, msg: self.sent.append(msg)})()

    def set_faults(self, c: FaultConfig) -> None:
        self.faults.config = c


def test_the_schedule_applies_each_fault_at_its_time() -> None:
    cfg = load_config(environ={}, overrides=[
        "sim.faults.drop_reply_p=0.2", "sim.faults.after_s=1.0", "sim.faults.dead_motors=[1]",
        "sim.faults.dead_after_s=2.0", "sim.faults.error_motor=2", "sim.faults.error_code=1",
        "sim.faults.error_after_s=3.0"])
    emu = _Emu()
    s = FaultSchedule(cfg, emu, 0)
    s(500 * MS)
    assert emu.faults.config == FaultConfig()
    s(1000 * MS)
    assert emu.faults.config.drop_reply_p == 0.2 and not emu.faults.config.dead_motors
    s(2500 * MS)
    assert emu.faults.config.dead_motors == {1} and emu.faults.config.drop_reply_p == 0.2
    s(3000 * MS)
    assert emu.faults.config.error_codes == {2: 1} and emu.faults.config.dead_motors == {1}
    assert s.fired == {"random": 1000 * MS, "dead": 2000 * MS, "error": 3000 * MS}


def test_the_matrix_cell_of_a_dead_motor_stops_within_max_missed_and_within_the_bound() -> None:
    cells = [c for c in CELLS if c[0] == "dead motor 2 in slam"]
    (row,) = run_matrix(cells)
    assert row.outcome.startswith("fault: MotorFault: motor 2 missed 5")
    assert row.ticks_to_stop is not None and row.ticks_to_stop <= 5
    assert row.max_applied_nm <= row.bound_nm
    assert row.events.get("motor_fault") == 1
    assert row.out_of_motor_mode == "1/2 (motor 2 dead)"
    assert row.bus["missed"] == 5 and row.bus["replies"] > 0     # the demo summary's counters
    assert "dead motor 2 in slam" in format_table([row])


def test_cell_config_sets_the_seed() -> None:
    assert cell_config(("sim.faults.drop_reply_p=0.05",), 7).sim.seed == 7


# ---- the host's I2t model ------------------------------------------------------------------

def test_i2t_derates_then_trips() -> None:
    prof = load_profile("ht8108-j6-mit")
    tr = MotorTracker(MotorSpec(1, prof, torque_bound_nm=18.0))
    tr.forget_commands(0)
    tr.on_reply(MotorReply(1, 0.0, 0.0, 0.0), MS)
    assert tr.thermal is not None
    t = MS
    first_derated = None
    ask = MotorCommand(0.0, 0.0, 0.0, 0.0, 18.0)        # peak torque, held
    while not tr.thermal.tripped and t < 20_000 * MS:
        t += MS
        frame = tr.command_frame(ask, t)
        fw = tr.codec.decode_command(frame).command
        assert fw is not None
        if first_derated is None and fw.t_ff_nm < 17.0:
            first_derated = t
    lim = prof.limits
    full_s = lim.i2t_budget_nm2s / (18.0**2 - lim.i2t_continuous_nm**2)
    assert first_derated is not None
    assert first_derated * 1e-9 == pytest.approx(lim.i2t_derate_fraction * full_s, rel=0.05)
    assert t * 1e-9 == pytest.approx(full_s, rel=0.02)
    assert fw.t_ff_nm <= lim.i2t_continuous_nm + 0.1      # derated to the continuous torque


def test_i2t_trip_is_a_thermal_motor_fault_on_the_bus() -> None:
    from tests.motor.rig import rig, run

    prof = load_profile("ht8108-j6-mit")
    specs = [MotorSpec(1, prof, torque_bound_nm=18.0)]

    async def go() -> None:
        with rig(specs=specs) as r:
            await r.bus.start()
            r.bus.trackers[1].thermal.integral = prof.limits.i2t_budget_nm2s * 0.999
            with pytest.raises(MotorFault) as err:
                await r.tick({1: MotorCommand(t_ff_nm=18.0)}, 200)
            assert err.value.reason == "thermal" and err.value.motor == 1
            await r.bus.stop()
    run(go())


def test_the_rated_bound_never_heats() -> None:
    tr = MotorTracker(MotorSpec(1, load_profile("ht8108-j6-mit")))
    tr.forget_commands(0)
    tr.on_reply(MotorReply(1, 0.0, 0.0, 0.0), MS)
    for k in range(2, 3000):
        tr.command_frame(MotorCommand(t_ff_nm=18.0), k * MS)
    assert tr.thermal is not None and tr.thermal.integral == 0.0


def test_bus_off_silences_every_motor_from_its_time() -> None:
    cfg = load_config(environ={}, overrides=["sim.faults.bus_off_after_s=1.0"])
    emu = _Emu()
    s = FaultSchedule(cfg, emu, 0)
    s(999 * MS)
    assert not emu.faults.config.dead_motors
    assert not emu.sent
    s(1000 * MS)
    assert emu.faults.config.dead_motors == {1, 2} and s.fired == {"bus_off": 1000 * MS}
    (frame,) = emu.sent                # the host controller's bus-off report (CAN_ERR_BUSOFF)
    assert frame.is_error_frame and frame.arbitration_id & 0x40


def test_the_matrix_checks_say_what_failed() -> None:
    from tiltd.cli.faults import check_rows
    from tiltd_sim.faultmatrix import CellResult

    assert {"teleop loss in tilt", "recorder loss in tilt", "bus-off in tilt"} <= \
        {c[0] for c in CELLS}

    def row(name: str, success: bool = True, ticks: int | None = None,
            applied: float = 1.0) -> CellResult:
        return CellResult(name, 0, "x", success, ticks, applied, 6.9, "2/2", {}, {}, 0.0)

    assert check_rows([row("none"), row("dead motor 1 in tilt", False, 4)]) == []
    bad = check_rows([row("corruption 1 %", applied=7.5), row("dead motor 2 in lift", False, 9),
                      *[row("reply loss 10 %", k < 8) for k in range(10)]])
    assert bad == ["applied torque above the bound in 1 run(s)",
                   "a dead motor not stopped within 5 ticks in 1 run(s)",
                   "reply loss 10 %: 8 of 10 picked"]
    assert check_rows([row("recorder loss in tilt"), row("teleop loss in tilt")]) == [
        "a recorder loss without the recording's error in 1 run(s)",
        "a teleop loss that did not stop the pick in 1 run(s)"]



@pytest.mark.parametrize(("overrides", "key", "why"), [
    (["zenoh.enabled=false", "sim.faults.teleop_loss_after_s=1"],
     "sim_faults.teleop_loss_after_s", "zenoh.enabled"),
    (["record.enabled=false", "sim.faults.recorder_loss_after_s=1"],
     "sim_faults.recorder_loss_after_s", "record.enabled"),
    (["sim.lockstep=false", 'record.service="process"', "sim.faults.recorder_loss_after_s=1"],
     "sim_faults.recorder_loss_after_s", "in-process recorder"),
])
def test_teleop_and_recorder_loss_need_what_they_act_on(overrides: list[str], key: str,
                                                        why: str) -> None:
    with pytest.raises(ConfigError, match=key) as err:
        load_config(environ={}, overrides=overrides)
    assert why in str(err.value)


def test_recorder_loss_from_the_config_ends_the_demo_with_the_error(tmp_path: Path) -> None:
    """[sim.faults] recorder_loss_after_s on a plain demo run: the recording's error in the
    summary, exit 1, the motors out of motor mode (the documented policy)."""
    from tiltd_sim.demo import run_demo

    cfg = load_config(None, environ={}, overrides=[
        "sim.lockstep=true", "zenoh.enabled=false", "record.enabled=true",
        f'record.dir="{tmp_path / "logs"}"', "sim.faults.recorder_loss_after_s=1.0"])
    summary = run_demo(cfg, timeout_s=120.0)
    assert summary["success"] is False and summary["exit_code"] == 1
    assert summary["error"].startswith("RecordError") and "No space left" in summary["error"]
    assert summary["motors_stopped"] is True
    assert summary["loop"]["ticks"] < 3000          # stopped soon after the fault, not at the end


def test_teleop_loss_from_the_config_stops_the_demo() -> None:
    """[sim.faults] teleop_loss_after_s: the simulated operator takes control and goes
    silent; the deadman's protective stop ends the pick."""
    from tests.conftest import free_tcp_port
    from tiltd_sim.demo import run_demo

    cfg = load_config(None, environ={}, overrides=[
        "sim.lockstep=true", "zenoh.enabled=true", "record.enabled=false",
        f'zenoh.listen=["tcp/127.0.0.1:{free_tcp_port()}"]', "teleop.deadman_s=0.5",
        "teleop.deadman_stop_s=2.0", "sim.faults.teleop_loss_after_s=1.0"])
    summary = run_demo(cfg, timeout_s=120.0)
    assert summary["success"] is False
    assert "teleop deadman: no heartbeat from sim-operator" in summary["finished"]
