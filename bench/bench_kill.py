"""SIGKILL the daemon at random times: does the run's log hold every tick up to the kill?

Each run: ``tiltd run`` on the paced simulator (defaults: palm plant, the recorder and teleop
in their processes); once the log file exists, a random wait of ``--min`` to ``--max``
seconds, then SIGKILL of the daemon (CLOCK_MONOTONIC read just before the kill). The recorder
process then drains the ring and closes the file; the bench waits until the log is complete
(summary written: closed cleanly) and prints, per run, the ticks it holds and the time from
the last tick's wake to the kill (the wall clock is CLOCK_MONOTONIC).

    python bench/bench_kill.py                  # 20 runs
    python bench/bench_kill.py --runs 5 --set 'sim.plant="inertia"'
"""

from __future__ import annotations

import argparse
import json
import os
import random
import signal
import socket
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from tiltd import names
from tiltd.record.info import log_info
from tiltd.record.reader import read_log


# The robot's real-time settings (systemd/tiltd.toml), as the paced `tiltd demo` applies them
# (tiltd_sim.demo.demo_config): the loop under SCHED_FIFO (priority 80, realtime.priority's
# default) with a 100 us GIL switch interval. --ordinary-policy runs the config's own.
ROBOT_REALTIME = ("realtime.sched_fifo=true", "realtime.switch_interval_us=100")


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def one(rng: random.Random, args: argparse.Namespace) -> dict[str, Any]:
    with tempfile.TemporaryDirectory() as tmp:
        cmd = [sys.executable, "-m", "tiltd", "run", "--duration", "600",
               "--set", f'record.dir="{tmp}/logs"',
               "--set", f'zenoh.listen=["tcp/127.0.0.1:{free_port()}"]']
        for s in args.sets:
            cmd += ["--set", s]
        proc = subprocess.Popen(cmd, cwd=tmp, stdout=subprocess.DEVNULL,
                                stderr=subprocess.DEVNULL)
        try:
            logs = Path(tmp) / "logs"
            deadline = time.monotonic() + 120
            while not list(logs.glob("tiltd-*.mcap")):
                if time.monotonic() > deadline or proc.poll() is not None:
                    raise SystemExit(f"no log (exit code {proc.poll()})")
                time.sleep(0.05)
            time.sleep(rng.uniform(args.min, args.max))
            kill_ns = time.monotonic_ns()
            os.kill(proc.pid, signal.SIGKILL)
            proc.wait(10)
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait(10)
        path = next(logs.glob("tiltd-*.mcap"))
        for _ in range(600):                   # the recorder drains, then closes the file
            if log_info(path).complete:
                break
            time.sleep(0.05)
        else:
            return {"closed": False, "error": "the log was not closed within 30 s"}
        msgs = [m.message for m in read_log(path).topic(names.TOPIC_TICK)]
        outcome = read_log(path).metadata_json("tiltd.outcome")
    ticks = [m["tick"] for m in msgs]
    if not ticks:
        return {"closed": True, "ticks": 0, "contiguous": True, "last_wake_to_kill_ms": None}
    last = msgs[-1]
    wake_ns = last["t_ns"] + last["timing"]["wake_late_ns"]
    return {"closed": True, "ticks": len(ticks),
            "contiguous": ticks == list(range(ticks[0], ticks[0] + len(ticks))),
            "first_tick": ticks[0],
            "last_wake_to_kill_ms": (kill_ns - wake_ns) / 1e6,
            "outcome": outcome.get("exit", {}).get("reason", "")[:40]}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=20)
    ap.add_argument("--min", type=float, default=0.5, help="seconds after the log opens")
    ap.add_argument("--max", type=float, default=4.0)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--set", dest="sets", action="append", default=[], metavar="KEY=VALUE")
    ap.add_argument("--json", metavar="FILE")
    ap.add_argument("--ordinary-policy", action="store_true",
                    help="the config's real-time settings instead of the robot's (SCHED_FIFO, "
                         "switch interval 100 us)")
    args = ap.parse_args()
    if not args.ordinary_policy:
        args.sets = [*ROBOT_REALTIME, *args.sets]       # --set still overrides them
    rng = random.Random(args.seed)
    results = []
    for i in range(args.runs):
        r = one(rng, args)
        results.append(r)
        print(f"run {i}: {r}", flush=True)
    gaps = [r["last_wake_to_kill_ms"] for r in results
            if r.get("closed") and r["last_wake_to_kill_ms"] is not None]
    ok = sum(1 for r in results if r.get("closed") and r["contiguous"]
             and r["last_wake_to_kill_ms"] is not None and r["last_wake_to_kill_ms"] <= 2.0)
    if gaps:
        print(f"{len(gaps)} of {len(results)} logs closed cleanly; last tick -> kill: "
              f"median {statistics.median(gaps):.2f} ms, max {max(gaps):.2f} ms; "
              f"{ok} of {len(results)} hold every tick up to <= 2 ms before the kill; "
              f"overrides {args.sets}")
    print(f"target (issue 14): every recovered log holds the ticks up to <= 2 ms before the "
          f"kill: {ok} of {len(results)}: {'met' if results and ok == len(results) else 'NOT met'}")
    if args.json:
        Path(args.json).write_text(json.dumps(results, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
