"""Benchmark the main job paced by the wall clock: ``tiltd demo`` run N times in a row.

Each run is ``python -m tiltd demo --json`` in a subprocess (its own zenoh port, logs in a
temporary directory), one after the other, with the machine's CPU steal measured over it.
Prints one row per run (outcome, phases, peak torques, end-of-tilt error, overruns and the
longest run of them, lateness p99, tick p50 / p99, wall time) and then the medians, the
share of runs the robot's protective stop (``control.max_consecutive_overruns``) would have
ended, and, as the baseline measured in the same session, one ``--lockstep`` run (virtual
time: what the same pick gives when the wall clock does not matter).

    python bench/bench_demo.py                      # 5 paced runs + 1 lockstep baseline
    python bench/bench_demo.py --runs 3 --mode motion
    python bench/bench_demo.py --runs 3 --set 'sim.responder="process"' --set can.pipeline=true
"""

from __future__ import annotations

import argparse
import json
import os
import socket
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any


def _steal() -> tuple[int, int]:
    """(steal, total) jiffies of the whole machine from /proc/stat."""
    with open("/proc/stat") as fh:
        parts = [int(x) for x in fh.readline().split()[1:]]
    return (parts[7] if len(parts) > 7 else 0), sum(parts)


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def run_once(flags: list[str], tmp: Path) -> dict[str, Any]:
    """One ``tiltd demo`` subprocess; its summary plus ``wall_s`` and ``steal_pct``."""
    out = tmp / "summary.json"
    cmd = [sys.executable, "-m", "tiltd", "demo", *flags, "--json", str(out),
           "--set", f'zenoh.listen=["tcp/127.0.0.1:{_free_port()}"]',
           "--set", f'record.dir="{tmp / "logs"}"']
    env = {k: v for k, v in os.environ.items() if not k.startswith("TILTD_")}
    s0, t0 = _steal()
    wall0 = time.perf_counter()
    proc = subprocess.run(cmd, check=False, capture_output=True, text=True, timeout=600,
                          cwd=tmp, env=env)
    wall = time.perf_counter() - wall0
    s1, t1 = _steal()
    summary: dict[str, Any] = json.loads(out.read_text()) if out.exists() else {}
    summary["_exit"] = proc.returncode
    summary["_wall_s"] = wall
    summary["_steal_pct"] = 100.0 * (s1 - s0) / max(1, t1 - t0)
    if not summary.get("loop"):
        summary["_output"] = (proc.stdout + proc.stderr)[-2000:]
    return summary


