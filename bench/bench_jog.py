"""Jog latency: a zenoh query sent by an operator's process -> the CAN frame carrying its result.

A ``Daemon`` in this process with the defaults of ``tiltd run`` on the paced simulator (palm
plant, the recorder and teleop in their own processes, unless ``--set`` says otherwise); an
operator client in a child process (``TeleopClient``, its own zenoh session on loopback) takes
control and sends ``-n`` jogs on ``cmd`` (m1_pos, alternating +-1, at random phases of the
period, under the 100 Hz rate limit). The core's tick sink arms on the tick that consumed a
jog; the bus's ``frame_hook`` stamps (``time.monotonic_ns``, system-wide) the first frame to
motor 1 sent after it, the one carrying the jog's result. Printed: query sent -> that frame
(p50, p99, max), the ack round trip, the daemon's ticks and overruns, and the issue's target
(p99 <= 1.5 ms). The frame leaves on the exchange of the tick after the one that consumed the
jog (the loop sends on each tick what the previous tick decided), so the floor is the wait for
the next tick plus one period.

    python bench/bench_jog.py [-n 1000] [--set realtime.sched_fifo=true] [--json FILE]
"""

from __future__ import annotations

import argparse
import asyncio
import bisect
import json
import random
import socket
import statistics
import subprocess
import sys
import time
from pathlib import Path
from typing import Any


# The robot's real-time settings (systemd/tiltd.toml), as the paced `tiltd demo` applies them
# (tiltd_sim.demo.demo_config): the loop under SCHED_FIFO (priority 80, realtime.priority's
# default) with a 100 us GIL switch interval. --ordinary-policy runs the config's own.
ROBOT_REALTIME = ("realtime.sched_fifo=true", "realtime.switch_interval_us=100")


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def pct(xs: list[float], q: float) -> float:
    s = sorted(xs)
    return s[min(len(s) - 1, round(q / 100 * (len(s) - 1)))]


def client(endpoint: str, robot: str, n: int) -> None:
    """The operator (child process): prints the send times and round trips as JSON."""
    from tiltd.teleop.client import TeleopClient
    from tiltd.teleop.link import safe_config

    c = TeleopClient(safe_config("peer", [], [endpoint]), robot, client_id="bench-jog")
    assert c.wait_for_daemon(60.0), "no daemon"
    time.sleep(1.0)
    assert c.take().ok
    rng = random.Random(0)
    sends: list[int | None] = []
    rtts: list[int] = []
    for i in range(n):
        time.sleep(0.011 + rng.uniform(0.0, 0.001))       # a random phase of the period
        t = time.monotonic_ns()
        r = c.jog("m1_pos", 1 if i % 2 else -1)
        rtts.append(time.monotonic_ns() - t)
        sends.append(t if r.ok else None)
    c.release_control()
    c.close()
    print(json.dumps({"sends": sends, "rtts": rtts}))


def pair(sends: list[int], frames: list[int]) -> tuple[list[float], int]:
    """Each send to the first stamped frame after it (us); ambiguous pairs (the next send came
    before that frame) dropped."""
    lat, dropped = [], 0
    for i, s in enumerate(sends):
        j = bisect.bisect_right(frames, s)
        if j == len(frames) or (i + 1 < len(sends) and sends[i + 1] < frames[j]):
            dropped += 1
            continue
        lat.append((frames[j] - s) / 1e3)
    return lat, dropped


