"""A teleop flood against a running ``tiltd run``, with teleop inline and in its own process.

For each ``--services`` value (``teleop.service``), one after the other: ``tiltd run`` on the
simulator (zenoh on a free loopback port, the recorder on as in ``tiltd run``, off with
``--no-record``), and after ``--warmup`` seconds a flooder in another process (its own zenoh
session, peer on loopback) sends on ``tiltd/<robot>/cmd`` 20,000 malformed queries and 100
queries of 10 MB, spread over 20 s. Then this process takes control and sends one valid jog
and times its ack, then stops the daemon (SIGTERM: its controlled stop; ``--duration`` only
bounds the run, so a flooder slowed by a busy machine still ends before it). Printed per
run: ticks, ticks on time (not late by more than 1 ms, over the ticks the run's wall time
should have had), overruns and skipped slots, stale-command
events, protective stops, the core's RSS before the flood and at its end (and the service
process's, when there is one), the valid command's ack and round trip.

    python bench/bench_flood.py                          # process, then inline
    python bench/bench_flood.py --services process --set 'sim.plant="inertia"'
"""

from __future__ import annotations

import argparse
import json
import os
import signal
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


ROBOT = "flood-palm"


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def rss_kb(pid: int) -> int:
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1])
    except OSError:
        pass
    return 0


def children(pid: int) -> list[int]:
    out: list[int] = []
    for task in Path(f"/proc/{pid}/task").glob("*"):
        try:
            out += [int(x) for x in (task / "children").read_text().split()]
        except OSError:
            pass
    return out


FLOODER = r"""
import os, sys, threading, time, zenoh
from tiltd.teleop.link import safe_config
if int(os.environ.get("FLOODER_FIFO", "0")):
    # the flooder under SCHED_FIFO 1 (below the daemon's loop): the offered load arrives
    # on time even on a machine that other processes keep busy
    os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(1))
endpoint, robot, n_small, n_big, big_mb, seconds = sys.argv[1:7]
n_small, n_big, big_mb, seconds = int(n_small), int(n_big), int(big_mb), float(seconds)
s = zenoh.open(safe_config("peer", [], [endpoint]))
time.sleep(0.5)                      # the session connects to the daemon's
key = f"tiltd/{robot}/cmd"
big = zenoh.ZBytes(b"{" + b"x" * (big_mb * 1000 * 1000 - 1))   # built once
replies = [0]
done = {}
def on_reply(_r):
    replies[0] += 1
def send(name, n, make):
    t0 = time.monotonic()
    for i in range(n):
        s.get(key, on_reply, payload=make(i), timeout=1.0)
        delay = t0 + seconds * (i + 1) / n - time.monotonic()
        if delay > 0:
            time.sleep(delay)
    done[name] = time.monotonic() - t0
# two senders side by side, each paced over the same seconds
threads = [threading.Thread(target=send, args=("small", n_small,
                                               lambda i: b'{"v": 1, "op": ' + str(i).encode())),
           threading.Thread(target=send, args=("big", n_big, lambda i: big))]
for t in threads:
    t.start()
for t in threads:
    t.join()
time.sleep(1.5)
print(f"{n_small} {n_big} {max(done.values()):.2f} {replies[0]}")
s.close()
"""


def valid_command(endpoint: str) -> dict[str, Any]:
    """Right after the flood: take control and send one jog; its ack and round trip."""
    from tiltd.errors import TeleopError
    from tiltd.teleop.client import TeleopClient
    from tiltd.teleop.link import safe_config

    client = TeleopClient(safe_config("peer", [], [endpoint]), ROBOT)
    out: dict[str, Any] = {}
    try:
        out["daemon_visible"] = client.wait_for_daemon(5.0)
        t0 = time.perf_counter()
        take = client.take()
        out["take_ok"], out["take_rtt_ms"] = take.ok, round((time.perf_counter() - t0) * 1e3, 2)
        t0 = time.perf_counter()
        jog = client.jog("m1_pos", 1)
        out["jog_ok"], out["jog_reason"] = jog.ok, jog.reason
        out["jog_rtt_ms"] = round((time.perf_counter() - t0) * 1e3, 2)
        client.release_control()       # leaving while holding control trips the deadman
    except TeleopError as exc:
        out["error"] = str(exc)
    finally:
        client.close()
    return out


