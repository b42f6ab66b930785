"""Benchmark the daemon's 1 kHz loop against the simulated motors, with a naive baseline.

Runs ``tiltd run`` as a subprocess once per wake mode, one after the other (never at the same
time), each for ``--duration`` seconds on the wall clock against the in-process emulated
motors, and prints from each run's ``--stats-json``: tick lateness median / p99 / p99.9 / max,
ticks later than 1 ms, overruns, compute per tick (controller + sinks) median / p99, the
batched exchange (including the emulated firmware when inline; the round trip to the simulator
process with ``sim.responder = "process"``) median / p99, and the process's CPU (``tree``: with
the simulator process's).
The first mode is the one measured; ``sleep`` (a plain ``asyncio.sleep`` to each deadline,
no tail) is the baseline, and ratios against it are printed.

    python bench/bench_loop.py                       # 60 s timerfd+150 us tail vs 60 s sleep
    python bench/bench_loop.py --duration 10 --modes timerfd:150,timerfd:50,spin:200,thread:150,busy:0,sleep:0
    python bench/bench_loop.py --set realtime.sched_fifo=true --set realtime.switch_interval_us=100
    python bench/bench_loop.py --set 'sim.responder="process"'   # the simulator in its own process
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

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
               "--wake", mode, "--spin-us", str(spin_us), "--stats-json", str(stats),
               "--set", "control.stop_ramp_s=0.05"]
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
    ap.add_argument("--modes", default="timerfd:150,sleep:0",
                    help="comma-separated wake:spin_us; 'sleep:0' is the baseline")
    ap.add_argument("--set", dest="sets", action="append", default=[], metavar="KEY=VALUE",
                    help="config override for every run")
    ap.add_argument("--json", metavar="FILE", help="also write all results here")
    args = ap.parse_args()

    modes = []
    for item in args.modes.split(","):
        mode, _, spin = item.partition(":")
        modes.append((mode.strip(), int(spin or 0)))
    results: dict[str, dict[str, Any]] = {}
    head = (f"{'wake:spin_us':<14} {'ticks':>7} {'p50':>7} {'p99':>7} {'p99.9':>7} {'max':>8} "
            f"{'>1ms':>6} {'overr':>6} {'cmp50':>6} {'cmp99':>6} {'ex50':>6} {'ex99':>6} "
            f"{'cpu%':>6} {'tree%':>6} {'others':>6} {'steal':>5}")
    print(f"tiltd loop benchmark: {args.duration:.0f} s per mode at 1 kHz, simulated motors; "
          f"lateness/compute/exchange in us; cpu in % of one core; tree: the daemon plus the "
          f"simulator process (sim.responder = \"process\"), start-up included; others: cores "
          f"used by other processes meanwhile; steal: % of CPU time the hypervisor took; "
          f"overrides {args.sets}")
    print(head)
    for mode, spin in modes:
        name = f"{mode}:{spin}"
        results[name] = run_mode(mode, spin, args.duration, args.sets)
        print(row(name, results[name]), flush=True)
    base = results.get("sleep:0")
    first_name = f"{modes[0][0]}:{modes[0][1]}"
    first = results[first_name]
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
    print(f"targets for {first_name}: " + "; ".join(verdict))
    if args.json:
        Path(args.json).write_text(json.dumps(results, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
