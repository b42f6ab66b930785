"""Benchmark of recording: cost on the tick, writer throughput, file size per minute at 1 kHz.

    python bench/bench_record.py [--seconds 5] [--minute-ticks 60000]

1. A 1 kHz wall-clock loop runs the toy controller and records its realistic per-tick set
   (tick with controller inputs/outputs, motor commands, motor states, 4 raw CAN frames,
   estimate; telemetry every 10 ticks; teleop and events now and then), twice in the same run:
   with a null recorder (baseline) and with the real Recorder. Printed: the time of the
   tick's record() calls (median, p99, max), and the wake-up lateness of the loop (what the
   writer thread's GIL use costs the tick), both against the baseline.
2. Writer throughput: a flood of the same messages into a large queue, time to drain.
3. File size of one minute of 1 kHz ticks (virtual time), zstd, default 64 KiB chunks.
4. Reading that minute: ``log info`` (summary and full scan), recover of a cut copy, and
   ``replay --check`` speed.
5. The daemon's tick sink: cost per call and the writer's conversion rate.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from tests.record.toy import ToyRun, simulate
from tiltd.app import build_daemon
from tiltd.config import RecordSection
from tiltd.record.writer import Recorder
from tiltd_sim.deploy import build_motors as sim_deploy


class TimedRecorder:
    """Wraps a recorder (or nothing) and times every record() call made within a tick."""

    def __init__(self, inner: Recorder | None) -> None:
        self.inner = inner
        self.tick_ns = 0

    def record(self, topic: str, t_ns: int, message: dict[str, Any]) -> None:
        t0 = time.perf_counter_ns()
        if self.inner is not None:
            self.inner.record(topic, t_ns, message)
        self.tick_ns += time.perf_counter_ns() - t0

    def snapshot_due(self, t_ns: int) -> bool:
        return self.inner.snapshot_due(t_ns) if self.inner is not None else t_ns == 0


def pct(values: list[float], q: float) -> float:
    ordered = sorted(values)
    return ordered[min(len(ordered) - 1, int(q * len(ordered)))]


def paced_loop(recorder: Recorder | None, seconds: float,
               spin_ns: int = 0) -> tuple[list[float], list[float]]:
    """Run at 1 kHz; return per-tick record() cost and wake lateness, in microseconds.

    A tick that wakes more than one period late resynchronises (as the daemon's overrun
    handling does), so one stall of the process counts once, not for every tick after it.
    ``spin_ns`` > 0: sleep until that long before the deadline, then busy-wait (the daemon's
    default ``control.wake = "spin"``, ``spin_us = 200``).
    """
    timed = TimedRecorder(recorder)
    run = ToyRun(timed)  # type: ignore[arg-type]
    cost_us: list[float] = []
    late_us: list[float] = []
    period = 1_000_000
    start = time.monotonic_ns()
    deadline = start
    n = int(seconds * 1000)
    for _ in range(n):
        deadline += period
        timed.tick_ns = 0
        run.tick(time.monotonic_ns() - start)
        cost_us.append(timed.tick_ns / 1e3)
        delay = deadline - spin_ns - time.monotonic_ns()
        if delay > 0:
            time.sleep(delay / 1e9)
        while spin_ns and time.monotonic_ns() < deadline:
            pass
        late_ns = max(0, time.monotonic_ns() - deadline)
        late_us.append(late_ns / 1e3)
        if late_ns > period:
            deadline = time.monotonic_ns()
    return cost_us, late_us


def summary(name: str, values: list[float]) -> str:
    return (f"{name:<34} median {statistics.median(values):8.1f}  p99 {pct(values, 0.99):8.1f}"
            f"  max {max(values):9.1f}  us")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=5.0, help="length of each paced run")
    parser.add_argument("--minute-ticks", type=int, default=60_000,
                        help="ticks for the file-size run (60000 = one minute at 1 kHz)")
    parser.add_argument("--pick", type=float, default=None, metavar="S",
                        help="instead: a simulated pick of S seconds (lockstep, the pick's "
                             "controller), then replay --check, --sim and report on its log")
    parser.add_argument("--switch-interval-us", type=float, default=None,
                        help="sys.setswitchinterval for the run (default: Python's 5000 us)")
    args = parser.parse_args()
    if args.switch_interval_us is not None:
        sys.setswitchinterval(args.switch_interval_us / 1e6)
    print(f"GIL switch interval {sys.getswitchinterval() * 1e6:.0f} us")
    if args.pick is not None:
        return bench_pick(args.pick)
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp)
        print(f"1. paced 1 kHz loop, {args.seconds:.0f} s each (in two alternating halves), "
              f"toy per-tick message set")
        # alternate baseline and recorder halves so load changes on the machine hit both
        base_cost, base_late, cost, late = [], [], [], []
        spin_base, spin_rec = [], []
        rec = Recorder(out / "paced.mcap")
        for _ in range(2):
            c, w = paced_loop(None, args.seconds / 2)
            base_cost += c
            base_late += w
            c, w = paced_loop(rec, args.seconds / 2)
            cost += c
            late += w
            spin_base += paced_loop(None, args.seconds / 2, spin_ns=200_000)[1]
            spin_rec += paced_loop(rec, args.seconds / 2, spin_ns=200_000)[1]
        stats = rec.close()
        print(summary("record() calls per tick, baseline", base_cost))
        print(summary("record() calls per tick, Recorder", cost))
        print(summary("wake lateness, baseline", base_late))
        print(summary("wake lateness, Recorder", late))
        print(summary("wake lateness, spin 200 us, baseline", spin_base))
        print(summary("wake lateness, spin 200 us, Recorder", spin_rec))
        added = statistics.median(cost) - statistics.median(base_cost)
        print(f"   added per tick (median): {added:.1f} us; p99 lateness ratio "
              f"{pct(late, 0.99) / max(pct(base_late, 0.99), 1e-9):.2f}x baseline (sleep), "
              f"{pct(spin_rec, 0.99) / max(pct(spin_base, 0.99), 1e-9):.2f}x (spin); "
              f"{stats.written} written, {stats.dropped} dropped")

        print("2. writer throughput (flood, queue 10^6)")
        rec = Recorder(out / "flood.mcap", RecordSection(queue_size=1_000_000))
        t0 = time.perf_counter()
        simulate(rec, 20_000)
        t_enqueue = time.perf_counter() - t0
        stats = rec.close()
        t_total = time.perf_counter() - t0
        print(f"   {stats.written} messages (20000 ticks) enqueued in {t_enqueue:.2f} s, "
              f"written and closed in {t_total:.2f} s: {stats.written / t_total:,.0f} msg/s, "
              f"{20_000 / t_total:,.0f} ticks/s ({20_000 / t_total / 1000:.1f}x real time "
              f"at 1 kHz); dropped {stats.dropped}")

        print(f"3. file size, {args.minute_ticks} ticks at 1 kHz (virtual time)")
        for compression in ("zstd", "lz4", "none"):
            path = out / f"minute-{compression}.mcap"
            rec = Recorder(path, RecordSection(queue_size=2_000_000, compression=compression),
                           metadata={"tiltd.controller": {
                               "factory": "toy"}})
            simulate(rec, args.minute_ticks)
            stats = rec.close()
            size_mb = path.stat().st_size / 1e6
            per_min = size_mb * 60_000 / args.minute_ticks
            print(f"   {compression:<5} {size_mb:8.2f} MB for {stats.written} messages: "
                  f"{per_min:.1f} MB/min, {per_min * 60 / 1000:.2f} GB/h")
        minute = out / "minute-zstd.mcap"
        print(f"4. reading the zstd file of section 3 ({minute.stat().st_size / 1e6:.1f} MB)")
        from tiltd.record.info import log_info
        from tiltd.record.recover import recover
        from tiltd.record.replay import check_log

        t0 = time.perf_counter()
        info = log_info(minute)
        t_info = time.perf_counter() - t0
        t0 = time.perf_counter()
        full = log_info(minute, full_scan=True)
        t_scan = time.perf_counter() - t0
        cut = out / "cut.mcap"
        cut.write_bytes(minute.read_bytes()[: minute.stat().st_size * 9 // 10])
        t0 = time.perf_counter()
        rec_result = recover(cut, out / "recovered.mcap")
        t_rec = time.perf_counter() - t0
        t0 = time.perf_counter()
        check = check_log(str(minute))
        t_check = time.perf_counter() - t0
        print(f"   log info (summary) {t_info * 1e3:.1f} ms; full scan {t_scan:.2f} s "
              f"({full.messages / t_scan:,.0f} msg/s); recover of a 90 % cut {t_rec:.2f} s "
              f"({rec_result.messages / t_rec:,.0f} msg/s, {info.messages} -> "
              f"{rec_result.messages} messages)")
        print(f"   replay --check {check.ticks_checked} ticks in {t_check:.2f} s "
              f"({check.ticks_checked / t_check:,.0f} ticks/s, "
              f"{check.ticks_checked / t_check / 1000:.1f}x real time), ok={check.ok}")

        print("5. the daemon's tick sink (tiltd.record.service.RecordingSink.on_tick)")
        on_tick_us, ticks_per_s = bench_daemon_sink(out / "sink.mcap", 20_000)
        print(summary("on_tick() per tick", on_tick_us))
        print(f"   writer converts and writes {ticks_per_s:,.0f} ticks/s "
              f"({ticks_per_s / 1000:.1f}x real time at 1 kHz)")
    return 0


def bench_pick(duration_s: float) -> int:
    """A simulated pick recorded by ``tiltd run``'s plug-ins, then every reader on its log."""
    import asyncio

    from tiltd.config import load_config
    from tiltd.record.info import log_info
    from tiltd.record.replay import check_log
    from tiltd.record.report import format_table, results_table, summarise_run
    from tiltd.runtime import daemon as dm
    from tiltd_sim.simreplay import replay_in_sim

    with tempfile.TemporaryDirectory() as tmp:
        cfg = load_config(None, environ={}, overrides=[
            "sim.lockstep=true", "zenoh.enabled=false", f'record.dir="{tmp}"'])
        dm.ATTACH_MODULES = ("tiltd.control.pick", "tiltd.record.service")
        d = build_daemon(cfg, install_signals=False, deploy=sim_deploy)

        async def pick(daemon: Any) -> None:
            while daemon.loop is None or daemon.loop.stats.ticks < 10:
                await asyncio.sleep(0)
            daemon.loop.submit_command("pick")

        d.extras.tasks.append(pick)
        t0 = time.perf_counter()
        code = asyncio.run(d.run(duration_s))
        print(f"pick run: exit {code} ({d.error}), {time.perf_counter() - t0:.1f} s wall")
        (path,) = Path(tmp).glob("*.mcap")
        info = log_info(path)
        print(f"log: {info.messages} messages, {info.dropped} dropped, "
              f"{info.size_bytes / 1e6:.2f} MB, complete={info.complete}")
        t0 = time.perf_counter()
        check = check_log(str(path))
        print(f"replay --check: {check.ticks_checked} ticks, {check.state_checks} state checks, "
              f"ok={check.ok}, first divergence {check.first}, "
              f"{time.perf_counter() - t0:.2f} s")
        t0 = time.perf_counter()
        cmp = replay_in_sim(path)
        print(f"replay --sim: phases {' > '.join(cmp.phases_logged)} / "
              f"{' > '.join(cmp.phases_sim)}, max |dq| {cmp.max_dq_rad}, "
              f"max |dtau| {cmp.max_dtau_nm}, {time.perf_counter() - t0:.2f} s")
        print(format_table(results_table([summarise_run(path)])))
    return 0