def _row(i: str, s: dict[str, Any]) -> str:
    loop = s.get("loop") or {}
    ph = s.get("phase_durations_s") or {}
    phases = " / ".join(f"{ph[k]:.2f}" if k in ph else "-"
                        for k in ("slam", "tilt", "tuck", "lift"))
    torque = " / ".join(f"{v:.2f}" for v in (s.get("max_torque_nm") or {}).values())
    ticks = loop.get("ticks") or 0
    share = 100.0 * (loop.get("overruns") or 0) / max(1, ticks)
    lat = (loop.get("lateness_us") or {}).get("p99")
    tick = loop.get("tick_us") or {}
    eot = s.get("eot_error_ms")
    eot_s = "-" if eot is None else f"{eot:.1f}"
    lat_s = "-" if lat is None else f"{lat:.0f}"
    verdict = "SUCCESS" if s.get("success") else "FAILED"
    return (f"{i:>8} {verdict:8} {phases:27} {torque:13} {eot_s:>8} {ticks:7d} {share:5.1f}% "
            f"{loop.get('max_consecutive_overruns') or 0:6d} {lat_s:>8} "
            f"{tick.get('p50', 0):6.0f} / {tick.get('p99', 0):6.0f} "
            f"{s['_wall_s']:6.1f} {s['_steal_pct']:6.1f}")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=5, help="paced runs (default 5)")
    ap.add_argument("--mode", choices=("motion-force", "motion"), default=None)
    ap.add_argument("--set", dest="overrides", action="append", default=[],
                    metavar="KEY=VALUE", help="config override for every run (repeatable)")
    ap.add_argument("--no-baseline", action="store_true", help="skip the lockstep run")
    ap.add_argument("--json", metavar="FILE", help="write every summary")
    args = ap.parse_args(argv)
    flags = [f for kv in args.overrides for f in ("--set", kv)]
    if args.mode:
        flags += ["--mode", args.mode]
    print(f"{'run':>8} {'result':8} {'slam / tilt / tuck / lift s':27} {'peak Nm m1/m2':13} "
          f"{'EOT ms':>8} {'ticks':>7} {'overr':>6} {'in row':>6} {'late p99':>8} "
          f"{'tick p50 / p99 us':>17} {'wall s':>6} {'steal%':>6}")
    paced: list[dict[str, Any]] = []
    with tempfile.TemporaryDirectory(prefix="bench-demo-") as tmpdir:
        for i in range(args.runs):
            run_dir = Path(tmpdir) / f"paced-{i}"
            run_dir.mkdir()
            s = run_once(flags, run_dir)
            paced.append(s)
            print(_row(str(i + 1), s), flush=True)
            if "_output" in s:
                print(s["_output"], file=sys.stderr)
        baseline = None
        if not args.no_baseline:
            run_dir = Path(tmpdir) / "lockstep"
            run_dir.mkdir()
            baseline = run_once(["--lockstep", *flags], run_dir)
            print(_row("lockstep", baseline), flush=True)
    ok = [s for s in paced if s.get("success")]
    limit = next((s["timing"]["robot_protective_stop_after"] for s in paced
                  if s.get("timing")), 10)
    stopped = [s for s in paced
               if ((s.get("loop") or {}).get("max_consecutive_overruns") or 0) > limit]

    def med(key: str, sub: str | None = None) -> float:
        vals = []
        for s in paced:
            v = (s.get("loop") or {}).get(key) if sub is None else \
                ((s.get("loop") or {}).get(key) or {}).get(sub)
            if v is not None:
                vals.append(float(v))
        return statistics.median(vals) if vals else float("nan")

    eots = [abs(s["eot_error_ms"]) for s in paced if s.get("eot_error_ms") is not None]
    share = [100.0 * (s["loop"]["overruns"] or 0) / max(1, s["loop"]["ticks"] or 1)
             for s in paced if s.get("loop")]
    print(f"\npaced: {len(ok)}/{len(paced)} picked; overruns median "
          f"{statistics.median(share) if share else float('nan'):.1f} % of ticks; lateness p99 "
          f"median {med('lateness_us', 'p99'):.0f} us; tick p50 / p99 median "
          f"{med('tick_us', 'p50'):.0f} / {med('tick_us', 'p99'):.0f} us; |EOT error| median "
          f"{statistics.median(eots) if eots else float('nan'):.1f} ms, max "
          f"{max(eots) if eots else float('nan'):.1f} ms")
    print(f"the robot's protective stop ({limit} overruns in a row) would have ended "
          f"{len(stopped)}/{len(paced)} of them")
    worst = max(share) if share else float("nan")
    print(f"target (issue 14): every paced run overruns <= 1 % of its ticks: worst "
          f"{worst:.2f} %: {'met' if share and worst <= 1.0 else 'NOT met'}")
    if baseline is not None and baseline.get("eot_error_ms") is not None:
        print(f"lockstep baseline: {'SUCCESS' if baseline.get('success') else 'FAILED'}, "
              f"EOT error {baseline['eot_error_ms']:.1f} ms, peaks "
              f"{' / '.join(f'{v:.2f}' for v in (baseline.get('max_torque_nm') or {}).values())}"
              f" Nm, wall {baseline['_wall_s']:.1f} s")
    if args.json:
        Path(args.json).write_text(json.dumps({"paced": paced, "lockstep": baseline},
                                              indent=1, default=str))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