async def run(args: argparse.Namespace) -> dict[str, Any]:
    import logging

    from tiltd.app import build_daemon
    from tiltd.config import load_config
    from tiltd_sim.deploy import build_motors

    logging.getLogger("tiltd").setLevel(logging.ERROR)
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    overrides = [f'zenoh.listen=["{endpoint}"]', "control.max_consecutive_overruns=1000000000",
                 f'record.dir="{args.logs}"', *args.sets]
    cfg = load_config(None, environ={}, overrides=overrides)
    daemon = build_daemon(cfg, install_signals=False, deploy=build_motors)
    armed = [False]
    frames: list[int] = []
    m1 = [1]
    results: list[dict[str, Any]] = []

    def sink(record: Any) -> None:
        cmd = getattr(record.inputs, "command", None)
        if cmd is not None and getattr(cmd, "name", str(cmd)).startswith("jog"):
            armed[0] = True

    def hook(direction: str, _t: int, frame: Any) -> None:
        if armed[0] and direction == "tx" and frame.arbitration_id == m1[0]:
            frames.append(time.monotonic_ns())
            armed[0] = False

    async def driver(d: Any) -> None:
        while d.loop is None:
            await asyncio.sleep(0.01)
        m1[0] = getattr(d.controller, "m1_id", 1)
        bus = d.motors
        prev = bus.frame_hook

        def chained(direction: str, t_ns: int, frame: Any) -> None:
            hook(direction, t_ns, frame)
            if prev is not None:
                prev(direction, t_ns, frame)
        bus.frame_hook = chained
        try:
            proc = await asyncio.create_subprocess_exec(
                sys.executable, __file__, "--client", endpoint, "--robot", cfg.robot.name,
                "-n", str(args.n), stdout=subprocess.PIPE)
            out, _ = await asyncio.wait_for(proc.communicate(), 900)
            results.append(json.loads(out))
        finally:
            d.loop.request_stop("bench done")

    daemon.extras.sinks.append(sink)
    daemon.extras.tasks.append(driver)
    code = await daemon.run()
    data = results[0] if results else {"sends": [], "rtts": []}
    sends = [s for s in data["sends"] if s is not None]
    lat, dropped = pair(sends, frames)
    rep = daemon.report()
    out = {"n": args.n, "acked": len(sends), "frames": len(frames), "ambiguous": dropped,
           "put_to_frame_us": {"p50": statistics.median(lat), "p99": pct(lat, 99),
                               "max": max(lat)} if lat else None,
           "ack_rtt_us": {"p50": statistics.median(data["rtts"]) / 1e3,
                          "p99": pct(data["rtts"], 99) / 1e3} if data["rtts"] else None,
           "daemon": {"exit": code, "ticks": rep.get("ticks"), "overruns": rep.get("overruns"),
                      "lateness_us": rep.get("lateness_us")},
           "overrides": args.sets}
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("-n", type=int, default=1000)
    ap.add_argument("--set", dest="sets", action="append", default=[], metavar="KEY=VALUE")
    ap.add_argument("--json", metavar="FILE")
    ap.add_argument("--logs", default="/tmp/bench-jog-logs", help="record.dir")
    ap.add_argument("--client", metavar="ENDPOINT", help=argparse.SUPPRESS)
    ap.add_argument("--robot", default="palm", help=argparse.SUPPRESS)
    ap.add_argument("--ordinary-policy", action="store_true",
                    help="the config's real-time settings instead of the robot's (SCHED_FIFO, "
                         "switch interval 100 us)")
    args = ap.parse_args()
    if not args.ordinary_policy:
        args.sets = [*ROBOT_REALTIME, *args.sets]       # --set still overrides them
    if args.client:
        client(args.client, args.robot, args.n)
        return 0
    out = asyncio.run(run(args))
    lat = out["put_to_frame_us"]
    if lat:
        print(f"jog: query sent -> CAN frame to motor 1: p50 {lat['p50']:.0f} us, p99 "
              f"{lat['p99']:.0f} us, max {lat['max']:.0f} us ({len(out and [1]) and out['acked']}"
              f" acked, {out['frames']} frames, {out['ambiguous']} ambiguous); target p99 <= "
              f"1500 us: {'met' if lat['p99'] <= 1500 else 'not met'}")
    if out["ack_rtt_us"]:
        print(f"ack round trip: p50 {out['ack_rtt_us']['p50']:.0f} us, p99 "
              f"{out['ack_rtt_us']['p99']:.0f} us")
    print(f"daemon: {out['daemon']}")
    if args.json:
        Path(args.json).write_text(json.dumps(out, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
