"""The control loop on virtual time (deterministic) and briefly on wall time per wake mode."""

from __future__ import annotations

import asyncio
import json
from itertools import pairwise

import pytest

from tests.runtime.fakes import FakeMotors
from tiltd.motor.clock import VirtualClock, WallClock
from tiltd.motor.codec.types import MotorCommand
from tiltd.runtime.controller import HoldController
from tiltd.runtime.scheduler import PROTECTIVE_STOP, ControlLoop, TickRecord
from tiltd.runtime.wake import make_waker

PERIOD_NS = 1_000_000


def make_loop(clock, motors: FakeMotors, **kw) -> ControlLoop:
    args = {"clock": clock, "exchange": motors.exchange,
            "controller": HoldController(20.0, 0.5), "motor_ids": (1, 2), "rate_hz": 1000,
            "reply_timeout_ns": 700_000, "max_consecutive_overruns": 10, "stop_ramp_s": 0.05}
    args.update(kw)
    return ControlLoop(**args)


def run(loop: ControlLoop, duration_s: float | None, timeout_s: float = 20.0) -> None:
    asyncio.run(asyncio.wait_for(loop.run(duration_s), timeout_s))


def test_lockstep_run_is_exact_and_holds_position() -> None:
    clock = VirtualClock()
    motors = FakeMotors(clock, {1: 0.3, 2: -1.2})
    loop = make_loop(clock, motors)
    records: list[TickRecord] = []
    loop.add_sink(records.append)
    run(loop, 0.5)
    # Ticks at 1..550 ms: the ramp from 500 ms, whose last tick sends the zero command; one
    # exchange of zero commands before the first tick.
    assert loop.stats.ticks == 550
    assert len(motors.sent) == 551
    assert loop.stats.lateness.max_ns == 0
    assert loop.stats.overruns == 0 and loop.stats.skipped_ticks == 0
    assert [r.deadline_ns for r in records[:3]] == [PERIOD_NS, 2 * PERIOD_NS, 3 * PERIOD_NS]
    # First exchange sends zero-torque commands (no state yet), then the hold at q0.
    assert motors.sent[0] == {1: MotorCommand(), 2: MotorCommand()}
    assert motors.sent[1][1].p_rad == pytest.approx(0.3) and motors.sent[1][1].kp == 20.0
    assert motors.q[1] == pytest.approx(0.3, abs=1e-6)
    assert loop.steady.is_set()
    assert loop.mode == "stopped"


def test_lockstep_runs_are_deterministic() -> None:
    def once() -> list[dict[int, MotorCommand]]:
        clock = VirtualClock()
        motors = FakeMotors(clock, {1: 0.1, 2: 0.2})
        run(make_loop(clock, motors), 0.1)
        return motors.sent

    assert once() == once()


def test_controlled_stop_ramps_to_zero_then_sends_zero() -> None:
    clock = VirtualClock()
    motors = FakeMotors(clock, {1: 0.0, 2: 0.0})
    loop = make_loop(clock, motors, stop_ramp_s=0.02)

    def stopper(record: TickRecord) -> None:
        if record.tick == 100:
            loop.request_stop("test")

    loop.add_sink(stopper)
    run(loop, None)
    ramp = [cmds[1] for cmds in motors.sent[102:]]
    kps = [c.kp for c in ramp]
    assert kps[0] < 20.0
    assert all(a >= b for a, b in pairwise(kps))
    assert motors.sent[-1] == {1: MotorCommand(), 2: MotorCommand()}
    assert 0.0 < motors.sent[-2][1].kp < 2.0          # the ramp's last step, then the zero
    assert len(ramp) <= 20 + 3                           # bounded: the ramp plus the zero
    assert [e.kind for e in loop.events] == ["stopping", "stopped"]


def test_overruns_are_counted_and_latch_a_protective_stop() -> None:
    clock = VirtualClock()
    motors = FakeMotors(clock, {1: 0.5, 2: 0.5})
    # Exchanges 50..69 take 1.2 periods: 20 consecutive overruns, threshold 10.
    motors.slow = {i: 1_200_000 for i in range(50, 70)}
    loop = make_loop(clock, motors, max_consecutive_overruns=10)
    modes: list[str] = []
    loop.add_sink(lambda r: modes.append(r.mode))
    run(loop, 0.3)
    assert loop.stats.overruns == 20
    # in a row: the 20 overruns plus the slots their drift dropped (missed periods in a row)
    assert loop.stats.skipped_ticks > 0
    assert loop.stats.max_consecutive_overruns == 20 + loop.stats.skipped_ticks
    assert loop.protective
    assert PROTECTIVE_STOP in modes
    # the tick after the 10th overrun: with the 2 slots their drift dropped, 12 missed in a row
    # (exchange 0 is the one before the first tick: exchange 50 is tick 49's)
    assert modes.index(PROTECTIVE_STOP) == 49 + 10
    assert [e.detail for e in loop.events if e.kind == "protective_stop"] == [
        "12 missed periods in a row (overruns and the slots a stall dropped)"]
    assert loop.clear_protective_stop() and not loop.protective