def bench_daemon_sink(path: Path, n: int) -> tuple[list[float], float]:
    """Per-call cost of the daemon's tick sink, and the writer's conversion rate."""
    from tiltd.motor.codec.types import MotorCommand
    from tiltd.motor.state import MotorState
    from tiltd.record.service import RecordingSink
    from tiltd.runtime.controller import HoldInputs, HoldOutputs
    from tiltd.runtime.scheduler import TickRecord

    rec = Recorder(path, RecordSection(queue_size=1_000_000))
    sink = RecordingSink(rec)
    cmd = {1: MotorCommand(0.1, 0.0, 100.0, 2.4, 0.0), 2: MotorCommand(0.2, 0.0, 100.0, 2.4, 0.0)}
    costs: list[float] = []
    t0 = time.perf_counter()
    for k in range(n):
        t_ns = k * 1_000_000
        motors = {i: MotorState(i, 0.1 * i, 0.0, 0.5, 30.0, 0, t_ns + 400_000, 0) for i in (1, 2)}
        record = TickRecord(k, t_ns, t_ns + 20_000, motors, cmd, cmd,
                            HoldInputs(t_ns, motors, None), HoldOutputs(cmd), "running")
        a = time.perf_counter_ns()
        sink.on_tick(record)
        costs.append((time.perf_counter_ns() - a) / 1e3)
    rec.close()
    return costs, n / (time.perf_counter() - t0)


if __name__ == "__main__":
    sys.exit(main())