def one_run(service: str, args: argparse.Namespace) -> dict[str, Any]:
    from tiltd.teleop.client import TeleopClient
    from tiltd.teleop.link import safe_config

    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    with tempfile.TemporaryDirectory() as tmp:
        stats = Path(tmp) / "stats.json"
        cmd = [sys.executable, "-m", "tiltd", "run", "--duration", str(args.duration),
               "--stats-json", str(stats), "--set", f'zenoh.listen=["{endpoint}"]',
               "--set", f"teleop.service={service}", "--set", f"robot.name={ROBOT}",
               "--set", "control.stop_ramp_s=0.05"]
        if args.no_record:
            cmd += ["--set", "record.enabled=false"]
        for s in args.sets:
            cmd += ["--set", s]
        daemon = subprocess.Popen(cmd, cwd=tmp, stdout=subprocess.DEVNULL,
                                  stderr=subprocess.PIPE, text=True)
        try:
            # ready: the daemon's liveliness token is visible (teleop serves), then warm-up
            probe = TeleopClient(safe_config("peer", [], [endpoint]), ROBOT)
            try:
                if not probe.wait_for_daemon(120.0):
                    raise SystemExit(f"tiltd run ({service}): teleop not visible in 120 s")
            finally:
                probe.close()
            time.sleep(args.warmup)
            svc_pids = [p for p in children(daemon.pid)]
            rss0 = rss_kb(daemon.pid)
            svc0 = {p: rss_kb(p) for p in svc_pids}
            env = {**os.environ, "FLOODER_FIFO": "1" if args.flooder_fifo else "0"}
            flood = subprocess.run(
                [sys.executable, "-c", FLOODER, endpoint, ROBOT, str(args.small),
                 str(args.big), str(args.big_mb), str(args.flood_s)],
                capture_output=True, text=True, timeout=args.flood_s + 120, check=False, env=env)
            rss1 = rss_kb(daemon.pid)
            svc1 = {p: rss_kb(p) for p in svc_pids}
            if flood.returncode != 0:
                raise SystemExit(f"flooder failed: {flood.stderr[-2000:]}")
            sent_small, sent_big, elapsed, replies = flood.stdout.split()
            after = valid_command(endpoint)
            daemon.send_signal(signal.SIGTERM)   # the controlled stop, once the command is in
            _, err = daemon.communicate(timeout=60)
        finally:
            if daemon.poll() is None:
                daemon.kill()
                daemon.communicate(timeout=10)
        if daemon.returncode != 0:
            raise SystemExit(f"tiltd run ({service}) failed ({daemon.returncode}):\n"
                             f"{err[-3000:]}")
        report = json.loads(stats.read_text())
    why = [line.split("protective stop: ", 1)[1] for line in err.splitlines()
           if "protective stop: " in line]
    expected = round(report["wall_s"] * report["rate_hz"])
    on_time = report["ticks"] - report["late_over_1ms"]
    return {
        "service": service, "ticks": report["ticks"], "expected_ticks": expected,
        "on_time_percent": round(100.0 * on_time / max(expected, 1), 2),
        "late_over_1ms": report["late_over_1ms"], "overruns": report["overruns"],
        "skipped_ticks": report["skipped_ticks"],
        "stale_exchanges": report["stale_exchanges"],
        "protective_stops": report.get("events", {}).get("protective_stop", 0),
        "lateness_us": report["lateness_us"],
        "core_rss_mb": [round(rss0 / 1024, 1), round(rss1 / 1024, 1)],
        "core_rss_growth_mb": round((rss1 - rss0) / 1024, 1),
        "service_rss_mb": {str(p): [round(svc0[p] / 1024, 1), round(svc1[p] / 1024, 1)]
                           for p in svc_pids},
        "flood": {"small": int(sent_small), "big": int(sent_big), "seconds": float(elapsed),
                  "replies": int(replies)},
        "after": after,
        "exit_reason": report["exit"]["reason"],
        "protective_stop_reasons": why[:3],
    }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--services", default="process,inline")
    ap.add_argument("--duration", type=float, default=600.0,
                    help="the daemon's longest run; it is stopped (SIGTERM) once the valid "
                         "command after the flood is answered")
    ap.add_argument("--warmup", type=float, default=4.0)
    ap.add_argument("--flood-s", type=float, default=20.0)
    ap.add_argument("--small", type=int, default=20000)
    ap.add_argument("--big", type=int, default=100)
    ap.add_argument("--big-mb", type=int, default=10)
    ap.add_argument("--no-record", action="store_true", help="recording off (default on)")
    ap.add_argument("--flooder-fifo", action="store_true",
                    help="run the flooder under SCHED_FIFO 1 (a busy shared machine)")
    ap.add_argument("--set", dest="sets", action="append", default=[], metavar="KEY=VALUE")
    ap.add_argument("--json", metavar="FILE")
    ap.add_argument("--ordinary-policy", action="store_true",
                    help="the config's real-time settings instead of the robot's (SCHED_FIFO, "
                         "switch interval 100 us)")
    args = ap.parse_args()
    if not args.ordinary_policy:
        args.sets = [*ROBOT_REALTIME, *args.sets]       # --set still overrides them
    if args.duration < args.warmup + args.flood_s + 5:
        ap.error("--duration must cover the warm-up, the flood and the valid command")
    print(f"teleop flood: {args.small} malformed + {args.big} x {args.big_mb} MB queries in "
          f"{args.flood_s:g} s on tiltd/{ROBOT}/cmd from another process; tiltd run "
          f"until the valid command after it (at most {args.duration:g} s); overrides {args.sets}; load avg {os.getloadavg()[0]:.1f}")
    results = []
    for service in args.services.split(","):
        r = one_run(service.strip(), args)
        results.append(r)
        lat = r["lateness_us"]
        print(f"teleop.service={r['service']}: ticks {r['ticks']}/{r['expected_ticks']} "
              f"on time {r['on_time_percent']}% (late>1ms {r['late_over_1ms']}, overruns "
              f"{r['overruns']}, skipped {r['skipped_ticks']}); lateness p99 {lat['p99']:.0f} "
              f"max {lat['max']:.0f} us; stale-command events {r['stale_exchanges']}; "
              f"protective stops {r['protective_stops']} {r['protective_stop_reasons']}; core RSS {r['core_rss_mb'][0]} -> "
              f"{r['core_rss_mb'][1]} MB (+{r['core_rss_growth_mb']}); service RSS "
              f"{r['service_rss_mb']}; flood {r['flood']}; after: {r['after']}", flush=True)
        after = r["after"] or {}
        checks = [
            (f"ticks on time {r['on_time_percent']}% >= 99.5%", r["on_time_percent"] >= 99.5),
            (f"stale-command events {r['stale_exchanges']} = 0", r["stale_exchanges"] == 0),
            (f"protective stops {r['protective_stops']} = 0", r["protective_stops"] == 0),
            (f"core RSS growth {r['core_rss_growth_mb']} MB < 10",
             r["core_rss_mb"][1] > 0 and r["core_rss_growth_mb"] < 10),
            ("valid command acked after the flood", bool(after.get("jog_ok"))),
        ]
        sent_s = (r["flood"] or {}).get("seconds")
        if sent_s is not None and sent_s > args.flood_s * 1.1:
            print(f"  note: the flooder needed {sent_s} s for what should take {args.flood_s:g} s "
                  "(a loaded machine): a gentler flood than the target's")
        for what, ok in checks:
            print(f"  target (issue 14), teleop.service={r['service']}: {what}: "
                  f"{'met' if ok else 'NOT met'}")
    if args.json:
        Path(args.json).write_text(json.dumps(results, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