def test_a_long_stall_skips_slots_instead_of_bursting() -> None:
    clock = VirtualClock()
    motors = FakeMotors(clock, {1: 0.0, 2: 0.0})
    motors.slow = {20: 5_500_000}        # one exchange stalls 5.5 periods
    loop = make_loop(clock, motors)
    records: list[TickRecord] = []
    loop.add_sink(records.append)
    run(loop, 0.05)
    assert loop.stats.overruns == 1
    assert loop.stats.skipped_ticks == 4     # slots at 22..25 ms; the 26 ms slot runs late
    gaps = [b.wake_ns - a.wake_ns for a, b in pairwise(records)]
    assert min(gaps) >= 500_000          # never two ticks back to back
    late = [r for r in records if r.wake_ns > r.deadline_ns]
    assert len(late) == 1                # only the tick right after the stall is late
    assert not loop.protective


def test_one_stall_longer_than_the_limit_latches_the_protective_stop() -> None:
    # One exchange stalls 30 periods: one overrun, but 30 missed periods in a row (the robot's
    # limit is 10): the loop must not resume the pick as if nothing had happened.
    clock = VirtualClock()
    motors = FakeMotors(clock, {1: 0.0, 2: 0.0})
    motors.slow = {20: 30_000_000}
    loop = make_loop(clock, motors, max_consecutive_overruns=10)
    run(loop, 0.1)
    assert loop.stats.overruns == 1 and loop.stats.skipped_ticks == 29
    assert loop.stats.max_consecutive_overruns == 30
    assert loop.protective
    # below the limit (a 5.5-period stall, test above) it does not latch


def test_commands_decided_before_a_gap_longer_than_the_watchdog_are_not_sent() -> None:
    # The firmware goes limp 25 ms without a command; the exchange after a 30 ms gap would
    # send what was decided on the replies from before it, at where the motors were then.
    # It and the next send zero commands instead; then the controller's step on replies to
    # a command sent after the gap.
    clock = VirtualClock()
    motors = FakeMotors(clock, {1: 0.3, 2: -0.2})
    motors.slow = {20: 30_000_000}
    loop = make_loop(clock, motors, max_consecutive_overruns=1000,
                     stale_command_ns=25_000_000)
    records: list[TickRecord] = []
    loop.add_sink(records.append)
    run(loop, 0.1)
    zero = {1: MotorCommand(), 2: MotorCommand()}
    # exchange 0 is the one before the first tick: exchange k is tick k - 1's
    assert motors.sent[21] == motors.sent[22] == zero
    assert records[20].sent == records[21].sent == zero
    assert records[20].commands[1].kp == 20.0               # decided, replaced by zero
    assert motors.sent[23] == records[22].commands == records[22].sent  # on fresh replies
    assert motors.sent[23][1].kp == 20.0
    assert all(m[1].kp == 20.0 for m in motors.sent[1:21] + motors.sent[23:40])
    assert loop.stats.stale_exchanges == 1
    stale = [e for e in loop.events if e.kind == "stale_commands"]
    assert len(stale) == 1 and stale[0].detail.startswith("30.0 ms since the last exchange: zero commands for 2")
    # a gap shorter than the watchdog sends what was decided, as always
    clock = VirtualClock()
    motors = FakeMotors(clock, {1: 0.3, 2: -0.2})
    motors.slow = {20: 20_000_000}
    loop = make_loop(clock, motors, max_consecutive_overruns=1000,
                     stale_command_ns=25_000_000)
    run(loop, 0.1)
    assert motors.sent[21][1].kp == 20.0 and loop.stats.stale_exchanges == 0


def test_operator_commands_reach_the_controller_once() -> None:
    clock = VirtualClock()
    motors = FakeMotors(clock, {1: 0.0, 2: 0.0})
    loop = make_loop(clock, motors)
    seen: list[object] = []

    def sink(record: TickRecord) -> None:
        seen.append(record.inputs.command)
        if record.tick == 5:
            loop.submit_command("jog")

    loop.add_sink(sink)
    run(loop, 0.02)
    assert seen[6] == "jog" and seen.count("jog") == 1


