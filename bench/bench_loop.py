"""Benchmark the daemon's 1 kHz loop against the machine's floor (cyclictest) on the simulator.

First runs ``cyclictest -m -p PRIO -i 1000`` (rt-tests: a C thread waking every 1 ms under
SCHED_FIFO, the best this machine does right now) for ``--duration`` seconds, then ``tiltd
run`` as a subprocess once per wake mode, one after the other (never at the same time), each
for ``--duration`` seconds on the wall clock against the emulated motors (palm plant,
recorder and teleop on, the robot's real-time settings as the paced ``tiltd demo`` applies
them: SCHED_FIFO and a 100 us switch interval, ``--ordinary-policy`` for the config's;
defaults otherwise), and prints from each run's ``--stats-json``: tick lateness median / p99 / p99.9 / max,
ticks later than 1 ms, overruns, compute per tick (controller + sinks) median / p99, the
batched exchange (including the emulated firmware when inline; the round trip to the simulator
process with ``sim.responder = "process"``) median / p99, and the process's CPU (``tree``: with
the simulator process's).
The first mode is the one measured; its ratios to cyclictest's figures of the same run are
printed, and the targets of issue 14 (p99 <= 2 x cyclictest's or <= 100 us, ticks > 1 ms <=
cyclictest's + 2). ``--cyclictest-after`` runs cyclictest once more after the daemon (the
machine's floor can move within minutes on a shared VM). Without cyclictest installed the
bench says so and stops (``--no-cyclictest`` runs the daemon alone).

    python bench/bench_loop.py                       # 60 s cyclictest, 60 s the default daemon
    python bench/bench_loop.py --duration 15 --set realtime.sched_fifo=true
    python bench/bench_loop.py --duration 10 --modes timerfd:150,timerfd:50,spin:200,thread:150,busy:0,sleep:0
    python bench/bench_loop.py --set realtime.sched_fifo=true --set realtime.switch_interval_us=100
    python bench/bench_loop.py --set 'sim.responder="process"'   # the simulator in its own process
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import shutil
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

# The robot's real-time settings (systemd/tiltd.toml), as the paced `tiltd demo` applies them
# (tiltd_sim.demo.demo_config): the loop under SCHED_FIFO (priority 80, realtime.priority's
# default) with a 100 us GIL switch interval. --ordinary-policy runs the config's own.
ROBOT_REALTIME = ("realtime.sched_fifo=true", "realtime.switch_interval_us=100")


TARGETS = {"p99": 50.0, "p999": 250.0}


def _cpu_jiffies() -> tuple[int, int, int]:
    """(busy, steal, total) jiffies of the whole machine from /proc/stat."""
    with open("/proc/stat") as fh:
        parts = [int(x) for x in fh.readline().split()[1:]]
    user, nice, system, _idle, _iowait, irq, softirq, steal = (parts + [0] * 8)[:8]
    total = sum(parts[:8])
    return user + nice + system + irq + softirq, steal, total


def _children_cpu_s() -> float:
    """CPU seconds of this script's waited-for children and theirs (the daemon and the
    simulator process it reaps)."""
    ru = resource.getrusage(resource.RUSAGE_CHILDREN)
    return ru.ru_utime + ru.ru_stime


def run_mode(mode: str, spin_us: int, duration_s: float, sets: list[str]) -> dict[str, Any]:
    busy0, steal0, total0 = _cpu_jiffies()
    tree0, wall0 = _children_cpu_s(), time.monotonic()
    with tempfile.TemporaryDirectory() as tmp:
        stats = Path(tmp) / "stats.json"
        cmd = [sys.executable, "-m", "tiltd", "run", "--duration", str(duration_s),
               "--stats-json", str(stats), "--set", "control.stop_ramp_s=0.05"]
        if mode != "default":
            cmd += ["--wake", mode, "--spin-us", str(spin_us)]
        # zenoh (when teleop is attached) on a free loopback port: runs never clash.
        with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as probe:
            probe.bind(("127.0.0.1", 0))
            port = probe.getsockname()[1]
        cmd += ["--set", f'zenoh.listen=["tcp/127.0.0.1:{port}"]']
        for s in sets:
            cmd += ["--set", s]
        out = subprocess.run(cmd, cwd=tmp, capture_output=True, text=True, check=False,
                             timeout=duration_s + 120)
        if out.returncode != 0:
            raise SystemExit(f"{mode}: tiltd run failed ({out.returncode}):\n{out.stderr[-3000:]}")
        result: dict[str, Any] = json.loads(stats.read_text())
    busy1, steal1, total1 = _cpu_jiffies()
    # daemon + simulator process (sim.responder = "process"), start-up included
    result["tree_cpu_percent"] = round(
        100 * (_children_cpu_s() - tree0) / max(time.monotonic() - wall0, 1e-9), 1)
    ncpu = os.cpu_count() or 1
    span = max(total1 - total0, 1)
    # Machine load during the run, in cores: everything busy minus this daemon's own share.
    result["machine"] = {
        "busy_cores": round((busy1 - busy0) / span * ncpu, 2),
        "others_cores": round((busy1 - busy0) / span * ncpu - result["cpu_percent"] / 100, 2),
        "steal_percent": round(100 * (steal1 - steal0) / span, 2),
        "loadavg_1m": os.getloadavg()[0],
    }
    return result


def run_cyclictest(duration_s: float, priority: int) -> dict[str, Any]:
    """cyclictest for ``duration_s``: one SCHED_FIFO thread, 1 ms interval, memory locked; its
    latency histogram (1 us bins to 2 ms, then overflows) summarized like the daemon's."""
    cmd = ["cyclictest", "-m", "-p", str(priority), "-i", "1000", "-D", f"{duration_s:g}",
           "-q", "-h", "2000"]
    busy0, steal0, total0 = _cpu_jiffies()
    out = subprocess.run(cmd, capture_output=True, text=True, check=False,
                         timeout=duration_s + 30)
    if out.returncode != 0:
        raise SystemExit(f"cyclictest failed ({out.returncode}): {out.stderr[-2000:]}")
    busy1, steal1, total1 = _cpu_jiffies()
    counts: dict[int, int] = {}
    overflows, max_us = 0, 0
    for line in out.stdout.splitlines():
        if line.startswith("# Histogram Overflows:"):
            overflows = int(line.split(":")[1].split()[0])
        elif line.startswith("# Max Latencies:"):
            max_us = int(line.split(":")[1].split()[0])
        elif line[:1].isdigit():
            us, n = line.split()[:2]
            counts[int(us)] = int(n)
    total = sum(counts.values()) + overflows

    def pct(q: float) -> float:
        rank, acc = max(1, -(-total * q // 100)), 0
        for us in sorted(counts):
            acc += counts[us]
            if acc >= rank:
                return float(us)
        return float(max_us)          # in the overflow (> 2 ms): the max bounds it

    ncpu = os.cpu_count() or 1
    span = max(total1 - total0, 1)
    return {"command": " ".join(cmd), "ticks": total,
            "lateness_us": {"p50": pct(50), "p99": pct(99), "p999": pct(99.9),
                            "max": float(max_us)},
            "late_over_1ms": sum(n for us, n in counts.items() if us > 1000) + overflows,
            "machine": {"busy_cores": round((busy1 - busy0) / span * ncpu, 2),
                        "steal_percent": round(100 * (steal1 - steal0) / span, 2),
                        "loadavg_1m": os.getloadavg()[0]}}


def cyclictest_row(name: str, r: dict[str, Any]) -> str:
    lat = r["lateness_us"]
    return (f"{name:<14} {r['ticks']:>7} {lat['p50']:>7.0f} {lat['p99']:>7.0f} "
            f"{lat['p999']:>7.0f} {lat['max']:>8.0f} {r['late_over_1ms']:>6} {'-':>6} "
            f"{'-':>6} {'-':>6} {'-':>6} {'-':>6} {'-':>6} {'-':>6} "
            f"{r['machine']['busy_cores'] - 0.0:>6.2f} {r['machine']['steal_percent']:>5.1f}")


def print_ratios(name: str, r: dict[str, Any], floor: list[dict[str, Any]]) -> None:
    """The daemon's lateness over cyclictest's (same run), and issue 14's relative targets."""
    lat = r["lateness_us"]
    for i, f in enumerate(floor):
        fl = f["lateness_us"]
        ratios = ", ".join(f"{k} {lat[k]:.0f}/{fl[k]:.0f} = x{lat[k] / max(fl[k], 1.0):.1f}"
                           for k in ("p50", "p99", "p999", "max"))
        when = "before" if i == 0 else "after"
        print(f"{name} vs cyclictest ({when}): {ratios}; ticks > 1 ms "
              f"{r['late_over_1ms']} vs {f['late_over_1ms']}")
    fl = floor[0]["lateness_us"]
    p99_limit = max(2 * fl["p99"], 100.0)
    late_limit = floor[0]["late_over_1ms"] + 2
    ok99, ok_late = lat["p99"] <= p99_limit, r["late_over_1ms"] <= late_limit
    print(f"targets vs the floor: p99 {lat['p99']:.0f} us <= max(2 x {fl['p99']:.0f}, 100) = "
          f"{p99_limit:.0f}: {'met' if ok99 else 'NOT met'}; ticks > 1 ms "
          f"{r['late_over_1ms']} <= {late_limit}: {'met' if ok_late else 'NOT met'}")


def row(name: str, r: dict[str, Any]) -> str:
    lat, comp, ex = r["lateness_us"], r["compute_us"], r["exchange_us"]
    return (f"{name:<14} {r['ticks']:>7} {lat['p50']:>7.0f} {lat['p99']:>7.0f} "
            f"{lat['p999']:>7.0f} {lat['max']:>8.0f} {r['late_over_1ms']:>6} {r['overruns']:>6} "
            f"{comp['p50']:>6.0f} {comp['p99']:>6.0f} {ex['p50']:>6.0f} {ex['p99']:>6.0f} "
            f"{r['cpu_percent']:>6.1f} {r['tree_cpu_percent']:>6.1f} "
            f"{r['machine']['others_cores']:>6.2f} "
            f"{r['machine']['steal_percent']:>5.1f}")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=60.0, help="seconds per mode")
    ap.add_argument("--modes", default="default",
                    help="comma-separated wake:spin_us ('default': the config's own wake); "
                         "the first is compared with cyclictest")
    ap.add_argument("--priority", type=int, default=80, help="cyclictest's SCHED_FIFO priority")
    ap.add_argument("--no-cyclictest", action="store_true",
                    help="run the daemon alone (no floor, no ratios)")
    ap.add_argument("--cyclictest-after", action="store_true",
                    help="run cyclictest again after the daemon's runs")
    ap.add_argument("--set", dest="sets", action="append", default=[], metavar="KEY=VALUE",
                    help="config override for every run")
    ap.add_argument("--json", metavar="FILE", help="also write all results here")
    ap.add_argument("--ordinary-policy", action="store_true",
                    help="the config's real-time settings instead of the robot's (SCHED_FIFO, "
                         "switch interval 100 us)")
    args = ap.parse_args()
    if not args.ordinary_policy:
        args.sets = [*ROBOT_REALTIME, *args.sets]       # --set still overrides them

    modes = []
    for item in args.modes.split(","):
        mode, _, spin = item.partition(":")
        modes.append((mode.strip(), int(spin or 0)))
    if not args.no_cyclictest and shutil.which("cyclictest") is None:
        print("cyclictest is not installed: no machine floor to compare with. Install "
              "rt-tests (Debian/Ubuntu: apt-get install rt-tests), or pass --no-cyclictest "
              "to run the daemon alone.", file=sys.stderr)
        return 2
    results: dict[str, dict[str, Any]] = {}
    head = (f"{'wake:spin_us':<14} {'ticks':>7} {'p50':>7} {'p99':>7} {'p99.9':>7} {'max':>8} "
            f"{'>1ms':>6} {'overr':>6} {'cmp50':>6} {'cmp99':>6} {'ex50':>6} {'ex99':>6} "
            f"{'cpu%':>6} {'tree%':>6} {'others':>6} {'steal':>5}")
    print(f"tiltd loop benchmark: {args.duration:.0f} s per mode at 1 kHz, simulated motors; "
          f"first cyclictest (the machine's floor, others = busy cores); "
          f"lateness/compute/exchange in us; cpu in % of one core; tree: the daemon plus the "
          f"simulator process (sim.responder = \"process\"), start-up included; others: cores "
          f"used by other processes meanwhile; steal: % of CPU time the hypervisor took; "
          f"overrides {args.sets}")
    print(head)
    floor: list[dict[str, Any]] = []
    if not args.no_cyclictest:
        floor.append(run_cyclictest(args.duration, args.priority))
        print(cyclictest_row("cyclictest", floor[0]), flush=True)
    for mode, spin in modes:
        name = mode if mode == "default" else f"{mode}:{spin}"
        results[name] = run_mode(mode, spin, args.duration, args.sets)
        print(row(name, results[name]), flush=True)
    if floor and args.cyclictest_after:
        floor.append(run_cyclictest(args.duration, args.priority))
        print(cyclictest_row("cyclictest", floor[-1]), flush=True)
    base = results.get("sleep:0")
    first_name = next(iter(results))
    first = results[first_name]
    if floor:
        results["cyclictest"] = floor[0]
        if len(floor) > 1:
            results["cyclictest_after"] = floor[-1]
        print_ratios(first_name, first, floor)
    if base is not None and first is not base:
        bl, fl = base["lateness_us"], first["lateness_us"]
        print(f"{first_name} vs sleep:0 baseline: p50 {fl['p50']:.0f} vs {bl['p50']:.0f} us, "
              f"p99 {fl['p99']:.0f} vs {bl['p99']:.0f} us "
              f"(x{bl['p99'] / max(fl['p99'], 1):.1f} better), "
              f">1 ms {first['late_over_1ms']} vs {base['late_over_1ms']}, "
              f"cpu {first['cpu_percent']:.0f}% vs {base['cpu_percent']:.0f}%")
    lat = first["lateness_us"]
    def met(ok: bool) -> str:
        return "met" if ok else "NOT met"

    verdict = [
        f"p99 {lat['p99']:.0f} us (target <= {TARGETS['p99']:.0f}): "
        + met(lat["p99"] <= TARGETS["p99"]),
        f"p99.9 {lat['p999']:.0f} us (target <= {TARGETS['p999']:.0f}): "
        + met(lat["p999"] <= TARGETS["p999"]),
        f">1 ms {first['late_over_1ms']} (target 0): " + met(first["late_over_1ms"] == 0),
        f"cpu {first['cpu_percent']:.0f}% (target <= 100): "
        + met(first["cpu_percent"] <= 100),
    ]
    print(f"absolute targets for {first_name}: " + "; ".join(verdict))
    if args.json:
        Path(args.json).write_text(json.dumps(results, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
