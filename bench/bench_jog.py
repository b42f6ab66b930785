"""Jog latency: a zenoh query sent by an operator's process -> the CAN frame carrying its result.

A ``Daemon`` in this process with the defaults of ``tiltd run`` on the paced simulator (palm
plant, the recorder and teleop in their own processes, unless ``--set`` says otherwise); an
operator client in a child process (``TeleopClient``, its own zenoh session on loopback) takes
control and sends ``-n`` jogs on ``cmd`` (m1_pos, alternating +-1, at random phases of the
period, under the 100 Hz rate limit). The bus's ``frame_hook`` stamps
(``time.monotonic_ns``, system-wide) each frame to motor 1; the core's tick sink takes, on
the tick whose step consumed a jog, that tick's wake and the stamp of the frame its exchange
sent (the one carrying the jog's result: a tick steps, then sends). Printed: query sent ->
that frame and -> that tick's wake (p50, p99, max), the ack round trip, the daemon's ticks and
overruns, the issue's target (p99 <= 1.5 ms), and the same run's floor: between the jogs the
client sends bare zenoh queries from the same session to a queryable in another process that
answers at once, on the teleop service's scheduling policy; a jog cannot beat that floor plus
the wait for the next tick (up to one period).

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


FLOOR_KEY = "bench/floor"
FLOOR_PAYLOAD = b'{"v":1,"client":"bench-jog","seq":1,"op":"jog","axis":"m1_pos","steps":1}'


def floor_server(endpoint: str, rt_priority: int) -> None:
    """The floor (child process): a bare zenoh queryable that stamps each query's arrival and
    answers at once, on the teleop service's scheduling policy (SCHED_FIFO at ``rt_priority``
    when > 0); prints the stamps as JSON when its stdin closes."""
    import zenoh

    from tiltd.teleop.link import safe_config
    from tiltd.teleop.process import service_scheduling

    service_scheduling({"realtime": {"sched_fifo": rt_priority > 0}}, rt_priority)

    stamps: list[int] = []

    def on_query(query: zenoh.Query) -> None:
        stamps.append(time.monotonic_ns())
        query.reply(FLOOR_KEY, b"ok")

    session = zenoh.open(safe_config("peer", [endpoint], []))
    queryable = session.declare_queryable(FLOOR_KEY, on_query)
    print("ready", flush=True)
    sys.stdin.read()
    queryable.undeclare()
    session.close()
    print(json.dumps(stamps), flush=True)


def client(endpoint: str, floor: str, robot: str, n: int) -> None:
    """The operator (child process): sends the jogs and, between them, the floor's bare
    queries from the same session; prints the send times and round trips as JSON."""
    from tiltd.teleop.client import TeleopClient
    from tiltd.teleop.link import safe_config

    c = TeleopClient(safe_config("peer", [], [endpoint, floor]), robot, client_id="bench-jog")
    assert c.wait_for_daemon(60.0), "no daemon"
    time.sleep(1.0)
    assert c.take().ok
    rng = random.Random(0)
    sends: list[int | None] = []
    rtts: list[int] = []
    floor_sends: list[int] = []
    for i in range(n):
        time.sleep(0.0055 + rng.uniform(0.0, 0.001))      # a random phase of the period
        t = time.monotonic_ns()
        list(c.session.get(FLOOR_KEY, payload=FLOOR_PAYLOAD, timeout=2.0))
        floor_sends.append(t)
        time.sleep(0.0055 + rng.uniform(0.0, 0.001))
        t = time.monotonic_ns()
        r = c.jog("m1_pos", 1 if i % 2 else -1)
        rtts.append(time.monotonic_ns() - t)
        sends.append(t if r.ok else None)
    c.release_control()
    c.close()
    print(json.dumps({"sends": sends, "rtts": rtts, "floor_sends": floor_sends}))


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
    floor_ep = f"tcp/127.0.0.1:{free_port()}"
    overrides = [f'zenoh.listen=["{endpoint}"]', "control.max_consecutive_overruns=1000000000",
                 f'record.dir="{args.logs}"', *args.sets]
    cfg = load_config(None, environ={}, overrides=overrides)
    daemon = build_daemon(cfg, install_signals=False, deploy=build_motors)
    rt = cfg.realtime
    floor_rt = min(cfg.teleop.rt_priority, rt.priority - 1) if rt.sched_fifo else 0
    last_tx = [0]
    frames: list[int] = []
    consumed: list[int] = []
    floor_stamps: list[int] = []
    m1 = [1]
    results: list[dict[str, Any]] = []

    def sink(record: Any) -> None:
        cmd = getattr(record.inputs, "command", None)
        if cmd is not None and getattr(cmd, "name", str(cmd)).startswith("jog"):
            consumed.append(record.wake_ns)       # WallClock: CLOCK_MONOTONIC, system-wide
            frames.append(last_tx[0])             # this tick's exchange sent its result

    def hook(direction: str, _t: int, frame: Any) -> None:
        if direction == "tx" and frame.arbitration_id == m1[0]:
            last_tx[0] = time.monotonic_ns()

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
        floor = await asyncio.create_subprocess_exec(
            sys.executable, __file__, "--floor", floor_ep, "--floor-rt", str(floor_rt),
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE)
        try:
            assert floor.stdin is not None and floor.stdout is not None
            assert (await asyncio.wait_for(floor.stdout.readline(), 60)).strip() == b"ready"
            proc = await asyncio.create_subprocess_exec(
                sys.executable, __file__, "--client", endpoint, "--floor-endpoint", floor_ep,
                "--robot", cfg.robot.name, "-n", str(args.n), stdout=subprocess.PIPE)
            out, _ = await asyncio.wait_for(proc.communicate(), 900)
            results.append(json.loads(out))
            stamps, _ = await asyncio.wait_for(floor.communicate(b""), 60)
            floor_stamps.extend(json.loads(stamps))
        finally:
            if floor.returncode is None:
                floor.kill()
            d.loop.request_stop("bench done")

    daemon.extras.sinks.append(sink)
    daemon.extras.tasks.append(driver)
    code = await daemon.run()
    data = results[0] if results else {"sends": [], "rtts": []}
    sends = [s for s in data["sends"] if s is not None]
    lat, dropped = pair(sends, frames)
    to_step, _ = pair(sends, consumed)      # the wake of the tick whose step took it
    floor = [(a - b) / 1e3 for a, b in zip(floor_stamps, data.get("floor_sends", []))]
    rep = daemon.report()
    out = {"n": args.n, "acked": len(sends), "frames": len(frames), "ambiguous": dropped,
           "put_to_frame_us": {"p50": statistics.median(lat), "p99": pct(lat, 99),
                               "max": max(lat)} if lat else None,
           "put_to_step_us": {"p50": statistics.median(to_step), "p99": pct(to_step, 99),
                              "max": max(to_step)} if to_step else None,
           "ack_rtt_us": {"p50": statistics.median(data["rtts"]) / 1e3,
                          "p99": pct(data["rtts"], 99) / 1e3} if data["rtts"] else None,
           "daemon": {"exit": code, "error": str(daemon.error) if daemon.error else None,
                      "ticks": rep.get("ticks"), "overruns": rep.get("overruns"),
                      "lateness_us": rep.get("lateness_us")},
           "floor_put_to_callback_us": {"p50": statistics.median(floor), "p99": pct(floor, 99),
                                        "max": max(floor), "n": len(floor)} if floor else None,
           "overrides": args.sets}
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("-n", type=int, default=1000)
    ap.add_argument("--set", dest="sets", action="append", default=[], metavar="KEY=VALUE")
    ap.add_argument("--json", metavar="FILE")
    ap.add_argument("--logs", default="/tmp/bench-jog-logs", help="record.dir")
    ap.add_argument("--client", metavar="ENDPOINT", help=argparse.SUPPRESS)
    ap.add_argument("--floor-endpoint", metavar="ENDPOINT", help=argparse.SUPPRESS)
    ap.add_argument("--floor", metavar="ENDPOINT", help=argparse.SUPPRESS)
    ap.add_argument("--floor-rt", type=int, default=0, help=argparse.SUPPRESS)
    ap.add_argument("--robot", default="palm", help=argparse.SUPPRESS)
    ap.add_argument("--ordinary-policy", action="store_true",
                    help="the config's real-time settings instead of the robot's (SCHED_FIFO, "
                         "switch interval 100 us)")
    args = ap.parse_args()
    if not args.ordinary_policy:
        args.sets = [*ROBOT_REALTIME, *args.sets]       # --set still overrides them
    if args.floor:
        floor_server(args.floor, args.floor_rt)
        return 0
    if args.client:
        client(args.client, args.floor_endpoint, args.robot, args.n)
        return 0
    out = asyncio.run(run(args))
    lat = out["put_to_frame_us"]
    if lat:
        print(f"jog: query sent -> CAN frame to motor 1: p50 {lat['p50']:.0f} us, p99 "
              f"{lat['p99']:.0f} us, max {lat['max']:.0f} us ({len(out and [1]) and out['acked']}"
              f" acked, {out['frames']} frames, {out['ambiguous']} ambiguous); target p99 <= "
              f"1500 us: {'met' if lat['p99'] <= 1500 else 'not met'}")
    if out["put_to_step_us"]:
        st = out["put_to_step_us"]
        print(f"jog: query sent -> the wake of the tick that steps it: p50 {st['p50']:.0f} us, "
              f"p99 {st['p99']:.0f} us, max {st['max']:.0f} us")
    if out["ack_rtt_us"]:
        print(f"ack round trip: p50 {out['ack_rtt_us']['p50']:.0f} us, p99 "
              f"{out['ack_rtt_us']['p99']:.0f} us")
    fl = out["floor_put_to_callback_us"]
    if fl and lat:
        # the machine's floor for this path: a bare zenoh query between two Python processes,
        # from the same client session in the same run, plus one control period (a command
        # that arrives just after a tick waits for the next one)
        floor_p99 = fl["p99"] + 1000.0
        print(f"floor: bare zenoh query sent -> a queryable's callback in another process "
              f"(same client, same run): p50 {fl['p50']:.0f} us, p99 {fl['p99']:.0f} us, max "
              f"{fl['max']:.0f} us; jog p99 / (floor p99 + one period {floor_p99:.0f} us) = "
              f"{lat['p99'] / floor_p99:.2f}; the daemon's own share at p50: "
              f"{lat['p50'] - fl['p50']:.0f} us")
    print(f"daemon: {out['daemon']}")
    if args.json:
        Path(args.json).write_text(json.dumps(out, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