def test_a_command_source_hands_its_command_to_the_same_ticks_step() -> None:
    clock = VirtualClock()
    motors = FakeMotors(clock, {1: 0.0, 2: 0.0})
    polled: list[int] = []
    seen: list[object] = []

    def source() -> None:
        polled.append(len(seen))              # the tick being made
        if len(seen) == 5:
            loop.submit_command("jog")

    loop = make_loop(clock, motors, sources=(source,))
    loop.add_sink(lambda record: seen.append(record.inputs.command))
    run(loop, 0.02)
    assert polled[:8] == list(range(8))      # once a tick, before its step
    assert seen[5] == "jog" and seen.count("jog") == 1


def test_sink_errors_end_the_run() -> None:
    clock = VirtualClock()
    loop = make_loop(clock, FakeMotors(clock, {1: 0.0, 2: 0.0}))

    def bad(record: TickRecord) -> None:
        if record.tick == 3:
            raise RuntimeError("sink broke")

    loop.add_sink(bad)
    with pytest.raises(RuntimeError, match="sink broke"):
        run(loop, 1.0)
    assert loop.mode == "stopped"


@pytest.mark.parametrize("wake", ["sleep", "spin", "timerfd", "thread", "busy"])
def test_wall_clock_loop_runs_with_each_wake_mode(wake: str) -> None:
    clock = WallClock()
    waker = make_waker(wake, 100)
    loop = make_loop(clock, FakeMotors(clock, {1: 0.0, 2: 0.0}), waker=waker,
                     stop_ramp_s=0.01)
    try:
        run(loop, 0.1)
    finally:
        waker.close()
    stats = loop.stats.to_dict()
    json.dumps(stats)
    # 100 ticks of duration, then the 10 ms ramp on the wall clock: a late tick where the stop
    # is requested shifts the ramp's last tick (112 seen under load); a loop that ignored the
    # duration or the ramp would run on to the test's timeout
    assert 0 < stats["ticks"] <= 115
    assert stats["lateness_us"]["p50"] >= 0
    assert stats["lateness_us"]["max"] >= stats["lateness_us"]["p99"]
    for key in ("ticks", "rate_hz", "late_over_1ms", "overruns", "cpu_percent"):
        assert key in stats
    assert set(stats["compute_us"]) >= {"p50", "p99"}
    assert set(stats["lateness_us"]) >= {"p50", "p99", "p999", "max"}


def test_histogram_percentiles_and_counts() -> None:
    from tiltd.runtime.stats import Histogram

    h = Histogram()
    assert h.percentile_us(99) == 0.0
    for us in range(1, 1001):                 # 1..1000 us, one each
        h.add(us * 1000)
    h.add(5_000_000)                           # one 5 ms outlier
    assert h.percentile_us(50) == 502.0        # 501 us lies in [501, 502): the upper edge
    assert h.percentile_us(99) == 992.0
    assert h.percentile_us(100) == 5000.0      # capped at the exact max
    assert h.count_over_us(1000) == 1
    assert h.count_over_us(999) == 2
    assert h.summary()["max"] == 5000.0
    big = Histogram.bin_of(10**9)              # 1000 s: the last bin, no overflow
    assert big == len(h.counts) - 1


def test_a_command_read_at_a_wake_is_sent_in_that_ticks_exchange() -> None:
    """A tick steps on the previous exchange's replies and sends at once: the command a
    source hands over at tick 5 is in the frames of tick 5's exchange (exchange 6: exchange 0
    is the one before the first tick), and tick 5's step saw the replies of tick 4's."""
    from types import SimpleNamespace

    class Echo:
        def make_inputs(self, t_ns, motors, command):
            return SimpleNamespace(t_ns=t_ns, motors=motors, command=command)

        def initial_state(self, inputs):
            return 0

        def step(self, state, inputs):
            kp = 7.0 if inputs.command == "jog" else 0.0
            cmds = {1: MotorCommand(kp=kp), 2: MotorCommand()}
            return state + 1, SimpleNamespace(commands=cmds, phase="idle")

    clock = VirtualClock()
    motors = FakeMotors(clock, {1: 0.0, 2: 0.0})
    records: list[TickRecord] = []

    def source() -> None:
        if len(records) == 5:
            loop.submit_command("jog")

    loop = make_loop(clock, motors, controller=Echo(), sources=(source,))
    loop.add_sink(records.append)
    run(loop, 0.02)
    assert [i for i, sent in enumerate(motors.sent) if sent[1].kp == 7.0] == [6]
    assert records[5].sent[1].kp == 7.0 and records[5].inputs.command == "jog"
    assert records[5].inputs.motors is records[4].motors
