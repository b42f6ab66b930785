"""Teleop figures: command latency (zenoh query -> on_command), round trip, telemetry throughput.

Everything runs over loopback TCP between two zenoh sessions. The server runs on an asyncio
loop in the main thread; the client is a ``TeleopClient`` in a worker thread (same process,
so ``time.monotonic_ns`` compares directly) or, with ``--process``, a child process (the
system-wide CLOCK_MONOTONIC still compares). Baseline measured in the same run: a bare zenoh
queryable answering a bare query (no JSON, no schema, no event-loop hand-off).

    python bench/bench_teleop.py [-n 2000] [--seconds 1.0] [--process]
    python bench/bench_teleop.py --against tcp/127.0.0.1:7447 [--robot palm] [-n 500]

    python bench/bench_teleop.py --daemon [-n 500] [--seconds 1.0] [--process]

``--against`` measures a running ``tiltd run``: there the reply comes after the tick that
consumed the command, so the round trip spans put -> loop -> controller step -> the frame
carrying the result (a tick steps, then sends, in the same tick).

``--daemon`` measures the whole path to the wire: a ``Daemon`` in this process (simulator,
paced at 1 kHz, ``control.wake = sleep``, the pick in its teleop wrapper, teleop attached,
recording off) whose ``MotorBus.frame_hook`` stamps (``time.monotonic_ns``) each frame to
motor 1; the tick that consumed a command takes the stamp of the frame its own exchange sent,
the one carrying the result. The
client (a thread here, or a child process with ``--process``: CLOCK_MONOTONIC is system-wide)
sends jogs on ``cmd`` (m1_pos, alternating +-1, under the 100 Hz rate limit) and e-stops on the
``estop`` key (each followed by ``phase reset``). Printed: query sent -> frame, median and p99,
beside the ack round trip, and the bare zenoh baseline measured in the same run.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import socket
import statistics
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

import zenoh

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from tiltd.app import build_daemon
from tiltd.config import TeleopSection
from tiltd.teleop import schemas
from tiltd.teleop.client import TeleopClient
from tiltd.teleop.link import safe_config
from tiltd.teleop.schemas import Command, Reply
from tiltd.teleop.server import TeleopServer
from tiltd_sim.deploy import build_motors as sim_deploy


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def pct(xs: list[float], q: float) -> float:
    xs = sorted(xs)
    return xs[min(len(xs) - 1, int(q * len(xs)))]


def show(name: str, us: list[float]) -> None:
    print(f"{name:<46} n={len(us):<6} median {statistics.median(us):8.1f} us   "
          f"p99 {pct(us, 0.99):8.1f} us   max {max(us):8.1f} us")


TELEMETRY = {"t_ns": 0, "phase": "tilt", "mode": "pos_t", "theta_rad": 0.42, "delta_rad": 0.01,
             "motors": {"1": {"q_rad": 0.1, "dq_rad_s": 0.0, "tau_nm": 1.2},
                        "2": {"q_rad": -0.3, "dq_rad_s": 0.0, "tau_nm": 0.4}},
             "timing": {"overruns": 0, "tick_p99_us": 80.0}}


def against(endpoint: str, robot: str, n: int) -> None:
    """Round trips of jogs to a running daemon (it must be idle: nobody holding control)."""
    c = TeleopClient(safe_config("peer", [], [endpoint]), robot, client_id="bench-against")
    assert c.wait_for_daemon(10.0), "no daemon"
    r = c.take()
    assert r.ok, r
    rtts, refused = [], 0
    codes: dict[str, int] = {}
    for i in range(n):
        t0 = time.monotonic_ns()
        r = c.jog("m1_pos", 1 if i % 2 else -1)
        rtts.append((time.monotonic_ns() - t0) / 1e3)
        refused += not r.ok
        codes[r.code] = codes.get(r.code, 0) + 1
        time.sleep(0.012)  # under the daemon's 100 Hz per-sender rate limit
    c.release_control()
    c.close()
    show("tiltd run: command round trip via the tick", rtts)
    print(f"{'replies by code':<46} {codes}")


def child(endpoint: str, n: int) -> None:
    """Client process: take control, send n jogs, print send times and round trips (JSON)."""
    c = TeleopClient(safe_config("peer", [], [endpoint]), "bench", client_id="bench-child")
    assert c.wait_for_daemon(10.0)
    c.take()
    sends, rtts = [], []
    for i in range(n):
        t0 = time.monotonic_ns()
        r = c.jog("m1_pos", 1 if i % 2 else -1)
        rtts.append(time.monotonic_ns() - t0)
        sends.append(t0)
        assert r.ok, r
    c.release_control()
    c.close()
    print(json.dumps({"sends": sends, "rtts": rtts}))


def wire_client(endpoint: str, robot: str, n: int, n_estop: int = 100) -> dict[str, Any]:
    """The ``--daemon`` client: baseline queries, n jogs, n_estop e-stops (each then reset).
    Returns send times and round trips (monotonic ns)."""
    c = TeleopClient(safe_config("peer", [], [endpoint]), robot, client_id="bench-wire")
    assert c.wait_for_daemon(20.0), "no daemon"
    time.sleep(0.5)
    base = []
    for _ in range(min(n, 300)):
        t = time.monotonic_ns()
        c.query("status")
        base.append(time.monotonic_ns() - t)
    assert c.take().ok
    out: dict[str, Any] = {"base": base, "jog": [], "jog_rtt": [], "estop": [],
                           "estop_rtt": [], "refused": 0}
    for i in range(n):
        t = time.monotonic_ns()
        r = c.jog("m1_pos", 1 if i % 2 else -1)
        out["jog_rtt"].append(time.monotonic_ns() - t)
        out["jog"].append(t if r.ok else None)
        out["refused"] += not r.ok
        time.sleep(0.012)  # under the 100 Hz per-sender rate limit
    for _ in range(n_estop):
        t = time.monotonic_ns()
        r = c.estop()
        out["estop_rtt"].append(time.monotonic_ns() - t)
        out["estop"].append(t if r.ok else None)
        time.sleep(0.01)
        c.phase("reset")
        time.sleep(0.012)
    c.release_control()
    c.close()
    return out


def pair(sends: list[int], frames: list[int]) -> tuple[list[float], int]:
    """Latencies (us) of each send to the first stamped frame after it; a send whose next
    send came before that frame is ambiguous (the loop may have taken both in one tick) and
    dropped. Returns (latencies, dropped)."""
    import bisect

    lat, dropped = [], 0
    for i, s in enumerate(sends):
        j = bisect.bisect_right(frames, s)
        if j == len(frames) or (i + 1 < len(sends) and sends[i + 1] < frames[j]):
            dropped += 1
            continue
        lat.append((frames[j] - s) / 1e3)
    return lat, dropped


async def wire(args: argparse.Namespace) -> None:
    """``--daemon``: query sent -> CAN frame leaving the daemon, through a real ``Daemon``."""
    import logging

    from tiltd.config import load_config

    logging.getLogger("tiltd").setLevel(logging.ERROR)   # one warning per e-stop otherwise
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    cfg = load_config(None, environ={}, overrides=[
        f'zenoh.listen=["{endpoint}"]', "record.enabled=false", "control.wake=sleep",
        "control.max_consecutive_overruns=1000000000"])
    daemon = build_daemon(cfg, install_signals=False, deploy=sim_deploy)
    last_tx = [0]
    frames: dict[str, list[int]] = {"jog": [], "estop": []}
    m1_id = [1]

    def sink(record: Any) -> None:      # tick sink: the tick that consumed a command
        cmd = getattr(record.inputs, "command", None)
        text = str(cmd) if cmd is not None else ""      # OperatorCommand: its command text
        if text.startswith("jog:") or text == "estop":
            # this tick's exchange sent the frame with its result (a tick steps, then sends)
            frames["jog" if text.startswith("jog:") else "estop"].append(last_tx[0])

    def hook(direction: str, _t_ns: int, frame: Any) -> None:   # MotorBus.frame_hook
        if direction == "tx" and frame.arbitration_id == m1_id[0]:
            last_tx[0] = time.monotonic_ns()

    async def driver(d: Any) -> None:
        while d.loop is None:
            await asyncio.sleep(0.01)
        m1_id[0] = getattr(d.controller, "m1_id", 1)
        bus = d.motors
        prev = bus.frame_hook

        def chained(direction: str, t_ns: int, frame: Any) -> None:
            hook(direction, t_ns, frame)
            if prev is not None:
                prev(direction, t_ns, frame)
        bus.frame_hook = chained
        try:
            if args.process:
                proc = await asyncio.create_subprocess_exec(
                    sys.executable, __file__, "--wire-child", endpoint, "--robot", cfg.robot.name,
                    "-n", str(args.n), stdout=subprocess.PIPE)
                out, _ = await asyncio.wait_for(proc.communicate(), 600)
                data = json.loads(out)
            else:
                data = await asyncio.wait_for(asyncio.to_thread(
                    wire_client, endpoint, cfg.robot.name, args.n), 600)
            results.append(data)
        finally:
            d.loop.request_stop("bench done")
    results: list[dict[str, Any]] = []
    daemon.extras.sinks.append(sink)
    daemon.extras.tasks.append(driver)
    code = await daemon.run()
    data = results[0]
    where = "2 processes" if args.process else "client thread"
    show(f"baseline: zenoh query round trip (status, {where})", [x / 1e3 for x in data["base"]])
    for kind in ("jog", "estop"):
        sends = [x for x in data[kind] if x is not None]
        got = frames[kind]
        lat, dropped = pair(sends, got)
        if lat:
            show(f"{kind}: query sent -> CAN frame to motor ({where})", lat)
        show(f"{kind}: ack round trip ({where})", [x / 1e3 for x in data[f"{kind}_rtt"]])
        print(f"{'':<46} {len(got)} frames stamped for {len(sends)} acked {kind}s; "
              f"{dropped} ambiguous pairs dropped")
    stats = daemon.loop.stats if daemon.loop is not None else None
    print(f"{'daemon: ticks, overruns, skipped ticks':<46} {getattr(stats, 'ticks', '?')}, "
          f"{getattr(stats, 'overruns', '?')}, {getattr(stats, 'skipped_ticks', '?')}; "
          f"exit {code}; jogs refused {data['refused']}")


async def bench(args: argparse.Namespace) -> None:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    loop = asyncio.get_running_loop()
    handled: list[int] = []

    def on_command(cmd: Command) -> Reply:
        handled.append(time.monotonic_ns())  # the lead: stamp the CAN frame here instead
        return Reply.ack()

    ses = zenoh.open(safe_config("peer", [endpoint]))
    settings = TeleopSection(rate_limit_hz=1e6, telemetry_hz=1e6)
    server = TeleopServer(ses, "bench", loop, on_command, settings=settings)

    # Decode cost alone (jsonschema validation included).
    payload = schemas.encode_command("bench", 1, "jog", axis="m1_pos", dir=1)
    t0 = time.perf_counter_ns()
    for _ in range(2000):
        schemas.decode_command(payload)
    print(f"{'decode_command, repeated shape (memoized)':<46} "
          f"{(time.perf_counter_ns() - t0) / 2000e3:8.1f} us/call")
    msg = json.loads(payload)
    t0 = time.perf_counter_ns()
    for _ in range(500):
        schemas._COMMAND_VALIDATOR.is_valid(msg)
    print(f"{'jsonschema validation alone (a new shape)':<46} "
          f"{(time.perf_counter_ns() - t0) / 500e3:8.1f} us/call")

    # Baseline: bare queryable on another key of the same session.
    ses.declare_queryable("bench/raw", lambda q: (q.reply("bench/raw", b"a"), q.drop()))
    cli_ses = zenoh.open(safe_config("peer", [], [endpoint]))
    client = TeleopClient(cli_ses, "bench", client_id="bench")

    def baseline() -> list[float]:
        time.sleep(0.3)
        out = []
        for _ in range(args.n):
            t = time.monotonic_ns()
            list(cli_ses.get("bench/raw", timeout=2.0))
            out.append((time.monotonic_ns() - t) / 1e3)
        return out
    base = await asyncio.wait_for(asyncio.to_thread(baseline), 120)

    def commands() -> tuple[list[int], list[float]]:
        assert client.wait_for_daemon(5.0)
        client.take()
        sends, rtts = [], []
        for i in range(args.n):
            t = time.monotonic_ns()
            client.jog("m1_pos", 1 if i % 2 else -1)
            rtts.append((time.monotonic_ns() - t) / 1e3)
            sends.append(t)
        client.release_control()
        return sends, rtts
    handled.clear()
    sends, rtts = await asyncio.wait_for(asyncio.to_thread(commands), 120)
    show("baseline: bare zenoh query round trip", base)
    show("command: query sent -> on_command (in-process)", [(h - s) / 1e3 for s, h in
                                                             zip(sends, handled)])
    show("command: round trip (in-process)", rtts)
    print(f"{'round trip / baseline (median)':<46} {statistics.median(rtts) / statistics.median(base):8.2f}x")

    if args.process:
        handled.clear()
        proc = await asyncio.create_subprocess_exec(
            sys.executable, __file__, "--child", endpoint, "-n", str(args.n),
            stdout=subprocess.PIPE)
        out, _ = await asyncio.wait_for(proc.communicate(), 300)
        data = json.loads(out)
        lat = [(h - s) / 1e3 for s, h in zip(data["sends"], handled)]
        show("command: query sent -> on_command (2 processes)", lat)
        show("command: round trip (2 processes)", [r / 1e3 for r in data["rtts"]])

    # Telemetry throughput: publish as fast as the loop allows for a while; a slow ring reader.
    received = [0]
    ring = cli_ses.declare_subscriber("tiltd/bench/telemetry", zenoh.handlers.RingChannel(8))
    stop = threading.Event()

    def slow_reader() -> None:
        while not stop.is_set():
            if ring.try_recv() is not None:
                received[0] += 1
            time.sleep(0.005)  # a deliberately slow consumer (200 Hz)
    reader = threading.Thread(target=slow_reader)
    reader.start()
    t_end = time.monotonic() + args.seconds
    n_pub, costs = 0, []
    while time.monotonic() < t_end:
        t = time.perf_counter_ns()
        server.publish_telemetry({**TELEMETRY, "t_ns": t}, force=True)
        costs.append((time.perf_counter_ns() - t) / 1e3)
        n_pub += 1
        if n_pub % 50 == 0:
            await asyncio.sleep(0)
    print(f"{'telemetry: published':<46} {n_pub / args.seconds:8.0f} msg/s "
          f"({len(json.dumps(TELEMETRY))} B JSON), publish_telemetry median "
          f"{statistics.median(costs):.1f} us, p99 {pct(costs, 0.99):.1f} us")

    # Commands while the telemetry flood goes on and the reader stays slow.
    flood = [True]

    async def flood_task() -> None:
        while flood[0]:
            for _ in range(20):
                server.publish_telemetry(TELEMETRY, force=True)
            await asyncio.sleep(0.001)
    task = loop.create_task(flood_task())

    def commands_under_flood() -> list[float]:
        client.take()
        out = []
        for i in range(min(args.n, 1000)):
            t = time.monotonic_ns()
            client.jog("m1_pos", 1 if i % 2 else -1)
            out.append((time.monotonic_ns() - t) / 1e3)
        return out
    flood_rtts = await asyncio.wait_for(asyncio.to_thread(commands_under_flood), 120)
    flood[0] = False
    await task
    stop.set()
    reader.join()
    show("command round trip during telemetry flood", flood_rtts)
    print(f"{'slow ring reader received':<46} {received[0]} samples (of the flood)")
    client.close()
    server.close()
    cli_ses.close()
    ses.close()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("-n", type=int, default=2000, help="commands per measurement")
    ap.add_argument("--seconds", type=float, default=1.0, help="telemetry flood duration")
    ap.add_argument("--process", action="store_true", help="also measure from a child process")
    ap.add_argument("--against", metavar="ENDPOINT", help="measure a running tiltd run")
    ap.add_argument("--robot", default="palm", help="robot name for --against")
    ap.add_argument("--daemon", action="store_true",
                    help="query -> CAN frame through an in-process tiltd daemon (simulator)")
    ap.add_argument("--child", metavar="ENDPOINT", help=argparse.SUPPRESS)
    ap.add_argument("--wire-child", metavar="ENDPOINT", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.against:
        against(args.against, args.robot, args.n)
    elif args.wire_child:
        print(json.dumps(wire_client(args.wire_child, args.robot, args.n)))
    elif args.child:
        child(args.child, args.n)
    elif args.daemon:
        asyncio.run(wire(args))
    else:
        asyncio.run(bench(args))


if __name__ == "__main__":
    main()
