"""The host's torque bound and plausible replies: unit checks, a hypothesis property on random
reply bytes, and the emulated motors' applied torque (the simulator's truth) under corruption."""

from __future__ import annotations

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from tests.motor.rig import rig, run
from tiltd.errors import CodecError
from tiltd.motor.codec import Frame, MotorCommand, MotorReply
from tiltd.motor.mit import bound_command, mit_torque
from tiltd.motor.profiles import list_profiles, load_profile
from tiltd.motor.state import MotorSpec, MotorTracker
from tiltd_sim.faults import FaultConfig

MIT = load_profile("ht8108-j6-mit")
BOUND = MIT.mechanics.rated_torque_nm
MS = 1_000_000


def _tracker(profile: str = "ht8108-j6-mit", **kw: float) -> MotorTracker:
    return MotorTracker(MotorSpec(1, load_profile(profile), **kw))  # type: ignore[arg-type]


def _fed(tr: MotorTracker, p: float = 0.0, v: float = 0.0, t_ns: int = 10 * MS) -> None:
    tr.forget_commands(t_ns - MS // 2)
    assert tr.check_reply(MotorReply(1, p, v, 0.0), t_ns) is None
    tr.on_reply(MotorReply(1, p, v, 0.0), t_ns)


def _fw_torque(tr: MotorTracker, frame: Frame) -> float:
    """The law as the firmware decodes the frame, at the trusted state extrapolated to the
    period the command acts in."""
    fw = tr.codec.decode_command(frame).command
    assert fw is not None
    return mit_torque(fw, tr._q_c, tr._dq_motor)


@settings(max_examples=300, deadline=None)
@given(q=st.floats(-50, 50), dq=st.floats(-40, 40), p=st.floats(-1e3, 1e3),
       v=st.floats(-1e3, 1e3), kp=st.floats(-10, 1e4), kd=st.floats(-1, 100),
       t=st.floats(-100, 100))
def test_bound_command_keeps_the_law_within_the_bound(q: float, dq: float, p: float, v: float,
                                                      kp: float, kd: float, t: float) -> None:
    out = bound_command(MotorCommand(p, v, kp, kd, t), q, dq, BOUND, kp_max=500.0, kd_max=5.0,
                        v_max=30.0)
    assert abs(mit_torque(out, q, dq)) <= BOUND * (1 + 1e-9) + 1e-9
    assert 0.0 <= out.kp <= 500.0 and 0.0 <= out.kd <= 5.0 and abs(out.v_rad_s) <= 30.0


def test_bound_command_leaves_a_command_within_the_bound_alone() -> None:
    cmd = MotorCommand(0.01, 0.0, 100.0, 2.4, 0.5)
    assert bound_command(cmd, 0.0, 0.0, BOUND, kp_max=500, kd_max=5, v_max=30) is cmd


def test_implausible_replies_by_reason() -> None:
    tr = _tracker()
    _fed(tr)
    t = 11 * MS
    assert tr.check_reply(MotorReply(1, 0.0, 40.0, 0.0), t) == "speed"
    assert tr.check_reply(MotorReply(1, 1.0, 0.0, 0.0), t) == "position_step"
    assert tr.check_reply(MotorReply(1, 0.0, -11.26, 0.0), t) == "velocity_step"
    assert tr.check_reply(MotorReply(1, 0.0, 0.0, 0.0), t) is None
    tr.command_frame(MotorCommand(0.0, 0.0, 100.0, 2.4, 0.0), t)      # holds at q: ~0 N m
    assert tr.check_reply(MotorReply(1, 0.0, 0.0, 6.0), t + MS // 2) == "torque_vs_command"
    assert tr.check_reply(MotorReply(1, 0.0, 0.0, 0.3), t + MS // 2) is None


def test_the_t8_profile_refuses_a_torque_past_its_peak() -> None:
    tr = _tracker("ht8108-j6-mit-t8")
    assert tr.check_reply(MotorReply(1, 0.0, 0.0, 30.0), MS) == "torque"


def test_bound_is_the_rated_torque_and_configurable() -> None:
    assert _tracker().bound_nm == BOUND
    assert _tracker(torque_bound_nm=3.0).bound_nm == 3.0
    with pytest.raises(Exception, match="torque_bound_nm"):
        _tracker(torque_bound_nm=100.0)
    with pytest.raises(Exception, match="zero_offset_rad"):
        MotorSpec(1, MIT, zero_offset_rad=math.nan)


@pytest.mark.parametrize("cmd", [
    MotorCommand(50.0, 0.0, 500.0, 0.0, 0.0),          # a far position reference, stiff
    MotorCommand(0.0, 40.0, 0.0, 5.0, 0.0),            # a velocity reference past the window
    MotorCommand(0.0, 0.0, 0.0, 0.0, -17.0),           # feed-forward past the bound
    MotorCommand(-3.0, -20.0, 300.0, 5.0, 6.0),
])
def test_every_command_leaves_within_the_bound(cmd: MotorCommand) -> None:
    tr = _tracker()
    _fed(tr, 0.3, 1.0)
    frame = tr.command_frame(cmd, 11 * MS)
    assert abs(_fw_torque(tr, frame)) <= BOUND + 1e-9
    assert tr.bounded == 1


def test_before_any_reply_only_feed_forward_within_the_bound() -> None:
    tr = _tracker()
    fw = tr.codec.decode_command(tr.command_frame(MotorCommand(5.0, 1.0, 100.0, 2.0, -12.0)))
    assert fw.command is not None
    assert fw.command.kp == 0.0 and fw.command.kd == 0.0
    assert abs(fw.command.t_ff_nm) <= BOUND


def test_a_non_finite_command_is_refused() -> None:
    tr = _tracker()
    _fed(tr)
    with pytest.raises(CodecError):
        tr.command_frame(MotorCommand(math.nan, 0.0, 100.0, 2.4, 0.0), 11 * MS)


def test_torque_only_firmware_is_bounded_on_the_host() -> None:
    tr = _tracker("ht8108-j6-nc")
    _fed(tr)
    frame = tr.command_frame(MotorCommand(2.0, 0.0, 100.0, 2.4, 0.0), 11 * MS)
    tau = tr.codec.decode_command(frame).command
    assert tau is not None and abs(tau.t_ff_nm) <= BOUND + 1e-6


@pytest.mark.parametrize("name", list_profiles())
@settings(max_examples=200, deadline=None)
@given(data=st.data())
def test_random_reply_bytes_never_yield_a_command_above_the_bound(name: str,
                                                                  data: st.DataObject) -> None:
    """Whatever bytes arrive as replies, every command frame the host then builds asks,
    as the firmware decodes it, for no more than the bound from the state the host trusts."""
    prof = load_profile(name)
    tr = MotorTracker(MotorSpec(1, prof))
    rid = prof.ids.reply_id(1)
    n = prof.reply.length
    t = MS
    for _ in range(data.draw(st.integers(1, 6))):
        raw = data.draw(st.binary(min_size=n, max_size=n))
        t += data.draw(st.integers(0, 5 * MS))
        try:
            reply = tr.codec.decode_reply(Frame(rid, raw))
        except CodecError:
            continue
        if tr.check_reply(reply, t) is None:
            tr.on_reply(reply, t)
        else:
            tr.on_miss()
        f = st.floats(-1e4, 1e4, allow_nan=False)
        cmd = MotorCommand(data.draw(f), data.draw(f), data.draw(st.floats(0, 1e4)),
                           data.draw(st.floats(0, 50)), data.draw(f))
        frame = tr.command_frame(cmd, t)
        fw = tr.codec.decode_command(frame).command
        assert fw is not None
        if tr.state is None or tr.torque_only:
            tau = fw.t_ff_nm if tr.torque_only or (fw.kp == 0 and fw.kd == 0) else math.inf
        else:
            tau = mit_torque(fw, tr._q_c, tr._dq_motor)
        assert abs(tau) <= tr.bound_nm + 1e-6


def _truth_max(r, ticks: int, commands: dict[int, MotorCommand]) -> float:  # type: ignore[no-untyped-def]
    """Run ticks, return the largest torque the emulated firmware applied (any motor)."""
    peak = [0.0]
    step = r.sim.step

    def watched() -> None:
        step()
        peak[0] = max(peak[0], *(abs(m.tau_nm) for m in r.sim.motors.values()))

    r.sim.step = watched  # type: ignore[method-assign]
    async def go() -> None:
        await r.bus.start()
        for _ in range(ticks):
            await r.tick(commands)
        await r.bus.stop()
    run(go(), 60.0)
    return peak[0]


@pytest.mark.parametrize("p", [0.01, 0.05])
def test_corrupted_replies_never_drive_the_motors_past_the_bound(p: float) -> None:
    """Truth: a stiff position step (asks 100 N m) under corrupted replies; the torque the
    emulated motors applied stays within the bound, the corrupted replies are counted."""
    cmds = {1: MotorCommand(1.0, 0.0, 100.0, 2.4), 2: MotorCommand(-1.0, 0.0, 100.0, 2.4)}
    with rig(faults=FaultConfig(corrupt_reply_p=p), seed=11, max_missed=50,
             start_attempts=10) as r:
        peak = _truth_max(r, 1500, cmds)
        c = r.bus.counters()
        assert c["implausible"] + c["malformed"] > 0
        assert r.sim.faults.counts["replies_corrupted"] > 0
    assert peak <= BOUND + 1e-9


class _LyingVelocity:
    """A firmware codec whose replies say 25 rad/s (within the speed window) while the motor
    holds still: implausible against the trusted history (velocity_step)."""

    def __init__(self, inner) -> None:  # type: ignore[no-untyped-def]
        self._inner = inner

    def __getattr__(self, name: str):  # type: ignore[no-untyped-def]
        return getattr(self._inner, name)

    def encode_reply(self, motor_id: int, reply: MotorReply, opcode: int = 0) -> Frame:
        from dataclasses import replace

        return self._inner.encode_reply(motor_id, replace(reply, v_rad_s=25.0), opcode)


def test_implausible_replies_are_taken_as_missed_and_fault_the_motor() -> None:
    """Replies that decode but cannot be true are counted per reason, not folded into the
    state, and count as missed: max_missed of them in a row fault the motor."""
    from tiltd.errors import MotorFault

    hold = {1: MotorCommand(0.0, 0.0, 100.0, 2.4), 2: MotorCommand(0.0, 0.0, 100.0, 2.4)}

    async def go() -> None:
        with rig(max_missed=5) as r:
            await r.bus.start()
            await r.tick(hold, 20)
            before = r.bus.trackers[2].state
            assert before is not None and abs(before.dq_rad_s) < 1.0
            fw = r.sim.motor(2)
            fw.codec = _LyingVelocity(fw.codec)  # type: ignore[assignment]
            n = 0
            with pytest.raises(MotorFault) as err:
                while n < 20:
                    n += 1
                    await r.tick(hold)
            assert err.value.motor == 2 and err.value.reason == "missed" and n == 5
            t = r.bus.trackers[2]
            assert t.implausible == 5 and t.implausible_by["velocity_step"] == 5
            assert t.state is not None and t.state.dq_rad_s == before.dq_rad_s   # not used
            await r.bus.stop()
    run(go(), 60.0)
